"""Issue 22: a run you can watch in a log. A line per finished trial when stderr is not a
terminal, a heartbeat while long trials run, ``run.log`` in every run folder (appended
by a resume), and ``--quiet`` / ``--log-level`` on every sub-command."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import pytest

from vprsearch import Space, Study, logs
from vprsearch.cli import main
from vprsearch.logs import PROGRESS_LOGGER, duration, heartbeat_text
from vprsearch.study import progress as progress_mod
from vprsearch.study.progress import LINE_BURST

SPHERE = Path(__file__).resolve().parents[1] / "search_spaces" / "functions" / "sphere.yaml"
TRIAL_LINE = re.compile(
    r"^\d\d:\d\d:\d\d trial (\d+) ok  value \S+  \S+ s \| (\d+)/(\d+) done, \d+ running, .* s, ETA .* \| best \S+ \(#\d+\)$"
)


def _run(tmp_path: Path, *flags: str, budget: int = 8) -> list[str]:
    return ["run", "--space", str(SPHERE), "--optimizer", "random", "--budget", str(budget), *flags]


def test_a_piped_run_prints_a_line_per_trial_with_its_fields(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(_run(tmp_path, "--run-dir", str(run))) == 0
    out, err = capsys.readouterr()  # capsys: stderr is not a terminal, as under nohup or CI
    lines = [ln for ln in err.splitlines() if TRIAL_LINE.match(ln)]
    assert sorted(int(TRIAL_LINE.match(ln).group(1)) for ln in lines) == list(range(8))
    assert [int(TRIAL_LINE.match(ln).group(2)) for ln in lines] == list(range(1, 9))  # done counts up
    assert all(TRIAL_LINE.match(ln).group(3) == "8" for ln in lines)
    assert err.splitlines()[0].startswith("vprsearch: running sphere with random, budget 8")
    # the summary on stdout, its lines in run.log (not twice on the console)
    assert "8 trials (8 ok" in out and "8 trials (8 ok" not in err
    log = (run / "run.log").read_text()
    for ln in lines:  # the same lines, with a date and a level
        assert ln[9:] in log
    assert "INFO    running sphere with random" in log and "8 trials (8 ok" in log


def test_quiet_and_a_resume_that_appends_to_run_log(tmp_path, capsys):
    run = tmp_path / "run"
    # --quiet (here before the sub-command): no progress on stderr, the summary stays
    assert main(["--quiet", *_run(tmp_path, "--run-dir", str(run), budget=4)]) == 0
    out, err = capsys.readouterr()
    assert err == "" and "4 trials (4 ok" in out
    first = (run / "run.log").read_text()
    assert len(re.findall(r"INFO    trial \d+ ok", first)) == 4 and "DEBUG" not in first  # info by default
    assert main(["run", "--resume", str(run), "--budget", "6", "--quiet"]) == 0
    assert capsys.readouterr().err == "vprsearch: warning: budget raised from 4 to 6 new evaluations\n"
    log = (run / "run.log").read_text()
    assert log.startswith(first) and "resuming sphere" in log[len(first) :]
    assert "WARNING budget raised from 4 to 6" in log
    assert [int(n) for n in re.findall(r"INFO    trial (\d+) ok", log)] == list(range(6))


def test_log_levels(tmp_path, capsys):
    # --log-level warning: no start line, no progress; a warning (grid search on a space
    # larger than its budget) on the console and in run.log
    run = tmp_path / "g"
    argv = ["run", "--space", str(SPHERE), "--optimizer", "grid", "--budget", "3", "--run-dir", str(run)]
    assert main([*argv, "--log-level", "WARNING"]) == 0
    err = capsys.readouterr().err
    assert err.startswith("vprsearch: warning: ") and "grid" in err and "trial 0" not in err
    log = (run / "run.log").read_text()
    assert "WARNING" in log and "INFO    trial 0 ok" in log
    # --log-level debug: what each trial was, in run.log and on stderr
    assert main(_run(tmp_path, "--run-dir", str(tmp_path / "d"), "--log-level", "debug", budget=2)) == 0
    err = capsys.readouterr().err
    assert "DEBUG   trial 0: params {'x0':" in (tmp_path / "d" / "run.log").read_text() and "trial 1: params" in err
    # every sub-command takes both flags, before or after its name
    assert main(["optimizers", "--quiet", "--log-level", "error"]) == 0
    with pytest.raises(SystemExit) as e:
        main(["optimizers", "--log-level", "loud"])
    assert e.value.code == 2 and "invalid choice: 'loud'" in capsys.readouterr().err


def _space() -> Space:
    return Space.from_dict({"name": "s", "objective": {}, "params": {"x": {"type": "float", "low": 0, "high": 1}}})


def _scored(params, seed=0):
    v = float(params["x"])
    return {"value": v, "value_ci": [v - 0.05, v + 0.05]}


def test_fast_trials_are_folded_and_every_trial_is_counted(tmp_path, caplog):
    """A run of cheap trials writes LINE_BURST lines, then folds the rest: no trial is lost."""
    study = Study(_space(), "random", budget=200, objective=_scored, run_dir=tmp_path / "r", plots=False)
    with caplog.at_level(logging.INFO, logger=PROGRESS_LOGGER):
        study.run()
    lines = [r.getMessage() for r in caplog.records if r.name == PROGRESS_LOGGER]
    single = [int(m.group(1)) for ln in lines if (m := re.match(r"trial (\d+) ok  value ", ln))]
    folded = [tuple(map(int, m.groups())) for ln in lines if (m := re.match(r"trials (\d+)-(\d+): (\d+) finished", ln))]
    assert single[:LINE_BURST] == list(range(LINE_BURST))
    assert len(lines) < 100 and len(single) + sum(n for _, _, n in folded) == 200
    assert "value 0.0" not in lines[0]  # the score is shown with its interval: "value 0.x [lo, hi]"
    assert re.search(r"value \S+ \[\S+, \S+\]", lines[0])
    assert lines[-1].startswith("study s with random, seed 0: 200 evaluations")
    assert (tmp_path / "r" / "run.log").read_text().count("\n") == len(lines)


def test_the_heartbeat_names_the_running_trials_and_the_longest(monkeypatch, caplog):
    clock = [1000.0]
    monkeypatch.setattr(progress_mod.time, "monotonic", lambda: clock[0])
    study = Study(_space(), "random", budget=10, objective=_scored, progress="lines")
    bar = study._make_progress()
    assert bar is not None and bar.bar is None  # lines, no tqdm bar
    with caplog.at_level(logging.INFO, logger=PROGRESS_LOGGER):
        bar.refresh({3: None, 4: None})  # two trials start at t = 1000
        clock[0] += 30
        bar.refresh({3: None, 4: None, 5: None})  # a third at 1030
        assert not caplog.records  # nothing for 30 s: no heartbeat yet
        clock[0] += 31
        bar.refresh({3: None, 4: None, 5: None})
        clock[0] += 10
        bar.refresh({3: None, 4: None, 5: None})  # 10 s after a heartbeat: none
    msgs = [r.getMessage() for r in caplog.records]
    assert len(msgs) == 1 and msgs[0].startswith("3 trials running, longest 1 min 01 s (trial 3) | 0/10 done")
    assert caplog.records[0].console is True  # progress="lines": on the console too
    bar.finish()


def test_the_texts():
    assert [duration(s) for s in (0.04, 9.95, 42, 245, 7620)] == ["0.0 s", "9.9 s", "42 s", "4 min 05 s", "2 h 07 min"]
    assert heartbeat_text({7: 245.0, 2: 12.0}) == "2 trials running, longest 4 min 05 s (trial 7)"
    assert heartbeat_text({1: 3.0}) == "1 trial running, longest 3.0 s (trial 1)"


def test_replay_tells_each_optimizer_and_seed_and_when_it_is_done(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(logs, "STAGE_DELAY", 0.0)  # the start line at once, not after 5 s
    table = Path(__file__).resolve().parents[1] / "search_spaces" / "tables" / "forestsnet_grid.json"
    argv = ["replay", "--table", str(table), "--optimizers", "random", "--seeds", "2", "--budget", "5"]
    assert main([*argv, "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert re.search(rf"replay of random x 2 seeds on {re.escape(str(table))} \.\.\. \(\S+ s so far\)$", err[0])
    assert [ln[9:].split(":")[0] for ln in err[1:3]] == [
        "study forestsnet_grid with random, seed 0",
        "study forestsnet_grid with random, seed 1",
    ]
    assert re.search(r"replay of random x 2 seeds on .*: done in \S+ s$", err[-1])
    assert main([*argv, "--out", str(tmp_path / "b"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(logs, "STAGE_DELAY", 60.0)  # a step shorter than the delay: no line of its own
    assert main([*argv, "--out", str(tmp_path / "c"), "--seeds", "1"]) == 0
    err = capsys.readouterr().err
    assert "seed 0: 5 evaluations" in err and "replay of" not in err


def test_a_multi_fidelity_run_counts_its_budget_in_epochs(tmp_path, caplog):
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from fidelity_objectives import curve
    from test_fidelity_live import space

    study = Study(space("asha"), "random", budget=6, objective=curve, run_dir=tmp_path / "f", plots=False)
    with caplog.at_level(logging.INFO, logger=PROGRESS_LOGGER):
        study.run()
    lines = [r.getMessage() for r in caplog.records if r.name == PROGRESS_LOGGER and r.getMessage().startswith("trial")]
    assert any(" pruned  value " in ln for ln in lines) and any(" ok  value " in ln for ln in lines)
    last = re.search(r"\| (\d+) trials, (\d+)/(\d+) epochs, ", lines[-1])
    assert last and int(last.group(1)) == study.n_evaluations and int(last.group(3)) == study.epochs.total


def test_the_bar_of_a_multi_fidelity_run_counts_epochs_and_no_pruned_trial_as_failed(capsys):
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from fidelity_objectives import curve
    from test_fidelity_live import space

    Study(space("asha"), "random", budget=6, objective=curve, plots=False, progress=True).run()
    last = capsys.readouterr().err.replace("\r", "\n").strip().splitlines()[-1]
    assert "54/54" in last and "epoch" in last and "failed=0" in last  # was 21/6 trials, failed=23


def _slow(params, seed=0):
    import time

    time.sleep(0.005)  # so that the two studies below overlap
    return float(params["x"])


def test_two_studies_at_once_keep_to_their_own_run_log(tmp_path):
    import threading

    def space(name: str) -> Space:
        return Space.from_dict({"name": name, "objective": {}, "params": {"x": {"type": "float", "low": 0, "high": 1}}})

    def drive(name: str) -> None:  # a study is made and driven in its own thread (its journal is)
        Study(space(name), "random", budget=20, objective=_slow, run_dir=tmp_path / name, plots=False).run()

    threads = [threading.Thread(target=drive, args=(n,)) for n in ("a", "b")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for name, other in (("a", "b"), ("b", "a")):
        log = (tmp_path / name / "run.log").read_text()
        assert f"study {name} with random" in log and f"study {other} with" not in log
        assert len(re.findall(r"INFO    trial \d+ ok", log)) == 20
