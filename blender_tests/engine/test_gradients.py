"""Exact (adjoint) gradients against central finite differences, on randomised small scenes.

The model's form factors are fixed once built, so the objective is a smooth deterministic function of
the variables; solves use float64 and a 1e-12 tolerance. Every objective term, every goal kind and
every variable kind (power of point, cos^n spot, Blender spot, area light and emissive mesh; surface
reflectance; spot direction and exponent, also of a Blender spot converted to cos^n), with and without
the adaptation derivative.
"""

from dataclasses import replace

import numpy as np
import pytest

from radioptimization_addon.engine import light_units, shapes
from radioptimization_addon.engine.errors import InputError
from radioptimization_addon.engine.optimize import build_problem
from radioptimization_addon.engine.photometry import luminance
from radioptimization_addon.engine.problem import QUANTITIES, STATS, TERMS, check_scene
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings
from radioptimization_addon.engine.scene import AreaLight, PointLight, Scene, SpotLight
from radioptimization_addon.engine.spec import parse_sections
from radioptimization_addon.engine.variables import InfluenceFactors, VariableSet


def problem_of(model, free, terms=(), goals=(), adaptation="differentiated", **kwargs):
    """The BoundProblem of the spec sections ``free``, ``goals`` (terms) and ``constraints`` (goals)."""
    design = parse_sections(free, terms, goals, optimizer={"adapt_brightness": adaptation == "differentiated"})
    return build_problem(model, design, **kwargs)


def variables_of(model, free):
    """The VariableSet of a spec's ``free`` list, checked as a study checks it."""
    design = parse_sections(free)
    check_scene(design, model.scene)
    return VariableSet(model, design.free)


RTOL = 1e-4
FREE = [
    {"object": "Lamp", "variable": "power"},
    {"object": "Spot", "variable": "power"},
    {"object": "Spot", "variable": "direction"},
    {"object": "Spot", "variable": "exponent"},
    {"object": "Cone", "variable": "power"},
    {"object": "Cone", "variable": "direction", "max": 60},
    {"object": "Cone", "variable": "exponent"},
    {"object": "Area", "variable": "power"},
    {"object": "Panel", "variable": "power"},
    {"object": "North Wall", "variable": "reflectance"},
    {"object": "Desk", "variable": "reflectance", "max": 0.6},
]


def random_scene(seed: int) -> Scene:
    rng = np.random.default_rng(seed)
    size = (rng.uniform(2.5, 3.5), rng.uniform(2.0, 3.0), rng.uniform(2.2, 2.6))
    meshes = shapes.room_walls(size, 0.5)
    for mesh in meshes:
        mesh.reflectance[:] = rng.uniform(0.2, 0.8, 3)
    sx, sy, sz = size
    desk = shapes.box("Desk", (1.0, 0.8, 0.0), (2.0, 1.6, 0.75), rng.uniform(0.2, 0.7, 3))
    # goal targets by material and by face attribute: the top (triangles 2, 3) and one side (4, 5)
    top = np.isin(np.arange(12), [2, 3])
    meshes.append(replace(desk, materials=("Wood", "Top"), material_index=top.astype(int),
                          face_attributes={"front_and_top": top | np.isin(np.arange(12), [4, 5])}))
    meshes.append(
        shapes.rectangle(
            "Panel",
            (sx / 2, sy - 0.01, 1.5),
            (0.25, 0, 0),
            (0, 0, 0.2),
            0.3,
            emission=rng.uniform(0.5, 2.0, 3),
        )
    )
    return Scene(
        meshes=meshes,
        point_lights=[
            PointLight("Lamp", (sx / 2, sy / 2, sz - 0.2), rng.uniform(30, 90), rng.uniform(0.7, 1, 3))
        ],
        spot_lights=[
            SpotLight(
                "Spot",
                (0.5, 0.5, sz - 0.2),
                (0.3, 0.2, -1.0),
                color=rng.uniform(0.7, 1, 3),
                flux=rng.uniform(20, 60),
                exponent=rng.uniform(3, 10),
            ),
            SpotLight(
                "Cone",
                (sx - 0.5, sy - 0.6, sz - 0.2),
                (-0.2, -0.1, -1.0),
                model="blender",
                power=rng.uniform(40, 90),
                spot_size=np.radians(70),
                spot_blend=0.3,
            ),
        ],
        area_lights=[
            AreaLight(
                "Area",
                [[1.0, 1.8, sz - 0.01], [1.5, 1.8, sz - 0.01], [1.5, 2.2, sz - 0.01], [1.0, 2.2, sz - 0.01]],
                rng.uniform(20, 60),
            )
        ],
    )


@pytest.fixture(scope="module", params=[0, 1])
def model(request):
    return RadiosityModel(
        random_scene(request.param),
        Settings(max_element_size=0.5, rays_per_side=64, tolerance=1e-12, seed=request.param),
    )


def test_visible_sides_is_the_transpose_of_element_values(model):
    """The gradient's scatter of element cotangents onto the sides (RadiosityModel.visible_sides) is the
    transpose of the elements' reading of their visible sides: ⟨element_values(r), d⟩ = ⟨r, visible_sides(d)⟩
    for any r, d, and it is zero on every side that is no element's visible side."""
    rng = np.random.default_rng(3)
    r = rng.standard_normal((model.n_active, 3))
    d = rng.standard_normal((model.elements.count, 3))
    sides = model.visible_sides(d)
    assert np.sum(model.element_values(r) * d) == pytest.approx(np.sum(r * sides), rel=1e-12)
    shown = np.zeros(model.n_active, dtype=bool)
    shown[model.primary[model.primary >= 0]] = True
    assert np.all(sides[~shown] == 0.0)
    np.testing.assert_array_equal(sides[model.primary[model.primary >= 0]], d[model.primary >= 0])


def interior_point(problem, seed=7):
    v = problem.variables
    z = np.random.default_rng(seed).uniform(0.25, 0.75, v.size)
    return v.from_unit(z)


def central_differences(problem, x, scalar, rel_step=1e-3):
    """Fourth-order central differences (truncation error O(h⁴): a plain central difference at 1e-4 of
    the range misses a cos^n exponent's derivative under a brightness min by 1.3e-4, measured)."""
    v = problem.variables
    out = np.zeros(v.size)
    for i in range(v.size):
        h = rel_step * (v.upper[i] - v.lower[i])
        f = {}
        for k in (2, 1, -1, -2):
            xk = x.copy()
            xk[i] += k * h
            f[k] = scalar(problem.evaluate(xk))
        out[i] = (8 * (f[1] - f[-1]) - (f[2] - f[-2])) / (12 * h)
    return out


def assert_gradient(analytic, numeric, rtol=RTOL):
    scale = np.max(np.abs(numeric))
    assert scale > 0, "degenerate test: zero gradient"
    err = np.abs(analytic - numeric)
    # component-wise, relative to the component or (for tiny ones) to the gradient's size
    assert np.all(err <= rtol * np.maximum(np.abs(numeric), 1e-3 * scale)), (analytic, numeric)


@pytest.mark.parametrize("adaptation", ["differentiated", "fixed"])
@pytest.mark.parametrize("term", TERMS)
def test_objective_term_gradient(model, term, adaptation):
    problem = problem_of(
        model, FREE, [{"term": term, "sense": "max", "weight": 1.7}], adaptation=adaptation
    )
    x = interior_point(problem)
    ev = problem.evaluate(x)
    g = problem.gradient(ev)
    fd = central_differences(problem, x, lambda e: e.objective)
    assert_gradient(g, fd)


@pytest.mark.parametrize("term", ["brightness", "non_uniform", "peripheral", "clear"])
def test_impression_term_gradient_with_emitters_included(model, term):
    """The paper's all-element sums (optimizer.perception_includes_emitters): the Panel's own surface
    counts, and the gradient follows it (the default, without it, is the test above)."""
    design = parse_sections(FREE, [{"term": term, "sense": "max"}],
                            optimizer={"perception_includes_emitters": True})
    problem = build_problem(model, design)
    excluded = problem_of(model, FREE, [{"term": term, "sense": "max"}])
    x = interior_point(problem)
    ev = problem.evaluate(x)
    assert ev.objective != pytest.approx(excluded.evaluate(x).objective, rel=1e-6)
    assert_gradient(problem.gradient(ev), central_differences(problem, x, lambda e: e.objective))


GOAL_KINDS = [(q, s) for q in QUANTITIES for s in STATS if s != "uniformity" or q == "illuminance"]


@pytest.mark.parametrize("quantity,stat", GOAL_KINDS)
def test_goal_gradient(model, quantity, stat):
    value = {"radiosity": 1.0, "illuminance": 500.0, "luminance": 100.0, "brightness": 1.0}[quantity]
    value = 0.5 if stat == "uniformity" else value
    goal = {"objects": ["Desk", "South Wall"], "quantity": quantity, "stat": stat, "op": ">=", "value": value}
    problem = problem_of(model, FREE, [], [goal])
    x = interior_point(problem)
    ev = problem.evaluate(x)
    g = problem.gradient(ev, 0.0, np.array([1.0]))
    fd = central_differences(problem, x, lambda e: e.goal_smooth[0])
    assert_gradient(g, fd)


@pytest.mark.parametrize("stat", [s for s in STATS if s != "uniformity"])
def test_brightness_goal_gradient_with_fixed_adaptation(model, stat):
    goal = {"objects": ["Desk"], "quantity": "brightness", "stat": stat, "op": "<=", "value": 2.0}
    problem = problem_of(model, FREE, [], [goal], adaptation="fixed")
    x = interior_point(problem, seed=3)
    ev = problem.evaluate(x)
    g = problem.gradient(ev, 0.0, np.array([1.0]))
    # the soft ratio (a log-sum-exp at β = 500 over value/avg) curves sharply: at 1e-3 of the range the
    # differences' own truncation error reaches 1.7e-4 of one component (measured), at 3e-4 it is 1.4e-6
    step = 3e-4 if stat == "ratio" else 1e-3
    assert_gradient(g, central_differences(problem, x, lambda e: e.goal_smooth[0], rel_step=step))


@pytest.mark.parametrize("quantity", ["illuminance", "brightness"])
def test_elementwise_goal_gradient(model, quantity):
    """The per-element form of ``min >=`` goals used by lbfgsb."""
    goal = {"objects": ["Desk"], "quantity": quantity, "stat": "min", "op": ">=", "value": 300.0}
    problem = problem_of(model, FREE, [{"term": "power"}], [goal])
    x = interior_point(problem, seed=5)
    ev = problem.evaluate(x)
    coefs = {0: np.random.default_rng(1).uniform(0, 1, len(problem.goals[0].elements))}
    g = problem.gradient(ev, 0.3, None, element_coefs=coefs)
    fd = central_differences(problem, x, lambda e: problem.scalar(e, 0.3, None, coefs))
    assert_gradient(g, fd)


TARGETS = {
    "facing": {"objects": ["Desk", "South Wall"], "faces": {"facing": "up"}},
    "side": {"objects": ["Desk"], "faces": {"facing": "side", "within_deg": 20}},
    "material": {"objects": ["Desk"], "faces": {"material": "Top"}},
    "attribute": {"objects": ["Desk"], "faces": {"attribute": "front_and_top"}},
    "work_plane": {"work_plane": {"over": ["Floor"], "height": 0.8, "margin": 0.4, "spacing": 0.3}},
}


@pytest.mark.parametrize("stat", STATS)
@pytest.mark.parametrize("target", TARGETS)
def test_target_goal_gradient(model, target, stat):
    """Every target kind and stat, every variable kind (spot directions and exponents move the work
    plane's direct light through the points' own sample geometry)."""
    goal = {**TARGETS[target], "quantity": "illuminance", "stat": stat, "op": ">=",
            "value": 0.5 if stat == "uniformity" else 300.0}
    problem = problem_of(model, FREE, [], [goal])
    x = interior_point(problem, seed=4)
    ev = problem.evaluate(x)
    g = problem.gradient(ev, 0.0, np.array([1.0]))
    # a step of 1e-4 of the range: the soft minimum of a few dozen points curves faster than the
    # default step's fourth-order truncation allows (measured: 3.7e-4 relative at 1e-3, 4e-8 at 1e-4). The
    # soft maximum (β = 500) over a face set whose two brightest values are close curves faster still: on
    # another sample stream (seed 1, facing) 0.27 relative at 1e-4, 1.6e-4 at 1e-5, 5.9e-6 at 1e-6, while
    # at 1e-6 a work plane's differences are round-off (2.8e-4). So a max must agree at 1e-4 or at 1e-6.
    steps = (1e-4, 1e-6) if stat == "max" else (1e-4,)
    errors = []
    for step in steps:
        try:
            assert_gradient(g, central_differences(problem, x, lambda e: e.goal_smooth[0], rel_step=step))
            break
        except AssertionError as exc:
            errors.append(exc)
    else:
        raise errors[0]


ELEMENTWISE = {"min": (">=", 300.0), "uniformity": (">=", 0.6), "ratio": ("<=", 2.0)}


@pytest.mark.parametrize("stat", ELEMENTWISE)
@pytest.mark.parametrize("target", ["material", "work_plane"])
def test_target_elementwise_gradient(model, target, stat):
    """The per-value form (q_i ≥ K, q_i ≥ U·avg, q_i ≤ K·avg) constrained methods use, as a linear map of
    the values."""
    op, value = ELEMENTWISE[stat]
    goal = {**TARGETS[target], "quantity": "illuminance", "stat": stat, "op": op, "value": value}
    problem = problem_of(model, FREE, [{"term": "power"}], [goal])
    assert problem.goals[0].elementwise
    x = interior_point(problem, seed=6)
    ev = problem.evaluate(x)
    coefs = {0: np.random.default_rng(2).uniform(0, 1, problem.goals[0].count)}
    g = problem.gradient(ev, 0.3, None, element_coefs=coefs)
    assert_gradient(g, central_differences(problem, x, lambda e: problem.scalar(e, 0.3, None, coefs)))


def test_a_ratio_goal_per_element_is_every_value_at_most_k_times_the_average(model):
    """``ratio <= K`` element by element: c_i = (q_i − K·avg)/(K·avg₀), so its largest row is ≤ 0 exactly
    when the exact ratio max/avg is ≤ K, and it is (ratio − K)/K · avg/avg₀."""
    goal = {"objects": ["Desk", "Floor"], "quantity": "luminance", "stat": "ratio", "op": "<=", "value": 1.5}
    problem = problem_of(model, FREE, [{"term": "power"}], [goal])
    g = problem.goals[0]
    for seed in (1, 2):
        ev = problem.evaluate(interior_point(problem, seed=seed))
        q = g.element_values(ev.measures)
        avg = float(g.area_weight @ q)
        ratio = ev.goal_exact[0]
        assert ratio == pytest.approx(q.max() / avg, rel=1e-12)
        assert g.element_constraints(ev.measures).max() == pytest.approx(
            (ratio - 1.5) / 1.5 * avg / g.value_scale, rel=1e-9)


def test_sensitivities_are_the_adjoint_gradients_of_the_objective_and_every_row(model, count_calls):
    """sqp's first-order model: forward differences solved as delta systems, all variables in one
    lockstep solve, agree with the adjoint gradients of the objective, of an elementwise goal's rows and
    of a smooth goal's residual (at the model's tolerance: forward differences of step 1e-6)."""
    goals = [{"objects": ["Desk"], "quantity": "illuminance", "stat": "min", "op": ">=", "value": 300.0},
             {"objects": ["Floor"], "quantity": "brightness", "stat": "avg", "op": "=", "value": 1.0}]
    problem = problem_of(model, FREE, [{"term": "clear", "sense": "max"}, {"term": "power"}], goals)
    v = problem.variables
    x = interior_point(problem, seed=9)
    ev = problem.evaluate(x)
    calls = count_calls(model.transport, "solve")
    gradient, jacobian, dr = problem.sensitivities(ev)
    assert len(calls) == 1 and dr.shape == (model.n_active, 3 * v.size)
    scale = v.unit_scale(v.to_unit(x))
    assert_gradient(gradient, problem.gradient(ev) * scale, rtol=2e-3)
    rows = problem.constraint_rows(ev)
    n_desk = problem.goals[0].count
    assert len(rows) == n_desk + 2 and jacobian.shape == (len(rows), v.size)
    np.testing.assert_allclose(rows[:n_desk], problem.goals[0].element_constraints(ev.measures))
    for i in (0, int(np.argmax(rows[:n_desk])), n_desk - 1):
        one = np.zeros(n_desk)
        one[i] = 1.0
        assert_gradient(jacobian[i], problem.gradient(ev, 0.0, None, element_coefs={0: one}) * scale, rtol=2e-3)
    h = problem.gradient(ev, 0.0, np.array([0.0, 1.0 / problem.goals[1].scale])) * scale
    assert_gradient(jacobian[n_desk], h, rtol=2e-3)  # the equality goal: h, and −h
    np.testing.assert_array_equal(jacobian[n_desk + 1], -jacobian[n_desk])
    # warm-started from the last ΔR (the next iterate's call), the same model within the solve's tolerance
    again, jac_again, _ = problem.sensitivities(ev, 1e-3, dr)
    assert_gradient(again, gradient, rtol=2e-3)


def test_power_only_work_plane_gradient_through_influence_factors(model):
    goal = {**TARGETS["work_plane"], "quantity": "illuminance", "stat": "min", "op": ">=", "value": 100.0}
    free = [{"object": n, "variable": "power"} for n in ("Lamp", "Spot", "Area", "Panel")]
    problem = problem_of(model, free, [], [goal])
    assert problem.influence is not None
    x = interior_point(problem, seed=8)
    g = problem.gradient(problem.evaluate(x), 0.0, np.array([1.0]))
    assert_gradient(g, central_differences(problem, x, lambda e: e.goal_smooth[0]))


def test_combined_gradient_is_one_adjoint(model, count_calls):
    goals = [
        {"objects": ["Desk"], "quantity": "illuminance", "stat": "min", "op": ">=", "value": 300},
        {"objects": ["Floor"], "quantity": "brightness", "stat": "avg", "op": "=", "value": 1.0},
    ]
    problem = problem_of(model, FREE, [{"term": "pleasant", "sense": "max"}, {"term": "power"}], goals)
    x = interior_point(problem, seed=11)
    ev = problem.evaluate(x)
    coefs = np.array([0.7, -2.0])
    calls = count_calls(model.transport, "solve_adjoint")
    g = problem.gradient(ev, 1.3, coefs)
    assert len(calls) == 1
    fd = central_differences(problem, x, lambda e: problem.scalar(e, 1.3, coefs))
    assert_gradient(g, fd)


def test_paper_finite_difference_gradient_agrees(model):
    goal = {"objects": ["Desk"], "quantity": "illuminance", "stat": "avg", "op": ">=", "value": 300}
    problem = problem_of(model, FREE, [{"term": "clear", "sense": "max"}], [goal])
    x = interior_point(problem, seed=2)
    ev = problem.evaluate(x)
    adjoint = problem.gradient(ev, 1.0, np.array([0.5]))
    fd = problem.gradient(ev, 1.0, np.array([0.5]), mode="finite_difference")
    assert_gradient(fd, adjoint, rtol=2e-3)  # forward differences, step 1e-6 of the range


def test_designs_closer_than_the_solver_resolves_share_one_evaluation(model):
    """A line search shrunk to steps of 1e-13 gets the neighbour's evaluation, not a re-solve whose answer
    differs by the solver's tolerance; a step the FD gradient would take (1e-6) is solved."""
    from radioptimization_addon.engine.optimize.evaluation import NEAR_DUPLICATE

    problem = problem_of(model, FREE, [{"term": "pleasant", "sense": "max"}, {"term": "power"}])
    v = problem.variables
    x = interior_point(problem, seed=5)
    ev = problem.evaluate(x)
    count = problem.evaluations
    z = v.to_unit(x)
    assert problem.evaluate(v.from_unit(z + 0.1 * NEAR_DUPLICATE)) is ev
    assert problem.evaluations == count
    other = problem.evaluate(v.from_unit(z + 1e-6))
    assert other is not ev and problem.evaluations == count + 1
    assert other.objective != ev.objective


def test_a_repeated_gradient_request_is_not_solved_again(model, count_calls):
    """A line search landing on a cached evaluation asks for the same gradient again: it is reused, and
    any change of the coefficients solves anew."""
    problem = problem_of(model, FREE, [{"term": "pleasant", "sense": "max"}, {"term": "power"}])
    ev = problem.evaluate(interior_point(problem, seed=6))
    calls = count_calls(model.transport, "solve_adjoint")
    g = problem.gradient(ev, 1.0)
    again = problem.gradient(ev, 1.0)
    assert len(calls) == 1
    np.testing.assert_array_equal(again, g)
    again[0] += 1.0  # the caller's copy
    np.testing.assert_array_equal(problem.gradient(ev, 1.0), g)
    np.testing.assert_allclose(problem.gradient(ev, 2.0), 2.0 * g, rtol=1e-5)
    assert len(calls) == 2


# ---- influence factors ----


def test_influence_factors_reproduce_solves(model, rng):
    inf = InfluenceFactors(model)
    assert inf.solves == len(model.sources)
    s = model.strengths() * rng.uniform(0.0, 3.0, len(model.sources))
    direct = model.solve(s)
    np.testing.assert_allclose(inf.radiosity(s), direct.radiosity, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(inf.irradiance(s), direct.irradiance, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(
        inf.element_radiosity(s), model.element_values(direct.radiosity), rtol=1e-9, atol=1e-12
    )


def test_influence_factors_with_lumped_fixed_sources(model, rng):
    inf = InfluenceFactors(model, sources=[0, 4])
    assert inf.solves == 3
    s = model.strengths()
    s[[0, 4]] *= rng.uniform(0.0, 3.0, 2)
    np.testing.assert_allclose(inf.radiosity(s), model.solve(s).radiosity, rtol=1e-9, atol=1e-12)


def test_power_only_gradient_through_influence_factors(model):
    free = [{"object": name, "variable": "power"} for name in ("Lamp", "Spot", "Cone", "Area", "Panel")]
    goal = {"objects": ["Desk"], "quantity": "illuminance", "stat": "min", "op": ">=", "value": 400}
    terms = [{"term": "pleasant", "sense": "max"}, {"term": "power"}]
    fast = problem_of(model, free, terms, [goal])
    assert fast.influence is not None
    slow = problem_of(model, free, terms, [goal], use_influence=False)
    x = interior_point(fast)
    for p in (fast, slow):
        ev = p.evaluate(x)
        g = p.gradient(ev, 1.0, np.array([2.0]))
        assert_gradient(g, central_differences(p, x, lambda e, p=p: p.scalar(e, 1.0, np.array([2.0]))))
    assert fast.evaluate(x).objective == pytest.approx(slow.evaluate(x).objective, rel=1e-9)
    # the power-only evaluation's side-level solution (combined only when read) is the solve's
    for name in ("radiosity", "irradiance", "reflected", "direct"):
        np.testing.assert_allclose(getattr(fast.evaluate(x).solution, name), getattr(slow.evaluate(x).solution, name),
                                   rtol=1e-9, atol=1e-12)


# ---- the variable mapping ----


def test_reflectance_keeps_hue_and_luminance(model):
    v = variables_of(model, [{"object": "North Wall", "variable": "reflectance"}])
    el = model.elements
    mask = el.object_mask(["North Wall"])
    base = el.reflectance[mask][0]
    assert v.initial[0] == pytest.approx(float(luminance(base)))
    assert v.upper[0] == pytest.approx(0.98 * float(luminance(base)) / base.max())
    state = v.state(np.array([0.3]))
    new = state.reflectance[mask]
    np.testing.assert_allclose(
        new / new.sum(axis=1, keepdims=True), np.broadcast_to(base / base.sum(), new.shape), rtol=1e-12
    )
    assert float(el.area[mask] @ luminance(new) / el.area[mask].sum()) == pytest.approx(0.3)
    top = v.state(v.upper).reflectance[mask]
    assert top.max() == pytest.approx(0.98)
    np.testing.assert_array_equal(state.reflectance[~mask], el.reflectance[~mask])


def test_a_state_that_holds_a_spots_axis_and_beam_reuses_its_unit_and_the_unit_is_the_spots(model):
    """VariableSet.state keeps each spot's last coloured units (per axis and exponent): the forward-
    difference states of the other variables reuse the spot's, and each is the spot's c^n irradiance in
    its colour, as computed fresh (a fresh VariableSet), bit for bit, and read-only."""
    v = variables_of(model, FREE)
    k = v.source_index["Spot"]
    x = interior_point(problem_of(model, FREE))
    base = v.state(x).units[k]
    names = [f"{obj}:{label}" for obj, label in v.names]
    lamp, turn = names.index("Lamp:power"), names.index("Spot:direction.u")
    other = x.copy()
    other[lamp] *= 1.1
    turned = x.copy()
    turned[turn] += 0.05
    assert v.state(other).units[k] is base  # the spot held: its unit reused
    moved = v.state(turned).units[k]
    assert moved is not base and not np.array_equal(moved, base)
    assert v.state(x).units[k] is base  # still kept after a step of its own
    fresh = variables_of(model, FREE)
    np.testing.assert_array_equal(fresh.state(turned).units[k], moved)
    np.testing.assert_array_equal(fresh.state(x).units[k], base)
    assert not base.flags.writeable


def test_direction_stays_within_the_angle(model):
    v = variables_of(model, [{"object": "Spot", "variable": "direction", "max": 50}])
    k = v.source_index["Spot"]
    v0 = model.sources[k].direction
    for u, w in [(1, 0), (-1, 0), (0, 1), (1, 1), (-1, 1), (0.3, -1)]:
        d = v.state(np.array([u, w], float)).spot_direction[k]
        assert np.linalg.norm(d) == pytest.approx(1.0)
        angle = np.degrees(np.arccos(np.clip(d @ v0, -1, 1)))
        assert angle <= 50.0 + 1e-9
        if max(abs(u), abs(w)) == 1 and min(abs(u), abs(w)) in (0, 1):
            assert angle == pytest.approx(50.0)
    np.testing.assert_allclose(v.state(np.zeros(2)).spot_direction[k], v0)


def test_blender_spot_converts_to_cosn_with_its_cone_flux(model):
    v = variables_of(model, [{"object": "Cone", "variable": "exponent"}])
    k = v.source_index["Cone"]
    src = model.sources[k]
    assert v.converted == [k]
    flux = src.strength * light_units.blender_spot_flux(1.0, src.extra["spot_size"], src.extra["spot_blend"])
    state = v.state(v.initial)
    assert state.strengths[k] == pytest.approx(flux)
    assert state.spot_exponent[k] == pytest.approx(src.exponent)
    assert state.emitted_flux[k] == pytest.approx(flux * float(luminance(src.color)))
    # cos^n emits its flux: the unit irradiance integrates like the Blender cone's, roughly
    light = v.light_settings(v.initial)[0]
    assert light.kind == "spot" and light.converted
    assert light.blender_power_W == pytest.approx(2 * (src.exponent + 1) * flux)


def test_default_bounds(model):
    v = variables_of(
        model,
        [
            {"object": "Lamp", "variable": "power"},
            {"object": "Spot", "variable": "exponent"},
            {"object": "Spot", "variable": "direction"},
        ],
    )
    lamp = model.sources[v.source_index["Lamp"]].strength
    assert (v.lower[0], v.upper[0]) == (0.0, pytest.approx(10 * lamp))
    assert (v.lower[1], v.upper[1]) == (1.0, 200.0)
    assert v.variables[2].upper == 80.0
    z = v.to_unit(v.initial)
    np.testing.assert_allclose(v.from_unit(z), v.initial)


@pytest.mark.parametrize(
    "spec,message",
    [
        ({"object": "Nope", "variable": "power"}, "no object named 'Nope'"),
        ({"object": "Lamp", "variable": "reflectance"}, "'Lamp' is a light"),
        ({"object": "Desk", "variable": "power"}, "'Desk' is a mesh without emission"),
        ({"object": "Lamp", "variable": "direction"}, "fits spot lights only"),
        ({"object": "Lamp", "variable": "power", "min": 5, "max": 2}, "min (5.0) must be less than max"),
        ({"object": "Lamp", "variable": "power", "min": -1}, "cannot be negative"),
        ({"object": "Desk", "variable": "reflectance", "min": 0.99}, "0.98 per channel"),
        ({"object": "Spot", "variable": "exponent", "min": 0.5}, "at least 1"),
        ({"object": "Spot", "variable": "direction", "max": 95}, "largest angle"),
        ({"object": "Lamp", "variable": "colour"}, "not one of"),
        ({"object": "Lamp", "variable": "power", "max": "high"}, "expected a finite number"),
    ],
)
def test_variable_errors_name_the_object_and_field(model, spec, message):
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        variables_of(model, [spec])


def test_goal_and_term_errors(model):
    with pytest.raises(InputError, match="no mesh object named 'Sofa'"):
        problem_of(
            model,
            FREE[:1],
            [],
            [{"objects": ["Sofa"], "quantity": "illuminance", "stat": "min", "op": ">=", "value": 1}],
        )
    with pytest.raises(InputError, match=r"constraints\[0\].quantity"):
        problem_of(
            model,
            FREE[:1],
            [],
            [{"objects": ["Desk"], "quantity": "lux", "stat": "min", "op": ">=", "value": 1}],
        )
    with pytest.raises(InputError, match=r"goals\[0\].term"):
        problem_of(model, FREE[:1], [{"term": "beauty"}])
    with pytest.raises(InputError, match="listed twice"):
        variables_of(model, [FREE[0], FREE[0]])
