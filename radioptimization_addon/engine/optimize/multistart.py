"""Optimization of a lighting design (paper §3.4, §4.4, §4.5) with scipy.optimize: the entry point.

``optimize(problem, options)`` runs one of ``problem.METHODS`` on a BoundProblem (evaluation.py) in
normalized coordinates z ∈ [0, 1]ⁿ (variables.py), on the objective divided by
f_scale = max(|f(x0)|, max_j |∂f/∂z_j(x0)|) (1 if both vanish), and on goal residuals normalized by the
goal's scale, so powers of 1000 W and reflectances of 0.5 look alike to the methods (penalty.py:
``lbfgsb``, ``paper``; constrained.py: ``slsqp``, ``trust-constr``). Inside, adjoint solves stop at
``OPTIMIZER_ADJOINT_TOLERANCE``.

Multi-start: ``multi_start`` runs, the first from the scene's values, the others from points drawn
uniformly in the normalized box with ``numpy.random.default_rng(seed)``; the best is kept (first the runs
whose goals are all satisfied, lowest objective; else the least violation). A ``callback(info)`` after
every iteration gets an ``IterationInfo``; returning True or "stop", or raising ``errors.Cancelled``,
stops the run and returns the best point seen so far. Everything is deterministic for a seed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..problem import OptimizerOptions
from ..radiosity import Solution
from ..results import GoalResult, LightSetting, VariableResult
from ..variables import LightingState
from .evaluation import BoundProblem
from .penalty import PAPER_PENALTY_WEIGHT
from .run import Run, Stop

# Adjoint solves inside the optimizers stop at this relative residual: a gradient 0.1% off still points
# downhill, and L-BFGS-B's tests are on f (measured on scripts/bench_optimize.py: an optimum as good, half
# the adjoint's GMRES steps). BoundProblem.gradient outside an optimizer solves at the model's.
OPTIMIZER_ADJOINT_TOLERANCE = 1e-3


@dataclass
class OptimizationResult:
    method: str
    x: np.ndarray
    variables: list[VariableResult]  # each free variable before and after
    lights: list[LightSetting]  # what to write back per light source
    objective: float
    terms: dict[str, float]
    goals: list[GoalResult]
    iterations: int  # of the kept start
    history: list[float]  # objective at the start point and after every iteration of the kept start
    converged: bool
    reason: str
    cancelled: bool
    feasible: bool  # every goal satisfied (within 1% of its value)
    unmet_goals: list[str]  # one line per unmet goal: which, achieved, by how much it misses
    evaluations: int
    gradient_evaluations: int
    seconds: float
    starts: int
    total_iterations: int
    baseline_objective: float
    baseline_terms: dict[str, float]
    state: LightingState
    solution: Solution
    warnings: list[str] = field(default_factory=list)


@dataclass
class _Outcome:
    rank: tuple
    z: np.ndarray
    converged: bool
    reason: str
    history: list[float]
    iterations: int


def optimize(
    problem: BoundProblem,
    method: str = "lbfgsb",
    max_iterations: int = 200,
    starts: int = 1,
    seed: int = 0,
    callback=None,
    penalty_weight: float = PAPER_PENALTY_WEIGHT,
    options: OptimizerOptions | None = None,
) -> OptimizationResult:
    """Optimize a BoundProblem with ``options`` (or the method, iterations and starts given one by one,
    checked as the spec's ``optimizer`` section is); see the module docstring."""
    if options is None:
        options = OptimizerOptions.checked({"method": method, "max_iterations": max_iterations,
                                            "multi_start": starts})
    t_start = time.perf_counter()
    evaluations0, gradients0 = problem.evaluations, problem.gradient_evaluations
    saved_adjoint, problem.adjoint_tolerance = problem.adjoint_tolerance, OPTIMIZER_ADJOINT_TOLERANCE
    try:
        return _optimize(problem, options.method, options.max_iterations, options.multi_start, seed, callback,
                         penalty_weight, t_start, evaluations0, gradients0)
    finally:
        problem.adjoint_tolerance = saved_adjoint


def _optimize(problem, method, max_iterations, starts, seed, callback, penalty_weight, t_start,
              evaluations0, gradients0) -> OptimizationResult:
    run = Run(problem, method, max_iterations, callback, penalty_weight, t_start)
    rng = np.random.default_rng(seed)
    v = problem.variables
    z_points = [v.to_unit(v.initial)] + [rng.random(v.size) for _ in range(starts - 1)]
    outcomes: list[_Outcome] = []
    cancelled = False
    for i, z0 in enumerate(z_points):
        run.begin_start(i)
        try:
            z, converged, reason = run.solve(np.clip(z0, 0.0, 1.0))
        except Stop:
            cancelled = True
            # The best point seen so far (any start), unless a finished start did better.
            ev_best = problem.evaluate(run.x_of(run.best_z))
            outcomes.append(
                _Outcome(
                    run.rank(ev_best), run.best_z, False, "cancelled", list(run.history), run.start_iterations
                )
            )
            break
        ev_end = problem.evaluate(run.x_of(z))
        outcomes.append(
            _Outcome(run.rank(ev_end), z, converged, reason, list(run.history), run.start_iterations)
        )
    best = min(outcomes, key=lambda o: o.rank)
    z_best, converged, reason, history, iters = (
        best.z,
        best.converged,
        best.reason,
        best.history,
        best.iterations,
    )
    if cancelled:
        converged, reason = False, "cancelled"
    x = run.x_of(z_best)
    ev = problem.evaluate(x)
    goals = problem.goal_results(ev)
    unmet = [
        g.miss(val) for g, val, r in zip(problem.goals, ev.goal_exact, goals, strict=True) if not r.satisfied
    ]
    if unmet and not cancelled:
        reason = f"{reason}; goals not met: " + "; ".join(unmet)
    return OptimizationResult(
        method=method,
        x=x,
        variables=v.results(x),
        lights=v.light_settings(x),
        objective=ev.objective,
        terms=dict(ev.terms),
        goals=goals,
        iterations=iters,
        history=history,
        converged=bool(converged),
        reason=reason,
        cancelled=cancelled,
        feasible=not unmet,
        unmet_goals=unmet,
        evaluations=problem.evaluations - evaluations0,
        gradient_evaluations=problem.gradient_evaluations - gradients0,
        seconds=time.perf_counter() - t_start,
        starts=len(outcomes),
        total_iterations=run.iteration,
        baseline_objective=problem.start.objective,
        baseline_terms=dict(problem.start.terms),
        state=ev.state,
        solution=ev.solution,
        warnings=list(v.warnings),
    )
