"""A trial's task and its outcome, as both loops of a study send and read them.

:class:`TrialTasks` is the part of a :class:`~vprsearch.study.Study` that turns a
candidate into the task a worker runs (:func:`~vprsearch.study.worker.execute_trial`
or, with a rung added, :func:`~vprsearch.study.worker.execute_rung`), keeps each
trial's seed from its ask to its end, and reads the score out of what the objective
returned. The plain loop and the fidelity loop share it, so a task and a score mean
the same in both.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import VprsearchError
from ..optimizers.base import Candidate
from ..space.core import Space
from .repeats import repeat_count
from .seeds import TrialSeeds
from .worker import accepts

__all__ = ["BadOutput", "TrialTasks"]


class BadOutput(VprsearchError):
    """What an objective returned holds no usable score (the message says why): the trial failed."""


class TrialTasks:
    """Tasks for one run's trials (module doc).

    ``run_seed``: the run's seed, from which each trial's derives; ``run_dir``: the run
    folder (None: trials get no folder); ``objective``: a custom objective (None: the
    space's own); ``threads``: torch threads per task (None: the executor's default);
    ``runtime``: the device settings every task carries (:mod:`vprsearch.study.devices`).
    """

    def __init__(
        self,
        space: Space,
        *,
        run_seed: int,
        run_dir: Path | None,
        objective: Callable | None,
        threads: int | None,
        runtime: dict[str, Any] | None,
    ):
        self.run_seed = run_seed
        self.run_dir = run_dir
        self.objective = objective
        self.threads = threads
        self.runtime = runtime
        self.score_key = space.objective.get("score", "value")
        # the space dict, its fingerprint and which keyword arguments a custom objective
        # takes: worked out once, carried by every task
        self._space_dict = space.to_dict()
        self._fingerprint = space.fingerprint()
        self._repeats = repeat_count(self._space_dict)
        self._accepts = None if objective is None else (accepts(objective, "seed"), accepts(objective, "trial_dir"))
        self._seeds: dict[int, int] = {}  # trial number -> seed, from ask to finish
        self._seed_table = TrialSeeds(run_seed)

    def task(self, cand: Candidate) -> dict:
        """What a worker gets for ``cand``: the space, its params and seed, its folder, the objective."""
        trial_dir = None
        if self.run_dir is not None:
            trial_dir = os.path.join(self.run_dir, "trials", str(cand.id))  # str: no pathlib per trial
        return {
            "space": self._space_dict,
            "fingerprint": self._fingerprint,
            "repeats": self._repeats,
            "run_seed": self.run_seed,
            "params": cand.params,
            "seed": self.seed(cand.id),
            "trial_dir": trial_dir,
            "run_dir": None if self.run_dir is None else str(self.run_dir),
            "objective": self.objective,
            "accepts": self._accepts,
            "threads": self.threads,
            "runtime": self.runtime,
        }

    @property
    def gives_trial_dir(self) -> bool:
        """Whether an objective call gets its trial's folder: there is a run folder, and
        the objective is the space's own or a custom one that takes ``trial_dir``. When
        it does not, no trial has a folder to write a packed model into, and the driver
        looks for none (a file check per trial costs more than a cheap trial)."""
        return self.run_dir is not None and (self._accepts is None or self._accepts[1])

    def trial_seed(self, number: int) -> int:
        """:func:`~vprsearch.study.seeds.trial_seed` of this run's seed, from a block table."""
        return self._seed_table(number)

    def assign_seed(self, number: int) -> int:
        """Trial ``number``'s seed at its ask: computed once and kept until it ends."""
        seed = self._seeds[number] = self._seed_table(number)
        return seed

    def keep_seed(self, number: int, seed: int) -> None:
        """A trial run again (a resume's retry) keeps the seed it had."""
        self._seeds[number] = seed

    def seed(self, number: int, done: bool = False) -> int:
        """Trial ``number``'s seed, computed once at its ask (``done``: forget it after)."""
        seed = self._seeds.pop(number, None) if done else self._seeds.get(number)
        return self._seed_table(number) if seed is None else seed

    def read(self, out: Any) -> tuple[float | None, dict]:
        """The score and the metrics in what the objective returned (a number or a dict);
        :class:`BadOutput` when there is no score to read."""
        if isinstance(out, dict):
            if "__trial_failed__" in out:
                raise BadOutput(out["__trial_failed__"])
            key = self.score_key if self.score_key in out else "value"
            if key not in out:
                raise BadOutput(f"objective returned keys {sorted(out)[:12]} without the score {self.score_key!r}")
            v = out[key]
            return (None if v is None else float(v)), {k: v for k, v in out.items()}
        try:
            return float(out), {}
        except (TypeError, ValueError):
            raise BadOutput(f"objective returned {type(out).__name__}, not a number or a dict") from None
