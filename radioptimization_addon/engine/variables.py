"""Free variables of a lighting design, the lighting state they map to, and the chain rule from the
radiosity system's sensitivities back to the variables.

A ``VariableSet`` maps a flat vector x (physical units) to a ``LightingState``: source strengths s (K,),
per-element reflectance ρ (N, 3) and each source's direct irradiance per unit strength U_k (2N, 3).
Variables (one ``problem.FreeVariable`` each: object, variable, min, max):

- ``power``: the strength of a source: Blender power P (W) of point, Blender-cone spot and area lights,
  emission strength S of an emissive mesh, and the emitted flux Φ (W) of a cos^n spot. Default bounds
  [0, 10 × initial] (1000 when the initial strength is 0).
- ``reflectance``: ρ, the area-weighted luminance Y of a mesh object's reflectance. Each element keeps
  its hue: ρ_e = base_e · ρ / Y0 with Y0 the object's area-weighted Y in the scene (a black object is
  made grey). The upper bound is limited to 0.98 · Y0 / max channel, so no channel exceeds 0.98.
- ``direction``: a cos^n spot's axis V, two scalars (u, v) ∈ [−1, 1]² around the starting axis V0:
  (p, q) = (u·√(1 − v²/2), v·√(1 − u²/2)) maps the square smoothly onto the unit disc, and
  V = normalize(V0 + tan(θ_max)·(p·t1 + q·t2)) (gnomonic), with t1, t2 ⊥ V0. The direction therefore
  stays within θ_max of the start (``max`` in degrees, default 80°, less than 90°).
- ``exponent``: n of a cos^n spot, default bounds [1, 200], optimized on a log scale.

A Blender-cone spot (kind ``spot_blender``) whose direction or exponent is free becomes a cos^n spot
(paper eq. 4–6) with flux Φ = its Blender-cone flux and n = its ``exponent`` (the cone-matched value
from lights.py); its ``power`` variable, if free, is then Φ in W.

Optimizers work on normalized coordinates z ∈ [0, 1]ⁿ: z = (x − lo)/(hi − lo), or the same in ln x for
exponents; ``to_unit``/``from_unit``/``unit_scale`` convert.

Gradient (the adjoint method, see solver.py): for a scalar f of the solution the optimization layer
provides, over the active sides, ∂f/∂H (direct irradiance), ∂f/∂E (emitted exitance), ∂f/∂ρ (side
reflectance) and ∂f/∂s (explicit strength terms such as ``power``). ``gradient`` chains these to x:

    ∂f/∂s_k        = Σ ∂f/∂H ∘ U_k  +  Σ ∂f/∂E ∘ E_k  +  ∂f/∂s_k|explicit
    ∂f/∂ρ_object   = Σ_{sides of the object} ∂f/∂ρ_side · base / Y0
    ∂f/∂(V, n)     = Lights.cosn_gradients with side weights s_k · (∂f/∂H · colour), then through V(u, v)

``InfluenceFactors`` is the paper's §4.4 shortcut for power-only problems: B is linear in the strengths,
so one solve per source gives B(s) = Σ_k s_k B_k (and H, irradiance, R alike) without any further solve.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import light_units
from .errors import InputError
from .lights import cosn_key, kept_last
from .photometry import LUMINOUS_EFFICACY, luminance
from .problem import (
    DIRECTION_DEFAULT_DEG,
    EXPONENT_DEFAULT_MAX,
    EXPONENT_MIN,
    REFLECTANCE_MAX,
    VARIABLE_UNITS,
    FreeVariable,
)
from .radiosity import RadiosityModel, Solution
from .results import LightSetting, VariableResult
from .solver import SolveInfo

POWER_DEFAULT_FACTOR = 10.0  # default power upper bound = 10 × initial strength
POWER_DEFAULT_MAX_IF_ZERO = 1000.0
COLOURED_UNITS_KEPT = 4  # a spot's last coloured units per axis and exponent (VariableSet._coloured_unit)


@dataclass
class LightingState:
    """Everything a radiosity solve needs, for one point x."""

    strengths: np.ndarray  # (K,) source strengths
    reflectance: np.ndarray  # (N, 3) per element
    units: list[np.ndarray]  # per source (2N, 3): direct irradiance per unit strength
    flux_per_strength: np.ndarray  # (K,) luminance-weighted emitted W per unit strength
    spot_direction: dict[int, np.ndarray] = field(default_factory=dict)  # free cos^n spots
    spot_exponent: dict[int, float] = field(default_factory=dict)

    @property
    def emitted_flux(self) -> np.ndarray:
        """(K,) luminance-weighted flux emitted by each source, W."""
        return self.strengths * self.flux_per_strength


@dataclass
class Variable:
    """One free variable as the user named it (a direction takes two scalars of x)."""

    object: str
    variable: str
    index: slice  # into x
    source: int | None = None  # power, direction, exponent
    object_id: int | None = None  # reflectance
    before: object = None  # the scene's value (strength, ρ, direction list, n)
    lower: float | None = None  # physical bounds as reported (direction: None)
    upper: float | None = None  # (direction: max angle in degrees)


@dataclass
class _FreeSpot:
    source: int
    color: np.ndarray
    start_direction: np.ndarray
    t1: np.ndarray
    t2: np.ndarray
    tan_max: float
    direction_index: int | None  # index of u in x (v follows), or None if the direction is fixed
    exponent_index: int | None
    start_exponent: float


@dataclass
class _FreeReflectance:
    index: int
    object_id: int
    elements: np.ndarray  # element indices
    base: np.ndarray  # (n_o, 3) hue (scene reflectance, or grey for a black object)
    start_luminance: float  # Y0
    sides: np.ndarray  # active side indices of the object's elements
    side_base: np.ndarray  # (n_sides, 3) base of each of those sides


def emission_per_strength(model: RadiosityModel, k: int) -> np.ndarray | None:
    """Emitted exitance E (na, 3) of the active sides per unit strength of source k (emissive meshes;
    None for lights)."""
    src = model.sources[k]
    if src.kind != "emissive":
        return None
    e = np.zeros((model.n_active, 3))
    mask = np.isin(model.side_element, src.emitter_elements)
    e[mask] = np.pi * model.elements.emission[model.side_element[mask]]
    return e


def _tangent_basis(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(v[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(v, helper)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(v, t1)


class VariableSet:
    """The free variables of a design problem over a RadiosityModel."""

    def __init__(self, model: RadiosityModel, free: Sequence[FreeVariable], path: str = "free",
                 cosn: Sequence[int] = ()):
        """``free``: the problem's free variables, already validated (problem.py: names, kinds and
        bounds, and ``check_scene`` against the model's scene); what is left here depends on the model
        (default bounds, the per-channel reflectance limit of a coloured object). ``cosn``: sources that
        are cos^n spots even if only their power is free (a power subproblem of a problem that frees
        their shape, optimize/evaluation.py)."""
        self.model = model
        self.warnings: list[str] = []
        el = model.elements
        self.source_index = {src.name: k for k, src in enumerate(model.sources)}
        self._mesh_ids = mesh_ids = {name: i for i, name in enumerate(el.object_names)}
        specs = []
        for i, f in enumerate(free):
            where = f"{path}[{i}]"
            if f.variable == "reflectance" and f.object not in mesh_ids:
                raise InputError(f"{where}: object '{f.object}' has no surface (no faces with area)")
            if f.variable != "reflectance" and f.object not in self.source_index:
                raise InputError(f"{where}: '{f.object}' emits no light in the model")
            specs.append((where, f.object, f.variable, f.min, f.max))

        cosn_spots = sorted(
            {self.source_index[n] for _, n, k, _, _ in specs if k in ("direction", "exponent")} | set(cosn)
        )
        self.converted = [k for k in cosn_spots if model.sources[k].kind == "spot_blender"]

        # The starting lighting state (with converted spots).
        K = len(model.sources)
        self.base_strengths = model.strengths()
        self.base_flux_per_strength = np.array([src.flux_per_strength for src in model.sources])
        for k in self.converted:
            src = model.sources[k]
            cone_flux = light_units.blender_spot_flux(1.0, src.extra["spot_size"], src.extra["spot_blend"])
            self.base_strengths[k] = src.strength * cone_flux
            self.base_flux_per_strength[k] = float(luminance(src.color))
        self.base_units = [src.unit for src in model.sources]
        self._emission_unit = {
            k: emission_per_strength(model, k) for k in range(K) if model.sources[k].kind == "emissive"
        }

        self.variables: list[Variable] = []
        self._lower, self._upper, self._start, self._log, self._names = [], [], [], [], []
        self._power: list[tuple[int, int]] = []  # (x index, source)
        self._reflectance: list[_FreeReflectance] = []
        self.spots: dict[int, _FreeSpot] = {}
        for k in cosn_spots:
            src = model.sources[k]
            v0 = np.asarray(src.direction, dtype=np.float64)
            t1, t2 = _tangent_basis(v0)
            self.spots[k] = _FreeSpot(
                k,
                src.color.copy(),
                v0,
                t1,
                t2,
                np.tan(np.radians(DIRECTION_DEFAULT_DEG)),
                None,
                None,
                float(src.exponent),
            )

        add = {"power": self._free_power, "reflectance": self._free_reflectance,
               "direction": self._free_direction, "exponent": self._free_exponent}
        for where, name, kind, lo, hi in specs:
            self.variables.append(add[kind](where, name, lo, hi, len(self._start)))

        self.lower = np.array(self._lower, dtype=np.float64)
        self.upper = np.array(self._upper, dtype=np.float64)
        self.log_scale = np.array(self._log, dtype=bool)
        self.initial = np.clip(np.array(self._start, dtype=np.float64), self.lower, self.upper)
        self.names: list[tuple[str, str]] = self._names

    # ---- construction helpers ----
    def _free_power(self, where, name, lo, hi, start) -> Variable:
        """A source strength; default bounds [0, 10 × initial]."""
        k = self.source_index[name]
        s0 = float(self.base_strengths[k])
        lo = 0.0 if lo is None else float(lo)
        hi = (
            (POWER_DEFAULT_FACTOR * s0 if s0 > 0 else POWER_DEFAULT_MAX_IF_ZERO)
            if hi is None
            else float(hi)
        )
        self._check_bounds(where, lo, hi)
        self._add(f"{name}", "power", lo, hi, s0, False)
        self._power.append((start, k))
        return Variable(name, "power", slice(start, start + 1), source=k, before=s0, lower=lo, upper=hi)

    def _free_reflectance(self, where, name, lo, hi, start) -> Variable:
        """An object's luminance-weighted reflectance, its hue kept; no channel above 0.98."""
        model, el = self.model, self.model.elements
        oid = self._mesh_ids[name]
        idx = np.nonzero(el.object_id == oid)[0]
        if not len(idx):
            raise InputError(f"{where}: object '{name}' has no surface (no faces with area)")
        base = el.reflectance[idx].astype(np.float64)
        area = el.area[idx]
        y0 = float(area @ luminance(base) / area.sum())
        if y0 <= 1e-9:
            base = np.ones_like(base)
            y0 = 1.0
            self.warnings.append(f"'{name}' is black; its free reflectance is grey")
        limit = REFLECTANCE_MAX * y0 / float(base.max())
        lo = 0.0 if lo is None else float(lo)
        if hi is None or hi > limit:
            if hi is not None:
                self.warnings.append(
                    f"{where}.max: limited to {limit:.4f} so that no colour channel of "
                    f"'{name}' exceeds {REFLECTANCE_MAX}"
                )
            hi = limit
        if lo >= hi:
            raise InputError(
                f"{where}.min: {lo} must be below the upper bound {hi:.4f} ({REFLECTANCE_MAX} per "
                f"channel limits the luminance of '{name}' to {limit:.4f})"
            )
        self._add(name, "reflectance", lo, hi, y0, False)
        pos = np.full(el.count, -1, dtype=np.int64)
        pos[idx] = np.arange(len(idx))
        in_obj = pos[model.side_element] >= 0
        sides = np.nonzero(in_obj)[0]
        self._reflectance.append(
            _FreeReflectance(start, oid, idx, base, y0, sides, base[pos[model.side_element[sides]]])
        )
        return Variable(
            name, "reflectance", slice(start, start + 1), object_id=oid, before=y0, lower=lo, upper=hi
        )

    def _free_direction(self, where, name, lo, hi, start) -> Variable:
        """A cos^n spot's axis: two scalars (u, v) within the largest angle ``hi`` (degrees)."""
        k = self.source_index[name]
        angle = DIRECTION_DEFAULT_DEG if hi is None else float(hi)
        spot = self.spots[k]
        spot.tan_max = float(np.tan(np.radians(angle)))
        spot.direction_index = start
        self._add(name, "direction.u", -1.0, 1.0, 0.0, False)
        self._add(name, "direction.v", -1.0, 1.0, 0.0, False)
        return Variable(
            name,
            "direction",
            slice(start, start + 2),
            source=k,
            before=spot.start_direction.tolist(),
            lower=None,
            upper=angle,
        )

    def _free_exponent(self, where, name, lo, hi, start) -> Variable:
        """A cos^n spot's exponent, on a log scale; default bounds [1, 200]."""
        k = self.source_index[name]
        lo = EXPONENT_MIN if lo is None else float(lo)
        hi = EXPONENT_DEFAULT_MAX if hi is None else float(hi)
        self._check_bounds(where, lo, hi)
        spot = self.spots[k]
        spot.exponent_index = start
        self._add(name, "exponent", lo, hi, spot.start_exponent, True)
        return Variable(
            name,
            "exponent",
            slice(start, start + 1),
            source=k,
            before=spot.start_exponent,
            lower=lo,
            upper=hi,
        )

    @staticmethod
    def _check_bounds(where, lo, hi):
        if not lo < hi:
            raise InputError(f"{where}: impossible bounds: min ({lo}) must be less than max ({hi})")

    def _add(self, name, label, lo, hi, start, log):
        self._lower.append(lo)
        self._upper.append(hi)
        self._start.append(start)
        self._log.append(log)
        self._names.append((name, label))

    # ---- sizes, kinds ----
    @property
    def size(self) -> int:
        return len(self.lower)

    @property
    def power_variables(self) -> list[tuple[int, int]]:
        """(index in x, source index) of every free power."""
        return list(self._power)

    @property
    def power_only(self) -> bool:
        """Only source strengths are free: B is linear in x (influence factors apply)."""
        return all(v.variable == "power" for v in self.variables) and not self.converted

    @property
    def bounds(self) -> list[tuple[float, float]]:
        return list(zip(self.lower.tolist(), self.upper.tolist(), strict=True))

    # ---- normalized coordinates ----
    def _span(self):
        lo, hi = self.lower.copy(), self.upper.copy()
        lo[self.log_scale] = np.log(lo[self.log_scale])
        hi[self.log_scale] = np.log(hi[self.log_scale])
        return lo, hi - lo

    def to_unit(self, x: np.ndarray) -> np.ndarray:
        lo, span = self._span()
        xs = np.array(x, dtype=np.float64)
        xs[self.log_scale] = np.log(np.maximum(xs[self.log_scale], 1e-300))
        return (xs - lo) / span

    def from_unit(self, z: np.ndarray) -> np.ndarray:
        lo, span = self._span()
        xs = lo + np.asarray(z, dtype=np.float64) * span
        xs[self.log_scale] = np.exp(xs[self.log_scale])
        return xs

    def unit_scale(self, z: np.ndarray) -> np.ndarray:
        """dx/dz (diagonal), so that ∂f/∂z = ∂f/∂x · dx/dz."""
        _, span = self._span()
        scale = span.copy()
        scale[self.log_scale] *= self.from_unit(z)[self.log_scale]
        return scale

    # ---- x -> lighting state ----
    def _direction(self, spot: _FreeSpot, x: np.ndarray):
        """Spot axis V and dV/du, dV/dv (both (3,); zeros if the direction is fixed)."""
        if spot.direction_index is None:
            return spot.start_direction, np.zeros(3), np.zeros(3)
        u, v = float(x[spot.direction_index]), float(x[spot.direction_index + 1])
        su, sv = np.sqrt(1.0 - 0.5 * v * v), np.sqrt(1.0 - 0.5 * u * u)
        p, q = u * su, v * sv
        vt = spot.start_direction + spot.tan_max * (p * spot.t1 + q * spot.t2)
        norm = np.linalg.norm(vt)
        direction = vt / norm
        d_vt_du = spot.tan_max * (su * spot.t1 - 0.5 * u * v / sv * spot.t2)
        d_vt_dv = spot.tan_max * (-0.5 * u * v / su * spot.t1 + sv * spot.t2)
        proj = (np.eye(3) - np.outer(direction, direction)) / norm
        return direction, proj @ d_vt_du, proj @ d_vt_dv

    def aim(self, k: int, direction: np.ndarray) -> tuple[float, float] | None:
        """The (u, v) of spot ``k``'s free axis that points along ``direction`` (the inverse of
        ``_direction``'s map), or None if that is θ_max or more away from the starting axis."""
        spot = self.spots[k]
        d = np.asarray(direction, dtype=np.float64)
        along = float(d @ spot.start_direction)
        if along <= 0.0:
            return None
        vt = d / along - spot.start_direction
        p, q = float(vt @ spot.t1) / spot.tan_max, float(vt @ spot.t2) / spot.tan_max
        if p * p + q * q >= 1.0:
            return None
        # the inverse of the square-to-disc map (p, q) = (u·√(1 − v²/2), v·√(1 − u²/2))
        r2, s = p * p - q * q, 2.0 * np.sqrt(2.0)
        u = 0.5 * (np.sqrt(max(2.0 + r2 + s * p, 0.0)) - np.sqrt(max(2.0 + r2 - s * p, 0.0)))
        v = 0.5 * (np.sqrt(max(2.0 - r2 + s * q, 0.0)) - np.sqrt(max(2.0 - r2 - s * q, 0.0)))
        return float(np.clip(u, -1.0, 1.0)), float(np.clip(v, -1.0, 1.0))

    def _exponent(self, spot: _FreeSpot, x: np.ndarray) -> float:
        return spot.start_exponent if spot.exponent_index is None else float(x[spot.exponent_index])

    def state(self, x: np.ndarray) -> LightingState:
        x = np.asarray(x, dtype=np.float64)
        strengths = self.base_strengths.copy()
        for i, k in self._power:
            strengths[k] = x[i]
        reflectance = self.model.elements.reflectance
        if self._reflectance:
            reflectance = reflectance.copy()
            for r in self._reflectance:
                reflectance[r.elements] = r.base * (x[r.index] / r.start_luminance)
        units = list(self.base_units)
        directions, exponents = {}, {}

        def spot_unit(k: int):
            spot = self.spots[k]
            direction, _, _ = self._direction(spot, x)
            n = self._exponent(spot, x)
            return direction, n, self._coloured_unit(k, direction, n)

        spots = list(self.spots)  # the spots side by side (each is its own Source's work)
        for k, (direction, n, unit) in zip(spots, self.model.transport.map(spot_unit, spots), strict=True):
            units[k] = unit
            directions[k], exponents[k] = direction, n
        return LightingState(
            strengths, reflectance, units, self.base_flux_per_strength.copy(), directions, exponents
        )

    def _coloured_unit(self, k: int, direction: np.ndarray, n: float) -> np.ndarray:
        """Spot ``k``'s irradiance per unit strength (2N, 3) at an axis and exponent, in its colour: the
        last ``COLOURED_UNITS_KEPT`` per spot kept (read-only). A forward-difference model
        (BoundProblem.sensitivities) makes a state per variable, and all but a spot's own steps hold its
        axis and beam: before, each state computed every spot's unit again (18% of a polish's time on
        the conference room, most of it the spot's c^n at a direction its own cache had let go)."""
        def coloured() -> np.ndarray:
            unit = self.model.sources[k].cosn_unit(direction, n)[:, None] * self.spots[k].color[None, :]
            unit.flags.writeable = False
            return unit

        kept = self.__dict__.setdefault("_coloured_units", {}).setdefault(k, [])
        return kept_last(kept, cosn_key(direction, n), coloured, COLOURED_UNITS_KEPT)

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_coloured_units", None)  # (a worker process computes its own)
        return state

    def emission_unit(self, k: int) -> np.ndarray | None:
        return self._emission_unit.get(k)

    # ---- gradient chain ----
    def gradient(
        self,
        x: np.ndarray,
        state: LightingState,
        d_direct: np.ndarray,
        d_emission: np.ndarray,
        d_side_reflectance: np.ndarray | None,
        d_strength: np.ndarray | None,
    ) -> np.ndarray:
        """∂f/∂x from the sensitivities of f to the direct irradiance H, emitted exitance E and side
        reflectance ρ of the active sides (na, 3), and explicit strength derivatives (K,)."""
        x = np.asarray(x, dtype=np.float64)
        model = self.model
        active = model.active
        grad = np.zeros(self.size)
        d_all = np.zeros((2 * model.elements.count, 3))  # over all sides: a dot with each unit, no gathers
        d_all[active] = d_direct

        def power(item: tuple[int, int]) -> float:
            g = float(np.vdot(d_all, state.units[item[1]]))
            e = self._emission_unit.get(item[1])
            if e is not None:
                g += float(np.sum(d_emission * e))
            return g

        def shape(k: int) -> tuple:
            spot = self.spots[k]
            weight = state.strengths[k] * (d_all @ spot.color)
            direction, dv_du, dv_dv = self._direction(spot, x)
            d_dir, d_exp = model.sources[k].cosn_gradients(direction, self._exponent(spot, x), weight,
                                                           spot.exponent_index is not None)
            return float(d_dir @ dv_du), float(d_dir @ dv_dv), d_exp

        # the powers' dot products and the spots' shape gradients side by side (model.transport.map)
        shaped = [k for k, spot in self.spots.items()
                  if spot.direction_index is not None or spot.exponent_index is not None]
        parts = model.transport.map(lambda job: power(job[1]) if job[0] else shape(job[1]),
                                    [(True, item) for item in self._power] + [(False, k) for k in shaped])
        for (i, k), g in zip(self._power, parts, strict=False):
            grad[i] = g + (float(d_strength[k]) if d_strength is not None else 0.0)
        for r in self._reflectance:
            if d_side_reflectance is not None:
                grad[r.index] = float(np.sum(d_side_reflectance[r.sides] * r.side_base)) / r.start_luminance
        for k, (du, dv, d_exp) in zip(shaped, parts[len(self._power):], strict=True):
            spot = self.spots[k]
            if spot.direction_index is not None:
                grad[spot.direction_index] = du
                grad[spot.direction_index + 1] = dv
            if spot.exponent_index is not None:
                grad[spot.exponent_index] = d_exp
        return grad

    # ---- light at points (work planes) ----
    def point_gradient(self, x: np.ndarray, state: LightingState, sources: list, g: np.ndarray) -> np.ndarray:
        """∂/∂x of the direct part of Σ g ∘ H at M points (g: (M, 3)); the indirect part goes through
        the adjoint solve (its cotangent on R)."""
        from .work_planes import state_units

        x = np.asarray(x, dtype=np.float64)
        m = len(g)
        grad = np.zeros(self.size)
        units = state_units(sources, m, state)
        for i, k in self._power:
            grad[i] = float(np.sum(g * units[k]))
        for k, spot in self.spots.items():
            if spot.direction_index is None and spot.exponent_index is None:
                continue
            weight = np.zeros(2 * m)
            weight[:m] = state.strengths[k] * (g @ spot.color)
            direction, dv_du, dv_dv = self._direction(spot, x)
            d_dir, d_exp = sources[k].cosn_gradients(direction, self._exponent(spot, x), weight,
                                                     spot.exponent_index is not None)
            if spot.direction_index is not None:
                grad[spot.direction_index] += float(d_dir @ dv_du)
                grad[spot.direction_index + 1] += float(d_dir @ dv_dv)
            if spot.exponent_index is not None:
                grad[spot.exponent_index] += d_exp
        return grad

    # ---- results ----
    def values(self, x: np.ndarray) -> list:
        """The value of each variable: a float, or [x, y, z] for a direction."""
        x = np.asarray(x, dtype=np.float64)
        out = []
        for var in self.variables:
            if var.variable == "direction":
                out.append(self._direction(self.spots[var.source], x)[0].tolist())
            else:
                out.append(float(x[var.index.start]))
        return out

    def results(self, x: np.ndarray) -> list[VariableResult]:
        """Each variable before and at x (direction: max = the largest angle in degrees; reflectance:
        ``scale``, the factor applied to the object's colour; power of a cos^n spot is its flux in W)."""
        out = []
        for var, value in zip(self.variables, self.values(x), strict=True):
            scale = 1.0
            if var.variable == "reflectance":
                scale = value / var.before if var.before else 0.0
            lumens, cosn = None, False
            unit = VARIABLE_UNITS[var.variable]
            if var.variable == "power":
                k = var.source
                unit = "" if self.model.sources[k].kind == "emissive" else unit
                lumens = LUMINOUS_EFFICACY * float(self.base_flux_per_strength[k])
                cosn = k in self.spots
            out.append(VariableResult(var.object, var.variable, value, var.before, var.lower, var.upper, unit, scale,
                                      lumens, cosn))
        return out

    def light_settings(self, x: np.ndarray) -> list[LightSetting]:
        """For every source touched by a variable, what to write back: strength, emitted flux, and for
        cos^n spots direction, exponent, the Blender power of equal on-axis intensity and the closest
        Blender cone."""
        state = self.state(x)
        touched = sorted({k for _, k in self._power} | set(self.spots))
        out = []
        for k in touched:
            src = self.model.sources[k]
            common = dict(object=src.name, kind="spot" if k in self.spots else src.kind,
                          strength=float(state.strengths[k]), flux_W=float(state.emitted_flux[k]))
            if k in self.spots:
                n = state.spot_exponent[k]
                size, blend = light_units.cone_for_cosn(n)
                out.append(LightSetting(
                    **common,
                    direction=state.spot_direction[k].tolist(),
                    exponent=float(n),
                    blender_power_W=float(light_units.cosn_blender_power(state.strengths[k], n)),
                    spot_size=float(size),
                    spot_blend=float(blend),
                    converted=k in self.converted,
                ))
            else:
                out.append(LightSetting(**common))
        return out


def _digest(values: np.ndarray) -> bytes:
    """A key for an array's exact values (InfluenceFactors' shared columns)."""
    return hashlib.blake2b(np.ascontiguousarray(values).view(np.uint8), digest_size=16).digest()


class InfluenceFactors:
    """The paper's influence factors (§4.4): with reflectances and spot shapes fixed, radiosity is
    linear in the source strengths, so one solve per source gives, for any strengths s,

        B(s) = Σ_k s_k (E_k + R_k),   H(s) = Σ_k s_k U_k,   irradiance(s) = Σ_k s_k (U_k + F R_k)

    in O(N · sources) without a solve (live previews, power-only optimizations). Only the sources in
    ``sources`` (default: all) can change; the others are lumped into one extra solve at the strengths
    given (default: the model's).

    ``column_cache``: a dict shared by influence factors of one model, which keeps each solve (a source's,
    or the lumped ones') keyed by the reflectance and the direct light it solved for: the power
    subproblems of method auto's hops (optimize/multistart.py) then solve only the sources a hop
    changed (a hop that turns one spot: that spot's column). A column taken from it is the array a solve
    would give here (the solves start cold), so the result does not depend on what it holds."""

    def __init__(
        self,
        model: RadiosityModel,
        reflectance: np.ndarray | None = None,
        units: list[np.ndarray] | None = None,
        sources: list[int] | None = None,
        strengths: np.ndarray | None = None,
        column_cache: dict | None = None,
    ):
        self.model = model
        K = len(model.sources)
        self.sources = list(range(K)) if sources is None else [int(k) for k in sources]
        self.fixed_strengths = (
            model.strengths() if strengths is None else np.asarray(strengths, np.float64).copy()
        )
        units = [src.unit for src in model.sources] if units is None else units
        rho = model.side_values(model.elements.reflectance if reflectance is None else reflectance)
        na = model.n_active
        columns = [[k] for k in self.sources]
        fixed = [k for k in range(K) if k not in set(self.sources) and self.fixed_strengths[k] != 0]
        if fixed:
            columns.append(fixed)
        n_col = len(columns)
        self._direct = np.zeros((n_col, na, 3))
        self._emission = np.zeros((n_col, na, 3))
        self._reflected = np.zeros((n_col, na, 3))
        self._irradiance = np.zeros((n_col, na, 3))
        iterations, worst, ok = 0, 0.0, True
        rho_key = None if column_cache is None else _digest(rho)
        for c, group in enumerate(columns):
            lumped = bool(fixed) and c == n_col - 1  # the fixed sources at their own strengths
            for k in group:
                w = self.fixed_strengths[k] if lumped else 1.0
                self._direct[c] += w * units[k][model.active]
                e = emission_per_strength(model, k)
                if e is not None:
                    self._emission[c] += w * e
            key = None if column_cache is None else (rho_key, tuple(group), _digest(self._direct[c]))
            if key is not None and key in column_cache:
                self._reflected[c], self._irradiance[c], info = column_cache[key]
            else:
                r, info = model.transport.solve(rho, rho * self._direct[c], chain_channels=True)
                self._reflected[c] = r
                self._irradiance[c] = self._direct[c] + info.product
                if key is not None:
                    column_cache[key] = (self._reflected[c].copy(), self._irradiance[c].copy(), info)
            iterations += info.iterations
            worst = max(worst, info.residual)
            ok &= info.converged
        self._radiosity = self._emission + self._reflected
        # What an optimizer's evaluations need, per element (the visible side): B and irradiance side by
        # side, so that one product of N·6 values per source gives both (a Solution over all sides is
        # built only when asked for).
        self._element = np.stack(
            [np.stack([model.element_values(r), model.element_values(h)]) for r, h in zip(
                self._radiosity, self._irradiance, strict=True)]
        )  # (n_col, 2, N, 3)
        self.info = SolveInfo(iterations, worst, bool(ok))
        self._has_fixed = bool(fixed)

    @property
    def solves(self) -> int:
        return len(self._direct)

    def _weights(self, strengths: np.ndarray) -> np.ndarray:
        s = np.asarray(strengths, dtype=np.float64)
        w = s[self.sources]
        return np.append(w, 1.0) if self._has_fixed else w

    def _combine(self, arr: np.ndarray, strengths) -> np.ndarray:
        """Σ_c w_c arr[c] for arr (n_col, ...)."""
        return (self._weights(strengths) @ arr.reshape(len(arr), -1)).reshape(arr.shape[1:])

    def radiosity(self, strengths) -> np.ndarray:
        """B (na, 3) of the active sides for source strengths (K,)."""
        return self._combine(self._radiosity, strengths)

    def reflected(self, strengths) -> np.ndarray:
        return self._combine(self._reflected, strengths)

    def irradiance(self, strengths) -> np.ndarray:
        """Incident irradiance (na, 3), direct + interreflected."""
        return self._combine(self._irradiance, strengths)

    def direct(self, strengths) -> np.ndarray:
        return self._combine(self._direct, strengths)

    def solution(self, strengths) -> Solution:
        return Solution(
            radiosity=self.radiosity(strengths),
            reflected=self.reflected(strengths),
            irradiance=self.irradiance(strengths),
            direct=self.direct(strengths),
            info=SolveInfo(0, self.info.residual, self.info.converged),
        )

    def element_fields(self, strengths) -> tuple[np.ndarray, np.ndarray]:
        """B and incident irradiance (N, 3) of each element's visible side."""
        b, h = self._combine(self._element, strengths)
        return b, h

    def source_element_fields(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """∂(B, irradiance)/∂s_k (N, 3 each) of each element's visible side: source ``k``'s fields at unit
        strength (one of ``sources``)."""
        b, h = self._element[self.sources.index(int(k))]
        return b, h

    def element_radiosity(self, strengths) -> np.ndarray:
        """B (N, 3) of each element's visible side."""
        return self.element_fields(strengths)[0]

    def reflected_gradient(self, d_reflected: np.ndarray) -> np.ndarray:
        """∂f/∂s (K,) for a scalar f with ∂f/∂R of the active sides (na, 3) given (zero for the lumped
        fixed sources): Σ d_reflected ∘ R_k."""
        g = np.zeros(len(self.model.sources))
        n = len(self.sources)
        g[self.sources] = self._reflected[:n].reshape(n, -1) @ np.asarray(d_reflected).reshape(-1)
        return g

    def strength_gradient(self, d_radiosity: np.ndarray, d_irradiance: np.ndarray) -> np.ndarray:
        """∂f/∂s (K,) for a scalar f with ∂f/∂B and ∂f/∂irradiance of the elements (N, 3) given (zero for
        the lumped fixed sources)."""
        g = np.zeros(len(self.model.sources))
        n = len(self.sources)
        d = np.stack([d_radiosity, d_irradiance]).reshape(-1)
        g[self.sources] = self._element[:n].reshape(n, -1) @ d
        return g
