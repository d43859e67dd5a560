"""report.html without a browser: escaping, one self-contained file, the sections in
order, the finish hook, the size of a 300-trial page, and the comparison page."""

from __future__ import annotations

import json
import re

from report_runs import PAYLOADS, hostile_run, vpr_run

from vprsearch.cli import main
from vprsearch.report import REPORT_FILE, write_report
from vprsearch.report.comparison import render_comparison
from vprsearch.report.html import json_script
from vprsearch.space.core import Space
from vprsearch.study import Study


def _self_contained(text: str) -> None:
    """Nothing to fetch: every src is a data: URI, no link, no URL anywhere."""
    assert not re.search(r"https?://|<link\b|@import|url\(", text)
    assert all(s.startswith("data:") for s in re.findall(r'\bsrc="([^"]*)"', text))


def test_json_script_escapes_what_could_close_it():
    data = {"a": "</script><b>&"}
    out = json_script("d", data)
    assert out == '<script type="application/json" id="d">{"a":"\\u003c/script\\u003e\\u003cb\\u003e\\u0026"}</script>'
    assert json.loads(out[out.index(">") + 1 : -len("</script>")]) == data


def test_payloads_are_escaped_everywhere(tmp_path):
    text = write_report(hostile_run(tmp_path)).read_text()
    for p in PAYLOADS.values():
        assert p not in text  # not as markup, not inside the JSON either
    assert "&lt;script&gt;document.title=&#x27;pwned-name&#x27;&lt;/script&gt;" in text
    assert text.count("<script") == 2  # the page's JSON and its sort script, nothing else
    _self_contained(text)


def test_the_page_puts_the_answer_first_and_has_every_section(tmp_path):
    run = vpr_run(tmp_path, n=12, fidelity=True)
    assert main(["report", str(run)]) == 0
    text = (run / REPORT_FILE).read_text()
    order = [text.index(s) for s in ('id="answer"', "Baselines", 'id="trials"', 'id="fig-score"', 'id="pruned"')]
    assert order == sorted(order)
    for s in ('id="fig-parallel"', 'id="fig-pareto"', 'id="fig-curves"', 'id="fig-pr"', "id=space", "id=command"):
        assert s in text
    best = json.loads((run / "leaderboard.json").read_text())["best"]
    assert f'<tr id="trial-{best["number"]}" data-n="{best["number"]}" class="best">' in text
    assert "full-precision twin (depth=18)" in text and "0.410 [0.34, 0.48]" in text
    assert (
        f"vprsearch run --space {run / 'space.yaml'} --optimizer random --opt scramble=true --budget 12 --seed 3"
        in text
    )
    _self_contained(text)


def test_every_run_with_plots_writes_its_page(tmp_path):
    space = Space.from_dict(
        {"name": "s", "objective": {"function": "sphere"}, "params": {"x": {"type": "float", "low": 0, "high": 1}}}
    )
    Study(space, "random", budget=4, objective=lambda p: p["x"], run_dir=tmp_path / "run").run()
    text = (tmp_path / "run" / REPORT_FILE).read_text()
    assert "Best: trial" in text and 'id="fig-score"' in text and (tmp_path / "run" / "plots" / "score.png").is_file()


def test_a_300_trial_page_stays_under_2_mb(tmp_path):
    run = vpr_run(tmp_path, n=300)
    size = write_report(run).stat().st_size
    assert 100_000 < size < 2_000_000, size


def test_the_comparison_page_shows_warnings_first_and_escapes_names():
    rep = {
        "schema_version": 1,
        "created": "2026-01-01",
        "space": {"name": "sp<b>", "fingerprint": "f"},
        "score": "value",
        "direction": "minimize",
        "runs": [{}, {}],
        "target": {"value": 1.0, "source": "default"},
        "rope": {"value": 0.1, "source": "default"},
        "anytime": {"trials": {"grid": [1, 2], "curves": {"roa": {"median": [3, 2], "q25": [3, 1], "q75": [4, 2]}}}},
        "optimizers": [
            {
                "name": "<img src=x onerror=alert(1)>",
                "n_runs": 2,
                "final": {"median": 2.0, "q25": 1.5, "q75": 2.5, "mean": 2.0, "sd": 0.5},
                "reach": {"n_reached": 1, "fraction": 0.5, "median_trials": 2, "median_seconds": 0.1},
                "failures": {"failed": 0, "timeout": 1, "repeats": 0},
                "final_rank": 1.0,
            }
        ],
        "bayes": {"pairwise": [], "plackett_luce": None},
        "warnings": ["unequal budgets: 10 vs 12"],
    }
    text = render_comparison(rep)
    assert text.index("unequal budgets") < text.index('id="optimizers"')
    assert "<img src=x" not in text and "&lt;img src=x onerror=alert(1)&gt;" in text
    assert "1.5–2.5" in text and 'id="fig-anytime"' in text
    _self_contained(text)


def test_a_replay_report_gets_its_table():
    opt = {
        "name": "random",
        "runs": 3,
        "evaluations": {"median": 10},
        "reach": {"n_reached": 2, "fraction": 2 / 3, "trials_median": 4, "trials_q25": 3, "trials_q75": 5},
        "final_regret": {"median": 0.0, "q25": 0.0, "q75": 0.1, "mean": 0.03, "se": 0.03},
        "final_within_noise": 0.67,
        "anytime_regret_median": [0.5, 0.2, 0.0],
    }
    rep = {"schema": "vprsearch-replay-report", "table": {"space": "t"}, "budget": 10, "seeds": 3}
    rep |= {"budget_notes": ["budget 10 is larger"], "optimizers": [opt], "bayes": {"pairwise": []}, "warnings": []}
    text = render_comparison(rep)
    assert "Replay on t" in text and "2/3" in text and "4 (3–5)" in text and "budget 10 is larger" in text


def test_a_large_run_page_is_capped_and_says_so(tmp_path, monkeypatch):
    # 10^5-trial runs: the table keeps the leaderboard's first rows, the parallel plot
    # the best and a sample, each saying so; caps lowered here so the test stays small
    from vprsearch.report import figures, run_page

    monkeypatch.setattr(run_page, "MAX_TABLE_ROWS", 20)
    monkeypatch.setattr(figures, "MAX_PARALLEL_LINES", 25)
    run = vpr_run(tmp_path, n=60)
    text = write_report(run).read_text()
    assert "The first 20 of 60 trials in leaderboard order" in text
    assert len(re.findall(r'<tr id="trial-\d+"', text)) == 20
    board = json.loads((run / "leaderboard.json").read_text())
    first = [t["number"] for t in board["trials"][:20]]
    assert [int(n) for n in re.findall(r'<tr id="trial-(\d+)"', text)] == first


def test_drawn_trials_keep_the_best_and_a_seeded_sample():
    from vprsearch.report.figures import drawn_trials

    trials = [{"number": i, "status": "ok", "value": float(i % 50)} for i in range(200)]
    kept = drawn_trials(trials, 40, "maximize")
    assert len(kept) == 40 and kept == sorted(kept, key=lambda t: t["number"])
    best8 = sorted(trials, key=lambda t: -t["value"])[:8]  # the best fifth of the cap, always drawn
    assert all(t in kept for t in best8)
    assert kept == drawn_trials(trials, 40, "maximize")  # seeded: the same page twice
    assert drawn_trials(trials[:30], 40, "maximize") == trials[:30]


def test_a_swept_twin_shows_the_lr_its_sweep_chose():
    # mode: sweep keeps the lrs tried with their recall; the page names the one kept
    from vprsearch.report.collect import _twin_lr

    sweep = {"sweep": [{"lr": 0.003, "recall@1": 0.33}, {"lr": 0.01, "recall@1": 0.38}, {"lr": 0.03, "recall@1": 0.2}]}
    assert _twin_lr(sweep) == "lr 0.01 (best of the sweep 0.003, 0.01, 0.03)"
    assert _twin_lr({"config": {"lr": 0.001}, **sweep}) == "lr 0.001"  # a fixed lr is the lr
    assert _twin_lr({}) == "lr ?"
