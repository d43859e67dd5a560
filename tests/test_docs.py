"""The README and the documentation site: short, linked, and built with ``mkdocs build --strict``.

The strict build fails on a broken link, a link to a missing anchor, a page missing from
the nav's files or an API reference (mkdocstrings) that no longer resolves, so the site
cannot rot silently. The README is checked here for what mkdocs does not see: its length,
its links into ``docs/``, that its commands exist and that its plug-in example is the
one the optimizers guide shows.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vprsearch.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_README_LINES = 250
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _prose(text: str) -> str:
    """``text`` without its fenced code blocks (a link or heading there is not one)."""
    return re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)


def _slug(heading: str) -> str:
    """The anchor mkdocs' toc extension gives a heading (its default slugify)."""
    from markdown.extensions.toc import slugify

    return slugify(heading, "-")


def _anchors(page: Path) -> set[str]:
    return {_slug(h) for h in re.findall(r"^#{1,6} (.+?)\s*$", _prose(page.read_text()), flags=re.M)}


def test_readme_is_short() -> None:
    n = len(README.read_text().splitlines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines (at most {MAX_README_LINES}: the rest goes to docs/)"


def test_readme_keeps_the_ci_install_and_test_line() -> None:
    """``.ci/run`` runs the README's install and test command: both must say the same."""
    ci = (ROOT / ".ci" / "run").read_text()
    line = next(ln for ln in ci.splitlines() if "pip install torch==" in ln).strip()
    assert line in README.read_text()
    assert 'pip install torch==2.13.0 -e ".[test]"' in line and "python -m pytest -q" in line


def test_readme_links_resolve() -> None:
    """Every relative link of the README names a file that exists, and its anchor a heading there."""
    pytest.importorskip("markdown", reason="the anchor check uses mkdocs' Markdown slugify")
    links = [t for t in LINK.findall(_prose(README.read_text())) if not re.match(r"[a-z]+://", t)]
    assert len(links) >= 15
    for target in links:
        path, _, anchor = target.partition("#")
        file = ROOT / path
        assert file.is_file(), f"README.md links to {target}: no such file"
        if anchor:
            assert anchor in _anchors(file), f"README.md links to {target}: no such heading in {path}"


def test_readme_commands_exist() -> None:
    """Each ``vprsearch X`` the README shows is a sub-command of the CLI (``vprsearch spaces`` included)."""
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    shown = set(re.findall(r"^vprsearch ([a-z]+)", README.read_text(), flags=re.M))
    assert {"run", "leaderboard", "compare", "replay", "export", "evaluate", "spaces"} <= shown
    assert shown <= set(sub.choices), f"the README shows unknown commands {sorted(shown - set(sub.choices))}"


def _plugin_code(text: str) -> str:
    section = text.split("Plug in your own optimizer", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_plugin_example_is_the_same_in_readme_and_guide() -> None:
    guide = (ROOT / "docs" / "guide" / "optimizers.md").read_text()
    assert _plugin_code(README.read_text()) == _plugin_code(guide)


def test_every_own_page_is_in_the_nav() -> None:
    """A page written for the site is reachable from its navigation."""
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in ("index.md", "getting-started.md", "guide/search-spaces.md", "benchmarks/replay-tables.md"):
        assert f" {page}" in nav
    listed = set(re.findall(r":\s+([\w/.-]+\.md)\s*$", nav, flags=re.M))
    missing = [p for p in listed if not (ROOT / "docs" / p).is_file()]
    assert not missing, f"mkdocs.yml lists missing pages {missing}"


def _need_mkdocs() -> None:
    for module in ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers"):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"{module} is not installed (pip install -e '.[docs]'; the test extra has it)")


@pytest.mark.parametrize("link", ["missing.md", "other.md#no-such-heading"])
def test_strict_build_refuses_a_broken_link(tmp_path, link) -> None:
    """The site's own validation settings turn a dead link or anchor into a failed build."""
    _need_mkdocs()
    import yaml

    validation = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["validation"]
    config = {"site_name": "t", "validation": validation, "nav": ["index.md", "other.md"]}
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "index.md").write_text(f"# Home\n\nSee [there]({link}).\n")
    (tmp_path / "docs" / "other.md").write_text("# Other\n\n## A heading\n")
    (tmp_path / "mkdocs.yml").write_text(yaml.safe_dump(config))
    cmd = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")]
    res = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert res.returncode != 0 and link.split("#")[-1] in res.stderr  # the warning names the file or the anchor


def test_mkdocs_build_strict(tmp_path) -> None:
    """The whole site, API pages included, builds with ``--strict`` (measured: about 6 s here)."""
    _need_mkdocs()
    start = time.perf_counter()
    cmd = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)
    seconds = time.perf_counter() - start
    log = "\n".join(ln for ln in res.stderr.splitlines() if "WARNING" in ln or "ERROR" in ln)
    assert res.returncode == 0, f"mkdocs build --strict failed:\n{log or res.stderr[-3000:]}"
    site = tmp_path / "site"
    api = (site / "reference" / "vprsearch" / "index.html").read_text()
    # the API page is generated from the docstrings: the public faces are there by id
    for name in ("vprsearch.Study", "vprsearch.Space", "vprsearch.register_optimizer"):
        assert f'id="{name}"' in api, f"{name} missing from the API reference"
    assert ":class:" not in api and ":func:" not in api  # docs/hooks/rst_roles.py takes the roles out
    assert 'id="vprsearch.journal.Journal"' in (site / "reference" / "journal" / "index.html").read_text()
    assert "fonts.googleapis.com" not in (site / "index.html").read_text()  # reads offline
    assert seconds < 120, f"the strict build took {seconds:.0f} s"
