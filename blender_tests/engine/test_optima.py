"""Optimizers on problems with a known optimum, the impressions' effect, and the run contract
(callback, cancellation, multi-start, infeasible goals, result fields)."""

import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from radioptimization_addon.engine import shapes
from radioptimization_addon.engine.errors import Cancelled, InputError
from radioptimization_addon.engine.optimize import build_problem, multistart, optimize
from radioptimization_addon.engine.optimize.hops import (
    EXPONENT_STEP,
    all_hops,
    exponent_swaps,
    hop_plan,
    lamp_swaps,
    lamps_on,
    mirror_hops,
    substitution_hops,
    target_hops,
)
from radioptimization_addon.engine.optimize.multistart import (
    DISTINCT,
    NEAR_REPEAT,
    SEARCH_CYCLES,
    SEARCH_PASSES,
    _other_lamps,
    _Outcome,
    _run_start,
    _Starts,
    start_plan,
)
from radioptimization_addon.engine.optimize.run import Run
from radioptimization_addon.engine.photometry import illuminance_lx
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings
from radioptimization_addon.engine.scene import AreaLight, PointLight, Scene, SpotLight
from radioptimization_addon.engine.spec import parse_sections
from radioptimization_addon.engine.variables import _tangent_basis as tangent_basis


def problem_of(model, free, terms=(), goals=(), adaptation="differentiated", **kwargs):
    """The BoundProblem of the spec sections ``free``, ``goals`` (terms) and ``constraints`` (goals)."""
    design = parse_sections(free, terms, goals, optimizer={"adapt_brightness": adaptation == "differentiated"})
    return build_problem(model, design, **kwargs)


SETTINGS = Settings(max_element_size=0.5, rays_per_side=64, tolerance=1e-10)
DESK_GOAL = {"objects": ["Desk"], "quantity": "illuminance", "stat": "min", "op": ">=", "value": 300.0}
LEAST_POWER = [{"term": "power", "sense": "min"}]


def office(lamps, spots=(), desk_reflectance=0.6, walls=0.5):
    meshes = shapes.room_walls((3.0, 3.0, 2.5), walls)
    meshes.append(shapes.rectangle("Desk", (1.5, 1.5, 0.75), (0.5, 0, 0), (0, 0.4, 0), desk_reflectance))
    return Scene(meshes=meshes, point_lights=list(lamps), spot_lights=list(spots))


@pytest.fixture(scope="module")
def one_lamp():
    return RadiosityModel(office([PointLight("Lamp", (1.5, 1.5, 2.3), 100.0)]), SETTINGS)


@pytest.fixture(scope="module")
def two_lamps():
    lamps = [PointLight("Lamp", (1.5, 1.5, 2.3), 100.0), PointLight("Corner", (0.3, 2.7, 2.3), 100.0)]
    return RadiosityModel(office(lamps), SETTINGS)


def desk_min_lux_per_watt(model, strengths=None):
    """Illuminance is linear in the lamp's power: the exact optimum is K / (min lux per W), the sources at
    ``strengths`` (default: all at 1)."""
    sol = model.solve(np.ones(len(model.sources)) if strengths is None else np.asarray(strengths, dtype=float))
    lux = illuminance_lx(model.element_values(sol.irradiance))
    return float(lux[model.elements.object_mask(["Desk"])].min())


@pytest.mark.parametrize(
    "method,tolerance", [("lbfgsb", 0.001), ("slsqp", 0.01), ("trust-constr", 0.01), ("paper", 0.02), ("sqp", 0.002)]
)
def test_least_power_meets_the_minimum_illuminance_with_equality(one_lamp, method, tolerance):
    problem = problem_of(one_lamp, [{"object": "Lamp", "variable": "power"}], LEAST_POWER, [DESK_GOAL])
    result = optimize(problem, method=method)
    achieved = result.goals[0].achieved
    assert achieved == pytest.approx(300.0, rel=tolerance)
    optimum = 300.0 / desk_min_lux_per_watt(one_lamp)
    assert result.variables[0].value == pytest.approx(optimum, rel=tolerance)
    assert result.converged, result.reason
    if method == "lbfgsb":  # the default method's promise: asking for 300 lx gives at least 297 lx
        assert achieved >= 297.0 and result.goals[0].satisfied and result.feasible


@pytest.mark.parametrize("method", ["lbfgsb", "slsqp", "paper", "sqp"])
def test_the_better_placed_lamp_is_powered(two_lamps, method):
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"}]
    result = optimize(problem_of(two_lamps, free, LEAST_POWER, [DESK_GOAL]), method=method)
    good, corner = (v.value for v in result.variables)
    if method == "paper":  # its (z − 0)⁻⁴ barrier keeps a lamp ~0.1% of its range (0..1000 W) above 0
        assert corner <= 2e-3 * result.variables[1].max and good > 5 * corner
    else:
        assert corner <= 1e-3 * good
    assert result.goals[0].achieved >= 300.0 * (0.98 if method == "paper" else 0.997)


@pytest.mark.parametrize("method", ["lbfgsb", "slsqp", "sqp"])
def test_a_reflectance_that_only_raises_brightness_ends_at_its_upper_bound(method):
    scene = office([PointLight("Lamp", (1.5, 1.5, 2.3), 60.0)])
    scene.mesh("North Wall").reflectance[:] = (0.8, 0.4, 0.2)
    model = RadiosityModel(scene, SETTINGS)
    # With the adaptation held fixed, brightness rises with every luminance (P ∝ L^aa).
    problem = problem_of(
        model,
        [{"object": "North Wall", "variable": "reflectance"}],
        [{"term": "brightness", "sense": "max"}],
        adaptation="fixed",
    )
    result = optimize(problem, method=method)
    var = result.variables[0]
    assert var.max == pytest.approx(0.98 * var.before / 0.8)  # the 0.98-per-channel limit
    assert var.value == pytest.approx(var.max, rel=1e-6)
    assert result.terms["brightness"] > result.baseline_terms["brightness"]


@pytest.mark.parametrize("method,above", [("slsqp", 0.002), ("trust-constr", 0.01), ("sqp", 0.002)])
def test_constrained_methods_meet_a_minimum_element_by_element(one_lamp, method, above):
    """``min >= K`` is imposed on every element (an exact active set, constrained.py), not through a
    soft minimum: the least power is K / (min lux per W) of the darkest desk element (trust-constr, an
    interior point method, stops a little inside: within 1%; sqp models every element, sqp.py)."""
    problem = problem_of(one_lamp, [{"object": "Lamp", "variable": "power"}], LEAST_POWER, [DESK_GOAL])
    result = optimize(problem, method=method)
    lux = illuminance_lx(one_lamp.element_values(result.solution.irradiance))
    darkest = float(lux[one_lamp.elements.object_mask(["Desk"])].min())
    assert 300.0 * 0.999 <= darkest <= 300.0 * (1 + above)
    assert result.feasible and result.goals[0].achieved == pytest.approx(darkest, rel=1e-12)
    assert result.variables[0].value == pytest.approx(300.0 / desk_min_lux_per_watt(one_lamp), rel=above)


def test_slsqp_keeps_a_wall_cap_on_every_element(two_lamps):
    """A cap (``max <=``) on a group whose brightest elements meet it one by one, a reflectance free as
    well (the active set's rows are adjoint gradients then, sqp's forward differences of every element):
    SLSQP and SQP end where L-BFGS-B's element-wise augmented Lagrangian ends."""
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"},
            {"object": "Desk", "variable": "reflectance", "max": 0.9}]
    cap = {"objects": ["North Wall", "West Wall"], "quantity": "illuminance", "stat": "max", "op": "<=",
           "value": 450.0}
    results = {}
    for method in ("slsqp", "lbfgsb", "sqp"):
        problem = problem_of(two_lamps, free, [{"term": "brightness", "sense": "max"}], [DESK_GOAL, cap])
        results[method] = result = optimize(problem, method=method, max_iterations=100)
        lux = illuminance_lx(two_lamps.element_values(result.solution.irradiance))
        walls = lux[two_lamps.elements.object_mask(["North Wall", "West Wall"]) & (two_lamps.primary >= 0)]
        # within the 0.5% the augmented Lagrangian's rounds stop at (its reason says "goals met within
        # 0.5%"; SLSQP, where it stalls, is finished by lbfgsb)
        assert 450.0 * 0.99 <= walls.max() <= 450.0 * 1.005, (method, walls.max())
        assert result.feasible
    for method in ("slsqp", "sqp"):
        assert results[method].variables[0].value == pytest.approx(results["lbfgsb"].variables[0].value, rel=5e-3)


def test_an_slsqp_stall_on_rows_linear_in_the_design_gets_another_round_before_lbfgsb(two_lamps, monkeypatch):
    """An SLSQP round that stalls (status 8) outside an element-by-element goal: on a power-only problem
    (its rows linear in the design: a hop's powers) the violated rows join the set and SLSQP runs again,
    and that round meets the goal; with a reflectance free too (rows that are adjoint gradients) the
    start is handed to L-BFGS-B at once. The first round's stall is made by hand, at its start point."""
    from scipy.optimize import OptimizeResult

    from radioptimization_addon.engine.optimize import constrained

    solve, handed = constrained._solve, []

    def stalled_once(run, z0, rows):
        if not stalled_once.done:
            stalled_once.done = True
            return OptimizeResult(x=np.array(z0), status=8, success=False, message="stalled (by hand)")
        return solve(run, z0, rows)

    def lbfgsb(run, z):
        handed.append(run.method)
        return np.asarray(z), False, "handed over"

    monkeypatch.setattr(constrained, "_solve", stalled_once)
    monkeypatch.setattr(constrained.penalty, "lbfgsb", lbfgsb)
    powers = [{"object": "Lamp", "variable": "power", "max": 1000.0},
              {"object": "Corner", "variable": "power", "max": 1000.0}]
    # twice the desk's least illuminance at the start (the scene's 100 W each): the start misses the goal
    needed = 2.0 * 100.0 * desk_min_lux_per_watt(two_lamps)
    goal = {**DESK_GOAL, "value": needed}
    for free, linear in ((powers, True), (powers + [{"object": "Desk", "variable": "reflectance"}], False)):
        stalled_once.done = False
        problem = problem_of(two_lamps, free, LEAST_POWER, [goal])
        result = optimize(problem, method="slsqp", max_iterations=100)
        if linear:
            assert handed == [] and result.feasible and "handed over" not in result.reason
            assert result.goals[0].achieved >= needed * 0.99
        else:
            assert handed == ["slsqp"] and "finished by lbfgsb: handed over" in result.reason


def emitter_room():
    """A lamp-lit office with a glowing panel inside a black housing: its light reaches no other surface,
    so raising it only brightens its own surface."""
    meshes = shapes.room_walls((3.0, 3.0, 2.5), 0.5)
    meshes.append(shapes.rectangle("Desk", (1.5, 1.5, 0.75), (0.5, 0, 0), (0, 0.4, 0), 0.6))
    meshes.append(shapes.box("Housing", (0.2, 0.2, 1.0), (0.6, 0.6, 1.4), 0.0, inward=True))
    meshes.append(shapes.rectangle("Panel", (0.4, 0.4, 1.2), (0.1, 0, 0), (0, 0, 0.1), 0.0,
                                   emission=(5.0, 5.0, 5.0)))
    return Scene(meshes=meshes, point_lights=[PointLight("Lamp", (1.5, 1.5, 2.3), 100.0)])


@pytest.mark.parametrize("included", [False, True])
def test_an_emitter_cannot_buy_brightness_with_its_own_glow(included):
    """Known optimum: the panel's light reaches only its black housing, so without emitters in the
    impression terms (the default) the least-power design turns it off; with the paper's all-element sums
    "maximize brightness" drives it to its bound (the hot spot of the issue)."""
    model = RadiosityModel(emitter_room(), SETTINGS)
    design = parse_sections(
        [{"object": "Panel", "variable": "power", "min": 0.0, "max": 50.0}, {"object": "Lamp", "variable": "power"}],
        [{"term": "brightness", "sense": "max"}, {"term": "power", "weight": 1e-3}], [DESK_GOAL],
        optimizer={"perception_includes_emitters": included},
    )
    result = optimize(build_problem(model, design))
    panel = result.variables[0].value
    if included:
        assert panel == pytest.approx(50.0, rel=1e-3)
    else:
        assert panel <= 1e-3 * 50.0
    assert result.feasible


def test_an_equality_goal_is_met(two_lamps):
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"}]
    goal = {"objects": ["Desk"], "quantity": "illuminance", "stat": "avg", "op": "=", "value": 400.0}
    for method in ("lbfgsb", "slsqp", "sqp"):
        result = optimize(problem_of(two_lamps, free, LEAST_POWER, [goal]), method=method)
        assert result.goals[0].achieved == pytest.approx(400.0, rel=1e-3)


def test_a_maximum_goal_caps_the_light(one_lamp):
    goal = {"objects": ["Desk"], "quantity": "illuminance", "stat": "max", "op": "<=", "value": 800.0}
    for method in ("lbfgsb", "slsqp", "sqp"):
        problem = problem_of(
            one_lamp, [{"object": "Lamp", "variable": "power"}], [{"term": "energy", "sense": "max"}], [goal]
        )
        result = optimize(problem, method=method)
        assert result.goals[0].achieved <= 800.0 * 1.001
        assert result.goals[0].achieved == pytest.approx(800.0, rel=0.01)


@pytest.mark.parametrize("method", ["lbfgsb", "sqp"])
def test_a_free_spot_turns_to_the_desk(method):
    spot = SpotLight("Spot", (0.4, 0.4, 2.4), (-0.3, 0.2, -1.0), flux=20.0, exponent=8.0)
    model = RadiosityModel(office([], [spot]), SETTINGS)
    free = [
        {"object": "Spot", "variable": "power"},
        {"object": "Spot", "variable": "direction"},
        {"object": "Spot", "variable": "exponent", "max": 20},
    ]
    goal = {"objects": ["Desk"], "quantity": "illuminance", "stat": "avg", "op": ">=", "value": 300.0}
    result = optimize(problem_of(model, free, LEAST_POWER, [goal]), method=method)
    to_desk = np.array([1.5, 1.5, 0.75]) - spot.position
    to_desk /= np.linalg.norm(to_desk)
    before = float(np.dot(spot.direction, to_desk))
    after = float(np.dot(result.variables[1].value, to_desk))
    assert after > before + 0.1
    assert result.goals[0].achieved >= 299.0
    assert (
        result.lights[0].kind == "spot" and result.lights[0].direction == result.variables[1].value
    )


def test_clear_raises_brightness_and_wall_light_more_than_private():
    washers = [
        SpotLight(f"Washer {i}", p, d, flux=20.0, exponent=4.0)
        for i, (p, d) in enumerate(
            [
                ((0.4, 1.5, 2.4), (-1, 0, -0.6)),
                ((2.6, 1.5, 2.4), (1, 0, -0.6)),
                ((1.5, 0.4, 2.4), (0, -1, -0.6)),
                ((1.5, 2.6, 2.4), (0, 1, -0.6)),
            ]
        )
    ]
    down = SpotLight("Down", (1.5, 1.5, 2.45), (0, 0, -1), flux=20.0, exponent=8.0)
    model = RadiosityModel(office([], washers + [down]), SETTINGS)
    free = [{"object": s.name, "variable": "power", "min": 0, "max": 200} for s in washers + [down]]
    results = {}
    for impression in ("clear", "private"):
        problem = problem_of(
            model,
            free,
            [{"term": impression, "sense": "max"}, {"term": "power", "sense": "min", "weight": 0.002}],
        )
        results[impression] = optimize(problem)
    clear, private = results["clear"].terms, results["private"].terms
    assert clear["brightness"] > private["brightness"]
    assert clear["peripheral"] < private["peripheral"]  # peripheral = horizontal − walls: more on the walls
    assert results["clear"].terms["clear"] > results["private"].terms["clear"]
    assert results["private"].terms["private"] > results["clear"].terms["private"]


# ---- the run contract ----


def test_infeasible_goals_are_named_with_their_miss(one_lamp):
    problem = problem_of(
        one_lamp, [{"object": "Lamp", "variable": "power", "max": 1.0}], LEAST_POWER, [DESK_GOAL]
    )
    result = optimize(problem)
    assert not result.feasible and not result.goals[0].satisfied
    assert len(result.unmet_goals) == 1
    line = result.unmet_goals[0]
    assert "Desk illuminance min >= 300 lx" in line and "misses by" in line and "%" in line
    assert result.variables[0].value == pytest.approx(1.0)
    assert "goals not met" in result.reason


def test_callback_sees_every_iteration_and_can_stop(two_lamps):
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"}]
    seen = []

    def stop_at_two(info):
        seen.append(info)
        return "stop" if info.iteration == 2 else None

    result = optimize(problem_of(two_lamps, free, LEAST_POWER, [DESK_GOAL]), callback=stop_at_two)
    assert [i.iteration for i in seen] == [1, 2]
    assert result.cancelled and not result.converged and result.reason == "cancelled"
    assert set(seen[0].terms) >= {"power", "energy", "clear"} and seen[0].x.shape == (2,)
    assert np.isfinite(seen[1].worst_violation) and seen[1].elapsed >= 0

    def cancel(info):
        raise Cancelled()

    result = optimize(problem_of(two_lamps, free, LEAST_POWER, [DESK_GOAL]), callback=cancel)
    assert result.cancelled and np.all(np.isfinite(result.x))


def test_a_search_in_two_processes_stops_when_the_callback_says_so(two_lamps):
    """Stopped from the callback while the worker runs a start of its own: the run returns the best so far
    and leaves no process behind."""
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"}]
    design = parse_sections(free, LEAST_POWER, [DESK_GOAL], optimizer={"multi_start": 4, "workers": 2})
    seen = []

    def stop_at_three(info):
        seen.append(info.iteration)
        return "stop" if len(seen) == 3 else None

    result = optimize(build_problem(two_lamps, design), options=design.optimizer, callback=stop_at_three)
    assert result.cancelled and result.reason == "cancelled" and len(seen) == 3
    assert result.workers == 2 and np.all(np.isfinite(result.x))
    assert multiprocessing.active_children() == []


def test_the_first_round_solves_looser_and_the_reported_design_at_the_models_tolerance(one_lamp):
    """lbfgsb's first round (ftol 10⁻⁴) solves forward at FORWARD_TOLERANCE_FACTOR × the model's
    tolerance, the later rounds at the model's; the reported design is solved again at the model's, and
    the problem's tolerances are its own again afterwards."""
    from radioptimization_addon.engine.optimize.penalty import FORWARD_TOLERANCE_FACTOR

    free = [{"object": "Lamp", "variable": "power"}, {"object": "North Wall", "variable": "reflectance"}]
    problem = problem_of(one_lamp, free, LEAST_POWER, [DESK_GOAL])
    residuals = []
    result = optimize(problem, method="lbfgsb", callback=lambda info: residuals.append(
        info.evaluation.solution.info.residual))
    tolerance = one_lamp.settings.tolerance
    assert residuals and max(residuals) <= FORWARD_TOLERANCE_FACTOR * tolerance
    assert max(residuals) > tolerance  # the first round's looser solves
    assert result.solution.info.converged and result.solution.info.residual <= tolerance
    assert problem.forward_tolerance is None and problem.adjoint_tolerance is None
    assert result.feasible and result.goals[0].achieved >= 297.0


def test_result_fields_and_history(two_lamps):
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"}]
    result = optimize(problem_of(two_lamps, free, LEAST_POWER, [DESK_GOAL]))
    assert len(result.history) == result.iterations + 1
    assert result.history[0] == pytest.approx(result.baseline_objective)
    assert result.history[-1] == pytest.approx(result.objective, rel=1e-6)
    assert result.method == "lbfgsb" and result.converged
    assert [v.object for v in result.variables] == ["Lamp", "Corner"]
    assert result.variables[0].before == 100.0 and result.variables[0].min == 0.0
    goal = result.goals[0].as_dict()
    assert goal["objects"] == ["Desk"] and goal["satisfied"] and goal["achieved"] >= 297.0
    assert result.terms["power"] == pytest.approx(sum(v.value for v in result.variables))


def test_multistart_is_deterministic_and_keeps_the_best(two_lamps):
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"}]
    runs = [
        optimize(problem_of(two_lamps, free, LEAST_POWER, [DESK_GOAL]), starts=3, seed=4) for _ in range(2)
    ]
    np.testing.assert_array_equal(runs[0].x, runs[1].x)
    assert runs[0].starts == 3
    single = optimize(problem_of(two_lamps, free, LEAST_POWER, [DESK_GOAL]))
    assert runs[0].objective <= single.objective * (1 + 1e-6)


@pytest.mark.parametrize("free", [
    [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"}],
    [{"object": "Lamp", "variable": "power"}, {"object": "Desk", "variable": "reflectance", "max": 0.9}],
], ids=["powers", "with-reflectance"])
def test_the_default_search_is_the_same_in_one_or_two_processes(two_lamps, free):
    """Method auto with 4 first starts (lbfgsb and paper from the scene's values, then random points),
    then its hops and polish: every start runs from a reset problem, so a pool of 2 processes returns
    bit for bit what 1 process returns."""
    terms = [{"term": "clear", "sense": "max"}, {"term": "power", "weight": 0.05}]
    runs = {}
    threads = two_lamps.transport.F.threads
    for workers in (1, 2):
        design = parse_sections(free, terms, [DESK_GOAL], optimizer={"multi_start": 4, "workers": workers,
                                                                     "max_iterations": 40})
        runs[workers] = optimize(build_problem(two_lamps, design), options=design.optimizer, seed=3)
        assert two_lamps.transport.F.threads == threads  # the processes ran on one thread each, then given back
    one, two = runs[1], runs[2]
    assert two.workers == 2 and one.workers == 1
    assert one.start_methods[:4] == two.start_methods[:4] == ["lbfgsb", "paper", "lbfgsb", "paper"]
    hops = len(hop_plan(np.zeros(2), build_problem(two_lamps, design).variables.names))
    assert one.start_methods[4:4 + hops] == ["scan"] * hops  # the hops (then polishes, if any is distinct)
    assert one.start_methods == two.start_methods
    np.testing.assert_array_equal(one.x, two.x)
    assert one.objective == two.objective and one.best_start == two.best_start
    assert one.start_objectives == two.start_objectives
    assert len(one.start_designs) == one.starts  # each start's design, the kept one's the result's
    np.testing.assert_array_equal(np.array(one.start_designs), np.array(two.start_designs))
    np.testing.assert_array_equal(one.start_designs[one.best_start], one.x)
    # the kept start is the best one (its final evaluation, solved again from cold, agrees to 1e-9)
    assert one.objective == pytest.approx(min(one.start_objectives), rel=1e-9, abs=1e-12)
    assert one.start_objectives[one.best_start] == min(one.start_objectives)
    assert one.best_method.startswith(one.start_methods[one.best_start]) and one.kept_start in one.reason
    # each start's iterations and evaluations (a repeat of an earlier start ran none), as the totals count
    assert one.start_iterations == two.start_iterations and one.start_evaluations == two.start_evaluations
    assert len(one.start_iterations) == len(one.start_evaluations) == one.starts
    assert sum(one.start_iterations) == one.total_iterations and sum(one.start_evaluations) == one.evaluations
    # every iteration of a method's own start evaluates at least once, after the start point's evaluation
    assert all(e >= i + 1 for m, i, e in zip(one.start_methods, one.start_iterations, one.start_evaluations,
                                             strict=True) if m != "scan")
    # an explicit plan (the benchmark's mixed search) runs exactly those starts, without hops: the same
    # plan as the default's first stage gives its starts bit for bit, in the same pool
    problem = build_problem(two_lamps, design)
    v = problem.variables
    plan = start_plan("auto", 4, 3, v.to_unit(v.initial))
    again = optimize(problem, options=design.optimizer, seed=3, plan=[(m, z.copy()) for m, z in plan])
    assert again.start_objectives == two.start_objectives[:4] and again.starts == 4


def counted_two_lamp_starts(two_lamps, monkeypatch):
    """The two-lamp office's least-power problem and the list of start indices that ``_run_start`` runs
    from now on (in the calling process)."""
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"}]
    problem = problem_of(two_lamps, free, LEAST_POWER, [DESK_GOAL])
    ran = []

    def counted(problem, index, *args, **kwargs):
        ran.append(index)
        return _run_start(problem, index, *args, **kwargs)

    monkeypatch.setattr(multistart, "_run_start", counted)
    return problem, ran


def test_a_start_that_repeats_an_earlier_one_is_not_run_again(two_lamps, monkeypatch):
    """Within a stage and across stages, a start with the same method, point, iterations and penalty as
    one run before gets that start's outcome under its own index, without running; the copy is what
    running it gives (every start begins from a reset problem), bit for bit."""
    problem, ran = counted_two_lamp_starts(two_lamps, monkeypatch)
    a, b = np.array([0.9, 0.2]), np.array([0.3, 0.7])
    outcomes = []
    with _Starts(problem, 1, 1000.0, None, 0.0) as starts:
        starts.run([(0, "lbfgsb", a, 30, True), (1, "lbfgsb", b, 30, True), (2, "lbfgsb", a.copy(), 30, True),
                    (3, "scan", a, 30, True)], outcomes)
        starts.run([(4, "lbfgsb", b.copy(), 30, True), (5, "lbfgsb", b, 20, True)], outcomes)
    # (a scan runs lbfgsb on its power subproblem under its own index too)
    assert sorted(set(ran)) == [0, 1, 3, 5]  # 2 repeats 0 (same stage), 4 repeats 1 (an earlier stage)
    assert [i for i in ran if i != 3] == [0, 1, 5]  # in one process, in the list's order
    by_index = {o.index: o for o in outcomes}
    assert len(outcomes) == 6 and [by_index[i].repeat_of for i in range(6)] == [None, None, 0, None, 1, None]
    fresh = _run_start(problem, 2, "lbfgsb", a, 30, True, 1000.0)
    for copy, original in ((by_index[2], by_index[0]), (by_index[4], by_index[1])):
        np.testing.assert_array_equal(copy.x, original.x)
        assert copy.rank == original.rank and copy.evaluations == 0
    np.testing.assert_array_equal(fresh.x, by_index[2].x)
    assert fresh.objective == by_index[2].objective and fresh.evaluations > 0


def test_a_polish_from_within_near_repeat_of_an_earlier_one_is_not_run_again(two_lamps, monkeypatch):
    """A polish whose point is within NEAR_REPEAT of an earlier polish's (same iterations) takes that one's
    outcome without running, in the same list and across lists; one farther away runs, as does a start
    of another method from the near point. What running the near polish would give is that outcome to
    well within the 10⁻⁴ the rule leans on."""
    problem, ran = counted_two_lamp_starts(two_lamps, monkeypatch)
    a = np.array([0.9, 0.2])
    near, far = a + [0.6 * NEAR_REPEAT, -0.9 * NEAR_REPEAT], a + [3 * NEAR_REPEAT, 0.0]
    outcomes = []
    with _Starts(problem, 1, 1000.0, None, 0.0) as starts:
        starts.run([(0, "polish", a, 30, True), (1, "polish", near, 30, True), (2, "polish", far, 30, True)],
                   outcomes)
        starts.run([(3, "polish", near.copy(), 30, True), (4, "lbfgsb", near, 30, True),
                    (5, "polish", near, 20, True)], outcomes)
    assert sorted(ran) == [0, 2, 4, 5]
    by_index = {o.index: o for o in outcomes}
    assert [by_index[i].repeat_of for i in range(6)] == [None, 0, None, 0, None, None]
    fresh = _run_start(problem, 1, "polish", near, 30, True, 1000.0)
    assert fresh.evaluations > 0 and by_index[1].evaluations == 0
    assert abs(fresh.objective - by_index[1].objective) <= 1e-4 * abs(fresh.objective)
    assert np.max(np.abs(fresh.z - by_index[1].z)) <= 1e-3


def test_a_polish_that_takes_no_step_does_not_win_over_the_design_it_started_from(two_lamps, monkeypatch):
    """A polish from a design already at its optimum takes no step: it is that design (re-evaluated from
    cold, its last bits differ), so it takes that design's rank and objective and does not win over the
    start that reached it (whose history the report shows). Here every polish stands still and comes
    back 10⁻⁹ lower: without the rule one of them would win."""
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Desk", "variable": "reflectance", "max": 0.9}]
    terms = [{"term": "clear", "sense": "max"}, {"term": "power", "weight": 0.05}]
    design = parse_sections(free, terms, [DESK_GOAL], optimizer={"multi_start": 4, "workers": 1,
                                                                 "max_iterations": 40})
    problem = build_problem(two_lamps, design)

    def still(problem, index, method, z0, *args, **kwargs):
        if method != "polish":
            return _run_start(problem, index, method, z0, *args, **kwargs)
        problem.reset()
        ev = problem.evaluate(problem.variables.from_unit(z0))
        rank = (0, ev.objective - 1e-9) if ev.goals_met else (1, ev.worst_violation - 1e-9)
        return _Outcome(index, method, rank, ev.x.copy(), ev.objective - 1e-9, True, "still", [ev.objective], 0, 1,
                        0, np.array(z0, dtype=np.float64))

    monkeypatch.setattr(multistart, "_run_start", still)
    result = optimize(problem, options=design.optimizer, seed=3)
    polished = [i for i, m in enumerate(result.start_methods) if m == "polish"]
    assert polished, "degenerate test: nothing was polished"
    assert result.start_methods[result.best_start] != "polish" and len(result.history) > 1
    for i in polished:
        assert result.start_iterations[i] == 0 and result.start_objectives[i] in result.start_objectives[:i]


def test_a_worker_takes_the_first_start_while_this_process_runs_the_last(two_lamps):
    """With 2 processes a stage's first start goes to the worker before this process takes the last one
    from the back, and each process takes the next start left when its own ends (offered to the pool all
    at once, both starts of a polish round had run one after the other in one process)."""
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"}]
    problem = problem_of(two_lamps, free, LEAST_POWER, [DESK_GOAL])
    points = [np.array([0.9, 0.2]), np.array([0.3, 0.7]), np.array([0.5, 0.5]), np.array([0.1, 0.9]),
              np.array([0.7, 0.4]), np.array([0.2, 0.2])]
    outcomes = []
    with _Starts(problem, 2, 1000.0, None, 0.0) as starts:
        starts.run([(0, "lbfgsb", points[0], 30, True), (1, "lbfgsb", points[1], 30, True)], outcomes)
        starts.run([(k, "paper", points[k], 30, True) for k in range(2, 6)], outcomes)
    by_index = {o.index: o for o in outcomes}
    here = os.getpid()
    assert sorted(by_index) == list(range(6))
    assert by_index[0].process != here and by_index[1].process == here
    assert by_index[2].process != here and by_index[5].process == here
    assert len({o.process for o in outcomes}) == 2
    for k in range(6):  # what a worker returns is what this process makes of the same start
        alone = _run_start(problem, k, by_index[k].method, points[k], 30, True, 1000.0)
        np.testing.assert_array_equal(alone.x, by_index[k].x)


WORKER_SCRIPT = """
import sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
from radioptimization_addon.engine import shapes
from radioptimization_addon.engine.optimize import build_problem
from radioptimization_addon.engine.optimize.multistart import _Starts
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings
from radioptimization_addon.engine.scene import PointLight, Scene
from radioptimization_addon.engine.spec import parse_sections

if __name__ == "__main__":  # (a spawned worker imports this file too)
    meshes = shapes.room_walls((3.0, 3.0, 2.5), 0.5)
    meshes.append(shapes.rectangle("Desk", (1.5, 1.5, 0.75), (0.5, 0, 0), (0, 0.4, 0), 0.6))
    lamp = PointLight("Lamp", (1.5, 1.5, 2.3), 100.0)
    model = RadiosityModel(Scene(meshes=meshes, point_lights=[lamp]), Settings(max_element_size=0.5, rays_per_side=16))
    goal = {"objects": ["Desk"], "quantity": "illuminance", "stat": "min", "op": ">=", "value": 300.0}
    problem = build_problem(model, parse_sections([{"object": "Lamp", "variable": "power"}],
                                                  [{"term": "power", "sense": "min"}], [goal]))
    outcomes = []
    with _Starts(problem, 2, 1000.0, None, 0.0) as starts:
        starts.run([(0, "lbfgsb", np.array([0.9]), 30, True), (1, "lbfgsb", np.array([0.2]), 30, True)], outcomes)
        print(" ".join(str(p.pid) for p in starts.pool._processes.values()), len({o.process for o in outcomes}),
              flush=True)
        time.sleep(120)
"""


def _process_gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"  # a zombie has ended
    except FileNotFoundError:
        return True


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_worker_ends_when_its_calling_process_is_killed(tmp_path):
    """A calling process killed without stopping its pool (SIGKILL, a crash, the out-of-memory killer)
    leaves no worker behind: each worker watches its parent and ends with it."""
    script = tmp_path / "pooled.py"
    script.write_text(WORKER_SCRIPT)
    errors = tmp_path / "stderr.txt"  # (the killed process's resource tracker warns there of its semaphores)
    with open(errors, "w") as stderr:
        caller = subprocess.Popen([sys.executable, str(script), str(Path(__file__).resolve().parents[2])],
                                  stdout=subprocess.PIPE, stderr=stderr, text=True)
    try:
        *workers, processes = [int(p) for p in caller.stdout.readline().split()]
        assert len(workers) == 1 and processes == 2, errors.read_text()  # the worker ran a start
        assert not _process_gone(workers[0])
    finally:
        caller.kill()
        caller.wait()
    deadline = time.monotonic() + 20.0
    while not _process_gone(workers[0]) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _process_gone(workers[0])


def two_boards(turn=60.0):
    """A narrow spot (n = 200) straight above a board on the floor ("Far"), and the top of a box
    ("Near") 1 m closer to it, where the default's first hop turns the spot (u = +0.2 of a ±turn°
    direction): two basins for least power with 300 lx on the boards' tops, Near's ~3× cheaper."""
    spot_at, down = np.array([1.5, 1.5, 2.4]), np.array([0.0, 0.0, -1.0])
    t1, _ = tangent_basis(down)
    aim = down + np.tan(np.radians(turn)) * 0.2 * t1
    aim /= np.linalg.norm(aim)
    near = spot_at + aim * (1.4 / -aim[2])
    meshes = shapes.room_walls((3.0, 3.0, 2.5), 0.3)
    meshes.append(shapes.rectangle("Far", (1.5, 1.5, 0.01), (0.1, 0, 0), (0, 0.1, 0), 0.5))
    # a box, not a thin quad: the model reports the side with more light at build time (the spot aims
    # at Far then), and a thin quad's underside, lit by Far's pool, would be that side
    meshes.append(shapes.box("Near", near - (0.1, 0.1, 0.2), near + (0.1, 0.1, 0.0), 0.5))
    scene = Scene(meshes=meshes, spot_lights=[SpotLight("Spot", spot_at, down, flux=1.0, exponent=200.0)])
    return RadiosityModel(scene, Settings(max_element_size=0.5, rays_per_side=64))


def test_the_default_hops_from_the_worse_basin_to_the_better_one():
    model = two_boards()
    free = [{"object": "Spot", "variable": "power", "min": 0, "max": 10},
            {"object": "Spot", "variable": "direction", "max": 60.0}]
    goal = {"objects": ["Far", "Near"], "faces": {"facing": "up"}, "quantity": "illuminance", "stat": "avg",
            "op": ">=", "value": 300.0}
    design = parse_sections(free, LEAST_POWER, [goal], optimizer={"workers": 1})
    local = optimize(build_problem(model, design), method="lbfgsb")  # one start: stays aimed at Far
    found = optimize(build_problem(model, design), options=design.optimizer)
    assert local.feasible and found.feasible and found.goals[0].achieved >= 297.0
    assert found.terms["power"] < 0.6 * local.terms["power"]  # Near: the better optimum
    assert found.best_start >= 2 and "from start" in found.kept_start  # a hop (or its polish) won
    spot = found.state.spot_direction[0]
    near_top = model.elements.object_mask(["Near"]) & (model.elements.normal[:, 2] > 0.9)
    lux = illuminance_lx(model.element_values(found.solution.irradiance))
    assert lux[near_top].max() > 10 * lux[model.elements.object_mask(["Far"])].max()
    assert spot[1] < -0.2  # turned towards Near (−y)
    # the first cycle of hops and polish gained, so the search hopped again from its best design: scans
    # after the polishes, and at most SEARCH_CYCLES cycles
    methods = found.start_methods
    first_polish = methods.index("polish")
    assert "scan" in methods[first_polish:]
    cycles = sum(1 for a, b in zip(methods[:-1], methods[1:], strict=True) if a != "scan" and b == "scan")
    assert 2 <= cycles <= SEARCH_CYCLES
    # the hops' shared solves (each process its own column cache) do not depend on the processes
    design = parse_sections(free, LEAST_POWER, [goal], optimizer={"workers": 2})
    pooled = optimize(build_problem(model, design), options=design.optimizer)
    assert pooled.workers == 2
    np.testing.assert_array_equal(pooled.x, found.x)
    assert pooled.start_objectives == found.start_objectives and pooled.kept_start == found.kept_start


def test_the_hops_turn_and_aim_spots_at_their_range_edges_switch_powers_send_reflectances_far_and_step_exponents():
    names = [("Spot", "power"), ("Spot", "direction.u"), ("Spot", "direction.v"), ("Lamp", "power"),
             ("Wall", "reflectance"), ("Desk", "reflectance"), ("Spot", "exponent")]
    z = np.array([0.4, 0.5, 0.5, 0.0, 0.7, 0.3, 0.5])
    hops = hop_plan(z, names)
    assert len(hops) == 4 + 4 + 2 + 2 + 2
    turned = np.array([h[1:3] - z[1:3] for h in hops[:4]])
    np.testing.assert_allclose(np.sort(np.abs(turned).sum(axis=1)), 0.1)  # ±0.2 in u or v: ±0.1 in z
    # the four edges of the range: u = ∓1 with v held, then v = ∓1 with u held
    np.testing.assert_array_equal([h[1:3] for h in hops[4:8]], [[0.0, 0.5], [1.0, 0.5], [0.5, 0.0], [0.5, 1.0]])
    np.testing.assert_array_equal(hops[8][[0, 3]], [0.0, 0.0])  # the lit spot off
    np.testing.assert_array_equal(hops[9][[0, 3]], [0.4, 0.4])  # the dark lamp on at the brightest's level
    np.testing.assert_array_equal(hops[10][4:6], [0.0, 0.3])  # the light wall dark
    np.testing.assert_array_equal(hops[11][4:6], [0.7, 1.0])  # the dark desk light
    # narrower, wider
    np.testing.assert_allclose([hops[12][6], hops[13][6]], [0.5 + EXPONENT_STEP, 0.5 - EXPONENT_STEP])
    for h in hops:  # one kind of change per hop, the rest held
        assert np.count_nonzero(h != z) <= 2
    # an exponent at a bound steps one way only; an aim on an edge of its range is neither turned past it
    # nor sent to it again
    assert len(hop_plan(np.array([0.4, 0.5, 0.5, 0.0, 0.7, 0.3, 1.0]), names)) == 13
    on_edge = np.array([0.4, 1.0, 0.5, 0.0, 0.7, 0.3, 0.5])
    at_edge = hop_plan(on_edge, names)
    assert len(at_edge) == 3 + 3 + 2 + 2 + 2 and not any(np.array_equal(h, on_edge) for h in at_edge)


def two_spots(offset=(0.0, 0.0)):
    """Two cos^n spots at mirror positions about the plane x = 1.5 of a 3 m room, free in power,
    direction and exponent."""
    spots = [SpotLight("West", (0.5, 1.5, 2.3), (0.5, 0.0, -1.0), flux=5.0, exponent=8.0),
             SpotLight("East", (2.5, 1.5 + offset[0], 2.3 + offset[1]), (-0.5, 0.0, -1.0), flux=5.0, exponent=8.0)]
    model = RadiosityModel(office([], spots), Settings(max_element_size=0.5, rays_per_side=32))
    free = [{"object": name, "variable": var, **({"min": 1, "max": 60} if var == "exponent" else {})}
            for name in ("West", "East") for var in ("power", "direction", "exponent")]
    return problem_of(model, free, [{"term": "clear", "sense": "max"}])


def test_a_spot_aims_where_its_direction_map_points():
    """VariableSet.aim inverts the (u, v) → axis map inside the range, and refuses axes beyond it."""
    v = two_spots().variables
    rng = np.random.default_rng(1)
    for k, spot in v.spots.items():
        for u, w in rng.uniform(-0.95, 0.95, size=(20, 2)):
            x = v.initial.copy()
            x[spot.direction_index:spot.direction_index + 2] = u, w
            axis = v._direction(spot, x)[0]
            np.testing.assert_allclose(v.aim(k, axis), (u, w), atol=1e-9)
        assert v.aim(k, -spot.start_direction) is None  # behind the spot
        beyond = spot.start_direction + 10.0 * spot.t1  # 84° from the start, the range is 80°
        assert v.aim(k, beyond / np.linalg.norm(beyond)) is None


def test_two_spots_exchange_their_beams_mirrored_through_the_plane_between_them():
    problem = two_spots()
    v = problem.variables
    rng = np.random.default_rng(2)
    z = rng.uniform(0.3, 0.7, v.size)
    (hop,) = mirror_hops(problem, z)
    x, xh = v.from_unit(z), v.from_unit(hop)
    west, east = (v.spots[k] for k in sorted(v.spots))
    flip = np.array([-1.0, 1.0, 1.0])  # the plane x = 1.5 between them
    np.testing.assert_allclose(v._direction(west, xh)[0], flip * v._direction(east, x)[0], atol=1e-9)
    np.testing.assert_allclose(v._direction(east, xh)[0], flip * v._direction(west, x)[0], atol=1e-9)
    powers = [i for i, _ in v.power_variables]
    np.testing.assert_array_equal(hop[powers], z[powers][::-1])  # powers and exponents trade places
    np.testing.assert_array_equal(hop[[west.exponent_index, east.exponent_index]],
                                  z[[east.exponent_index, west.exponent_index]])
    # spots that are not mirror images: the plane is still the one that maps one's position onto the other's
    problem = two_spots(offset=(0.6, -0.4))
    v = problem.variables
    z = np.full(v.size, 0.5)
    (hop,) = mirror_hops(problem, z)
    n = np.array([2.0, 0.6, -0.4]) / np.linalg.norm([2.0, 0.6, -0.4])
    mirror = np.eye(3) - 2.0 * np.outer(n, n)
    west, east = (v.spots[k] for k in sorted(v.spots))
    x, xh = v.from_unit(z), v.from_unit(hop)
    np.testing.assert_allclose(v._direction(west, xh)[0], mirror @ v._direction(east, x)[0], atol=1e-9)
    # spots whose ranges differ trade their values (flux W, exponent), each clipped to its new range
    free = [{"object": "West", "variable": "power", "max": 10.0}, {"object": "West", "variable": "direction"},
            {"object": "West", "variable": "exponent", "min": 1, "max": 60},
            {"object": "East", "variable": "power", "max": 40.0}, {"object": "East", "variable": "direction"},
            {"object": "East", "variable": "exponent", "min": 10, "max": 200}]
    other = problem_of(problem.model, free, [{"term": "clear", "sense": "max"}])
    w = other.variables
    x0 = w.from_unit(np.full(w.size, 0.5))
    x0[[0, 4]] = 4.0, 20.0  # West 4 W, East 20 W (more than West's 10 W allows)
    x0[[3, 7]] = 30.0, 50.0  # exponents: East's 50 within West's range, West's 30 within East's
    (traded,) = mirror_hops(other, w.to_unit(x0))
    np.testing.assert_allclose(w.from_unit(traded)[[0, 4, 3, 7]], [10.0, 4.0, 50.0, 30.0], rtol=1e-12)
    # an exchange that would aim a spot out of its range is no hop
    z[[west.direction_index, west.direction_index + 1]] = (1.0, 0.5)  # West 80° off its start, towards +x
    assert mirror_hops(problem, z) == []


def spots_and_lamps():
    """two_spots' pair (mirror images about x = 1.5) with four lamps, free in power: a pair at mirror
    images (West Lamp, East Lamp), one on the plane (Middle) and one without an image (Corner), two
    ceiling area panels at mirror images (an area light is where its centre is), and an emissive strip
    on the west wall, free in power too (a mesh: no position of its own)."""
    spots = [SpotLight("West", (0.5, 1.5, 2.3), (0.5, 0.0, -1.0), flux=5.0, exponent=8.0),
             SpotLight("East", (2.5, 1.5, 2.3), (-0.5, 0.0, -1.0), flux=5.0, exponent=8.0)]
    lamps = [PointLight("West Lamp", (0.8, 1.0, 2.3), 50.0), PointLight("East Lamp", (2.2, 1.0, 2.3), 50.0),
             PointLight("Middle", (1.5, 2.5, 2.3), 50.0), PointLight("Corner", (0.3, 2.7, 2.3), 50.0)]
    scene = office(lamps, spots)
    scene.area_lights = [AreaLight(name, np.array([[0, 0, 0], [0.2, 0, 0], [0.2, 0.2, 0], [0, 0.2, 0]]) + at, 20.0)
                         for name, at in (("West Panel", (0.4, 2.0, 2.49)), ("East Panel", (2.4, 2.0, 2.49)))]
    scene.meshes.append(shapes.rectangle("Strip", (0.02, 1.5, 2.0), (0, 0.5, 0), (0, 0, 0.05), 0.0,
                                         emission=(1.0, 1.0, 1.0)))
    model = RadiosityModel(scene, Settings(max_element_size=0.5, rays_per_side=4))
    free = [{"object": name, "variable": "power", "max": 100.0}
            for name in ("West Lamp", "East Lamp", "Middle", "Corner", "Strip", "West Panel", "East Panel")]
    free += [{"object": name, "variable": var, **({"min": 1, "max": 60} if var == "exponent" else {})}
             for name in ("West", "East") for var in ("power", "direction", "exponent")]
    return problem_of(model, free, [{"term": "clear", "sense": "max"}])


def test_the_whole_design_mirrors_with_its_lamps_and_a_lamps_light_moves_to_another_fixture():
    """mirror_hops' second hop: the spots' exchange with every lamp's power moved to the lamp at its
    mirror image (a lamp on the plane or without an image keeps its own); lamp_swaps: each lamp that is
    on trades powers with each that is off (the spots' own powers are not lamps)."""
    problem = spots_and_lamps()
    v = problem.variables
    lamp = {problem.model.sources[k].name: i for i, k in v.power_variables}
    z = np.random.default_rng(4).uniform(0.3, 0.7, v.size)
    spots_only, whole = mirror_hops(problem, z)
    moved = [lamp[name] for name in ("West Lamp", "East Lamp", "West Panel", "East Panel")]
    kept = [lamp[name] for name in ("Middle", "Corner", "Strip")]
    np.testing.assert_array_equal(whole[moved], z[[moved[1], moved[0], moved[3], moved[2]]])  # pairs trade
    np.testing.assert_array_equal(whole[kept], z[kept])
    np.testing.assert_array_equal(spots_only[moved + kept], z[moved + kept])  # the first: the spots alone
    rest = np.ones(v.size, dtype=bool)
    rest[moved] = False
    np.testing.assert_array_equal(whole[rest], spots_only[rest])
    z[moved] = 0.6  # lamps already symmetric: the whole mirror is the spots' alone, no second hop
    assert len(mirror_hops(problem, z)) == 1
    # lamp swaps: West Lamp on, the others off (Corner below SWITCH_OFF), the spots' powers on
    z[list(lamp.values())] = 0.5
    others = ("East Lamp", "Middle", "Corner", "Strip", "West Panel", "East Panel")
    z[[lamp[name] for name in others]] = 0.0
    z[lamp["Corner"]] = 0.005
    swaps = lamp_swaps(problem, z)
    assert len(swaps) == len(others)
    for hop, other in zip(swaps, others, strict=True):
        changed = {lamp["West Lamp"], lamp[other]}
        assert set(np.nonzero(hop != z)[0]) == changed
        assert hop[lamp[other]] == 0.5 and hop[lamp["West Lamp"]] == z[lamp[other]]
    z[kept + moved] = 0.5
    assert lamp_swaps(problem, z) == []  # every lamp on: no fixture to move the light to


def test_two_spots_trade_beam_widths_with_their_aims_held():
    problem = two_spots()
    v = problem.variables
    z = np.random.default_rng(3).uniform(0.3, 0.7, v.size)
    (hop,) = exponent_swaps(problem, z)
    west, east = (v.spots[k] for k in sorted(v.spots))
    pair = [west.exponent_index, east.exponent_index]
    np.testing.assert_array_equal(hop[pair], z[pair[::-1]])
    rest = np.ones(v.size, dtype=bool)
    rest[pair] = False
    np.testing.assert_array_equal(hop[rest], z[rest])  # aims and powers held
    z[pair] = 0.4
    assert exponent_swaps(problem, z) == []  # the same beams: no hop
    # other ranges: the exponents trade, each clipped to its new range (East's [10, 200] takes West's 4 as 10)
    free = [{"object": "West", "variable": "exponent", "min": 1, "max": 60},
            {"object": "East", "variable": "exponent", "min": 10, "max": 200}]
    other = problem_of(problem.model, free, [{"term": "clear", "sense": "max"}])
    w = other.variables
    (traded,) = exponent_swaps(other, w.to_unit(np.array([4.0, 50.0])))
    np.testing.assert_allclose(w.from_unit(traded), [50.0, 10.0], rtol=1e-12)
    # one free exponent: nothing to trade
    one = problem_of(problem.model, free[:1], [{"term": "clear", "sense": "max"}])
    assert exponent_swaps(one, np.array([0.2])) == []


def test_a_target_hop_points_a_spot_at_the_centre_of_a_lit_goal_with_a_beam_as_wide_as_its_target():
    """target_hops: each aimed spot's axis on the area-weighted centre of a ``>=`` goal's target (the
    desk's centre), and a free exponent whose half-intensity cone reaches the edge of the disc with the
    target's RMS radius (a 1 m × 0.8 m desk 1.55 m below the spot: n = 12.9), clipped to its range;
    an ``=`` goal makes the same hops, ``<=`` goals and aims outside a spot's range make none."""
    desk_centre = np.array([1.5, 1.5, 0.75])

    def problem(side_direction, exponent_min=1.0, desk_goal=DESK_GOAL):
        spots = [SpotLight("Over", (1.5, 1.5, 2.3), (0.3, 0.0, -1.0), flux=5.0, exponent=8.0),
                 SpotLight("Side", (0.4, 1.5, 2.3), side_direction, flux=5.0, exponent=8.0)]
        model = RadiosityModel(office([PointLight("Lamp", (2.5, 2.5, 2.3), 50.0)], spots),
                               Settings(max_element_size=0.1, rays_per_side=4))
        free = [{"object": "Lamp", "variable": "power"},
                {"object": "Over", "variable": "power", "max": 20}, {"object": "Over", "variable": "direction"},
                {"object": "Over", "variable": "exponent", "min": exponent_min, "max": 60},
                {"object": "Side", "variable": "direction"}]
        walls = {"objects": ["North Wall"], "quantity": "illuminance", "stat": "max", "op": "<=", "value": 500.0}
        return problem_of(model, free, LEAST_POWER, [desk_goal, walls])

    p = problem((0.5, 0.0, -1.0))
    v = p.variables
    z = np.full(v.size, 0.4)
    hops = target_hops(p, z)
    assert len(hops) == 2  # one per spot, for the desk's goal alone
    over, side = v.spots[1], v.spots[2]
    for spot, hop, at in ((over, hops[0], (1.5, 1.5, 2.3)), (side, hops[1], (0.4, 1.5, 2.3))):
        axis = v._direction(spot, v.from_unit(hop))[0]
        towards = desk_centre - np.array(at)
        np.testing.assert_allclose(axis, towards / np.linalg.norm(towards), atol=1e-9)
        moved = np.nonzero(hop != z)[0]
        kept = {spot.direction_index, spot.direction_index + 1, spot.exponent_index}
        assert set(moved) <= kept  # the powers and the other spot held
    radius = np.sqrt(2.0 * (1.0**2 + 0.8**2) / 12.0)  # the disc with the desk's RMS radius
    n = np.log(0.5) / np.log(np.cos(np.arctan(radius / 1.55)))
    assert n == pytest.approx(12.87, abs=0.01)
    assert v.from_unit(hops[0])[over.exponent_index] == pytest.approx(n, rel=0.02)
    # a covering beam wider than the range allows: the widest (the lowest n) there is
    narrow = problem((0.5, 0.0, -1.0), exponent_min=20.0)
    assert narrow.variables.from_unit(target_hops(narrow, z)[0])[over.exponent_index] == pytest.approx(20.0)
    # an equality on the desk's light asks for light too
    exact = problem((0.5, 0.0, -1.0), desk_goal={**DESK_GOAL, "stat": "avg", "op": "=", "value": 400.0})
    assert [np.array_equal(a, b) for a, b in zip(target_hops(exact, z), hops, strict=True)] == [True, True]
    # a spot whose range (80° from its start) does not reach the desk: no hop of its own
    away = problem((-1.0, 0.0, 0.3))
    (only,) = target_hops(away, z)
    side = away.variables.spots[2]
    held = slice(side.direction_index, side.direction_index + 2)
    assert np.array_equal(only[held], z[held])  # Side's aim held: the hop is Over's


def test_a_substitution_switches_a_lamp_off_while_a_spot_widens_narrows_or_turns_onto_the_task():
    """substitution_hops: each lamp that is on switched off, and with it each spot with a free exponent
    SUBSTITUTION_STEPS exponent steps wider or narrower (clipped to its range; a step that stays at the
    range's edge is no hop), then each of target_hops from the design with the lamp off; a spot's own
    power is not a lamp, and a lamp that is off makes no hop."""
    spots = [SpotLight("Over", (1.5, 1.5, 2.3), (0.3, 0.0, -1.0), flux=5.0, exponent=8.0),
             SpotLight("Side", (0.4, 1.5, 2.3), (0.5, 0.0, -1.0), flux=5.0, exponent=8.0)]
    model = RadiosityModel(office([PointLight("Lamp", (2.5, 2.5, 2.3), 50.0)], spots),
                           Settings(max_element_size=0.5, rays_per_side=4))
    free = [{"object": "Lamp", "variable": "power"},
            {"object": "Over", "variable": "power", "max": 20}, {"object": "Over", "variable": "direction"},
            {"object": "Over", "variable": "exponent", "min": 1, "max": 60},
            {"object": "Side", "variable": "direction"}]
    p = problem_of(model, free, LEAST_POWER, [DESK_GOAL])
    v = p.variables
    (lamp,) = [i for i, k in v.power_variables if k not in v.spots]
    e = v.spots[1].exponent_index
    z = np.full(v.size, 0.4)
    hops = substitution_hops(p, z)
    off = z.copy()
    off[lamp] = 0.0
    targets = target_hops(p, off)
    assert len(targets) == 2 and len(hops) == 4 + 2
    np.testing.assert_allclose([h[e] for h in hops[:4]], [0.0, 0.4 - 2 * EXPONENT_STEP, 0.4 + 2 * EXPONENT_STEP,
                                                           0.4 + 3 * EXPONENT_STEP], atol=1e-12)
    for h in hops[:4]:  # the lamp off and the exponent moved, nothing else
        assert set(np.nonzero(h != z)[0]) == {lamp, e}
    for h, t in zip(hops[4:], targets, strict=True):
        np.testing.assert_array_equal(h, t)
        assert h[lamp] == 0.0
    # an exponent at its range's edge: the steps past it are no hop
    z[e] = 0.0
    assert len(substitution_hops(p, z)) == 2 + 2
    # the lamp off (below SWITCH_OFF): nothing to substitute
    z[lamp] = 0.005
    assert substitution_hops(p, z) == []


def test_a_last_stage_that_gains_starts_another_pass_of_cycles_and_last_stage(two_lamps, monkeypatch):
    """When stage 4's polishes beat the best design by more than REPOLISH_GAIN, the search runs its cycles
    (numbered on) and stage 4 again from the new best, at most SEARCH_PASSES passes; the share of the
    plan done rises through them. Least power on the two-lamp office, stage 4's pick made by hand (the
    Corner alone), and its polish's objective lowered on the way back, so that it gains."""
    stages = []
    run = _Starts.run

    def recorded(self, starts, outcomes, stage=None):
        stages.append(stage)
        cancelled = run(self, starts, outcomes, stage)
        if stage and stage[0].startswith("polish, other lamps"):
            for o in outcomes[-len(starts):]:  # a polish that won by far
                o.objective -= 1e3
                o.rank = (o.rank[0], o.rank[1] - 1e3)
        return cancelled

    free = [{"object": name, "variable": "power", "min": 0, "max": 100} for name in ("Lamp", "Corner")]
    design = parse_sections(free, LEAST_POWER, [DESK_GOAL], optimizer={"workers": 1})
    problem = build_problem(two_lamps, design)
    corner = np.array([0.0, 100.0])

    def picks(hopped, best, power, count):
        return [_Outcome(0, "scan", (0, 100.0), corner, 100.0, True, "", [], 0, 0, 0,
                         problem.variables.to_unit(corner))]

    monkeypatch.setattr(_Starts, "run", recorded)
    monkeypatch.setattr(multistart, "_other_lamps", picks)
    optimize(problem, options=design.optimizer)
    labels = [stage[0] for stage in stages if stage]
    last_stages = [label for label in labels if label.startswith("hops, other lamps")]
    assert last_stages == ["hops, other lamps"] + [f"hops, other lamps (pass {k})"
                                                   for k in range(2, SEARCH_PASSES + 1)]
    after = labels[labels.index("hops, other lamps") + 1:]
    next_hops = next(label for label in after if label.startswith("hops, cycle"))
    assert next_hops == f"hops, cycle {SEARCH_CYCLES + 1}, round 1"  # the second pass's first cycle
    shares = [stage[1] for stage in stages if stage]
    assert shares == sorted(shares) and shares[-1] < 1.0


def outweighed_polish(two_lamps, powers, iterations: int, outweighed: float, start_met: bool = False):
    """A polish of the two-lamp office's least power from ``powers`` (W; ``start_met``: asserted to meet
    the desk goal) with the run's objective scale times ``outweighed``: (its evaluation, converged, run)."""
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"}]
    problem = problem_of(two_lamps, free, LEAST_POWER, [DESK_GOAL])
    z0 = problem.variables.to_unit(np.array(powers, dtype=float))
    assert problem.evaluate(problem.variables.from_unit(z0)).goals_met or not start_met
    run = Run(problem, "polish", iterations, None, 1000.0, 0.0)
    run.f_scale *= outweighed
    run.begin_start(0)
    problem.reset()
    z, converged, _ = run.solve(z0)
    return problem.evaluate(run.x_of(z)), converged, run


@pytest.mark.parametrize("outweighed", [1.0, 1e-4, 1e-6])
def test_a_polish_reaches_the_goals_when_the_objectives_gradient_outweighs_their_penalty(two_lamps, outweighed):
    """A polish from below the desk goal ends meeting it at the least power (the desk lamp alone) in a few
    iterations, even when the objective's gradient is 10⁴–10⁶ times its start's scale (``outweighed``:
    the run's objective scale shrunk, as a hot spot's clear outgrows the baseline's): the steered penalty
    weight makes each step remove the linearized violation. Before, the QP bought objective with slack and
    the polish ended at zero power (10⁻⁴) or where it began (10⁻⁶), outside the goal."""
    optimum = 300.0 / desk_min_lux_per_watt(two_lamps, [1.0, 0.0])
    ev, converged, run = outweighed_polish(two_lamps, [0.5 * optimum, 0.2 * optimum], 20, outweighed)
    assert ev.goals_met and converged and run.start_iterations <= 5
    assert ev.x[0] == pytest.approx(optimum, rel=1e-3) and ev.x[1] <= 1e-3 * optimum


@pytest.mark.parametrize("outweighed", [1e-5, 1e-7, 1e-9])
def test_a_polish_from_a_met_design_moves_when_the_objectives_gradient_is_huge(two_lamps, outweighed):
    """From a design that meets the desk goal at twice the least power, a polish reaches the least power
    (the desk lamp alone) also when the objective's gradient is 10⁵–10⁹ times its start's scale (the
    living room's washer hot spot put *clear* there). SLSQP's absolute tolerance then ended the step's QP
    at d = 0 ("success", or "inequality constraints incompatible", which the QP's slack rules out), and
    the polish stopped where it began, the model predicting no decrease; the QP is now solved again,
    scaled, when it gains nothing on d = 0."""
    optimum = 300.0 / desk_min_lux_per_watt(two_lamps, [1.0, 0.0])
    ev, _, run = outweighed_polish(two_lamps, [2.0 * optimum, 0.3 * optimum], 40, outweighed, start_met=True)
    assert ev.goals_met and run.start_iterations >= 2
    assert ev.x[0] == pytest.approx(optimum, rel=2e-3) and ev.x[1] <= 2e-3 * optimum


def test_a_runs_best_point_seen_starts_at_its_own_start_not_at_the_scene(two_lamps):
    """keep_best ends a start at the best point it visited, from its own start on. A start from a design
    far below the desk goal that has not reached it keeps its own start point, not the scene's design
    (which meets the goal): the main before began every run's best at the scene, so a start that never
    met the goals handed back the user's own lighting (the living room's default did)."""
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"}]
    problem = problem_of(two_lamps, free, LEAST_POWER, [DESK_GOAL])
    v = problem.variables
    assert problem.start.goals_met  # the scene's design: 100 W each
    z0 = v.to_unit(0.01 * v.initial)
    run = Run(problem, "lbfgsb", 5, None, 1000.0, 0.0)
    run.begin_start(0)
    run.record(z0)
    assert run.best_rank[0] == 1 and not problem.evaluate(v.from_unit(z0)).goals_met
    np.testing.assert_array_equal(run.best_z, z0)
    better = v.to_unit(0.02 * v.initial)  # less violation: the new best
    run.record(better)
    np.testing.assert_array_equal(run.best_z, better)
    run.record(z0)
    np.testing.assert_array_equal(run.best_z, better)


def test_a_polish_is_sqp_and_reaches_the_least_power_from_a_met_design():
    """A polish (method auto's third stage) is an sqp start; from a feasible design of the two-lamp office
    at 2.5× the least power it reaches the least power (the exact optimum: the desk lamp alone at 300 lx)
    and meets the goal on every iterate it keeps."""
    lamps = [PointLight("Lamp", (1.5, 1.5, 2.3), 100.0), PointLight("Corner", (0.3, 2.7, 2.3), 100.0)]
    model = RadiosityModel(office(lamps), SETTINGS)
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"}]
    problem = problem_of(model, free, LEAST_POWER, [DESK_GOAL])
    assert Run(problem, "polish", 10, None, 1000.0, 0.0).method == "sqp"
    optimum = 300.0 / desk_min_lux_per_watt(model, [1.0, 0.0])  # W of the desk lamp alone
    z0 = problem.variables.to_unit(np.array([2.0 * optimum, 0.5 * optimum]))
    assert problem.evaluate(problem.variables.from_unit(z0)).goals_met
    o = _run_start(problem, 0, "polish", z0, 150, True, 1000.0)
    assert o.method == "polish" and o.rank[0] == 0 and o.converged
    assert o.x[0] == pytest.approx(optimum, rel=2e-3) and o.x[1] <= 1e-3 * optimum


def test_a_search_whose_hops_find_nothing_new_polishes_nothing(one_lamp):
    """One lamp, least power: its only hop (switched off) comes back to the first stage's design, so no
    hop is distinct and nothing is polished, nor polished again."""
    design = parse_sections([{"object": "Lamp", "variable": "power"}], LEAST_POWER, [DESK_GOAL],
                            optimizer={"workers": 1})
    result = optimize(build_problem(one_lamp, design), options=design.optimizer)
    assert result.start_methods == ["lbfgsb", "paper", "scan"] and result.feasible
    assert result.variables[0].value == pytest.approx(300.0 / desk_min_lux_per_watt(one_lamp), rel=5e-3)


def test_the_last_stage_picks_the_best_hops_that_light_other_lamps():
    """Stage 4's picks from the best design's hops: by rank, those whose lamps on differ from the best
    design's, each distinct from it and from the picks before."""
    power = np.array([True, True, True, False])  # three lamps' powers and a reflectance

    def outcome(index, z, objective, met=True):
        return _Outcome(index, "scan", (0, objective) if met else (1, objective), np.array(z), objective, True,
                        "", [], 0, 0, 0, np.array(z))

    best = outcome(0, [1.0, 0.0, 0.0, 0.5], -10.0)
    hops = [outcome(1, [1.0, 0.0, 0.0, 0.8], -9.9),  # the best hop, but its lamps are the best design's
            outcome(2, [0.0, 1.0, 0.0, 0.5], -8.0),  # lamp 2 instead of lamp 1
            outcome(3, [0.0, 1.0, 0.0, 0.5 + 0.5 * DISTINCT], -7.9),  # hop 2's design again
            outcome(4, [1.0, 0.0, 0.3, 0.5], -7.0),  # lamps 1 and 3
            outcome(5, [0.0, 0.0, 1.0, 0.5], -6.0),  # lamp 3
            outcome(6, [0.0, 0.0, 0.005, 0.1], 5.0, met=False)]  # all off (lamp 3 below SWITCH_OFF), goals missed
    assert lamps_on(best.z, power) == (True, False, False) and lamps_on(hops[5].z, power) == (False,) * 3
    assert [o.index for o in _other_lamps(hops, best, power, 2)] == [2, 4]
    assert [o.index for o in _other_lamps(hops, best, power, 10)] == [2, 4, 5, 6]
    assert _other_lamps(hops[:1], best, power, 2) == []


def test_the_default_ends_with_the_best_designs_hops_and_polishes_those_that_light_other_lamps(
        two_lamps, monkeypatch):
    """After the cycles, the best design's hops (those run before are not run again) and stage 4's picks
    of them polished, again only while they beat the best design by REPOLISH_GAIN; the result is the best start of all.
    Least power on the two-lamp office: every hop's powers solve back to the Lamp alone, so there is no
    pick; one is then made by hand, the Corner alone, whose polish reaches the Lamp alone again and,
    not beating it by that much, is not polished again."""
    stages, seen = [], {}
    run = _Starts.run

    def recorded(self, starts, outcomes, stage=None):
        seen["outcomes"] = outcomes
        stages.append((stage[0] if stage else None, [(a[1], a[2].copy()) for a in starts]))
        return run(self, starts, outcomes, stage)

    def picks(hopped, best, power, count):
        seen.update(before=list(seen["outcomes"]), hopped=hopped, best=best)
        seen["picked"] = _other_lamps(hopped, best, power, count) + seen.get("extra", [])
        return seen["picked"]

    monkeypatch.setattr(_Starts, "run", recorded)
    monkeypatch.setattr(multistart, "_other_lamps", picks)
    free = [{"object": name, "variable": "power", "min": 0, "max": 100} for name in ("Lamp", "Corner")]
    design = parse_sections(free, LEAST_POWER, [DESK_GOAL], optimizer={"workers": 1})
    problem = build_problem(two_lamps, design)
    optimum = 300.0 / desk_min_lux_per_watt(two_lamps, [1.0, 0.0])  # W of the Lamp alone
    result = optimize(problem, options=design.optimizer)
    labels = [label for label, _ in stages]
    k = labels.index("hops, other lamps")
    assert all(label.startswith(("first", "hops, cycle", "polish, cycle")) for label in labels[:k])
    best = seen["best"]
    assert best is min(seen["before"], key=lambda o: (o.rank, o.index))
    # two lamps: hop_plan's and a lamp swap (no spot to mirror, trade or substitute)
    moves = all_hops(problem, best.z) + substitution_hops(problem, best.z)
    assert len(moves) == len(hop_plan(best.z, problem.variables.names)) + 1
    assert len(seen["hopped"]) == len(moves) and all(o.method == "scan" for o in seen["hopped"])
    earlier = [z0 for _, starts in stages[:k] for method, z0 in starts if method == "scan"]
    ran = [z0 for _, z0 in stages[k][1]]
    assert not any(np.array_equal(z, e) for z in ran for e in earlier)  # not run again
    assert len(ran) + sum(any(np.array_equal(z, e) for e in earlier) for z in moves) == len(moves)
    power = np.ones(2, dtype=bool)
    assert lamps_on(best.z, power) == (True, False)
    assert all(lamps_on(o.z, power) == (True, False) for o in seen["hopped"])
    assert seen["picked"] == [] and labels[-1] == "hops, other lamps"  # nothing to polish
    # the Lamp alone, at the least power that meets the goal within the 1% a goal is met within (the best
    # point an lbfgsb start crosses can be up to that far below the exact optimum)
    assert result.x[0] == pytest.approx(optimum, rel=1e-2) and result.x[1] <= 1e-3 * optimum
    assert result.feasible and result.goals[0].achieved >= 300.0 * 0.99
    # a pick by hand: the Corner alone at a power that meets the goal
    corner = problem.variables.to_unit(np.array([0.0, 100.0]))
    seen["extra"] = [_Outcome(0, "scan", (0, 100.0), np.array([0.0, 100.0]), 100.0, True, "", [], 0, 0, 0, corner)]
    stages.clear()
    again = optimize(build_problem(two_lamps, design), options=design.optimizer)
    labels = [label for label, _ in stages]
    assert labels[-2:] == ["hops, other lamps", "polish, other lamps, round 1"]  # once: it did not overtake
    np.testing.assert_array_equal(stages[-1][1][0][1], corner)
    polished = again.start_designs[-1]
    assert again.start_methods[-1] == "polish" and polished[0] == pytest.approx(optimum, rel=1e-2)
    assert again.objective == pytest.approx(min(again.start_objectives), rel=1e-9) and again.feasible
    assert again.objective == pytest.approx(result.objective, rel=1e-4)  # the same optimum


def test_a_power_subproblem_is_the_problem_at_a_held_shape():
    """Powers free, the spots' directions and exponents and a reflectance held at a design's values:
    the same values and power gradients as the whole problem there, from influence factors."""
    model = two_boards()
    free = [{"object": "Spot", "variable": "power", "min": 0, "max": 10},
            {"object": "Spot", "variable": "direction", "max": 60.0},
            {"object": "Spot", "variable": "exponent", "min": 1, "max": 300},
            {"object": "Far", "variable": "reflectance", "min": 0.1, "max": 0.9}]
    goal = {"objects": ["Far", "Near"], "faces": {"facing": "up"}, "quantity": "illuminance", "stat": "avg",
            "op": ">=", "value": 300.0}
    problem = build_problem(model, parse_sections(free, [{"term": "private", "sense": "max"}, LEAST_POWER[0]],
                                                  [goal]))
    v = problem.variables
    x = v.from_unit(np.array([0.3, 0.62, 0.45, 0.7, 0.2]))
    sub = problem.power_subproblem(x)
    assert sub.influence is not None and sub.variables.size == 1
    whole, part = problem.evaluate(x), sub.evaluate(np.array([x[0]]))
    # (to the model's solver tolerance, 1e-6: the whole problem solves, the subproblem combines solves)
    assert part.objective == pytest.approx(whole.objective, rel=1e-5)
    np.testing.assert_allclose(part.goal_exact, whole.goal_exact, rtol=1e-5)
    g_whole = problem.gradient(whole, 1.0, np.ones(1))
    g_part = sub.gradient(part, 1.0, np.ones(1))
    assert g_part[0] == pytest.approx(g_whole[0], rel=1e-4)
    np.testing.assert_array_equal(problem.with_powers(x, sub, np.array([2.5])), np.r_[2.5, x[1:]])
    np.testing.assert_array_equal(problem.powers_of(x, sub), x[:1])


def test_linear_goals_rows_on_the_powers_are_one_matrix(two_lamps):
    """A power-only problem on influence factors: the element-wise constraints of goals linear in the
    fields (illuminance, luminance, uniformity) have one Jacobian, the same as each element's own
    gradient and exact for any step; brightness (perceptual, not linear) and a problem with a free
    reflectance have none (their rows stay one gradient each)."""
    free = [{"object": "Lamp", "variable": "power", "max": 200}, {"object": "Corner", "variable": "power", "max": 200}]
    goals = [DESK_GOAL,
             {"objects": ["North Wall", "West Wall"], "quantity": "illuminance", "stat": "max", "op": "<=",
              "value": 450.0},
             {"objects": ["Floor"], "quantity": "luminance", "stat": "max", "op": "<=", "value": 60.0},
             {"objects": ["Desk"], "quantity": "illuminance", "stat": "uniformity", "op": ">=", "value": 0.7},
             {"objects": ["Floor"], "quantity": "brightness", "stat": "min", "op": ">=", "value": 1.0}]
    problem = problem_of(two_lamps, free, LEAST_POWER, goals)
    assert problem.influence is not None
    x, step = np.array([80.0, 30.0]), np.array([-17.0, 41.0])
    ev, moved = problem.evaluate(x), problem.evaluate(x + step)
    for j in range(4):
        jac = problem.element_constraint_jacobian(j)
        g = problem.goals[j]
        assert jac.shape == (g.count, 2) and np.abs(jac).max() > 0
        change = g.element_constraints(moved.measures) - g.element_constraints(ev.measures)
        np.testing.assert_allclose(jac @ step, change, rtol=1e-9, atol=1e-12 * np.abs(change).max())
        for i in (0, g.count // 2, g.count - 1):
            one = np.zeros(g.count)
            one[i] = 1.0
            np.testing.assert_allclose(jac[i], problem.gradient(ev, 0.0, None, element_coefs={j: one}),
                                       rtol=1e-9, atol=1e-15)
    assert problem.element_constraint_jacobian(4) is None
    with_reflectance = problem_of(two_lamps, free + [{"object": "Desk", "variable": "reflectance"}], LEAST_POWER,
                                  goals[:2])
    assert with_reflectance.influence is None and with_reflectance.element_constraint_jacobian(1) is None


def test_a_hop_solves_its_powers_from_its_own_and_from_half_their_range_and_keeps_the_better(
        two_lamps, monkeypatch):
    """The powers' problem at a held shape need not be convex (which lamps carry the light): a hop's
    powers are solved by SLSQP from the hop's own and from every power at ``SCAN_LEVELS``, and the hop
    ends at the better of the two on the whole problem."""
    free = [{"object": "Lamp", "variable": "power", "max": 200}, {"object": "Corner", "variable": "power", "max": 200}]
    problem = problem_of(two_lamps, free, [{"term": "private", "sense": "max"}, LEAST_POWER[0]], [DESK_GOAL])
    runs, real = [], multistart._run_start

    def spy(sub, index, method, z0, *args, **kwargs):
        runs.append((method, np.array(z0), real(sub, index, method, z0, *args, **kwargs)))
        return runs[-1][2]

    monkeypatch.setattr(multistart, "_run_start", spy)
    hop = np.array([0.05, 0.95])
    outcome = multistart._scan_start(problem, 3, hop, 200, 1000.0)
    assert [m for m, _, _ in runs] == [multistart.SCAN_METHOD] * (1 + len(multistart.SCAN_LEVELS))
    np.testing.assert_allclose(runs[0][1], hop)
    for (_, z0, _), level in zip(runs[1:], multistart.SCAN_LEVELS, strict=True):
        np.testing.assert_array_equal(z0, level)
    ends = [problem.evaluate(o.x) for _, _, o in runs]
    best = min(range(len(runs)), key=lambda k: (runs[k][2].rank, k))
    assert outcome.method == "scan" and outcome.index == 3
    np.testing.assert_allclose(outcome.x, ends[best].x)
    assert outcome.objective == pytest.approx(min(ev.objective for ev in ends if ev.goals_met), rel=1e-6)
    assert outcome.iterations == sum(o.iterations for _, _, o in runs)


def test_power_subproblems_share_their_sources_solves(count_calls):
    """The column cache of method auto's hops: a power subproblem takes every source's solve that an
    earlier one made at the same reflectances and shape (the lamp's, and the spot's once it is turned
    back), solves only the rest, and its combined bases equal a full solve of the whole problem at
    that design (the solver at 1e-12)."""
    spot_at, down = np.array([1.5, 1.5, 2.4]), np.array([0.0, 0.0, -1.0])
    scene = office([PointLight("Lamp", (0.4, 2.6, 2.3), 60.0)],
                   [SpotLight("Spot", spot_at, down, flux=20.0, exponent=8.0)])
    model = RadiosityModel(scene, Settings(max_element_size=0.5, rays_per_side=64, tolerance=1e-12))
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Spot", "variable": "power", "max": 100},
            {"object": "Spot", "variable": "direction"}, {"object": "Spot", "variable": "exponent", "max": 50},
            {"object": "Desk", "variable": "reflectance", "min": 0.1, "max": 0.9}]
    terms = [{"term": "clear", "sense": "max"}, LEAST_POWER[0]]
    problem = problem_of(model, free, terms, [DESK_GOAL])
    v = problem.variables
    z = np.array([0.4, 0.3, 0.5, 0.5, 0.5, 0.6])
    turned, darker = z.copy(), z.copy()
    turned[2:4] = (0.8, 0.35)
    darker[5] = 0.2
    cache = {}
    solves = count_calls(model.transport, "solve")
    problem.power_subproblem(v.from_unit(z), cache)
    problem.power_subproblem(v.from_unit(turned), cache)
    assert len(solves) == 3 and len(cache) == 3  # the lamp's solve taken from the first
    x = v.from_unit(z)
    x[:2] = (37.0, 55.0)  # other powers, the shape of the first
    again = problem.power_subproblem(x, cache)
    assert len(solves) == 3  # every column from the cache
    problem.power_subproblem(v.from_unit(darker), cache)
    assert len(solves) == 5  # another reflectance: both sources solved again
    part = again.evaluate(problem.powers_of(x, again))
    state = v.state(x)
    whole = model.solve(state.strengths, state.reflectance, state.units, tolerance=1e-12)
    np.testing.assert_allclose(part.solution.radiosity, whole.radiosity, rtol=1e-9, atol=1e-9 * whole.radiosity.max())
    np.testing.assert_allclose(part.solution.irradiance, whole.irradiance, rtol=1e-9,
                               atol=1e-9 * whole.irradiance.max())
    assert part.objective == pytest.approx(problem.evaluate(x).objective, rel=1e-9)


def test_power_only_problems_use_influence_factors(two_lamps, count_calls):
    free = [{"object": "Lamp", "variable": "power"}, {"object": "Corner", "variable": "power"}]
    problem = problem_of(two_lamps, free, LEAST_POWER, [DESK_GOAL])
    assert problem.influence is not None and problem.influence.solves == 2
    calls = count_calls(two_lamps.transport, "solve")
    optimize(problem)
    assert calls == []  # no solve during the optimization


def test_bad_optimizer_settings(one_lamp):
    problem = problem_of(one_lamp, [{"object": "Lamp", "variable": "power"}], LEAST_POWER)
    with pytest.raises(InputError, match="optimizer.method"):
        optimize(problem, method="newton")
    with pytest.raises(InputError, match="optimizer.max_iterations"):
        optimize(problem, max_iterations=0)
    with pytest.raises(InputError, match="no free variables"):
        problem_of(one_lamp, [], LEAST_POWER)
