"""The README's plug-in example is complete and works as printed."""

from __future__ import annotations

import re
from pathlib import Path

from vprsearch.optimizers import base

ROOT = Path(__file__).resolve().parents[1]


def test_plugin_example_runs(monkeypatch, capsys):
    text = (ROOT / "README.md").read_text()
    section = text.split("### Plug in your own optimizer", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert len(code.strip().splitlines()) <= 30
    monkeypatch.chdir(ROOT)
    try:
        exec(compile(code, "README.md", "exec"), {"__name__": "readme_example"})
    finally:
        base._REGISTRY.pop("local-walk", None)
    out = capsys.readouterr().out
    best = float(out.strip().split()[-1])
    # a random point of the shifted 10-d Sphere on [-100, 100] averages ~5e4
    assert out.startswith("best ") and best < 5000.0
