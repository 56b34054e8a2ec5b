"""The panel speaks the design problem's language (engine/problem.py): the same vocabularies, the same hard
limits, and a faithful mapping in both directions (blender/problem_properties.py)."""

import sys
from pathlib import Path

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


def test_equal_bounds_are_refused_in_the_panels_words(addon):
    lit_room_with_roles(addon)
    lamp = bpy.data.objects["Lamp"]
    lamp.radiopt.power_min = lamp.radiopt.power_max = 200.0
    engine_scene, _ = extract_scene(bpy.context)
    with pytest.raises(InputError, match="'Lamp': min power 200 equals max power 200"):
        problem_from_scene(addon, engine_scene)
