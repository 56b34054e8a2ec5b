"""Apply writes the optimized design into the scene (one undo step) and Revert restores every value it
changed exactly, also after save and load; a cancelled optimization leaves a consistent scene; and
after Apply a Cycles bake agrees with the engine's predicted radiosity (power, spot and reflectance
write-back)."""

import json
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
from mathutils import Vector  # noqa: E402

from radioptimization_addon.blender import color_attributes  # noqa: E402
from radioptimization_addon.blender.spot_writeback import light_nodes_in_use  # noqa: E402
from radioptimization_addon.blender.worker import Worker  # noqa: E402
from radioptimization_addon.engine.photometry import luminance  # noqa: E402

pytestmark = pytest.mark.bpy
addon = scenes.addon  # fixture


def design_scene(scene, cuts=4, emissive=True):
    """Room + desk; free: lamp power, spot power/direction/exponent, the West wall's reflectance (its
    material is shared with four other walls), an emissive panel's strength."""
    objs = scenes.build_room(cuts=cuts)
    objs["West"].data.materials[0] = objs["Floor"].data.materials[0]  # "White", shared by five walls
    lamp = cb.add_light("Lamp", "POINT", (2.2, 2.2, 2.2), 100.0)
    lamp.radiopt.role = "EMITTER"
    lamp.radiopt.power_max = 2000.0
    spot = cb.add_light("Spot", "SPOT", (0.6, 0.6, 2.3), 300.0, spot_size=math.radians(70), spot_blend=0.2)
    spot.rotation_euler = (math.radians(35), 0.0, math.radians(-45))
    spot.radiopt.role = "SPOT"
    spot.radiopt.spot_free_exponent = True
    spot.radiopt.exponent_max = 30.0
    spot.radiopt.power_max = 2000.0
    objs["West"].radiopt.role = "REFLECTOR"
    objs["Lamp"], objs["Spot"] = lamp, spot
    if emissive:
        panel = cb.make_mesh_object("Panel", [(2.6, 0.2, 2.45), (2.9, 0.2, 2.45), (2.9, 0.5, 2.45),
                                              (2.6, 0.5, 2.45)], [(0, 3, 2, 1)],
                                    cb.emission_material("Glow", strength=5.0, color=(1.0, 0.9, 0.8)))
        panel.radiopt.role = "EMITTER"
        panel.radiopt.power_max = 50.0
        objs["Panel"] = panel
    scenes.add_goal(scene, ["Desk"], quantity="illuminance", stat="min", op=">=", value=200.0)
    scenes.only_power_objective(scene)
    scene.radiopt.objective.brightness_weight = 0.2
    scene.radiopt.max_iterations = 15
    return objs


def _value(v):
    if hasattr(v, "__len__") and not isinstance(v, str):
        return tuple(_value(x) for x in v)
    if hasattr(v, "to_dict"):
        return v.to_dict()
    if isinstance(v, bpy.types.ID):
        return v.name
    return v


def _rna(struct, skip=()):
    out = {}
    for prop in struct.bl_rna.properties:
        key = prop.identifier
        if key in skip or key == "rna_type" or prop.type in ("POINTER", "COLLECTION") or prop.is_readonly:
            continue
        out[key] = _value(getattr(struct, key))
    return out


def _idprops(idb):
    return {k: _value(idb[k]) for k in idb.keys() if k != "radiopt"}


def _tree(tree):
    if tree is None:
        return None
    return {n.name: (n.bl_idname, {i.identifier: _value(i.default_value) for i in n.inputs
                                   if hasattr(i, "default_value")},
                     tuple((link.from_node.name, link.to_socket.identifier) for i in n.inputs for link in i.links))
            for n in tree.nodes}


def snapshot():
    """Everything Apply may touch, as plain Python values (floats as stored: exact comparisons)."""
    objects = {}
    for ob in bpy.data.objects:
        objects[ob.name] = {
            "transform": {k: _value(getattr(ob, k)) for k in ("location", "rotation_mode", "rotation_euler",
                                                              "rotation_quaternion", "rotation_axis_angle", "scale",
                                                              "delta_location", "delta_rotation_euler")},
            "slots": [(s.link, s.material.name if s.material else None) for s in ob.material_slots],
            "mesh_materials": [m.name if m else None for m in ob.data.materials] if ob.type == "MESH" else None,
            "idprops": _idprops(ob),
        }
    lights = {}
    for light in bpy.data.lights:
        # (From Blender 5.1 on every light has its default node tree in use; use_nodes is deprecated.)
        in_use = light_nodes_in_use(light)
        lights[light.name] = {"rna": _rna(light, skip={"use_nodes"}), "idprops": _idprops(light),
                              "nodes_in_use": in_use, "tree": _tree(light.node_tree) if in_use else None}
    materials = {m.name: {"diffuse": _value(m.diffuse_color), "tree": _tree(m.node_tree)} for m in bpy.data.materials
                 if m.users}  # orphans are not saved
    return {"objects": objects, "lights": lights, "materials": materials,
            "node_groups": sorted(g.name for g in bpy.data.node_groups)}


def diff(a, b, path=""):
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b), key=str):
            out += diff(a.get(k, "<missing>"), b.get(k, "<missing>"), f"{path}/{k}")
        return out
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def test_apply_then_revert_restores_everything_exactly(addon, tmp_path):
    scene = addon
    objs = design_scene(scene)
    assert bpy.ops.radiopt.optimize() == {"FINISHED"}
    plan = json.loads(scene.radiopt.result_plan)
    assert {entry["object"] for entry in plan["lights"]} == {"Lamp", "Spot", "Panel"}
    assert [r["object"] for r in plan["reflectors"]] == ["West"]
    before = snapshot()
    white_users = [o.name for o in bpy.data.objects if o.material_slots and o.material_slots[0].material and
                   o.material_slots[0].material.name == "White"]
    assert "West" in white_users and len(white_users) >= 5

    assert bpy.ops.radiopt.apply() == {"FINISHED"}
    after = snapshot()
    spot, lamp, west, panel = objs["Spot"], objs["Lamp"], objs["West"], objs["Panel"]
    spot_plan = next(e for e in plan["lights"] if e["object"] == "Spot")
    lamp_plan = next(e for e in plan["lights"] if e["object"] == "Lamp")
    panel_plan = next(e for e in plan["lights"] if e["object"] == "Panel")
    # Lamp power, emission strength
    assert lamp.data.energy == pytest.approx(lamp_plan["strength"], rel=1e-6, abs=1e-6)
    glow = panel.material_slots[0].material
    assert glow.name == "Glow"  # only user: no copy
    strength = next(n for n in glow.node_tree.nodes if n.bl_idname == "ShaderNodeEmission").inputs["Strength"]
    assert strength.default_value == pytest.approx(panel_plan["strength"], rel=1e-6)
    # Spot: aim, cos^n distribution, power of equal on-axis intensity
    axis = np.array(spot.matrix_basis.to_3x3() @ Vector((0, 0, -1)))
    np.testing.assert_allclose(axis, spot_plan["direction"], atol=1e-5)
    assert spot.data["radiopt_cosn"]["exponent"] == pytest.approx(spot_plan["exponent"])
    assert spot.data.energy == pytest.approx(spot_plan["blender_power_W"], rel=1e-6)
    # Reflectance: a single-user copy of the shared material, base colour scaled keeping the hue
    mat = west.material_slots[0].material
    assert mat.name != "White" and mat.users == 1
    scale = plan["reflectors"][0]["scale"]
    new = next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfDiffuse").inputs["Color"]
    np.testing.assert_allclose(new.default_value[:3], np.array([0.7, 0.7, 0.7]) * scale, rtol=1e-6)
    white = bpy.data.materials["White"]
    assert next(n for n in white.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfDiffuse"
                ).inputs["Color"].default_value[:3] == pytest.approx((0.7, 0.7, 0.7))
    assert diff(before, after)  # something did change
    assert scene.radiopt.backup

    # Save with the pre-Apply record, reload, Revert: exactly the state before Apply.
    path = tmp_path / "applied.blend"
    assert bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True) == {"FINISHED"}
    assert bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False, use_scripts=False) == {"FINISHED"}
    scene = bpy.context.scene
    assert bpy.ops.radiopt.revert() == {"FINISHED"}
    assert diff(before, snapshot()) == []
    assert not scene.radiopt.backup
    # Applying twice still reverts to the original.
    assert bpy.ops.radiopt.apply() == {"FINISHED"}
    assert bpy.ops.radiopt.apply() == {"FINISHED"}
    assert bpy.ops.radiopt.revert() == {"FINISHED"}
    assert diff(before, snapshot()) == []
    with pytest.raises(RuntimeError, match="Nothing to revert: Apply has not changed this scene") as exc:
        bpy.ops.radiopt.revert()  # a second Revert says why (poll_message_set), not a bare poll() failure
    assert "context is incorrect" not in str(exc.value)


def test_cancel_mid_run_leaves_a_consistent_scene(addon, monkeypatch):
    scene = addon
    objs = design_scene(scene, emissive=False)
    before = snapshot()
    plain = Worker.report
    seen = []

    def report(self, kind, **data):  # Esc after the second iteration
        if kind == "iteration":
            seen.append(data["iteration"])
            if len(seen) == 2:
                self.cancel()
        return plain(self, kind, **data)

    monkeypatch.setattr(Worker, "report", report)
    assert bpy.ops.radiopt.optimize() == {"FINISHED"}
    monkeypatch.undo()
    st = scene.radiopt.status
    assert seen == [1, 2] and not st.running and st.has_result and "Cancelled" in st.message
    assert diff(before, snapshot()) == []  # optimizing (even cancelled) changes no scene value
    # The stored design is the one whose colours are shown: applying it and solving agrees.
    shown = {n: color_attributes.read_corner_colors(o.data) for n, o in objs.items() if o.type == "MESH"}
    assert bpy.ops.radiopt.apply() == {"FINISHED"}
    assert bpy.ops.radiopt.compute_baseline() == {"FINISHED"}
    for name, colors in shown.items():
        np.testing.assert_allclose(color_attributes.read_corner_colors(objs[name].data), colors, rtol=1e-4, atol=1e-7)
    assert bpy.ops.radiopt.revert() == {"FINISHED"}
    assert diff(before, snapshot()) == []


def _cycles_after_apply_errors(scene, hold_aim: bool) -> dict:
    """Optimize design_scene's room (the spot's power and beam free, its aim free unless ``hold_aim``),
    Apply, bake with Cycles: each mesh's mean corner luminance, predicted / baked − 1."""
    objs = design_scene(scene, cuts=8, emissive=False)
    # The paper's raw weighted sum keeps the spot lit in this scene's optimum (relative weights turn it
    # off), and the point here is to prove the spot's write-back.
    scene.radiopt.normalize_terms = False
    if hold_aim:  # and a wide beam at most: a pool larger than the light mesh's elements
        objs["Spot"].radiopt.spot_free_direction = False
        objs["Spot"].radiopt.exponent_max = 5.0
    assert bpy.ops.radiopt.optimize() == {"FINISHED"}
    plan = json.loads(scene.radiopt.result_plan)
    spot = next(e for e in plan["lights"] if e["object"] == "Spot")
    assert spot["kind"] == "spot" and spot["strength"] > 0  # the spot is part of the design
    meshes = [o for o in objs.values() if o.type == "MESH"]
    predicted = {o.name: color_attributes.read_corner_colors(o.data) for o in meshes}
    assert bpy.ops.radiopt.apply() == {"FINISHED"}
    scenes.configure_bounces()
    baked = cb.bake_diffuse(meshes, samples=64)
    return {n: float(luminance(predicted[n]).mean() / luminance(baked[n]).mean() - 1.0) for n in predicted}


def test_after_apply_cycles_agrees_with_the_prediction(addon):
    """A converted cos^n spot (power and beam optimized, aim held; the aim's write-back is checked against
    Cycles in test_spot_writeback.py) and the lamp, written back: Cycles' bake after Apply agrees with the
    predicted colours within 5% on every mesh."""
    errors = _cycles_after_apply_errors(addon, hold_aim=True)
    assert max(abs(e) for e in errors.values()) < 0.05, errors


@pytest.mark.cycles_rooms  # the known gap's canary: on one line (pyproject.toml, lines)
@pytest.mark.xfail(strict=True, reason="README, Known limits: a small pool on a light mesh that does not "
                   "follow the optimized light (the default search aims the spot 25° up into a pool on the "
                   "ceiling 0.5 m away; measured: floor −15%, desk −33%, east wall +27% against Cycles)")
def test_after_apply_cycles_agrees_with_the_prediction_for_a_small_pool(addon):
    """The same with the spot's aim free and its beam up to n = 30: the known gap, kept as a test that
    fails the day the light mesh follows the optimized light (strict: it then passes and must be unmarked)."""
    errors = _cycles_after_apply_errors(addon, hold_aim=False)
    assert max(abs(e) for e in errors.values()) < 0.05, errors


def test_apply_leaves_no_node_tree_on_a_light_that_had_none(addon):
    """A cos^n spot needs a light node tree and Blender cannot delete one: where a light has none (Blender
    before 5.1), Apply writes into a copy of the light datablock and Revert puts the untouched original back
    (no default tree left behind). From 5.1 on every light has a default node tree: Apply writes into it and
    Revert makes it the default one again, on the same datablock."""
    from radioptimization_addon.blender import apply as apply_module
    from radioptimization_addon.blender import spot_writeback

    has_default_tree = bpy.app.version >= (5, 1, 0)

    def untouched(data) -> bool:
        if not has_default_tree:
            return data.node_tree is None
        return data.node_tree is not None and not spot_writeback.light_nodes_in_use(data)

    spot = cb.add_light("Spot", "SPOT", (0.5, 0.5, 2.3), 50.0, spot_size=math.radians(60))
    plain = cb.add_light("Plain", "SPOT", (2.5, 0.5, 2.3), 20.0)
    original = spot.data
    assert untouched(original) and untouched(plain.data)
    rec = apply_module.Recorder()
    apply_module.apply_spot(spot, 3.0, 12.0, (0.3, 0.0, -1.0), rec)
    apply_module.set_light_power(plain, 40.0, rec)  # a power alone needs no node tree
    assert spot_writeback.light_nodes_in_use(spot.data)
    assert spot_writeback.read_cosn_spot(spot)[1] == pytest.approx(12.0)
    assert untouched(plain.data) and plain.data.energy == pytest.approx(40.0)
    if has_default_tree:
        assert spot.data == original and len(bpy.data.lights) == 2
    else:
        assert spot.data != original
        assert untouched(original) and original.energy == 50.0 and original.use_fake_user
    # Apply again on top: still at most one copy, and Revert still returns to the original
    apply_module.apply_spot(spot, 4.0, 20.0, (0.0, 0.3, -1.0), rec)
    assert len(bpy.data.lights) == (2 if has_default_tree else 3)
    assert apply_module.revert(rec.steps) == []
    assert spot.data == original and untouched(original) and not original.use_fake_user
    assert original.energy == 50.0 and "Spot (Radioptimization)" not in bpy.data.lights
    assert plain.data.energy == pytest.approx(20.0)
    assert sorted(light.name for light in bpy.data.lights) == sorted([original.name, plain.data.name])
