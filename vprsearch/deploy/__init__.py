"""Deploy a trained descriptor model: export it from a trial record, load it, evaluate it on a new route.

Five modules, each with one job (import from them; no names are gathered here, since all but
``records`` load torch and ``records`` must not):

- ``model.py``: ``load_model(path)`` -> :class:`DeployedModel` (``encode``, ``codes``),
  the checks of a model file's metadata, ``check_device``, and :class:`DeployError`;
- ``export.py``: ``export_record(record, out)`` writes a trial's ``model.vprs`` as a
  deployable file with extended metadata (``deploy_metadata``), its weights
  byte-identical; ``print_export`` is what ``vprsearch export`` prints;
- ``eval_sets.py``: ``load_eval_set``, a whole folder as one retrieval problem, with one
  small option mapping per data format;
- ``evaluation.py``: ``evaluate_model`` of a model file or a trial record (Recall@1/5/10/20,
  AUC-PR, P@R, timings and storage on a whole folder; definitions in
  ``vprsearch.vpr.evaluate``), ``format_summary`` and ``print_evaluation``;
- ``records.py``: the run-folder side. It reads a trial record from the run's leaderboard
  (``read_trial_record``, ``load_run``) and holds the run-folder forms ``export_trial(run_dir,
  trial, out)``, ``resolve_trial_model``, ``evaluate_run_or_model`` (a model file or a run
  folder), ``export_main`` and ``evaluate_main``. The other four never read a run folder.

Every bad input is a :class:`DeployError` (a ValueError) with a one-line message naming
the path / value and what is allowed; a model file is untrusted input (truncated, foreign,
edited or crafted headers are refused by ``vprsearch.vpr.packed``, and the evaluation
settings in its metadata are checked before they are used).
"""
