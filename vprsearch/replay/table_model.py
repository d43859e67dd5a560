"""A replay lookup table in memory: grid points with seeded results, and their noise.

:class:`Table` maps every grid point of a space (``Space.grid_levels()``, full factorial)
to a :class:`ConfigEntry`: the configuration and its seeded results (:class:`SeedEntry`),
so the table carries its own noise estimate (as NAS-Bench-201 and HPOBench tables do).
The file format and its reader: :mod:`vprsearch.replay.table` (which re-exports these).

**Noise** (:meth:`Table.noise`): per config the mean, the seed SD (``ddof=1``) and the
standard error ``SD / sqrt(n)``; the *pooled seed SD* ``sqrt(sum (n_c - 1) s_c^2 /
sum (n_c - 1))`` over configs with two or more seeds. **Within noise of the best**
(:meth:`Table.target`): ``best`` = the config with the best mean; tolerance ``tol`` =
the best config's standard error when it has two or more seeds, else the pooled seed
SD (the noise of one draw), else 0 (a table with one seed everywhere claims no noise).
A config is within noise when its regret ``s (mean_best - mean_c)`` (``s = +1`` for
``maximize``, ``-1`` for ``minimize``) is ``<= tol``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..space.core import Space

__all__ = ["TABLE_FORMAT", "TABLE_VERSION", "ConfigEntry", "SeedEntry", "Table"]

TABLE_FORMAT = "vprsearch-table"
TABLE_VERSION = 2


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
