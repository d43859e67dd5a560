"""``roa`` ``mode: adaptive``: ROA made budget-aware, adaptive, and finished by a local model.

The classic engine (:mod:`.roa_engine`) is kept bit for bit; this is a second engine
with the same face (``pending``, ``tell``, ``best_x``/``best_f``, ``n_evals``,
``state_dict``) on the unit cube. A run is a sequence of *cycles*, each spending a
share of what is left of the budget B:

1. **Space-filling start** — the N agents are a Latin hypercube sample (McKay, Beckman
   & Conover 1979, Technometrics 21(2); scipy's ``qmc.LatinHypercube``) instead of
   U(box)^N: every coordinate's range is covered once per agent, which a small
   population of i.i.d. points leaves to chance (Kazimipour, Li & Qin 2014, IEEE CEC,
   "A review of population initialization techniques for evolutionary algorithms").
2. **ROA iterations, translation-invariant** — the ROA moves (roadl-vprsi Eqs. 7-16)
   are taken with the origin at the cycle's best b, not at the box's centre:
   SFO ``V = b + (1 - r/2)(X_k - b)`` (the original ``(1 - r/2)(b + X_k)`` scales about the
   origin), WOA as in the original (already relative to b), experience attack
   ``V' = V + F randn (V - X_prev)``, host feeding ``X = V - A (V - b)`` (the original
   ``V - A (V - 0.1 b)`` contracts towards the origin). The original's pull to the
   centre is what Kudela (2022, Nature Machine Intelligence 4:1239) measures as centre
   bias; moves that commute with translations behave the same wherever the optimum is
   (Hansen, Ros & Auger 2011, Applied Soft Computing 11(8), "Impacts of invariance in
   search"). Each agent keeps the best of its old position and the points it
   evaluated this iteration (one-to-one greedy selection, Storn & Price 1997, J.
   Global Optimization 11(4)).
3. **Success-history adaptation** — F_i ~ Cauchy(mu_F, 0.1) (redrawn while <= 0, cut at
   1), and mu_F <- (1 - c) mu_F + c mean_L(S_F), the Lehmer mean of the F that made V'
   beat V, c = 0.1 (JADE: Zhang & Sanderson 2009, IEEE TEC 13(5)); the host choice
   (SFO vs WOA) is drawn per agent with a probability learnt from each host's success
   rate, p <- (1 - c) p + c s_SFO / (s_SFO + s_WOA), kept in [0.1, 0.9] (SaDE's strategy
   adaptation: Qin, Huang & Suganthan 2009, IEEE TEC 13(2)), instead of a coin.
4. **Local refinement** — once the cycle's global share g of its budget is spent, a
   quadratic-model trust region (:mod:`.roa_local`; Powell 2009's BOBYQA idea) starts
   at the cycle's best, with the radius from the spread of the best agents, one point
   per step (two after a failed step: the step and a random point on the radius's
   sphere, which keeps the model's points spread, as BOBYQA's geometry steps do).
   **Plateaus** (``flat``): a step whose every point has exactly the centre's loss and
   lies at least half a radius from it shows a plateau wider than the radius; shrinking
   (what rho <= 0 asks) could never leave it, and on a piecewise-constant function (the
   step function) the radius went on halving to 1e-9 inside one plateau. Such a step
   sets a floor of twice the radius (at most 0.5) that the radius does not fall below
   for the rest of the cycle: the resolution of the function, as ``same`` is the
   resolution of a discrete space. This is CMA-ES's flat-fitness rule, "if the fitness
   of the best and the ceil(0.7 lambda)-th point are equal, increase sigma" (Hansen
   2016, "The CMA Evolution Strategy: A Tutorial", arXiv:1604.00772, and Hansen's
   reference code), in a trust region's terms; BOBYQA likewise does not reduce its
   lower radius bound rho on a step that only failed for want of geometry (Powell 2009,
   the "alternative" and safety steps).
5. **Restarts** — when the radius falls below 1e-9, or a step decodes to the centre's
   configuration (``same``: a discrete space's resolution; the study would answer it as
   a free repeat), or (``stall``) 10 + 2d local steps in a row bring no better cycle best
   (IPOP-CMA-ES's stagnation criteria, "no improvement in the last 10 + 30 n / lambda
   iterations": Auger & Hansen 2005; here a step is one or two evaluations), the cycle
   has converged and a new cycle begins with what is left of the budget and a
   population twice as large (up to 4N; IPOP: Auger & Hansen 2005, IEEE CEC); the
   cycles' best is the run's best.

Budget awareness: N = clip(round(sqrt(B / 4)), 5, 20) (11 for B = 500), the first
cycle's population max(N, 2d + 1) (the 2n + 1 points Powell 2009 recommends for a
first model: 11 for d 5; at B = 16 on the 48-point Nordland grid table this took the
mode from a mean regret of 5.83 to 4.03 against random's 4.92, 30 seeds), the global
share g = 0.3 of a cycle's budget; without a budget B is taken as 100 d. Evaluations:
2N per iteration for V, V' plus the host-feeding points of the agents whose V' lost.
``ablate`` switches components off for the ablation (``lhs``, ``invariant``, ``jade``,
``greedy``, ``local``, ``restart``, ``flat``, ``stall``; with ``flat`` and ``stall`` both
off the engine asks exactly what it asked before they were added); noise-driven elite re-evaluation is not done: the
study answers a repeated configuration from its journal, so a re-evaluation could not
reach the objective.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.stats import qmc

from .roa_local import n_quadratic, trust_region_step, update_radius

__all__ = ["ABLATIONS", "AdaptiveEngine", "adaptive_n_agents"]

ABLATIONS = ("lhs", "invariant", "jade", "greedy", "local", "restart", "flat", "stall")
GLOBAL_SHARE = 0.3  # of a cycle's budget, before the local phase
LEARNING_RATE = 0.1  # c of JADE's mu_F and of the host probability
MIN_RADIUS = 1e-9  # unit-cube radius at which the local phase counts as converged
MAX_RADIUS = 0.5  # update_radius's cap, also the flat rule's


def adaptive_n_agents(budget: int) -> int:
    """N = clip(round(sqrt(budget / 4)), 5, 20)."""
    return int(np.clip(round(math.sqrt(budget / 4.0)), 5, 20))


def stall_steps(dim: int) -> int:
    """Local steps without a better cycle best after which the cycle restarts: 10 + 2 d."""
    return 10 + 2 * dim


def _lehmer(v: list[float]) -> float:
    a = np.asarray(v)
    return float(np.sum(a * a) / np.sum(a))


class AdaptiveEngine:
    """The adaptive ROA on [0, 1]^d as a state machine (module docstring).

    ``phase``: "init" (the cycle's population), "b" (V and V', 2N points), "a" (host
    feeding of the rejected agents), "local" (trust-region steps). ``rng`` is the
    caller's; every draw comes from it.
    """

    def __init__(
        self,
        dim: int,
        budget: int,
        rng: np.random.Generator,
        n_agents: int | None = None,
        ablate: tuple[str, ...] = (),
        same: Callable[[np.ndarray, np.ndarray], bool] | None = None,
    ):
        self.dim, self.budget, self.rng, self.same = int(dim), int(budget), rng, same
        self.N0 = int(n_agents) if n_agents is not None else adaptive_n_agents(self.budget)
        self.ablate = tuple(ablate)
        self.n_evals, self.best_x, self.best_f = 0, None, math.inf
        self.mu_f, self.p_sfo, self.cycle = 0.5, 0.5, 0
        self.archive_x, self.archive_f = np.zeros((0, dim)), np.zeros(0)
        self.phase: str = "init"
        self.pending: np.ndarray = np.zeros((0, dim))
        self.cyc_x: np.ndarray | None = None
        self._new_cycle(max(self.N0, 2 * self.dim + 1))

    # ------------------------------------------------------------------ face
    @property
    def done(self) -> bool:
        return False  # cycles go on until the optimizer's budget ends them

    @property
    def N(self) -> int:
        return self.X.shape[0]

    @property
    def T(self) -> int:
        return self.t

    def tell(self, losses: Any) -> None:
        f = np.asarray(losses, dtype=float).reshape(-1)
        if f.shape[0] != self.pending.shape[0]:
            raise ValueError(f"roa adaptive: got {f.shape[0]} losses for {self.pending.shape[0]} pending points")
        f = np.where(np.isnan(f), np.inf, f)
        P = self.pending
        self.n_evals += f.shape[0]
        self._remember(P, f)
        if self.phase == "init":
            self.X, self.fX = P.copy(), f.copy()
            self.X_prev = P.copy()
            self._propose_b()
        elif self.phase == "b":
            self._after_b(f[0::2], f[1::2])
        elif self.phase == "a":
            self._after_a(f)
        else:
            self._after_local(f)

    # ---------------------------------------------------------------- cycles
    def _new_cycle(self, n: int) -> None:
        self.cycle += 1
        self.cycle_start, self.cycle_budget = self.n_evals, max(1, self.budget - self.n_evals)
        self.cyc_x, self.cyc_f, self.t = None, math.inf, 0
        if "lhs" in self.ablate:
            P = self.rng.random((n, self.dim))
        else:
            # an integer seed from our rng: scipy would spawn a child of the Generator's
            # SeedSequence, which a saved bit-generator state does not restore
            P = qmc.LatinHypercube(self.dim, rng=int(self.rng.integers(2**63))).random(n)
        self.X, self.fX, self.X_prev = P, np.full(n, np.nan), P.copy()
        self.V, self.Vp, self.F, self.sfo = P, P, np.ones(n), np.zeros(n, bool)
        self.feed, self.accept, self.fV, self.fVp = P, np.zeros(n, bool), np.full(n, np.nan), np.full(n, np.nan)
        self.frac, self.delta, self.fails, self.pred, self.step_norm, self.fc_before = 0.0, 0.0, 0, 0.0, 0.0, math.inf
        self.floor, self.stall = 0.0, 0
        self.phase, self.pending = "init", P.copy()

    def _remember(self, P: np.ndarray, f: np.ndarray) -> None:
        """Archive (for the model: the newest k = 4p + 2N points and the best k/2) and the cycle's and run's best."""
        k = int(np.argmin(f))
        if f[k] < self.cyc_f:
            self.cyc_f, self.cyc_x = float(f[k]), P[k].copy()
        if f[k] < self.best_f:
            self.best_f, self.best_x = float(f[k]), P[k].copy()
        ax, af = np.vstack([self.archive_x, P]), np.concatenate([self.archive_f, f])
        k = 4 * n_quadratic(self.dim) + 2 * self.N0
        if af.shape[0] > k:  # the newest k points (the model's neighbourhood) and the best k/2
            keep = np.union1d(np.arange(af.shape[0] - k, af.shape[0]), np.argsort(af, kind="stable")[: k // 2])
            self.archive_x, self.archive_f = ax[keep], af[keep]
        else:
            self.archive_x, self.archive_f = ax, af

    # ----------------------------------------------------------- ROA steps
    def _draw_f(self, n: int) -> np.ndarray:
        if "jade" in self.ablate:
            return np.ones(n)
        F = self.mu_f + 0.1 * self.rng.standard_cauchy(n)
        while np.any(F <= 0):  # JADE: redraw the non-positive ones
            bad = F <= 0
            F[bad] = self.mu_f + 0.1 * self.rng.standard_cauchy(int(bad.sum()))
        return np.minimum(F, 1.0)

    def _propose_b(self) -> None:
        """Step (b): V (WOA or SFO by the learnt host probability) and V' for every agent."""
        N, d, rng = self.N, self.dim, self.rng
        b = self.cyc_x
        assert b is not None  # the cycle's first batch sets it
        self.t += 1
        frac = min(1.0, (self.n_evals - self.cycle_start) / max(1.0, GLOBAL_SHARE * self.cycle_budget))
        p = 0.5 if "jade" in self.ablate else self.p_sfo
        self.sfo = rng.random(N) < p
        bb = -(1.0 + frac)  # Eq. 12 on the global phase's progress
        a = (bb - 1.0) * rng.random(N) + 1.0
        v_woa = np.abs(b - self.X) * (np.exp(a) * np.cos(2 * np.pi * a))[:, None] + b
        Xk = self.X[rng.integers(N, size=N)]
        r = rng.random((N, d))
        if "invariant" in self.ablate:  # the original, about the centre of the box
            z, zb = 2 * Xk - 1, 2 * b - 1
            v_sfo = ((zb - (r * (zb + z) / 2 - z)) + 1) / 2
        else:
            v_sfo = b + (1.0 - r / 2.0) * (Xk - b)
        V = np.clip(np.where(self.sfo[:, None], v_sfo, v_woa), 0.0, 1.0)
        self.F = self._draw_f(N)
        Vp = np.clip(V + (V - self.X_prev) * (self.F * rng.standard_normal(N))[:, None], 0.0, 1.0)
        self.V, self.Vp, self.frac = V, Vp, frac
        self.phase, self.pending = "b", np.stack([V, Vp], axis=1).reshape(2 * N, d)

    def _adapt(self, fV: np.ndarray, fVp: np.ndarray) -> None:
        """JADE's mu_F from the F whose V' beat V; the host probability from success rates."""
        won = fVp < fV
        if won.any():
            self.mu_f = (1 - LEARNING_RATE) * self.mu_f + LEARNING_RATE * _lehmer(list(self.F[won]))
        better = np.minimum(fV, fVp) < self.fX
        rates = [float(better[m].mean()) if m.any() else 0.5 for m in (self.sfo, ~self.sfo)]
        if sum(rates) > 0:
            target = rates[0] / sum(rates)
            self.p_sfo = float(np.clip((1 - LEARNING_RATE) * self.p_sfo + LEARNING_RATE * target, 0.1, 0.9))

    def _after_b(self, fV: np.ndarray, fVp: np.ndarray) -> None:
        if "jade" not in self.ablate:
            self._adapt(fV, fVp)
        accept = fVp < fV
        self.X_prev = self.X.copy()
        b = self.cyc_x
        assert b is not None  # the cycle's first batch sets it
        A = (2.0 * self.rng.random(self.N) - 1.0) * 2.0 * (1.0 - self.frac)  # Eqs. 14-15, a1 = 2(1 - progress)
        origin = 0.1 * (2 * b - 1) if "invariant" in self.ablate else 2 * b - 1  # in the centred frame
        feed = ((2 * self.V - 1) - A[:, None] * ((2 * self.V - 1) - origin) + 1) / 2
        self.feed = np.clip(feed, 0.0, 1.0)
        self.accept = accept
        self.fV, self.fVp = fV, fVp
        if accept.all():
            self._after_a(np.zeros(0))
            return
        self.phase, self.pending = "a", self.feed[~accept].copy()

    def _after_a(self, f_feed: np.ndarray) -> None:
        """New positions: the greedy best of old X, V, V' and the feeding point; next step."""
        N = self.N
        cand = [self.X, self.V, self.Vp, self.feed]
        ff = np.full(N, np.inf)
        ff[~self.accept] = f_feed
        fc = np.stack([self.fX, self.fV, self.fVp, ff])  # [4, N]
        if "greedy" in self.ablate:  # the original: V' if it won, else the feeding point
            pick = np.where(self.accept, 2, 3)
        else:
            pick = np.argmin(fc, axis=0)
        self.X = np.stack(cand)[pick, np.arange(N)]
        self.fX = fc[pick, np.arange(N)]
        spent = self.n_evals - self.cycle_start
        if "local" not in self.ablate and spent >= GLOBAL_SHARE * self.cycle_budget:
            self._start_local()
        elif "local" in self.ablate and spent >= self.cycle_budget and "restart" not in self.ablate:
            self._new_cycle(min(2 * self.N, 4 * self.N0))
        else:
            self._propose_b()

    # ---------------------------------------------------------------- local
    def _start_local(self) -> None:
        c = self.cyc_x
        top = self.X[np.argsort(self.fX)[: max(2, self.N // 2)]]
        spread = float(np.median(np.linalg.norm(top - c, axis=1)))
        self.delta = float(np.clip(spread, 1e-3, 0.25))
        self.phase = "local"
        self._propose_local()

    def _propose_local(self) -> None:
        c, d = self.cyc_x, self.dim
        assert c is not None  # the global phase ran first
        m = min(len(self.archive_f), 2 * n_quadratic(d))
        near = np.argsort(np.linalg.norm(self.archive_x - c, axis=1), kind="stable")[:m]
        x, self.pred = trust_region_step(c, self.cyc_f, self.archive_x[near], self.archive_f[near], self.delta)
        if self.same is not None and self.same(x, c) and "restart" not in self.ablate:
            # the step decodes to the centre's configuration: the radius is below the
            # space's resolution (an int, a categorical, 12 digits), so the cycle has
            # converged; asking would only give the study a free repeat
            self._new_cycle(min(2 * self.N, 4 * self.N0))
            return
        pts = [x]
        if self.fails > 0:  # a geometry point after a failed step
            u = self.rng.standard_normal(d)
            pts.append(np.clip(c + self.delta * u / max(float(np.linalg.norm(u)), 1e-300), 0.0, 1.0))
        self.step_norm = float(np.linalg.norm(x - c)) / self.delta
        self.fc_before = self.cyc_f
        self.phase, self.pending = "local", np.array(pts)

    def _after_local(self, f: np.ndarray) -> None:
        """Radius from rho = actual / predicted decrease, kept at or above the plateau
        floor; a converged or stalled cycle restarts."""
        actual = self.fc_before - float(f[0])
        rho = actual / self.pred if self.pred > 0 else -math.inf
        self.fails = 0 if actual > 0 else self.fails + 1
        self.stall = 0 if self.cyc_f < self.fc_before else self.stall + 1
        if "flat" not in self.ablate and self._flat(f):
            # every point of the step on the centre's level, at least half a radius away:
            # a plateau wider than the radius, which no smaller radius can leave (flat
            # fitness: grow, never shrink)
            self.floor = min(2.0 * self.delta, MAX_RADIUS)
        self.delta = max(update_radius(self.delta, rho, self.step_norm), self.floor)
        if "stall" not in self.ablate and "restart" not in self.ablate and self.stall >= stall_steps(self.dim):
            self._new_cycle(min(2 * self.N, 4 * self.N0))
            return
        if self.delta < MIN_RADIUS:
            if "restart" not in self.ablate:
                self._new_cycle(min(2 * self.N, 4 * self.N0))
                return
            self.delta = MIN_RADIUS
        self._propose_local()

    def _flat(self, f: np.ndarray) -> bool:
        """Every point of the step has the centre's loss and lies >= delta / 2 from it (a
        step the box clipped back to the centre is no evidence of a plateau)."""
        c = self.cyc_x
        assert c is not None  # the global phase ran first
        far = np.linalg.norm(self.pending - c, axis=1) >= 0.5 * self.delta
        return bool(np.all(f == self.fc_before) and np.all(far))

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """JSON-able state (the rng is the caller's: save it alongside)."""
        return {k: _enc(getattr(self, k)) for k in _STATE}

    def load_state_dict(self, s: dict) -> None:
        if int(s["dim"]) != self.dim:
            raise ValueError(f"roa adaptive: state for d={s['dim']} cannot be loaded into d={self.dim}")
        for k in _STATE:
            setattr(self, k, _dec(s[k]))
        self.ablate = tuple(self.ablate)


_STATE = (
    "dim budget N0 ablate n_evals best_x best_f mu_f p_sfo cycle archive_x archive_f cycle_start cycle_budget "
    "cyc_x cyc_f t X fX X_prev V Vp F sfo feed accept fV fVp frac delta fails pred step_norm fc_before floor stall "
    "phase pending"
).split()


def _num(v: float) -> float | str | None:
    v = float(v)
    return None if math.isnan(v) else (v if math.isfinite(v) else str(v))


def _enc(v: Any) -> Any:
    """A JSON-able value: arrays as {"shape", "dtype", "data"} (NaN None, inf "inf"), floats alike."""
    if isinstance(v, np.ndarray):
        data = v.reshape(-1).tolist() if v.dtype == bool else [_num(x) for x in v.reshape(-1)]
        return {"shape": list(v.shape), "dtype": "bool" if v.dtype == bool else "float", "data": data}
    if isinstance(v, float):
        return {"float": _num(v)}
    if isinstance(v, tuple):
        return list(v)
    return v


def _dec(v: Any) -> Any:
    if isinstance(v, dict) and "shape" in v:
        if v["dtype"] == "bool":
            return np.array(v["data"], dtype=bool).reshape(v["shape"])
        data = [math.nan if x is None else float(x) for x in v["data"]]
        return np.array(data, dtype=float).reshape(v["shape"])
    if isinstance(v, dict) and "float" in v:
        x = v["float"]
        return math.nan if x is None else float(x)
    return v
