"""The shipped spaces and tables: inside a built wheel, and found by bare name from any folder."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from vprsearch import Space
from vprsearch.cli import main
from vprsearch.replay.table import _resolve
from vprsearch.space import shipped
from vprsearch.space.file import SpaceError

ROOT = Path(__file__).resolve().parents[1]
REPO_SPACES = ROOT / "search_spaces"


def _repo_files() -> set[str]:
    """The data files of the repository's search_spaces/, relative to it."""
    patterns = ("*.yaml", "functions/*.yaml", "tables/*.json", "surrogates/*.json")
    return {p.relative_to(REPO_SPACES).as_posix() for pat in patterns for p in REPO_SPACES.glob(pat)}


def test_names_cover_every_repo_file() -> None:
    names = {f"{n}.yaml" for n in shipped.shipped_spaces()} | {f"tables/{n}.json" for n in shipped.shipped_tables()}
    names |= {f"surrogates/{n}.json" for n in shipped.shipped_surrogates()}
    assert names == _repo_files()
    assert "nordland_surrogate" in shipped.shipped_surrogates()
    assert "forestsnet" in shipped.shipped_spaces() and "functions/sphere" in shipped.shipped_spaces()


def test_bare_name_from_another_folder(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    by_name = Space.from_yaml("forestsnet")
    assert by_name.to_dict() == Space.from_yaml(REPO_SPACES / "forestsnet.yaml").to_dict()
    # the README's repo-relative path works from any folder too, and a suffix is optional
    for name in ("search_spaces/functions/sphere.yaml", "functions/sphere.yaml", "functions/sphere"):
        assert shipped.space_path(name).samefile(REPO_SPACES / "functions" / "sphere.yaml")
    assert _resolve("nordland_grid").samefile(REPO_SPACES / "tables" / "nordland_grid.json")
    assert _resolve("search_spaces/tables/forestsnet_grid.json").name == "forestsnet_grid.json"
    for name in ("nordland_surrogate", "nordland_surrogate.json", "search_spaces/surrogates/nordland_surrogate.json"):
        assert shipped.surrogate_path(name).samefile(REPO_SPACES / "surrogates" / "nordland_surrogate.json")
    assert shipped.surrogate_path("nope.json") == Path("nope.json")  # left for the reader to report


def test_reports_name_a_shipped_file_by_its_name(tmp_path) -> None:
    # the same label from any install or checkout, so two machines' replay reports compare
    assert (
        shipped.shipped_label(shipped.surrogate_path("nordland_surrogate")) == "shipped:surrogates/nordland_surrogate"
    )
    assert shipped.shipped_label(REPO_SPACES / "tables" / "nordland_grid.json") == "shipped:tables/nordland_grid"
    mine = tmp_path / "my.json"
    assert shipped.shipped_label(mine) == str(mine)


def test_a_local_file_wins_over_a_shipped_name(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    text = (REPO_SPACES / "functions" / "sphere.yaml").read_text().replace("name: sphere", "name: my_sphere")
    Path("forestsnet").write_text(text)  # a file named like a shipped space is what the user means
    assert Space.from_yaml("forestsnet").name == "my_sphere"


def test_unknown_name_is_one_line(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SpaceError, match=r"nope: no such file or shipped space \(`vprsearch spaces`"):
        Space.from_yaml("nope")
    assert main(["run", "--space", "nope", "--budget", "3"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nope" in err and not list(tmp_path.iterdir())


def test_spaces_command_lists_every_name(capsys) -> None:
    assert main(["spaces"]) == 0
    out = capsys.readouterr().out
    for name in [*shipped.shipped_spaces(), *shipped.shipped_tables(), *shipped.shipped_surrogates()]:
        assert f"  {name} " in out
    assert "54 configurations of the space 'forestsnet_grid'" in out
    # the listing describes the shipped file as it is: its model, score, space and trials
    doc = json.loads(shipped.surrogate_path("nordland_surrogate").read_text())
    kind, trials = doc["kept"]["kind"], doc["data"]["trials"]
    assert f"{kind} surrogate of 'recall@1' on the space 'nordland_surrogate', {trials} real trials" in out


def test_run_by_bare_name_from_another_folder(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--space", "functions/sphere", "--optimizer", "random", "--budget", "5", "--quiet"]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    board = json.loads((run / "leaderboard.json").read_text())
    assert run.name.startswith("sphere-random-s0-") and len(board["trials"]) == 5


def _copy_source(dest: Path) -> None:
    """What a wheel is built from (no .git, runs or caches): the link vprsearch/search_spaces kept a link."""
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, dest / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "search_spaces", dest / "search_spaces", ignore=ignore)
    shutil.copytree(ROOT / "vprsearch", dest / "vprsearch", symlinks=True, ignore=ignore)


def test_wheel_holds_spaces_and_tables(tmp_path) -> None:
    """A wheel built from the tree holds every space and table; unpacked, it finds them by name
    from another folder (measured: the build takes about 4 s here)."""
    pytest.importorskip("setuptools")
    src, out = tmp_path / "src", tmp_path / "wheel"
    src.mkdir()
    _copy_source(src)
    start = time.perf_counter()
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), "."]
    subprocess.run(cmd, cwd=src, check=True, capture_output=True, timeout=120)
    seconds = time.perf_counter() - start
    (wheel,) = out.glob("vprsearch-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    packed = {n.removeprefix("vprsearch/search_spaces/") for n in names if n.startswith("vprsearch/search_spaces/")}
    assert packed == _repo_files()
    assert "vprsearch/schemas/leaderboard.schema.json" in names
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    probe = (
        "import vprsearch, vprsearch.space.shipped as s; from vprsearch.replay.table import _resolve;"
        "print(vprsearch.__file__); print(vprsearch.Space.from_yaml('forestsnet').name);"
        "print(_resolve('forestsnet_grid'))"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    res = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    where, name, table = res.stdout.split("\n")[:3]
    assert where.startswith(str(site)) and name == "forestsnet" and table.startswith(str(site))
    assert seconds < 60, f"building the wheel took {seconds:.0f} s"
