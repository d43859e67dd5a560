"""vprsearch's optimizers inside other tuners, and its runs in an experiment tracker.

Each integration is a module of its own, imported only by a user who wants it (its
library is an optional extra; nothing here is imported by ``import vprsearch``):

* :mod:`vprsearch.integrations.optuna` -- ``RemoraSampler`` (ROA) and
  ``VprsearchSampler`` (any vprsearch optimizer), Optuna samplers
  (``pip install vprsearch[optuna]``);
* :mod:`vprsearch.integrations.ray` -- ``RemoraSearch``, a Ray Tune ``Searcher``
  (``pip install vprsearch[ray]``);
* :mod:`vprsearch.integrations.mlflow` -- a run's trials, metrics and best model in
  MLflow: the ``"mlflow"`` finish hook (``vprsearch run --track mlflow``) and a
  per-trial callback (``pip install vprsearch[mlflow]``);
* :mod:`vprsearch.integrations.common` -- what the tuner integrations share: other
  libraries' parameter types mapped onto vprsearch's unit cube, and a thread-safe
  ask/tell driver that restarts a finished optimizer.
"""
