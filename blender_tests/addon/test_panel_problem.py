"""The panel speaks the design problem's language (engine/problem.py): the same vocabularies, the same hard
limits, and a faithful mapping in both directions (blender/problem_properties.py)."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import addon_scenes as scenes  # noqa: E402
import bpy  # noqa: E402
import cycles_bake as cb  # noqa: E402

from radioptimization_addon.blender import preferences  # noqa: E402
from radioptimization_addon.blender.extract import extract_scene  # noqa: E402
from radioptimization_addon.blender.problem_properties import problem_from_scene, problem_to_scene  # noqa: E402
from radioptimization_addon.engine import problem as model  # noqa: E402
from radioptimization_addon.engine.errors import InputError  # noqa: E402
from radioptimization_addon.engine.problem import check_scene  # noqa: E402
from radioptimization_addon.engine.spec import parse_spec  # noqa: E402

pytestmark = pytest.mark.bpy
addon = scenes.addon  # fixture


def rna(struct, name):
    return struct.bl_rna.properties[name]


def enum_ids(struct, name):
    return tuple(item.identifier for item in rna(struct, name).enum_items)


def test_vocabularies_are_the_problems(addon):
    goal = addon.radiopt.goals.add()
    assert enum_ids(goal, "quantity") == model.QUANTITIES
    assert enum_ids(goal, "stat") == model.STATS
    assert enum_ids(goal, "op") == model.OPS
    assert enum_ids(addon.radiopt, "method") == model.METHODS
    weights = addon.radiopt.objective
    assert tuple(n[: -len("_weight")] for n in weights.bl_rna.properties.keys() if n.endswith("_weight")) == \
        model.TERMS
    assert {item.identifier.lower() for item in rna(weights, "power_sense").enum_items} == set(model.SENSES)
    for quantity in model.QUANTITIES:
        goal.quantity = quantity
        assert goal.unit == model.display_unit(quantity)


def test_hard_limits_are_the_problems(addon):
    p = bpy.data.objects.new("Empty", None).radiopt
    for name in ("reflectance_min", "reflectance_max"):
        assert (rna(p, name).hard_min, rna(p, name).hard_max) == pytest.approx((0.0, model.REFLECTANCE_MAX))
    for name in ("exponent_min", "exponent_max"):
        assert rna(p, name).hard_min == model.EXPONENT_MIN
    assert rna(p, "power_min").hard_min == 0.0
    with pytest.raises(InputError):  # what the panel cannot hold, the problem refuses too
        model.DesignGoal.checked(["Desk"], "illuminance", "min", ">=", -1e-9)
    with pytest.raises(InputError):
        model.ObjectiveTerm.checked("power", "min", -1e-9)
    assert rna(addon.radiopt.goals.add(), "value").hard_min == 0.0
    assert all(rna(addon.radiopt.objective, f"{t}_weight").hard_min == 0.0 for t in model.TERMS)
    props = addon.radiopt
    for name, rng in (("rays_per_side", model.SETTING_RANGES["rays_per_side"]), ("seed", model.SETTING_RANGES["seed"]),
                      ("max_iterations", model.OPTIMIZER_RANGES["max_iterations"]),
                      ("multi_start", model.OPTIMIZER_RANGES["multi_start"])):
        assert (rna(props, name).hard_min, rna(props, name).hard_max) == (rng.lo, rng.hi), name
    assert rna(props, "max_element_size").hard_min > 0
    prefs = preferences.RADIOPT_AP_preferences
    assert prefs.bl_rna.properties["threads"].hard_max == model.SETTING_RANGES["threads"].hi
    limit = prefs.bl_rna.properties["max_elements"]
    assert (limit.hard_min, limit.hard_max) == (model.SETTING_RANGES["max_elements"].lo,
                                                model.SETTING_RANGES["max_elements"].hi)


def lit_room_with_roles(scene):
    objs = scenes.build_room(cuts=1)
    lamp = cb.add_light("Lamp", "POINT", (1.5, 1.5, 2.0), 100.0)
    spot = cb.add_light("Spot", "SPOT", (0.5, 0.5, 2.3), 50.0)
    lamp.radiopt.role = "EMITTER"
    lamp.radiopt.power_max = 500.0
    spot.radiopt.role = "SPOT"
    spot.radiopt.spot_free_exponent = True
    objs["North"].radiopt.role = "REFLECTOR"
    objs["North"].radiopt.reflectance_max = model.REFLECTANCE_MAX  # the panel's largest is the problem's
    scenes.add_goal(scene, ["Desk"], value=120.0)
    scenes.add_goal(scene, ["Floor", "Desk"], quantity="luminance", stat="max", op="<=", value=80.0)
    scene.radiopt.objective.clear_weight = 0.5
    scene.radiopt.method = "trust-constr"
    scene.radiopt.multi_start = 3
    return objs


def test_panel_problem_spec_panel_round_trip(addon):
    lit_room_with_roles(addon)
    engine_scene, _ = extract_scene(bpy.context)
    problem, rows = problem_from_scene(addon, engine_scene)
    check_scene(problem, engine_scene)
    assert rows == [0, 1] and [f.variable for f in problem.free] == ["power", "reflectance", "power", "direction",
                                                                     "exponent"]
    assert problem.optimizer.method == "trust-constr" and problem.optimizer.multi_start == 3
    from radioptimization_addon.engine.spec import spec_dict

    again = parse_spec(spec_dict(problem))
    assert again == problem
    # into a fresh panel and back: the same problem
    for obj in bpy.data.objects:
        obj.radiopt.role = "NONE"
    addon.radiopt.goals.clear()
    addon.radiopt.method = "lbfgsb"
    problem_to_scene(addon, again)
    back, _ = problem_from_scene(addon, engine_scene)
    assert back == problem


def test_the_panels_refinement_bound_reaches_the_engine(addon):
    """Settings > Refinement Bound is settings.refine_error of the job's engine Settings (as Max Element Size
    is), and the model built for the job refines its light mesh with it; 0 (the default) does not refine."""
    from radioptimization_addon.blender.job import build_model, gather

    lit_room_with_roles(addon)
    assert addon.radiopt.refine_error == 0.0
    addon.radiopt.max_element_size, addon.radiopt.rays_per_side = 0.5, 16
    plain, _ = build_model(gather(bpy.context))
    assert plain.settings.refine_error == 0.0 and plain.refinement_history == []
    addon.radiopt.refine_error = 0.01
    job = gather(bpy.context)
    assert job.settings.refine_error == pytest.approx(0.01) and job.problem.settings["refine_error"] == \
        pytest.approx(0.01)
    model, _ = build_model(job)
    assert model.settings.refine_error == pytest.approx(0.01)
    history = model.refinement_history
    assert model.refinement_rounds >= 1 and len(history) == model.refinement_rounds + 1
    assert history[-1]["elements"] > history[0]["elements"] == plain.elements.count
    assert history[-1]["error"] < history[0]["error"]


def test_equal_bounds_are_refused_in_the_panels_words(addon):
    lit_room_with_roles(addon)
    lamp = bpy.data.objects["Lamp"]
    lamp.radiopt.power_min = lamp.radiopt.power_max = 200.0
    engine_scene, _ = extract_scene(bpy.context)
    with pytest.raises(InputError, match="'Lamp': min power 200 equals max power 200"):
        problem_from_scene(addon, engine_scene)


# ---- Export/Import Spec round-trips every panel setting ----

# Every property of the panel, classified: what Export Spec writes (and Import reads back) is compared after
# a panel -> spec file -> fresh panel round trip; the rest is display, UI or last-result state. A new
# property fails this test until it is classified.
SCENE_STUDY = {"objective", "goals", "max_element_size", "rays_per_side", "method", "max_iterations",
               "multi_start", "recast_sides", "seed", "normalize_terms", "final_quality", "refine_error", "bake_mesh",
               "bake_max_error", "bake_attribute", "bake_display"}
SCENE_NOT_STUDY = {"goal_index", "show_results_collection", "use_attribute_colors", "status", "result",
                   "result_plan", "backup"}
OBJECT_STUDY = {"include", "role", "surface_class", "power_min", "power_max", "reflectance_min", "reflectance_max",
                "spot_free_power", "spot_free_direction", "spot_free_exponent", "exponent_min", "exponent_max"}
OBJECT_VIEWS = {"beam_angle_min", "beam_angle_max", "flux_min_lm", "flux_max_lm"}  # get/set views of the above
OBJECT_NOT_STUDY = {"has_stats", "illuminance_avg", "illuminance_min", "illuminance_max", "luminance_avg",
                    "brightness_avg"}
GOAL_STUDY = {"objects", "quantity", "stat", "op", "value", "enabled", "target", "facing", "within_deg", "material",
              "face_attribute", "plane_height", "plane_margin", "plane_spacing", "preset"}
GOAL_NOT_STUDY = {"collection", "achieved", "satisfied", "has_result",  # a collection is exported as its names
                  "target_text"}  # the row's description of its target


def own_properties(struct) -> set[str]:
    return {p.identifier for p in struct.bl_rna.properties if p.identifier not in ("rna_type", "name")}


def snapshot(scene) -> dict:
    props = scene.radiopt
    out = {k: getattr(props, k) for k in SCENE_STUDY - {"objective", "goals"}}
    weights = props.objective
    for term in model.TERMS:
        w = round(weights[f"{term}_weight"] if f"{term}_weight" in weights else 0.0, 6)
        out[f"{term}_weight"] = w
        if w > 0:  # the sense of a term that is off is not part of the problem
            out[f"{term}_sense"] = getattr(weights, f"{term}_sense")
    out["goals"] = [(g.object_names(), *(getattr(g, k) for k in sorted(GOAL_STUDY - {"objects"}))) for g in props.goals]
    for obj in scene.objects:
        p = obj.radiopt
        row = {k: getattr(p, k) for k in ("include", "role", "surface_class")}
        if p.role in ("EMITTER", "SPOT") and (p.role == "EMITTER" or p.spot_free_power):
            row.update(power_min=p.power_min, power_max=p.power_max)
        if p.role == "REFLECTOR":
            row.update(reflectance_min=p.reflectance_min, reflectance_max=p.reflectance_max)
        if p.role == "SPOT":
            row.update({k: getattr(p, k) for k in ("spot_free_power", "spot_free_direction", "spot_free_exponent")})
            if p.spot_free_exponent:
                row.update(exponent_min=p.exponent_min, exponent_max=p.exponent_max)
        out[obj.name] = row
    return out


def reset_panel(scene):
    props = scene.radiopt
    for name in SCENE_STUDY - {"objective", "goals"}:
        props.property_unset(name)
    for name in own_properties(props.objective):
        props.objective.property_unset(name)
    props.goals.clear()
    for obj in scene.objects:
        for name in OBJECT_STUDY:
            obj.radiopt.property_unset(name)


def test_export_import_round_trips_every_panel_setting(addon, tmp_path):
    import json

    from radioptimization_addon.engine.spec import load_spec, spec_dict

    props = addon.radiopt
    assert own_properties(props) == SCENE_STUDY | SCENE_NOT_STUDY
    assert own_properties(bpy.data.objects.new("E", None).radiopt) == OBJECT_STUDY | OBJECT_VIEWS | OBJECT_NOT_STUDY
    assert own_properties(props.goals.add()) == GOAL_STUDY | GOAL_NOT_STUDY
    props.goals.clear()

    objs = lit_room_with_roles(addon)
    lamp, spot = bpy.data.objects["Lamp"], bpy.data.objects["Spot"]
    lamp.radiopt.power_min, lamp.radiopt.power_max = 3.0, 400.0
    spot.radiopt.spot_free_exponent = True
    spot.radiopt.exponent_min, spot.radiopt.exponent_max = 2.0, 30.0
    spot.radiopt.power_min, spot.radiopt.power_max = 1.5, 80.0
    objs["North"].radiopt.reflectance_min = 0.15
    objs["Desk"].radiopt.surface_class = "HORIZONTAL"
    objs["West"].radiopt.surface_class = "WALL"
    objs["Ceiling"].radiopt.surface_class = "EXCLUDED"
    objs["East"].radiopt.include = False
    w = props.objective
    w.power_weight, w.private_weight, w.private_sense, w.energy_weight = 0.7, 0.25, "MIN", 1.5
    props.max_element_size, props.rays_per_side, props.seed = 0.6, 48, 7
    props.method, props.max_iterations, props.multi_start, props.normalize_terms = "slsqp", 77, 2, False
    props.recast_sides = 321
    props.final_quality, props.bake_mesh, props.bake_max_error = True, "BAKE_COPY", 0.05
    props.refine_error = 0.015
    props.bake_attribute, props.bake_display = "LIGHTING", True
    # a disabled goal between the enabled ones (naming East, which Include leaves out: a disabled goal is
    # kept as it is, the run ignores it)
    scenes.add_goal(addon, ["West", "East"], quantity="brightness", stat="avg", op="=", value=42.0).enabled = False
    props.goals.move(2, 1)
    assert [g.enabled for g in props.goals] == [True, False, True]
    # goal targets: faces (facing, material, attribute) and a work plane from a preset
    faces = scenes.add_goal(addon, ["Desk"], stat="avg", value=250.0)
    faces.target, faces.facing, faces.within_deg, faces.material = "FACES", "UP", 20.0, "Wood"
    faces.face_attribute = "desk_top"
    objs["Desk"].data.attributes.new("desk_top", "BOOLEAN", "FACE").data[0].value = True
    plane = scenes.add_goal(addon, ["Floor"], stat="uniformity", value=0.6)
    plane.target, plane.plane_height, plane.plane_margin, plane.plane_spacing = "WORK_PLANE", 0.75, 0.3, 0.4
    plane.preset = "office_writing"
    before = snapshot(addon)

    engine_scene, _ = extract_scene(bpy.context)
    problem, _ = problem_from_scene(addon, engine_scene)
    path = tmp_path / "study.json"
    path.write_text(json.dumps(spec_dict(problem)))  # what Export Spec writes
    data = json.loads(path.read_text())
    assert {o["object"]: (o["include"], o["surface_class"]) for o in data["objects"]} == {
        "Desk": (True, "horizontal"), "West": (True, "wall"), "Ceiling": (True, "excluded"), "East": (False, "auto")}
    assert [(c.get("objects"), c.get("enabled")) for c in data["constraints"]] == [
        (["Desk"], None), (["West", "East"], False), (["Floor", "Desk"], None), (["Desk"], None),
        (None, None)]  # enabled written only when disabled; a work plane names its objects in "over"
    assert data["constraints"][3]["faces"] == {"facing": "up", "within_deg": 20.0, "material": "Wood",
                                               "attribute": "desk_top"}
    assert data["constraints"][4]["work_plane"] == {"over": ["Floor"], "height": 0.75, "margin": 0.3, "spacing": 0.4}
    assert data["constraints"][4]["preset"] == "office_writing"

    reset_panel(addon)
    assert snapshot(addon) != before  # the reset changed something to compare
    assert objs["East"].radiopt.include  # reset to the default
    problem_to_scene(addon, load_spec(path))  # what Import Spec does
    after = snapshot(addon)
    assert after == before
    back, _ = problem_from_scene(addon, extract_scene(bpy.context)[0])
    assert back == problem


def test_import_resets_objects_the_spec_leaves_at_their_defaults(addon):
    objs = lit_room_with_roles(addon)
    objs["Desk"].radiopt.surface_class = "WALL"
    objs["East"].radiopt.include = False
    problem_to_scene(addon, parse_spec({"version": 1, "objects": [{"object": "West", "surface_class": "horizontal"}]}))
    assert objs["Desk"].radiopt.surface_class == "AUTO" and objs["East"].radiopt.include
    assert objs["West"].radiopt.surface_class == "HORIZONTAL"
    with pytest.raises(InputError, match=r"objects\[0\].object: no object named 'Nope'"):
        problem_to_scene(addon, parse_spec({"version": 1, "objects": [{"object": "Nope", "include": False}]}))


# ---- the artist's units ----


def test_beam_angle_and_lumen_views_of_the_bounds(addon):
    from radioptimization_addon.engine import light_units

    spot = cb.add_light("Spot", "SPOT", (0.5, 0.5, 2.3), 50.0)
    p = spot.radiopt
    p.role = "SPOT"
    p.beam_angle_min = 30.0  # the narrowest beam is the largest exponent
    assert p.exponent_max == pytest.approx(math.log(0.5) / math.log(math.cos(math.radians(15))), rel=1e-5)
    assert p.beam_angle_min == pytest.approx(30.0, rel=1e-5)
    p.exponent_min = 1.0
    assert p.beam_angle_max == pytest.approx(120.0, rel=1e-6)
    p.beam_angle_max = 90.0
    assert p.exponent_min == pytest.approx(2.0, rel=1e-5)
    assert p.beam_angle_max == pytest.approx(light_units.beam_angle_deg(p.exponent_min), rel=1e-6)
    # a cos^n spot's power bound is its flux: 683 lm per W for a white light, 683·Y for a coloured one
    p.flux_max_lm = 6830.0
    assert p.power_max == pytest.approx(10.0, rel=1e-6)
    spot.data.color = (1.0, 0.5, 0.2)
    y = 0.2126 + 0.7152 * 0.5 + 0.0722 * 0.2
    assert p.flux_max_lm == pytest.approx(683.0 * y * 10.0, rel=1e-4)  # design.md §2 weights, to 4 digits


def test_messages_in_the_panels_words(addon):
    from radioptimization_addon.blender.job import Job
    from radioptimization_addon.blender.problem_properties import panel_words
    from radioptimization_addon.blender.stats import store_goal_results
    from radioptimization_addon.engine.results import GoalResult

    objs = lit_room_with_roles(addon)
    engine_scene, _ = extract_scene(bpy.context)
    problem, rows = problem_from_scene(addon, engine_scene)
    i = next(k for k, f in enumerate(problem.free) if f.variable == "reflectance")
    text = panel_words(f"free[{i}].max: limited to 0.5848 so that no colour channel of 'North' exceeds 0.98",
                       problem.free, rows, problem.terms)
    assert text == ("'North' (Free Reflector, Reflectance Max): limited to 0.5848 so that no colour channel of "
                    "'North' exceeds 0.98")
    j = next(k for k, f in enumerate(problem.free) if f.variable == "exponent")
    assert panel_words(f"free[{j}].max: x", problem.free, rows, problem.terms) == \
        "'Spot' (Spotlight, Beam Angle Min): x"
    addon.radiopt.goals[0].enabled = False  # the problem keeps it (ignored by the run): goal 1 is the panel's 2
    problem, rows = problem_from_scene(addon, engine_scene)
    assert problem.active_goal_indices == (1,) and rows == [0, 1]
    assert panel_words("constraints[1].value: bad; settings.seed, optimizer.max_iterations", problem.free, rows,
                       problem.terms) == "Goal 2 (Value): bad; Settings: Seed, Settings: Max Iterations"
    # a disabled goal naming nothing cannot be stated, so it is left out; the rows then skip it, and the
    # results of the run (active goals only) go to the enabled goal's row
    addon.radiopt.goals.add().enabled = False
    addon.radiopt.goals.move(2, 0)
    problem, rows = problem_from_scene(addon, engine_scene)
    assert rows == [1, 2] and [g.enabled for g in problem.goals] == [False, True]
    assert panel_words("constraints[1].value: bad", problem.free, rows, problem.terms) == "Goal 3 (Value): bad"
    job = Job(addon.name, engine_scene, problem.engine_settings(), problem, goal_rows=rows)
    assert job.active_goal_rows == [2]
    store_goal_results(addon, job.active_goal_rows, [GoalResult(problem.active_goals[0], 64.0)])
    assert [(g.has_result, g.achieved) for g in addon.radiopt.goals] == [(False, 0.0), (False, 0.0), (True, 64.0)]
    assert objs  # the room


def test_a_textured_reflector_is_refused_and_apply_counts_what_it_applied(addon):
    from radioptimization_addon.blender import apply as apply_module
    from radioptimization_addon.blender import job as job_module

    objs = lit_room_with_roles(addon)
    image = cb.make_image("Checker", np.full((4, 4, 4), 0.5))
    objs["South"].data.materials.clear()
    objs["South"].data.materials.append(cb.image_diffuse_material("Tiles", image))
    objs["South"].radiopt.role = "REFLECTOR"
    with pytest.raises(InputError, match=r"'South' is a Free Reflector but the base colour of material 'Tiles' "
                                         r"comes from 'Image Texture'"):
        job_module.gather(bpy.context, optimize=True)
    # a stored design from before (or a spec run) naming the textured object: Apply leaves it out of its count
    plan = apply_module.DesignPlan(reflectors=[apply_module.PlannedReflector("South", 0.5, 0.2),
                                               apply_module.PlannedReflector("North", 0.5, 0.2)])
    north = objs["North"].active_material.node_tree.nodes["Diffuse BSDF"].inputs["Color"]
    old = np.array(north.default_value[:3])
    notes, count = apply_module.apply_plan(addon, plan)
    assert count == 1 and len(notes) == 1 and "'South'" in notes[0] and "not applied" in notes[0]
    new_north = objs["North"].active_material.node_tree.nodes["Diffuse BSDF"].inputs["Color"].default_value[:3]
    np.testing.assert_allclose(new_north, old * 0.5, rtol=1e-6)


def test_the_design_is_shown_in_the_users_quantities(addon):
    from radioptimization_addon.blender.panel import design_lines
    from radioptimization_addon.blender.stats import store_variables
    from radioptimization_addon.engine import light_units
    from radioptimization_addon.engine.results import VariableResult

    lamp = cb.add_light("Lamp", "POINT", (1.5, 1.5, 2.0), 100.0)
    spot = cb.add_light("Spot", "SPOT", (0.5, 0.5, 2.3), 50.0)
    lamp.radiopt.role, spot.radiopt.role, spot.radiopt.spot_free_exponent = "EMITTER", "SPOT", True
    t = math.radians(10)
    store_variables(addon, [
        VariableResult("Lamp", "power", 40.0, 100.0, 0.0, 500.0, "W"),
        VariableResult("Spot", "power", 2.0, 1.0, 0.0, 10.0, "W", cosn_spot=True),
        VariableResult("Spot", "direction", [math.sin(t), 0.0, -math.cos(t)], [0.0, 0.0, -1.0], None, 30.0, "deg"),
        VariableResult("Spot", "exponent", 8.0, 2.0, 1.0, 50.0)])
    assert design_lines(addon, lamp) == ["Power 100 → 40 W (27,320 lm)"]  # 683 lm/W, white
    assert design_lines(addon, spot) == [
        "Flux 1,366 lm: Blender Power 36 W",  # Φ = 2 W: 683·2 lm, P = 2(n+1)Φ at n = 8
        "Aim turned 10.0° from the start (at most 30°)",
        f"Beam {light_units.beam_angle_deg(2.0):.1f}° → {light_units.beam_angle_deg(8.0):.1f}° (n = 8)"]
