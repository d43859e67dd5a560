"""Replay lookup tables: every grid point of a space with one or more seeded results.

A table maps every grid point of a space (``Space.grid_levels()``, full factorial) to a
:class:`ConfigEntry`: the configuration and its seeded results (:class:`SeedEntry`),
so the table carries its own noise estimate (as NAS-Bench-201 and HPOBench tables do).

**Table file, version 2** (JSON, written by :func:`export_table`)::

    {"format": "vprsearch-table", "version": 2,
     "space": <resolved space dict>, "fingerprint": <space fingerprint>,
     "score": str, "direction": "minimize" | "maximize", "source": str,
     "provenance": {...},                       # optional: command, commit, runs
     "noise": {...},                            # written for readers, ignored on load
     "configs": [
       {"params": {name: level, ...},
        "seeds": [{"seed": int | null,          # required
                   "value": float,              # required: final validation score
                   "seconds": float,            # required: compute seconds of the trial
                   "interval": [lo, hi] | null, # 95 % interval of value, when the trial gives one
                   "size_mib": float | null,    # model size
                   "metrics": {...},            # other validation metrics
                   "test": {...},               # test-section metrics, stored apart
                   "curve": [float, ...] | null # per-epoch validation score
                  }, ...]}, ...]}

A missing or malformed required field is a ``ValueError`` of one line naming the file,
the config index (and seed index) and the field. **Version 1** files (``entries``: one
``{"params", "value", "metrics", "seconds"}`` per grid point) load as one seed per
config; their fingerprint may be the one computed before the fingerprint covered the
parameter order (the stored space's key order is the order).

**Noise** (:meth:`Table.noise`): per config the mean, the seed SD (``ddof=1``) and the
standard error ``SD / sqrt(n)``; the *pooled seed SD* ``sqrt(sum (n_c - 1) s_c^2 /
sum (n_c - 1))`` over configs with two or more seeds. **Within noise of the best**
(:meth:`Table.target`): ``best`` = the config with the best mean; tolerance ``tol`` =
the best config's standard error when it has two or more seeds, else the pooled seed
SD (the noise of one draw), else 0 (a table with one seed everywhere claims no noise).
A config is within noise when its regret ``s (mean_best - mean_c)`` (``s = +1`` for
``maximize``, ``-1`` for ``minimize``) is ``<= tol``.

Sources of a table: a file as above (a bare ``NAME`` is ``search_spaces/tables/NAME.json``)
or finished run folders (:mod:`vprsearch.replay_build`, which writes version-2 files).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .space import Space, SpaceError

__all__ = ["TABLE_DIR", "TABLE_FORMAT", "TABLE_VERSION", "ConfigEntry", "SeedEntry", "Table"]

TABLE_FORMAT = "vprsearch-table"
TABLE_VERSION = 2
TABLE_DIR = Path("search_spaces") / "tables"
_SHOW_MISSING = 5


@dataclass
class SeedEntry:
    """One seeded result of a configuration."""

    seed: int | None
    value: float
    seconds: float
    interval: tuple[float, float] | None = None
    size_mib: float | None = None
    metrics: dict[str, Any] = field(default_factory=dict)
    test: dict[str, Any] = field(default_factory=dict)
    curve: list[float] | None = None

    def to_dict(self) -> dict:
        return {
            "seed": self.seed,
            "value": self.value,
            "seconds": self.seconds,
            "interval": None if self.interval is None else list(self.interval),
            "size_mib": self.size_mib,
            "metrics": self.metrics,
            "test": self.test,
            "curve": self.curve,
        }


@dataclass
class ConfigEntry:
    """A grid point and its seeded results."""

    params: dict[str, Any]
    seeds: list[SeedEntry]

    @property
    def values(self) -> np.ndarray:
        return np.array([s.value for s in self.seeds], dtype=float)

    @property
    def mean(self) -> float:
        return float(self.values.mean())

    @property
    def sd(self) -> float | None:
        """Seed-to-seed SD (ddof=1); None with one seed."""
        return float(self.values.std(ddof=1)) if len(self.seeds) > 1 else None

    @property
    def se(self) -> float | None:
        """Standard error of the mean; None with one seed."""
        return None if self.sd is None else self.sd / math.sqrt(len(self.seeds))

    def to_dict(self) -> dict:
        return {"params": self.params, "seeds": [s.to_dict() for s in self.seeds]}


def _level_index(levels: list, v: Any) -> int | None:
    """Index of ``v`` among ``levels``: same type first, then numbers (64 == 64.0, or
    floats equal to 1e-9 relative, for values that went through text)."""
    for i, c in enumerate(levels):
        if type(c) is type(v) and c == v:
            return i
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        for i, c in enumerate(levels):
            if (
                isinstance(c, (int, float))
                and not isinstance(c, bool)
                and math.isclose(c, v, rel_tol=1e-9, abs_tol=1e-300)
            ):
                return i
    return None


@dataclass
class Table:
    """A full-grid lookup table: grid-level indices -> :class:`ConfigEntry`."""

    space: Space  # the table's own (original) space
    levels: list[list]  # grid levels per parameter, in parameter order
    configs: dict[tuple, ConfigEntry]
    score: str
    direction: str
    source: str
    version: int = TABLE_VERSION  # of the file it came from
    provenance: dict[str, Any] = field(default_factory=dict)
    off_grid: int = 0  # results ignored: not on the grid
    duplicates: int = 0  # results ignored: a (config, seed) seen before

    @property
    def fingerprint(self) -> str:
        return self.space.fingerprint()

    @property
    def sign(self) -> float:
        """+1 for maximize, -1 for minimize: ``sign * value`` is larger-is-better."""
        return 1.0 if self.direction == "maximize" else -1.0

    def key(self, params: dict[str, Any]) -> tuple | None:
        """Level indices of a configuration, or None when it is not a grid point."""
        out = []
        for name, lv in zip(self.space.names, self.levels):
            if name not in params:
                return None
            i = _level_index(lv, params[name])
            if i is None:
                return None
            out.append(i)
        return tuple(out) if len(params) == len(self.levels) else None

    def lookup(self, params: dict[str, Any]) -> ConfigEntry:
        """The entry of ``params``; a configuration outside the table is a ValueError."""
        k = self.key(params)
        if k is None or k not in self.configs:
            raise ValueError(
                f"configuration {params} is not in the table {self.source} "
                f"(grid levels: {dict(zip(self.space.names, self.levels))})"
            )
        return self.configs[k]

    # ------------------------------------------------------------- noise
    def pooled_sd(self) -> float | None:
        """Pooled seed-to-seed SD over configs with 2+ seeds; None if there are none."""
        ss = df = 0.0
        for c in self.configs.values():
            if len(c.seeds) > 1:
                ss += (len(c.seeds) - 1) * c.sd**2
                df += len(c.seeds) - 1
        return math.sqrt(ss / df) if df else None

    def best_key(self) -> tuple:
        """Key of the config with the best mean (the first in key order on a tie)."""
        return max(sorted(self.configs), key=lambda k: self.sign * self.configs[k].mean)

    def regret(self, key: tuple) -> float:
        """``s (mean_best - mean_key)`` >= 0, in the score's units."""
        best = self.configs[self.best_key()].mean
        return max(0.0, self.sign * (best - self.configs[key].mean))

    def target(self) -> dict[str, Any]:
        """ "Within noise of the table's best": best config, tolerance and the rule used."""
        best = self.configs[self.best_key()]
        pooled = self.pooled_sd()
        if best.se is not None:
            tol, rule = best.se, f"the best config's standard error ({len(best.seeds)} seeds)"
        elif pooled is not None:
            tol, rule = pooled, "the pooled seed SD (the best config has one seed)"
        else:
            tol, rule = 0.0, "0: every config has one seed, the table claims no noise"
        return {
            "best_params": best.params,
            "best_mean": best.mean,
            "best_seeds": len(best.seeds),
            "tolerance": tol,
            "rule": rule,
            "value": best.mean - self.sign * tol,
        }

    def noise(self) -> dict[str, Any]:
        """Seeds per config, the pooled SD and the target (written into table files)."""
        n = [len(c.seeds) for c in self.configs.values()]
        return {
            "configs": len(n),
            "results": int(sum(n)),
            "seeds_min": min(n),
            "seeds_max": max(n),
            "repeated_configs": sum(k > 1 for k in n),
            "pooled_sd": self.pooled_sd(),
            "target": self.target(),
        }

    def to_dict(self) -> dict:
        """The version-2 file content."""
        return {
            "format": TABLE_FORMAT,
            "version": TABLE_VERSION,
            "space": self.space.to_dict(),
            "fingerprint": self.fingerprint,
            "score": self.score,
            "direction": self.direction,
            "source": self.source,
            "provenance": self.provenance,
            "noise": self.noise(),
            "configs": [self.configs[k].to_dict() for k in sorted(self.configs)],
        }


# ------------------------------------------------------------------ parsing
def _need(d: Any, name: str, where: str, kind: str = "number", nullable: bool = False) -> Any:
    """Field ``name`` of dict ``d``: present, and a finite number / dict / list / seed."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected an object, got {type(d).__name__}")  # noqa: TRY004
    if name not in d:
        raise ValueError(f"{where}: missing field {name!r}")
    v = d[name]
    if v is None and nullable:
        return None
    ok = {
        "number": isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
        "seed": isinstance(v, int) and not isinstance(v, bool),
        "dict": isinstance(v, dict),
        "list": isinstance(v, list) and len(v) > 0,
    }[kind]
    if not ok:
        want = {"number": "a finite number", "seed": "an integer", "dict": "an object", "list": "a non-empty list"}[
            kind
        ]
        raise ValueError(f"{where}: field {name!r} must be {want}{' or null' if nullable else ''}, got {v!r}"[:300])
    return v


def _opt(d: dict, name: str, where: str, kind: str) -> Any:
    """An optional field: absent or null -> None, else checked like :func:`_need`."""
    return _need(d, name, where, kind, nullable=True) if d.get(name) is not None else None


def _seed_entry(d: Any, where: str) -> SeedEntry:
    """A version-2 seed entry, every field checked (errors name ``where`` and the field)."""
    seed = _need(d, "seed", where, "seed", nullable=True)
    value = float(_need(d, "value", where))
    seconds = float(_need(d, "seconds", where))
    iv = _opt(d, "interval", where, "list")
    if iv is not None:
        if len(iv) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in iv):
            raise ValueError(f"{where}: field 'interval' must be [lo, hi], got {iv!r}"[:300])
        iv = (float(iv[0]), float(iv[1]))
    size = _opt(d, "size_mib", where, "number")
    curve = _opt(d, "curve", where, "list")
    if curve is not None and not all(isinstance(v, (int, float)) for v in curve):
        raise ValueError(f"{where}: field 'curve' must be a list of numbers"[:300])
    return SeedEntry(
        seed=seed,
        value=value,
        seconds=seconds,
        interval=iv,
        size_mib=None if size is None else float(size),
        metrics=dict(_opt(d, "metrics", where, "dict") or {}),
        test=dict(_opt(d, "test", where, "dict") or {}),
        curve=None if curve is None else [float(v) for v in curve],
    )


def _assemble(
    space: Space,
    results: list[tuple[dict, SeedEntry]],
    score: str,
    direction: str,
    source: str,
    version: int = TABLE_VERSION,
    provenance: dict | None = None,
) -> Table:
    """Group (params, seed entry) pairs into grid configs; check full grid coverage."""
    if space.objective.get("score", "value") != score or space.direction != direction:
        raise ValueError(
            f"{source}: score/direction {score!r}/{direction!r} disagree with the space's objective {space.objective}"
        )
    levels = space.grid_levels()
    table = Table(space, levels, {}, score, direction, source, version, dict(provenance or {}))
    for params, entry in results:
        k = table.key(params)
        if k is None:
            table.off_grid += 1
            continue
        conf = table.configs.setdefault(k, ConfigEntry(params, []))
        if entry.seed is not None and any(s.seed == entry.seed for s in conf.seeds):
            table.duplicates += 1
            continue
        conf.seeds.append(entry)
    size = space.grid_size
    if len(table.configs) < size:
        missing = []
        for idx in itertools.product(*(range(len(lv)) for lv in levels)):
            if idx not in table.configs:
                missing.append({n: lv[j] for n, lv, j in zip(space.names, levels, idx)})
                if len(missing) == _SHOW_MISSING:
                    break
        raise ValueError(
            f"{source}: the table does not cover the grid of space "
            f"{space.name!r}: {size - len(table.configs)} of {size} grid points "
            f"missing, first: {missing}"
        )
    return table


def _legacy_fingerprint(space: Space) -> str:
    """The fingerprint before it covered the parameter order (version-1 tables)."""
    d = space.to_dict()
    d.pop("description", None)
    blob = json.dumps(d, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _resolve(table: str | Path) -> Path:
    p = Path(table)
    if p.exists():
        return p
    for root in (Path.cwd(), Path(__file__).resolve().parents[1]):
        cand = root / TABLE_DIR / f"{table}.json"
        if cand.is_file():
            return cand
    raise ValueError(f"table {str(table)!r}: no such run folder or table file (nor {TABLE_DIR}/{table}.json)")


def _parse_file(path: Path) -> Table:
    src = str(path)
    try:
        raw = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{src}: not a readable JSON table ({type(e).__name__}: {e})") from None
    if not isinstance(raw, dict) or raw.get("format", TABLE_FORMAT) != TABLE_FORMAT:
        got = raw.get("format") if isinstance(raw, dict) else type(raw).__name__
        raise ValueError(f"{src}: format {got!r}, expected {TABLE_FORMAT!r}")
    version = raw.get("version", 1)
    if version not in (1, 2):
        raise ValueError(f"{src}: table version {version!r} is not supported (1 or 2)")
    for k in ("space", "fingerprint", "score", "direction", "configs" if version == 2 else "entries"):
        if k not in raw:
            raise ValueError(f"{src}: missing field {k!r}")
    try:
        space = Space.from_dict(raw["space"], source=src)
    except (SpaceError, TypeError, ValueError, AttributeError) as e:
        raise ValueError(f"{src}: field 'space' is not a valid space ({e})") from None
    fps = {space.fingerprint()} | ({_legacy_fingerprint(space)} if version == 1 else set())
    if raw["fingerprint"] not in fps:
        raise ValueError(
            f"{src}: fingerprint {raw['fingerprint']!r} does not match its "
            f"space ({space.fingerprint()}): the table was edited or is corrupt"
        )
    results = []
    if version == 1:
        for i, e in enumerate(raw["entries"]):
            where = f"{src}: entry {i}"
            params = _need(e, "params", where, "dict")
            value = float(_need(e, "value", where))
            m = dict(_opt(e, "metrics", where, "dict") or {})
            size = m.get("size_mib")
            results.append(
                (
                    params,
                    SeedEntry(
                        seed=None,
                        value=value,
                        seconds=float(_opt(e, "seconds", where, "number") or 0),
                        size_mib=float(size) if isinstance(size, (int, float)) else None,
                        metrics=m,
                        test=dict(m.pop("test", None) or {}),
                    ),
                )
            )
    else:
        if not isinstance(raw["configs"], list):
            raise ValueError(f"{src}: field 'configs' must be a list")
        for i, c in enumerate(raw["configs"]):
            where = f"{src}: config {i}"
            params = _need(c, "params", where, "dict")
            for j, s in enumerate(_need(c, "seeds", where, "list")):
                results.append((params, _seed_entry(s, f"{where} seed {j}")))
    return _assemble(
        space,
        results,
        raw["score"],
        raw["direction"],
        src,
        version,
        raw.get("provenance") if isinstance(raw.get("provenance"), dict) else None,
    )
