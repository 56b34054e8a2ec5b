"""The study driver: one design problem on one scene, from the radiosity model to the optimized design.

The headless CLI, the panel's operators and scripts all run a study through ``StudyDriver`` (or
``run_study``, which runs every step): build the radiosity model (or take a cached one), solve and
summarize the baseline, set up the optimization (the objective terms' weights divided by their baseline
magnitudes when ``optimizer.normalize_terms`` is on) and optimize. Results are typed records
(results.py); the report tables (report.py) are built from them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from . import light_units
from .blas_threads import with_one_blas_thread
from .errors import InputError
from .goals import BoundGoal
from .objectives import PERCEPTUAL_TERMS, Measures, Objective, TermLibrary
from .optimize import BoundProblem, OptimizationResult, build_problem, optimize
from .optimize.recast import recast_and_polish
from .perception import Perception
from .photometry import LUMINOUS_EFFICACY, illuminance_lx
from .problem import TASK_PRESETS, DesignProblem, ObjectiveTerm, check_scene, with_beam_bounds
from .radiosity import RadiosityModel, Solution
from .results import GoalResult, Luminaire, VariableResult
from .targets import unlit_warnings
from .work_planes import plane_irradiance, plane_row, plane_sensors


@dataclass
class StateSummary:
    """One lighting state: the objective (as optimized), every library term, total power, each goal."""

    objective: float
    terms: dict[str, float]
    power_W: float
    goals: list[GoalResult]

    def as_dict(self) -> dict:
        return {"objective": self.objective, "terms": dict(self.terms), "power_W": self.power_W}


@dataclass
class Study:
    design: DesignProblem
    model: RadiosityModel
    baseline_solution: Solution
    baseline: StateSummary
    result: OptimizationResult | None
    final_solution: Solution
    final: StateSummary
    seconds: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)

    @property
    def variables(self) -> list[VariableResult]:
        return [] if self.result is None else list(self.result.variables)

    def uniformity(self, goal, baseline: bool = False) -> float | None:
        """U0 = min/avg illuminance over an illuminance goal's target (its faces or work-plane points) in
        the result state (or the baseline's); None for other quantities."""
        if goal.quantity != "illuminance":
            return None
        solution, state = self._state(baseline)
        if goal.faces is None and goal.work_plane is None:
            return illuminance_uniformity(self.model, solution, goal.objects)
        bound = BoundGoal(replace(goal, stat="uniformity", value=max(min(goal.value, 1.0), 0.0)), self.model)
        planes = {goal.work_plane: bound.plane} if bound.plane is not None else None
        return bound.exact(measures(self.model, solution, Perception(self.model), planes, state))

    def _state(self, baseline: bool):
        """(solution, LightingState or None for the scene's own) of the result or the baseline."""
        if baseline or self.result is None:
            return self.baseline_solution, None
        return self.final_solution, self.result.state

    def work_plane_rows(self, baseline: bool = False) -> list[dict]:
        """Report ``work_planes[]``: each work plane of the active goals once, in the result state (or
        the baseline's), with the EN 12464-1 requirement of a preset its goals came from."""
        solution, state = self._state(baseline)
        rows, seen = [], set()
        for goal in self.design.active_goals:
            plane = goal.work_plane
            if plane is None or plane in seen:
                continue
            seen.add(plane)
            sensors = plane_sensors(self.model, plane)
            preset = next((TASK_PRESETS[g.preset] for g in self.design.active_goals
                           if g.work_plane == plane and g.preset is not None), None)
            rows.append(plane_row(sensors, plane_irradiance({plane: sensors}, solution.reflected, state)[plane],
                                  preset))
        return rows

    @property
    def luminaires(self) -> list[Luminaire]:
        """The luminaire schedule of the result state (the baseline's for a solve-only study)."""
        return luminaire_schedule(self.model, None if self.result is None else self.result.state)


def measures(model: RadiosityModel, solution: Solution, perception: Perception, planes=None,
             state=None) -> Measures:
    """The measures (element radiosity, irradiance, brightness field, source strengths, and the points of
    the work planes ``planes``, {WorkPlane: PlaneSensors}) of the scene's own lighting state (or of
    ``state``, a variables.LightingState), solved as ``solution``."""
    b = model.element_values(solution.radiosity)
    return Measures(
        element_radiosity=b,
        element_irradiance=model.element_values(solution.irradiance),
        field=perception.evaluate(b),
        strengths=model.strengths() if state is None else state.strengths,
        flux_per_strength=np.array([src.flux_per_strength for src in model.sources]) if state is None
        else state.flux_per_strength,
        points=plane_irradiance(planes, solution.reflected, state) if planes else {},
    )


def summarize(model, solution, design: DesignProblem, perception: Perception, terms=None) -> StateSummary:
    """Objective (of ``terms``, default the problem's), every library term, total power and the exact
    values of the active goals in the scene's own state."""
    terms = design.terms if terms is None else terms
    bounds = [BoundGoal(goal, model, f"constraints[{i}]")
              for i, goal in zip(design.active_goal_paths, design.active_goals, strict=True)]
    m = measures(model, solution, perception, {b.goal.work_plane: b.plane for b in bounds if b.plane is not None})
    values = TermLibrary(model, perception, design.optimizer.perception_includes_emitters).values(m)
    objective = Objective(terms).value(values) if terms else 0.0
    goals = []
    for bound in bounds:
        achieved = float(bound.exact(m))
        goals.append(GoalResult(bound.goal, achieved, bound.violation(achieved), bound.goal.target,
                                bound.extent()))
    return StateSummary(float(objective), {k: float(v) for k, v in values.items()}, float(values["power"]), goals)


def normalized_terms(design: DesignProblem, baseline_terms: dict) -> tuple[ObjectiveTerm, ...]:
    """The problem's objective terms, each weight divided by a baseline scale when
    ``optimizer.normalize_terms`` is on (the default): weights then compare *relative* changes ("1% less
    power is worth 1% more clarity"), whatever the terms' units (W, brils, ...). Off, the objective is
    the paper's raw weighted sum (eq. 10).

    The scale of ``energy`` and ``power`` is the term's own baseline magnitude. Every perceptual term
    (brightness, non_uniform, peripheral and the impressions) is in brils and shares one scale, the
    baseline *brightness*: an impression is a sum of terms that nearly cancel (clear's baseline can be
    −0.05 one seed and −2 the next), so dividing by its own baseline would swing its weight with the
    last bits of the form factors. A scale that is zero at the baseline leaves the weight as given."""
    if not design.optimizer.normalize_terms:
        return design.terms
    out = []
    for t in design.terms:
        key = "brightness" if t.term in PERCEPTUAL_TERMS else t.term
        scale = abs(float(baseline_terms.get(key, 0.0)))
        out.append(replace(t, weight=t.weight / scale) if scale > 1e-12 else t)
    return tuple(out)


class StudyDriver:
    """One study, step by step. ``model``: a model already built for the scene (the panel's cache);
    otherwise ``build_model`` builds it. ``progress(stage, fraction)`` during form factors."""

    def __init__(self, design: DesignProblem, scene=None, model: RadiosityModel | None = None, progress=None):
        if model is None and scene is None:
            raise ValueError("a scene or a model")
        self.design = design
        # the model resolves every beam the study may choose (a given model was built so: job.gather)
        self.scene = with_beam_bounds(design, scene) if scene is not None else model.scene
        self.progress = progress
        self.model = model
        self.seconds: dict[str, float] = {}
        self.perception: Perception | None = None
        self.baseline_solution: Solution | None = None
        self.baseline: StateSummary | None = None
        self.problem: BoundProblem | None = None
        self.warnings: list[str] = []
        check_scene(design, self.scene)

    @with_one_blas_thread
    def build_model(self) -> RadiosityModel:
        if self.model is None:
            t0 = time.perf_counter()
            self.model = RadiosityModel(self.scene, self.design.engine_settings(), progress=self.progress)
            self.seconds["form_factors"] = time.perf_counter() - t0
        return self.model

    @with_one_blas_thread
    def solve_baseline(self) -> StateSummary:
        """The scene's own state: solution and summary (objective of the problem's own terms)."""
        model = self.build_model()
        t0 = time.perf_counter()
        self.baseline_solution = model.solve()
        self.seconds["solve"] = time.perf_counter() - t0
        self.perception = Perception(model, self.design.optimizer.adaptation)
        self.baseline = summarize(model, self.baseline_solution, self.design, self.perception)
        self.warnings = unlit_warnings(model, self.design.active_goals, self.design.active_goal_paths)
        return self.baseline

    def set_up(self) -> BoundProblem:
        """The optimization problem (the same for the CLI and the panel); the baseline summary then states
        the objective as optimized (normalized weights)."""
        design = self.design
        if not design.free:
            raise InputError("free: nothing to optimize (no free variables); use --solve-only for a baseline")
        if not design.terms and not design.active_goals:
            raise InputError("goals: no objective terms and no enabled constraints to optimize for")
        if self.baseline is None:
            self.solve_baseline()
        terms = normalized_terms(design, self.baseline.terms)
        self.problem = build_problem(self.build_model(), design, terms=terms)
        self.baseline = self._in_problem_terms(self.baseline)
        return self.problem

    def _in_problem_terms(self, raw: StateSummary) -> StateSummary:
        """A baseline summary with its objective in the problem's (normalized) terms."""
        terms = self.problem.objective.terms
        objective = float(Objective(terms).value(raw.terms)) if terms else 0.0
        return StateSummary(objective, raw.terms, raw.power_W, raw.goals)

    def optimize(self, on_iteration=None) -> OptimizationResult:
        """``on_iteration(IterationInfo)`` per optimizer iteration (it may raise ``Cancelled`` to stop with
        the best design so far). Method auto with ``recast_sides`` then recasts the found design's
        brightest sides and polishes it there, and the same for the search's runner-up in another basin
        (optimize/recast.py): the driver's model and problem become the better one's, and the baseline is
        solved again on that model (its normalized weights stay the first baseline's, so the objective is
        the one the search optimized)."""
        t0 = time.perf_counter()
        problem = self.problem if self.problem is not None else self.set_up()
        options = self.design.optimizer
        seen = [0]

        def counted(info):
            seen[0] = info.iteration
            return on_iteration(info)

        result = optimize(problem, options=options, seed=self.design.seed,
                          callback=counted if on_iteration else None)
        if options.method == "auto" and options.recast_sides and not result.cancelled:
            recast, result = recast_and_polish(problem, result, options, on_iteration, seen[0])
            if recast is not problem:  # (not when it would not fit in memory: the result says so)
                self.problem, self.model = recast, recast.model
                self.baseline = self._in_problem_terms(self.solve_baseline())  # on the recast model
        self.seconds["optimize"] = time.perf_counter() - t0
        return result

    def study(self, result: OptimizationResult | None) -> Study:
        model = self.build_model()
        if self.baseline is None:
            self.solve_baseline()
        final_solution, final = self.baseline_solution, self.baseline
        if result is not None:
            final_solution = result.solution
            final = StateSummary(float(result.objective), {k: float(v) for k, v in result.terms.items()},
                                 float(result.terms["power"]), list(result.goals))
        seconds = {"form_factors": 0.0, "solve": 0.0, "optimize": 0.0, **self.seconds}
        return Study(self.design, model, self.baseline_solution, self.baseline, result, final_solution, final,
                     seconds, list(model.warnings) + self.warnings + (list(result.warnings) if result else []))


def run_study(scene, design: DesignProblem, progress=None, on_iteration=None, solve_only: bool = False) -> Study:
    """Every step of a study on an engine scene (what the headless CLI runs)."""
    driver = StudyDriver(design, scene=scene, progress=progress)
    driver.solve_baseline()
    result = None if solve_only else driver.optimize(on_iteration)
    return driver.study(result)


def object_table(model: RadiosityModel, solution: Solution, perception: Perception) -> dict:
    """Report v1 ``objects``: the model's per-object statistics plus the area-weighted brightness."""
    el = model.elements
    bright = perception.evaluate(model.element_values(solution.radiosity)).brightness
    out = {}
    for oid, (name, stats) in enumerate(model.object_stats(solution).items()):
        if stats.area_m2 <= 0:
            continue
        mask = el.object_id == oid
        row = dict(stats.__dict__)
        row["brightness_avg_bril"] = float(bright[mask] @ el.area[mask] / stats.area_m2)
        out[name] = row
    return out


SOURCE_TYPES = {"point": "point", "spot": "spot", "spot_blender": "spot", "area": "area", "emissive": "emissive mesh"}


def luminaire_schedule(model: RadiosityModel, state=None) -> list[Luminaire]:
    """Report v1 ``lights``: per light source of the model, in the lighting ``state`` (an optimization's
    ``LightingState``; default the scene's own), what to set in Blender and what a lighting designer
    reads: Blender Power (W; a cos^n spot's is 2(n+1)Φ, light_units.cosn_blender_power), luminous flux
    683·Y·Φ (lm), and a spot's beam angle (full angle at half the peak intensity)."""
    out = []
    for k, src in enumerate(model.sources):
        strength = float(src.strength if state is None else state.strengths[k])
        per_strength = float(src.flux_per_strength if state is None else state.flux_per_strength[k])
        flux_lm = LUMINOUS_EFFICACY * strength * per_strength
        kind = SOURCE_TYPES.get(src.kind, src.kind)
        cosn = src.kind == "spot" or (state is not None and k in state.spot_exponent)
        if src.kind == "emissive":
            out.append(Luminaire(src.name, kind, None, flux_lm, emission_strength=strength))
        elif cosn:
            n = float(src.exponent if state is None else state.spot_exponent.get(k, src.exponent))
            out.append(Luminaire(src.name, kind, float(light_units.cosn_blender_power(strength, n)), flux_lm,
                                 light_units.beam_angle_deg(n), exponent=n))
        elif src.kind == "spot_blender":
            beam = light_units.blender_cone_beam_angle_deg(src.extra["spot_size"], src.extra["spot_blend"])
            out.append(Luminaire(src.name, kind, strength, flux_lm, beam))
        else:
            out.append(Luminaire(src.name, kind, strength, flux_lm))
    return out


def illuminance_uniformity(model: RadiosityModel, solution: Solution, objects) -> float | None:
    """U0 (EN 12464-1) = smallest element illuminance / area-weighted average, over the named objects'
    elements; None when they have no area or no light."""
    el = model.elements
    ids = [i for i, name in enumerate(el.object_names) if name in set(objects)]
    mask = np.isin(el.object_id, ids)
    area = el.area[mask]
    if not mask.any() or area.sum() <= 0:
        return None
    lux = illuminance_lx(model.element_values(solution.irradiance)[mask])
    avg = float(area @ lux / area.sum())
    return float(lux.min() / avg) if avg > 0 else None
