"""How long a large run takes to stop and to draw: SIGTERM of a run at 10^5 trials, and
``vprsearch plot`` on it (the goals: exit within 5 s, plots within 10 s).

    python benchmarks/stop_time.py [--trials 100000] [--dir /tmp/stop-bench]

1. builds (once; kept in ``--dir``) a random-search run of ``--trials`` trials on a 10-d
   Sphere, through the library without finish hooks (its own end is not what is timed);
2. times ``vprsearch plot RUN`` (a fresh process: imports, reading the leaderboard, the
   figures);
3. resumes it with ``--budget trials + 50000`` in a fresh ``vprsearch run`` process, waits
   until 2 000 more trials are in the journal, sends SIGTERM and times the exit; prints
   the driver's last lines (what it skipped, and why).

Prints one line per figure; on a loaded machine the figures grow with the load (the
machine's load average is printed beside them).
"""

from __future__ import annotations

import argparse
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

SPACE = "name: sph10\nobjective: {function: sphere}\nparams:\n  x: {type: float, low: -5, high: 5, size: 10}\n"


def finished(run: Path) -> int:
    try:
        con = sqlite3.connect(f"{(run / 'journal.sqlite').as_uri()}?mode=ro", uri=True, timeout=30)
        try:
            return con.execute("SELECT COUNT(*) FROM trials WHERE status='ok'").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return 0


def build(run: Path, trials: int) -> float:
    """The run of ``trials`` trials (0 s if it is there already)."""
    if finished(run) >= trials:
        return 0.0
    import shutil

    from vprsearch.space.core import Space
    from vprsearch.study import Study

    shutil.rmtree(run, ignore_errors=True)
    space_file = run.parent / "sphere10.yaml"
    space_file.write_text(SPACE)
    t = time.perf_counter()
    space = Space.from_yaml(space_file)
    Study(space, "random", budget=trials, seed=0, run_dir=run, plots=False).run()
    return time.perf_counter() - t


def load() -> str:
    return f"load {os.getloadavg()[0]:.1f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100_000)
    ap.add_argument("--dir", default="/tmp/stop-bench")
    args = ap.parse_args()
    run = Path(args.dir) / "run"
    run.parent.mkdir(parents=True, exist_ok=True)
    exe = [sys.executable, "-m", "vprsearch.cli"]
    built = build(run, args.trials)
    if built:
        print(f"built {args.trials} trials in {built:.1f} s ({load()})")
    t = time.perf_counter()
    subprocess.run([*exe, "plot", str(run)], check=True, stdout=subprocess.DEVNULL)
    print(f"vprsearch plot on {finished(run)} trials: {time.perf_counter() - t:.1f} s ({load()})")

    before = finished(run)
    argv = [*exe, "run", "--resume", str(run), "--budget", str(before + 50_000), "--quiet"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    while finished(run) < before + 2000 and proc.poll() is None:
        time.sleep(0.2)
    started = time.perf_counter() - t0
    t = time.perf_counter()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=600)
    stop = time.perf_counter() - t
    print(f"resume of {before} trials to 2000 more: {started:.1f} s ({load()})")
    print(f"SIGTERM at {finished(run)} trials: exit {proc.returncode} after {stop:.2f} s ({load()})")
    for line in err.strip().splitlines()[-4:]:
        print(f"  driver: {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
