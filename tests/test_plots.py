"""Run plots: which files are written, that they are real PNGs, and the helpers' maths."""

from __future__ import annotations

import numpy as np
import pytest

from vprsearch.leaderboard.build import build_leaderboard
from vprsearch.report.plots import _axis_labels, best_so_far, error_bars, pareto_front, plot_run, read_pr_curve

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def meta(objective: dict) -> dict:
    return {
        "name": "run-x",
        "dir": "/tmp/run-x",
        "space": {"name": "s", "fingerprint": "0123456789abcdef", "file": None},
        "objective": objective,
        "optimizer": {"name": "sobol", "options": {}},
        "seed": 0,
        "budget": 10,
        "executor": "serial",
        "workers": 1,
        "versions": {k: None for k in ("vprsearch", "python", "numpy", "torch", "nlopt", "emcee", "faiss", "scipy")},
        "git_commit": None,
        "machine": {"cores": 1, "platform": "p", "hostname": "h"},
        "started": "2024-01-01T00:00:00+00:00",
    }


def base_trial(n: int, x: list[float], params: dict, status="ok", value=None, metrics=None, **over) -> dict:
    t = {
        "number": n,
        "params": params,
        "x": x,
        "seed": n,
        "status": status,
        "value": value,
        "loss": value,
        "metrics": metrics or {},
        "seconds": 0.5 + n,
        "started": None,
        "finished": None,
        "repeat_of": None,
        "retry_of": None,
        "attempts": 1,
        "reason": None,
        "worker": None,
    }
    t.update(over)
    return t


def assert_png(path):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    assert len(data) > 1000, (path, len(data))


def test_function_space_writes_score_and_parallel_only(tmp_path):
    rng = np.random.default_rng(0)
    trials = []
    for n in range(8):
        x = rng.random(3).tolist()
        params = {f"x{j}": round(10 * v - 5, 6) for j, v in enumerate(x)}
        value = float(sum(p * p for p in params.values()))
        status = "failed" if n == 3 else "ok"
        trials.append(base_trial(n, x, params, status, None if status != "ok" else value))
    trials.append(
        base_trial(8, trials[1]["x"], trials[1]["params"], value=trials[1]["value"], repeat_of=1, seconds=0.0)
    )
    trials.append(base_trial(9, [0.5, 0.5, 0.5], {"x0": 0, "x1": 0, "x2": 0}, "running"))
    lb = build_leaderboard(meta({"function": "sphere", "score": "value", "direction": "minimize"}), trials, [])
    paths = plot_run(lb, tmp_path)
    assert [p.name for p in paths] == ["score.png", "parallel.png"]
    for p in paths:
        assert p.parent == tmp_path / "plots"
        assert_png(p)
    # out_dir overrides the folder
    other = plot_run(lb, tmp_path, out_dir=tmp_path / "elsewhere")
    assert all(p.parent == tmp_path / "elsewhere" for p in other)


def vpr_leaderboard(tmp_path, with_csv: bool = True):
    rng = np.random.default_rng(1)
    trials = []
    for n in range(6):
        lr_u, depth_u = float(rng.random()), float(rng.random())
        depth = 18 if depth_u < 0.5 else 34
        recall = 0.4 + 0.1 * n
        size = 0.5 + 0.3 * (n % 3) + (0.4 if depth == 34 else 0.0)
        status = "timeout" if n == 2 else "ok"
        trials.append(
            base_trial(
                n,
                [lr_u, depth_u],
                {"lr": 1e-4 * (1 + 9 * lr_u), "depth": depth},
                status,
                1.0 if status == "ok" else None,
                {"recall@1": recall, "size_mib": size},
            )
        )
    lb = build_leaderboard(
        meta({"model": "forestsnet", "score": "bcr", "direction": "maximize", "tiebreak": "recall@1"}), trials, []
    )
    assert lb["best"]["number"] == 5  # all BCR tie at 1.0, recall@1 decides
    if with_csv:
        d = tmp_path / "trials" / "5"
        d.mkdir(parents=True)
        r = np.linspace(0, 1, 21)
        np.savetxt(
            d / "pr_curve.csv",
            np.column_stack([r, 1 - 0.5 * r**2]),
            delimiter=",",
            header="recall,precision",
            comments="",
        )
    return lb


def test_vpr_run_writes_all_four_plots(tmp_path):
    lb = vpr_leaderboard(tmp_path)
    paths = plot_run(lb, tmp_path)
    assert [p.name for p in paths] == ["score.png", "parallel.png", "pareto.png", "pr_curve.png"]
    for p in paths:
        assert_png(p)


def test_pr_curve_skipped_without_csv(tmp_path):
    lb = vpr_leaderboard(tmp_path, with_csv=False)
    assert [p.name for p in plot_run(lb, tmp_path)] == ["score.png", "parallel.png", "pareto.png"]


def test_read_pr_curve_checks_header(tmp_path):
    good = tmp_path / "good.csv"
    good.write_text("recall,precision\n0.0,1.0\n0.5,0.8\n1.0,0.4\n")
    r, p = read_pr_curve(good)
    np.testing.assert_allclose(r, [0.0, 0.5, 1.0])
    np.testing.assert_allclose(p, [1.0, 0.8, 0.4])
    bad = tmp_path / "bad.csv"
    bad.write_text("r,p\n0,1\n")
    with pytest.raises(ValueError, match="recall"):
        read_pr_curve(bad)


def test_pareto_front_by_hand():
    #            0    1    2    3    4    5
    size = [1.0, 2.0, 2.0, 3.0, 0.5, 4.0]
    recall = [0.5, 0.7, 0.6, 0.65, 0.3, 0.9]
    # 4 (smallest), 0 (better recall), 1 (beats 0; 2 is dominated by 1), 3 dominated by 1, 5
    assert pareto_front(size, recall).tolist() == [4, 0, 1, 5]


def test_best_so_far_both_directions():
    v = np.array([np.nan, 3.0, 1.0, np.nan, 5.0, 2.0])
    np.testing.assert_array_equal(best_so_far(v, "maximize"), [np.nan, 3, 3, 3, 5, 5])
    np.testing.assert_array_equal(best_so_far(v, "minimize"), [np.nan, 3, 1, 1, 1, 1])


def test_categorical_axis_labels_at_mean_position():
    trials = [
        {"x": [0.1], "params": {"depth": 18}},
        {"x": [0.3], "params": {"depth": 18}},
        {"x": [0.8], "params": {"depth": 34}},
    ]
    labels = dict((text, pos) for pos, text in _axis_labels(trials, 0, "depth"))
    assert labels == pytest.approx({"18": 0.2, "34": 0.8})
    floats = [
        {"x": [0.9], "params": {"lr": 0.01}},
        {"x": [0.2], "params": {"lr": 0.001}},
        {"x": [0.5], "params": {"lr": 0.003}},
    ]
    assert _axis_labels(floats, 0, "lr") == [(0.2, "0.001"), (0.9, "0.01")]


# ------------------------------------------------------- intervals (issue 12)
def test_error_bars_by_hand():
    err = error_bars(np.array([0.5, 0.3, np.nan, 0.2]), [(0.4, 0.7), None, (0.1, 0.2), (0.25, 0.3)])
    np.testing.assert_allclose(err, [[0.1, 0.0, 0.0, 0.0], [0.2, 0.0, 0.0, 0.1]])


def _interval_leaderboard() -> dict:
    trials = []
    for n in range(4):
        r1 = 0.30 + 0.02 * n
        metrics = {
            "recall@1": r1,
            "recall@1_ci": [r1 - 0.04, r1 + 0.04],
            "size_mib": 0.5 + 0.2 * n,
            "bcr": 10.0 + n,
            "bcr_ci": [8.0 + n, 13.0 + n],
            "bcr_saturated": n == 3,
        }
        trials.append(
            base_trial(n, [0.2 * n, 0.5], {"lr": 1e-3 * (n + 1), "depth": 18}, value=10.0 + n, metrics=metrics)
        )
    trials.append(
        base_trial(4, [0.9, 0.1], {"lr": 5e-3, "depth": 34}, value=3.0, metrics={"recall@1": 0.2, "size_mib": 0.9})
    )  # an old-style trial: no _ci
    return build_leaderboard(
        meta({"model": "forestsnet", "score": "bcr", "direction": "maximize", "tiebreak": "recall@1"}), trials, []
    )


def _capture_errorbars(monkeypatch) -> dict:
    """Replace plots._save so that each figure's error-bar containers are recorded by file name."""
    from matplotlib.container import ErrorbarContainer

    import vprsearch.report.plots as P

    seen: dict = {}
    real = P._save

    def save(fig, path):
        seen[path.name] = [c for ax in fig.axes for c in ax.containers if isinstance(c, ErrorbarContainer)]
        return real(fig, path)

    monkeypatch.setattr(P, "_save", save)
    return seen


def test_score_and_pareto_plots_draw_the_intervals(tmp_path, monkeypatch):
    seen = _capture_errorbars(monkeypatch)
    paths = plot_run(_interval_leaderboard(), tmp_path)
    for p in paths:
        assert_png(p)
    # score.png: one error bar set per panel, over the 4 trials with bcr_ci (not the old-style one)
    assert len(seen["score.png"]) == 2
    for c in seen["score.png"]:
        segs = c.lines[2][0].get_segments()
        assert len(segs) == 4
        lows = sorted(seg[0][1] for seg in segs)
        np.testing.assert_allclose(lows, [8.0, 9.0, 10.0, 11.0])
    # pareto.png: Recall@1 error bars for the 4 trials with recall@1_ci
    (c,) = seen["pareto.png"]
    segs = c.lines[2][0].get_segments()
    np.testing.assert_allclose(sorted(seg[1][1] - seg[0][1] for seg in segs), [0.08] * 4)


def test_plots_without_intervals_draw_no_error_bars(tmp_path, monkeypatch):
    seen = _capture_errorbars(monkeypatch)
    plot_run(vpr_leaderboard(tmp_path), tmp_path)
    assert seen["score.png"] == [] and seen["pareto.png"] == []
