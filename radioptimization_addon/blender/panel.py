"""The 3D Viewport sidebar tab "Radioptimization": active object's role and bounds, goals, objective
weights, actions, live status and the active object's statistics."""

from __future__ import annotations

import bpy
import numpy as np

from ..engine import light_units
from ..engine.photometry import LUMINOUS_EFFICACY
from ..engine.problem import TASK_PRESETS
from . import presets
from .apply import reflectance_blocker
from .extract import emission_strength_input
from .properties import TERMS, light_exponent, lumens_per_unit, spot_is_cosn
from .session import SESSION

CATEGORY = "Radioptimization"


class _Panel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY


def presets_requirement(name: str) -> str:
    return TASK_PRESETS[name].requirement() if name in TASK_PRESETS else ""


class RADIOPT_UL_goals(bpy.types.UIList):
    bl_idname = "RADIOPT_UL_goals"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.prop(item, "enabled", text="")
        names = item.object_names()
        who = ", ".join(names) if names else "(no objects)"
        if item.target != "OBJECTS" and names:
            who = item.target_text or who  # "Desk — 2 faces, 0.72 m²", "work plane 0.8 m over Floor"
        op = {">=": "≥", "<=": "≤", "=": "="}[item.op]
        row.label(text=f"{item.stat} {item.quantity} {op} {item.value:g} {item.unit} — {who}")
        if item.has_result:
            row.label(text=f"{item.achieved:.4g} {item.unit}", icon="CHECKMARK" if item.satisfied else "ERROR")


def _cached_flux_per_strength(obj) -> float | None:
    """An emissive mesh's flux per unit strength from the last solved model (None before a baseline)."""
    entry = SESSION.cached(bpy.context.scene)
    if entry is None:
        return None
    return next((src.flux_per_strength for src in entry.model.sources if src.name == obj.name), None)


def _power_bounds(col, obj, what: str) -> None:
    """Power bounds in the quantity the light shows (Blender Power W, or emission strength) and, beside
    them, the luminous flux they mean."""
    p = obj.radiopt
    unit = " (W)" if obj.type == "LIGHT" else ""
    sub = col.column(align=True)
    sub.prop(p, "power_min", text=f"{what} Min{unit}")
    sub.prop(p, "power_max", text=f"Max{unit}")
    per = lumens_per_unit(obj, None if obj.type == "LIGHT" else _cached_flux_per_strength(obj))
    if per is not None:
        sub.label(text=f"= {p.power_min * per:,.0f} – {p.power_max * per:,.0f} lm")


def _cosn_flux_bounds(col, obj) -> None:
    """A cos^n spot's power variable is its flux: bounds in lumens, and the Blender Power they mean at
    the spot's beam (P = 2(n+1)Φ)."""
    p = obj.radiopt
    sub = col.column(align=True)
    sub.prop(p, "flux_min_lm", text="Flux Min (lm)")
    sub.prop(p, "flux_max_lm", text="Max (lm)")
    if p.spot_free_exponent:
        lo = light_units.cosn_blender_power(p.power_min, p.exponent_min)
        hi = light_units.cosn_blender_power(p.power_max, p.exponent_max)
        sub.label(text=f"Blender Power {lo:.4g} – {hi:.4g} W (depends on the beam)")
    else:
        n = light_exponent(obj)
        sub.label(text=f"Blender Power {light_units.cosn_blender_power(p.power_min, n):.4g} – "
                       f"{light_units.cosn_blender_power(p.power_max, n):.4g} W")


def design_lines(bscene, obj) -> list[str]:
    """The last optimized design's values for ``obj``, each in the quantity the user sees: a light's
    Blender Power (W) or an emissive mesh's strength with the lumens beside, a cos^n spot's flux in lm,
    the angle a spot's aim turned from the start, its beam angle (and n), a reflectance."""
    rows = [r for r in bscene.radiopt.result if r.object == obj.name]
    exponent = next((r.value for r in rows if r.variable == "exponent"), None)
    lines = []
    for r in rows:
        if r.variable == "power":
            per = lumens_per_unit(obj, None if obj.type == "LIGHT" else _cached_flux_per_strength(obj))
            lm = "" if per is None else f" ({r.value * per:,.0f} lm)"
            if obj.type != "LIGHT":
                lines.append(f"Strength {r.before:.4g} → {r.value:.4g}{lm}")
            elif spot_is_cosn(obj.radiopt):
                n = exponent if exponent is not None else light_exponent(obj)
                lines.append(f"Flux {r.value * (per or 0):,.0f} lm: Blender Power "
                             f"{light_units.cosn_blender_power(r.value, n):.4g} W")
            else:
                lines.append(f"Power {r.before:.4g} → {r.value:.4g} W{lm}")
        elif r.variable == "direction":
            a, b = np.array(r.before_vector[:]), np.array(r.vector[:])
            turned = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), float(a @ b)))
            lines.append(f"Aim turned {turned:.1f}° from the start (at most {r.max:g}°)")
        elif r.variable == "exponent":
            lines.append(f"Beam {light_units.beam_angle_deg(max(r.before, 1.0)):.1f}° → "
                         f"{light_units.beam_angle_deg(max(r.value, 1.0)):.1f}° (n = {r.value:.3g})")
        elif r.variable == "reflectance":
            lines.append(f"Reflectance {r.before:.3g} → {r.value:.3g}")
    return lines


def _design_rows(layout, bscene, obj) -> None:
    lines = design_lines(bscene, obj)
    if lines:
        box = layout.box()
        box.label(text="Optimized design", icon="LIGHT")
        col = box.column(align=True)
        for line in lines:
            col.label(text=line)


class RADIOPT_PT_main(_Panel, bpy.types.Panel):
    bl_idname = "RADIOPT_PT_main"
    bl_label = "Radioptimization"

    def draw(self, context):
        layout = self.layout
        props = context.scene.radiopt
        running = SESSION.running(context.scene.name_full)
        col = layout.column(align=True)
        col.enabled = not running
        col.operator("radiopt.compute_baseline", icon="LIGHT_SUN")
        col.operator("radiopt.optimize", icon="PLAY")
        row = col.row(align=True)
        row.operator("radiopt.apply", icon="CHECKMARK")
        row.operator("radiopt.revert", icon="LOOP_BACK")
        if running:
            layout.operator("radiopt.cancel", icon="CANCEL")
        row = layout.row(align=True)
        row.prop(props, "use_attribute_colors")
        row.prop(props, "show_results_collection")
        layout.operator("radiopt.show_colors", icon="SHADING_SOLID")
        row = layout.row(align=True)
        row.operator("radiopt.import_spec", icon="IMPORT")
        row.operator("radiopt.export_spec", icon="EXPORT")


class RADIOPT_PT_status(_Panel, bpy.types.Panel):
    bl_idname = "RADIOPT_PT_status"
    bl_label = "Status"
    bl_parent_id = "RADIOPT_PT_main"

    def draw(self, context):
        layout = self.layout
        props = context.scene.radiopt
        st = props.status
        box = layout.box()
        if st.running and hasattr(box, "progress"):
            box.progress(factor=st.progress, text=st.message or "Running")
        elif st.message:
            box.label(text=st.message)
        col = box.column(align=True)
        col.label(text=f"Iteration {st.iteration}   Objective {st.objective:.5g}")
        col.label(text=f"Total power {st.total_power:.4g} W ({LUMINOUS_EFFICACY * st.total_power:,.0f} lm)   "
                       f"Elements {st.elements:,}")
        for i, goal in enumerate(props.goals):
            if not goal.enabled or not goal.has_result:
                continue
            op = {">=": "≥", "<=": "≤", "=": "="}[goal.op]
            col.label(text=f"Goal {i + 1}: {goal.achieved:.4g} {op} {goal.value:g} {goal.unit}",
                      icon="CHECKMARK" if goal.satisfied else "ERROR")


class RADIOPT_PT_object(_Panel, bpy.types.Panel):
    bl_idname = "RADIOPT_PT_object"
    bl_label = "Active Object"
    bl_parent_id = "RADIOPT_PT_main"

    @classmethod
    def poll(cls, context):
        return context.active_object is not None

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        obj = context.active_object
        p = obj.radiopt
        layout.label(text=obj.name, icon="OBJECT_DATA")
        layout.prop(p, "include")
        col = layout.column()
        col.active = p.include
        col.prop(p, "role")
        # Power sliders: dragging them updates the colours through the live preview.
        if obj.type == "LIGHT" and hasattr(obj.data, "energy"):
            col.prop(obj.data, "energy", text="Power")
        elif obj.type == "MESH" and p.role == "EMITTER":
            for slot in obj.material_slots:
                socket = emission_strength_input(slot.material)
                if socket is not None and not socket.is_linked:
                    col.prop(socket, "default_value", text=f"Strength ({slot.material.name})")
        if p.role == "EMITTER":
            _power_bounds(col, obj, "Strength" if obj.type != "LIGHT" else "Power")
        elif p.role == "REFLECTOR":
            sub = col.column(align=True)
            sub.prop(p, "reflectance_min", text="Reflectance Min")
            sub.prop(p, "reflectance_max", text="Max")
            blocker = reflectance_blocker(obj) if obj.type == "MESH" else None
            if blocker is not None:
                col.label(text="Cannot be applied: " + blocker, icon="ERROR")
        elif p.role == "SPOT":
            col.prop(p, "spot_free_power")
            if p.spot_free_power:
                if spot_is_cosn(p):
                    _cosn_flux_bounds(col, obj)
                else:
                    _power_bounds(col, obj, "Power")
            col.prop(p, "spot_free_direction")
            col.prop(p, "spot_free_exponent")
            if p.spot_free_exponent:
                sub = col.column(align=True)
                sub.prop(p, "beam_angle_min", text="Beam Angle Min (°)")
                sub.prop(p, "beam_angle_max", text="Max (°)")
                sub.label(text=f"cos^n exponent {p.exponent_max:.3g} – {p.exponent_min:.3g}")
            elif spot_is_cosn(p):
                col.label(text=f"Beam {light_units.beam_angle_deg(light_exponent(obj)):.1f}° (half peak)")
        if obj.type != "LIGHT":
            col.prop(p, "surface_class")
        _design_rows(layout, context.scene, obj)
        if p.has_stats:
            box = layout.box()
            box.label(text="Last result", icon="INFO")
            c = box.column(align=True)
            c.label(text=f"Illuminance avg {p.illuminance_avg:.4g} lx")
            c.label(text=f"  min {p.illuminance_min:.4g}   max {p.illuminance_max:.4g} lx")
            c.label(text=f"Luminance avg {p.luminance_avg:.4g} cd/m²")
            c.label(text=f"Brightness avg {p.brightness_avg:.4g} bril")


class RADIOPT_PT_goals(_Panel, bpy.types.Panel):
    bl_idname = "RADIOPT_PT_goals"
    bl_label = "Goals"
    bl_parent_id = "RADIOPT_PT_main"

    def draw(self, context):
        layout = self.layout
        props = context.scene.radiopt
        row = layout.row()
        row.template_list("RADIOPT_UL_goals", "", props, "goals", props, "goal_index", rows=3)
        col = row.column(align=True)
        col.operator("radiopt.goal_add", icon="ADD", text="")
        col.operator("radiopt.goal_remove", icon="REMOVE", text="")
        col.separator()
        col.operator("radiopt.goal_from_selection", icon="RESTRICT_SELECT_OFF", text="")
        if 0 <= props.goal_index < len(props.goals):
            goal = props.goals[props.goal_index]
            box = layout.box()
            box.prop(goal, "objects")
            box.prop(goal, "collection")
            row = box.row(align=True)
            row.prop(goal, "stat", text="")
            row.prop(goal, "quantity", text="")
            row = box.row(align=True)
            row.prop(goal, "op", text="")
            row.prop(goal, "value", text="")
            row.label(text=goal.unit)
            box.prop(goal, "target")
            if goal.target == "FACES":
                sub = box.column(align=True)
                row = sub.row(align=True)
                row.prop(goal, "facing")
                if goal.facing != "ANY":
                    row.prop(goal, "within_deg", text="±°")
                sub.prop(goal, "material")
                sub.prop(goal, "face_attribute")
                sub.operator("radiopt.goal_use_selected_faces", icon="FACESEL")
            elif goal.target == "WORK_PLANE":
                sub = box.column(align=True)
                sub.prop(goal, "plane_height")
                sub.prop(goal, "plane_margin")
                sub.prop(goal, "plane_spacing", text="Spacing (0: EN 12464-1)")
                sub.operator("radiopt.show_work_planes", icon="MESH_GRID")
            if goal.target != "OBJECTS" and goal.target_text:
                box.label(text=goal.target_text, icon="INFO")
            if goal.preset != "NONE":
                box.label(text=presets_requirement(goal.preset))
        layout.operator_menu_enum("radiopt.goal_add_preset", "preset", text="Add EN 12464-1 Task Preset",
                                  icon="PRESET")


class RADIOPT_PT_objective(_Panel, bpy.types.Panel):
    bl_idname = "RADIOPT_PT_objective"
    bl_label = "Objective"
    bl_parent_id = "RADIOPT_PT_main"

    def draw(self, context):
        layout = self.layout
        obj = context.scene.radiopt.objective
        presets.draw_presets(layout, context.scene)
        col = layout.column(align=True)
        for ident, label, _sense, _desc in TERMS:
            row = col.row(align=True)
            row.prop(obj, f"{ident}_weight", text=label, slider=True)
            row.prop(obj, f"{ident}_sense", text="")


class RADIOPT_PT_settings(_Panel, bpy.types.Panel):
    bl_idname = "RADIOPT_PT_settings"
    bl_label = "Settings"
    bl_parent_id = "RADIOPT_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        props = context.scene.radiopt
        col = layout.column(heading="Meshing")
        col.prop(props, "max_element_size")
        col.prop(props, "rays_per_side")
        col.prop(props, "final_quality")
        col.prop(props, "refine_error")
        col = layout.column(heading="Bake")
        col.prop(props, "bake_mesh")
        sub = col.column()
        sub.active = props.bake_mesh == "BAKE_COPY"
        sub.prop(props, "bake_max_error")
        col.prop(props, "bake_attribute")
        col.prop(props, "bake_display")
        col.operator("radiopt.use_bake_copies", icon="MOD_REMESH")
        col = layout.column(heading="Optimizer")
        col.prop(props, "method")
        col.prop(props, "max_iterations")
        col.prop(props, "multi_start")
        col.prop(props, "recast_sides")
        col.prop(props, "normalize_terms")
        col.prop(props, "seed")
        layout.operator("radiopt.clear_results", icon="TRASH")


CLASSES = (
    RADIOPT_UL_goals,
    RADIOPT_PT_main,
    RADIOPT_PT_status,
    RADIOPT_PT_object,
    RADIOPT_PT_goals,
    RADIOPT_PT_objective,
    RADIOPT_PT_settings,
)
