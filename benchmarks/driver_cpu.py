"""The driver's own CPU time per evaluation, for paired before/after runs on a loaded machine.

    OMP_NUM_THREADS=1 python benchmarks/driver_cpu.py random 10000 --journal

One cell of ``optimizers.py --driver-scaling`` (the 10-d Sphere space, the cheap sum of
squares as the objective, a 50-trial warm-up run first), measured in CPU time
(``time.process_time``) instead of wall time: ``Study.run``'s CPU time less the
objective's, timed again on every evaluated configuration. Prints one JSON line
(``us_eval``, ``us_trial``). Run it alternately on two trees for a paired comparison.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from optimizers import _cheap_sphere  # noqa: E402

from vprsearch.space import Space  # noqa: E402
from vprsearch.study import Study  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("optimizer")
    p.add_argument("evaluations", type=int)
    p.add_argument("--journal", action="store_true", help="with a run folder (journal, leaderboard; no plots)")
    p.add_argument("--space", default="search_spaces/functions/sphere.yaml")
    a = p.parse_args()
    space = Space.from_yaml(a.space)
    with tempfile.TemporaryDirectory(prefix="vprsearch-driver-") as tmp:

        def study(budget: int, seed: int, name: str) -> Study:
            run_dir = Path(tmp) / name if a.journal else None
            return Study(space, optimizer=a.optimizer, budget=budget, seed=seed, objective=_cheap_sphere,
                         plots=False, test_best=False, run_dir=run_dir)  # fmt: skip

        study(50, 1, "warm-up").run()
        s = study(a.evaluations, 0, "run")
        c0 = time.process_time()
        s.run()
        cpu = time.process_time() - c0
        evals = [t.params for t in s.trials.values() if t.repeat_of is None]
        o0 = time.process_time()
        for params in evals:
            _cheap_sphere(params)
        cpu -= time.process_time() - o0
    row = {"optimizer": a.optimizer, "evaluations": len(evals), "trials": len(s.trials), "journal": a.journal}
    row |= {"us_eval": 1e6 * cpu / max(len(evals), 1), "us_trial": 1e6 * cpu / max(len(s.trials), 1)}
    print(json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
