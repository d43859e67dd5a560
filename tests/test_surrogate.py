"""vprsearch surrogate and replay --surrogate: fitted to synthetic runs of a known function
with seed noise (a Sobol' design, its first 12 points with two more seeds, as the Nordland
design is built), held out, saved without pickle, loaded and checked, replayed."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.stats import qmc
from test_compare import _trial, write_leaderboard

from vprsearch.cli import main
from vprsearch.replay.runner import OptimizerSpec
from vprsearch.replay.surrogate import models as surrogate_models
from vprsearch.replay.surrogate.data import SurrogateError, read_rows
from vprsearch.replay.surrogate.fit import build_surrogate, load_surrogate, noise_ceiling, save_surrogate
from vprsearch.replay.surrogate.replay import simulate_surrogate, surrogate_objective
from vprsearch.space.core import Space

SD = 0.05  # the seed noise of the synthetic trials
FIT = {"trees": 40, "restarts": 0}
LIGHT = {**FIT, "repeats": 2}
SPACE = {
    "name": "synth",
    "objective": {"function": "sphere"},  # any objective: only the space is read
    "params": {
        "lr": {"type": "float", "low": 1e-3, "high": 1e-1, "log": True},
        "batch_size": {"type": "int", "low": 16, "high": 128, "log": True},
        "depth": {"type": "categorical", "choices": [18, 34]},
        "mixer_layers": {"type": "int", "low": 1, "high": 8},
    },
}


def truth(p: dict) -> float:
    """Best at lr = 1e-2 (interior), batch 32, depth 34, L 8; a range of about 2."""
    lr, b = math.log10(p["lr"]), math.log2(p["batch_size"])
    return -((lr + 2.0) ** 2) - 0.5 * ((b - 5) / 2) ** 2 + 0.3 * (p["depth"] == 34) + 0.05 * p["mixer_layers"]


def _runs(tmp, space: Space, n: int = 32, repeats: int = 12) -> list[str]:
    """design-s0 (n Sobol points) and s1, s2 (its first ``repeats`` points, other noise)."""
    U = qmc.Sobol(space.dim, scramble=True, seed=0).random(n)
    configs = [space.decode(u) for u in U]
    dirs = []
    for s, k in ((0, n), (1, repeats), (2, repeats)):
        rng = np.random.default_rng(100 + s)
        trials = []
        for i, p in enumerate(configs[:k]):
            t = _trial(i, truth(p) + SD * float(rng.standard_normal()), 2.0, params=p)
            t["seed"] = 1000 * s + i
            trials.append(t)
        d = write_leaderboard(
            tmp / f"design-s{s}", optimizer="sobol", seed=s, trials=trials, direction="maximize",
            fingerprint=space.fingerprint(), space_name=space.name, space=space,
        )  # fmt: skip
        dirs.append(str(d))
    return dirs


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sur")
    space = Space.from_dict(SPACE)
    runs = _runs(tmp, space)
    doc = build_surrogate(runs, holdout=0.25, seed=0, effort=LIGHT)
    path = save_surrogate(doc, tmp / "synth_surrogate.json")
    return tmp, runs, doc, path


def test_held_out_configurations_are_predicted_and_the_noise_is_measured(fitted):
    _, _, doc, _ = fitted
    v = doc["validation"]
    assert v["configs"] == 8 and v["spearman"] >= 0.8, v  # 8 of 32 configurations held out
    assert v["ci95"][0] <= v["spearman"] <= v["ci95"][1]
    assert v["spearman"] <= v["noise_ceiling"]["range95"][1]  # no model beats the truth by much
    assert v["rmse_means"] < 0.25  # range of the truth ~2
    held = {json.dumps(c, sort_keys=True) for c in v["held_out"]}
    fit_x = {tuple(x) for x in doc["checksum"]["X"]}
    space = Space.from_dict(SPACE)
    assert not any(tuple(space.encode(json.loads(h))) in fit_x for h in held)  # never used to fit
    nz = doc["noise"]
    assert nz["configs"] == 12 and nz["seeds"] == 36 and nz["dof"] == 24
    assert 0.6 * SD < nz["pooled_sd"] < 1.5 * SD
    assert set(doc["cv"]) == {"gp", "warped_gp", "forest", "ensemble"} and doc["kept"]["kind"] in doc["cv"]
    assert all(len(c["spearman_repeats"]) == 2 for c in doc["cv"].values())
    bt = doc["best_trial"]["parameters"]["lr"]
    assert bt["position"] == "interior" and 3e-3 < bt["value"] < 3e-2
    o = doc["optimum"]
    assert abs(math.log10(o["params"]["lr"]) + 2) < 0.35 and o["params"]["depth"] == 34
    assert o["range"]["min"] < o["value"] == o["range"]["max"] or o["value"] >= o["range"]["max"]


def test_the_noise_ceiling_is_what_a_perfect_surrogate_could_score():
    means = np.linspace(0.0, 1.0, 16)  # spread SD 0.31
    ones = np.ones(16)
    quiet = noise_ceiling(means, ones, 0.01, seed=0)
    assert quiet is not None and quiet["median"] > 0.99  # noise 3 % of the spread: the order shows
    loud = noise_ceiling(means, ones, 0.3, seed=0)
    assert loud is not None and 0.2 < loud["median"] < 0.85 and loud["range95"][0] < loud["median"]
    assert loud["noise_share"] == pytest.approx(0.09 / np.var(means, ddof=1))
    three = noise_ceiling(means, 3 * ones, 0.3, seed=0)  # three seeds a mean: a third of the variance
    assert three is not None and three["median"] > loud["median"]
    assert noise_ceiling(means, ones, 0.3, seed=0) == loud  # seeded
    assert noise_ceiling(means, ones, 5.0, seed=0)["median"] == 0.0  # all noise: nothing to rank
    assert noise_ceiling(means, ones, None, seed=0) is None and noise_ceiling(means[:2], ones[:2], 0.1, 0) is None


def test_the_file_round_trips_without_pickle_to_its_checksum(fitted):
    _, _, doc, path = fitted
    raw = json.loads(path.read_text())
    assert raw["format"] == "vprsearch-surrogate" and raw["version"] == 1
    assert {"runs", "created", "versions", "holdout", "seed"} <= set(raw["provenance"])
    sur = load_surrogate(path)
    X = np.asarray(raw["checksum"]["X"])
    got = np.array([sur.predict(sur.space.decode(x)) for x in X[:5]])
    assert np.max(np.abs(got - np.asarray(raw["checksum"]["predictions"][:5]))) <= 1e-9
    assert sur.noise_sd == pytest.approx(doc["noise"]["pooled_sd"])


@pytest.mark.parametrize("kind", surrogate_models.SURROGATE_KINDS)
def test_each_kind_rebuilds_from_its_arrays_exactly(kind):
    rng = np.random.default_rng(0)
    X, y = rng.random((30, 3)), rng.random(30)
    model = surrogate_models.fit_model(kind, X, y, 0, **FIT)
    pred = surrogate_models.load_predictor(json.loads(json.dumps(surrogate_models.export_model(kind, model, y))))
    Z = rng.random((50, 3))
    assert np.max(np.abs(pred(Z) - model.predict(Z))) <= 1e-9


def _damage(path, tmp, edit, name):
    raw = json.loads(path.read_text())
    edit(raw)
    out = tmp / name
    out.write_text(json.dumps(raw))
    return out


def test_damaged_files_are_one_line_errors_naming_the_file(fitted):
    tmp, _, _, path = fitted
    cut = tmp / "cut.json"
    cut.write_text(path.read_text()[:500])
    cases = {
        cut: "not valid JSON",
        _damage(path, tmp, lambda r: r.update(format="other"), "fmt.json"): "format must be",
        _damage(path, tmp, lambda r: r.update(version=9), "ver.json"): "version 9",
        _damage(path, tmp, lambda r: r["checksum"]["predictions"].__setitem__(0, 5.0), "sum.json"): "checksum",
        _damage(path, tmp, lambda r: r["model"].update(kind="pickle"), "kind.json"): "model: damaged",
        _damage(path, tmp, lambda r: r.pop("noise"), "noise.json"): "lacks ['noise']",
    }
    for f, what in cases.items():
        with pytest.raises(SurrogateError) as e:
            load_surrogate(f)
        assert what in str(e.value) and str(f) in str(e.value) and "\n" not in str(e.value)


def test_a_forest_with_a_cyclic_node_is_refused():
    rng = np.random.default_rng(0)
    X, y = rng.random((20, 2)), rng.random(20)
    m = surrogate_models.export_model("forest", surrogate_models.fit_model("forest", X, y, 0, trees=2), y)
    m["trees"][0]["children_left"][0] = 0  # a node that is its own child would never end
    with pytest.raises(ValueError, match="invalid node 0"):
        surrogate_models.load_predictor(m)


def test_runs_of_different_spaces_are_refused_naming_them(fitted, tmp_path):
    _, runs, _, _ = fitted
    other = Space.from_dict({**SPACE, "name": "other"})
    d = _runs(tmp_path, other, n=8, repeats=1)[0]
    with pytest.raises(SurrogateError, match="different spaces") as e:
        read_rows([runs[0], d])
    assert runs[0] in str(e.value) and d in str(e.value)


def test_replay_spends_the_budget_and_repeats_itself_with_its_seed(fitted):
    _, _, _, path = fitted
    sur = load_surrogate(path)
    for spec in (OptimizerSpec("random"), OptimizerSpec("grid", {"order": "shuffled"}), OptimizerSpec("roa")):
        run = simulate_surrogate(sur, spec, 0, 12)
        assert run.evaluations == 12 and len(run.regret) == 12, (spec.label, run.evaluations)
        assert run.final_regret == pytest.approx(sur.regret(run.final_params)) and run.final_regret > -1e-6
    a, b, c = (simulate_surrogate(sur, OptimizerSpec("random"), s, 8) for s in (3, 3, 4))
    assert a.regret == b.regret and a.final_params == b.final_params and a.regret != c.regret
    obj = surrogate_objective(sur)
    p = sur.space.decode([0.5] * sur.space.dim)
    draws = np.array([obj(p, seed=s)[sur.score] for s in range(400)])
    assert obj(p, seed=7) == obj(p, seed=7) and obj(p, seed=7)["surrogate_mean"] == sur.predict(p)
    assert abs(draws.mean() - sur.predict(p)) < 4 * sur.noise_sd / 20 and draws.std() == pytest.approx(
        sur.noise_sd, rel=0.15
    )


def test_cli_builds_and_replays_on_the_surrogate(fitted, tmp_path, capsys, monkeypatch):
    _, runs, _, _ = fitted
    monkeypatch.setattr(surrogate_models, "FOREST_TREES", 40)
    monkeypatch.setattr(surrogate_models, "GP_RESTARTS", 0)
    f = tmp_path / "s.json"
    assert main(["surrogate", *runs, "--out", str(f), "--holdout", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "held out: 6 configurations" in out and "lr " in out and "(interior)" in out and f"written to {f}" in out
    assert json.loads(f.read_text())["provenance"]["command"].startswith("vprsearch ")
    rep_dir = tmp_path / "rep"
    args = ["replay", "--surrogate", str(f), "--optimizers", "random,sobol", "--budget", "6", "--seeds", "3"]
    assert main([*args, "--steps", "200", "--out", str(rep_dir)]) == 0
    rep = json.loads((rep_dir / "replay.json").read_text())
    assert rep["benchmark"]["label"] == "benchmark: surrogate (continuous)"
    assert [o["evaluations"]["min"] for o in rep["optimizers"]] == [6, 6]
    assert rep["rope"]["source"] == "seed noise (pooled SD)"
    assert "benchmark: surrogate (continuous)" in (rep_dir / "replay.md").read_text()
    with pytest.raises(SystemExit):  # one benchmark at a time: argparse refuses both
        main(["replay", "--surrogate", str(f), "--table", "x", "--budget", "3"])
    assert "not allowed with argument" in capsys.readouterr().err


def test_normal_scores_are_the_ranks_inverse_normal_and_the_warp_returns_the_scores():
    z = surrogate_models.normal_scores(np.array([3.0, 1.0, 2.0, 2.0]))
    # ranks 4, 1, 2.5, 2.5 of n = 4: Phi^-1(4/5), Phi^-1(1/5), Phi^-1(2.5/5) = 0
    assert z == pytest.approx([0.8416212, -0.8416212, 0.0, 0.0], abs=1e-6)
    y = np.array([0.1, 0.5, 0.3, 0.3, 0.45])
    zs = surrogate_models.normal_scores(y)
    order = np.argsort(zs)
    back = surrogate_models.unwarp(zs, zs[order], y[order])
    assert back == pytest.approx(y)  # every training score comes back exactly
    assert surrogate_models.unwarp(np.array([-9.0, 9.0]), zs[order], y[order]) == pytest.approx([0.1, 0.5])


def test_the_warped_gp_is_not_pulled_by_collapses_a_plain_gp_follows():
    """A smooth peak with three collapsed trials (the training failures of a real design):
    the warped GP ranks clean test points closer to the truth than the plain GP."""
    rng = np.random.default_rng(4)
    truth = lambda X: 0.5 - 0.3 * ((X[:, 0] - 0.45) ** 2 + (X[:, 1] - 0.55) ** 2)  # noqa: E731
    X = rng.random((60, 2))
    y = truth(X) + 0.01 * rng.standard_normal(60)
    y[np.argsort(-X[:, 0])[:3]] = 0.05  # three collapses at the high edge, among good neighbours
    Z = rng.random((200, 2))
    plain = surrogate_models.fit_model("gp", X, y, 0, **FIT).predict(Z)
    warped = surrogate_models.fit_model("warped_gp", X, y, 0, **FIT).predict(Z)
    rho = lambda p: surrogate_models._spearman(p, truth(Z))  # noqa: E731
    assert rho(warped) > rho(plain) + 0.02, (rho(warped), rho(plain))
    assert y.min() <= warped.min() and warped.max() <= y.max()  # never outside what was observed


def test_the_ensemble_is_the_mean_of_its_members():
    rng = np.random.default_rng(1)
    X, y = rng.random((30, 3)), rng.random(30)
    Z = rng.random((10, 3))
    ens = surrogate_models.fit_model("ensemble", X, y, 0, **FIT).predict(Z)
    parts = [surrogate_models.fit_model(k, X, y, 0, **FIT).predict(Z) for k in ("warped_gp", "forest")]
    assert ens == pytest.approx((parts[0] + parts[1]) / 2, abs=1e-12)


def test_the_validation_repeated_over_hold_out_splits_starts_with_the_files_own(fitted):
    """Split 0 of the nested repetition is the file's own hold-out draw, chosen and fitted
    the same way, so its held-out Spearman is the file's; every split names its choice."""
    _, runs, doc, _ = fitted
    rep = build_surrogate(runs, holdout=0.25, seed=0, effort=LIGHT, splits=2)["validation"]["repeated"]
    assert rep["splits"] == 2 and [x["split"] for x in rep["lines"]] == [0, 1]
    first = rep["lines"][0]
    assert first["kept"] == doc["kept"]["kind"]
    assert first["chosen"] == pytest.approx(doc["validation"]["spearman"], abs=1e-9)
    assert sum(rep["kept"].values()) == 2 and set(rep["per_kind"]) == set(doc["cv"])
    c = rep["chosen"]
    assert c["min"] <= c["q1"] <= c["median"] <= c["q3"] <= c["max"]
    assert c["median"] == pytest.approx(np.median([x["chosen"] for x in rep["lines"]]))


def test_bad_splits_is_one_line_naming_the_flag(tmp_path, capsys):
    assert main(["surrogate", str(tmp_path), "--out", str(tmp_path / "s.json"), "--splits", "-1"]) == 2
    err = capsys.readouterr().err
    assert "--splits -1: must be an integer >= 0" in err and "Traceback" not in err


def test_a_run_on_a_narrower_copy_of_the_space_adds_design_points(fitted, tmp_path):
    """Design points added where they are needed (lr 0.03..0.1, L 5..8): their trials are
    read on the first run's space; a wider range, another type or another setting is refused."""
    _, runs, _, _ = fitted
    narrow = {**SPACE, "params": {**SPACE["params"], "lr": {"type": "float", "low": 3e-2, "high": 1e-1, "log": True},
                                  "mixer_layers": {"type": "int", "low": 5, "high": 8}}}  # fmt: skip
    d = _runs(tmp_path / "narrow", Space.from_dict(narrow), n=8, repeats=1)[0]
    base, both = read_rows(runs[:1]), read_rows([runs[0], d])
    assert both.y.size == base.y.size + 8 and both.space.fingerprint() == base.space.fingerprint()
    added = both.X[base.y.size :]
    space = Space.from_dict(SPACE)
    assert np.all(
        added[:, 0] >= space.encode({"lr": 3e-2, "batch_size": 16, "depth": 18, "mixer_layers": 5})[0] - 1e-12
    )
    for params, x in zip(both.configs[len(base.configs) :], added):
        assert x == pytest.approx(space.encode(params))  # on the first run's cube, not the narrow one's
    with pytest.raises(SurrogateError, match=r"lr range \[0.001, 0.1\] is not inside \[0.03, 0.1\]"):
        read_rows([d, runs[0]])  # the wider run second: not a narrower copy of the first
    for change, what in (
        ({"mixer_layers": {"type": "float", "low": 5, "high": 8}}, "mixer_layers is float"),
        ({"depth": {"type": "categorical", "choices": [18, 50]}}, r"depth has choices \[50\]"),
    ):
        other = _runs(tmp_path / what[:5], Space.from_dict({**SPACE, "params": {**SPACE["params"], **change}}), 8, 1)
        with pytest.raises(SurrogateError, match=what):
            read_rows([runs[0], other[0]])
    fixed = _runs(tmp_path / "obj", Space.from_dict({**SPACE, "objective": {"function": "rastrigin"}}), 8, 1)
    with pytest.raises(SurrogateError, match="they differ in objective"):
        read_rows([runs[0], fixed[0]])


def test_a_run_that_trains_design_points_again_is_read_as_more_seeds(fitted, tmp_path):
    """A run of one-choice categoricals at a design point's values (other seeds of it, as
    ``collapse*-s1``) is that configuration's seeds; a choice outside the range is refused."""
    _, runs, _, _ = fitted
    base = read_rows(runs[:1])
    p = base.configs[20]
    point = {n: {"type": "categorical", "choices": [v]} for n, v in p.items()}
    d = _runs(tmp_path / "again", Space.from_dict({**SPACE, "params": point}), n=1, repeats=1)[0]
    both = read_rows([runs[0], d])
    assert len(both.configs) == len(base.configs) and both.y.size == base.y.size + 1
    assert int(np.sum(both.groups == 20)) == 2 and both.X[-1] == pytest.approx(both.X[both.groups == 20][0])
    off = {**point, "mixer_layers": {"type": "categorical", "choices": [9]}}
    far = _runs(tmp_path / "far", Space.from_dict({**SPACE, "params": off}), n=1, repeats=1)[0]
    with pytest.raises(SurrogateError, match=r"mixer_layers has choices \[9\] outside the first run's int \[1, 8\]"):
        read_rows([runs[0], far])


def test_a_hurdle_file_loads_and_replays(fitted, tmp_path):
    """The hurdle is an available kind: a file holding one loads to its checksum and replays."""
    _, runs, doc, _ = fitted
    rows = read_rows(runs)
    model = surrogate_models.fit_model("hurdle", rows.X, rows.y, 0, **FIT)
    X = np.asarray(doc["checksum"]["X"])
    hurdle = {
        **doc,
        "model": surrogate_models.export_model("hurdle", model, rows.y),
        "checksum": {"X": X.tolist(), "predictions": model.predict(X).tolist()},
    }
    sur = load_surrogate(save_surrogate(hurdle, tmp_path / "hurdle.json"))
    p = sur.space.decode([0.3] * sur.space.dim)
    assert sur.predict(p) == pytest.approx(float(model.predict(sur.space.encode(p)[None, :])[0]), abs=1e-9)
    run = simulate_surrogate(sur, OptimizerSpec("random"), 0, 8)
    assert run.evaluations == 8 and len(run.regret) == 8


def test_the_cv_chooses_among_the_kinds_it_is_given(tmp_path, capsys):
    rng = np.random.default_rng(6)
    X, y, groups = rng.random((20, 2)), rng.random(20), np.arange(20)
    assert surrogate_models.CANDIDATES == ("gp", "warped_gp", "forest", "ensemble")  # hurdle: not by default
    cv = surrogate_models.cross_validate(X, y, groups, 0, repeats=1, kinds=("hurdle", "warped_gp"), **FIT)
    assert list(cv) == ["warped_gp", "hurdle"] and surrogate_models.choose(cv) in cv
    assert main(["surrogate", str(tmp_path), "--out", str(tmp_path / "s.json"), "--kinds", "gp,bogus"]) == 2
    err = capsys.readouterr().err
    assert "--kinds: surrogate kinds ['gp', 'bogus']" in err and "Traceback" not in err
