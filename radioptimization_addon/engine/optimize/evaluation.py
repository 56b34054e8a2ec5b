"""A design problem over a radiosity model: evaluation of a design x and exact gradients (paper §4.4).

``BoundProblem(model, free, terms, goals)`` evaluates a design x: the lighting state (variables.py), one
radiosity solve (warm-started from the previous ones), the per-element measures (B, irradiance,
brightness), every objective term (objectives.py) and every goal (goals.py). Its ``gradient`` returns
∂/∂x of any combination  a · objective + Σ_j b_j · goal_j  with

- ``"adjoint"`` (default): exact, one transposed solve per channel for all variables at once. With
  g_B = ∂f/∂B, g_I = ∂f/∂irradiance on the active sides (the objective's and goals' cotangent, pulled
  back through perception), solve (I − Fᵀ diag ρ) λ = g_B + Fᵀ g_I; then ∂f/∂ρ = λ ∘ irradiance,
  ∂f/∂H = g_I + ρ ∘ λ, ∂f/∂E = g_B, which variables.py chains to powers, reflectances, spot directions
  and exponents. Power-only problems skip all solves: B is linear in the strengths, and
  ``InfluenceFactors`` (one solve per free source, once) give B, irradiance and ∂f/∂s in O(N·K).
- ``"finite_difference"``: the paper's estimate (§4.4): per variable a forward step of 10⁻⁶ in
  normalized coordinates, solved as a *delta* system (I − ρ'F) ΔR = (ρ'∘H' − ρ∘H) + (ρ' − ρ)∘F R
  (the paper's shooting of the delta emission), so it stays accurate at the solver's tolerance; all
  variables' systems side by side in one lockstep solve. For verification and the benchmark.

``sensitivities`` makes the same forward differences into a first-order model of every goal row at
once (``constraint_rows``: each element of an elementwise goal, one row per other goal) and of the
objective, for optimize/sqp.py: n variables cost one lockstep solve of 3n columns (warm-started from a
nearby design's), where the adjoint would need one solve per row.

Every forward solve starts from the least-residual combination of the last ``WARM_SOLUTIONS``
solutions (solver.SolutionSpan), every adjoint solve likewise from its own kind's; forward and adjoint
solves stop at ``forward_tolerance`` and ``adjoint_tolerance`` (None: the model's; the optimizers set the
adjoint's, multistart.py, and L-BFGS-B's rounds the forward one, penalty.py); a gradient asked again for
the same evaluation and coefficients (a line search landing on a cached point) is not solved again.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError
from ..goals import BoundGoal
from ..objectives import Cotangent, Measures, Objective, TermLibrary
from ..perception import Perception
from ..problem import DesignGoal, DesignProblem, FreeVariable, ObjectiveTerm, check_scene
from ..radiosity import RadiosityModel, Solution
from ..results import GoalResult
from ..solver import SolutionSpan
from ..variables import InfluenceFactors, LightingState, VariableSet
from ..work_planes import plane_irradiance

GRADIENT_MODES = ("adjoint", "finite_difference")
FD_STEP = 1e-6  # normalized coordinates
CACHE_SIZE = 16
WARM_SOLUTIONS = 12  # recent solutions whose best combination starts the next solve (solver.SolutionSpan)
NEAR_DUPLICATE = 1e-10  # designs this close (max normalized distance) share one evaluation (evaluate)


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
    goals_met: bool  # every goal satisfied (DesignGoal.satisfied: within 1% of its value)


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


class BoundProblem:
    """A design problem's terms and goals over a model's VariableSet, with values and exact gradients.
    ``goal_indices``: each goal's index among the spec's constraints, for messages (default 0, 1, ...)."""

    def __init__(
        self,
        model: RadiosityModel,
        free: Sequence[FreeVariable],
        terms: Sequence[ObjectiveTerm] = (),
        goals: Sequence[DesignGoal] = (),
        adaptation: str = "differentiated",
        gradient: str = "adjoint",
        use_influence: bool | None = None,
        goal_indices: Sequence[int] | None = None,
        include_emitters: bool = False,
        shape: LightingState | None = None,
        column_cache: dict | None = None,
        library: TermLibrary | None = None,
    ):
        """``shape``: a power-only problem at the reflectances and spot shapes of another design's lighting
        state (``power_subproblem``), instead of the scene's; ``column_cache``: its influence factors'
        shared solves (variables.InfluenceFactors); ``library``: the terms of another problem on the same
        model with the same adaptation and emitters setting (a power subproblem's parent's: they depend
        on nothing else, and building them takes ~3 ms on the conference room, a hop's ~3%). Its
        perception comes with it: with ``fixed`` adaptation the α frozen at the parent's start, so a
        subproblem evaluates a design as its parent does."""
        if gradient not in GRADIENT_MODES:
            raise InputError(f"optimizer.gradient: '{gradient}' is not one of {', '.join(GRADIENT_MODES)}")
        self.model = model
        self.shape = shape
        self.free = tuple(free)
        self._rebuild = {"terms": tuple(terms), "goals": tuple(goals), "adaptation": adaptation,
                         "goal_indices": goal_indices, "include_emitters": include_emitters}
        self.variables = VariableSet(model, free, cosn=() if shape is None else shape.spot_direction)
        if self.variables.size == 0:
            raise InputError("free: no free variables to optimize")
        self.objective = Objective(terms)
        if library is None:
            library = TermLibrary(model, Perception(model, adaptation), include_emitters)
        self.perception = library.perception
        self.library = library
        indices = range(len(goals)) if goal_indices is None else goal_indices
        self.goals = [BoundGoal(g, model, f"constraints[{i}]") for i, g in zip(indices, goals, strict=True)]
        self.planes = {g.goal.work_plane: g.plane for g in self.goals if g.plane is not None}  # work planes
        self.gradient_mode = gradient
        self.coefficients = self.objective.coefficients()
        self.evaluations = 0
        self.gradient_evaluations = 0
        self.solve_seconds = 0.0
        self._cache: OrderedDict[bytes, Evaluation] = OrderedDict()
        self._warm_adjoint: dict[str, SolutionSpan] = {}  # per kind of scalar (gradient's tag)
        self.column_cache: dict = {}  # the power subproblems' shared solves (power_subproblem)
        self._linear_jacobians: dict[int, np.ndarray] = {}  # element_constraint_jacobian's, per goal
        self.reset()  # and: the forward solves' span, no last gradient
        self.adjoint_tolerance: float | None = None  # None: the model's (Settings.tolerance)
        self.forward_tolerance: float | None = None  # likewise, for evaluate's solves
        if use_influence is None:
            use_influence = self.variables.power_only and gradient == "adjoint"
        self.influence = None
        if use_influence or shape is not None:
            if not (self.variables.power_only or (shape is not None and all(
                    f.variable == "power" for f in self.free))):
                raise InputError("influence factors need a power-only problem")
            t0 = time.perf_counter()
            self.influence = InfluenceFactors(
                model,
                reflectance=None if shape is None else shape.reflectance,
                units=self.variables.base_units if shape is None else shape.units,
                sources=sorted({k for _, k in self.variables.power_variables}),
                strengths=self.variables.base_strengths,
                column_cache=column_cache,
            )
            self.solve_seconds += time.perf_counter() - t0
        start = self.evaluate(self.variables.initial)
        for g, value in zip(self.goals, start.goal_smooth, strict=True):
            g.set_scale(value, start.measures)
        self._cache.clear()
        self.start = self.evaluate(self.variables.initial)

    # A problem sent to a worker process (multistart.py) leaves its cached evaluations behind.
    def __getstate__(self):
        state = dict(self.__dict__)
        state["_cache"] = OrderedDict()
        state["_last_gradient"] = None
        state["column_cache"] = {}
        return state

    def power_subproblem(self, x: np.ndarray, column_cache: dict | None = None) -> BoundProblem:
        """The problem over this one's free powers alone, every other variable held at design ``x``'s
        values (reflectances, spot directions and exponents): radiosity is then linear in the powers, so
        its evaluations are influence factors, without a solve (multistart.py's hops). Its
        designs are this problem's ``x`` with the powers replaced (``with_powers``). ``column_cache``:
        a dict kept across subproblems, so that a source's solve at a reflectance and shape it had in an
        earlier subproblem is reused (variables.InfluenceFactors). Not for problems with work planes
        (their points' direct light follows the scene's spot shapes)."""
        if self.planes:
            raise ValueError("a power subproblem with work planes")
        free = [f for f in self.free if f.variable == "power"]
        return BoundProblem(self.model, free, **self._rebuild, shape=self.variables.state(x),
                            column_cache=column_cache, library=self.library)

    def on_model(self, model: RadiosityModel) -> BoundProblem:
        """This problem (variables, terms, goals, settings) bound to another model of the same scene and
        mesh (optimize/recast.py: its form factors cast again); goal scales and start from that model."""
        return BoundProblem(model, self.free, **self._rebuild, gradient=self.gradient_mode,
                            use_influence=self.influence is not None and self.shape is None)

    def powers_of(self, x: np.ndarray, sub: BoundProblem) -> np.ndarray:
        """A power subproblem's design: design ``x``'s free powers in ``sub``'s variable order."""
        by_source = {k: float(x[i]) for i, k in self.variables.power_variables}
        return np.array([by_source[k] for _, k in sub.variables.power_variables])

    def with_powers(self, x: np.ndarray, sub: BoundProblem, powers: np.ndarray) -> np.ndarray:
        """Design ``x`` with its free powers set to a power subproblem's design ``powers``."""
        out = np.array(x, dtype=np.float64)
        by_source = {k: float(powers[i]) for i, k in sub.variables.power_variables}
        for i, k in self.variables.power_variables:
            out[i] = by_source[k]
        return out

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
        state = self._state(x)
        t0 = time.perf_counter()
        fields = None
        if self.influence is not None:
            solution = _InfluenceSolution(self.influence, state.strengths)
            fields = self.influence.element_fields(state.strengths)
        else:
            solution = self.model.solve(state.strengths, state.reflectance, state.units, x0=self._warm_forward,
                                        tolerance=self.forward_tolerance)
        self.solve_seconds += time.perf_counter() - t0
        ev = self._measure(x, state, solution, fields)
        self.evaluations += 1
        self._cache[key] = ev
        if len(self._cache) > CACHE_SIZE:
            self._cache.popitem(last=False)
        return ev

    def _state(self, x: np.ndarray) -> LightingState:
        if self.shape is None:
            return self.variables.state(x)
        strengths = self.shape.strengths.copy()
        for i, k in self.variables.power_variables:
            strengths[k] = x[i]
        return replace(self.shape, strengths=strengths)

    def _measure(self, x, state: LightingState, solution: Solution, fields=None) -> Evaluation:
        """``fields``: the elements' (B, irradiance) when known (influence factors), else from the solution."""
        if fields is None:
            fields = self.model.element_values(solution.radiosity), self.model.element_values(solution.irradiance)
        b, h = fields
        points = {}
        if self.planes:
            reflected = (self.influence.reflected(state.strengths) if isinstance(solution, _InfluenceSolution)
                         else solution.reflected)
            points = plane_irradiance(self.planes, reflected, state)
        m = Measures(b, h, self.perception.evaluate(b), state.strengths, state.flux_per_strength, points)
        terms = self.library.values(m)
        smooth = np.array([g.smooth(m) for g in self.goals])
        exact = np.array([g.exact(m) for g in self.goals])
        worst = max((g.violation(v) for g, v in zip(self.goals, exact, strict=True)), default=0.0)
        met = all(g.goal.satisfied(v) for g, v in zip(self.goals, exact, strict=True))
        return Evaluation(x, state, solution, m, terms, self.objective.value(terms), smooth, exact, worst, met)

    def goal_results(self, ev: Evaluation) -> list[GoalResult]:
        return [GoalResult(g.goal, float(v), g.violation(v), g.goal.target, g.extent())
                for g, v in zip(self.goals, ev.goal_exact, strict=True)]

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
    def element_constraint_jacobian(self, j: int) -> np.ndarray | None:
        """∂c_i/∂x (goal ``j``'s elements × the variables) of an elementwise goal when its constraints
        are linear in the design: a power-only problem on influence factors (its fields are Σ s_k ×
        source k's) whose goal values are linear in the fields (``BoundGoal.linear_in_fields``). The
        same at every design, so made once: one product per source instead of an adjoint-free gradient
        per element (constrained.py's active sets reach hundreds of a wall's elements). None otherwise."""
        g = self.goals[j]
        if self.influence is None or not (g.elementwise and g.linear_in_fields):
            return None
        jac = self._linear_jacobians.get(j)
        if jac is None:
            jac = np.zeros((g.count, self.variables.size))
            for i, k in self.variables.power_variables:
                jac[:, i] = g.element_constraint_slopes(*self.influence.source_element_fields(k))
            jac.setflags(write=False)
            self._linear_jacobians[j] = jac
        return jac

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
        # Work planes: the direct part of their points' light is differentiated here, the indirect part
        # (G R) joins the adjoint solve as the cotangent Gᵀg on the reflected radiosity R.
        d_points = np.zeros(self.variables.size)
        d_reflected = None
        for key, g in cot.points.items():
            plane = self.planes[key]
            d_points += self.variables.point_gradient(ev.x, ev.state, plane.light.sources, g)
            gr = plane.reflected_cotangent(g)
            d_reflected = gr if d_reflected is None else d_reflected + gr
        if self.influence is not None:
            ds = self.influence.strength_gradient(d_b, cot.irradiance) + cot.strength
            if d_reflected is not None:
                ds = ds + self.influence.reflected_gradient(d_reflected)
            grad = np.zeros(self.variables.size)
            for i, src in self.variables.power_variables:
                grad[i] = ds[src]
            return grad + d_points
        na = model.n_active
        g_b = model.visible_sides(d_b)
        g_i = model.visible_sides(cot.irradiance)
        t0 = time.perf_counter()
        tr = model.transport
        rho = model.side_values(ev.state.reflectance)
        if tag not in self._warm_adjoint:
            self._warm_adjoint[tag] = SolutionSpan(na, WARM_SOLUTIONS)
        rhs = g_b + tr.spread(g_i)
        if d_reflected is not None:
            rhs = rhs + d_reflected
        lam, _ = tr.solve_adjoint(rho, rhs, x0=self._warm_adjoint[tag], tolerance=self.adjoint_tolerance)
        self.solve_seconds += time.perf_counter() - t0
        return d_points + self.variables.gradient(
            ev.x,
            ev.state,
            d_direct=g_i + rho * lam,
            d_emission=g_b,
            d_side_reflectance=lam * ev.solution.irradiance,
            d_strength=cot.strength,
        )

    def _delta_solutions(self, base: Evaluation, states: list[LightingState], tolerance: float | None = None,
                         x0: np.ndarray | None = None) -> tuple[list[Solution], np.ndarray]:
        """The solutions at nearby states, each solved for its change ΔR = R' − R (the paper's shooting of
        the delta emission): (I − ρ'F) ΔR = (ρ'∘H' − ρ∘H) + (ρ' − ρ)∘(F R), all states' systems side by
        side in one lockstep solve (their 3 channels each; one product with F per step for all). The
        base solve's own residual is left out, so differences stay accurate at any solver tolerance.
        ``tolerance``: the solves' (relative to each change; None: the model's); ``x0``: a guess of the
        ΔR columns (n, 3 · len(states)), e.g. those of the last call. Returns the solutions and ΔR."""
        model = self.model
        tr = model.transport
        rho0 = model.side_values(base.state.reflectance)
        r = base.solution.reflected
        fr = base.solution.irradiance - base.solution.direct  # F R
        rhos, rhss, directs = [], [], []
        for state in states:
            rho = model.side_values(state.reflectance)
            h = model.direct(state.strengths, state.units)
            rhos.append(rho)
            rhss.append(rho * h - rho0 * base.solution.direct + (rho - rho0) * fr)
            directs.append(h)
        rhs = np.hstack(rhss)
        guess = x0 if x0 is not None and x0.shape == rhs.shape else None
        dr, info = tr.solve(np.hstack(rhos), rhs, x0=guess, tolerance=tolerance)
        out = []
        for j, (state, h) in enumerate(zip(states, directs, strict=True)):
            r_new = r + dr[:, 3 * j:3 * j + 3]
            out.append(Solution(
                radiosity=model.emission(state.strengths) + r_new,
                reflected=r_new,
                irradiance=h + fr + info.product[:, 3 * j:3 * j + 3],  # F R' = F R + F ΔR, from the solve
                direct=h,
                info=base.solution.info,
            ))
        return out, dr

    def _perturbed(self, ev: Evaluation, tolerance: float | None = None, x0: np.ndarray | None = None
                   ) -> tuple[np.ndarray, list[Evaluation], np.ndarray | None]:
        """Per variable j a forward step of ``FD_STEP`` in normalized coordinates (backward at the upper
        bound): the steps (n,), the designs measured there and the delta solves' ΔR (None on influence
        factors, whose designs need no solve)."""
        v = self.variables
        z0 = v.to_unit(ev.x)
        steps = np.where(z0 + FD_STEP <= 1.0, FD_STEP, -FD_STEP)
        xs = []
        for j in range(v.size):
            z = z0.copy()
            z[j] += steps[j]
            xs.append(v.from_unit(z))
        states = [self._state(x) for x in xs]
        if self.influence is not None:
            return steps, [self._measure(x, st, _InfluenceSolution(self.influence, st.strengths),
                                         self.influence.element_fields(st.strengths))
                           for x, st in zip(xs, states, strict=True)], None
        solutions, dr = self._delta_solutions(ev, states, tolerance, x0)
        return steps, [self._measure(x, st, sol) for x, st, sol in zip(xs, states, solutions, strict=True)], dr

    def _finite_difference(
        self, ev: Evaluation, objective_coef, goal_coefs, element_coefs=None
    ) -> np.ndarray:
        v = self.variables
        f0 = self.scalar(ev, objective_coef, goal_coefs, element_coefs)
        t0 = time.perf_counter()
        steps, perturbed, _ = self._perturbed(ev)
        dz = np.array([(self.scalar(m, objective_coef, goal_coefs, element_coefs) - f0) / h
                       for m, h in zip(perturbed, steps, strict=True)])
        self.solve_seconds += time.perf_counter() - t0
        return dz / v.unit_scale(v.to_unit(ev.x))

    # ---- every goal as constraints, as rows, and their first-order model (optimize/sqp.py) ----
    def goal_constraints(self, ev: Evaluation) -> list:
        """Per goal, normalized and met when ≤ 0 (an equality's when 0): an elementwise goal's per-element
        constraints (``BoundGoal.element_constraints``, an array), any other goal's residual
        h = (smooth − K)/σ as −h for ``>=``, h for ``<=`` and ``=`` (a float)."""
        out = []
        for g, smooth in zip(self.goals, ev.goal_smooth, strict=True):
            if g.elementwise:
                out.append(g.element_constraints(ev.measures))
            else:
                h = g.residual(float(smooth))
                out.append(-h if g.goal.op == ">=" else h)
        return out

    def constraint_rows(self, ev: Evaluation) -> np.ndarray:
        """Every goal as rows c_r met when ≤ 0: ``goal_constraints`` with an equality's h as two rows, h
        and −h."""
        out = [[c, -c] if g.goal.op == "=" and not g.elementwise else np.atleast_1d(c)
               for g, c in zip(self.goals, self.goal_constraints(ev), strict=True)]
        return np.concatenate(out) if out else np.zeros(0)

    def sensitivities(self, ev: Evaluation, tolerance: float | None = None, x0: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """∂objective/∂z (n,) and ∂c_r/∂z (rows × n) of every row (``constraint_rows``) in normalized
        coordinates, by forward differences whose changes are solved as delta systems (``_perturbed``:
        one lockstep solve of all variables' systems, so ~3 · n columns per product; accurate to the
        solve's ``tolerance`` relative to each change, and the step's O(FD_STEP) second-order error).
        ``x0``: the ΔR of a nearby design's call (the third value returned), a warm start."""
        t0 = time.perf_counter()
        steps, perturbed, dr = self._perturbed(ev, tolerance, x0)
        rows = self.constraint_rows(ev)
        gradient = np.array([(m.objective - ev.objective) / h for m, h in zip(perturbed, steps, strict=True)])
        jacobian = np.empty((len(rows), len(steps)))
        for j, (m, h) in enumerate(zip(perturbed, steps, strict=True)):
            jacobian[:, j] = (self.constraint_rows(m) - rows) / h
        self.solve_seconds += time.perf_counter() - t0
        self.gradient_evaluations += 1
        return gradient, jacobian, dr

    # ---- normalized views for the optimizers ----
    def objective_scale(self) -> float:
        ev = self.start
        g = self.gradient(ev, 1.0, None, tag="objective") * self.variables.unit_scale(
            self.variables.to_unit(ev.x)
        )
        scale = max(abs(ev.objective), float(np.max(np.abs(g))) if len(g) else 0.0)
        return scale if scale > 0 and np.isfinite(scale) else 1.0


def build_problem(model: RadiosityModel, design: DesignProblem, terms: Sequence[ObjectiveTerm] | None = None,
                  gradient: str = "adjoint", use_influence: bool | None = None) -> BoundProblem:
    """The BoundProblem of a design problem on a model (its objects checked against the model's scene).
    ``terms`` replaces the problem's objective terms (the study driver's normalized weights); only the
    active goals are bound."""
    check_scene(design, model.scene)
    return BoundProblem(model, design.free, design.terms if terms is None else terms, design.active_goals,
                        adaptation=design.optimizer.adaptation, gradient=gradient, use_influence=use_influence,
                        goal_indices=design.active_goal_paths,
                        include_emitters=design.optimizer.perception_includes_emitters)
