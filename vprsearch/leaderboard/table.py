"""The terminal table of a leaderboard (``vprsearch leaderboard``) and its number formats.

A header with the run, its counts, the best trial and what is known about how far
it can be trusted (split sizes, the raw-pixel baseline, the trials it cannot be told
apart from), then one row per trial in leaderboard order. Scores are shown with
their 95 % intervals where the trials carry them (``0.353 [0.28, 0.43]``), a score
averaged over seed repeats as ``mean ± SD (n=N)``, a saturated BCR marked ``*``.
"""

from __future__ import annotations

import math
from decimal import ROUND_CEILING, ROUND_FLOOR, Decimal
from typing import Any

from .rank import repeat_spread
from .values import _count, _finite, _interval, _metrics, _saturated

# shown beside the score and the tiebreak when the trials carry them
_EXTRA_COLUMNS = ("bcr", "recall@1", "mae")


# ------------------------------------------------------------------ numbers
def _fmt(v: Any, width: int = 0) -> str:
    """``v`` as a cell: None as ``-``, a float to 6 significant digits, right-aligned to ``width``."""
    if v is None:
        s = "-"
    elif isinstance(v, float):
        s = f"{v:.6g}"
    else:
        s = str(v)
    return s.rjust(width) if width else s


def _params_text(params: dict, limit: int = 70) -> str:
    """``k=v k=v ...``, cut to ``limit`` characters with ``...``."""
    s = " ".join(f"{k}={_fmt(v) if isinstance(v, float) else v}" for k, v in params.items())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _short(v: float, digits: int) -> str:
    """``v`` to ``digits`` significant digits in fixed-point (0.300, 4.67, 920), never exponent form."""
    if v == 0 or not math.isfinite(v):
        return f"{v:g}"
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(v))))
    return f"{v:.{decimals}f}"


def _outward(v: float, digits: int, up: bool) -> str:
    """``v`` to ``digits`` significant digits rounded away from the interval's inside:
    a lower bound down (floor), an upper bound up (ceiling), in decimal arithmetic on
    the shortest repr (so 0.43 stays 0.43, not 0.44 from 0.43000000000000005)."""
    if v == 0 or not math.isfinite(v):
        return f"{v:g}"
    decimals = digits - 1 - math.floor(math.log10(abs(v)))
    q = Decimal(repr(v)).quantize(Decimal(1).scaleb(-decimals), rounding=ROUND_CEILING if up else ROUND_FLOOR)
    return f"{q:f}"


def format_interval(value: Any, ci: Any = None) -> str:
    """``0.353 [0.28, 0.43]``: a value (3 significant digits) and its 95 % interval (2);
    a value without an interval as before (6 significant digits), None as ``-``.

    A value inside its interval is printed inside it: a bound that rounding to the
    nearest would put on the wrong side of the printed value is rounded outward instead
    (``9.048 [8.21, 9.048]`` is ``9.05 [8.2, 9.1]``, not ``9.05 [8.2, 9.0]``). Why that
    is enough: a bound has no more decimals than the value unless it is a decade smaller,
    and a bound rounded outward lies on the value's grid, so rounding the value to its
    nearest grid point cannot cross it. A value truly outside its interval (a percentile
    bootstrap's can be) stays outside."""
    v = _finite(value)
    if v is None:
        return _fmt(value)
    iv = _interval({"x_ci": ci}, "x")
    if iv is None:
        return _fmt(value)
    text, lo, hi = _short(v, 3), _short(iv[0], 2), _short(iv[1], 2)
    shown = float(text)
    if iv[0] <= v and float(lo) > shown:
        lo = _outward(iv[0], 2, up=False)
    if v <= iv[1] and float(hi) < shown:
        hi = _outward(iv[1], 2, up=True)
    return f"{text} [{lo}, {hi}]"


def format_mean_sd(mean: float, sd: float, n: int, ci: Any = None) -> str:
    """``0.510 ± 0.089 (n=3)``: a mean over n seeded runs and their sample SD (2
    significant digits), the mean to the SD's last decimal; with an interval,
    ``0.353 [0.28, 0.43] ± 0.021 (n=3)`` (:func:`format_interval`)."""
    if _interval({"x_ci": ci}, "x") is not None:
        head = format_interval(mean, ci)
    elif sd > 0:
        head = f"{mean:.{max(0, 1 - math.floor(math.log10(sd)))}f}"
    else:
        head = _fmt(float(mean))
    return f"{head} ± {_short(sd, 2)} (n={n})"


def _cell(t: dict, key: str | None, score: str, tiebreak: str | None) -> str:
    """A table cell: ``key``'s value (the trial's value / tiebreak_value for the score /
    tiebreak, else ``metrics[key]``) with its interval, for a score averaged over seed
    repeats ``± SD (n=N)``, and for a saturated BCR ``*``."""
    m = _metrics(t)
    if key == score:
        v = t["value"]
    elif key == tiebreak:
        v = t["tiebreak_value"]
    else:
        v = m.get(key)
    spread = repeat_spread(m) if key == score and _finite(v) is not None else None
    if spread is not None:
        text = format_mean_sd(v, spread["sd"], spread["n"], m.get(f"{key}_ci"))
    else:
        text = format_interval(v, m.get(f"{key}_ci"))
    if key == "bcr" and _saturated(m):
        text += "*"
    return text


# ------------------------------------------------------------------ header
def _repeats_line(run: dict) -> str | None:
    """'objective.repeats N: ...' when the run scores every trial over N seeded runs."""
    obj = run.get("objective")
    n = _count(obj.get("repeats")) if isinstance(obj, dict) else None
    if n is None or n < 2:
        return None
    return (
        f"objective.repeats {n}: each trial's {run['score']} is the mean of {n} runs with "
        f"their own seeds, shown ± its sample SD"
    )


def _splits_text(splits: Any) -> str | None:
    """'splits: train N images, val Q queries / D database, ...' from ``run.splits``."""
    if not isinstance(splits, dict) or not splits:
        return None
    parts = []
    if "train_images" in splits:
        parts.append(f"train {splits['train_images']} images")
    for sec in ("val", "test"):
        q, d = splits.get(f"{sec}_queries"), splits.get(f"{sec}_database")
        if q is not None or d is not None:
            parts.append(f"{sec} {_fmt(q)} queries / {_fmt(d)} database")
    return "splits: " + ", ".join(parts) if parts else None


def _baseline_line(trials: list) -> str | None:
    """'raw pixels recall@1 X on validation; median trial Y (k of n above)', when recorded."""
    rows = [_metrics(t) for t in trials if isinstance(t, dict) and t.get("status") == "ok"]
    found = [(_finite(m.get("recall@1")), _finite(m.get("raw_pixels_recall_at_1"))) for m in rows]
    pairs = [(r, b) for r, b in found if r is not None and b is not None]
    if not pairs:
        return None
    base = pairs[0][1]
    recalls = sorted(r for r, _ in pairs)
    median = (
        recalls[len(recalls) // 2]
        if len(recalls) % 2
        else 0.5 * (recalls[len(recalls) // 2 - 1] + recalls[len(recalls) // 2])
    )
    above = sum(r > b for r, b in pairs)
    return (
        f"raw-pixel baseline recall@1 {base:.3f} on the same validation split; median trial "
        f"{median:.3f}, {above} of {len(pairs)} trials above it"
    )


def _run_lines(run: dict, counts: dict) -> list[str]:
    """The run, its score and tiebreak, its counts, and (where known) its repeats and splits."""
    lines = [
        f"run {run['name']}  space {run['space']['name']}  optimizer {run['optimizer']['name']}"
        f"  seed {run['seed']}  budget {run['budget']}",
        f"score {run['score']} ({run['direction']})  tiebreak {run.get('tiebreak') or '-'}"
        "  (recalls are fractions of queries, 0-1; [lo, hi]: 95 % intervals)",
        "trials {trials}: ok {ok}, failed {failed}, timeout {timeout}, pruned {pruned}, "
        "repeats {repeats}, retries {retries}, running {running}".format(**counts),
    ]
    return lines + [extra for extra in (_repeats_line(run), _splits_text(run.get("splits"))) if extra]


def _best_line(best: dict | None, score: str, tb_name: str | None) -> str:
    """'best: trial N  score=...  tiebreak=...', its test Recall@1 and val-to-test gap, its params."""
    if best is None:
        return "best: none yet"
    line = (
        f"best: trial {best['number']}  {score}={_cell(best, score, score, tb_name)}"
        f"  {tb_name or 'tiebreak'}={_cell(best, tb_name, score, tb_name)}"
    )
    test = _metrics(best).get("test")
    if isinstance(test, dict) and _finite(test.get("recall@1")) is not None:
        line += f"  test recall@1={format_interval(test['recall@1'], test.get('recall@1_ci'))}"
    gap = _finite(best.get("val_to_test_gap"))
    if gap is not None:
        line += f"  val-to-test gap {gap:+.3f}"
    return line + f"  {_params_text(best['params'], 200)}"


def _indistinguishable_line(same: Any) -> str | None:
    """'top N trials indistinguishable at 95 % (#a, #b): ...' when more than the best is."""
    if not (isinstance(same, dict) and isinstance(same.get("n"), int) and same["n"] > 1):
        return None
    numbers = ", ".join(f"#{n}" for n in same.get("trials", []))
    return f"top {same['n']} trials indistinguishable at 95 % ({numbers}): {same.get('reason', '')}"


# ------------------------------------------------------------------ rows
def _score_columns(shown: list[dict], score: str, tb_name: str | None) -> tuple[list[str], list[int], list[list[str]]]:
    """The score columns of the rows shown: their names, widths and cells."""
    cols = [score] + ([tb_name] if tb_name else [])
    cols += [k for k in _EXTRA_COLUMNS if k not in cols and any(k in _metrics(t) for t in shown)]
    cells = [[_cell(t, k, score, tb_name) for k in cols] for t in shown]
    widths = [max([10, len(k[:18])] + [len(row[j]) for row in cells]) for j, k in enumerate(cols)]
    if not tb_name:  # the old layout: an empty tiebreak column
        cols, widths, cells = cols + ["tiebreak"], widths + [10], [row + ["-"] for row in cells]
    return cols, widths, cells


def _trial_rows(shown: list[dict], score: str, tb_name: str | None) -> tuple[list[str], bool]:
    """The column head, its rule and one line per trial shown; and whether a saturated BCR is among them."""
    cols, widths, cells = _score_columns(shown, score, tb_name)
    head = (
        f"{'rank':>4} {'trial':>5} "
        + " ".join(f"{k[:18]:>{w}}" for k, w in zip(cols, widths))
        + f" {'status':<12} {'seconds':>8}  params"
    )
    lines = ["", head, "-" * len(head)]
    rank, saturated = 0, False
    for t, row in zip(shown, cells):
        if t["repeat_of"] is not None:
            r = "="  # a repeat shares its original's score and takes no rank
        elif t["status"] == "ok" and t["value"] is not None:
            rank += 1
            r = str(rank)
        else:
            r = "-"
        saturated = saturated or any(x.endswith("*") for x in row)
        status = t["status"] if t["repeat_of"] is None else f"{t['status']} =#{t['repeat_of']}"
        lines.append(
            f"{r:>4} {t['number']:>5} "
            + " ".join(x.rjust(w) for x, w in zip(row, widths))
            + f" {status:<12} {t['seconds']:>8.2f}  {_params_text(t['params'])}"
        )
    return lines, saturated


def _fidelity_lines(fid: Any, score: str, top: int) -> list[str]:
    """A multi-fidelity run's scheduler summary and its first ``top`` pruned trials, apart."""
    if not isinstance(fid, dict):
        return []
    lines = [
        "",
        f"fidelity {fid.get('scheduler')}: rungs {fid.get('rungs')} epochs, "
        f"{fid.get('epochs_trained')} epochs trained; {fid.get('complete')} complete, "
        f"{len(fid.get('pruned') or [])} pruned (ranked apart, by last rung, then score)",
    ]
    for r in (fid.get("pruned") or [])[:top]:
        lines.append(
            f"  pruned trial {r['number']:>5} at {r['epochs']} epochs (rung {r['rung']}): {score}={_fmt(r['value'])}"
        )
    return lines


def format_table(lb: dict, top: int = 10) -> str:
    """A terminal table of the ``top`` first trials, under a header with run, counts, best.

    Recall@1, BCR and MAE are shown with their 95 % intervals where the trials carry
    them (``0.353 [0.28, 0.43]``), a score averaged over seed repeats with its sample
    SD (``0.353 ± 0.021 (n=3)``), a saturated BCR is marked ``*``; the header gives the
    repeats, the split sizes, the best's val-to-test gap and, when the top trials are
    indistinguishable, which ones (``top_indistinguishable``).
    """
    run = lb["run"]
    score, tb_name, top = run["score"], run.get("tiebreak"), max(0, int(top))
    lines = _run_lines(run, lb["counts"]) + [_best_line(lb["best"], score, tb_name)]
    lines += [x for x in (_baseline_line(lb["trials"]), _indistinguishable_line(lb.get("top_indistinguishable"))) if x]
    rows, saturated = _trial_rows(lb["trials"][:top], score, tb_name)
    lines += rows
    rest = len(lb["trials"]) - top
    if rest > 0:
        lines.append(f"... {rest} more trial{'s' if rest > 1 else ''}")
    lines += _fidelity_lines(lb.get("fidelity"), score, top)
    if saturated:
        lines.append(
            f"* saturated BCR: within noise of (or better than) its full-precision twin; "
            f"ranked by {tb_name or 'the tiebreak'}"
        )
    return "\n".join(lines)
