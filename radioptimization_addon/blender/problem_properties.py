"""The panel's properties ⇄ the design problem (engine/problem.py), both directions, in this one file.

- ``problem_from_scene``: the objects' roles and bounds, the objective weights, the goals (a disabled
  one too, marked ``enabled=False``: it is exported and the run ignores it), the meshing and optimizer
  settings → a validated DesignProblem (the same the headless CLI reads from a spec file). A goal
  row's target (whole objects, faces, work plane; blender/targets.py) maps to the problem's ``faces``
  / ``work_plane``, its preset to ``preset``. Mistakes only the panel can make (a role on an object of
  the wrong type, Include off, a goal naming a deleted object) are named in the panel's words;
  everything else is the problem's own validation.
- ``problem_to_scene``: a DesignProblem (from a spec file) → the properties, so a scripted study opens
  ready in the panel.

Units: powers are what the user types in Blender (light power in W, emission strength of an emissive
mesh; for a spot whose direction or exponent is free, the spot's flux Φ in W, design.md §2); the
element size is in scene units (the problem's in metres). Include and Surface Class map to the
problem's ``objects`` (ObjectSetting). ``panel_words`` turns the problem's JSON paths in messages into
the panel's words (object, role, field).
"""

from __future__ import annotations

import re

import bpy
import numpy as np

from ..engine.errors import InputError
from ..engine.problem import (
    EXPONENT_DEFAULT_MAX,
    EXPONENT_MIN,
    REFLECTANCE_MAX,
    TERMS,
    BakeOptions,
    DesignGoal,
    DesignProblem,
    FreeVariable,
    ObjectiveTerm,
    ObjectSetting,
    OptimizerOptions,
    bounds_ordered,
    checked_settings,
)
from .apply import reflectance_blocker
from .extract import MESH_LIKE
from .properties import spot_is_cosn
from .targets import faces_of, set_target, work_plane_of

ROLE_LABELS = {"EMITTER": "Free Emitter", "REFLECTOR": "Free Reflector", "SPOT": "Spotlight"}


def ensure_registered() -> None:
    if not hasattr(bpy.types.Scene, "radiopt"):
        from .. import register

        register()


# ------------------------------------------------------------------------------ properties -> problem


def _kind(obj) -> str:
    if obj.type == "LIGHT":
        return f"{obj.data.type.lower()} light"
    return "mesh" if obj.type == "MESH" else obj.type.lower() + " object"


def _bounds(name, what, lo, hi):
    if not bounds_ordered(lo, hi):
        why = "is larger than" if lo > hi else "equals"
        raise InputError(f"'{name}': min {what} {lo:g} {why} max {what} {hi:g}")


def _at_most(value: float, limit: float) -> float:
    """A FloatProperty holds float32, so the panel's largest reflectance, 0.98, reads back as 0.98000002:
    a value that is the limit in float32 is the limit."""
    return limit if np.float32(value) == np.float32(limit) else value


def _free(name: str, variable: str, lo=None, hi=None, index: int = 0) -> FreeVariable:
    try:
        return FreeVariable.checked(name, variable, lo, hi, path=f"free[{index}]")
    except InputError as exc:  # the problem names the JSON path; the panel names the object and field
        raise InputError(panel_words(str(exc), [FreeVariable(name, variable)] * (index + 1))) from None


# ------------------------------------------------------------------------------- messages in panel words

# The panel's name of a free variable's bound (the JSON key ``min``/``max``); an exponent's max is the
# narrowest beam angle.
_FIELD_WORDS = {
    ("power", "min"): "Power Min", ("power", "max"): "Power Max",
    ("reflectance", "min"): "Reflectance Min", ("reflectance", "max"): "Reflectance Max",
    ("exponent", "min"): "Beam Angle Max", ("exponent", "max"): "Beam Angle Min",
    ("direction", "max"): "largest turn", ("direction", "min"): "direction",
}
_SETTING_WORDS = {"max_element_size": "Max Element Size", "rays_per_side": "Rays per Side", "seed": "Seed",
                  "final_quality": "Final Quality", "refine_error": "Refinement Bound",
                  "method": "Method", "max_iterations": "Max Iterations", "multi_start": "Starts",
                  "recast_sides": "Recast Sides", "normalize_terms": "Relative Weights",
                  "max_elements": "Element Limit (preferences)",
                  "threads": "Threads (preferences)"}
_PATH = re.compile(r"\b(free|constraints|goals)\[(\d+)\](?:\.(\w+))?|\b(settings|optimizer)\.(\w+)")


def _role_of(name: str, variable: str) -> str:
    obj = bpy.data.objects.get(name)
    role = ROLE_LABELS.get(obj.radiopt.role) if obj is not None else None
    return role or {"reflectance": "Free Reflector", "direction": "Spotlight", "exponent": "Spotlight"}.get(
        variable, "Free Emitter")


def panel_words(text: str, free, goal_rows=None, terms=()) -> str:
    """A message of the design problem (JSON paths: ``free[6].max``, ``constraints[0].value``,
    ``goals[1].weight``, ``settings.seed``) in the panel's words: the object, its role and the field
    ("'Wall_North' (Free Reflector, Reflectance Max)"), "Goal 2", "Objective term 'clear'", "Settings:
    Seed". ``free``: the problem's free variables; ``goal_rows``: the panel row of each goal."""
    def word(m):
        kind, index, key, section, setting = m.groups()
        if section:
            return f"Settings: {_SETTING_WORDS.get(setting, setting)}"
        i = int(index)
        if kind == "free" and i < len(free):
            f = free[i]
            field = _FIELD_WORDS.get((f.variable, key), key)
            if f.variable == "power" and key in ("min", "max"):
                obj = bpy.data.objects.get(f.object)
                if obj is not None and obj.type != "LIGHT":
                    field = f"Strength {key.capitalize()}"
                elif obj is not None and spot_is_cosn(obj.radiopt):
                    field = f"Flux {key.capitalize()}"
            role = _role_of(f.object, f.variable)
            return f"'{f.object}' ({role}{', ' + field if field else ''})"
        if kind == "constraints":
            row = goal_rows[i] if goal_rows is not None and i < len(goal_rows) else i
            return f"Goal {row + 1}" + (f" ({key.capitalize()})" if key else "")
        if kind == "goals":
            term = terms[i].term if i < len(terms) else str(i)
            return f"Objective term '{term}'" + (f" ({key})" if key else "")
        return m.group(0)

    return _PATH.sub(word, text)


def free_variables(bscene, engine_scene) -> list[FreeVariable]:
    """The free variables from the objects' roles; wrong object types raise InputError."""
    meshes = {m.name: m for m in engine_scene.meshes}
    free: list[FreeVariable] = []

    def add(name, variable, lo=None, hi=None):
        free.append(_free(name, variable, lo, hi, len(free)))

    for obj in sorted(bscene.objects, key=lambda o: o.name):
        p = obj.radiopt
        if p.role == "NONE":
            continue
        label = ROLE_LABELS[p.role]
        if not p.include:
            raise InputError(f"'{obj.name}' is a {label} but Include is off: turn Include on or set its role to None")
        light_type = obj.data.type if obj.type == "LIGHT" else None
        if p.role == "EMITTER":
            if obj.type == "LIGHT":
                if light_type == "SUN":
                    raise InputError(f"'{obj.name}': sun lights are not modelled, so it cannot be a Free Emitter")
            elif obj.type in MESH_LIKE:
                mesh = meshes.get(obj.name)
                if mesh is None:
                    raise InputError(f"'{obj.name}' is a Free Emitter but is not part of the scene "
                                     "(hidden from render?)")
                if not mesh.is_emissive:
                    raise InputError(f"'{obj.name}' is a Free Emitter but its material emits no light: give it an "
                                     "emission colour and strength, or choose Free Reflector")
            else:
                raise InputError(f"'{obj.name}' is a {obj.type.lower()}: a Free Emitter must be a light or an "
                                 "emissive mesh")
            _bounds(obj.name, "power", p.power_min, p.power_max)
            add(obj.name, "power", p.power_min, p.power_max)
        elif p.role == "REFLECTOR":
            if obj.type not in MESH_LIKE:
                raise InputError(f"'{obj.name}' is a {_kind(obj)}: a Free Reflector must be a mesh object")
            if obj.name not in meshes:
                raise InputError(f"'{obj.name}' is a Free Reflector but is not part of the scene (hidden from render?)")
            blocker = reflectance_blocker(obj)
            if blocker is not None:
                raise InputError(f"'{obj.name}' is a Free Reflector but {blocker}: use a plain base colour (or an "
                                 "RGB node), or set its role to None")
            lo, hi = (_at_most(v, REFLECTANCE_MAX) for v in (p.reflectance_min, p.reflectance_max))
            _bounds(obj.name, "reflectance", lo, hi)
            add(obj.name, "reflectance", lo, hi)
        elif p.role == "SPOT":
            if light_type != "SPOT":
                raise InputError(f"'{obj.name}' is a {_kind(obj)}: the Spotlight role needs a spot light")
            if not (p.spot_free_power or p.spot_free_direction or p.spot_free_exponent):
                raise InputError(f"'{obj.name}': a Spotlight needs at least one of power, direction or beam "
                                 "width free")
            if p.spot_free_power:
                _bounds(obj.name, "power", p.power_min, p.power_max)
                add(obj.name, "power", p.power_min, p.power_max)
            if p.spot_free_direction:
                add(obj.name, "direction")
            if p.spot_free_exponent:
                _bounds(obj.name, "exponent", p.exponent_min, p.exponent_max)
                add(obj.name, "exponent", p.exponent_min, p.exponent_max)
    return free


def design_goals(bscene, engine_scene) -> tuple[list[DesignGoal], list[int]]:
    """The goals and, for each, its row in the panel's list. An enabled goal naming a missing object
    raises InputError; a disabled goal is kept as it is (the run ignores it), except one that names no
    objects, which a goal cannot state: it is left out."""
    meshes = {m.name for m in engine_scene.meshes}
    unit_scale = float(bscene.unit_settings.scale_length or 1.0)
    out, rows = [], []
    for i, goal in enumerate(bscene.radiopt.goals):
        names = goal.object_names()
        if not goal.enabled and not names:
            continue
        if goal.enabled and not names:
            raise InputError(f"Goal {i + 1}: names no objects (type names, or pick a collection)")
        for name in names if goal.enabled else ():
            obj = bpy.data.objects.get(name)
            if obj is None:
                raise InputError(f"Goal {i + 1}: no object named '{name}' (deleted or renamed?)")
            if name not in meshes:
                why = "is not a mesh" if obj.type not in MESH_LIKE else "is not part of the model (Include off, " \
                      "hidden from render, or not in this scene)"
                raise InputError(f"Goal {i + 1}: '{name}' {why}")
        plane = work_plane_of(goal, names, unit_scale)
        out.append(DesignGoal.checked(None if plane is not None else names, goal.quantity, goal.stat, goal.op,
                                      float(goal.value), enabled=bool(goal.enabled), faces=faces_of(goal),
                                      work_plane=plane, preset=None if goal.preset == "NONE" else goal.preset,
                                      path=f"constraints[{len(out)}]"))
        rows.append(i)
    return out, rows


def objective_terms(bscene) -> list[ObjectiveTerm]:
    obj = bscene.radiopt.objective
    out = []
    for term in TERMS:
        w = float(getattr(obj, f"{term}_weight"))
        if w > 0:
            out.append(ObjectiveTerm.checked(term, getattr(obj, f"{term}_sense").lower(), w,
                                             path=f"goals[{len(out)}]"))
    return out


def object_settings(bscene) -> list[ObjectSetting]:
    """Include and Surface Class of every object whose settings are not the defaults (by name)."""
    out = []
    for obj in sorted(bscene.objects, key=lambda o: o.name):
        p = obj.radiopt
        setting = ObjectSetting(obj.name, bool(p.include), p.surface_class.lower())
        if not setting.is_default:
            out.append(setting)
    return out


def problem_from_scene(bscene, engine_scene) -> tuple[DesignProblem, list[int]]:
    """The design problem the scene's properties describe, and the panel row of each of its goals."""
    props = bscene.radiopt
    goals, rows = design_goals(bscene, engine_scene)
    metres = float(props.max_element_size) * float(bscene.unit_settings.scale_length or 1.0)
    options = {"method": props.method, "max_iterations": int(props.max_iterations),
               "multi_start": int(props.multi_start), "normalize_terms": bool(props.normalize_terms),
               "recast_sides": int(props.recast_sides)}
    problem = DesignProblem(
        free=tuple(free_variables(bscene, engine_scene)),
        terms=tuple(objective_terms(bscene)),
        goals=tuple(goals),
        settings=checked_settings({"max_element_size": metres, "rays_per_side": int(props.rays_per_side),
                                   "seed": int(props.seed), "final_quality": bool(props.final_quality),
                                   "refine_error": float(props.refine_error)}),
        optimizer=OptimizerOptions.checked(options),
        optimizer_given=frozenset(options),
        objects=tuple(object_settings(bscene)),
        bake=BakeOptions.checked({"mesh": props.bake_mesh.lower(), "max_error": float(props.bake_max_error),
                                  "attribute": props.bake_attribute.lower(), "display": bool(props.bake_display)}),
        sections_given=frozenset({"free", "goals", "constraints", "bake"}),
    )
    return problem, rows


def check_applicable(problem: DesignProblem, where: str = "free") -> None:
    """Every free reflectance of ``problem`` can be applied (its base colours are values, not textures);
    for a spec file's variables, named by JSON path."""
    for i, f in enumerate(problem.free):
        obj = bpy.data.objects.get(f.object)
        if f.variable == "reflectance" and obj is not None and (blocker := reflectance_blocker(obj)) is not None:
            raise InputError(f"{where}[{i}]: '{f.object}': {blocker}; a free reflectance needs plain base colours")


# ------------------------------------------------------------------------------ problem -> properties


def object_settings_to_scene(bscene, settings, reset_others: bool = False, where: str = "objects") -> None:
    """Write Include and Surface Class of the named objects (``ObjectSetting``s); with ``reset_others``
    every other object of the scene gets the defaults (Include on, Auto). Names are checked first, so a
    bad name changes nothing."""
    for i, s in enumerate(settings):
        if bpy.data.objects.get(s.object) is None:
            raise InputError(f"{where}[{i}].object: no object named '{s.object}'")
    named = {s.object: s for s in settings}
    targets = list(bscene.objects) if reset_others else [bpy.data.objects[n] for n in named]
    for obj in targets:
        s = named.get(obj.name, ObjectSetting(obj.name))
        obj.radiopt.include = s.include
        obj.radiopt.surface_class = s.surface_class.upper()


def problem_to_scene(bscene, problem: DesignProblem) -> None:
    """Write a problem into ``bscene.radiopt`` and the objects' ``radiopt`` roles. Objects not named in
    ``free`` keep their role; the objective weights and goals are replaced; Include and Surface Class
    are written for the objects the problem names (for every object when the spec has an ``objects``
    section: those it does not name get the defaults)."""
    object_settings_to_scene(bscene, problem.objects, reset_others="objects" in problem.sections_given)
    props = bscene.radiopt
    by_object: dict[str, dict[str, FreeVariable]] = {}
    for f in problem.free:
        by_object.setdefault(f.object, {})[f.variable] = f
    for name, variables in by_object.items():
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise InputError(f"free: no object named '{name}'")
        p = obj.radiopt
        is_spot = obj.type == "LIGHT" and obj.data.type == "SPOT"
        if "reflectance" in variables:
            f = variables["reflectance"]
            p.role = "REFLECTOR"
            p.reflectance_min = 0.0 if f.min is None else f.min
            p.reflectance_max = REFLECTANCE_MAX if f.max is None else f.max
        elif is_spot and ({"direction", "exponent"} & set(variables) or "power" in variables):
            p.role = "SPOT"
            p.spot_free_power = "power" in variables
            p.spot_free_direction = "direction" in variables
            p.spot_free_exponent = "exponent" in variables
            if "exponent" in variables:
                f = variables["exponent"]
                p.exponent_min = EXPONENT_MIN if f.min is None else f.min
                p.exponent_max = EXPONENT_DEFAULT_MAX if f.max is None else f.max
        else:
            p.role = "EMITTER"
        if "power" in variables:
            f = variables["power"]
            p.power_min = 0.0 if f.min is None else f.min
            if f.max is not None:
                p.power_max = f.max
    weights = props.objective
    for term in TERMS:
        setattr(weights, f"{term}_weight", 0.0)
    for t in problem.terms:
        setattr(weights, f"{t.term}_weight", t.weight)
        setattr(weights, f"{t.term}_sense", t.sense.upper())
    props.goals.clear()
    scale = float(bscene.unit_settings.scale_length or 1.0)
    for g in problem.goals:
        row = props.goals.add()
        row.objects = ", ".join(g.objects)
        row.quantity, row.stat, row.op, row.value, row.enabled = g.quantity, g.stat, g.op, g.value, g.enabled
        set_target(row, g, scale)
    settings = problem.settings
    if "max_element_size" in settings:
        props.max_element_size = settings["max_element_size"] / scale
    if "rays_per_side" in settings:
        props.rays_per_side = settings["rays_per_side"]
    if "seed" in settings:
        props.seed = settings["seed"]
    if "final_quality" in settings:
        props.final_quality = settings["final_quality"]
    if "refine_error" in settings:
        props.refine_error = settings["refine_error"]
    if "bake" in problem.sections_given:
        bake = problem.bake
        props.bake_mesh, props.bake_max_error = bake.mesh.upper(), bake.max_error
        props.bake_attribute, props.bake_display = bake.attribute.upper(), bake.display
    options = problem.optimizer
    props.method = options.method
    props.max_iterations = options.max_iterations
    props.multi_start = options.multi_start
    props.recast_sides = options.recast_sides
    props.normalize_terms = options.normalize_terms
