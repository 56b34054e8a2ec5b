"""The add-on's data, saved in the .blend: ``Object.radiopt`` (role of the object and the bounds of its
free variables) and ``Scene.radiopt`` (objective terms, design goals, meshing, optimizer, display, the
last result and the values Apply replaced).

Units: powers are what the user types in Blender (light power in W, emission strength of an emissive
mesh; for a spot whose direction or exponent is free, the spot's flux Φ in W, design.md §2), shown
with their lumens; ``flux_*_lm`` and ``beam_angle_*`` are views (get/set) of a cos^n spot's flux bounds
in lm and of its exponent bounds as beam angles (full angle at half peak, degrees); reflectances are
diffuse albedos 0..0.98; goal values are in the unit of their quantity. The
vocabularies (terms, quantities, stats, operators, methods), the unit table and every hard limit come
from engine/problem.py; the lists below only add the panel's labels.
"""

from __future__ import annotations

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..engine import light_units
from ..engine import problem as model
from ..engine.photometry import LUMINOUS_EFFICACY, luminance

# The number each enum item is stored under in .blend files (EnumProperty's 4-tuple item). Positional
# numbers shift when an item is added in the middle (a saved goal's "ratio" read back as "uniformity");
# these never change: a new item takes the next free number, a removed one leaves its number unused.
STORED_NUMBERS = {
    "sense": ("MIN", "MAX"),  # every objective term's <term>_sense
    "role": ("NONE", "EMITTER", "REFLECTOR", "SPOT"),
    "surface_class": ("AUTO", "WALL", "HORIZONTAL", "EXCLUDED"),
    "quantity": ("radiosity", "illuminance", "luminance", "brightness"),
    "stat": ("min", "max", "avg", "uniformity", "ratio"),
    "op": (">=", "<=", "="),
    "target": ("OBJECTS", "FACES", "WORK_PLANE"),
    "facing": ("ANY", "UP", "DOWN", "SIDE"),
    "preset": ("NONE", "office_filing", "office_writing", "office_technical_drawing", "office_cad",
               "office_conference", "office_reception", "office_archives", "corridor"),
    "method": ("auto", "lbfgsb", "slsqp", "trust-constr", "paper", "sqp"),
    "bake_mesh": ("OWN", "BAKE_COPY"),
    "bake_attribute": ("RADIOSITY", "LIGHTING"),
}


def numbered(prop: str, items: list[tuple[str, str, str]]) -> list[tuple[str, str, str, int]]:
    """``items`` with each identifier's stored number from STORED_NUMBERS[prop] (a new identifier must be
    given its number there first: a KeyError at import says which)."""
    numbers = {ident: k for k, ident in enumerate(STORED_NUMBERS[prop])}
    missing = [ident for ident, *_ in items if ident not in numbers]
    if missing:
        raise KeyError(f"enum '{prop}': give {missing} a number in STORED_NUMBERS")
    return [(ident, name, desc, numbers[ident]) for ident, name, desc in items]


ROLES = [
    ("NONE", "None", "Fixed: the object keeps its settings"),
    ("EMITTER", "Free Emitter", "The power of this light (or emission strength of this emissive mesh) is free"),
    ("REFLECTOR", "Free Reflector", "The diffuse reflectance of this mesh is free (its hue is kept)"),
    ("SPOT", "Spotlight", "A spot light whose power, direction and beam width (cos^n exponent) may be free"),
]
SURFACE_CLASSES = [
    ("AUTO", "Auto", "Horizontal when the face normal is within 30° of vertical, else wall"),
    ("WALL", "Wall", "Counts as a wall (vertical surface) for the perception terms"),
    ("HORIZONTAL", "Horizontal", "Counts as a horizontal surface (floor, ceiling, desk) for the perception terms"),
    ("EXCLUDED", "Excluded", "Takes part in the light transport but not in the perception terms"),
]
SENSES = [("MIN", "Minimize", "Make this term small"), ("MAX", "Maximize", "Make this term large")]
# Objective terms (paper §3.3): label, default sense, description.
_TERM_LABELS = {
    "energy": ("Energy", "MIN", "Paper's f_energy = sum of B_i A_i: total radiosity flux"),
    "power": ("Power", "MIN", "Total flux emitted by the light sources (W)"),
    "brightness": ("Brightness", "MAX", "Average perceived brightness"),
    "non_uniform": ("Non-Uniform", "MAX", "Brightness differences between neighbouring elements"),
    "peripheral": ("Peripheral", "MAX", "Brightness of walls against horizontal surfaces"),
    "clear": ("Clear", "MAX", "Impression of visual clarity"),
    "pleasant": ("Pleasant", "MAX", "Impression of pleasantness"),
    "private": ("Private", "MAX", "Impression of privacy"),
}
TERMS = [(t, *_TERM_LABELS[t]) for t in model.TERMS]  # identifier, label, default sense, description
_QUANTITY_LABELS = {
    "radiosity": ("Radiosity", "Radiosity B, luminance weighted"),
    "illuminance": ("Illuminance", "Incident illuminance"),
    "luminance": ("Luminance", "Luminance of the surface"),
    "brightness": ("Brightness", "Perceived brightness"),
}
QUANTITIES = [(q, _QUANTITY_LABELS[q][0], f"{_QUANTITY_LABELS[q][1]} ({model.display_unit(q)})")
              for q in model.QUANTITIES]
_STAT_LABELS = {"min": ("Min", "Smallest value"), "max": ("Max", "Largest value"),
                "avg": ("Average", "Area-weighted mean"),
                "uniformity": ("Uniformity U0", "Min / average illuminance (EN 12464-1), a number in [0, 1]"),
                "ratio": ("Max / Average", "Largest value over the area-weighted mean (glare, hot spots)")}
GOAL_TARGETS = [
    ("OBJECTS", "Whole Objects", "Every face of the named objects"),
    ("FACES", "Faces", "Some faces of the named objects: by orientation, material or a boolean face attribute"),
    ("WORK_PLANE", "Work Plane", "A grid of points at a height over the named objects' upward faces "
     "(a calculation surface: shadowed by the scene, casting nothing)"),
]
FACINGS = [("ANY", "Any", "Any orientation"), ("UP", "Up", "Normal within the angle of +Z"),
           ("DOWN", "Down", "Normal within the angle of −Z"),
           ("SIDE", "Side", "Normal within the angle of the horizontal")]
TASK_PRESETS = [("NONE", "None", "")] + [
    (p.name, p.label, p.requirement()) for p in model.TASK_PRESETS.values()]
STATS = [(s, *_STAT_LABELS[s]) for s in model.STATS]
_OP_LABELS = {">=": ("≥", "At least"), "<=": ("≤", "At most"), "=": ("=", "Equal to")}
OPS = [(o, *_OP_LABELS[o]) for o in model.OPS]
_METHOD_LABELS = {
    "auto": ("Auto", "Starts of L-BFGS-B and the paper's method, hops to other designs, SQP polish; the best is kept"),
    "lbfgsb": ("L-BFGS-B", "Quasi-Newton with bounds; goals as exact constraints (augmented Lagrangian)"),
    "slsqp": ("SLSQP", "Sequential quadratic programming with the goals as constraints"),
    "trust-constr": ("Trust Region", "Trust-region interior point with the goals as constraints"),
    "paper": ("Paper", "The paper's BFGS with soft penalties for the goals"),
    "sqp": ("SQP", "Trust-region SQP that models every goal element by element"),
}
METHODS = [(m, *_METHOD_LABELS[m]) for m in model.METHODS]


_RANGE, _OPTIMIZER = model.SETTING_RANGES, model.OPTIMIZER_RANGES


# ------------------------------------------------------------- the quantity a role's bounds are stated in


def spot_is_cosn(p) -> bool:
    """A Spotlight whose aim or beam is free is the paper's cos^n spot: its power variable is its flux Φ."""
    return p.role == "SPOT" and (p.spot_free_direction or p.spot_free_exponent)


def light_exponent(obj) -> float:
    """The cos^n exponent a spot light starts from (an applied cos^n spot's, or its cone's match)."""
    data = obj.data
    prop = obj.get("radiopt_cosn") or data.get("radiopt_cosn")
    if prop is not None:
        return float(prop["exponent"])
    return light_units.cosn_exponent_for_cone(data.spot_size, data.spot_blend)


def lumens_per_unit(obj, cached_flux_per_strength: float | None = None) -> float | None:
    """Luminous flux (lm) per unit of the value a role's power bounds hold: per W of Blender Power for a
    point, area or Blender-cone spot light, per W of flux Φ for a cos^n spot, per unit of emission
    strength for an emissive mesh (only with ``cached_flux_per_strength``, from a solved model)."""
    if obj.type == "LIGHT":
        y = float(luminance(obj.data.color[:]))
        if obj.data.type == "SPOT" and not spot_is_cosn(obj.radiopt):
            return LUMINOUS_EFFICACY * y * light_units.blender_spot_flux(1.0, obj.data.spot_size, obj.data.spot_blend)
        return LUMINOUS_EFFICACY * y
    if cached_flux_per_strength is not None:
        return LUMINOUS_EFFICACY * float(cached_flux_per_strength)
    return None


def _lm_property(bound: str):
    """A cos^n spot's flux bound in lumens: a view of ``power_min``/``power_max`` (flux Φ in W)."""
    def get(self):
        per = lumens_per_unit(self.id_data)
        return float(getattr(self, bound)) * (per or 0.0)

    def set(self, value):
        per = lumens_per_unit(self.id_data)
        if per:
            setattr(self, bound, max(float(value) / per, 0.0))
    return get, set


def _beam_property(bound: str):
    """A beam angle bound (full angle at half peak, degrees): a view of an exponent bound (the narrowest
    beam is the largest exponent)."""
    def get(self):
        return light_units.beam_angle_deg(max(float(getattr(self, bound)), model.EXPONENT_MIN))

    def set(self, value):
        setattr(self, bound, max(light_units.exponent_for_beam_angle(float(value)), model.EXPONENT_MIN))
    return get, set


BEAM_ANGLE_MAX = light_units.beam_angle_deg(model.EXPONENT_MIN)  # 120°: the widest cos^n beam (n = 1)


def _term_property_group():
    annotations = {}
    for ident, label, sense, desc in TERMS:
        annotations[f"{ident}_weight"] = FloatProperty(
            name=f"{label} Weight", description=f"{desc}: weight in the objective (0 = off)",
            default=1.0 if ident == "power" else 0.0, min=0.0, soft_max=10.0,
        )
        annotations[f"{ident}_sense"] = EnumProperty(
            name=f"{label} Sense", items=numbered("sense", SENSES), default=sense,
            description=f"Minimize or maximize {label.lower()}",
        )
    return type("RADIOPT_PG_objective", (bpy.types.PropertyGroup,), {"__annotations__": annotations})


RADIOPT_PG_objective = _term_property_group()


class RADIOPT_PG_object(bpy.types.PropertyGroup):
    include: BoolProperty(
        name="Include", default=True,
        description="Take part in the radiosity model (off: the object is ignored, as if hidden from rendering)",
    )
    role: EnumProperty(name="Role", items=numbered("role", ROLES), default="NONE",
                       description="What the optimizer may change")
    surface_class: EnumProperty(
        name="Surface Class", items=numbered("surface_class", SURFACE_CLASSES), default="AUTO",
        description="How the perception terms classify this object's surfaces",
    )
    power_min: FloatProperty(name="Min Power", default=0.0, min=0.0, soft_max=10000.0,
                             description="Lower bound of the light's Blender Power (W), of an emissive mesh's "
                                         "emission strength, or of a cos^n spot's flux (W; shown in lm)")
    power_max: FloatProperty(name="Max Power", default=1000.0, min=0.0, soft_max=10000.0,
                             description="Upper bound of the light's Blender Power (W), of an emissive mesh's "
                                         "emission strength, or of a cos^n spot's flux (W; shown in lm)")
    reflectance_min: FloatProperty(name="Min Reflectance", default=0.05, min=0.0, max=model.REFLECTANCE_MAX,
                                   description="Lower bound of the diffuse reflectance (luminance of the albedo)")
    reflectance_max: FloatProperty(name="Max Reflectance", default=0.9, min=0.0, max=model.REFLECTANCE_MAX,
                                   description="Upper bound of the diffuse reflectance (luminance of the albedo)")
    spot_free_power: BoolProperty(name="Free Power", default=True, description="The spot's power (flux) is free")
    spot_free_direction: BoolProperty(name="Free Direction", default=True,
                                      description="The spot's aim is free (the light object is rotated)")
    spot_free_exponent: BoolProperty(name="Free Beam Width", default=False,
                                     description="The cos^n exponent of the beam is free (larger n: narrower)")
    exponent_min: FloatProperty(name="Min Exponent", default=1.0, min=model.EXPONENT_MIN, soft_max=200.0,
                                description="Lower bound of the cos^n exponent")
    exponent_max: FloatProperty(name="Max Exponent", default=50.0, min=model.EXPONENT_MIN, soft_max=200.0,
                                description="Upper bound of the cos^n exponent")
    beam_angle_min: FloatProperty(
        name="Narrowest Beam", min=0.5, max=BEAM_ANGLE_MAX, precision=1,
        get=_beam_property("exponent_max")[0], set=_beam_property("exponent_max")[1],
        description="Narrowest beam angle (°, full angle where the intensity falls to half its peak): the "
                    "largest cos^n exponent, n = ln ½ / ln cos(angle/2)",
    )
    beam_angle_max: FloatProperty(
        name="Widest Beam", min=0.5, max=BEAM_ANGLE_MAX, precision=1,
        get=_beam_property("exponent_min")[0], set=_beam_property("exponent_min")[1],
        description="Widest beam angle (°, full angle at half peak); 120° is the widest cos^n beam (n = 1)",
    )
    flux_min_lm: FloatProperty(
        name="Min Flux", min=0.0, soft_max=100000.0, get=_lm_property("power_min")[0], set=_lm_property("power_min")[1],
        description="Lower bound of the spot's luminous flux (lm); its Blender Power is 2(n+1) × the flux in W",
    )
    flux_max_lm: FloatProperty(
        name="Max Flux", min=0.0, soft_max=100000.0, get=_lm_property("power_max")[0], set=_lm_property("power_max")[1],
        description="Upper bound of the spot's luminous flux (lm); its Blender Power is 2(n+1) × the flux in W",
    )
    # Last computed statistics (read-only display; written by Compute Baseline / Optimize).
    has_stats: BoolProperty(default=False, options={"HIDDEN"})
    illuminance_avg: FloatProperty(name="Illuminance (avg)", unit="NONE")
    illuminance_min: FloatProperty(name="Illuminance (min)")
    illuminance_max: FloatProperty(name="Illuminance (max)")
    luminance_avg: FloatProperty(name="Luminance (avg)")
    brightness_avg: FloatProperty(name="Brightness (avg)")


def _target_changed(goal, context):
    """Keep the goal row's description of its target current ("Desk — 2 faces, 0.72 m²")."""
    from .targets import describe_target

    goal.target_text = describe_target(goal)


class RADIOPT_PG_goal(bpy.types.PropertyGroup):
    objects: StringProperty(name="Objects", description="Comma-separated object names (plus the collection's)",
                            update=_target_changed)
    collection: PointerProperty(name="Collection", type=bpy.types.Collection,
                                description="Every mesh object of this collection (and its children)")
    quantity: EnumProperty(name="Quantity", items=numbered("quantity", QUANTITIES), default="illuminance")
    stat: EnumProperty(name="Statistic", items=numbered("stat", STATS), default="avg")
    op: EnumProperty(name="Operator", items=numbered("op", OPS), default=">=")
    value: FloatProperty(name="Value", default=300.0, min=0.0, soft_max=10000.0,
                         description="Asked value, in the quantity's unit (a uniformity: a number in [0, 1])")
    enabled: BoolProperty(name="Enabled", default=True)
    # What the goal targets (design.md §3 "Goal targets")
    target: EnumProperty(name="Target", items=numbered("target", GOAL_TARGETS), default="OBJECTS",
                         update=_target_changed)
    facing: EnumProperty(name="Facing", items=numbered("facing", FACINGS), default="ANY", update=_target_changed)
    within_deg: FloatProperty(name="Within", default=model.FACING_DEFAULT_DEG, min=0.1, max=90.0, subtype="NONE",
                              description="Largest angle (degrees) between a face's normal and the facing direction",
                              update=_target_changed)
    material: StringProperty(name="Material", description="Only faces using this material (empty: any)",
                             update=_target_changed)
    face_attribute: StringProperty(name="Face Attribute", update=_target_changed,
                                   description="Only faces where this boolean face attribute is true (empty: any)")
    plane_height: FloatProperty(name="Height", default=0.8, min=0.0, soft_max=3.0, unit="LENGTH",
                                description="Height of the work plane above the highest upward face of the objects",
                                update=_target_changed)
    plane_margin: FloatProperty(name="Margin", default=model.WORK_PLANE_MARGIN, min=0.0, soft_max=2.0, unit="LENGTH",
                                description="Band left out along every side of the objects' upward faces")
    plane_spacing: FloatProperty(name="Spacing", default=0.0, min=0.0, soft_max=2.0, unit="LENGTH",
                                 description="Distance between the grid points (0: EN 12464-1's rule "
                                             "0.2 · 5^log10(d) m for the longer side d)")
    preset: EnumProperty(name="Preset", items=numbered("preset", TASK_PRESETS), default="NONE",
                         description="The EN 12464-1 task this goal comes from (its requirement is shown in reports)")
    target_text: StringProperty(name="Targets", description="What the goal targets (faces, area)")
    # Last result
    achieved: FloatProperty(name="Achieved", description="Value in the last computed design")
    satisfied: BoolProperty(name="Satisfied")
    has_result: BoolProperty(default=False, options={"HIDDEN"})

    @property
    def unit(self) -> str:
        return "" if self.stat == "uniformity" else model.display_unit(self.quantity)

    def object_names(self) -> list[str]:
        names = [n.strip() for n in self.objects.split(",") if n.strip()]
        if self.collection is not None:
            for obj in self.collection.all_objects:
                if obj.type == "MESH" and obj.name not in names:
                    names.append(obj.name)
        return names


class RADIOPT_PG_variable(bpy.types.PropertyGroup):
    """One optimized variable of the last result (kept so Apply works after a reload)."""

    object: StringProperty()
    variable: StringProperty()  # power | reflectance | direction | exponent
    value: FloatProperty()
    vector: FloatVectorProperty(size=3)
    before: FloatProperty()
    before_vector: FloatVectorProperty(size=3)
    min: FloatProperty()
    max: FloatProperty()


class RADIOPT_PG_status(bpy.types.PropertyGroup):
    running: BoolProperty(default=False)
    message: StringProperty(name="Status")
    iteration: IntProperty(name="Iteration")
    objective: FloatProperty(name="Objective")
    violation: FloatProperty(name="Constraint Violation")
    total_power: FloatProperty(name="Total Power", description="Flux emitted by all sources (W)")
    elements: IntProperty(name="Elements")
    seconds: FloatProperty(name="Seconds")
    progress: FloatProperty(min=0.0, max=1.0, subtype="FACTOR")
    has_result: BoolProperty(default=False, description="An optimized design is stored and can be applied")
    converged: BoolProperty(default=False)


class RADIOPT_PG_scene(bpy.types.PropertyGroup):
    objective: PointerProperty(type=RADIOPT_PG_objective)
    goals: CollectionProperty(type=RADIOPT_PG_goal)
    goal_index: IntProperty(name="Active Goal", default=0)
    # Meshing
    max_element_size: FloatProperty(name="Max Element Size", default=0.25, min=0.005, soft_max=2.0,
                                    unit="LENGTH", description="Longest edge of a radiosity element")
    rays_per_side: IntProperty(name="Rays per Side", default=128, min=_RANGE["rays_per_side"].lo,
                               max=_RANGE["rays_per_side"].hi, soft_min=4, soft_max=1024,
                               description="Form-factor rays cast from each element side")
    final_quality: BoolProperty(
        name="Final Quality", default=False,
        description="Corner colours and bakes without the Monte Carlo mottle of large walls: the indirect light "
                    "is smoothed over about three elements and area lights get 4x the shadow rays (slower)",
    )
    refine_error: FloatProperty(
        name="Refinement Bound", default=0.0, min=_RANGE["refine_error"].lo, max=_RANGE["refine_error"].hi,
        soft_max=0.1, precision=3, step=0.1,
        description="Light-mesh refinement (0: off): where the elements miss the light evaluated at points on "
                    "them by more than this fraction of their object's mean (shadow and spot edges), they are "
                    "meshed again at half size, up to 3 rounds; the finest light mesh is solved",
    )
    # Bake (design.md "Bakes")
    bake_mesh: EnumProperty(
        name="Bake Mesh", default="OWN",
        items=numbered("bake_mesh", [
            ("OWN", "Own Mesh", "Colour attributes on each object's own mesh corners"),
            ("BAKE_COPY", "Bake Copy", "Also a welded copy 'NAME Bake' per lit object, subdivided where the "
                                       "lighting varies, in the collection 'Radioptimization Bake'")]),
    )
    bake_max_error: FloatProperty(
        name="Max Error", default=0.02, min=0.001, max=1.0, subtype="FACTOR",
        description="Bake copy: linear interpolation of its corner colours stays within this fraction of the "
                    "object's mean radiance",
    )
    bake_attribute: EnumProperty(
        name="Active Colours", default="RADIOSITY",
        items=numbered("bake_attribute", [
            ("RADIOSITY", "Radiosity", "Outgoing radiance B/pi (what a Cycles DIFFUSE bake stores)"),
            ("LIGHTING", "Lighting", "Irradiance/pi: the light without the surface colour (lightmaps)")]),
        description="The colour attribute made active: shown in the viewport and exported by glTF as COLOR_0",
    )
    bake_display: BoolProperty(
        name="Display Colours", default=False,
        description="Also write the active colours display-ready (scene exposure, sRGB view transform, bytes) "
                    "as 'NAME Display' and make that the active one, for engines that expect 0-1 sRGB colours",
    )
    # Optimizer
    method: EnumProperty(name="Method", items=numbered("method", METHODS), default="auto")
    max_iterations: IntProperty(name="Max Iterations", default=200, min=_OPTIMIZER["max_iterations"].lo,
                                max=_OPTIMIZER["max_iterations"].hi, soft_max=2000)
    multi_start: IntProperty(name="Starts", default=2, min=_OPTIMIZER["multi_start"].lo,
                             max=_OPTIMIZER["multi_start"].hi, soft_max=32,
                             description="Optimize from this many starting points and keep the best")
    recast_sides: IntProperty(name="Recast Sides", default=800, min=_OPTIMIZER["recast_sides"].lo,
                              max=_OPTIMIZER["recast_sides"].hi, soft_max=5000,
                              description="After the search, cast the form factors of the design's this many "
                                          "brightest element sides (and of up to as many per min or uniformity "
                                          "goal: the elements that decide it) again with 8192 rays "
                                          "each and finish the design on that model (0: off)")
    seed: IntProperty(name="Seed", default=0, min=_RANGE["seed"].lo, max=_RANGE["seed"].hi,
                      description="Seed for ray sampling and multi-start")
    normalize_terms: BoolProperty(
        name="Relative Weights", default=True,
        description="Divide each objective term by its baseline value, so weights compare relative changes "
                    "(off: the paper's raw weighted sum)",
    )
    # Display
    show_results_collection: BoolProperty(
        name="Result Meshes", default=False,
        description="Also build element-resolution result meshes in a 'Radioptimization Results' collection",
    )
    use_attribute_colors: BoolProperty(
        name="Show Colours", default=True,
        description="Switch 3D viewports to Solid shading with the 'Radiosity' colour attribute",
    )
    # State
    status: PointerProperty(type=RADIOPT_PG_status)
    result: CollectionProperty(type=RADIOPT_PG_variable)
    result_plan: StringProperty(
        name="Optimized Design", default="", options={"HIDDEN"},
        description="JSON of what Apply writes (light strengths, spot aim and beam, reflectance factors)",
    )
    backup: StringProperty(
        name="Pre-Apply State", default="", options={"HIDDEN"},
        description="JSON of the values Apply replaced; Revert restores them",
    )


CLASSES = (
    RADIOPT_PG_objective,
    RADIOPT_PG_object,
    RADIOPT_PG_goal,
    RADIOPT_PG_variable,
    RADIOPT_PG_status,
    RADIOPT_PG_scene,
)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.radiopt = PointerProperty(type=RADIOPT_PG_object)
    bpy.types.Scene.radiopt = PointerProperty(type=RADIOPT_PG_scene)


def unregister():
    del bpy.types.Scene.radiopt
    del bpy.types.Object.radiopt
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
