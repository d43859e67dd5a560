"""The ``fidelity:`` block of a space file: its keys, their checks and the rungs they give.

See :mod:`vprsearch.fidelity.schedulers` for what each scheduler does with them. Every mistake is
a one-line :class:`FidelityError` naming the key (``fidelity.<key>``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from ..errors import VprsearchError

SCHEDULERS = ("sha", "asha", "hyperband", "none")
_KEYS = ("scheduler", "min_epochs", "max_epochs", "eta", "brackets", "n_configs")


class FidelityError(ValueError, VprsearchError):
    """A bad ``fidelity:`` block: one line naming the key (``fidelity.<key>``)."""

    def __init__(self, key: str, message: str, source: str = ""):
        self.key = f"fidelity.{key}" if key else "fidelity"
        super().__init__(f"{source + ': ' if source else ''}{self.key}: {message}")


def _int(source: str, key: str, v: Any, low: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise FidelityError(key, f"must be an integer >= {low}, got {v!r}", source)
    if v < low:
        raise FidelityError(key, f"must be an integer >= {low}, got {v}", source)
    return int(v)


def make_rungs(min_epochs: int, max_epochs: int, eta: int) -> list[int]:
    """Rung epochs ``min_epochs * eta^k`` capped at ``max_epochs`` (the last rung)."""
    out = [min_epochs]
    while out[-1] < max_epochs:
        out.append(min(out[-1] * eta, max_epochs))
    return out


@dataclass(frozen=True)
class FidelitySpec:
    """The space file's ``fidelity:`` mapping (see the module docstring)."""

    scheduler: str = "none"
    min_epochs: int = 1
    max_epochs: int = 1
    eta: int = 3
    brackets: int | None = None  # hyperband: how many (most aggressive) brackets
    n_configs: int | None = None  # sha: configurations per bracket (default eta^K)

    @classmethod
    def from_dict(cls, raw: Any, source: str = "") -> FidelitySpec:
        """Parse and check; every mistake is a one-line :class:`FidelityError`."""
        if not isinstance(raw, dict):
            raise FidelityError("", f"must be a mapping with keys {list(_KEYS)}, got {type(raw).__name__}", source)
        for k in raw:
            if k not in _KEYS:
                raise FidelityError(str(k), f"unknown key; allowed keys are {list(_KEYS)}", source)
        sched = raw.get("scheduler", "none")
        if sched not in SCHEDULERS:
            raise FidelityError("scheduler", f"unknown scheduler {sched!r}; allowed: {list(SCHEDULERS)}", source)
        if sched != "none":
            for k in ("min_epochs", "max_epochs"):
                if k not in raw:
                    raise FidelityError(k, f"missing: scheduler {sched!r} needs min_epochs and max_epochs", source)
        lo = _int(source, "min_epochs", raw.get("min_epochs", 1), 1)
        hi = _int(source, "max_epochs", raw.get("max_epochs", lo), 1)
        if lo > hi:
            raise FidelityError("min_epochs", f"must be <= max_epochs ({hi}), got {lo}", source)
        eta = _int(source, "eta", raw.get("eta", 3), 2)
        spec = cls(sched, lo, hi, eta)
        brackets = raw.get("brackets")
        if brackets is not None:
            if sched != "hyperband":
                raise FidelityError("brackets", f"only for scheduler hyperband, not {sched!r}", source)
            brackets = _int(source, "brackets", brackets, 1)
            if brackets > spec.s_max + 1:
                raise FidelityError(
                    "brackets", f"at most s_max + 1 = {spec.s_max + 1} for rungs {spec.rungs}, got {brackets}", source
                )
        n_configs = raw.get("n_configs")
        if n_configs is not None:
            if sched != "sha":
                raise FidelityError("n_configs", f"only for scheduler sha, not {sched!r}", source)
            n_configs = _int(source, "n_configs", n_configs, 1)
        return cls(sched, lo, hi, eta, brackets, n_configs)

    @property
    def rungs(self) -> list[int]:
        return make_rungs(self.min_epochs, self.max_epochs, self.eta)

    @property
    def s_max(self) -> int:
        return len(self.rungs) - 1

    def to_dict(self) -> dict:
        return {k: v for k, v in asdict(self).items() if v is not None}


def parse_fidelity(raw: Any, source: str = "") -> FidelitySpec | None:
    """``None`` (no ``fidelity:`` block) stays None; else :meth:`FidelitySpec.from_dict`."""
    return None if raw is None else FidelitySpec.from_dict(raw, source)


def check_fidelity(spec: FidelitySpec | None, objective_has_epochs: bool, source: str = "") -> None:
    """Refuse a scheduler on an objective without epochs (e.g. a benchmark function)."""
    if spec is not None and spec.scheduler != "none" and not objective_has_epochs:
        raise FidelityError(
            "scheduler",
            f"{spec.scheduler!r} needs an objective trained "
            f"in epochs; this objective has no epochs (use scheduler: none "
            f"or drop the fidelity block)",
            source,
        )


def hyperband_brackets(spec: FidelitySpec) -> list[tuple[int, int, int]]:
    """(s, n_s, start rung index K - s) for s = s_max..s_max - brackets + 1 (Li et al.
    2018, Algorithm 1: ``n = ceil((s_max + 1) / (s + 1) * eta^s)``)."""
    K, eta = spec.s_max, spec.eta
    nb = spec.brackets or K + 1
    return [(s, -(-(K + 1) * eta**s // (s + 1)), K - s) for s in range(K, K - nb, -1)]
