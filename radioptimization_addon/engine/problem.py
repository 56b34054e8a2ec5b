"""The design problem, described once: free variables, objective terms, design goals, optimizer options
and settings, with the vocabulary, the unit table and every range, validated here and nowhere else.

Words: an objective **term** is one summand of the objective (``power`` to minimize, ``clear`` to
maximize, with a weight); a design **goal** is a condition on a quantity of some surfaces
(``min illuminance of Desk >= 500 lx``), met or not. The spec file (design.md §3) keeps its own JSON
keys: its ``"goals"`` list holds the objective *terms* and its ``"constraints"`` list the design
*goals*. Messages name the JSON path (``goals[1].term``, ``constraints[0].value``), so the CLI's errors
point into the spec file; the panel maps its own properties to the same objects (blender/problem_properties.py).

Rules chosen where earlier copies disagreed (design.md's rule wherever it states one):

- reflectance bounds lie in [0, 0.98] (design.md §2: no channel may exceed 0.98); the engine then
  lowers the upper bound further where a coloured object's brightest channel would pass 0.98.
- a direction's ``max`` (largest turn from the start, degrees) lies in (0, 90).
- min < max for every bounded variable (equal bounds leave nothing to optimize).
- a goal is *satisfied* when its achieved value is within 1% of the asked value
  (``DesignGoal.satisfied``, design.md §3): the report, the panel and the optimizer's own test use it.
- the optimizer methods accepted are exactly the ones that exist (``METHODS``).
- a design goal may be switched off (``enabled: false``): it travels with the problem (spec file, panel)
  and the run ignores it; ``DesignProblem.active_goals`` is the one filter every consumer uses, and
  messages about an active goal keep its index among all goals (``constraints[k]``).
- the stat ``ratio`` is max / avg of a group (a luminance ratio, the way lighting standards bound glare
  and hot spots): dimensionless, its value at least 1.
- emitting surfaces (emissive meshes) take no part in the impression terms (brightness, non_uniform,
  peripheral) unless ``optimizer.perception_includes_emitters`` is on (the paper's all-element sums).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

from .errors import InputError
from .radiosity import Settings

# ------------------------------------------------------------------------------------------ vocabulary

VARIABLES = ("power", "reflectance", "direction", "exponent")
TERMS = ("energy", "power", "brightness", "non_uniform", "peripheral", "clear", "pleasant", "private")
SENSES = ("min", "max")
QUANTITIES = ("radiosity", "illuminance", "luminance", "brightness")
STATS = ("min", "max", "avg", "uniformity", "ratio")  # ratio: max / avg (glare, hot spots)
FACINGS = ("up", "down", "side")
FACE_KEYS = ("facing", "within_deg", "material", "attribute")
WORK_PLANE_KEYS = ("over", "height", "margin", "spacing")
OPS = (">=", "<=", "=")
METHODS = ("auto", "lbfgsb", "slsqp", "trust-constr", "paper", "sqp")  # auto: lbfgsb and paper starts, hops, sqp polish
SURFACE_CLASSES = ("auto", "wall", "horizontal", "excluded")  # how the perception terms count a surface

# The one unit table (report v1 spells them in ASCII; ``display_unit`` gives the panel's spelling).
UNITS = {"radiosity": "W/m^2", "illuminance": "lx", "luminance": "cd/m^2", "brightness": "bril", "power": "W",
         "luminous_flux": "lm", "angle": "deg"}
# Units of the free variables' values as reported (an emissive mesh's power is its emission strength).
VARIABLE_UNITS = {"power": "W", "reflectance": "", "direction": "deg", "exponent": ""}


def display_unit(name: str) -> str:
    """A unit as the panel shows it (W/m², cd/m²)."""
    return UNITS[name].replace("^2", "²")


# ------------------------------------------------------------------------------------- bounds, ranges

REFLECTANCE_MAX = 0.98  # per channel (design.md §2)
DIRECTION_MAX_DEG = 90.0  # exclusive: a direction turns less than 90° from its start
DIRECTION_DEFAULT_DEG = 80.0
EXPONENT_MIN = 1.0
EXPONENT_DEFAULT_MAX = 200.0
GOAL_TOLERANCE = 0.01  # a goal is met within 1% of its value (design.md §3)
FACING_DEFAULT_DEG = 30.0  # faces: the largest angle between a face normal and +Z, −Z or the horizontal
WORK_PLANE_MARGIN = 0.5  # m, a work plane's default margin (design.md §3)


@dataclass(frozen=True)
class Range:
    """An integer or real setting's allowed values: lo ≤ v ≤ hi (lo < v when ``lo_open``)."""

    kind: type  # int, float or bool (lo, hi unused)
    lo: float
    hi: float = math.inf
    lo_open: bool = False
    none_allowed: bool = False  # null means "automatic"

    def describe(self) -> str:
        if self.kind is bool:
            return "true or false"
        left = "(" if self.lo_open else "["
        right = "]" if math.isfinite(self.hi) else ")"
        hi = f"{self.hi:g}" if math.isfinite(self.hi) else "∞"
        return f"{left}{self.lo:g}, {hi}{right}"

    def check(self, value, path: str):
        if value is None and self.none_allowed:
            return None
        if self.kind is bool:
            return flag(value, path)
        if self.kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                _fail(path, f"expected int, got {_short(value)}")
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                _fail(path, f"expected float, got {_short(value)}")
            value = float(value)
            if not math.isfinite(value):
                _fail(path, f"expected a finite number, got {value!r}")
        low_ok = value > self.lo if self.lo_open else value >= self.lo
        if not low_ok or value > self.hi:
            _fail(path, f"must lie in {self.describe()}, got {_short(value)}")
        return value


# Every engine setting (radiosity.Settings) and its range; the upper bounds keep a run within the machine.
SETTING_RANGES = {
    "max_element_size": Range(float, 0.0, lo_open=True),  # metres
    "rays_per_side": Range(int, 1, 4096),
    "direct_samples": Range(int, 1, 1024),
    "area_samples": Range(int, 1, 4096),
    "seed": Range(int, 0, 2**31 - 1),
    "max_elements": Range(int, 100, 10_000_000),
    "tolerance": Range(float, 0.0, 0.5, lo_open=True),
    "max_iterations": Range(int, 1, 100_000),
    "threads": Range(int, 1, 256, none_allowed=True),
    "final_quality": Range(bool, 0, 1),  # corner colours and bakes without the Monte Carlo mottle
    "refine_error": Range(float, 0.0, 1.0),  # light-mesh refinement bound (refine.py); 0: off
}
OPTIMIZER_RANGES = {
    "max_iterations": Range(int, 1, 100_000),
    "multi_start": Range(int, 1, 100),
    "workers": Range(int, 1, 256, none_allowed=True),  # processes for the starts; null: all cores
    "recast_sides": Range(int, 0, 1_000_000),  # optimize/recast.py: the found design's brightest sides; 0: off
}
# Bakes (design.md §3 "Bakes"): which mesh gets the colours, the bake copy's error bound, and the
# attribute made active (what the viewport shows and glTF exports as COLOR_0).
BAKE_MESHES = ("own", "bake_copy")
BAKE_ATTRIBUTES = ("radiosity", "lighting")
BAKE_RANGES = {"max_error": Range(float, 0.0, 1.0, lo_open=True)}
BAKE_KEYS = ("mesh", "max_error", "attribute", "display")
# Pictures (``--images``): Cycles render samples; without them no Cycles render is made.
IMAGE_RANGES = {"cycles_samples": Range(int, 1, 65536)}
OPTIMIZER_FLAGS = ("adapt_brightness", "normalize_terms", "perception_includes_emitters")
OPTIMIZER_KEYS = ("method", *OPTIMIZER_RANGES, *OPTIMIZER_FLAGS)
assert set(SETTING_RANGES) == {f.name for f in fields(Settings)}, "every setting needs a range"


# --------------------------------------------------------------------------------------------- checks


def _fail(path: str, msg: str):
    raise InputError(f"{path}: {msg}" if path else msg)


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def one_of(value, options, path: str) -> str:
    if not isinstance(value, str):
        _fail(path, f"expected a string, one of {', '.join(options)}; got {_short(value)}")
    if value not in options:
        _fail(path, f"'{value}' is not one of {', '.join(options)}")
    return value


def finite_number(value, path: str, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        _fail(path, f"expected a finite number, got {_short(value)}")
    return float(value)


def flag(value, path: str) -> bool:
    if not isinstance(value, bool):
        _fail(path, f"expected true or false, got {_short(value)}")
    return value


def object_name(value, path: str) -> str:
    if not isinstance(value, str) or not value:
        _fail(path, f"expected an object name, got {_short(value)}")
    return value


def object_names(value, path: str) -> tuple[str, ...]:
    """A non-empty list of object names (one name alone is a list of one)."""
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, (list, tuple)) or not value or not all(isinstance(o, str) and o for o in value):
        _fail(path, f"expected a non-empty list of object names, got {_short(value)}")
    return tuple(value)


def _keyed(values, keys, path: str) -> dict:
    """An object (dict) with only the given keys."""
    if not isinstance(values, dict):
        _fail(path, f"expected an object with keys {', '.join(keys)}, got {_short(values)}")
    for key in values:
        if key not in keys:
            _fail(f"{path}.{key}", f"unknown key (allowed: {', '.join(keys)})")
    return values


def bounds_ordered(lo: float | None, hi: float | None) -> bool:
    """The one rule for a variable's bounds: min < max when both are given."""
    return lo is None or hi is None or lo < hi


# ---------------------------------------------------------------------------------------- the problem


@dataclass(frozen=True)
class FreeVariable:
    """A variable the optimizer may change: ``power``, ``reflectance``, ``direction`` or ``exponent`` of
    one object. Omitted bounds take the engine's defaults (variables.py); a direction's ``max`` is its
    largest turn from the start in degrees and it has no ``min``."""

    object: str
    variable: str
    min: float | None = None
    max: float | None = None

    @classmethod
    def checked(cls, object=None, variable=None, min=None, max=None, path: str = "free[0]") -> FreeVariable:
        name = object_name(object, f"{path}.object")
        var = one_of(variable, VARIABLES, f"{path}.variable")
        lo = finite_number(min, f"{path}.min", allow_none=True)
        hi = finite_number(max, f"{path}.max", allow_none=True)
        if var == "direction":
            if lo is not None:
                _fail(f"{path}.min", "a direction has no min (max is the largest turn from the start, in degrees)")
            if hi is not None and not 0 < hi < DIRECTION_MAX_DEG:
                _fail(f"{path}.max", "the largest angle from the starting direction must lie between 0 and "
                      f"{DIRECTION_MAX_DEG:g} degrees, got {hi}")
        if var == "power" and lo is not None and lo < 0:
            _fail(f"{path}.min", f"a power cannot be negative, got {lo}")
        if var == "reflectance":
            for key, b in (("min", lo), ("max", hi)):
                if b is not None and not 0 <= b <= REFLECTANCE_MAX:
                    _fail(f"{path}.{key}", f"a reflectance must lie in [0, {REFLECTANCE_MAX}] "
                          f"({REFLECTANCE_MAX} per channel at most), got {b}")
        if var == "exponent":
            for key, b in (("min", lo), ("max", hi)):
                if b is not None and b < EXPONENT_MIN:
                    _fail(f"{path}.{key}", f"a spot exponent must be at least {EXPONENT_MIN:g}, got {b}")
        if not bounds_ordered(lo, hi):
            _fail(path, f"impossible bounds: min ({lo}) must be less than max ({hi})")
        return cls(name, var, lo, hi)

    @property
    def unit(self) -> str:
        return VARIABLE_UNITS[self.variable]


@dataclass(frozen=True)
class ObjectiveTerm:
    """One summand of the objective: weight · (+1 for ``min``, −1 for ``max``) · term (minimized)."""

    term: str
    sense: str = "min"
    weight: float = 1.0

    @classmethod
    def checked(cls, term=None, sense="min", weight=1.0, path: str = "goals[0]") -> ObjectiveTerm:
        term = one_of(term, TERMS, f"{path}.term")
        sense = one_of(sense, SENSES, f"{path}.sense")
        weight = finite_number(weight, f"{path}.weight")
        if weight < 0:
            _fail(f"{path}.weight", f"must be non-negative (use sense to maximize), got {weight}")
        return cls(term, sense, weight)

    @property
    def signed_weight(self) -> float:
        return self.weight if self.sense == "min" else -self.weight


@dataclass(frozen=True)
class FaceSelection:
    """The faces of a goal's objects it targets (design.md §3 "Goal targets"); the keys combine (every
    given one must hold): ``facing`` up/down/side within ``within_deg`` of +Z, −Z or the horizontal
    plane (world-space normal after modifiers), ``material`` (faces using that material) and
    ``attribute`` (a boolean FACE attribute of the mesh that is true)."""

    facing: str | None = None
    within_deg: float = FACING_DEFAULT_DEG
    material: str | None = None
    attribute: str | None = None

    @classmethod
    def checked(cls, values, path: str = "constraints[0].faces") -> FaceSelection:
        _keyed(values, FACE_KEYS, path)
        if not any(values.get(k) is not None for k in ("facing", "material", "attribute")):
            _fail(path, "name at least one of facing, material, attribute")
        facing = values.get("facing")
        if facing is not None:
            one_of(facing, FACINGS, f"{path}.facing")
        within = finite_number(values.get("within_deg", FACING_DEFAULT_DEG), f"{path}.within_deg")
        if not 0 < within <= 90:
            _fail(f"{path}.within_deg", f"an angle in (0, 90] degrees, got {within:g}")
        if "within_deg" in values and facing is None:
            _fail(f"{path}.within_deg", "applies to 'facing' only; give facing: up, down or side")
        names = {}
        for key in ("material", "attribute"):
            v = values.get(key)
            if v is not None and (not isinstance(v, str) or not v):
                _fail(f"{path}.{key}", f"expected a {key} name, got {_short(v)}")
            names[key] = v
        return cls(facing, within, names["material"], names["attribute"])

    def describe(self) -> str:
        """'faces facing up', 'faces facing up within 10°, material "Top"', ..."""
        parts = []
        if self.facing is not None:
            parts.append(f"facing {self.facing}" + (f" within {self.within_deg:g}°"
                                                    if self.within_deg != FACING_DEFAULT_DEG else ""))
        if self.material is not None:
            parts.append(f"material '{self.material}'")
        if self.attribute is not None:
            parts.append(f"attribute '{self.attribute}'")
        return "faces " + ", ".join(parts)

    def as_dict(self) -> dict:
        out = {}
        if self.facing is not None:
            out["facing"] = self.facing
            if self.within_deg != FACING_DEFAULT_DEG:
                out["within_deg"] = self.within_deg
        if self.material is not None:
            out["material"] = self.material
        if self.attribute is not None:
            out["attribute"] = self.attribute
        return out


@dataclass(frozen=True)
class WorkPlane:
    """A virtual calculation surface (design.md §3): the bounding rectangle in world X/Y of the ``over``
    objects' upward faces, shrunk by ``margin`` (m) on every side, at ``height`` (m) above their highest
    such face, cut into cells of about ``spacing`` (m; None: EN 12464-1's rule, work_planes.py)."""

    over: tuple[str, ...]
    height: float
    margin: float = WORK_PLANE_MARGIN
    spacing: float | None = None

    @classmethod
    def checked(cls, values, path: str = "constraints[0].work_plane") -> WorkPlane:
        _keyed(values, WORK_PLANE_KEYS, path)
        over = object_names(values.get("over"), f"{path}.over")
        if "height" not in values:
            _fail(path, "missing 'height' (metres above the highest upward face of 'over')")
        height = finite_number(values["height"], f"{path}.height")
        if height < 0:
            _fail(f"{path}.height", f"must not be negative, got {height:g}")
        margin = finite_number(values.get("margin", WORK_PLANE_MARGIN), f"{path}.margin")
        if margin < 0:
            _fail(f"{path}.margin", f"must not be negative, got {margin:g}")
        spacing = finite_number(values.get("spacing"), f"{path}.spacing", allow_none=True)
        if spacing is not None and spacing <= 0:
            _fail(f"{path}.spacing", f"must be a positive number of metres, got {spacing:g}")
        return cls(tuple(over), height, margin, spacing)

    def describe(self) -> str:
        return f"work plane {self.height:g} m over {' + '.join(self.over)}"

    def as_dict(self) -> dict:
        out = {"over": list(self.over), "height": self.height, "margin": self.margin}
        if self.spacing is not None:
            out["spacing"] = self.spacing
        return out


@dataclass(frozen=True)
class TaskPreset:
    """A task area of EN 12464-1 (maintained illuminance Ē and uniformity U0 = Emin/Ē on the task area)."""

    name: str
    label: str
    illuminance_lx: float
    uniformity: float
    reference: str  # the standard's table and reference number

    def requirement(self) -> str:
        return f"EN 12464-1 {self.reference} {self.label}: Ē ≥ {self.illuminance_lx:g} lx, U0 ≥ {self.uniformity:g}"


# EN 12464-1:2011, the required maintained illuminance Ēm and U0 of the task area (the 2021 edition keeps
# these required values and adds "modified" ones for higher demands): Table 5.26 "Offices" ref. no.
# 5.26.1–5.26.7 and Table 5.1 "Traffic zones inside buildings" ref. no. 5.1.1.
TASK_PRESETS = {p.name: p for p in (
    TaskPreset("office_filing", "Filing, copying", 300.0, 0.40, "Table 5.26 ref. 5.26.1"),
    TaskPreset("office_writing", "Writing, typing, reading, data processing", 500.0, 0.60,
               "Table 5.26 ref. 5.26.2"),
    TaskPreset("office_technical_drawing", "Technical drawing", 750.0, 0.70, "Table 5.26 ref. 5.26.3"),
    TaskPreset("office_cad", "CAD work stations", 500.0, 0.60, "Table 5.26 ref. 5.26.4"),
    TaskPreset("office_conference", "Conference and meeting rooms", 500.0, 0.60, "Table 5.26 ref. 5.26.5"),
    TaskPreset("office_reception", "Reception desk", 300.0, 0.60, "Table 5.26 ref. 5.26.6"),
    TaskPreset("office_archives", "Archives", 200.0, 0.40, "Table 5.26 ref. 5.26.7"),
    TaskPreset("corridor", "Corridors and circulation areas", 100.0, 0.40, "Table 5.1 ref. 5.1.1"),
)}


def task_preset(name, path: str = "constraints[0].preset") -> TaskPreset:
    one_of(name, tuple(TASK_PRESETS), path)
    return TASK_PRESETS[name]


def preset_goals(preset: str, objects=(), faces: FaceSelection | None = None,
                 work_plane: WorkPlane | None = None, enabled: bool = True) -> tuple[DesignGoal, DesignGoal]:
    """The goal pair of a task preset on a target: avg illuminance ≥ Ē and uniformity ≥ U0."""
    p = TASK_PRESETS[preset]
    objects = tuple(work_plane.over) if work_plane is not None else tuple(objects)
    common = dict(faces=faces, work_plane=work_plane, preset=preset, enabled=enabled)
    return (DesignGoal(objects, "illuminance", "avg", ">=", p.illuminance_lx, **common),
            DesignGoal(objects, "illuminance", "uniformity", ">=", p.uniformity, **common))


@dataclass(frozen=True)
class DesignGoal:
    """``stat(quantity over the objects' surfaces) op value``, e.g. min illuminance of Desk >= 500 lx.
    A goal that is not ``enabled`` is kept (spec, panel) but ignored by the run."""

    objects: tuple[str, ...]
    quantity: str
    stat: str
    op: str
    value: float
    enabled: bool = True
    faces: FaceSelection | None = None  # part of the objects' faces (None: all of them)
    work_plane: WorkPlane | None = None  # a calculation surface instead (objects = its ``over``)
    preset: str | None = None  # the EN 12464-1 task preset (TASK_PRESETS) this goal comes from

    @classmethod
    def checked(cls, objects=None, quantity=None, stat="avg", op=None, value=None, enabled=True, faces=None,
                work_plane=None, preset=None, path: str = "constraints[0]") -> DesignGoal:
        plane = None
        if work_plane is not None:
            plane = WorkPlane.checked(work_plane, f"{path}.work_plane")
            if objects is not None:
                _fail(f"{path}.objects", "a work-plane goal names its objects in work_plane.over, not in objects")
            if faces is not None:
                _fail(f"{path}.faces", "a work plane has no faces to choose; use faces or work_plane")
            objects = plane.over
        objects = object_names(objects, f"{path}.objects")
        selection = None if faces is None else FaceSelection.checked(faces, f"{path}.faces")
        if preset is not None:
            task_preset(preset, f"{path}.preset")
        quantity = one_of(quantity, QUANTITIES, f"{path}.quantity")
        stat = one_of(stat, STATS, f"{path}.stat")
        op = one_of(op, OPS, f"{path}.op")
        if value is None:
            _fail(path, "missing 'value'")
        value = finite_number(value, f"{path}.value")
        if value < 0:
            _fail(f"{path}.value", f"{quantity} cannot be negative ({UNITS[quantity]}), got {value}")
        if stat == "uniformity":
            if quantity != "illuminance":
                _fail(f"{path}.stat", "uniformity (U0 = min/avg, EN 12464-1) is a statistic of illuminance only")
            if value > 1:
                _fail(f"{path}.value", f"a uniformity U0 = min/avg lies in [0, 1], got {value:g}")
        if stat == "ratio" and value < 1:
            _fail(f"{path}.value", f"a ratio max / avg is at least 1, got {value}")
        if plane is not None and quantity != "illuminance":
            _fail(f"{path}.quantity", "a work plane measures illuminance (lx) at its points, not "
                  f"{quantity}; use faces of an object for {quantity}")
        return cls(tuple(objects), quantity, stat, op, value, flag(enabled, f"{path}.enabled"), selection, plane,
                   preset)

    @property
    def target(self) -> str:
        """What the goal targets, in short (report ``target``): 'Desk', 'Desk (faces facing up)' or
        'work plane 0.8 m over Floor'."""
        if self.work_plane is not None:
            return self.work_plane.describe()
        names = " + ".join(self.objects)
        return names if self.faces is None else f"{names} ({self.faces.describe()})"

    @property
    def unit(self) -> str:
        return "" if self.stat in ("uniformity", "ratio") else UNITS[self.quantity]

    def describe(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.target} {self.quantity} {self.stat} {self.op} {self.value:g}{unit}"

    def slack(self) -> float:
        return GOAL_TOLERANCE * max(abs(self.value), 1e-12)

    def satisfied(self, achieved: float) -> bool:
        """The one rule (design.md §3): met within 1% of the asked value (300 lx asked, 297 lx is met)."""
        slack = self.slack()
        if self.op == ">=":
            return bool(achieved >= self.value - slack)
        if self.op == "<=":
            return bool(achieved <= self.value + slack)
        return bool(abs(achieved - self.value) <= slack)

    def shortfall(self, achieved: float) -> float:
        """How far ``achieved`` is on the wrong side of the value (0 when it is not), in the goal's unit."""
        gap = achieved - self.value
        return max(0.0, -gap) if self.op == ">=" else max(0.0, gap) if self.op == "<=" else abs(gap)


@dataclass(frozen=True)
class OptimizerOptions:
    method: str = "auto"  # optimize/multistart.py: lbfgsb and paper starts, hops from the best, polish
    max_iterations: int = 200
    multi_start: int = 2
    workers: int | None = None  # all cores
    recast_sides: int = 800  # method auto: the found design's sides cast again, then polished (optimize/recast.py)
    adapt_brightness: bool = True  # differentiate the adaptation level (perception.py)
    normalize_terms: bool = True  # divide each term's weight by its baseline scale (study.normalized_terms)
    perception_includes_emitters: bool = False  # the paper's all-element sums in the impression terms

    @classmethod
    def checked(cls, values: dict, path: str = "optimizer") -> OptimizerOptions:
        out = {}
        for key, value in values.items():
            where = f"{path}.{key}"
            if key == "method":
                out[key] = one_of(value, METHODS, where)
            elif key in OPTIMIZER_RANGES:
                out[key] = OPTIMIZER_RANGES[key].check(value, where)
            elif key in OPTIMIZER_FLAGS:
                out[key] = flag(value, where)
            else:
                _fail(where, f"unknown key (allowed: {', '.join(OPTIMIZER_KEYS)})")
        return cls(**out)

    @property
    def adaptation(self) -> str:
        return "differentiated" if self.adapt_brightness else "fixed"


@dataclass(frozen=True)
class ObjectSetting:
    """How one object takes part, beyond its free variables: ``include`` (off: left out of the model, as
    if hidden from rendering) and ``surface_class`` (how the perception terms count its surfaces:
    ``auto`` by the face normal, ``wall``, ``horizontal`` or ``excluded``)."""

    object: str
    include: bool = True
    surface_class: str = "auto"

    @classmethod
    def checked(cls, object=None, include=True, surface_class="auto", path: str = "objects[0]") -> ObjectSetting:
        return cls(object_name(object, f"{path}.object"), flag(include, f"{path}.include"),
                   one_of(surface_class, SURFACE_CLASSES, f"{path}.surface_class"))

    @property
    def is_default(self) -> bool:
        return self.include and self.surface_class == "auto"


@dataclass(frozen=True)
class ImageOptions:
    """What ``--images`` renders besides the engine's pictures: a Cycles render of the result with
    ``cycles_samples`` samples (None: no Cycles render)."""

    cycles_samples: int | None = None

    @classmethod
    def checked(cls, values: dict, path: str = "images") -> ImageOptions:
        out = {}
        for key, value in values.items():
            if key not in IMAGE_RANGES:
                _fail(f"{path}.{key}", f"unknown key (allowed: {', '.join(IMAGE_RANGES)})")
            out[key] = IMAGE_RANGES[key].check(value, f"{path}.{key}")
        return cls(**out)


@dataclass(frozen=True)
class BakeOptions:
    """design.md §3 "Bakes": ``mesh`` "own" (colour attributes on each object's own corners) or
    "bake_copy" (also a welded, adaptively subdivided copy per lit object within ``max_error`` of its
    mean radiance); ``attribute``: "radiosity" or "lighting", the one made active (viewport, glTF
    COLOR_0); ``display``: also write it display-ready (exposure and sRGB view transform applied, bytes)
    as "NAME Display", which is then the active one."""

    mesh: str = "own"
    max_error: float = 0.02
    attribute: str = "radiosity"
    display: bool = False

    @classmethod
    def checked(cls, values: dict, path: str = "bake") -> BakeOptions:
        if not isinstance(values, dict):
            _fail(path, f"expected an object, got {type(values).__name__}")
        out = {}
        for key, value in values.items():
            if key not in BAKE_KEYS:
                _fail(f"{path}.{key}", f"unknown key (allowed: {', '.join(BAKE_KEYS)})")
            if key == "mesh":
                out[key] = one_of(value, BAKE_MESHES, f"{path}.mesh")
            elif key == "attribute":
                out[key] = one_of(value, BAKE_ATTRIBUTES, f"{path}.attribute")
            elif key == "display":
                out[key] = flag(value, f"{path}.display")
            else:
                out[key] = BAKE_RANGES[key].check(value, f"{path}.{key}")
        return cls(**out)


# The paper's impressions (§3.3, Flynn's studies; INDSCAL coefficients in objectives.py) as objective
# presets, each with the least power: name -> (terms, one line for the panel).
IMPRESSION_PRESETS = {
    "clear": ((ObjectiveTerm("power", "min", 1.0), ObjectiveTerm("clear", "max", 1.0)),
              "Visual clarity: bright, even light, not concentrated on the walls"),
    "pleasant": ((ObjectiveTerm("power", "min", 1.0), ObjectiveTerm("pleasant", "max", 1.0)),
                 "Pleasantness: bright, even light with the walls lit a little more"),
    "private": ((ObjectiveTerm("power", "min", 1.0), ObjectiveTerm("private", "max", 1.0)),
                "Privacy: bright but uneven light, pools of light rather than an evenly lit room"),
    "power_only": ((ObjectiveTerm("power", "min", 1.0),),
                   "Power only: the least power that meets the design goals, no impression"),
}


def checked_settings(values: dict, path: str = "settings") -> dict:
    """Range-check engine settings given by name (a subset of radiosity.Settings' fields)."""
    out = {}
    for key, value in values.items():
        if key not in SETTING_RANGES:
            _fail(f"{path}.{key}", f"unknown setting (known: {', '.join(SETTING_RANGES)})")
        out[key] = SETTING_RANGES[key].check(value, f"{path}.{key}")
    return out


def settings_of(values: dict, path: str = "settings") -> Settings:
    """radiosity.Settings with the given (checked) values over the defaults."""
    return Settings(**checked_settings(values, path))


@dataclass(frozen=True)
class DesignProblem:
    """The whole design problem, validated. ``settings`` and ``optimizer_given`` hold only what was given
    (so that a spec merges over the .blend's values key by key); ``engine_settings`` fills the defaults."""

    free: tuple[FreeVariable, ...] = ()
    terms: tuple[ObjectiveTerm, ...] = ()
    goals: tuple[DesignGoal, ...] = ()
    settings: dict = field(default_factory=dict)
    optimizer: OptimizerOptions = OptimizerOptions()
    optimizer_given: frozenset = frozenset()
    sections_given: frozenset = frozenset({"free", "goals", "constraints"})  # JSON sections present
    objects: tuple[ObjectSetting, ...] = ()  # objects whose include or surface class is not the default
    images: ImageOptions = ImageOptions()
    bake: BakeOptions = BakeOptions()
    # each goal's index in the spec's ``constraints`` when it differs from its own (a preset is one entry
    # and two goals); for messages only
    goal_sources: tuple[int, ...] = field(default=(), compare=False)

    def __post_init__(self):
        seen = set()
        for i, f in enumerate(self.free):
            if (f.object, f.variable) in seen:
                _fail(f"free[{i}]", f"'{f.variable}' of '{f.object}' is listed twice")
            seen.add((f.object, f.variable))
        names = set()
        for i, o in enumerate(self.objects):
            if o.object in names:
                _fail(f"objects[{i}]", f"'{o.object}' is listed twice")
            names.add(o.object)

    @property
    def active_goal_indices(self) -> tuple[int, ...]:
        """The index in ``goals`` (the spec's ``constraints[k]``) of each enabled goal: the one place that
        decides which goals the run considers."""
        return tuple(k for k, g in enumerate(self.goals) if g.enabled)

    @property
    def active_goal_paths(self) -> tuple[int, ...]:
        """The ``constraints[k]`` index messages give each active goal: its entry in the spec file."""
        sources = self.goal_sources if len(self.goal_sources) == len(self.goals) else range(len(self.goals))
        return tuple(sources[k] for k in self.active_goal_indices)

    @property
    def active_goals(self) -> tuple[DesignGoal, ...]:
        """The goals the engine and the optimizer consider (the enabled ones, in order); goal results
        (``GoalResult`` lists) are in this order."""
        return tuple(self.goals[k] for k in self.active_goal_indices)

    def engine_settings(self) -> Settings:
        return settings_of(self.settings)

    @property
    def seed(self) -> int:
        return self.engine_settings().seed

    def with_settings(self, **values) -> DesignProblem:
        return replace(self, settings={**self.settings, **checked_settings(values)})

    def merged_over(self, base: DesignProblem) -> DesignProblem:
        """This problem's parts replace ``base``'s where given: settings and optimizer options key by key,
        free variables by (object, variable), terms and goals as whole lists."""
        free = {(f.object, f.variable): f for f in base.free}
        for f in self.free:
            free[(f.object, f.variable)] = f
        objects = {o.object: o for o in base.objects}
        objects.update({o.object: o for o in self.objects})
        options = {k: getattr(self.optimizer if k in self.optimizer_given else base.optimizer, k)
                   for k in (f.name for f in fields(OptimizerOptions))}
        return DesignProblem(
            free=tuple(free.values()),
            terms=self.terms if "goals" in self.sections_given else base.terms,
            goals=self.goals if "constraints" in self.sections_given else base.goals,
            goal_sources=self.goal_sources if "constraints" in self.sections_given else base.goal_sources,
            settings={**base.settings, **self.settings},
            optimizer=OptimizerOptions(**options),
            optimizer_given=base.optimizer_given | self.optimizer_given,
            objects=tuple(objects.values()),
            images=self.images if self.images != ImageOptions() else base.images,
            bake=self.bake if "bake" in self.sections_given else base.bake,
        )


# ------------------------------------------------------------------------------------ against a scene


def check_scene(problem: DesignProblem, scene) -> None:
    """Every named object exists and each free variable fits its object (an engine Scene). Only the
    active goals are checked: a disabled goal is ignored by the run, whatever it names."""
    meshes = {m.name: m for m in scene.meshes}
    spots = {s.name for s in scene.spot_lights}
    lights = {lamp.name for lamp in scene.lights}
    known = sorted(set(meshes) | lights)
    for i, f in enumerate(problem.free):
        p = f"free[{i}]"
        if f.object not in meshes and f.object not in lights:
            _fail(f"{p}.object", f"no object named '{f.object}' in the scene" + _suggest(f.object, known))
        if f.variable == "power" and f.object in meshes and not meshes[f.object].is_emissive:
            _fail(p, f"'{f.object}' is a mesh without emission; power fits lights and emissive meshes")
        if f.variable == "reflectance" and f.object not in meshes:
            _fail(p, f"'{f.object}' is a light; reflectance fits mesh objects")
        if f.variable in ("direction", "exponent") and f.object not in spots:
            _fail(p, f"'{f.object}' is not a spot light; {f.variable} fits spot lights only")
    for i, g in zip(problem.active_goal_paths, problem.active_goals, strict=True):
        for j, name in enumerate(g.objects):
            where = f"constraints[{i}]." + ("work_plane.over" if g.work_plane is not None else "objects") + f"[{j}]"
            if name in lights:
                _fail(where, f"'{name}' is a light; goals apply to mesh surfaces")
            if name not in meshes:
                _fail(where, f"no mesh object named '{name}'" + _suggest(name, known))
            faces = g.faces
            if faces is None:
                continue
            mesh = meshes[name]
            if faces.material is not None and faces.material not in mesh.materials:
                _fail(f"constraints[{i}].faces.material", f"'{faces.material}' is not a material of '{name}' "
                      f"(its materials: {', '.join(repr(m) for m in mesh.materials) or 'none'})"
                      + _suggest(faces.material, list(mesh.materials)))
            if faces.attribute is not None and faces.attribute not in mesh.face_attributes:
                _fail(f"constraints[{i}].faces.attribute", f"'{name}' has no boolean face attribute "
                      f"'{faces.attribute}' (its boolean face attributes: "
                      f"{', '.join(repr(a) for a in mesh.face_attributes) or 'none'})"
                      + _suggest(faces.attribute, list(mesh.face_attributes)))


def with_beam_bounds(problem: DesignProblem, scene):
    """The scene with each spot whose exponent is free told its narrowest beam (SpotLight.max_exponent:
    the free exponent's max), so that the model's samples resolve every beam the study may choose. The
    scene itself is not changed; without free exponents it is returned as it is."""
    narrowest = {f.object: EXPONENT_DEFAULT_MAX if f.max is None else float(f.max)
                 for f in problem.free if f.variable == "exponent"}
    if not any(s.name in narrowest and s.max_exponent != narrowest[s.name] for s in scene.spot_lights):
        return scene
    spots = [replace(s, max_exponent=narrowest[s.name]) if s.name in narrowest else s for s in scene.spot_lights]
    return replace(scene, spot_lights=spots)


def _suggest(name: str, known: list[str]) -> str:
    import difflib

    close = difflib.get_close_matches(name, known, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""
