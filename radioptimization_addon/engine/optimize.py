"""Optimization of a lighting design (paper §3.4, §4.4, §4.5) with scipy.optimize.

``Problem(model, variables, objective, goals)`` evaluates a design x: the lighting state
(variables.py), one radiosity solve (warm-started from the previous one), the per-element measures
(B, irradiance, brightness), every objective term (objectives.py) and every goal (goals.py). Its
``gradient`` returns ∂/∂x of any combination  a · objective + Σ_j b_j · goal_j  with

- ``"adjoint"`` (default): exact, one transposed solve per channel for all variables at once. With
  g_B = ∂f/∂B, g_I = ∂f/∂irradiance on the active sides (the objective's and goals' cotangent, pulled
  back through perception), solve (I − Fᵀ diag ρ) λ = g_B + Fᵀ g_I; then ∂f/∂ρ = λ ∘ irradiance,
  ∂f/∂H = g_I + ρ ∘ λ, ∂f/∂E = g_B, which variables.py chains to powers, reflectances, spot directions
  and exponents. Power-only problems skip all solves: B is linear in the strengths, and
  ``InfluenceFactors`` (one solve per free source, once) give B, irradiance and ∂f/∂s in O(N·K).
- ``"finite_difference"``: the paper's estimate (§4.4): per variable a forward step of 10⁻⁶ in
  normalized coordinates, solved as a *delta* system (I − ρ'F) ΔR = (ρ'∘H' − ρ∘H) + (ρ' − ρ)∘F R
  (the paper's shooting of the delta emission), so it stays accurate at the solver's tolerance. For
  verification and the benchmark.

Optimizers work in normalized coordinates z ∈ [0, 1]ⁿ (variables.py), on the objective divided by
f_scale = max(|f(x0)|, max_j |∂f/∂z_j(x0)|) (1 if both vanish), and on goal residuals normalized by the
goal's scale, so powers of 1000 W and reflectances of 0.5 look alike to them:

- ``"lbfgsb"`` (default): L-BFGS-B with the bounds as true bounds and the goals as quadratic penalties
  on normalized residuals, shifted and weighted between rounds (augmented Lagrangian, PHR): a goal
  ``min >= K`` or ``max <= K`` says every element meets K, so it is imposed element by element,
  c_i = (K − q_i)/σ, with penalty μ/2 · Σ_i a_i max(0, c_i + λ_i/μ)² (a_i the area fraction) and one
  multiplier per element, which is exact; other goals use their smooth stat. μ starts at 10 and grows
  ×10 when the PHR measure max |max(c, −λ/μ)| shrinks by less than 10× in a round; λ ← max(0, λ + μc)
  (λ starts at 1, i.e. a goal is first assumed to be worth one objective scale). Inner solves are
  inexact at first (ftol 10⁻⁴, pgtol 10⁻³, tightened ×10⁻³ / ×10⁻² per round down to 10⁻¹² / 10⁻⁸)
  and take at most ``INNER_MAX_ITERATIONS`` (40) L-BFGS-B iterations: a longer round grinds on
  multipliers that are still off. The rounds end when the measure is ≤ ``PENALTY_TOLERANCE`` (0.5%)
  after a round that converged at the final tolerances, or μ reaches 10⁸ (goals infeasible). A feasible
  goal therefore ends within 0.5% (design.md promises 1%): a user who asks for 300 lx gets ≥ 298.5 lx.
  Convergence on problems with many active goals and nonlinear variables (spot directions) can take a
  few hundred iterations.

Inside an optimizer every forward solve starts from the least-residual combination of the last
``WARM_SOLUTIONS`` solutions (solver.SolutionSpan), every adjoint solve likewise from its own kind's,
and adjoint solves stop at ``OPTIMIZER_ADJOINT_TOLERANCE`` (10⁻³); a gradient asked again for the same
evaluation and coefficients (a line search landing on a cached point) is not solved again.
- ``"paper"``: the paper's method: unconstrained BFGS on objective + W · Σ_j A_j · violation_j²
  (area-weighted quadratic penalties, A_j the goal's area in m², W = ``penalty_weight``, default 1000)
  + barrier terms μ_b · ((z − 0)⁻⁴ + (1 − z)⁻⁴) (μ_b = 10⁻¹⁶) with z clamped to [ε, 1 − ε]
  (ε = 10⁻⁴) inside the bounds. The penalties leave a slack: at the optimum a goal misses by about
  |∂f̃/∂h| / (2 W A_j) of its value (f̃ the scaled objective), typically well under 1% for A ~ 1 m².
- ``"slsqp"`` / ``"trust-constr"``: goals as true (normalized) constraints, bounds as bounds: a feasible
  design meets them (within the solver's tolerance, and the soft-min's conservative margin).

Multi-start: ``starts`` runs, the first from the scene's values, the others from points drawn uniformly
in the normalized box with ``numpy.random.default_rng(seed)``; the best is kept (first the runs whose
goals are met within 1%, lowest objective; else the least violation). A ``callback(info)`` after every
iteration gets an ``IterationInfo``; returning True or "stop", or raising ``errors.Cancelled``, stops the
run and returns the best point seen so far. Everything is deterministic for a seed.
"""

from __future__ import annotations

import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import BFGS, Bounds, NonlinearConstraint, minimize

from .errors import Cancelled, InputError
from .goals import GOAL_TOLERANCE, BoundGoal, DesignGoal, GoalResult
from .objectives import Cotangent, Measures, Objective, ObjectiveTerm, TermLibrary
from .perception import Perception
from .radiosity import RadiosityModel, Solution
from .solver import SolutionSpan
from .variables import InfluenceFactors, LightingState, VariableSet

METHODS = ("lbfgsb", "paper", "slsqp", "trust-constr")
GRADIENT_MODES = ("adjoint", "finite_difference")
FD_STEP = 1e-6  # normalized coordinates
PENALTY_TOLERANCE = 5e-3  # lbfgsb: goals met within 0.5% of their scale before the rounds stop
PENALTY_START, PENALTY_GROWTH, PENALTY_MAX = 10.0, 10.0, 1e8
PENALTY_ROUNDS = 30
PENALTY_SHRINK = 0.1  # μ grows ×PENALTY_GROWTH unless a round shrinks the PHR measure at least 10×
PENALTY_MULTIPLIER_START = 1.0
LINE_SEARCH_STEPS = 50  # L-BFGS-B maxls: the narrow step window in front of a steep penalty needs more
STATIONARY_GRADIENT = 1e-4  # an "ABNORMAL" L-BFGS-B exit counts as converged below this projected gradient
INNER_FTOL, INNER_GTOL = 1e-12, 1e-8  # final L-BFGS-B tolerances (relative f reduction, projected gradient)
INNER_FTOL_START, INNER_FTOL_SHRINK = 1e-4, 1e-3  # with goals: round k uses max(final, start·shrink^k)
INNER_GTOL_START, INNER_GTOL_SHRINK = 1e-3, 1e-2
PAPER_PENALTY_WEIGHT = 1000.0
PAPER_BARRIER_WEIGHT = 1e-16
PAPER_CLAMP = 1e-4
CACHE_SIZE = 16
# L-BFGS-B iterations per penalty round: past this, a round is grinding on a merit whose multipliers are
# still off (measured on scripts/bench_optimize.py: 99 iterations for 0.5% of objective); updating them
# does more. A capped round does not count as converged.
INNER_MAX_ITERATIONS = 40
WARM_SOLUTIONS = 12  # recent solutions whose best combination starts the next solve (solver.SolutionSpan)
NEAR_DUPLICATE = 1e-10  # designs this close (max normalized distance) share one evaluation (Problem.evaluate)
# Solves inside the early (inexact) penalty rounds may use a looser residual: factor × the model's. Measured
# at 10: 11% fewer evaluations on scripts/bench_optimize.py, but the conference-room clarity study then ends
# in a worse local optimum at its iteration limit (one spot, dark walls) instead of converging; so 1 (off).
OPTIMIZER_TOLERANCE_FACTOR = 1.0
# Adjoint solves inside the optimizers stop at this relative residual: a gradient 0.1% off still points
# downhill, and L-BFGS-B's tests are on f (measured on scripts/bench_optimize.py: an optimum as good, half
# the adjoint's GMRES steps). Problem.gradient outside an optimizer solves at the model's.
OPTIMIZER_ADJOINT_TOLERANCE = 1e-3


@dataclass
class Evaluation:
    """A design x, solved and measured."""

    x: np.ndarray
    state: LightingState
    solution: Solution
    measures: Measures
    terms: dict[str, float]
    objective: float
    goal_smooth: np.ndarray  # smooth stats (what gradients see)
    goal_exact: np.ndarray  # exact min / max / avg (what is reported)
    worst_violation: float  # max normalized violation of the exact stats (0 without goals)


@dataclass
class IterationInfo:
    iteration: int  # counted over all starts
    start: int
    x: np.ndarray
    objective: float
    terms: dict[str, float]
    worst_violation: float
    elapsed: float


@dataclass
class OptimizationResult:
    method: str
    x: np.ndarray
    variables: list[dict]  # VariableSet.results: object, variable, value, before, min, max
    lights: list[dict]  # VariableSet.light_settings: what to write back per source
    objective: float
    terms: dict[str, float]
    goals: list[GoalResult]
    iterations: int  # of the kept start
    history: list[float]  # objective at the start point and after every iteration of the kept start
    converged: bool
    reason: str
    cancelled: bool
    feasible: bool  # every goal met within GOAL_TOLERANCE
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


class _Stop(Exception):
    pass


class _InfluenceSolution:
    """The Solution of a power-only evaluation, combined from the influence factors when first read (an
    optimizer's evaluations use the elements' fields only)."""

    def __init__(self, influence: InfluenceFactors, strengths: np.ndarray):
        self._influence, self._strengths = influence, np.array(strengths, dtype=np.float64)
        self._solution: Solution | None = None

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        if self._solution is None:
            self._solution = self._influence.solution(self._strengths)
        return getattr(self._solution, name)


def _projected_gradient(z, g) -> float:
    """max |projected gradient| on the box [0, 1]ⁿ."""
    z, g = np.asarray(z), np.asarray(g)
    pg = np.where(z <= 0.0, np.minimum(g, 0.0), np.where(z >= 1.0, np.maximum(g, 0.0), g))
    return float(np.max(np.abs(pg))) if len(pg) else 0.0


@dataclass
class _Outcome:
    rank: tuple
    z: np.ndarray
    converged: bool
    reason: str
    history: list[float]
    iterations: int


class Problem:
    """Objective + goals over a VariableSet, with values and exact gradients."""

    def __init__(
        self,
        model: RadiosityModel,
        variables: VariableSet | list[dict],
        objective: Objective | list | None = None,
        goals: list | None = None,
        perception: Perception | str = "differentiated",
        gradient: str = "adjoint",
        use_influence: bool | None = None,
    ):
        if gradient not in GRADIENT_MODES:
            raise InputError(f"optimizer.gradient: '{gradient}' is not one of {', '.join(GRADIENT_MODES)}")
        self.model = model
        self.variables = variables if isinstance(variables, VariableSet) else VariableSet(model, variables)
        if self.variables.size == 0:
            raise InputError("free: no free variables to optimize")
        self.objective = objective if isinstance(objective, Objective) else Objective(objective)
        self.perception = perception if isinstance(perception, Perception) else Perception(model, perception)
        self.library = TermLibrary(model, self.perception)
        self.goals = [
            g if isinstance(g, BoundGoal) else BoundGoal(g, model, f"constraints[{i}]")
            for i, g in enumerate(goals or [])
        ]
        self.gradient_mode = gradient
        self.coefficients = self.objective.coefficients()
        self.evaluations = 0
        self.gradient_evaluations = 0
        self.solve_seconds = 0.0
        self._cache: OrderedDict[bytes, Evaluation] = OrderedDict()
        self._warm_adjoint: dict[str, SolutionSpan] = {}  # per kind of scalar (gradient's tag)
        self.reset()  # and: the forward solves' span, no last gradient
        self.solve_tolerance: float | None = None  # None: the model's (Settings.tolerance)
        self.adjoint_tolerance: float | None = None  # None: solve_tolerance
        if use_influence is None:
            use_influence = self.variables.power_only and gradient == "adjoint"
        self.influence = None
        if use_influence:
            if not self.variables.power_only:
                raise InputError("influence factors need a power-only problem")
            t0 = time.perf_counter()
            self.influence = InfluenceFactors(
                model,
                units=self.variables.base_units,
                sources=sorted({k for _, k in self.variables.power_variables}),
                strengths=self.variables.base_strengths,
            )
            self.solve_seconds += time.perf_counter() - t0
        start = self.evaluate(self.variables.initial)
        for g, value in zip(self.goals, start.goal_smooth, strict=True):
            g.set_scale(value)
        self._cache.clear()
        self.start = self.evaluate(self.variables.initial)

    # ---- evaluation ----
    def reset(self):
        """Forget cached evaluations and warm starts (the next solves start cold)."""
        self._cache.clear()
        self._warm_forward = SolutionSpan(self.model.n_active, WARM_SOLUTIONS)  # forward solves start from it
        self._warm_adjoint.clear()
        self._last_gradient: tuple | None = None  # (evaluation, arguments, gradient) of the last call

    @property
    def n_goals(self) -> int:
        return len(self.goals)

    def evaluate(self, x: np.ndarray) -> Evaluation:
        x = np.asarray(x, dtype=np.float64)
        key = x.tobytes()
        hit = self._cache.get(key)
        if hit is None and self._cache:
            # A line search that has shrunk its step below the solver's resolution asks for points 1e-13
            # apart; re-solving each from another warm start returns noise of the tolerance's size
            # (measured: up to 40 solves per search). Such a point gets its neighbour's evaluation.
            z = self.variables.to_unit(x)
            for k, ev in reversed(self._cache.items()):
                if np.max(np.abs(self.variables.to_unit(ev.x) - z)) <= NEAR_DUPLICATE:
                    key, hit = k, ev
                    break
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        state = self.variables.state(x)
        t0 = time.perf_counter()
        fields = None
        if self.influence is not None:
            solution = _InfluenceSolution(self.influence, state.strengths)
            fields = self.influence.element_fields(state.strengths)
        else:
            solution = self.model.solve(
                state.strengths, state.reflectance, state.units, x0=self._warm_forward,
                tolerance=self.solve_tolerance,
            )
        self.solve_seconds += time.perf_counter() - t0
        ev = self._measure(x, state, solution, fields)
        self.evaluations += 1
        self._cache[key] = ev
        if len(self._cache) > CACHE_SIZE:
            self._cache.popitem(last=False)
        return ev

    def _measure(self, x, state: LightingState, solution: Solution, fields=None) -> Evaluation:
        """``fields``: the elements' (B, irradiance) when known (influence factors), else from the solution."""
        if fields is None:
            fields = self.model.element_values(solution.radiosity), self.model.element_values(solution.irradiance)
        b, h = fields
        m = Measures(b, h, self.perception.evaluate(b), state.strengths, state.flux_per_strength)
        terms = self.library.values(m)
        smooth = np.array([g.smooth(m) for g in self.goals])
        exact = np.array([g.exact(m) for g in self.goals])
        worst = max((g.violation(v) for g, v in zip(self.goals, exact, strict=True)), default=0.0)
        return Evaluation(x, state, solution, m, terms, self.objective.value(terms), smooth, exact, worst)

    def goal_results(self, ev: Evaluation) -> list[GoalResult]:
        out = []
        for g, v in zip(self.goals, ev.goal_exact, strict=True):
            d = g.goal
            out.append(
                GoalResult(
                    list(d.objects),
                    d.quantity,
                    d.stat,
                    d.op,
                    d.value,
                    float(v),
                    g.satisfied(v),
                    g.violation(v),
                )
            )
        return out

    def scalar(
        self,
        ev: Evaluation,
        objective_coef: float,
        goal_coefs: np.ndarray | None,
        element_coefs: dict[int, np.ndarray] | None = None,
    ) -> float:
        """The scalar whose gradient ``gradient`` returns (same arguments)."""
        value = objective_coef * ev.objective
        if goal_coefs is not None and len(goal_coefs):
            value += float(np.dot(goal_coefs, ev.goal_smooth))
        for j, coefs in (element_coefs or {}).items():
            value += float(coefs @ self.goals[j].element_constraints(ev.measures))
        return value

    # ---- gradients ----
    def gradient(
        self,
        ev: Evaluation,
        objective_coef: float = 1.0,
        goal_coefs: np.ndarray | None = None,
        tag: str = "merit",
        mode: str | None = None,
        element_coefs: dict[int, np.ndarray] | None = None,
    ) -> np.ndarray:
        """∂/∂x (physical units) of  objective_coef · objective + Σ_j goal_coefs[j] · smooth goal j
        + Σ_j Σ_i element_coefs[j][i] · c_ij  (c_ij: goal j's per-element constraints, elementwise goals).
        ``tag`` names the warm start of the adjoint solve (one per kind of scalar)."""
        mode = mode or self.gradient_mode
        # A line search that lands on a cached evaluation asks again with the same coefficients.
        args = (tag, mode, float(objective_coef), None if goal_coefs is None else np.asarray(goal_coefs).tobytes(),
                tuple((j, np.asarray(c).tobytes()) for j, c in sorted((element_coefs or {}).items())))
        last = self._last_gradient
        if last is not None and last[0] is ev and last[1] == args:
            return last[2].copy()
        grad = self._gradient(ev, objective_coef, goal_coefs, tag, mode, element_coefs)
        self._last_gradient = (ev, args, grad)
        return grad.copy()

    def _gradient(self, ev, objective_coef, goal_coefs, tag, mode, element_coefs) -> np.ndarray:
        self.gradient_evaluations += 1
        if mode == "finite_difference":
            return self._finite_difference(ev, objective_coef, goal_coefs, element_coefs)
        model = self.model
        n, k = model.elements.count, len(model.sources)
        cot = Cotangent.zeros(n, k)
        if objective_coef:
            self.library.add_cotangent(ev.measures, self.coefficients, cot, objective_coef)
        if goal_coefs is not None:
            for g, c in zip(self.goals, goal_coefs, strict=True):
                g.add_cotangent(ev.measures, float(c), cot)
        for j, coefs in (element_coefs or {}).items():
            self.goals[j].add_element_cotangent(ev.measures, coefs, cot)
        d_b = cot.radiosity
        if np.any(cot.brightness):
            d_b = d_b + self.perception.vjp(ev.measures.field, cot.brightness)
        if self.influence is not None:
            ds = self.influence.strength_gradient(d_b, cot.irradiance) + cot.strength
            grad = np.zeros(self.variables.size)
            for i, src in self.variables.power_variables:
                grad[i] = ds[src]
            return grad
        na = model.n_active
        g_b = np.zeros((na, 3))
        g_i = np.zeros((na, 3))
        ok = model.primary >= 0
        g_b[model.primary[ok]] = d_b[ok]
        g_i[model.primary[ok]] = cot.irradiance[ok]
        t0 = time.perf_counter()
        tr = model.transport
        rho = model.side_values(ev.state.reflectance)
        if tag not in self._warm_adjoint:
            self._warm_adjoint[tag] = SolutionSpan(na, WARM_SOLUTIONS)
        lam, _ = tr.solve_adjoint(
            rho, g_b + tr.spread(g_i), x0=self._warm_adjoint[tag],
            tolerance=self.solve_tolerance if self.adjoint_tolerance is None else self.adjoint_tolerance,
        )
        self.solve_seconds += time.perf_counter() - t0
        return self.variables.gradient(
            ev.x,
            ev.state,
            d_direct=g_i + rho * lam,
            d_emission=g_b,
            d_side_reflectance=lam * ev.solution.irradiance,
            d_strength=cot.strength,
        )

    def _delta_solution(self, base: Evaluation, state: LightingState) -> Solution:
        """The solution at a nearby state, solved for the change ΔR = R' − R (the paper's shooting of
        the delta emission): (I − ρ'F) ΔR = (ρ'∘H' − ρ∘H) + (ρ' − ρ)∘(F R). The base solve's own
        residual is left out, so differences stay accurate at any solver tolerance."""
        model = self.model
        tr = model.transport
        rho0 = model.side_values(base.state.reflectance)
        rho = model.side_values(state.reflectance)
        h = model.direct(state.strengths, state.units)
        e = model.emission(state.strengths)
        r = base.solution.reflected
        fr = tr.gather(r)
        rhs = rho * h - rho0 * base.solution.direct + (rho - rho0) * fr
        dr, info = tr.solve(rho, rhs)
        r_new = r + dr
        return Solution(
            radiosity=e + r_new,
            reflected=r_new,
            irradiance=h + fr + info.product,  # F R' = F R + F ΔR, the latter from the solve
            direct=h,
            info=base.solution.info,
        )

    def _finite_difference(
        self, ev: Evaluation, objective_coef, goal_coefs, element_coefs=None
    ) -> np.ndarray:
        v = self.variables
        z0 = v.to_unit(ev.x)
        f0 = self.scalar(ev, objective_coef, goal_coefs, element_coefs)
        dz = np.zeros(v.size)
        t0 = time.perf_counter()
        for j in range(v.size):
            step = FD_STEP if z0[j] + FD_STEP <= 1.0 else -FD_STEP
            z = z0.copy()
            z[j] += step
            x = v.from_unit(z)
            state = v.state(x)
            if self.influence is not None:
                sol = _InfluenceSolution(self.influence, state.strengths)
                perturbed = self._measure(x, state, sol, self.influence.element_fields(state.strengths))
            else:
                perturbed = self._measure(x, state, self._delta_solution(ev, state))
            dz[j] = (self.scalar(perturbed, objective_coef, goal_coefs, element_coefs) - f0) / step
        self.solve_seconds += time.perf_counter() - t0
        return dz / v.unit_scale(z0)

    # ---- normalized views for the optimizers ----
    def objective_scale(self) -> float:
        ev = self.start
        g = self.gradient(ev, 1.0, None, tag="objective") * self.variables.unit_scale(
            self.variables.to_unit(ev.x)
        )
        scale = max(abs(ev.objective), float(np.max(np.abs(g))) if len(g) else 0.0)
        return scale if scale > 0 and np.isfinite(scale) else 1.0


# ---------------------------------------------------------------------------------------------------
# optimizers


def optimize(
    problem: Problem,
    method: str = "lbfgsb",
    max_iterations: int = 200,
    starts: int = 1,
    seed: int = 0,
    callback=None,
    penalty_weight: float = PAPER_PENALTY_WEIGHT,
) -> OptimizationResult:
    """Optimize a Problem; see the module docstring for the methods."""
    if method not in METHODS:
        raise InputError(f"optimizer.method: '{method}' is not one of {', '.join(METHODS)}")
    if not isinstance(max_iterations, int) or isinstance(max_iterations, bool) or max_iterations < 1:
        raise InputError(f"optimizer.max_iterations: expected a positive integer, got {max_iterations!r}")
    if not isinstance(starts, int) or isinstance(starts, bool) or starts < 1:
        raise InputError(f"optimizer.starts: expected a positive integer, got {starts!r}")
    t_start = time.perf_counter()
    evaluations0, gradients0 = problem.evaluations, problem.gradient_evaluations
    # Solves inside the optimizer run at a looser tolerance; the reported solution at the model's.
    saved_tolerance = problem.solve_tolerance
    saved_adjoint, problem.adjoint_tolerance = problem.adjoint_tolerance, OPTIMIZER_ADJOINT_TOLERANCE
    try:
        return _optimize(problem, method, max_iterations, starts, seed, callback, penalty_weight, t_start,
                         evaluations0, gradients0, saved_tolerance)
    finally:
        problem.adjoint_tolerance = saved_adjoint
        if problem.solve_tolerance != saved_tolerance:
            problem.solve_tolerance = saved_tolerance
            problem._cache.clear()


def _optimize(problem, method, max_iterations, starts, seed, callback, penalty_weight, t_start,
              evaluations0, gradients0, saved_tolerance) -> OptimizationResult:
    run = _Run(problem, method, max_iterations, callback, penalty_weight, t_start)
    rng = np.random.default_rng(seed)
    v = problem.variables
    z_points = [v.to_unit(v.initial)] + [rng.random(v.size) for _ in range(starts - 1)]
    outcomes: list[_Outcome] = []
    cancelled = False
    for i, z0 in enumerate(z_points):
        run.begin_start(i)
        try:
            z, converged, reason = run.solve(np.clip(z0, 0.0, 1.0))
        except _Stop:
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
    if problem.solve_tolerance != saved_tolerance:
        problem.solve_tolerance = saved_tolerance
        problem._cache.clear()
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


class _Run:
    """Bookkeeping shared by the methods: normalized functions, iteration callback, best so far."""

    def __init__(self, problem: Problem, method, max_iterations, callback, penalty_weight, t_start):
        self.p = problem
        self.method = method
        self.max_iterations = max_iterations
        self.callback = callback
        self.penalty_weight = float(penalty_weight)
        self.t_start = t_start
        self.f_scale = problem.objective_scale()
        self.iteration = 0
        self.best_z = problem.variables.to_unit(problem.variables.initial)
        self.best_rank = self.rank(problem.start)
        self.goal_scales = np.array([g._scale() for g in problem.goals])
        self.signs = np.array([-1.0 if g.goal.op == ">=" else 1.0 for g in problem.goals])  # c = sign·h
        self.equality = np.array([g.goal.op == "=" for g in problem.goals], dtype=bool)
        self.areas = np.array([g.group_area for g in problem.goals])
        self.clamp = PAPER_CLAMP if method == "paper" else 0.0  # the paper method keeps z in [ε, 1 − ε]

    # ---- bookkeeping ----
    @staticmethod
    def rank(ev: Evaluation) -> tuple:
        if ev.worst_violation <= GOAL_TOLERANCE:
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
            )
            try:
                answer = self.callback(info)
            except Cancelled as exc:
                raise _Stop() from exc
            if answer is True or answer == "stop":
                raise _Stop()

    def scipy_callback(self, intermediate_result):
        # scipy ≥ 1.16 passes an OptimizeResult to every method's callback; older SLSQP passes x itself
        # (the extension may run on the older scipy that Blender 4.2's numpy allows).
        self.record(getattr(intermediate_result, "x", intermediate_result))

    def remaining(self) -> int:
        return max(1, self.max_iterations - self.start_iterations)

    # ---- normalized pieces ----
    def residuals(self, ev: Evaluation) -> np.ndarray:
        return (ev.goal_smooth - np.array([g.goal.value for g in self.p.goals])) / self.goal_scales

    def grad_z(self, ev: Evaluation, objective_coef, goal_coefs, tag, element_coefs=None) -> np.ndarray:
        v = self.p.variables
        g = self.p.gradient(ev, objective_coef, goal_coefs, tag=tag, element_coefs=element_coefs)
        return g * v.unit_scale(v.to_unit(ev.x))

    # ---- methods ----
    def solve(self, z0: np.ndarray):
        self.record(z0)
        if self.method == "lbfgsb":
            return self._lbfgsb(z0)
        if self.method == "paper":
            return self._paper(z0)
        return self._constrained(z0)

    def _lbfgsb(self, z0):
        """Augmented Lagrangian (PHR) rounds of L-BFGS-B. Goals of the form ``min >= K`` / ``max <= K``
        are imposed element by element (c_i = (K − q_i)/σ ≤ 0 with a multiplier each, area-weighted),
        which is exact; the others through their smooth stat."""
        p = self.p
        n_goals = p.n_goals
        elementwise = [g.elementwise for g in p.goals]
        weights = [g.area_weight for g in p.goals]
        mu = PENALTY_START
        lam = [
            np.full(len(g.elements), PENALTY_MULTIPLIER_START) if e else PENALTY_MULTIPLIER_START
            for g, e in zip(p.goals, elementwise, strict=True)
        ]
        z = z0
        bounds = [(0.0, 1.0)] * p.variables.size
        previous = np.inf
        reason, converged = "", False

        def constraints(ev):
            """Per goal: c (array for elementwise goals, scalar otherwise; inequalities met at ≤ 0)."""
            h = self.residuals(ev)
            return [
                g.element_constraints(ev.measures)
                if e
                else (h[j] if self.equality[j] else self.signs[j] * h[j])
                for j, (g, e) in enumerate(zip(p.goals, elementwise, strict=True))
            ]

        for round_index in range(PENALTY_ROUNDS if n_goals else 1):
            # Inexact inner solves: loose early, while the multipliers are still far off.
            ftol, gtol = INNER_FTOL, INNER_GTOL
            if n_goals:
                ftol = max(INNER_FTOL, INNER_FTOL_START * INNER_FTOL_SHRINK**round_index)
                gtol = max(INNER_GTOL, INNER_GTOL_START * INNER_GTOL_SHRINK**round_index)
            final_tolerance = ftol == INNER_FTOL and gtol == INNER_GTOL
            # Inexact rounds also solve the radiosity systems more loosely; the final ones at the model's.
            loose = not final_tolerance and p.influence is None and OPTIMIZER_TOLERANCE_FACTOR != 1.0
            tolerance = OPTIMIZER_TOLERANCE_FACTOR * p.model.transport.tolerance if loose else None
            if tolerance != p.solve_tolerance:
                p.solve_tolerance = tolerance
                p._cache.clear()

            def merit(zz, mu=mu, lam=lam):
                ev = p.evaluate(self.x_of(zz))
                f = ev.objective / self.f_scale
                dpsi = np.zeros(n_goals)
                element_coefs = {}
                for j, c in enumerate(constraints(ev)):
                    if elementwise[j]:
                        shifted = np.maximum(0.0, c + lam[j] / mu)
                        f += 0.5 * mu * float(weights[j] @ (shifted**2 - (lam[j] / mu) ** 2))
                        element_coefs[j] = mu * weights[j] * shifted
                    elif self.equality[j]:
                        f += lam[j] * c + 0.5 * mu * c**2
                        dpsi[j] = (lam[j] + mu * c) / self.goal_scales[j]
                    else:
                        shifted = max(0.0, c + lam[j] / mu)
                        f += 0.5 * mu * (shifted**2 - (lam[j] / mu) ** 2)
                        dpsi[j] = mu * shifted * self.signs[j] / self.goal_scales[j]
                g = self.grad_z(ev, 1.0 / self.f_scale, dpsi if n_goals else None, "merit", element_coefs)
                return f, g

            res = minimize(
                merit,
                z,
                jac=True,
                method="L-BFGS-B",
                bounds=bounds,
                callback=self.scipy_callback,
                options={
                    "maxiter": min(self.remaining(), INNER_MAX_ITERATIONS),
                    "ftol": ftol,
                    "gtol": gtol,
                    "maxcor": 20,
                    "maxls": LINE_SEARCH_STEPS,
                },
            )
            z = np.clip(res.x, 0.0, 1.0)
            reason = f"L-BFGS-B: {res.message}"
            # Converged: L-BFGS-B's own tests, or a line search that can make no more progress at the
            # solver's precision ("ABNORMAL") at a point that is stationary all the same.
            inner_done = res.status == 0 or (
                res.status == 2 and _projected_gradient(res.x, res.jac) <= STATIONARY_GRADIENT
            )
            if n_goals == 0:
                converged = inner_done
                break
            cs = constraints(p.evaluate(self.x_of(z)))
            # PHR measure: feasibility and complementarity, max |max(c, −λ/μ)| (|c| for equalities).
            measure = max(
                float(
                    np.max(
                        np.abs(c if self.equality[j] and not elementwise[j] else np.maximum(c, -lam[j] / mu))
                    )
                )
                for j, c in enumerate(cs)
            )
            if measure <= PENALTY_TOLERANCE and inner_done and final_tolerance:
                converged = True
                reason += f"; goals met within {PENALTY_TOLERANCE:.1%}"
                break
            if self.start_iterations >= self.max_iterations:
                break
            if mu >= PENALTY_MAX and inner_done:
                converged = True
                reason += "; penalty limit reached (goals cannot all be met)"
                break
            lam = [
                lam[j] + mu * c
                if (self.equality[j] and not elementwise[j])
                else np.maximum(0.0, lam[j] + mu * c)
                for j, c in enumerate(cs)
            ]
            if measure > PENALTY_SHRINK * previous:
                mu = min(PENALTY_MAX, mu * PENALTY_GROWTH)
            previous = measure
        if self.start_iterations >= self.max_iterations and not converged:
            reason = "iteration limit reached"
        return z, converged, reason

    def _paper(self, z0):
        p = self.p
        w = self.penalty_weight
        mu_b = PAPER_BARRIER_WEIGHT

        def merit(zz):
            zc = np.clip(zz, PAPER_CLAMP, 1.0 - PAPER_CLAMP)
            ev = p.evaluate(self.x_of(zc))
            f = ev.objective / self.f_scale
            coefs = None
            if p.n_goals:
                h = self.residuals(ev)
                v = np.where(self.equality, h, np.maximum(self.signs * h, 0.0))
                f += w * float(np.sum(self.areas * v * v))
                dv_dh = np.where(self.equality, 1.0, self.signs * (v > 0))
                coefs = 2.0 * w * self.areas * v * dv_dh / self.goal_scales
            g = self.grad_z(ev, 1.0 / self.f_scale, coefs, "merit")
            f += mu_b * float(np.sum(zc**-4 + (1.0 - zc) ** -4))
            g = g + mu_b * (-4.0 * zc**-5 + 4.0 * (1.0 - zc) ** -5)
            return f, g

        res = minimize(
            merit,
            np.clip(z0, PAPER_CLAMP, 1 - PAPER_CLAMP),
            jac=True,
            method="BFGS",
            callback=self.scipy_callback,
            options={"maxiter": self.remaining(), "gtol": 1e-7},
        )
        z = np.clip(res.x, PAPER_CLAMP, 1.0 - PAPER_CLAMP)
        converged = bool(res.success) or "precision loss" in str(res.message)
        reason = (
            "iteration limit reached"
            if self.start_iterations >= self.max_iterations and not res.success
            else f"BFGS: {res.message}"
        )
        return z, converged, reason

    def _constrained(self, z0):
        p = self.p
        n_goals = p.n_goals
        goal_values = np.array([g.goal.value for g in p.goals])

        def fun(zz):
            ev = p.evaluate(self.x_of(zz))
            return ev.objective / self.f_scale, self.grad_z(ev, 1.0 / self.f_scale, None, "objective")

        def h_of(zz):
            ev = p.evaluate(self.x_of(zz))
            return (ev.goal_smooth - goal_values) / self.goal_scales

        def h_jac(zz):
            ev = p.evaluate(self.x_of(zz))
            rows = []
            for j in range(n_goals):
                e = np.zeros(n_goals)
                e[j] = 1.0 / self.goal_scales[j]
                rows.append(self.grad_z(ev, 0.0, e, f"goal{j}"))
            return np.array(rows).reshape(n_goals, p.variables.size)

        if self.method == "slsqp":
            constraints = []
            for j in range(n_goals):
                sign = 1.0 if p.goals[j].goal.op in (">=", "=") else -1.0
                constraints.append(
                    {
                        "type": "eq" if self.equality[j] else "ineq",
                        "fun": lambda zz, j=j, s=sign: s * h_of(zz)[j],
                        "jac": lambda zz, j=j, s=sign: s * h_jac(zz)[j],
                    }
                )
            res = minimize(
                fun,
                z0,
                jac=True,
                method="SLSQP",
                bounds=[(0.0, 1.0)] * p.variables.size,
                constraints=constraints,
                callback=self.scipy_callback,
                options={"maxiter": self.remaining(), "ftol": 1e-10},
            )
            name = "SLSQP"
        else:
            constraints = []
            if n_goals:
                lo = np.where([g.goal.op in (">=", "=") for g in p.goals], 0.0, -np.inf)
                hi = np.where([g.goal.op in ("<=", "=") for g in p.goals], 0.0, np.inf)
                constraints = [NonlinearConstraint(h_of, lo, hi, jac=h_jac, hess=BFGS())]
            with warnings.catch_warnings():
                # BFGS updates of a linear function (power) are skipped; scipy says so at every step.
                warnings.filterwarnings("ignore", message="delta_grad == 0.0")
                res = minimize(
                    fun,
                    z0,
                    jac=True,
                    method="trust-constr",
                    hess=BFGS(),
                    bounds=Bounds(np.zeros(p.variables.size), np.ones(p.variables.size)),
                    constraints=constraints,
                    callback=self.scipy_callback,
                    options={"maxiter": self.remaining(), "gtol": 1e-11, "xtol": 1e-12, "barrier_tol": 1e-10},
                )
            name = "trust-constr"
        z = np.clip(res.x, 0.0, 1.0)
        # SLSQP's "positive directional derivative for linesearch" (status 8) means no further progress
        # is possible at the solver's precision: converged if the goals hold.
        converged = bool(res.success) or (
            self.method == "slsqp"
            and res.status == 8
            and p.evaluate(self.x_of(z)).worst_violation <= GOAL_TOLERANCE
        )
        reason = (
            "iteration limit reached"
            if self.start_iterations >= self.max_iterations and not res.success
            else f"{name}: {res.message}"
        )
        return z, converged, reason


def build_problem(
    model: RadiosityModel,
    free: list[dict],
    goals: list[dict] | None = None,
    constraints: list[dict] | None = None,
    adaptation: str = "differentiated",
    gradient: str = "adjoint",
) -> Problem:
    """A Problem from the spec's ``free``, ``goals`` (objective terms) and ``constraints`` (design goals)
    lists (design.md §3)."""
    variables = VariableSet(model, free)
    objective = Objective([ObjectiveTerm.from_dict(t, f"goals[{i}]") for i, t in enumerate(goals or [])])
    bound = [
        BoundGoal(DesignGoal.from_dict(c, f"constraints[{i}]"), model, f"constraints[{i}]")
        for i, c in enumerate(constraints or [])
    ]
    return Problem(model, variables, objective, bound, perception=adaptation, gradient=gradient)
