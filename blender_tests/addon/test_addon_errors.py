"""User mistakes get one clear report from the operator, never a traceback."""

import re
import sys
from pathlib import Path

import pytest

pytest.importorskip("bpy")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import addon_scenes as scenes  # noqa: E402
import bpy  # noqa: E402
import cycles_bake as cb  # noqa: E402

from radioptimization_addon.blender import job as job_module  # noqa: E402

pytestmark = pytest.mark.bpy
addon = scenes.addon  # fixture


def user_error(capfd, operator, match):
    """Run the operator, expect an error report matching ``match``, and no traceback anywhere."""
    capfd.readouterr()
    with pytest.raises(RuntimeError) as info:
        operator()
    message = str(info.value)
    out, err = capfd.readouterr()
    assert "Traceback" not in message and "Traceback" not in out and "Traceback" not in err, message + out + err
    assert message.startswith("Error: ")
    assert re.search(match, message), message
    return message


def lit_room(scene):
    objs = scenes.build_room(cuts=1)
    lamp = cb.add_light("Lamp", "POINT", (1.5, 1.5, 2.0), 100.0)
    return objs, lamp


def test_no_mesh_objects(addon, capfd):
    cb.add_light("Lamp", "POINT", (0, 0, 2), 100.0)
    user_error(capfd, bpy.ops.radiopt.compute_baseline, r"No mesh objects")
    user_error(capfd, bpy.ops.radiopt.optimize, r"No mesh objects")


def test_excluded_meshes_count_as_none(addon, capfd):
    objs, _ = lit_room(addon)
    for o in objs.values():
        o.radiopt.include = False
    user_error(capfd, bpy.ops.radiopt.compute_baseline, r"No mesh objects")


def test_no_lights(addon, capfd):
    scenes.build_room(cuts=1)
    user_error(capfd, bpy.ops.radiopt.compute_baseline, r"No light sources")
    sun = cb.add_light("Sun", "SUN", (0, 0, 5), 3.0)
    assert sun
    user_error(capfd, bpy.ops.radiopt.compute_baseline, r"No light sources.*sun lights are not modelled")


@pytest.mark.parametrize("target, role, match", [
    ("Lamp", "REFLECTOR", r"'Lamp' is a point light: a Free Reflector must be a mesh object"),
    ("Lamp", "SPOT", r"'Lamp' is a point light: the Spotlight role needs a spot light"),
    ("Desk", "SPOT", r"'Desk' is a mesh: the Spotlight role needs a spot light"),
    ("Desk", "EMITTER", r"'Desk' is a Free Emitter but its material emits no light"),
    ("Camera", "EMITTER", r"'Camera' is a camera: a Free Emitter must be a light or an emissive mesh"),
    ("Camera", "REFLECTOR", r"'Camera' is a camera object: a Free Reflector must be a mesh object"),
])
def test_free_variable_on_an_object_of_the_wrong_type(addon, capfd, target, role, match):
    scene = addon
    lit_room(scene)
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(cam)
    bpy.data.objects[target].radiopt.role = role
    scenes.add_goal(scene, ["Desk"], value=100)
    user_error(capfd, bpy.ops.radiopt.optimize, match)
    user_error(capfd, bpy.ops.radiopt.compute_baseline, match)  # the setup is checked by every job


def test_bad_bounds_and_missing_goals(addon, capfd):
    scene = addon
    _, lamp = lit_room(scene)
    scenes.add_goal(scene, ["Desk"], value=100)
    user_error(capfd, bpy.ops.radiopt.optimize, r"Nothing to optimize")
    lamp.radiopt.role = "EMITTER"
    lamp.radiopt.power_min, lamp.radiopt.power_max = 500.0, 100.0
    user_error(capfd, bpy.ops.radiopt.optimize, r"'Lamp': min power 500 is larger than max power 100")
    lamp.radiopt.power_min = 0.0
    scene.radiopt.goals.clear()
    scene.radiopt.objective.power_weight = 0.0
    user_error(capfd, bpy.ops.radiopt.optimize, r"No design goals")


def test_goals_naming_deleted_objects(addon, capfd):
    scene = addon
    objs, lamp = lit_room(scene)
    lamp.radiopt.role = "EMITTER"
    scenes.add_goal(scene, ["Floor"], value=10)
    scenes.add_goal(scene, ["Desk", "Floor"], value=100)
    bpy.data.objects.remove(objs["Desk"])
    user_error(capfd, bpy.ops.radiopt.optimize, r"Goal 2: no object named 'Desk' \(deleted or renamed\?\)")
    scene.radiopt.goals[1].objects = "Lamp"
    user_error(capfd, bpy.ops.radiopt.optimize, r"Goal 2: 'Lamp' is not a mesh")
    scene.radiopt.goals[1].objects = "Floor"
    objs["Floor"].radiopt.include = False
    user_error(capfd, bpy.ops.radiopt.optimize, r"Goal 1: 'Floor' is not part of the model")
    objs["Floor"].radiopt.include = True
    scene.radiopt.goals[1].objects = " , "
    user_error(capfd, bpy.ops.radiopt.optimize, r"Goal 2: names no objects")


def test_scene_too_large_for_the_element_limit(addon, capfd):
    scene = addon
    lit_room(scene)
    scene.radiopt.max_element_size = 0.005
    message = user_error(capfd, bpy.ops.radiopt.compute_baseline, r"Element Limit")
    assert "Max Element Size" in message and "0.005" in message


def test_apply_and_revert_without_a_result_say_why(addon, capfd):
    """Disabled Apply/Revert give their reason (poll_message_set: the button's tooltip, and the error a
    script's call raises), never a bare "poll() failed, context is incorrect"."""
    lit_room(addon)
    for op in (bpy.ops.radiopt.apply, bpy.ops.radiopt.revert):
        assert not op.poll()
    with pytest.raises(RuntimeError, match="No optimized design to apply: run Optimize first") as exc:
        bpy.ops.radiopt.apply()
    assert "context is incorrect" not in str(exc.value)
    with pytest.raises(RuntimeError, match="Nothing to revert: Apply has not changed this scene") as exc:
        bpy.ops.radiopt.revert()
    assert "context is incorrect" not in str(exc.value)


def test_an_internal_error_is_reported_as_such(addon, monkeypatch, capfd):
    lit_room(addon)

    def broken(*_args, **_kwargs):
        raise ZeroDivisionError("simulated bug")

    monkeypatch.setattr(job_module, "build_model", broken)
    capfd.readouterr()
    with pytest.raises(RuntimeError, match=r"Internal error: ZeroDivisionError: simulated bug \(details in the "
                                           r"console\)"):
        bpy.ops.radiopt.compute_baseline()
    out, _ = capfd.readouterr()
    assert "Traceback" in out  # for the developer, on the console
    assert not addon.radiopt.status.running
