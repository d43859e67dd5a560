"""The registries a space is checked against: the objective kinds and the models.

Below :mod:`vprsearch.space` (``LAYERS`` in ``tests/test_architecture.py``) and torch-free:
the standard library and :mod:`vprsearch.errors` only. A space file names an objective
kind (``model: forestsnet``, ``function: sphere``) and the space's checks need the names,
fields and defaults of that kind, but not its code; so the registries live here, below
the space, and the code they name (a model's builder, a kind's trial callable) is a
``"package.module:attribute"`` loader imported only when a trial is built.

- :mod:`~vprsearch.registry.models`: the one model registry (``register_model``,
  ``model_names``, ``model_entry``, the ``vprsearch.models`` entry points);
- :mod:`~vprsearch.registry.objectives`: the objective kinds (``register_objective_kind``,
  ``check_objective``);
- :mod:`~vprsearch.registry.builtin`: the built-in kinds ``model`` and ``function``,
  their vocabulary and checks, registered as a plugin would register its own.

Imports nothing itself, like ``deploy/__init__.py``: import the module you need.
"""
