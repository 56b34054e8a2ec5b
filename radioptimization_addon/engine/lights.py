"""Direct light: irradiance on every element side from point, spot and area lights and emissive
meshes, with ray-cast shadows.

Each light is a *source* with one scalar strength (its free "power" variable): Blender power P for
point, Blender-cone spot and area lights, flux Φ for a cos^n spot, emission strength S for an
emissive mesh. A source's direct irradiance is linear in its strength, so each source stores its
irradiance per unit strength, ``unit`` (2N, 3); a cos^n spot keeps its sample geometry so that the
irradiance and its derivatives with respect to direction and exponent can be re-evaluated without
casting rays again.

Element sides: side i < N is element i's front, N + i its back (see form_factors.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import light_units
from .meshing import Elements, sample_elements
from .photometry import luminance
from .raycast import RayCaster
from .sampling import stratified_unit_square
from .scene import AreaLight, PointLight, Scene, SpotLight


@dataclass
class SampleGeometry:
    """The sample points on the elements that a point source reaches (visible, not edge-on), as flat
    arrays: the unit direction from the source to each point, its geometric term cos θ / r² and the
    element side it lies on. Unreached samples are not stored (measured: half the work of a spot's
    re-evaluation on scripts/bench_optimize.py's office)."""

    direction: np.ndarray  # (M, 3) float32
    g: np.ndarray  # (M,) float64: |d·n| / r² (> 0)
    side: np.ndarray  # (M,) element side of each sample: i (front) or N + i (back)
    sides: int  # 2N
    samples: int  # S, samples per element

    def per_side(self, weight: np.ndarray | float = 1.0) -> np.ndarray:
        """Mean over each side's S samples of weight · g -> (2N,) (weight: scalar or per sample)."""
        return np.bincount(self.side, weights=weight * self.g, minlength=self.sides) / self.samples


@dataclass
class Source:
    name: str
    kind: str  # 'point' | 'spot' | 'spot_blender' | 'area' | 'emissive'
    strength: float
    color: np.ndarray
    unit: np.ndarray  # (2N, 3) irradiance per unit strength at the current direction/exponent
    reach: np.ndarray  # (2N,) bool: sides this source can light in some configuration
    geometry: SampleGeometry | None = None
    direction: np.ndarray | None = None  # spots
    exponent: float = 1.0  # cos^n spots
    emitter_elements: np.ndarray | None = None  # emissive meshes
    flux_per_strength: float = 0.0  # W of luminance-weighted flux per unit strength
    extra: dict = field(default_factory=dict)

    # ---- cos^n spots: irradiance as a function of (direction, exponent) ----
    def cosn_unit(self, direction: np.ndarray, exponent: float) -> np.ndarray:
        """Irradiance (2N,) per unit flux of a cos^n spot pointing along ``direction``."""
        c = np.clip(self.geometry.direction @ direction, 0.0, None)
        intensity = (exponent + 1.0) / (2.0 * np.pi) * c**exponent
        return self.geometry.per_side(intensity)

    def cosn_gradients(self, direction: np.ndarray, exponent: float, weight_side: np.ndarray):
        """For a scalar s = Σ_side w_side · h_side(V, n) (h per unit flux): ds/dV (3,) and ds/dn."""
        geo = self.geometry
        d = geo.direction.astype(np.float64)
        c = d @ direction
        lit = c > 0
        d, c = d[lit], c[lit]
        gw = weight_side[geo.side[lit]] * geo.g[lit] / geo.samples
        k = (exponent + 1.0) / (2.0 * np.pi)
        cn1 = c ** (exponent - 1.0)
        d_dir = (gw * k * exponent * cn1) @ d
        d_exp = float(gw @ (cn1 * c * (1.0 / (2.0 * np.pi) + k * np.log(c))))
        return d_dir, d_exp


def _sample_points(elements: Elements, samples: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Stratified points on every element (N, S, 3) and the normal of the piece each lies on."""
    uv = stratified_unit_square(rng, elements.count, samples)
    points, piece = sample_elements(elements, np.arange(elements.count), uv)
    return points, elements.piece_normal[piece]


def _point_geometry(elements: Elements, caster: RayCaster, points, eps: float, light_pos,
                    soft_radius: float = 0.0):
    """Visibility and cos/r² of sample points (points, normals) towards a point light at
    ``light_pos``. A soft radius R makes it cos/(r² + R²): Cycles' soft falloff of a point/spot light of
    radius R is d²/(d² + R²)."""
    points, normals = points
    side = np.sign(np.einsum("nsk,nsk->ns", light_pos[None, None, :] - points, normals))
    # Lift the origin off the surface towards the light's side, then aim from the lifted point, so the
    # shadow ray ends short of the light whatever its angle.
    origin = points + side[..., None] * normals * eps
    v = light_pos[None, None, :] - origin
    r = np.maximum(np.linalg.norm(v, axis=-1), 1e-9)
    to_light = v / r[..., None]
    cos = np.einsum("nsk,nsk->ns", to_light, normals)
    blocked = caster.occluded(
        origin.reshape(-1, 3), to_light.reshape(-1, 3), np.maximum(r - 2 * eps, 0).reshape(-1)
    ).reshape(r.shape)
    g = np.where(blocked, 0.0, cos / (r * r + soft_radius**2))
    element, sample = np.nonzero(g)
    n, samples = g.shape
    gs = g[element, sample]
    return SampleGeometry(
        direction=(-to_light[element, sample]).astype(np.float32), g=np.abs(gs),
        side=np.where(gs > 0, element, n + element), sides=2 * n, samples=samples,
    )


def _area_pairs(
    elements: Elements, caster: RayCaster, points: np.ndarray, light_pts: np.ndarray, light_normals,
    eps: float, two_sided: bool,
):
    """Direct transfer between element sample points (N, S, 3) and paired emitter points (N, S, 3):
    returns per-pair (cos_l/r², signed receiver cos, visibility) for one- or two-sided emitters."""
    points, normals = points
    side = np.sign(np.einsum("nsk,nsk->ns", light_pts - points, normals))
    origin = points + side[..., None] * normals * eps  # as in _point_geometry
    v = light_pts - origin  # receiver -> light
    r = np.maximum(np.linalg.norm(v, axis=-1), 1e-9)
    to_light = v / r[..., None]
    cos_r = np.einsum("nsk,nsk->ns", to_light, normals)
    cos_l = -np.einsum("nsk,nsk->ns", to_light, light_normals)
    cos_l = np.abs(cos_l) if two_sided else np.maximum(cos_l, 0.0)
    blocked = caster.occluded(
        origin.reshape(-1, 3), to_light.reshape(-1, 3), np.maximum(r - 2 * eps, 0).reshape(-1)
    ).reshape(r.shape)
    g = np.where(blocked | (r < 10 * eps), 0.0, cos_l * cos_r / (r * r))
    return g


def _split_sides(g_signed: np.ndarray, weight=1.0) -> np.ndarray:
    """Mean over samples of weight·g, front (g > 0) and back (g < 0) -> (2N,)."""
    return np.concatenate([np.mean(weight * np.maximum(g_signed, 0), axis=1),
                           np.mean(weight * np.maximum(-g_signed, 0), axis=1)])


def build_sources(
    scene: Scene,
    elements: Elements,
    caster: RayCaster,
    eps: float,
    samples: int = 4,
    area_samples: int = 32,
    seed: int = 1,
) -> list[Source]:
    """All direct-light sources of the scene, in the order lights then emissive meshes."""
    rng = np.random.default_rng(seed)
    n = elements.count
    sources: list[Source] = []
    if n == 0:
        return sources
    points = _sample_points(elements, samples, rng)

    for lamp in scene.point_lights:
        sources.append(_point_source(lamp, elements, caster, points, eps))
    for lamp in scene.spot_lights:
        sources.append(_spot_source(lamp, elements, caster, points, eps))
    area_points = _sample_points(elements, area_samples, rng) if (scene.area_lights or any(
        m.is_emissive for m in scene.meshes)) else None
    for lamp in scene.area_lights:
        sources.append(_area_source(lamp, elements, caster, area_points, eps, rng))
    for oid, mesh in enumerate(scene.meshes):
        if mesh.is_emissive:
            src = _emissive_source(oid, mesh, elements, caster, area_points, eps, rng)
            if src is not None:
                sources.append(src)
    return sources


def _soft_radius(lamp) -> float:
    return float(lamp.radius) if lamp.soft_falloff else 0.0


def _point_source(lamp: PointLight, elements, caster, points, eps) -> Source:
    geo = _point_geometry(elements, caster, points, eps, lamp.position, _soft_radius(lamp))
    # Cycles: intensity c·P/(4π) W/sr (light_units.point_intensity) -> irradiance I·cosθ/r².
    per_watt = light_units.point_intensity(1.0)
    h = geo.per_side() * per_watt
    return Source(
        name=lamp.name, kind="point", strength=float(lamp.power), color=lamp.color.copy(),
        unit=h[:, None] * lamp.color[None, :], reach=h > 0,
        flux_per_strength=float(luminance(lamp.color)),
    )


def _spot_source(lamp: SpotLight, elements, caster, points, eps) -> Source:
    geo = _point_geometry(elements, caster, points, eps, lamp.position, _soft_radius(lamp))
    reach = geo.per_side() > 0
    if lamp.model == "blender":
        # Cycles: on-axis P/(4π), smoothstep cone edge (light_units.blender_spot_intensity).
        cos_t = geo.direction.astype(np.float64) @ lamp.direction
        inten = light_units.blender_spot_intensity(1.0, cos_t, lamp.spot_size, lamp.spot_blend)
        h = geo.per_side(inten)
        return Source(
            name=lamp.name, kind="spot_blender", strength=float(lamp.power), color=lamp.color.copy(),
            unit=h[:, None] * lamp.color[None, :], reach=reach, geometry=geo,
            direction=lamp.direction.copy(), exponent=light_units.cosn_exponent_for_cone(
                lamp.spot_size, lamp.spot_blend),
            flux_per_strength=light_units.blender_spot_flux(1.0, lamp.spot_size, lamp.spot_blend)
            * float(luminance(lamp.color)),
            extra={"spot_size": lamp.spot_size, "spot_blend": lamp.spot_blend},
        )
    src = Source(
        name=lamp.name, kind="spot", strength=float(lamp.flux), color=lamp.color.copy(),
        unit=np.zeros((2 * elements.count, 3)), reach=reach, geometry=geo,
        direction=lamp.direction.copy(), exponent=float(lamp.exponent),
        flux_per_strength=float(luminance(lamp.color)),
    )
    src.unit = src.cosn_unit(src.direction, src.exponent)[:, None] * lamp.color[None, :]
    return src


def _area_source(lamp: AreaLight, elements, caster, points, eps, rng) -> Source:
    n, s = points[0].shape[:2]
    u, v = lamp.axes
    uv = stratified_unit_square(rng, n, s) * 2.0 - 1.0
    if lamp.shape in ("DISK", "ELLIPSE"):
        # concentric-free polar map of the square to the disk (uniform by area)
        rad = np.sqrt((uv[..., 0] + 1) / 2)
        phi = np.pi * (uv[..., 1] + 1)
        uv = np.stack([rad * np.cos(phi), rad * np.sin(phi)], axis=-1)
    lpts = lamp.center + uv[..., :1] * u + uv[..., 1:] * v
    normals = np.broadcast_to(lamp.normal, lpts.shape)
    g = _area_pairs(elements, caster, points, lpts, normals, eps, two_sided=False)
    # Cycles: radiance c·P/(π·A), one-sided (light_units.area_light_radiance); E = L·A·⟨cos cos / r²⟩.
    per_watt = light_units.area_light_radiance(1.0, lamp.area) * lamp.area
    h = _split_sides(g) * per_watt
    return Source(
        name=lamp.name, kind="area", strength=float(lamp.power), color=lamp.color.copy(),
        unit=h[:, None] * lamp.color[None, :], reach=h > 0,
        flux_per_strength=float(luminance(lamp.color)),
    )


def _emissive_source(oid, mesh, elements, caster, points, eps, rng) -> Source | None:
    em = np.nonzero((elements.object_id == oid) & np.any(elements.emission > 0, axis=1))[0]
    if not len(em):
        return None
    n, s = points[0].shape[:2]
    area = elements.area[em]
    total = float(area.sum())
    cdf = np.cumsum(area) / total
    # Stratified choice of emitter element (by area), then a uniform point on it.
    strata = (stratified_unit_square(rng, n, s)[..., 0]).reshape(-1)
    pick = em[np.minimum(np.searchsorted(cdf, strata), len(em) - 1)]
    bary_uv = rng.random((len(pick), 1, 2))
    lpts, lpiece = sample_elements(elements, pick, bary_uv)
    lpts = lpts.reshape(n, s, 3)
    normals = elements.piece_normal[lpiece].reshape(n, s, 3)
    g = _area_pairs(elements, caster, points, lpts, normals, eps, two_sided=True)  # (N, S)
    radiance = elements.emission[pick].reshape(n, s, 3)  # per unit strength
    # Cycles: emission strength S, colour c -> radiance c·S on both sides (light_units.emission_radiance).
    h = np.concatenate([np.mean(np.maximum(g, 0)[..., None] * radiance, axis=1),
                        np.mean(np.maximum(-g, 0)[..., None] * radiance, axis=1)]) * total
    # Emitted flux per unit strength: radiance·π per side, both sides.
    flux = float(np.sum(luminance(elements.emission[em]) * elements.area[em]) * np.pi * 2.0)
    return Source(
        name=mesh.name, kind="emissive", strength=float(mesh.emission_strength),
        color=np.ones(3), unit=h, reach=np.any(h > 0, axis=1), emitter_elements=em,
        flux_per_strength=flux,
    )
