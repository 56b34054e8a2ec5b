"""The found design's own model (optimize/recast.py): its brightest sides' form factors cast again and
the others' to them by reciprocity, and the design polished there."""

import numpy as np
import pytest
import scipy.sparse as sp

from radioptimization_addon.engine import shapes
from radioptimization_addon.engine.errors import InputError
from radioptimization_addon.engine.form_factors import with_rows_replaced
from radioptimization_addon.engine.optimize.recast import DECIDING_BAND, RECAST_STAGE, deciding_sides, hot_sides
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings
from radioptimization_addon.engine.scene import PointLight, Scene
from radioptimization_addon.engine.spec import parse_sections
from radioptimization_addon.engine.study import StudyDriver


def test_replaced_rows_and_their_columns_by_reciprocity():
    rng = np.random.default_rng(4)
    S = 9
    F = sp.random(S, S, density=0.5, random_state=5, format="csr") * 0.1
    area = rng.uniform(0.5, 2.0, S)
    rows = np.array([2, 6])
    R = sp.random(2, S, density=0.7, random_state=6, format="csr") * 0.1
    out = with_rows_replaced(F.tocsr(), rows, R.tocsr(), area).toarray()
    f, r = F.toarray(), R.toarray()
    others = np.setdiff1d(np.arange(S), rows)
    np.testing.assert_allclose(out[rows], r)  # the replaced rows are R's, among themselves too
    for k, i in enumerate(rows):  # their columns in the other rows: F_ji = F_ij A_i / A_j
        np.testing.assert_allclose(out[others, i], r[k, others] * area[i] / area[others])
    keep = np.ix_(others, others)
    np.testing.assert_allclose(out[keep], f[keep])  # the rest as it was


def test_a_row_the_exchange_takes_above_one_is_scaled_back():
    F = sp.csr_matrix(np.array([[0.0, 0.5, 0.0], [0.5, 0.0, 0.5], [0.0, 0.9, 0.0]]))
    area = np.array([1.0, 10.0, 1.0])  # side 2 is small beside side 1
    R = sp.csr_matrix(np.array([[0.2, 0.0, 0.2]]))  # side 1 recast: F_12 = 0.2 -> F_21 = 0.2 · 10 = 2
    out = with_rows_replaced(F, np.array([1]), R, area).toarray()
    assert out[2].sum() == pytest.approx(1.0)
    assert out[0].sum() == pytest.approx(1.0)  # 0.2 · 10 = 2 -> scaled to 1 as well
    np.testing.assert_allclose(out[1], [0.2, 0.0, 0.2])


def lamp_room(rays):
    """A closed room with a lamp 10 cm under the ceiling: a hot pool of light above it."""
    room = shapes.box("Room", [0, 0, 0], [3, 3, 2.5], reflectance=0.7, inward=True)
    scene = Scene(meshes=[room], point_lights=[PointLight("Lamp", (1.5, 1.5, 2.4), 100.0)])
    return RadiosityModel(scene, Settings(max_element_size=0.25, rays_per_side=rays, seed=2))


def test_recasting_the_hot_sides_brings_the_irradiance_near_a_model_cast_with_many_rays():
    coarse, fine = lamp_room(8), lamp_room(1024)
    assert np.array_equal(coarse.active, fine.active)
    reflected = coarse.solve().radiosity - coarse.emission()
    y = reflected[:, 1]
    score = y * y * coarse.elements.area[coarse.side_element]
    hot = np.argsort(-score)[:40]  # ~3% of the sides
    recast = coarse.with_sides_recast(hot, 4096)
    assert np.array_equal(recast.recast_sides, np.sort(hot)) and recast.n_active == coarse.n_active
    assert coarse.recast_sides.size == 0

    def indirect(model):
        sol = model.solve()
        return (sol.irradiance - sol.direct)[:, 1]

    truth = indirect(fine)
    err = {name: float(np.sqrt(np.mean((indirect(m) - truth) ** 2)) / truth.mean())
           for name, m in (("coarse", coarse), ("recast", recast))}
    assert err["recast"] < 0.75 * err["coarse"], err
    # the closed room still reflects what it receives: Φ_B = ρ (Φ_direct + Φ_indirect)
    sol = recast.solve()
    area = recast.elements.area[recast.side_element]
    assert float(sol.radiosity[:, 1] @ area) == pytest.approx(0.7 * float(sol.irradiance[:, 1] @ area), rel=1e-4)
    assert recast.form_factor_rowsum.max() <= 1.0 + 1e-6


FREE = [{"object": "Lamp", "variable": "power", "min": 0.0, "max": 400.0}]
GOAL = [{"objects": ["Desk"], "quantity": "illuminance", "stat": "avg", "op": ">=", "value": 200.0}]
TERMS = [{"term": "power", "sense": "min"}]


def desk_room():
    meshes = shapes.room_walls((3.0, 3.0, 2.5), 0.6)
    meshes.append(shapes.rectangle("Desk", (1.5, 1.5, 0.75), (0.5, 0, 0), (0, 0.4, 0), 0.6))
    return Scene(meshes=meshes, point_lights=[PointLight("Lamp", (1.5, 1.5, 2.3), 50.0)])


@pytest.mark.parametrize("sides", [0, 60])
def test_the_study_reports_the_design_polished_on_its_recast_model(sides):
    design = parse_sections(FREE, TERMS, GOAL, optimizer={"recast_sides": sides, "workers": 1},
                            settings={"max_element_size": 0.5, "rays_per_side": 32})
    driver = StudyDriver(design, scene=desk_room())
    built = driver.build_model()
    seen = []
    result = driver.optimize(lambda info: seen.append((info.iteration, info.stage, info.search_done)))
    study = driver.study(result)
    assert result.feasible
    if not sides:
        assert driver.model is built and "recast" not in result.best_method
        return
    model = driver.model
    assert model is not built and study.model is model and len(model.recast_sides) == sides
    assert model.n_active == built.n_active and "recast and polished" in result.best_method
    assert result.start_methods[-1] == "polish" and result.starts >= 2
    # the polish's iterations come last, as the search's last stage, counted on from the search's
    last = [s for s in seen if s[1] == RECAST_STAGE]
    assert last and seen[-len(last):] == last and all(s[2] == 1.0 for s in last)
    counts = [s[0] for s in seen]
    assert counts == sorted(counts) and len(set(counts)) == len(counts)
    # least power for an average: the goal is met with equality on the model the study reports
    lux = np.array([g.achieved for g in result.goals])
    assert lux[0] == pytest.approx(200.0, rel=2e-3)
    # the baseline is solved on the same model: the lamp's 50 W light its desk as that model says
    from radioptimization_addon.engine.study import illuminance_lx
    desk = model.elements.object_mask(["Desk"])
    base = illuminance_lx(model.element_values(driver.baseline_solution.irradiance))[desk]
    a = model.elements.area[desk]
    assert float(base @ a / a.sum()) * result.x[0] / 50.0 == pytest.approx(200.0, rel=2e-3)


def test_hot_sides_are_the_brightest_by_luminance_squared_times_area():
    design = parse_sections(FREE, TERMS, GOAL, settings={"max_element_size": 0.5, "rays_per_side": 32})
    driver = StudyDriver(design, scene=desk_room())
    problem = driver.set_up()
    sides = hot_sides(problem.model, problem.evaluate(problem.variables.initial).solution, 25)
    model = problem.model
    y = problem.evaluate(problem.variables.initial).solution.radiosity[:, 1]
    score = y * y * model.elements.area[model.side_element]
    assert len(sides) == 25 and score[sides].min() >= np.sort(score)[-25]
    # the lamp lights the ceiling above it most: it is among them
    ceiling = np.nonzero(model.elements.object_mask(["Ceiling"])[model.side_element])[0]
    assert np.intersect1d(sides, ceiling).size > 0


MIN_GOAL = [{"objects": ["Desk"], "quantity": "illuminance", "stat": "min", "op": ">=", "value": 200.0}]


def test_the_sides_deciding_a_min_goal_are_its_least_lit_and_recast_count_their_light_as_many_rays_do():
    """deciding_sides: the desk elements within DECIDING_BAND of its least lit one (an average goal and a
    cap have none); recast, their gathered light is the many-ray model's, not the few-ray count."""
    settings = {"max_element_size": 0.2, "rays_per_side": 8}
    problem = StudyDriver(parse_sections(FREE, TERMS, MIN_GOAL, settings=settings), scene=desk_room()).set_up()
    model, goal = problem.model, problem.goals[0]
    at_50 = problem.evaluate(np.array([50.0])).goal_exact[0]
    ev = problem.evaluate(np.array([50.0 * 200.0 / at_50]))  # the desk's least lit element at 200 lx
    lux = goal.element_values(ev.measures)
    assert lux.min() == pytest.approx(200.0, rel=1e-9)
    near = goal.elements[lux <= 200.0 * (1.0 + DECIDING_BAND)]
    sides = deciding_sides(problem, ev, 800)
    assert np.array_equal(sides, np.sort(model.primary[near]))
    assert 1 < len(sides) < goal.count
    least = model.primary[goal.elements[np.argmin(lux)]]
    assert np.array_equal(deciding_sides(problem, ev, 1), [least])  # at most count per goal, the nearest first
    for goal in (GOAL, [{**MIN_GOAL[0], "stat": "max", "op": "<=", "value": 1.02 * float(lux.max())}]):
        other = StudyDriver(parse_sections(FREE, TERMS, goal, settings=settings), scene=desk_room()).set_up()
        assert deciding_sides(other, other.evaluate(ev.x), 800).size == 0

    fine = RadiosityModel(desk_room(), Settings(max_element_size=0.2, rays_per_side=1024))
    recast = model.with_sides_recast(sides, 4096)
    elements = model.side_element[sides]

    def indirect(m):
        sol = m.solve()
        return (sol.irradiance - sol.direct)[sides, 1]

    assert np.array_equal(fine.side_element[sides], elements)
    truth = indirect(fine)
    err = {name: float(np.sqrt(np.mean((indirect(m) - truth) ** 2)) / truth.mean())
           for name, m in (("coarse", model), ("recast", recast))}
    assert err["recast"] < 0.4 * err["coarse"], err


def test_the_recast_polish_finishes_on_a_goal_the_search_left_inside_its_tolerance():
    """A design 0.7% under an average goal is met (within 1%); least power presses against the goal, so a
    polish keeps it there (its best point seen), and the finish, the recast stage's polish, ends on it."""
    from radioptimization_addon.engine.optimize import optimize
    from radioptimization_addon.engine.optimize.run import STRICT_VIOLATION

    design = parse_sections(FREE, TERMS, GOAL, optimizer={"workers": 1},
                            settings={"max_element_size": 0.5, "rays_per_side": 32})
    problem = StudyDriver(design, scene=desk_room()).set_up()
    at_50 = problem.evaluate(np.array([50.0])).goal_exact[0]
    under = np.array([50.0 * 0.993 * 200.0 / at_50])
    start = problem.evaluate(under)
    assert start.goals_met and start.goal_exact[0] == pytest.approx(0.993 * 200.0, rel=1e-6)
    z = problem.variables.to_unit(under)
    ends = {m: optimize(problem, options=design.optimizer, plan=[(m, z)]) for m in ("polish", "finish")}
    assert ends["polish"].goals[0].achieved < 0.995 * 200.0
    finished = ends["finish"].goals[0].achieved
    assert 200.0 * (1 - STRICT_VIOLATION) <= finished <= 200.0 * 1.001
    assert ends["finish"].x[0] == pytest.approx(50.0 * finished / at_50, rel=1e-6)


@pytest.mark.parametrize("value", [-1, 1.5, "many"])
def test_the_spec_checks_recast_sides(value):
    with pytest.raises(InputError, match="optimizer.recast_sides"):
        parse_sections(FREE, TERMS, GOAL, optimizer={"recast_sides": value})


def test_a_recast_that_would_not_fit_in_memory_keeps_the_searchs_result_and_says_so(monkeypatch):
    from radioptimization_addon.engine.optimize import recast

    monkeypatch.setattr(recast, "available_memory_gb", lambda: 1e-4)
    design = parse_sections(FREE, TERMS, GOAL, optimizer={"workers": 1},
                            settings={"max_element_size": 0.5, "rays_per_side": 32})
    driver = StudyDriver(design, scene=desk_room())
    built = driver.build_model()
    result = driver.optimize()
    assert driver.model is built and result.feasible and "recast" not in result.best_method
    assert any("optimizer.recast_sides" in w and "GB" in w for w in result.warnings)
    assert any("optimizer.recast_sides" in w for w in driver.study(result).warnings)


def test_the_runner_up_is_the_searchs_best_feasible_start_in_another_basin_near_the_best():
    """runner_up: by objective, the first finished start more than DISTINCT from the result's design whose
    design meets every goal, if its objective is within RUNNER_UP_WITHIN of the result's."""
    from types import SimpleNamespace

    from radioptimization_addon.engine.optimize.recast import RUNNER_UP_WITHIN, runner_up

    design = parse_sections(FREE, TERMS, GOAL, settings={"max_element_size": 0.5, "rays_per_side": 32})
    problem = StudyDriver(design, scene=desk_room()).set_up()
    assert problem.evaluate(np.array([300.0])).goals_met and not problem.evaluate(np.array([1.0])).goals_met

    def result(objectives):
        designs = [np.array([w]) for w in (105.0, 1.0, 300.0, 400.0)]  # the same basin, unmet, two others
        return SimpleNamespace(x=np.array([100.0]), objective=100.0, start_objectives=objectives,
                               start_designs=designs)

    assert runner_up(problem, result([100.5, 50.0, 102.0, 103.0])) == 2
    assert runner_up(problem, result([100.5, 50.0, 104.0, 103.0])) == 3
    beyond = 100.0 * (1.0 + RUNNER_UP_WITHIN) + 1.0
    assert runner_up(problem, result([100.5, 50.0, beyond, beyond + 1.0])) is None


def test_the_runner_up_is_recast_and_polished_too_and_the_better_kept(monkeypatch):
    """With a runner-up (a start other than the search's winner, by hand), both designs are polished on
    their own recast models; the result is the better of the two and names the start it came from (the
    runner-up's polish made to score 1 better by hand, then 1 worse)."""
    from dataclasses import replace

    from radioptimization_addon.engine.optimize import recast

    design = parse_sections(FREE, TERMS, GOAL, optimizer={"workers": 1},
                            settings={"max_element_size": 0.5, "rays_per_side": 32})
    searched = recast.optimize(StudyDriver(design, scene=desk_room()).set_up(), options=design.optimizer)
    other = 1 if searched.best_start != 1 else 0
    monkeypatch.setattr(recast, "runner_up", lambda problem, result: other)
    one = recast._recast_one
    for better in (True, False):
        calls = []

        def recast_one(*args, better=better, calls=calls):
            out = one(*args)
            calls.append(out[1].objective)
            if len(calls) == 2:  # the runner-up's polish, made to win or to lose
                out = (out[0], replace(out[1], objective=out[1].objective + (-1.0 if better else 1.0)), out[2])
            return out

        monkeypatch.setattr(recast, "_recast_one", recast_one)
        driver = StudyDriver(design, scene=desk_room())
        result = driver.optimize()
        assert len(calls) == 2 and result.starts == searched.starts + 2
        assert result.start_methods[-2:] == ["polish", "polish"] and result.feasible
        assert result.best_start == (other if better else searched.best_start)
        assert ("(runner-up)" in result.best_method) == better
        assert (f"the runner-up, start {other}, recast and polished too, did better" in result.reason) == better
        assert result.objective == pytest.approx(calls[1] - 1.0 if better else calls[0], rel=1e-12)
        assert len(driver.model.recast_sides) > 0
