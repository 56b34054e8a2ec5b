"""The add-on registers and unregisters cleanly (twice), and its properties survive save and load."""

import sys
from pathlib import Path

import pytest

pytest.importorskip("bpy")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import addon_scenes as scenes  # noqa: E402
import bpy  # noqa: E402
import cycles_bake as cb  # noqa: E402

import radioptimization_addon  # noqa: E402
from radioptimization_addon.blender import live_preview, preferences  # noqa: E402

pytestmark = pytest.mark.bpy
addon = scenes.addon  # fixture

OPERATORS = ("compute_baseline", "optimize", "cancel", "apply", "revert", "goal_add", "goal_remove",
             "goal_from_selection", "show_colors", "clear_results")
PANELS = ("RADIOPT_PT_main", "RADIOPT_PT_status", "RADIOPT_PT_object", "RADIOPT_PT_goals", "RADIOPT_PT_objective",
          "RADIOPT_PT_settings")


def _registered() -> dict:
    return {
        "scene_prop": hasattr(bpy.types.Scene, "radiopt"),
        "object_prop": hasattr(bpy.types.Object, "radiopt"),
        "operators": [hasattr(bpy.types, f"RADIOPT_OT_{name}") for name in OPERATORS],
        "panels": [hasattr(bpy.types, p) for p in PANELS],
        "list": hasattr(bpy.types, "RADIOPT_UL_goals"),
        "prefs": preferences.RADIOPT_AP_preferences.is_registered,
        "handler": live_preview.on_depsgraph_update in bpy.app.handlers.depsgraph_update_post,
        "load_handler": live_preview.on_load in bpy.app.handlers.load_post,
    }


def test_register_unregister_twice():
    cb.reset_scene()
    for _ in range(2):
        radioptimization_addon.register()
        state = _registered()
        assert state["scene_prop"] and state["object_prop"] and state["list"] and state["prefs"]
        assert all(state["operators"]) and all(state["panels"])
        assert state["handler"] and state["load_handler"]
        assert bpy.context.scene.radiopt.objective.power_weight == 1.0
        assert bpy.ops.radiopt.goal_add() == {"FINISHED"}
        radioptimization_addon.unregister()
        state = _registered()
        assert not state["scene_prop"] and not state["object_prop"] and not state["list"] and not state["prefs"]
        assert not any(state["operators"]) and not any(state["panels"])
        assert not state["handler"] and not state["load_handler"]
    assert bpy.app.handlers.depsgraph_update_post.count(live_preview.on_depsgraph_update) == 0


def test_preferences_id_is_the_top_package():
    assert preferences.ADDON_ID == "radioptimization_addon"
    assert preferences.RADIOPT_AP_preferences.bl_idname == radioptimization_addon.__name__


def test_properties_round_trip_through_save_and_load(addon, tmp_path):
    scene = addon
    objs = scenes.build_room(cuts=1)
    lamp = cb.add_light("Lamp", "POINT", (1.5, 1.5, 2.2), 100.0)
    spot = cb.add_light("Spot", "SPOT", (0.5, 0.5, 2.4), 200.0)
    desks = bpy.data.collections.new("Desks")
    scene.collection.children.link(desks)

    lamp.radiopt.role = "EMITTER"
    lamp.radiopt.power_min, lamp.radiopt.power_max = 5.0, 750.0
    spot.radiopt.role = "SPOT"
    spot.radiopt.spot_free_direction = False
    spot.radiopt.spot_free_exponent = True
    spot.radiopt.exponent_min, spot.radiopt.exponent_max = 2.0, 80.0
    spot.radiopt.spot_free_power = False
    west = objs["West"].radiopt
    west.role = "REFLECTOR"
    west.reflectance_min, west.reflectance_max = 0.2, 0.6
    west.surface_class = "WALL"
    objs["Ceiling"].radiopt.include = False
    objs["Floor"].radiopt.surface_class = "EXCLUDED"

    props = scene.radiopt
    obj = props.objective
    obj.power_weight, obj.clear_weight, obj.clear_sense = 0.5, 2.0, "MIN"
    obj.private_weight, obj.non_uniform_sense = 1.25, "MIN"
    g = scenes.add_goal(scene, ["Desk", "Floor"], quantity="luminance", stat="avg", op="<=", value=42.5)
    g.collection = desks
    g.enabled = False
    scenes.add_goal(scene, "Desk", quantity="brightness", stat="max", op="=", value=7.0)
    props.goal_index = 1
    props.max_element_size, props.rays_per_side = 0.3, 96
    props.method, props.max_iterations, props.multi_start, props.seed = "slsqp", 77, 3, 11
    props.show_results_collection, props.use_attribute_colors = True, False
    props.backup = '{"version": 1, "steps": []}'
    props.result_plan = '{"version": 1, "lights": [], "reflectors": []}'

    path = tmp_path / "roundtrip.blend"
    assert bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True) == {"FINISHED"}
    cb.reset_scene()  # make sure nothing survives in memory
    assert bpy.data.objects.get("Lamp") is None
    assert bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False, use_scripts=False) == {"FINISHED"}

    scene = bpy.context.scene
    lamp, spot = bpy.data.objects["Lamp"], bpy.data.objects["Spot"]
    assert (lamp.radiopt.role, lamp.radiopt.power_min, lamp.radiopt.power_max) == ("EMITTER", 5.0, 750.0)
    s = spot.radiopt
    assert (s.role, s.spot_free_direction, s.spot_free_exponent, s.spot_free_power) == ("SPOT", False, True, False)
    assert (s.exponent_min, s.exponent_max) == (2.0, 80.0)
    w = bpy.data.objects["West"].radiopt
    assert (w.role, w.surface_class) == ("REFLECTOR", "WALL")
    assert (w.reflectance_min, w.reflectance_max) == pytest.approx((0.2, 0.6))
    assert bpy.data.objects["Ceiling"].radiopt.include is False
    assert bpy.data.objects["Floor"].radiopt.surface_class == "EXCLUDED"
    props = scene.radiopt
    obj = props.objective
    assert (obj.power_weight, obj.clear_weight, obj.clear_sense) == (0.5, 2.0, "MIN")
    assert (obj.private_weight, obj.non_uniform_sense, obj.energy_weight) == (1.25, "MIN", 0.0)
    assert len(props.goals) == 2 and props.goal_index == 1
    g0, g1 = props.goals
    assert (g0.objects, g0.quantity, g0.stat, g0.op, g0.value, g0.enabled) == \
        ("Desk, Floor", "luminance", "avg", "<=", 42.5, False)
    assert g0.collection is not None and g0.collection.name == "Desks"
    assert g0.unit == "cd/m²"
    assert (g1.objects, g1.quantity, g1.stat, g1.op, g1.value) == ("Desk", "brightness", "max", "=", 7.0)
    assert props.max_element_size == pytest.approx(0.3) and props.rays_per_side == 96
    assert (props.method, props.max_iterations, props.multi_start, props.seed) == ("slsqp", 77, 3, 11)
    assert (props.show_results_collection, props.use_attribute_colors) == (True, False)
    assert props.backup == '{"version": 1, "steps": []}'
    assert props.result_plan.startswith('{"version": 1')


class _Layout:
    """Stands in for a UILayout: checks every property and operator the panels name."""

    def __init__(self, log):
        self.log = log
        self.enabled = self.active = self.use_property_split = self.use_property_decorate = True

    def _child(self, *args, **kwargs):
        return _Layout(self.log)

    row = column = box = split = _child

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, f"{type(data).__name__} has no property '{name}'"
        self.log.append(("prop", name))

    def operator(self, idname, **kwargs):
        module, _, name = idname.partition(".")
        assert hasattr(getattr(bpy.ops, module), name), f"no operator {idname}"
        self.log.append(("operator", idname))
        return type("OperatorProperties", (), {})()

    def operator_menu_enum(self, idname, prop, **kwargs):
        self.operator(idname)
        module, _, name = idname.partition(".")
        assert prop in getattr(getattr(bpy.ops, module), name).get_rna_type().properties, f"{idname} has no {prop}"

    def template_list(self, list_type, list_id, data, prop, active_data, active_prop, **kwargs):
        assert hasattr(bpy.types, list_type)
        assert prop in data.bl_rna.properties and active_prop in active_data.bl_rna.properties
        self.log.append(("list", prop))

    def label(self, **kwargs):
        self.log.append(("label", kwargs.get("text", "")))

    def separator(self, **kwargs):
        pass

    def progress(self, **kwargs):
        self.log.append(("progress", kwargs.get("text", "")))


def test_panels_draw(addon):
    from radioptimization_addon.blender import panel

    scene = addon
    objs = scenes.build_room(cuts=1)
    lamp = cb.add_light("Lamp", "POINT", (1.5, 1.5, 2.0), 100.0)
    scenes.add_goal(scene, ["Desk"], value=100.0)
    assert bpy.ops.radiopt.compute_baseline() == {"FINISHED"}
    lamp.radiopt.role = "EMITTER"
    spot = cb.add_light("Spot", "SPOT", (0.5, 0.5, 2.3), 50.0)
    spot.radiopt.spot_free_exponent = True
    log = []
    goal = scene.radiopt.goals[0]
    for k, (obj, role) in enumerate(((lamp, "EMITTER"), (objs["West"], "REFLECTOR"), (objs["Desk"], "NONE"),
                                     (spot, "SPOT"))):
        goal.target = ("OBJECTS", "FACES", "WORK_PLANE", "FACES")[k]  # each target's rows drawn once
        goal.facing = "UP"
        goal.preset = "office_writing"
        obj.radiopt.role = role
        bpy.context.view_layer.objects.active = obj
        for cls in panel.CLASSES:
            if not issubclass(cls, bpy.types.Panel):
                continue
            if hasattr(cls, "poll") and not cls.poll(bpy.context):
                continue
            fake = type("P", (), {"layout": _Layout(log)})()
            cls.draw(fake, bpy.context)
        item = scene.radiopt.goals[0]
        panel.RADIOPT_UL_goals.draw_item(None, bpy.context, _Layout(log), scene.radiopt, item, 0, scene.radiopt,
                                         "goal_index")
    labels = " | ".join(text for kind, text in log if kind == "label")
    assert "Illuminance avg" in labels and "lx" in labels and "bril" in labels and "cd/m²" in labels
    assert "Goal 1:" in labels and "Total power" in labels
    assert "= 0 – 683,000 lm" in labels  # the lamp's Power bounds 0–1000 W (white) in lumens beside
    assert "Blender Power" in labels and "cos^n exponent" in labels
    assert "Privacy: bright but uneven light" in labels  # each impression preset explained
    ops = {name for kind, name in log if kind == "operator"}
    assert {"radiopt.compute_baseline", "radiopt.optimize", "radiopt.apply", "radiopt.revert",
            "radiopt.goal_add", "radiopt.goal_remove", "radiopt.goal_from_selection",
            "radiopt.impression_preset", "radiopt.goal_use_selected_faces", "radiopt.show_work_planes",
            "radiopt.goal_add_preset"} <= ops
    assert "Desk — 4 faces, 1 m²" in labels and "EN 12464-1 Table 5.26 ref. 5.26.2" in labels
    props = {name for kind, name in log if kind == "prop"}
    assert {"role", "power_min", "reflectance_max", "energy", "objects", "value", "power_weight",
            "max_element_size", "flux_min_lm", "flux_max_lm", "beam_angle_min", "beam_angle_max", "target",
            "facing", "within_deg", "material", "face_attribute", "plane_height", "plane_margin",
            "plane_spacing"} <= props


def test_impression_presets_set_the_weights_in_one_click(addon):
    from radioptimization_addon.blender import presets
    from radioptimization_addon.blender.problem_properties import objective_terms
    from radioptimization_addon.engine.problem import IMPRESSION_PRESETS

    scene = addon
    scene.radiopt.objective.energy_weight = 2.0  # a hand-set weight the preset replaces
    for name, (terms, _line) in IMPRESSION_PRESETS.items():
        assert bpy.ops.radiopt.impression_preset(preset=name) == {"FINISHED"}
        assert tuple(objective_terms(scene)) == terms
        assert presets.active_preset(scene) == name
    assert [t.term for t in IMPRESSION_PRESETS["private"][0]] == ["power", "private"]
    scene.radiopt.objective.brightness_weight = 0.5
    assert presets.active_preset(scene) is None


def test_goal_list_operators(addon):
    scene = addon
    objs = scenes.build_room(cuts=1)
    for o in bpy.context.scene.objects:
        o.select_set(False)
    objs["Desk"].select_set(True)
    objs["Floor"].select_set(True)
    assert bpy.ops.radiopt.goal_add() == {"FINISHED"}
    goals = scene.radiopt.goals
    assert sorted(goals[0].object_names()) == ["Desk", "Floor"] and scene.radiopt.goal_index == 0
    objs["Floor"].select_set(False)
    assert bpy.ops.radiopt.goal_add() == {"FINISHED"}
    assert goals[1].objects == "Desk" and scene.radiopt.goal_index == 1
    objs["West"].select_set(True)
    assert bpy.ops.radiopt.goal_from_selection() == {"FINISHED"}
    assert sorted(goals[1].object_names()) == ["Desk", "West"]
    col = bpy.data.collections.new("Walls")
    col.objects.link(objs["North"])
    goals[1].collection = col
    assert goals[1].object_names()[-1] == "North"
    assert bpy.ops.radiopt.goal_remove() == {"FINISHED"}
    assert len(goals) == 1 and scene.radiopt.goal_index == 0
    assert bpy.ops.radiopt.goal_remove() == {"FINISHED"}
    with pytest.raises(RuntimeError, match="poll"):
        bpy.ops.radiopt.goal_remove()


def test_every_stored_enum_item_keeps_its_number(addon):
    """Each enum of the add-on's property groups stores the number STORED_NUMBERS gives its identifier
    (not its position), and every enum with items is listed there: inserting an item cannot make a
    saved file read back as a neighbour."""
    from radioptimization_addon.blender import properties

    seen = set()
    for group in properties.CLASSES:
        for prop in group.bl_rna.properties:
            if prop.type != "ENUM" or prop.identifier == "rna_type":
                continue
            key = "sense" if prop.identifier.endswith("_sense") else prop.identifier
            seen.add(key)
            assert key in properties.STORED_NUMBERS, f"{group.__name__}.{prop.identifier}"
            order = properties.STORED_NUMBERS[key]
            assert {i.identifier: i.value for i in prop.enum_items} == {
                i.identifier: order.index(i.identifier) for i in prop.enum_items}
    assert seen == set(properties.STORED_NUMBERS)


def test_a_saved_ratio_goal_reads_back_by_number(addon, tmp_path):
    """A file stores the goal's stat as its number: 'ratio' comes back as 'ratio' after save and load."""
    cb.reset_scene()
    goal = bpy.context.scene.radiopt.goals.add()
    goal.stat, goal.op, goal.value = "ratio", "<=", 5.0
    path = str(tmp_path / "goal.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    goal = bpy.context.scene.radiopt.goals[0]
    assert (goal.stat, goal.op, goal.value) == ("ratio", "<=", 5.0)
