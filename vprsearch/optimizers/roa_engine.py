"""Remora Optimization Algorithm (ROA): Jia, Peng & Lang 2021, Expert Systems with
Applications 185:115665, as the authors' MATLAB code runs it (written out below).

One engine, two drivers:

* :class:`ROAEngine` — pure numpy, in an arbitrary box ``[lb, ub]^d``, written as an
  explicit state machine. It always holds one *pending batch* of points to evaluate
  (``engine.pending`` [m, d]); ``engine.tell(losses [m])`` consumes the losses, advances
  the procedure and prepares the next batch (phase ``"done"``: an empty batch).
* :func:`roa_minimize` runs the engine directly on a function (the reference figures;
  the origin-centred Sphere reaches ~1e-300, which the unit cube cannot represent).
* :class:`ROA` (``@register_optimizer("roa")``) runs the SAME engine in its frame
  (``centered``: box [-1, 1]^d, u = (z + 1)/2; ``unit``: box [0, 1]^d, u = z).

The procedure (N agents, T iterations, rand ~ U(0,1), randn ~ N(0,1)), roadl-vprsi §3.2
Eqs. 7-16 read as the authors' MATLAB code::

    init: X ~ U(box)^N; X_prev ~ U(box)^N (independent); H_i = round(rand)
    each iteration t = 1..T:
      (a) X = clamp(X); f_i = f(X_i); update best
      (b) per agent: WOA (H_i = 0): b = -(1 + t/T); a = (b - 1)*rand + 1
                                     V = |best - X_i| e^a cos(2 pi a) + best
                     SFO (H_i = 1): k = random agent; V = best - (rand(d)(best + X_k)/2 - X_k)
          V' = V + (V - X_prev_i) randn
          f(V') < f(V): X_i = V', H_i = round(rand)
          else: a1 = 2 - 2t/T; A = 2 a1 rand - a1; X_i = V - A (V - 0.1 best)
      X_prev = X

Where the MATLAB procedure departs from the seed paper's Eqs. 7-16, the code says so
in a ``DEVIATION (Eq. n)`` comment with the paper's form. The options below are the
framework's departures from the MATLAB procedure (docs/architecture.md, "ROA"):

* ``update``: ``synchronous`` (default) draws all V, V' of an iteration from the same
  population (one parallel batch of 2N points, whole-population array ops);
  ``sequential`` is the original agent-by-agent in-place order (batches of 2 points:
  V_i and V'_i), in which later agents see earlier agents' new X and, with
  ``best: all_evaluations``, the best moved by earlier agents' evaluations.
* ``clamp``: ``before_eval`` (default) clamps V before V' is built from it, and V', so
  every evaluated point lies in the box and the arithmetic goes on with the evaluated
  points; ``original`` evaluates V and V' unclamped (only (a) clamps X). In the
  :class:`ROA` optimizer the candidate's unit-cube x is then the clipped point, while
  the engine keeps the unclamped arithmetic (and the loss of the clipped point).
* ``best``: ``all_evaluations`` (default) moves the best on every evaluated point;
  ``original`` moves it only in step (a).

Evaluations: the *original mode* (``clamp`` and ``best`` both ``original``) re-evaluates
every X in (a), as the authors' code does: exactly 3 evaluations per agent per
iteration (3NT in all), so the reference figures count what the paper counts. Every
other mode evaluates in (a) only the X whose loss the engine does not know: the
rejected agents' host-feeding points X_i = V - A(V - 0.1 best) (and, with
``clamp: original``, an accepted V' that (a)'s clamp moved); an accepted V' is already
evaluated. That is 2-3 evaluations per agent per iteration (about 2.7).

Random draws come in the MATLAB code's order: init X (N x d), X_prev (N x d), H (N);
sequential, per agent: ``r1 = rand`` (for A), then WOA ``rand`` (a) or SFO ``k`` then
``rand(d)``, then ``randn``; after the two evaluations, only if V' won, one ``rand``
(the new H). Synchronous draws the same quantities per iteration as whole arrays, in
the same order: rand(N) (r1), rand(N) (a), integers(N) [N] (k), rand(N, d), randn(N),
then rand(N) (H coins) after the evaluations; an agent uses only the draws of its
branch. ``round(rand)`` is MATLAB's round (half away from zero): ``rand >= 0.5``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .base import OptimizerError

__all__ = ["BESTS", "CLAMPS", "FRAMES", "UPDATES", "ROAEngine", "ROAResult", "roa_minimize"]

UPDATES = ("synchronous", "sequential")
CLAMPS = ("before_eval", "original")
BESTS = ("all_evaluations", "original")
FRAMES = ("centered", "unit")
REMORA_FACTOR = 0.1  # C of Eq. 16, fixed to 0.1 in ROA


def _choice(name: str, value: Any, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise OptimizerError(f"roa: option {name}={value!r} is not allowed; allowed: {list(allowed)}")
    return value


def _int_at_least(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise OptimizerError(f"roa: option {name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _enc(v: float) -> float | str | None:
    """A float for JSON: NaN -> None, +-inf -> "inf"/"-inf"."""
    v = float(v)
    return None if math.isnan(v) else (v if math.isfinite(v) else str(v))


def _dec(v: float | str | None) -> float:
    return math.nan if v is None else float(v)


class ROAEngine:
    """The ROA procedure as a state machine in the box ``[lb, ub]^d``.

    State: ``phase`` ("a": evaluate X, "b": evaluate V and V', "done"), ``t`` (1..T),
    ``i`` (current agent, sequential only), ``X``/``X_prev`` [N, d], ``H`` [N] (0 WOA,
    1 SFO), ``fX`` [N] (loss of X_i, NaN while unknown), ``V``/``Vp`` [N, d] of the
    current step (b) with ``R1`` [N] (the rand of A, drawn before V), ``best_x`` [d] / ``best_f``, the pending batch ``pending`` [m, d]
    (with ``pending_agents`` [m] in phase "a") and ``n_evals``. ``draws`` holds the last
    random draws (for tests). ``rng`` is used for every random choice, in MATLAB order.

    ``final_eval``: after iteration T also evaluate the last population (one more
    phase "a"); the original (False) ends after step (b) of iteration T.
    """

    def __init__(
        self,
        lb: np.ndarray | float,
        ub: np.ndarray | float,
        n_agents: int,
        iterations: int,
        rng: np.random.Generator,
        *,
        dim: int | None = None,
        update: str = "synchronous",
        clamp: str = "before_eval",
        best: str = "all_evaluations",
        final_eval: bool = False,
    ):
        lb_a, ub_a = np.atleast_1d(np.asarray(lb, float)), np.atleast_1d(np.asarray(ub, float))
        if dim is not None:
            lb_a, ub_a = np.broadcast_to(lb_a, (dim,)).copy(), np.broadcast_to(ub_a, (dim,)).copy()
        if lb_a.shape != ub_a.shape or lb_a.ndim != 1:
            raise ValueError(
                f"roa: lb {lb_a.shape} and ub {ub_a.shape} must be vectors of the same length (or scalars with dim=)"
            )
        if not np.all(lb_a < ub_a):
            raise ValueError(f"roa: need lb < ub in every dimension, got lb={lb_a}, ub={ub_a}")
        self.lb, self.ub = lb_a, ub_a  # [d]
        self.dim = d = lb_a.shape[0]
        self.N = N = _int_at_least("n_agents", n_agents, 4)
        self.T = _int_at_least("iterations", iterations, 1)
        self.update = _choice("update", update, UPDATES)
        self.clamp = _choice("clamp", clamp, CLAMPS)
        self.best_mode = _choice("best", best, BESTS)
        self.final_eval = bool(final_eval)
        # The original re-evaluates every X in (a); only the full original mode keeps that.
        self.reevaluate = self.clamp == "original" and self.best_mode == "original"
        self.rng = rng
        span = ub_a - lb_a
        self.X = lb_a + rng.random((N, d)) * span  # [N, d]
        # DEVIATION (Eq. 8): the paper's V' = V + randn (V - X_i(t)) uses X_prev_i here,
        # the position at the end of the previous iteration (X_prev = X after step (b),
        # before (a)'s clamp); at t = 1 the MATLAB code draws it as a second,
        # independent population. randn is one scalar per agent.
        self.X_prev = lb_a + rng.random((N, d)) * span  # [N, d]
        self.H = (rng.random(N) >= 0.5).astype(np.int64)  # [N], round(rand)
        self.fX = np.full(N, np.nan)  # [N]
        self.V = np.zeros((N, d))
        self.Vp = np.zeros((N, d))
        self.R1 = np.zeros(N)  # [N], the rand of A, drawn in (b)
        self.best_x: np.ndarray | None = None
        self.best_f = math.inf
        self.t, self.i, self.phase = 1, 0, "a"
        # the schedules' clock t/T is (t - t0)/span: 0 and T, until an extension (extend)
        self.t0, self.span = 0, self.T
        self.n_evals = 0
        self.draws: dict[str, Any] = {}
        self.pending = np.zeros((0, d))
        self.pending_agents = np.zeros(0, dtype=np.int64)
        self._prepare()

    # ----------------------------------------------------------------- public
    @property
    def done(self) -> bool:
        return self.phase == "done"

    def extend(self, iterations: int) -> None:
        """Continue a done engine for k = ``iterations`` more: a restart, T -> T + k.

        A restart keeps N and the best (point and loss) and draws a fresh population:
        X, X_prev ~ U(box), H = round(rand), in that order from the engine's rng; the
        segment begins with its step (a). The schedules restart their decline on the
        segment's own clock: t/T becomes j/k for its iterations j = 0..k-1, so
        a1 = 2 - 2j/k (Eq. 15) goes from 2 down to 2/k and b = -(1 + j/k) (Eq. 12)
        from -1 (a segment of one iteration, when a few asks are left, is a
        full-width one, not a1 = 0).

        Why a restart, not a continuation: by iteration T the population has
        contracted onto the best (a1 -> 0 makes host feeding X = V), so going on with
        it proposes the same configurations again, which on a discrete space are free
        repeats that never spend the budget. Measured on a 48-point grid, budget 16,
        6 modes x 3 seeds: continuing with a stretched schedule (a1 = 2 - 2t/(T + k))
        reached 9-16 distinct evaluations (16 in 2 of 18 runs), the others stopped by
        the study's cap on repeats (5x the budget in asks); continuing with the
        restarted decline above, 11-16 (16 in 10 of 18); a restart, 16 in all 18. Restarting once converged while budget is left is
        what restart strategies do (Auger & Hansen 2005, IEEE CEC, "A restart CMA
        evolution strategy with increasing population size"); the kept best steers
        the fresh population's WOA and SFO moves from the first iteration on.
        """
        if self.phase != "done":
            raise RuntimeError(f"roa: only a done engine can be extended (phase {self.phase!r})")
        k = _int_at_least("iterations", iterations, 1)
        self.t0, self.span = self.t, k  # the segment's first iteration is t (= T + 1)
        self.T = self.t + k - 1
        span = self.ub - self.lb
        self.X = self.lb + self.rng.random((self.N, self.dim)) * span
        self.X_prev = self.lb + self.rng.random((self.N, self.dim)) * span
        self.H = (self.rng.random(self.N) >= 0.5).astype(np.int64)
        self.fX = np.full(self.N, np.nan)
        self.phase = "a"
        self._prepare()

    def tell(self, losses: np.ndarray | list[float]) -> None:
        """Losses [m] of ``pending`` (same order); advances and prepares the next batch.

        NaN losses count as +inf (worse than every finite loss).
        """
        f = np.asarray(losses, dtype=float).reshape(-1)
        if self.phase == "done":
            raise RuntimeError("roa: the engine is done; nothing is pending")
        if f.shape[0] != self.pending.shape[0]:
            raise ValueError(f"roa: got {f.shape[0]} losses for {self.pending.shape[0]} pending points")
        if np.isnan(f).any():
            f = np.where(np.isnan(f), np.inf, f)
        self.n_evals += f.shape[0]
        if self.phase == "a":
            self.fX[self.pending_agents] = f
            self._finish_a()
        elif self.update == "synchronous":
            self._finish_b_all(f[0::2], f[1::2], f)
        else:
            self._finish_b_one(float(f[0]), float(f[1]))
        self._prepare()

    # ------------------------------------------------------------ the phases
    def _prepare(self) -> None:
        """Build the pending batch of the current phase (skipping an empty step (a))."""
        while True:
            if self.phase == "done":
                self.pending = np.zeros((0, self.dim))
                self.pending_agents = np.zeros(0, dtype=np.int64)
                return
            if self.phase == "a":
                Xc = np.clip(self.X, self.lb, self.ub)
                moved = np.any(Xc != self.X, axis=1)  # [N]
                self.fX[moved] = np.nan  # a clamped point is a new point
                self.X = Xc
                need = np.arange(self.N) if self.reevaluate else np.flatnonzero(np.isnan(self.fX))
                if need.size == 0:  # every X already evaluated
                    self._finish_a()
                    continue
                self.pending_agents = need
                self.pending = self.X[need].copy()
                return
            if self.update == "synchronous":
                self._propose_all()
                # [2N, d], agent-major: V_1, V'_1, V_2, V'_2, ...
                self.pending = np.stack([self.V, self.Vp], axis=1).reshape(2 * self.N, self.dim)
            else:
                self.pending = self._propose_one(self.i)  # [2, d]: V_i, V'_i
            self.pending_agents = np.zeros(0, dtype=np.int64)
            return

    def _update_best(self, x: np.ndarray, f: np.ndarray) -> None:
        """Strict improvement, first minimum wins (MATLAB's `if fitness < Leader_score`)."""
        k = int(np.argmin(f))
        if self.best_x is None or f[k] < self.best_f:
            self.best_f, self.best_x = float(f[k]), x[k].copy()

    def _finish_a(self) -> None:
        self._update_best(self.X, self.fX)  # both best modes move the best here
        self.phase = "done" if self.t > self.T else "b"

    def _propose_all(self) -> None:
        """Step (b), synchronous: V [N, d] and V' [N, d] from the same population."""
        # t/T on the segment's clock: (t - t0)/span, which is t/T until an extension
        N, d, t, T, rng = self.N, self.dim, self.t - self.t0, self.span, self.rng
        best, X = self.best_x, self.X  # [d], [N, d]
        r1 = rng.random(N)  # [N], for A (Eq. 14)
        b = -(1.0 + t / T)  # Eq. 12
        # DEVIATION (Eq. 11): a = (b - 1) rand + 1 is uniform on [b, 1] (the paper says
        # "between -2 and 1"); one scalar per agent, as in the MATLAB code.
        a = (b - 1.0) * rng.random(N) + 1.0  # [N]
        k = rng.integers(N, size=N)  # [N], may equal i
        r = rng.random((N, d))  # [N, d], rand per dimension
        n = rng.standard_normal(N)  # [N], one randn per agent
        woa = self.H == 0  # [N]
        # Eqs. 9-10 (WOA): V = D e^a cos(2 pi a) + best, D = |best - X_i|
        v_woa = np.abs(best - X) * (np.exp(a) * np.cos(2 * np.pi * a))[:, None] + best
        # DEVIATION (Eq. 7): the paper's V = X_best - (rand (X_best + X_rand)/2 - X_rand)
        # has one scalar rand; here rand(d), one per dimension, and X_rand = X_k with k
        # uniform over all agents (i included).
        Xk = X[k]  # [N, d]
        v_sfo = best - (r * (best + Xk) / 2.0 - Xk)
        V = np.where(woa[:, None], v_woa, v_sfo)  # [N, d]
        if self.clamp == "before_eval":
            V = np.clip(V, self.lb, self.ub)
        # Eq. 8: V' = V + randn (V - X_prev_i)
        Vp = V + (V - self.X_prev) * n[:, None]
        if self.clamp == "before_eval":
            Vp = np.clip(Vp, self.lb, self.ub)
        self.V, self.Vp = V, Vp
        self.R1 = r1
        self.draws = {"r1": r1, "a": a, "k": k, "r": r, "randn": n}

    def _finish_b_all(self, fV: np.ndarray, fVp: np.ndarray, f: np.ndarray) -> None:
        if self.best_mode == "all_evaluations":
            self._update_best(self.pending, f)
        coin = self.rng.random(self.N)  # [N], new H if V' won
        accept = fVp < fV  # [N]
        # Eq. 15: B = 2(1 - t/T), the MATLAB code's a1 = 2 - 2t/T.
        a1 = 2.0 - 2.0 * (self.t - self.t0) / self.span
        A = 2.0 * a1 * self.R1 - a1  # [N], Eq. 14
        # DEVIATION (Eqs. 13, 16): the paper's X_i = V + A D', D' = V - C X_best(T), is
        # X_i = V - A (V - 0.1 best) here, as in the MATLAB code (A is symmetric about
        # 0, so only the draw-by-draw value changes), and "best" is the current best
        # (with best: all_evaluations it includes this step's V, V'), not X_best(T).
        best = self.best_x
        assert best is not None  # step (a) sets the best before any step (b)
        feed = self.V - A[:, None] * (self.V - REMORA_FACTOR * best)
        self.X = np.where(accept[:, None], self.Vp, feed)
        # A fresh coin for an agent whose V' won: it may keep its host.
        self.H = np.where(accept, (coin >= 0.5).astype(np.int64), self.H)
        self.fX = np.where(accept, fVp, np.nan)
        self.draws.update({"coin": coin, "A": A, "accept": accept})
        self._end_iteration()

    def _clip(self, x: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(x, self.lb), self.ub)  # np.clip is slower on small arrays

    def _propose_one(self, i: int) -> np.ndarray:
        """Step (b), sequential, agent i: V_i and V'_i [2, d] from the in-place population."""
        rng, best = self.rng, self.best_x
        r1 = self.R1[i] = rng.random()  # for A (Eq. 14)
        if self.H[i] == 0:
            b = -(1.0 + (self.t - self.t0) / self.span)  # Eq. 12
            a = (b - 1.0) * rng.random() + 1.0  # Eq. 11 (uniform on [b, 1])
            v = np.abs(best - self.X[i]) * (math.exp(a) * math.cos(2 * math.pi * a)) + best
            self.draws = {"r1": r1, "a": a}
        else:
            k = int(rng.integers(self.N))
            r = rng.random(self.dim)
            v = best - (r * (best + self.X[k]) / 2.0 - self.X[k])  # Eq. 7
            self.draws = {"r1": r1, "k": k, "r": r}
        if self.clamp == "before_eval":
            v = self._clip(v)
        n = rng.standard_normal()
        vp = v + (v - self.X_prev[i]) * n  # Eq. 8
        if self.clamp == "before_eval":
            vp = self._clip(vp)
        P = np.empty((2, self.dim))
        P[0] = self.V[i] = v
        P[1] = self.Vp[i] = vp
        self.draws["randn"] = n
        return P

    def _finish_b_one(self, fv: float, fvp: float) -> None:
        i = self.i
        if self.best_mode == "all_evaluations":
            j = 1 if fvp < fv else 0
            if min(fv, fvp) < self.best_f:
                self.best_f, self.best_x = min(fv, fvp), self.pending[j].copy()
        a1 = 2.0 - 2.0 * (self.t - self.t0) / self.span  # Eq. 15
        A = 2.0 * a1 * self.R1[i] - a1  # Eq. 14
        accept = fvp < fv
        if accept:
            self.X[i] = self.Vp[i]
            coin = self.rng.random()  # drawn only when V' won
            self.H[i] = int(coin >= 0.5)
            self.fX[i] = fvp
            self.draws["coin"] = coin
        else:
            best = self.best_x
            assert best is not None  # step (a) sets the best before any step (b)
            self.X[i] = self.V[i] - A * (self.V[i] - REMORA_FACTOR * best)  # Eq. 13
            self.fX[i] = np.nan
        self.draws.update({"A": A, "accept": accept})
        self.i += 1
        if self.i == self.N:
            self.i = 0
            self._end_iteration()

    def _end_iteration(self) -> None:
        self.X_prev = self.X.copy()
        self.t += 1
        self.phase = "a" if (self.t <= self.T or self.final_eval) else "done"

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """JSON-able state (the rng is the caller's: save it alongside)."""
        return {
            "lb": self.lb.tolist(),
            "ub": self.ub.tolist(),
            "N": self.N,
            "T": self.T,
            "update": self.update,
            "clamp": self.clamp,
            "best": self.best_mode,
            "final_eval": self.final_eval,
            "phase": self.phase,
            "t": self.t,
            "t0": self.t0,
            "span": self.span,
            "i": self.i,
            "X": self.X.tolist(),
            "X_prev": self.X_prev.tolist(),
            "H": self.H.tolist(),
            "fX": [_enc(v) for v in self.fX],
            "V": self.V.tolist(),
            "Vp": self.Vp.tolist(),
            "R1": self.R1.tolist(),
            "best_x": None if self.best_x is None else self.best_x.tolist(),
            "best_f": _enc(self.best_f),
            "pending": self.pending.tolist(),
            "pending_agents": self.pending_agents.tolist(),
            "n_evals": self.n_evals,
        }

    def load_state_dict(self, s: dict) -> None:
        """Restore a :meth:`state_dict`; N and T are the state's (a run keeps its population).

        A resume with a larger budget would derive another N and T from it; the saved
        run's N and T win, and the optimizer extends T when its budget asks for more.
        """
        if len(s["lb"]) != self.dim:
            raise ValueError(f"roa: state for d={len(s['lb'])} cannot be loaded into d={self.dim}")
        self.N, self.T = int(s["N"]), int(s["T"])
        self.lb, self.ub = np.array(s["lb"], float), np.array(s["ub"], float)
        self.update, self.clamp, self.best_mode = s["update"], s["clamp"], s["best"]
        self.reevaluate = self.clamp == "original" and self.best_mode == "original"
        self.final_eval = s["final_eval"]
        self.phase, self.t, self.i = s["phase"], s["t"], s["i"]
        # states saved before extensions existed have neither: the clock was t/T
        self.t0, self.span = int(s.get("t0", 0)), int(s.get("span", self.T))
        d = self.dim
        self.X = np.array(s["X"], float).reshape(self.N, d)
        self.X_prev = np.array(s["X_prev"], float).reshape(self.N, d)
        self.H = np.array(s["H"], dtype=np.int64)
        self.fX = np.array([_dec(v) for v in s["fX"]], dtype=float)
        self.V = np.array(s["V"], float).reshape(self.N, d)
        self.Vp = np.array(s["Vp"], float).reshape(self.N, d)
        self.R1 = np.array(s["R1"], float)
        self.best_x = None if s["best_x"] is None else np.array(s["best_x"], float)
        self.best_f = _dec(s["best_f"])
        self.pending = np.array(s["pending"], float).reshape(-1, d)
        self.pending_agents = np.array(s["pending_agents"], dtype=np.int64)
        self.n_evals = s["n_evals"]
        self.draws = {}


# ------------------------------------------------------------ direct driver
@dataclass
class ROAResult:
    """Outcome of :func:`roa_minimize`: best point, its loss, evaluations, best per iteration."""

    x: np.ndarray
    fun: float
    n_evals: int
    curve: list[float] = field(default_factory=list)


def roa_minimize(
    f: Callable[[np.ndarray], Any],
    lb: np.ndarray | float,
    ub: np.ndarray | float,
    n_agents: int = 30,
    iterations: int = 500,
    seed: int | np.random.Generator = 0,
    *,
    dim: int | None = None,
    update: str = "synchronous",
    clamp: str = "before_eval",
    best: str = "all_evaluations",
    vectorized: bool = False,
    final_eval: bool = False,
) -> ROAResult:
    """Minimise ``f`` over ``[lb, ub]^d`` with ROA (the engine run directly).

    ``f`` maps a point [d] to a loss, or with ``vectorized=True`` points [m, d] to [m]
    (so its return type depends on the flag: ``Any`` in the annotation).
    ``clamp="original", update="sequential", best="original"`` is the authors' procedure
    (3 N T evaluations). ``curve[t-1]`` is the best loss after iteration t.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    eng = ROAEngine(
        lb, ub, n_agents, iterations, rng, dim=dim, update=update, clamp=clamp, best=best, final_eval=final_eval
    )
    curve: list[float] = []
    t_seen = eng.t
    while not eng.done:
        P = eng.pending  # [m, d]
        losses = f(P) if vectorized else [f(p) for p in P]
        eng.tell(losses)
        if eng.t != t_seen:  # an iteration ended
            t_seen = eng.t
            curve.append(eng.best_f)
    assert eng.best_x is not None  # the first step (a) sets it
    return ROAResult(eng.best_x.copy(), eng.best_f, eng.n_evals, curve)
