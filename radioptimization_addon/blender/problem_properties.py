"""The panel's properties ⇄ the design problem (engine/problem.py), both directions, in this one file.

- ``problem_from_scene``: the objects' roles and bounds, the objective weights, the enabled goals, the
  meshing and optimizer settings → a validated DesignProblem (the same the headless CLI reads from a
  spec file). Mistakes only the panel can make (a role on an object of the wrong type, Include off, a
  goal naming a deleted object) are named in the panel's words; everything else is the problem's own
  validation.
- ``problem_to_scene``: a DesignProblem (from a spec file) → the properties, so a scripted study opens
  ready in the panel.

Units: powers are what the user types in Blender (light power in W, emission strength of an emissive
mesh; for a spot whose direction or exponent is free, the spot's flux Φ in W, design.md §2); the
element size is in scene units (the problem's in metres).
"""

from __future__ import annotations

import bpy
import numpy as np

from ..engine.errors import InputError
from ..engine.problem import (
    EXPONENT_DEFAULT_MAX,
    EXPONENT_MIN,
    REFLECTANCE_MAX,
    TERMS,
    DesignGoal,
    DesignProblem,
    FreeVariable,
    ObjectiveTerm,
    OptimizerOptions,
    bounds_ordered,
    checked_settings,
)
from .extract import MESH_LIKE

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
    return FreeVariable.checked(name, variable, lo, hi, path=f"free[{index}]")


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
    """The enabled goals and, for each, its row in the panel's list; missing objects raise InputError."""
    meshes = {m.name for m in engine_scene.meshes}
    out, rows = [], []
    for i, goal in enumerate(bscene.radiopt.goals):
        if not goal.enabled:
            continue
        names = goal.object_names()
        if not names:
            raise InputError(f"Goal {i + 1}: names no objects (type names, or pick a collection)")
        for name in names:
            obj = bpy.data.objects.get(name)
            if obj is None:
                raise InputError(f"Goal {i + 1}: no object named '{name}' (deleted or renamed?)")
            if name not in meshes:
                why = "is not a mesh" if obj.type not in MESH_LIKE else "is not part of the model (Include off, " \
                      "hidden from render, or not in this scene)"
                raise InputError(f"Goal {i + 1}: '{name}' {why}")
        out.append(DesignGoal.checked(names, goal.quantity, goal.stat, goal.op, float(goal.value),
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


def problem_from_scene(bscene, engine_scene) -> tuple[DesignProblem, list[int]]:
    """The design problem the scene's properties describe, and the panel row of each of its goals."""
    props = bscene.radiopt
    goals, rows = design_goals(bscene, engine_scene)
    metres = float(props.max_element_size) * float(bscene.unit_settings.scale_length or 1.0)
    options = {"method": props.method, "max_iterations": int(props.max_iterations),
               "multi_start": int(props.multi_start), "normalize_terms": bool(props.normalize_terms)}
    problem = DesignProblem(
        free=tuple(free_variables(bscene, engine_scene)),
        terms=tuple(objective_terms(bscene)),
        goals=tuple(goals),
        settings=checked_settings({"max_element_size": metres, "rays_per_side": int(props.rays_per_side),
                                   "seed": int(props.seed)}),
        optimizer=OptimizerOptions.checked(options),
        optimizer_given=frozenset(options),
    )
    return problem, rows


# ------------------------------------------------------------------------------ problem -> properties


def problem_to_scene(bscene, problem: DesignProblem) -> None:
    """Write a problem into ``bscene.radiopt`` and the objects' ``radiopt`` roles. Objects not named in
    ``free`` keep their role; the objective weights and goals are replaced."""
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
    for g in problem.goals:
        row = props.goals.add()
        row.objects = ", ".join(g.objects)
        row.quantity, row.stat, row.op, row.value = g.quantity, g.stat, g.op, g.value
    settings = problem.settings
    scale = float(bscene.unit_settings.scale_length or 1.0)
    if "max_element_size" in settings:
        props.max_element_size = settings["max_element_size"] / scale
    if "rays_per_side" in settings:
        props.rays_per_side = settings["rays_per_side"]
    if "seed" in settings:
        props.seed = settings["seed"]
    options = problem.optimizer
    props.method = options.method
    props.max_iterations = options.max_iterations
    props.multi_start = options.multi_start
    props.normalize_terms = options.normalize_terms
