"""The artist's units: beam angle ⇄ cos^n exponent, lumens of every light, the report's units and
luminaire schedule (design.md §3 ``variables[].unit``, ``lights[]``), uniformity of illuminance goals."""

import math

import numpy as np
import pytest

from radioptimization_addon.engine import light_units, report, shapes
from radioptimization_addon.engine.optimize import build_problem, optimize
from radioptimization_addon.engine.optimize.multistart import SEARCH_CYCLES
from radioptimization_addon.engine.optimize.recast import RECAST_STAGE
from radioptimization_addon.engine.photometry import luminance
from radioptimization_addon.engine.progress import NOT_DONE
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings
from radioptimization_addon.engine.scene import PointLight, Scene, SpotLight
from radioptimization_addon.engine.spec import parse_spec
from radioptimization_addon.engine.study import illuminance_uniformity, luminaire_schedule, run_study


@pytest.mark.parametrize("n", [1.0, 2.0, 7.3, 50.0, 400.0])
def test_beam_angle_is_the_full_angle_at_half_peak(n):
    beam = light_units.beam_angle_deg(n)
    half = math.radians(beam / 2)
    assert math.cos(half) ** n == pytest.approx(0.5, rel=1e-12)  # intensity halves at the beam's edge
    assert beam == pytest.approx(2 * math.degrees(math.acos(2 ** (-1 / n))), rel=1e-12)
    assert light_units.exponent_for_beam_angle(beam) == pytest.approx(n, rel=1e-10)


def test_beam_angle_known_values():
    assert light_units.beam_angle_deg(1.0) == pytest.approx(120.0, abs=1e-9)  # cos θ = ½ at 60°
    assert light_units.exponent_for_beam_angle(90.0) == pytest.approx(2.0, rel=1e-12)  # cos²45° = ½
    # narrower beams have larger exponents, monotonically
    beams = light_units.beam_angle_deg(np.array([1.0, 2.0, 10.0, 100.0]))
    assert np.all(np.diff(beams) < 0)


def test_blender_cone_beam_angle():
    size = math.radians(60)
    assert light_units.blender_cone_beam_angle_deg(size, 0.0) == pytest.approx(60.0)  # hard edge
    # blend 1: smoothstep((cos t − cos30°)/(1 − cos30°)) = ½ where cos t is halfway between cos30° and 1
    cos_t = (math.cos(math.radians(30)) + 1) / 2
    assert light_units.blender_cone_beam_angle_deg(size, 1.0) == pytest.approx(2 * math.degrees(math.acos(cos_t)))


@pytest.fixture(scope="module")
def room():
    meshes = shapes.room_walls((3.0, 3.0, 2.5), 0.5)
    meshes.append(shapes.rectangle("Desk", (1.5, 1.5, 0.75), (0.5, 0, 0), (0, 0.4, 0), (0.8, 0.4, 0.2)))
    scene = Scene(
        meshes=meshes,
        point_lights=[PointLight("White", (1.5, 1.5, 2.3), 100.0),
                      PointLight("Warm", (0.7, 2.2, 2.3), 40.0, color=(1.0, 0.8, 0.5))],
        spot_lights=[SpotLight("Spot", (0.4, 0.4, 2.4), (0.2, 0.2, -1.0), flux=20.0, exponent=8.0),
                     SpotLight("Cone", (2.5, 0.5, 2.4), (0, 0, -1.0), model="blender", power=30.0,
                               spot_size=math.radians(50), spot_blend=0.3)])
    return RadiosityModel(scene, Settings(max_element_size=0.75, rays_per_side=16))


def test_luminaire_schedule_of_the_scene(room):
    rows = {lum.object: lum for lum in luminaire_schedule(room)}
    assert rows["White"].type == "point" and rows["White"].blender_power_W == 100.0
    assert rows["White"].flux_lm == pytest.approx(683.0 * 100.0)  # white: Y = 1, flux = power
    assert rows["Warm"].flux_lm == pytest.approx(683.0 * 40.0 * float(luminance([1.0, 0.8, 0.5])))
    spot = rows["Spot"]  # cos^n: Blender power of equal on-axis intensity, 2(n+1)Φ
    assert spot.blender_power_W == pytest.approx(2 * 9 * 20.0) and spot.flux_lm == pytest.approx(683.0 * 20.0)
    assert spot.beam_angle_deg == pytest.approx(2 * math.degrees(math.acos(2 ** (-1 / 8))))
    cone = rows["Cone"]  # Blender cone: its flux is the integral over the cone, below its power
    assert cone.blender_power_W == 30.0
    assert cone.flux_lm == pytest.approx(683.0 * light_units.blender_spot_flux(30.0, math.radians(50), 0.3))
    assert cone.beam_angle_deg == pytest.approx(light_units.blender_cone_beam_angle_deg(math.radians(50), 0.3))
    assert cone.beam_angle_deg < 50.0


def test_report_rows_carry_units_and_the_design_state(room):
    design = parse_spec({"version": 1, "free": [
        {"object": "White", "variable": "power", "min": 0, "max": 300},
        {"object": "Spot", "variable": "power", "min": 1, "max": 50},
        {"object": "Spot", "variable": "direction", "max": 40},
        {"object": "Spot", "variable": "exponent", "min": 2, "max": 60},
        {"object": "North Wall", "variable": "reflectance", "min": 0.1, "max": 0.8}],
        "goals": [{"term": "power"}],
        "constraints": [{"objects": ["Desk"], "quantity": "illuminance", "stat": "min", "op": ">=", "value": 80}],
        "optimizer": {"max_iterations": 40}})
    result = optimize(build_problem(room, design), options=design.optimizer)
    rows = {(r["object"], r["variable"]): r for r in report.variable_rows(result.variables)}
    white = rows["White", "power"]
    assert white["unit"] == "W" and white["after_lm"] == pytest.approx(683.0 * white["after"])
    spot_power = rows["Spot", "power"]  # a cos^n spot's power is its flux, stated in lm
    assert spot_power["unit"] == "lm"
    assert spot_power["after"] == pytest.approx(683.0 * spot_power["flux_W_after"])
    assert (spot_power["min"], spot_power["max"]) == pytest.approx((683.0, 683.0 * 50))
    direction = rows["Spot", "direction"]
    assert direction["unit"] == "deg" and direction["before"] == 0.0
    turned = math.degrees(math.acos(np.clip(np.dot(direction["before_vector"], direction["after_vector"]), -1, 1)))
    assert direction["after"] == pytest.approx(turned, abs=1e-5) and 0 <= direction["after"] <= 40 + 1e-9
    exponent = rows["Spot", "exponent"]
    assert exponent["beam_angle_after_deg"] == pytest.approx(light_units.beam_angle_deg(exponent["after"]))
    assert exponent["beam_angle_min_deg"] == pytest.approx(light_units.beam_angle_deg(60))  # max n: narrowest
    assert rows["North Wall", "reflectance"]["unit"] == ""
    # the schedule of the result state: the design's exponent and flux
    lights = {lum.object: lum for lum in luminaire_schedule(room, result.state)}
    n, flux = exponent["after"], spot_power["flux_W_after"]
    assert lights["Spot"].exponent == pytest.approx(n)
    assert lights["Spot"].blender_power_W == pytest.approx(2 * (n + 1) * flux)
    assert lights["White"].blender_power_W == pytest.approx(white["after"])


def test_uniformity_of_an_illuminance_goal(room):
    design = parse_spec({"version": 1, "constraints": [
        {"objects": ["Floor"], "quantity": "illuminance", "stat": "min", "op": ">=", "value": 10},
        {"objects": ["Floor"], "quantity": "luminance", "stat": "avg", "op": ">=", "value": 1}]})
    study = run_study(room.scene, design.with_settings(max_element_size=0.75, rays_per_side=16), solve_only=True)
    stats = study.model.object_stats(study.final_solution)["Floor"]
    u0 = study.uniformity(design.goals[0])
    assert u0 == pytest.approx(stats.illuminance_min_lx / stats.illuminance_avg_lx, rel=1e-9)
    assert 0 < u0 < 1
    assert study.uniformity(design.goals[1]) is None
    rows = report.goal_rows(study.final.goals, study.uniformity)
    assert rows[0]["uniformity"] == pytest.approx(u0) and "uniformity" not in rows[1]
    assert illuminance_uniformity(study.model, study.final_solution, ["Nothing"]) is None


# ---- progress by measured work ----


def test_progress_estimates_the_iterations_left_from_a_geometric_convergence():
    from radioptimization_addon.engine.progress import CONVERGED, StudyProgress

    ticks = iter(range(1000))
    p = StudyProgress(max_iterations=200, clock=lambda: float(next(ticks)))
    p.form_factors(0.5)
    assert p.state.fraction == pytest.approx(0.1)  # half the form factors: half their 20% share
    for k in range(1, 11):
        state = p.iteration(k, 1000.0 + 0.5**k)
    # the relative change m halves each iteration (m_10 ≈ 0.5^10 / 1000): CONVERGED after log2(m_10/CONVERGED) more
    expected = math.log(CONVERGED / (0.5**10 / 1000.0)) / math.log(0.5)
    assert p.remaining_iterations(10) == pytest.approx(expected, rel=0.02)
    assert state.seconds_left == pytest.approx((p.total_estimate - 10) * 1.0, rel=1e-9)  # 1 s per iteration
    assert 0.2 < state.fraction < 0.99
    assert p.finish().fraction == 1.0


def test_progress_is_monotone_and_gradual_on_a_real_run(room):
    from radioptimization_addon.engine.progress import StudyProgress

    design = parse_spec({"version": 1, "settings": {"max_element_size": 0.5, "rays_per_side": 16}, "free": [
        {"object": "White", "variable": "power"}, {"object": "Warm", "variable": "power"},
        {"object": "Spot", "variable": "power"}, {"object": "Spot", "variable": "direction", "max": 40},
        {"object": "Spot", "variable": "exponent"}, {"object": "North Wall", "variable": "reflectance"}],
        "goals": [{"term": "power"}, {"term": "clear", "sense": "max"}],
        "constraints": [{"objects": ["Desk"], "quantity": "illuminance", "stat": "min", "op": ">=", "value": 300}],
        # one process, as in the panel: the callback sees every start (with a worker process, which stages'
        # iterations the calling process reports depends on which starts the worker took first)
        "optimizer": {"workers": 1}})
    p = StudyProgress(design.optimizer.max_iterations)
    fractions, stages, done, left = [], [], [], []

    def on_iteration(i):
        state = p.iteration(i.iteration, i.objective, i.worst_violation, i.stage, i.search_done)
        fractions.append(state.fraction)
        stages.append(i.stage)
        done.append(i.search_done)
        left.append(state.seconds_left)

    study = run_study(room.scene, design, progress=lambda stage, f: fractions.append(p.form_factors(f).fraction),
                      on_iteration=on_iteration)
    fractions.append(p.finish().fraction)
    # the default search (method auto) names its stages, in order, and the share of its plan done rises;
    # the bar follows that share after the form factors' (no time estimate: its stages differ in cost)
    assert stages[0] == "first starts" and any(s.startswith("hops, cycle 1, round 1") for s in stages)

    def planned(label):  # (cycle, hops 0 / polish 1, round): the plan's order, the other lamps' stage last
        if label == "first starts":
            return (0, 0, 0)
        kind, cycle, *round_ = label.split(", ")
        if cycle.startswith("other lamps"):  # "other lamps", "other lamps (pass 2)": each pass's last slot
            number = (SEARCH_CYCLES + 1) * (int(cycle.split()[-1].rstrip(")")) if "pass" in cycle else 1)
        else:  # cycle c of pass (c - 1) // SEARCH_CYCLES, after that many passes' last slots
            number = int(cycle.split()[1]) + (int(cycle.split()[1]) - 1) // SEARCH_CYCLES
        return (number, 0 if kind == "hops" else 1, int(round_[0].split()[1]) if round_ else 0)

    # the search's stages, then the recast model's polish (its iterations at the plan's end: done 1)
    searched = next((k for k, label in enumerate(stages) if label == RECAST_STAGE), len(stages))
    assert all(label == RECAST_STAGE and d == 1.0 for label, d in zip(stages[searched:], done[searched:],
                                                                      strict=True))
    keys = [planned(label) for label in stages[:searched]]
    assert keys == sorted(keys) and len(set(keys)) >= 2
    assert all(0 <= d < 1 for d in done[:searched]) and np.all(np.diff(done) >= 0)
    assert all(seconds is None for seconds in left)
    assert fractions[-2] == pytest.approx(min(NOT_DONE, 0.2 + 0.8 * done[-1]))  # (1 only once finished)
    # the winner may be a hop whose powers were already optimal (0 iterations of its own); the run's starts
    # together iterate
    assert study.result.total_iterations >= 5
    assert np.all(np.diff(fractions) >= 0) and fractions[-1] == 1.0
    assert len(set(fractions)) >= 5  # it moves during the run, not only at the end
    # a search that ends before its plan's last stages (nothing left to gain) jumps to done, so the last
    # step stays large, but the bar has moved past the form factors' share (0.2) well before it (measured:
    # 0.36-0.58 before done with L-BFGS-B polishes, 0.298 with sqp's, which end the first cycle sooner)
    assert fractions[-2] > 0.25 and max(np.diff(fractions)) < 0.75
    assert p.state.seconds_left == 0.0


# ---- the spec's objects and images sections ----


def test_spec_objects_and_images_sections():
    from radioptimization_addon.engine.errors import InputError
    from radioptimization_addon.engine.spec import spec_dict

    data = {"version": 1, "objects": [{"object": "Desk", "surface_class": "horizontal"},
                                      {"object": "Shelf", "include": False}], "images": {"cycles_samples": 64}}
    problem = parse_spec(data)
    assert [(o.object, o.include, o.surface_class) for o in problem.objects] == [
        ("Desk", True, "horizontal"), ("Shelf", False, "auto")]
    assert problem.images.cycles_samples == 64
    again = parse_spec(spec_dict(problem))
    assert (again.objects, again.images) == (problem.objects, problem.images)
    base = parse_spec({"version": 1, "objects": [{"object": "Shelf", "surface_class": "wall"},
                                                 {"object": "Wall", "include": False}],
                       "images": {"cycles_samples": 8}})
    merged = parse_spec({"version": 1, "objects": [{"object": "Shelf", "include": False}]}).merged_over(base)
    assert {o.object: (o.include, o.surface_class) for o in merged.objects} == {
        "Shelf": (False, "auto"), "Wall": (False, "auto")}  # by object, the spec's entry replacing the .blend's
    assert merged.images.cycles_samples == 8
    for bad, needle in (
            ({"objects": [{"object": "Desk", "surface_class": "floor"}]},
             r"objects\[0\].surface_class: 'floor' is not one of auto, wall, horizontal, excluded"),
            ({"objects": [{"object": "Desk", "include": "no"}]}, r"objects\[0\].include: expected true or false"),
            ({"objects": [{"object": "Desk"}, {"object": "Desk"}]}, r"objects\[1\]: 'Desk' is listed twice"),
            ({"objects": [{"name": "Desk"}]}, r"objects\[0\].name: unknown key"),
            ({"images": {"cycles_samples": 0}}, r"images.cycles_samples: must lie in \[1, 65536\], got 0"),
            ({"images": {"samples": 4}}, r"images.samples: unknown key \(allowed: cycles_samples\)")):
        with pytest.raises(InputError, match=needle):
            parse_spec({"version": 1, **bad})
