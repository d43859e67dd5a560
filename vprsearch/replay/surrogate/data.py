"""The rows a surrogate is fitted to: the finished trials of run folders on one space.

:func:`read_rows` reads each run folder's ``space.yaml`` and ``leaderboard.json`` and
keeps every ``ok`` trial that is an evaluation of its own (a free repeat, ``repeat_of``
set, is the same measurement again and is left out). Runs on different spaces are
refused, naming them and the difference: one surrogate, one space, the first run's. A
later run may search a narrower copy of it (:func:`outside`: the same space with ranges
inside its ranges), to add design points where the first design is too coarse; its
trials are encoded on the first run's space.

**Encoding.** A trial's parameters are placed on the space's own unit cube
(:meth:`vprsearch.space.core.Space.encode`): a float at its position in ``[low, high]``,
on the log scale where ``log: true``; an int at the centre of the cube interval that
decodes to it (log scale too); a categorical at the centre of its equal bin, in the
order the space lists its choices. This is the cube every optimizer searches, so the
surrogate answers ``f(decode(u))`` exactly as a real run would train ``decode(u)``.
Categoricals are not one-hot encoded: the ones searched here are ordered numbers
(depth 18 < 34, descriptor 256 < ... < 4096), for which the ordinal position carries
the order a one-hot code throws away, and a two-choice categorical is one-hot already.

**Configurations and seeds.** Trials with the same parameters are one configuration;
its trials are its seeds (runs with other seeds on the same design points, or
re-evaluations). :func:`noise_model` pools their spread:
``pooled SD = sqrt(sum_c sum_s (y_cs - ybar_c)^2 / sum_c (n_c - 1))`` over the
configurations with two or more seeds (the usual pooled within-group estimate).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import VprsearchError
from ...space.core import Space
from ...space.file import SpaceError
from ...study.seeds import config_key

__all__ = ["Rows", "SurrogateError", "noise_model", "outside", "read_rows"]


class SurrogateError(VprsearchError, ValueError):
    """A surrogate cannot be built, saved or loaded (the message names the file or run)."""


@dataclass
class Rows:
    """Every usable trial: features ``X`` [n, d] on the unit cube, scores ``y`` [n], the
    configuration index of each (``groups``) and each configuration's parameters."""

    space: Space
    score: str
    direction: str
    X: np.ndarray
    y: np.ndarray
    groups: np.ndarray
    configs: list[dict[str, Any]]
    seeds: list[int | None]
    runs: list[str]
    seconds: list[float] = field(default_factory=list)

    @property
    def sign(self) -> float:
        """+1 for a maximized score, -1 for a minimized one."""
        return 1.0 if self.direction == "maximize" else -1.0

    def config_means(self) -> np.ndarray:
        """[C] mean score of each configuration over its seeds."""
        return np.array([self.y[self.groups == c].mean() for c in range(len(self.configs))])


def _read_run(d: Path) -> tuple[Space, dict, list[dict]]:
    for name in ("space.yaml", "leaderboard.json"):
        if not (d / name).is_file():
            raise SurrogateError(f"{d}: no {name} (a surrogate is fitted to run folders)")
    try:
        space = Space.from_yaml(d / "space.yaml")
    except SpaceError as e:
        raise SurrogateError(f"{d}: {e}") from None
    try:
        lb = json.loads((d / "leaderboard.json").read_text())
        run, trials = lb["run"], list(lb["trials"])
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as e:
        raise SurrogateError(f"{d}/leaderboard.json: not a valid leaderboard ({type(e).__name__}: {e})") from None
    return space, run, trials


def outside(base: Space, other: Space) -> str | None:
    """Why ``other`` is not ``base`` narrowed (None when it is): everything but the searched
    ranges equal, the same parameters in the same order and types, every float and int
    range inside base's on the same scale, every categorical's choices among base's; a
    float or int of base may be a categorical of values in its range in ``other`` (a run
    that trains chosen points again, e.g. other seeds of a design point).
    Such a run's trials are points of ``base`` (design points added where they are needed)."""
    a, b = base.to_dict(), other.to_dict()
    rest = [k for k in sorted(set(a) | set(b)) if k != "params" and a.get(k) != b.get(k)]
    if rest:
        return f"they differ in {', '.join(rest)}"
    pa, pb = a["params"], b["params"]
    if list(pa) != list(pb):
        return f"parameters {list(pb)} are not {list(pa)}"
    for name, qa in pa.items():
        qb = pb[name]
        if qa["type"] != "categorical" and qb["type"] == "categorical":
            off = [c for c in qb["choices"] if not _inside(qa, c)]
            if off:
                return f"{name} has choices {off} outside the first run's {qa['type']} [{qa['low']}, {qa['high']}]"
            continue
        if qa["type"] != qb["type"] or qa.get("log") != qb.get("log"):
            return f"{name} is {qb['type']}{' (log)' if qb.get('log') else ''}, not as in the first run"
        if qa["type"] == "categorical":
            extra = [c for c in qb["choices"] if c not in qa["choices"]]
            if extra:
                return f"{name} has choices {extra} the first run's space lacks"
        elif qb["low"] < qa["low"] or qb["high"] > qa["high"]:
            return f"{name} range [{qb['low']}, {qb['high']}] is not inside [{qa['low']}, {qa['high']}]"
    return None


def _inside(q: dict, v: Any) -> bool:
    """Whether ``v`` is a value of the float or int parameter ``q`` (an int's must be whole)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not q["low"] <= v <= q["high"]:
        return False
    return q["type"] == "float" or float(v).is_integer()


def _value(t: dict, score: str, run_score: str) -> float | None:
    """The trial's ``score``: its value for the run's own score, else its metric of that name."""
    v = t.get("value") if score == run_score else (t.get("metrics") or {}).get(score)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def read_rows(run_dirs: list[str | Path], score: str | None = None) -> Rows:
    """The ok, non-repeat trials of ``run_dirs`` (one space), scored by ``score`` (default: the runs')."""
    if not run_dirs:
        raise SurrogateError("a surrogate needs at least one run folder")
    first: tuple[Path, Space, dict] | None = None
    X, y, groups, seeds, secs = [], [], [], [], []
    keys: dict[str, int] = {}
    configs: list[dict[str, Any]] = []
    for d in map(Path, run_dirs):
        space, run, trials = _read_run(d)
        if first is None:
            first = (d, space, run)
        elif space.fingerprint() != first[1].fingerprint():
            why = outside(first[1], space)
            if why is not None:
                raise SurrogateError(
                    f"runs are on different spaces: {first[0]} is {first[1].name!r} ({first[1].fingerprint()}), "
                    f"{d} is {space.name!r} ({space.fingerprint()}): {why}; one surrogate, one space (a later "
                    f"run may search a narrower copy of the first run's)"
                )
        want = score or run.get("score", "value")
        for t in sorted(trials, key=lambda t: int(t.get("number", 0))):
            if t.get("status") != "ok" or t.get("repeat_of") is not None:
                continue
            v = _value(t, want, run.get("score", "value"))
            if v is None:
                continue
            try:
                x = first[1].encode(t["params"])
            except (KeyError, TypeError, ValueError) as e:
                raise SurrogateError(f"{d}: trial {t.get('number')}: {e}") from None
            k = keys.setdefault(config_key(t["params"]), len(configs))
            if k == len(configs):
                configs.append(dict(t["params"]))
            X.append(x)
            y.append(v)
            groups.append(k)
            seeds.append(t.get("seed"))
            secs.append(float(t.get("seconds") or 0.0))
    assert first is not None
    d0, space, run = first
    want = score or run.get("score", "value")
    if len(configs) < 4:
        raise SurrogateError(
            f"{', '.join(map(str, run_dirs))}: {len(y)} finished trials of {len(configs)} configurations with a "
            f"finite {want!r}; a surrogate needs at least 4 configurations"
        )
    direction = run.get("direction", "maximize") if want == run.get("score") else _direction(want)
    return Rows(
        space, want, direction, np.array(X), np.array(y), np.array(groups), configs, seeds,
        [str(d) for d in run_dirs], secs,
    )  # fmt: skip


def _direction(score: str) -> str:
    """The direction of a score other than the run's, by the model objectives' own rule
    (``objectives/builtin.py``): the size and the time to match are minimized, the rest maximized."""
    return "minimize" if score in ("size_mib", "eta_m") else "maximize"


def noise_model(rows: Rows) -> dict[str, Any]:
    """The pooled seed SD (module doc), with the configurations and seeds behind it and the
    SD of every repeated configuration."""
    per, ss, dof = [], 0.0, 0
    for c, params in enumerate(rows.configs):
        v = rows.y[rows.groups == c]
        if v.size >= 2:
            dev = float(((v - v.mean()) ** 2).sum())
            ss, dof = ss + dev, dof + v.size - 1
            per.append({"params": params, "seeds": int(v.size), "mean": float(v.mean()), "sd": float(v.std(ddof=1))})
    return {
        "pooled_sd": math.sqrt(ss / dof) if dof else None,
        "configs": len(per),
        "seeds": int(sum(p["seeds"] for p in per)),
        "dof": dof,
        "per_config": per,
        "rule": "pooled within-configuration SD over configurations with 2+ seeds",
    }
