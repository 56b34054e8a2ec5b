"""What every optimizer method shares (multistart.py runs them): the normalized view of a BoundProblem
(z ∈ [0, 1]ⁿ, the objective over its scale, goal residuals over their scales), the iteration record and
the user's callback, and the best design seen so far (ranked: first the designs whose goals are all
satisfied, by objective; then the least violation; a *finish*, the recast stage's polish, counts a goal
satisfied only within ``STRICT_VIOLATION`` of it: recast.py)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..errors import Cancelled
from . import constrained, penalty, sqp
from .evaluation import BoundProblem, Evaluation
from .penalty import PAPER_CLAMP

# method "finish" (recast.py): a point meets its goals, for its run's best, only within this normalized
# violation of every one (twice sqp's MERIT_SLACK, which sqp's steps may leave), not the 1% they are met within
STRICT_VIOLATION = 2 * sqp.MERIT_SLACK


class Stop(Exception):
    """The callback asked to stop (or raised Cancelled): the run returns the best design so far."""


@dataclass
class IterationInfo:
    iteration: int  # counted over all starts
    start: int
    x: np.ndarray
    objective: float
    terms: dict[str, float]
    worst_violation: float
    elapsed: float
    evaluation: Evaluation | None = None  # the design solved and measured (its solution, goal values)
    # method auto (multistart.py): the stage this iteration belongs to ("first starts", "hops, cycle 1,
    # round 2", ...) and the share of the search's planned stages done (None for the other methods)
    stage: str = ""
    search_done: float | None = None


class Run:
    """Bookkeeping shared by the methods: normalized functions, iteration callback, best so far."""

    def __init__(self, problem: BoundProblem, method, max_iterations, callback, penalty_weight, t_start):
        """``method``: one of problem.METHODS but auto, "polish" (method auto's name for an sqp start
        from a hop: sqp.py) or "finish" (sqp ranking its points by ``STRICT_VIOLATION``: recast.py)."""
        self.p = problem
        self.strict = method == "finish"
        method = "sqp" if method in ("polish", "finish") else method
        self.method = method
        self.max_iterations = max_iterations
        self.callback = callback
        self.penalty_weight = float(penalty_weight)
        self.t_start = t_start
        self.f_scale = problem.objective_scale()
        self.iteration = 0
        # the best point this run saw (Run.record): none yet; solve's start point is the first. (Not the
        # problem's initial design: a start that never beats the user's scene must not hand it back.)
        self.best_z: np.ndarray | None = None
        self.best_rank: tuple = (2, np.inf)
        self.goal_scales = np.array([g.scale for g in problem.goals])
        self.signs = np.array([-1.0 if g.goal.op == ">=" else 1.0 for g in problem.goals])  # c = sign·h
        self.equality = np.array([g.goal.op == "=" for g in problem.goals], dtype=bool)
        self.areas = np.array([g.group_area for g in problem.goals])
        self.clamp = PAPER_CLAMP if method == "paper" else 0.0  # the paper method keeps z in [ε, 1 − ε]

    # ---- bookkeeping ----
    def rank(self, ev: Evaluation) -> tuple:
        if ev.goals_met and (not self.strict or ev.worst_violation <= STRICT_VIOLATION):
            return (0, ev.objective)
        return (1, ev.worst_violation)

    def begin_start(self, index: int):
        self.start_index = index
        self.start_iterations = 0
        self.history: list[float] = []
        self._recorded_start = False

    def x_of(self, z):
        return self.p.variables.from_unit(np.clip(z, self.clamp, 1.0 - self.clamp))

    def record(self, z):
        """After an iteration (or at the start point): history, best, user callback."""
        z = np.clip(np.asarray(z, dtype=np.float64), self.clamp, 1.0 - self.clamp)
        ev = self.p.evaluate(self.x_of(z))
        self.history.append(ev.objective)
        r = self.rank(ev)
        if r < self.best_rank:
            self.best_rank, self.best_z = r, z.copy()
        if not self._recorded_start:
            self._recorded_start = True
            return
        self.iteration += 1
        self.start_iterations += 1
        if self.callback is not None:
            info = IterationInfo(
                self.iteration,
                self.start_index,
                ev.x.copy(),
                ev.objective,
                dict(ev.terms),
                ev.worst_violation,
                time.perf_counter() - self.t_start,
                ev,
            )
            try:
                answer = self.callback(info)
            except Cancelled as exc:
                raise Stop() from exc
            if answer is True or answer == "stop":
                raise Stop()

    def scipy_callback(self, intermediate_result):
        # scipy ≥ 1.16 passes an OptimizeResult to every method's callback; older SLSQP passes x itself
        # (the extension may run on the older scipy that Blender 4.2's numpy allows).
        self.record(getattr(intermediate_result, "x", intermediate_result))

    def remaining(self) -> int:
        return max(1, self.max_iterations - self.start_iterations)

    # ---- normalized pieces ----
    def residuals(self, ev: Evaluation) -> np.ndarray:
        return (ev.goal_smooth - np.array([g.goal.value for g in self.p.goals])) / self.goal_scales

    def penalty_merit(self, ev: Evaluation) -> tuple[float, np.ndarray | None]:
        """The paper's merit without its barrier (penalty.paper), f/f_scale + W · Σ_j A_j · v_j² (v_j the
        normalized violation of goal j's smooth stat, A_j its area, W the penalty weight), and the goals'
        coefficients of its gradient (None without goals)."""
        f = ev.objective / self.f_scale
        if not self.p.n_goals:
            return f, None
        h = self.residuals(ev)
        v = np.where(self.equality, h, np.maximum(self.signs * h, 0.0))
        dv_dh = np.where(self.equality, 1.0, self.signs * (v > 0))
        return (f + self.penalty_weight * float(np.sum(self.areas * v * v)),
                2.0 * self.penalty_weight * self.areas * v * dv_dh / self.goal_scales)

    def grad_z(self, ev: Evaluation, objective_coef, goal_coefs, tag, element_coefs=None) -> np.ndarray:
        g = self.p.gradient(ev, objective_coef, goal_coefs, tag=tag, element_coefs=element_coefs)
        return g * self.dx_dz(ev)

    def dx_dz(self, ev: Evaluation) -> np.ndarray:
        """dx/dz (diagonal) at an evaluation's design: ∂f/∂z = ∂f/∂x · dx/dz."""
        v = self.p.variables
        return v.unit_scale(v.to_unit(ev.x))

    # ---- methods ----
    def solve(self, z0: np.ndarray):
        """Run the method from z0: (z, converged, reason)."""
        self.record(z0)
        if self.method == "lbfgsb":
            return penalty.lbfgsb(self, z0)
        if self.method == "paper":
            return penalty.paper(self, z0)
        if self.method == "sqp":
            return sqp.sqp(self, z0)
        return constrained.constrained(self, z0)
