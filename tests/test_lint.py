"""ruff (lint and format check) and mypy, run as the README's test command runs the tests.

The settings are in pyproject.toml ([tool.ruff], [tool.mypy]); the tools come with the
``test`` extra. Each check runs from the repository root with the executable installed
next to this interpreter, and is skipped (with the reason) where it is not installed.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PATHS = ["vprsearch", "tests", "benchmarks"]


def _tool(name: str) -> str:
    """The executable ``name`` beside this interpreter (the virtualenv's bin/), or skip."""
    found = shutil.which(name, path=str(Path(sys.executable).parent))
    if found is None:
        pytest.skip(f"{name} is not installed next to {sys.executable} (pip install -e '.[test]' installs it)")
    return found


def _run(tool: str, *args: str) -> tuple[int, str]:
    """(exit code, what the tool printed) of ``tool args`` run from the repository root."""
    proc = subprocess.run(
        [_tool(tool), *args], cwd=REPO, capture_output=True, text=True, timeout=280
    )  # under the suite's 300 s per test
    return proc.returncode, f"{' '.join([tool, *args])} exited with {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"


def test_ruff_check():
    code, output = _run("ruff", "check", *PATHS)
    assert code == 0, output


def test_ruff_format_check():
    code, output = _run("ruff", "format", "--check", *PATHS)
    assert code == 0, output


def test_mypy():
    # no paths: the files to check are [tool.mypy] files in pyproject.toml
    code, output = _run("mypy")
    assert code == 0, output
