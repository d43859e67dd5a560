"""The trials table (vprsearch/leaderboard/trials.py, load_run): one row per trial whose values are
the leaderboard's, round-tripped through CSV, JSON, pandas and Parquet."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys

import pytest
from report_runs import vpr_run

import vprsearch
from vprsearch.cli import main
from vprsearch.leaderboard.trials import TrialsTableError, trial_row, write_trials
from vprsearch.leaderboard.values import LeaderboardError


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return vpr_run(tmp_path_factory.mktemp("runs"), n=12)


def _expected(t: dict) -> dict:
    """What a row must hold for trial ``t``: its own values, flattened by hand."""
    out = {"number": t["number"], "status": t["status"], "value": t["value"], "seconds": t["seconds"]}
    out |= {f"params.{k}": v for k, v in t["params"].items()}
    m = t["metrics"]
    if m:
        lo, hi = m["recall@1_ci"]
        out |= {"metrics.recall@1": m["recall@1"], "metrics.recall@1_ci_lo": lo, "metrics.recall@1_ci_hi": hi}
        out |= {
            "metrics.test.recall@1": m["test"]["recall@1"],
            "metrics.precision_at_recall.100": m["precision_at_recall"]["100"],
        }
        out |= {"metrics.val_curve": m["val_curve"], "metrics.size_mib": m["size_mib"]}
    return out


def test_every_row_holds_the_leaderboards_values(run):
    lb = json.loads((run / "leaderboard.json").read_text())
    rows = vprsearch.load_run(run).rows()
    assert [r["number"] for r in rows] == list(range(12))
    by_number = {t["number"]: t for t in lb["trials"]}
    for r in rows:
        exp = _expected(by_number[r["number"]])
        assert {k: r.get(k) for k in exp} == exp
    # rank: leaderboard order over the scored trials, none for the failure and the repeat
    ranked = [t["number"] for t in lb["trials"] if t["status"] == "ok" and t["repeat_of"] is None]
    assert {r["number"]: r["rank"] for r in rows if r["rank"]} == {n: i + 1 for i, n in enumerate(ranked)}
    assert rows[2]["rank"] is None and rows[2]["reason"] == "ValueError: diverged" and rows[4]["rank"] is None


def test_a_hand_made_trial_flattens_as_documented():
    t = {
        "number": 7,
        "status": "ok",
        "value": 0.5,
        "params": {"a": "x"},
        "metrics": {"b_ci": [0.1, 0.9], "n": {"k": 1}},
    }
    row = trial_row(t, rank=3)
    assert row["rank"] == 3 and row["params.a"] == "x" and row["metrics.n.k"] == 1
    assert (row["metrics.b_ci_lo"], row["metrics.b_ci_hi"]) == (0.1, 0.9) and "metrics.b_ci" not in row


def test_csv_and_json_round_trip_exactly(run, tmp_path):
    rows = vprsearch.load_run(run).rows()
    back = list(csv.DictReader(io.StringIO(write_trials(rows, "csv"))))
    for r, b in zip(rows, back, strict=True):
        for k, v in r.items():
            if isinstance(v, float):
                assert float(b[k]) == v, k  # full precision: the same float back
            elif isinstance(v, list):
                assert json.loads(b[k]) == v
            elif v is None:
                assert b[k] == ""
    assert main(["trials", str(run), "--format", "json", "--out", str(tmp_path / "t.json")]) == 0
    assert json.loads((tmp_path / "t.json").read_text()) == json.loads(json.dumps(rows))


def test_dataframe_and_parquet(run, tmp_path):
    pd = pytest.importorskip("pandas", reason="pandas is optional (pip install 'vprsearch[pandas]')")
    records = vprsearch.load_run(run)
    df = records.to_dataframe()
    assert list(df.columns) == records.columns() and len(df) == 12
    lb = json.loads((run / "leaderboard.json").read_text())
    for t in lb["trials"]:
        row = df[df["number"] == t["number"]].iloc[0]
        assert row["params.lr"] == t["params"]["lr"]
        if t["status"] == "ok":
            assert row["metrics.recall@1"] == t["metrics"]["recall@1"] and row["value"] == t["value"]
    pytest.importorskip("pyarrow", reason="Parquet needs pyarrow (pip install 'vprsearch[pandas]')")
    out = tmp_path / "t.parquet"
    assert main(["trials", str(run), "--format", "parquet", "--out", str(out)]) == 0
    back = pd.read_parquet(out)
    assert back["metrics.recall@1"].tolist()[:2] == df["metrics.recall@1"].tolist()[:2]
    assert json.loads(back["metrics.val_curve"][0]) == df["metrics.val_curve"][0]


def test_bad_input_is_one_line(tmp_path, capsys):
    with pytest.raises(LeaderboardError, match="has no leaderboard.json"):
        vprsearch.load_run(tmp_path)
    with pytest.raises(TrialsTableError, match="expected one of csv, json, parquet"):
        write_trials([], "xlsx")
    assert main(["trials", str(tmp_path / "nope")]) == 2
    assert "run folder not found" in capsys.readouterr().err


def test_load_run_imports_no_model_code(run):
    code = f"import sys, vprsearch; vprsearch.load_run({str(run)!r}).rows(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr
