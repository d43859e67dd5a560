"""The package's shape: one error root, imports that point one way, no torch where none is needed."""
from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import vprsearch
from vprsearch.errors import TrialFailed, VprsearchError


def _all_modules() -> list[str]:
    """Every module of the vprsearch package, by dotted name."""
    return sorted(m.name for m in pkgutil.walk_packages(vprsearch.__path__, "vprsearch."))


# ---------------------------------------------------------------- the error root
def test_every_exception_class_derives_from_the_root() -> None:
    # Exception subclasses only: a KeyboardInterrupt subclass (the CLI's SIGTERM) must
    # stay outside ``except Exception``
    strays = []
    for name in _all_modules():
        module = importlib.import_module(name)
        for obj_name, obj in vars(module).items():
            if (inspect.isclass(obj) and issubclass(obj, Exception)
                    and obj.__module__ == name and not issubclass(obj, VprsearchError)):
                strays.append(f"{name}.{obj_name}")
    assert not strays, f"exception classes outside VprsearchError: {strays}"


def test_errors_keep_their_older_bases() -> None:
    from vprsearch.journal import JournalError
    from vprsearch.optimizers import OptimizerError
    from vprsearch.space import SpaceError
    from vprsearch.study import StudyError

    assert issubclass(SpaceError, ValueError) and issubclass(OptimizerError, ValueError)
    assert issubclass(StudyError, RuntimeError) and issubclass(JournalError, RuntimeError)


def test_trial_failed_is_one_class_wherever_it_is_imported() -> None:
    import vprsearch.study as study

    assert study.TrialFailed is TrialFailed is vprsearch.TrialFailed


def test_cli_turns_any_vprsearch_error_into_one_line_and_exit_2(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import vprsearch.cli as cli
    from vprsearch.journal import JournalError

    def boom(args: object) -> int:
        raise JournalError("first line\nsecond line")

    monkeypatch.setattr(cli, "_cmd_optimizers", boom)
    assert cli.main(["optimizers"]) == 2
    err = capsys.readouterr().err
    assert err == "vprsearch: error: first line; second line\n"
