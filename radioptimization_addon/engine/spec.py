"""Design spec v1 (design.md §3): parsing and full validation.

Every message names the JSON path and the problem, e.g.
``free[2].variable: 'brightnes' is not one of power, reflectance, direction, exponent``.
``validate_against_scene`` then checks object names and that each variable fits its object.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputError
from .radiosity import Settings
from .scene import Scene

VARIABLES = ("power", "reflectance", "direction", "exponent")
TERMS = ("energy", "power", "brightness", "non_uniform", "peripheral", "clear", "pleasant", "private")
SENSES = ("min", "max")
QUANTITIES = ("radiosity", "illuminance", "luminance", "brightness")
STATS = ("min", "max", "avg")
OPS = (">=", "<=", "=")
METHODS = ("lbfgsb", "slsqp", "paper")
TOP_KEYS = ("version", "settings", "free", "goals", "constraints", "optimizer")
OPTIMIZER_KEYS = ("method", "max_iterations", "multi_start", "adapt_brightness", "normalize_terms")


@dataclass
class FreeVariable:
    object: str
    variable: str
    min: float | None = None
    max: float | None = None


@dataclass
class Goal:
    term: str
    sense: str = "min"
    weight: float = 1.0


@dataclass
class Constraint:
    objects: list[str]
    quantity: str
    stat: str
    op: str
    value: float


@dataclass
class Spec:
    settings: dict = field(default_factory=dict)  # raw, validated by Settings.from_dict
    free: list[FreeVariable] = field(default_factory=list)
    goals: list[Goal] = field(default_factory=list)
    constraints: list[Constraint] = field(default_factory=list)
    optimizer: dict = field(default_factory=lambda: {"method": "lbfgsb", "max_iterations": 200})

    def engine_settings(self) -> Settings:
        return Settings.from_dict(self.settings)

    def to_dict(self) -> dict:
        return {
            "version": 1,
            "settings": dict(self.settings),
            "free": [{k: v for k, v in f.__dict__.items() if v is not None} for f in self.free],
            "goals": [dict(g.__dict__) for g in self.goals],
            "constraints": [dict(c.__dict__) for c in self.constraints],
            "optimizer": dict(self.optimizer),
        }

    def merged_over(self, base: Spec) -> Spec:
        """This spec's sections replace ``base``'s where given (settings and optimizer merge by key;
        free variables merge by (object, variable))."""
        free = {(f.object, f.variable): f for f in base.free}
        for f in self.free:
            free[(f.object, f.variable)] = f
        return Spec(
            settings={**base.settings, **self.settings},
            free=list(free.values()),
            goals=self.goals if self._given.get("goals") else base.goals,
            constraints=self.constraints if self._given.get("constraints") else base.constraints,
            optimizer={**base.optimizer, **self.optimizer},
        )

    _given: dict = field(default_factory=dict, repr=False)


def _fail(path: str, msg: str):
    raise InputError(f"{path}: {msg}")


def _one_of(value, options, path):
    if not isinstance(value, str):
        _fail(path, f"expected a string, one of {', '.join(options)}; got {value!r}")
    if value not in options:
        _fail(path, f"'{value}' is not one of {', '.join(options)}")
    return value


def _number(value, path, allow_none=False):
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        _fail(path, f"expected a finite number, got {value!r}")
    return float(value)


def _keys(obj, allowed, path):
    if not isinstance(obj, dict):
        _fail(path, f"expected an object, got {type(obj).__name__}")
    for key in obj:
        if key not in allowed:
            _fail(f"{path}.{key}" if path else key, f"unknown key (allowed: {', '.join(allowed)})")


def _list(obj, path):
    if not isinstance(obj, list):
        _fail(path, f"expected a list, got {type(obj).__name__}")
    return obj


def parse_spec(data: dict, source: str = "spec") -> Spec:
    """Validate a spec dict (structure, names, types, bounds). Object names are checked separately."""
    _keys(data, TOP_KEYS, "")
    if data.get("version") != 1:
        _fail("version", f"must be 1, got {data.get('version')!r}")
    spec = Spec()
    spec._given = {k: k in data for k in TOP_KEYS}
    settings = data.get("settings", {})
    _keys(settings, tuple(Settings.__dataclass_fields__), "settings")
    Settings.from_dict(settings)  # types and ranges
    spec.settings = dict(settings)

    for i, f in enumerate(_list(data.get("free", []), "free")):
        p = f"free[{i}]"
        _keys(f, ("object", "variable", "min", "max"), p)
        if "object" not in f:
            _fail(p, "missing 'object'")
        if not isinstance(f["object"], str):
            _fail(f"{p}.object", f"expected an object name, got {f['object']!r}")
        var = _one_of(f.get("variable"), VARIABLES, f"{p}.variable")
        lo = _number(f.get("min"), f"{p}.min", allow_none=True)
        hi = _number(f.get("max"), f"{p}.max", allow_none=True)
        if var == "direction":
            # A direction stays a unit vector; its only bound is the largest turn from the start (degrees).
            if lo is not None:
                _fail(f"{p}.min", "a direction has no min (max is the largest turn from the start, in degrees)")
            if hi is not None and not 0 < hi < 90:
                _fail(f"{p}.max", f"the largest turn of a direction must lie between 0 and 90 degrees, got {hi}")
        if lo is not None and hi is not None and lo > hi:
            _fail(p, f"impossible bounds: min {lo} > max {hi}")
        if var == "power" and lo is not None and lo < 0:
            _fail(f"{p}.min", f"power cannot be negative, got {lo}")
        if var == "reflectance":
            for name, b in (("min", lo), ("max", hi)):
                if b is not None and not 0 <= b <= 0.98:
                    _fail(f"{p}.{name}", f"a reflectance must lie in [0, 0.98], got {b}")
        if var == "exponent" and lo is not None and lo < 1:
            _fail(f"{p}.min", f"the spot exponent must be at least 1, got {lo}")
        spec.free.append(FreeVariable(f["object"], var, lo, hi))

    for i, g in enumerate(_list(data.get("goals", []), "goals")):
        p = f"goals[{i}]"
        _keys(g, ("term", "sense", "weight"), p)
        term = _one_of(g.get("term"), TERMS, f"{p}.term")
        sense = _one_of(g.get("sense", "min"), SENSES, f"{p}.sense")
        weight = _number(g.get("weight", 1.0), f"{p}.weight")
        if weight < 0:
            _fail(f"{p}.weight", f"must be non-negative (use sense to maximize), got {weight}")
        spec.goals.append(Goal(term, sense, weight))

    for i, c in enumerate(_list(data.get("constraints", []), "constraints")):
        p = f"constraints[{i}]"
        _keys(c, ("objects", "quantity", "stat", "op", "value"), p)
        objs = c.get("objects")
        if isinstance(objs, str):
            objs = [objs]
        if not isinstance(objs, list) or not objs or not all(isinstance(o, str) for o in objs):
            _fail(f"{p}.objects", f"expected a non-empty list of object names, got {c.get('objects')!r}")
        quantity = _one_of(c.get("quantity"), QUANTITIES, f"{p}.quantity")
        stat = _one_of(c.get("stat", "avg"), STATS, f"{p}.stat")
        op = _one_of(c.get("op"), OPS, f"{p}.op")
        if "value" not in c:
            _fail(p, "missing 'value'")
        value = _number(c["value"], f"{p}.value")
        if value < 0:
            _fail(f"{p}.value", f"{quantity} cannot be negative, got {value}")
        spec.constraints.append(Constraint(list(objs), quantity, stat, op, value))

    opt = data.get("optimizer", {})
    _keys(opt, OPTIMIZER_KEYS, "optimizer")
    method = _one_of(opt.get("method", "lbfgsb"), METHODS, "optimizer.method")
    iters = opt.get("max_iterations", 200)
    if isinstance(iters, bool) or not isinstance(iters, int) or iters < 1:
        _fail("optimizer.max_iterations", f"expected a positive integer, got {iters!r}")
    starts = opt.get("multi_start", 1)
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 1:
        _fail("optimizer.multi_start", f"expected a positive integer, got {starts!r}")
    spec.optimizer = {"method": method, "max_iterations": iters, "multi_start": starts}
    for key in ("adapt_brightness", "normalize_terms"):
        if key in opt:
            if not isinstance(opt[key], bool):
                _fail(f"optimizer.{key}", f"expected true or false, got {opt[key]!r}")
            spec.optimizer[key] = opt[key]
    return spec


SPEC_MAX_BYTES = 16 * 2**20  # a spec is a few kB; this keeps a wrong file (a log, an image) from being read
JSON_MAX_DIGITS = 30  # the longest integer literal accepted (Python refuses str -> int beyond 4300 digits)


class _JSONRefused(Exception):
    """A JSON literal the spec refuses (non-finite or huge number, duplicate key)."""


def _json_number(text: str):
    digits = len(text.lstrip("-"))
    if "." not in text and "e" not in text.lower() and digits > JSON_MAX_DIGITS:
        raise _JSONRefused(f"an integer of {digits} digits is out of range")
    value = float(text) if not text.lstrip("-").isdigit() else int(text)
    if isinstance(value, float) and not math.isfinite(value):
        raise _JSONRefused(f"the number {text[:40]} is out of range")
    return value


def _json_constant(name: str):
    raise _JSONRefused(f"{name} is not a JSON number (use a finite number)")


def _json_object(pairs):
    out = {}
    for key, value in pairs:
        if key in out:
            raise _JSONRefused(f"the key {json.dumps(key)} appears twice in one object")
        out[key] = value
    return out


def decode_spec_json(raw: bytes, name: str):
    """The JSON value of a spec file's bytes; any malformed input raises InputError naming the file."""
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{name}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})") from None
    try:
        return json.loads(text, parse_int=_json_number, parse_float=_json_number, parse_constant=_json_constant,
                          object_pairs_hook=_json_object)
    except json.JSONDecodeError as exc:
        raise InputError(f"{name}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    except _JSONRefused as exc:
        raise InputError(f"{name}: {exc}") from None
    except RecursionError:
        raise InputError(f"{name}: the JSON is nested too deeply") from None


def load_spec(path: str | Path) -> Spec:
    path = Path(path)
    try:
        with path.open("rb") as f:
            raw = f.read(SPEC_MAX_BYTES + 1)
    except OSError as exc:
        raise InputError(f"{path.name}: cannot read the spec file ({exc.strerror})") from None
    if len(raw) > SPEC_MAX_BYTES:
        raise InputError(f"{path.name}: larger than {SPEC_MAX_BYTES // 2**20} MB, not a spec file")
    data = decode_spec_json(raw, path.name)
    if not isinstance(data, dict):
        raise InputError(f"{path.name}: a spec is a JSON object ({{\"version\": 1, ...}}), got "
                         f"{type(data).__name__ if data is not None else 'null'}")
    try:
        return parse_spec(data)
    except InputError as exc:
        raise InputError(f"{path.name}: {exc}") from None


def validate_against_scene(spec: Spec, scene: Scene) -> None:
    """Objects exist and each free variable fits its object."""
    meshes = {m.name: m for m in scene.meshes}
    spots = {s.name for s in scene.spot_lights}
    lights = {lamp.name for lamp in scene.lights}
    known = sorted(set(meshes) | lights)
    for i, f in enumerate(spec.free):
        p = f"free[{i}]"
        if f.object not in meshes and f.object not in lights:
            _fail(f"{p}.object", f"no object named '{f.object}' in the scene" + _suggest(f.object, known))
        if f.variable == "power" and f.object in meshes and not meshes[f.object].is_emissive:
            _fail(p, f"'{f.object}' is a mesh without emission; power fits lights and emissive meshes")
        if f.variable == "reflectance" and f.object not in meshes:
            _fail(p, f"'{f.object}' is a light; reflectance fits mesh objects")
        if f.variable in ("direction", "exponent") and f.object not in spots:
            _fail(p, f"'{f.object}' is not a spot light; {f.variable} fits spot lights only")
    for i, c in enumerate(spec.constraints):
        for j, name in enumerate(c.objects):
            if name not in meshes:
                _fail(f"constraints[{i}].objects[{j}]", f"no mesh object named '{name}'" + _suggest(name, known))


def _suggest(name: str, known: list[str]) -> str:
    import difflib

    close = difflib.get_close_matches(name, known, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""
