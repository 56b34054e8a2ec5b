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

from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from functools import cached_property, partial

import numpy as np
from scipy.spatial import cKDTree

from . import light_units
from .meshing import Elements, piece_corner_rows, sample_elements, sum_rows
from .photometry import luminance
from .raycast import RayCaster
from .sampling import stratified_unit_square
from .scene import AreaLight, PointLight, Scene, SpotLight

COSN_KEPT = 2  # a cos^n spot's last evaluations kept (Source._cosn_lit)
COSN_NEGLIGIBLE = 1e-12  # ... and the c^n below which a sample counts as unlit


def cosn_key(direction: np.ndarray, exponent: float) -> tuple:
    """What a cos^n spot's irradiance depends on besides its fixed geometry: its axis's bits and exponent."""
    return np.asarray(direction, dtype=np.float64).tobytes(), float(exponent)


def kept_last(kept: list, key, make, count: int):
    """The value under ``key`` in ``kept`` (a list of (key, value), the newest last), moved to the end;
    else ``make()``'s, added, the oldest dropped beyond ``count``."""
    for i, (known, value) in enumerate(kept):
        if known == key:
            kept.append(kept.pop(i))
            return value
    value = make()
    kept.append((key, value))
    del kept[:-count]
    return value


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

    def direction64(self) -> np.ndarray:
        """``direction`` in float64, kept after the first call (a spot re-evaluated at every optimizer
        step converted it each time)."""
        if getattr(self, "_direction64", None) is None:
            self._direction64 = self.direction.astype(np.float64)
        return self._direction64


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
    emitter: Emitter | None = None  # area lights and emissive meshes, as triangles
    flux_per_strength: float = 0.0  # W of luminance-weighted flux per unit strength
    extra: dict = field(default_factory=dict)
    # _cosn_lit's last COSN_KEPT (key, (unit, at, c, c^n, side, g)), the newest last (kept_last)
    _cosn_kept: list = field(default_factory=list, repr=False, compare=False)

    # ---- cos^n spots: irradiance as a function of (direction, exponent) ----
    def _cosn_lit(self, direction: np.ndarray, exponent: float) -> tuple:
        """(unit, at, c, c^n, side, g) at a direction and exponent: the samples ``at`` whose c^n
        exceeds ``COSN_NEGLIGIBLE`` (c their cosine to the axis; the others, behind the spot or far off
        its axis, count as 0: measured on the conference room's n = 25 spots, two thirds of the samples,
        whose powers were most of an evaluation's direct-light arithmetic), their c, c^n, sides and
        geometric terms, and the irradiance per unit flux (2N,). The last ``COSN_KEPT`` are kept:
        cosn_unit and cosn_gradients at the same design (an evaluation and its gradient) share one, a
        design whose other variables moved (a power change) does not evaluate this spot again, and
        forward differences (BoundProblem.sensitivities: a step of this spot's direction, then one of
        another variable at this spot's design) evaluate it once per step of its own."""
        key = cosn_key(direction, exponent)

        def lit() -> tuple:
            geo = self.geometry
            c = geo.direction64() @ direction
            at = np.flatnonzero(c > np.exp(np.log(COSN_NEGLIGIBLE) / max(float(exponent), 1e-12)))
            c = c.take(at)
            cn = c**exponent
            side, g = geo.side.take(at), geo.g.take(at)
            # float64 also when no sample is lit (bincount of nothing is int64, weights or not)
            unit = np.bincount(side, weights=cn * g, minlength=geo.sides).astype(np.float64, copy=False)
            unit *= (exponent + 1.0) / (2.0 * np.pi) / geo.samples
            unit.flags.writeable = False
            return unit, at, c, cn, side, g

        return kept_last(self._cosn_kept, key, lit, COSN_KEPT)

    def cosn_unit(self, direction: np.ndarray, exponent: float) -> np.ndarray:
        """Irradiance (2N,) per unit flux of a cos^n spot pointing along ``direction`` (kept for the
        last direction and exponent, see _cosn_lit). Read-only."""
        return self._cosn_lit(direction, exponent)[0]

    def cosn_gradients(self, direction: np.ndarray, exponent: float, weight_side: np.ndarray,
                       exponent_gradient: bool = True):
        """For a scalar s = Σ_side w_side · h_side(V, n) (h per unit flux): ds/dV (3,) and ds/dn (0.0
        unless ``exponent_gradient``)."""
        geo = self.geometry
        _, at, c, cn, side, g = self._cosn_lit(direction, exponent)
        gw = weight_side[side] * g
        k = (exponent + 1.0) / (2.0 * np.pi)
        d_dir = (gw * (cn / c)) @ geo.direction64()[at] * (k * exponent / geo.samples)
        d_exp = 0.0
        if exponent_gradient:
            d_exp = float(gw @ (cn * (1.0 / (2.0 * np.pi) + k * np.log(c)))) / geo.samples
        return d_dir, d_exp


SAMPLE_ELEMENTS_PER_CHUNK = 1 << 13  # elements whose sample points are placed at once (_sample_points)


def _sample_points(elements: Elements, samples: int, rng, corners: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Stratified points on every element (N, S, 3) and the normal of the piece each lies on, placed in
    chunks of elements. ``corners``: meshing.piece_corner_rows(elements), when the caller has them."""
    n = elements.count
    placed = ElementSamples(elements, stratified_unit_square(rng, n, samples),
                            piece_corner_rows(elements) if corners is None else corners)
    points, normals = np.empty((n, samples, 3)), np.empty((n, samples, 3))
    for a in range(0, n, SAMPLE_ELEMENTS_PER_CHUNK):
        b = min(a + SAMPLE_ELEMENTS_PER_CHUNK, n)
        placed.place(a, b, out=(points[a:b], normals[a:b]))
    return points, normals


@dataclass
class ElementSamples:
    """Stratified sample points on every element, placed when a chunk of elements asks for them
    (``place``): the area sources' 32 points per element were 2 × 50 MB of float64 at 67k elements, and
    on a machine where fresh memory is slow to touch (a VM) placing them cost more than computing them
    again per source."""

    elements: Elements
    uv: np.ndarray  # (N, S, 2) float32 unit-square pattern
    corners: np.ndarray  # meshing.piece_corner_rows(elements)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (*self.uv.shape[:2], 3)

    def place(self, a: int, b: int, out: tuple[np.ndarray, np.ndarray] | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """Points (b − a, S, 3) on elements a..b − 1 and the normals of their pieces; ``out``: the two
        arrays to write them into."""
        points, piece = sample_elements(self.elements, np.arange(a, b), self.uv[a:b], corners=self.corners)
        if out is None:
            return points, self.elements.piece_normal.take(piece, axis=0)
        out[0][...] = points
        np.take(self.elements.piece_normal, piece, axis=0, out=out[1], mode="clip")  # 'raise' buffers out=
        return out


def _shadow_rays(caster: RayCaster, points, normals, targets, eps: float, threads: int | None = None,
                 front_only: bool = False):
    """Shadow rays from sample points (points, normals (..., 3)) to targets (..., 3) or one target (3,),
    coordinate by coordinate (arithmetic on (..., 3) arrays runs numpy's loops 3 values at a time). Each
    origin is lifted off its surface towards its target's side, and the ray aims from the lifted point,
    so it ends short of the target whatever its angle. Returns ``blocked`` (...) bool (something lies
    in between), ``facing`` = (target − point)·normal, ``offset`` = target − point and ``unit``, the
    unit direction from the lifted origin, per coordinate (lists of 3 float64 arrays (...)), and ``r``,
    the lifted origin's distance. ``front_only``: only points whose normal faces the target cast
    (the others count as blocked)."""
    shape = points.shape[:-1]
    offset = [targets[..., j] - points[..., j] for j in range(3)]
    facing = offset[0] * normals[..., 0]
    facing += offset[1] * normals[..., 1]
    facing += offset[2] * normals[..., 2]
    lift = np.sign(facing)
    lift *= eps
    origin = np.empty(shape + (3,), dtype=np.float32)  # what Embree takes
    direction = np.empty(shape + (3,), dtype=np.float32)
    unit, r = [], np.zeros(shape)
    for j in range(3):
        o = lift * normals[..., j]
        o += points[..., j]
        origin[..., j] = o
        w = np.subtract(targets[..., j], o, out=o)
        unit.append(w)
        r += w * w
    np.sqrt(r, out=r)
    np.maximum(r, 1e-9, out=r)
    for j in range(3):
        unit[j] /= r
        direction[..., j] = unit[j]
    distance = np.maximum(r - 2 * eps, 0)
    if front_only:
        cast = facing > 0
        blocked = np.ones(shape, dtype=bool)
        blocked[cast] = caster.occluded(origin[cast], direction[cast], distance[cast], threads)
    else:  # every sample casts: no masked copies of the rays
        blocked = caster.occluded(origin.reshape(-1, 3), direction.reshape(-1, 3), distance.reshape(-1),
                                  threads).reshape(shape)
    return blocked, facing, offset, unit, r


def _point_geometry(caster: RayCaster, points, eps: float, light_pos, soft_radius: float = 0.0,
                    threads: int | None = None, front_only: bool = False):
    """Visibility and cos/r² of sample points (points, normals) towards a point light at
    ``light_pos``. A soft radius R makes it cos/(r² + R²): Cycles' soft falloff of a point/spot light of
    radius R is d²/(d² + R²). ``front_only``: only points whose normal faces the light cast a shadow ray
    (sensors read their front side only; the others' back side is left dark)."""
    points, normals = points
    blocked, cos, v, _, _ = _shadow_rays(caster, points, normals, np.asarray(light_pos, dtype=np.float64), eps,
                                         threads, front_only)
    # the geometric term of the point itself (not of the lifted origin): exact at the point
    r2 = v[0] * v[0]
    r2 += v[1] * v[1]
    r2 += v[2] * v[2]
    r = np.sqrt(r2)
    np.maximum(r, 1e-9, out=r)
    cos /= r
    r2 = np.square(r, out=r2)
    r2 += soft_radius**2
    cos /= r2
    g = np.where(blocked, 0.0, cos)
    n, samples = g.shape
    at = np.flatnonzero(g)  # the reached samples, flat (one gather each below, not 2-D fancy indexing)
    element = at // samples
    gs = g.reshape(-1).take(at)
    rs = r.reshape(-1).take(at)
    direction = np.empty((len(gs), 3), dtype=np.float32)
    for j in range(3):
        direction[:, j] = -v[j].reshape(-1).take(at) / rs
    return SampleGeometry(
        direction=direction, g=np.abs(gs), side=np.where(gs > 0, element, n + element), sides=2 * n,
        samples=samples,
    )


def build_sources(
    scene: Scene,
    elements: Elements,
    caster: RayCaster,
    eps: float,
    samples: int = 4,
    area_samples: int = 32,
    seed: int = 1,
    progress=None,
) -> list[Source]:
    """All direct-light sources of the scene, in the order lights then emissive meshes.
    ``progress(fraction)`` is called after each point or spot light and after each chunk of an area
    source, the fraction by work: shadow rays per element (an area source's closed form counted as
    as many again)."""
    rng = np.random.default_rng(seed)
    n = elements.count
    sources: list[Source] = []
    if n == 0:
        return sources
    corners = piece_corner_rows(elements)  # every placement of points below gathers from them (72 B per piece)
    points = _sample_points(elements, samples, rng, corners=corners)
    emissive = [(oid, m) for oid, m in enumerate(scene.meshes) if m.is_emissive]
    lamps = [(partial(_point_source, elements=elements, seed=[seed, 43, k], corners=corners), lamp)
             for k, lamp in enumerate(scene.point_lights)]
    lamps += [(partial(_spot_source, elements=elements, seed=[seed, 41, k], corners=corners), lamp)
              for k, lamp in enumerate(scene.spot_lights)]
    area_work = 2 * area_samples
    total = max(1, len(lamps) * samples + (len(scene.area_lights) + len(emissive)) * area_work)

    def step(work: float):
        if progress is not None:
            progress(min(1.0, work / total))

    step(0)
    # point and spot lights, one per thread (each casts its own shadow rays on one thread)
    with ThreadPoolExecutor(caster.threads) as pool:
        lit = [pool.submit(job[0], job[1], caster, points, eps, threads=1) for job in lamps]
        for k, future in enumerate(lit):
            sources.append(future.result())
            step((k + 1) * samples)
    # the area sources' points: their pattern drawn here (after the lamps' points), each chunk's points
    # placed by the chunk that casts from them
    area_points = (ElementSamples(elements, stratified_unit_square(rng, n, area_samples), corners)
                   if (scene.area_lights or emissive) else None)
    done = len(lamps) * samples
    for k, lamp in enumerate(scene.area_lights):
        sources.append(_area_source(lamp, caster, area_points, eps, rng,
                                    progress=lambda f, d=done + k * area_work: step(d + f * area_work)))
    done += len(scene.area_lights) * area_work
    for k, (oid, mesh) in enumerate(emissive):
        src = _emissive_source(oid, mesh, elements, caster, area_points, eps, rng,
                               progress=lambda f, d=done + k * area_work: step(d + f * area_work))
        if src is not None:
            sources.append(src)
    step(total)
    return sources


def _soft_radius(lamp) -> float:
    return float(lamp.radius) if lamp.soft_falloff else 0.0


def _point_source(lamp: PointLight, caster, points, eps, elements: Elements | None = None,
                  threads: int | None = None, front_only: bool = False, seed=None,
                  corners: np.ndarray | None = None) -> Source:
    """``elements`` (with ``points`` on them): every lit side gets its exact mean (``_exact_point_means``;
    the shadows on the elements near the lamp from more points, seeded by ``seed``). Without: points are
    points (sensors)."""
    geo = _point_geometry(caster, points, eps, lamp.position, _soft_radius(lamp), threads, front_only)
    # Cycles: intensity c·P/(4π) W/sr (light_units.point_intensity) -> irradiance I·cosθ/r².
    per_watt = light_units.point_intensity(1.0)
    h = geo.per_side()
    if elements is not None and _soft_radius(lamp) == 0.0:
        _exact_point_means(h, geo, points, caster, eps, elements, lamp.position, np.random.default_rng(seed),
                           threads, corners)
    h = h * per_watt
    return Source(
        name=lamp.name, kind="point", strength=float(lamp.power), color=lamp.color.copy(),
        unit=h[:, None] * lamp.color[None, :], reach=h > 0,
        flux_per_strength=float(luminance(lamp.color)),
    )


def triangle_solid_angles(tris: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Unsigned solid angle (sr) of triangles (M, 3, 3) seen from the point p (Van Oosterom &
    Strackee 1983): tan(Ω/2) = |a·(b×c)| / (abc + (a·b)c + (a·c)b + (b·c)a), a, b, c the corners
    relative to p."""
    a, b, c = (tris[:, k] - p for k in range(3))
    la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
    triple = np.abs(np.einsum("mk,mk->m", a, np.cross(b, c)))
    denom = la * lb * lc + np.einsum("mk,mk->m", a, b) * lc + np.einsum("mk,mk->m", a, c) * lb \
        + np.einsum("mk,mk->m", b, c) * la
    return 2.0 * np.arctan2(triple, denom)


def _exact_point_means(h: np.ndarray, geo: SampleGeometry, points, caster, eps: float, elements: Elements,
                       light_pos, rng, threads: int | None = None, corners: np.ndarray | None = None):
    """Replace the sampled mean of cos θ / r² by its exact value on every element side lit by an
    isotropic point light: ∫ cos θ / r² dA over a flat piece is the solid angle it subtends from the
    light, so side mean = Σ_pieces Ω / A, times the fraction of the side's points that see the light
    (shadows stay sampled: from the base points ``points``, whose rays are ``geo``, and on the elements
    within ``NEAR_POINT_RADII`` element radii of the light from ``NEAR_POINT_SHADOW_SAMPLES`` stratified
    points each, drawn with ``rng``). Next to a lamp the field varies like 1/r³ across an element, and a
    handful of samples there is what made the brightness of a ceiling above a lamp (P ∝ L^2.35) swing by
    several percent between ray seeds: with exact means within four radii alone, the conference room's
    ceiling elements just beyond them (0.38 m from a lamp, 0.16 m wide) still came out 1.5× apart from
    seed to seed, and its baseline brightness 1.3% apart over five seeds. In place on h (2N,)."""
    n = elements.count
    tri = elements.piece_tri
    omega = triangle_solid_angles(tri, light_pos)
    front = np.einsum("mk,mk->m", light_pos - tri.mean(axis=1), elements.piece_normal) > 0
    el = elements.piece_element
    exact = np.bincount(np.where(front, el, n + el), weights=omega, minlength=2 * n) / np.tile(elements.area, 2)
    # visible fraction per side: lit points over the points facing the light from that side
    faced, lit = _faced_and_lit(points, geo, light_pos)
    radius = np.sqrt(elements.area / np.pi)
    near = np.flatnonzero(np.linalg.norm(elements.centroid - light_pos, axis=1)
                          < NEAR_POINT_RADII * np.maximum(radius, 1e-12))
    if len(near):
        at, piece = sample_elements(elements, near, stratified_unit_square(rng, len(near), NEAR_POINT_SHADOW_SAMPLES),
                                    corners=corners)
        near_points = (at, elements.piece_normal[piece])
        sides = np.concatenate([near, n + near])
        faced[sides], lit[sides] = _faced_and_lit(
            near_points, _point_geometry(caster, near_points, eps, light_pos, 0.0, threads), light_pos)
    visible = np.divide(lit, faced, out=np.zeros(2 * n), where=faced > 0)
    h[:] = exact * visible


def _faced_and_lit(points, geo: SampleGeometry, light_pos) -> tuple[np.ndarray, np.ndarray]:
    """Per side of the points' elements (front sides, then back sides: (2M,) each, float64): how many of
    its points face the light, and how many of those see it (``geo``: the points' rays to the light)."""
    sample_points, normals = points
    facing = np.einsum("nsk,nsk->ns", light_pos[None, None, :] - sample_points, normals)
    faced = np.concatenate([(facing > 0).sum(axis=1), (facing < 0).sum(axis=1)]).astype(np.float64)
    return faced, np.bincount(geo.side, minlength=geo.sides).astype(np.float64)


def beam_half_angle(exponent: float) -> float:
    """The half-intensity half-angle of a cos^n beam (radians): cos^n θ = 1/2."""
    return float(np.arccos(0.5 ** (1.0 / max(float(exponent), 1e-9))))


def beam_sample_counts(lamp: SpotLight, elements: Elements, base: int) -> np.ndarray:
    """Sample points per element (N,) that resolve a spot's narrowest beam (its exponent, a Blender
    cone's cos^n twin, or ``lamp.max_exponent``, what a study may set): an element subtending angle α from the lamp gets
    (α / δ)² samples, δ its half-intensity angle over BEAM_SAMPLES_PER_HALF_WIDTH, rounded up to the
    base count or a count of BEAM_SAMPLE_COUNTS (capped at the largest). Four samples per element were
    9–26% of the brightest element off under n = 5–60 spots 0.3–1 m over a floor of 0.3 m elements
    (test_near_field.py), and an optimizer found the seed whose samples missed a pool (the conference
    room's ceiling cap met on one seed's model, 6,700–7,200 lx against 5,000 with 64 samples). Capped
    at 256, the ceiling elements beside a spot there (0.2 m wide, 0.35 m from it: 1,600 samples asked)
    still came out ±2.6% apart from seed to seed on the one its ceiling cap binds on; 4,096 leaves ±0.4%."""
    own = (lamp.exponent if lamp.model == "cosn"
           else light_units.cosn_exponent_for_cone(lamp.spot_size, lamp.spot_blend))  # a cone's cos^n twin
    delta = beam_half_angle(max(own, lamp.max_exponent)) / BEAM_SAMPLES_PER_HALF_WIDTH
    radius = np.sqrt(elements.area / np.pi)
    d = np.linalg.norm(elements.centroid - lamp.position, axis=1)
    alpha = 2.0 * radius / np.maximum(d - radius, radius)  # the element's angular size (an upper bound)
    counts = np.array([base, *[c for c in BEAM_SAMPLE_COUNTS if c > base]])
    need = (alpha / delta) ** 2
    return counts[np.minimum(np.searchsorted(counts, need), len(counts) - 1)]


def _merged_geometry(base: SampleGeometry, n: int, parts: list[tuple[np.ndarray, SampleGeometry]]) -> SampleGeometry:
    """``base`` (S samples per element on all n elements) with the elements of each part (element
    indices, their own geometry at S' samples each) replaced: a part's samples weigh S / S' (so that
    per_side's mean over S still is each side's mean), and base samples of those elements dropped."""
    replaced = np.zeros(n, dtype=bool)
    for el, _ in parts:
        replaced[el] = True
    keep = ~replaced[base.side % n]
    direction, g, side = [base.direction[keep]], [base.g[keep]], [base.side[keep]]
    for el, geo in parts:
        local = geo.side % len(el)
        direction.append(geo.direction)
        g.append(geo.g * (base.samples / geo.samples))
        side.append(el[local] + np.where(geo.side >= len(el), n, 0))
    return SampleGeometry(direction=np.concatenate(direction), g=np.concatenate(g), side=np.concatenate(side),
                          sides=2 * n, samples=base.samples)


def _spot_source(lamp: SpotLight, caster, points, eps, threads: int | None = None, front_only: bool = False,
                 elements: Elements | None = None, seed=None, corners: np.ndarray | None = None) -> Source:
    """``elements`` (with ``points`` on them): the spot's beam is resolved on each element
    (beam_sample_counts; more samples, seeded by ``seed``, where the base points would not resolve
    it; ``corners``: meshing.piece_corner_rows(elements), when the caller has them). Without: points
    are points (sensors)."""
    geo = _point_geometry(caster, points, eps, lamp.position, _soft_radius(lamp), threads, front_only)
    if elements is not None:
        counts = beam_sample_counts(lamp, elements, points[0].shape[1])
        rng = np.random.default_rng(seed)
        parts = []
        for count in np.unique(counts[counts > points[0].shape[1]]):
            if corners is None:
                corners = piece_corner_rows(elements)
            el = np.flatnonzero(counts == count)
            at, piece = sample_elements(elements, el, stratified_unit_square(rng, len(el), int(count)),
                                        corners=corners)
            parts.append((el, _point_geometry(caster, (at, elements.piece_normal[piece]), eps, lamp.position,
                                              _soft_radius(lamp), threads)))
        if parts:
            geo = _merged_geometry(geo, elements.count, parts)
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
        unit=np.zeros((2 * len(points[0]), 3)), reach=reach, geometry=geo,
        direction=lamp.direction.copy(), exponent=float(lamp.exponent),
        flux_per_strength=float(luminance(lamp.color)),
    )
    src.unit = src.cosn_unit(src.direction, src.exponent)[:, None] * lamp.color[None, :]
    return src


# ---- area and emissive sources: the unoccluded integral in closed form, visibility by shadow rays ----

PLANE_TOLERANCE = 1e-2  # × the ray offset: a triangle this close to a receiver's plane lies in it
ANALYTIC_PAIRS_PER_CHUNK = 1 << 16  # (point, emitter triangle) pairs evaluated at once (~40 MB)
DIRECT_PAIRS_PER_CHUNK = 1 << 16  # (point, emitter point) pairs per chunk of an area source
NEAR_RADII = 4.0  # closed form for emitter triangles within this many of their radii
BEAM_SAMPLES_PER_HALF_WIDTH = 6.0  # cos^n spots: samples across the narrowest beam's half-intensity angle
BEAM_SAMPLE_COUNTS = (16, 64, 256, 1024, 4096)  # samples per element where the base count does not resolve a beam
NEAR_POINT_RADII = 4.0  # point lights: the elements within this many element radii (_exact_point_means)
NEAR_POINT_SHADOW_SAMPLES = 256  # ... count their visible fraction from this many points each
ANALYTIC_POINTS = 8  # points per element where the closed form is evaluated
SENSOR_CLOSED_FORM_PAIRS = 20_000_000  # sensors get the closed form for every emitter triangle up to this


def _clip_above(rel: np.ndarray, normals: np.ndarray, tolerance: float):
    """Triangles ``rel`` (M, T, 3, 3), given relative to receiver points, clipped to the half-space
    above each receiver's plane (n·x > tolerance): a closed polygon of 6 slots (M, T, 6, 3), with
    repeated vertices where it has fewer (zero-length edges add nothing)."""
    d = np.einsum("mtjk,mk->mtj", rel, normals)
    inside = d > tolerance
    nxt = [1, 2, 0]
    dn = d[..., nxt]
    cross = inside != inside[..., nxt]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(cross, (tolerance - d) / (dn - d), 0.0)
    hit = rel + t[..., None] * (rel[..., nxt, :] - rel)
    slots = np.stack([rel[..., 0, :], hit[..., 0, :], rel[..., 1, :], hit[..., 1, :], rel[..., 2, :], hit[..., 2, :]],
                     axis=-2)
    valid = np.stack([inside[..., 0], cross[..., 0], inside[..., 1], cross[..., 1], inside[..., 2], cross[..., 2]],
                     axis=-1)
    # forward-fill invalid slots with the previous valid one (cyclically; two rounds reach every slot)
    for _ in range(2):
        for k in range(6):
            prev = (k - 1) % 6
            take = ~valid[..., k] & valid[..., prev]
            slots[..., k, :] = np.where(take[..., None], slots[..., prev, :], slots[..., k, :])
            valid[..., k] |= take
    return slots, valid.any(axis=-1)


def polygon_factor_pairs(points: np.ndarray, normals: np.ndarray, tris: np.ndarray,
                         tolerance: float = 1e-9) -> np.ndarray:
    """∫ cos θ_r cos θ_e / r² dA over emitter triangle q as seen from receiver point q, for Q pairs
    (points, normals (Q, 3), tris (Q, 3, 3)): the receiver side its normal points to, unoccluded, in
    closed form (Lambert: ½ Σ_edges β_i n·γ̂_i, the triangle clipped to the receiver's hemisphere,
    ``tolerance`` metres above its plane: a triangle in the receiver's own plane sends nothing).
    Orientation-free (both sides of the emitter)."""
    q = len(points)
    out = np.zeros(q)
    for a in range(0, q, ANALYTIC_PAIRS_PER_CHUNK):
        b = min(a + ANALYTIC_PAIRS_PER_CHUNK, q)
        rel = tris[a:b] - points[a:b, None, :]  # (Q, 3, 3)
        nrm = normals[a:b]
        d = np.einsum("qjk,qk->qj", rel, nrm)
        above = np.all(d > tolerance, axis=1)  # most pairs: the whole triangle above, no clipping
        crossing = ~above & np.any(d > tolerance, axis=1)
        res = np.zeros(b - a)
        res[above] = _lambert(rel[above], nrm[above])
        if crossing.any():
            poly, _ = _clip_above(rel[crossing][:, None], nrm[crossing], tolerance)
            res[crossing] = _lambert(poly[:, 0], nrm[crossing])
        out[a:b] = res
    return out


def _lambert(poly: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """½ |Σ_edges β_i n·γ̂_i| of closed polygons (Q, K, 3) relative to their receivers."""
    # coordinate by coordinate (np.cross and einsum over (Q, K, 3) arrays were half of the closed form)
    p = [poly[..., j] for j in range(3)]
    q = [np.roll(c, -1, axis=-1) for c in p]  # each edge's end
    c = [p[1] * q[2] - p[2] * q[1], p[2] * q[0] - p[0] * q[2], p[0] * q[1] - p[1] * q[0]]  # p × q
    cn = np.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
    beta = np.arctan2(cn, p[0] * q[0] + p[1] * q[1] + p[2] * q[2])
    proj = c[0] * normals[:, None, 0] + c[1] * normals[:, None, 1] + c[2] * normals[:, None, 2]
    proj /= np.where(cn > 0, cn, 1.0)
    return 0.5 * np.abs(np.sum(beta * proj, axis=-1))


def polygon_factor(points: np.ndarray, normals: np.ndarray, tris: np.ndarray, tolerance: float = 1e-9) -> np.ndarray:
    """``polygon_factor_pairs`` for every (point, triangle) pair: (M, T)."""
    m, t = len(points), len(tris)
    pi, ti = np.repeat(np.arange(m), t), np.tile(np.arange(t), m)
    return polygon_factor_pairs(points[pi], normals[pi], tris[ti], tolerance).reshape(m, t)


@dataclass
class Emitter:
    """An area source as triangles: an area light (one-sided) or the emitting pieces of an emissive
    mesh (two-sided), with its radiance per triangle per unit strength."""

    tris: np.ndarray  # (T, 3, 3)
    normals: np.ndarray  # (T, 3) unit
    radiance: np.ndarray  # (T, 3) W/(m² sr) per unit strength
    one_sided: bool

    def __post_init__(self):
        self.area = 0.5 * np.linalg.norm(np.cross(self.tris[:, 1] - self.tris[:, 0], self.tris[:, 2] - self.tris[:, 0]),
                                         axis=1)
        self.cdf = np.cumsum(self.area) / self.area.sum()
        self.centroid = self.tris.mean(axis=1)
        self.tri_radius = np.linalg.norm(self.tris - self.centroid[:, None, :], axis=2).max(axis=1)
        self.tree = cKDTree(self.centroid)
        self.lo, self.hi = self.tris.reshape(-1, 3).min(axis=0), self.tris.reshape(-1, 3).max(axis=0)

    def sample(self, u: np.ndarray, v: np.ndarray, w: np.ndarray):
        """Points on the emitter, uniform by area, from uniform u (picks the triangle), v, w."""
        t = np.minimum(np.searchsorted(self.cdf, u), len(self.cdf) - 1)
        su = np.sqrt(v)
        weights = (1 - su, su * (1 - w), su * w)
        # coordinate by coordinate from the corners' rows (arithmetic on (..., 3) arrays is slow)
        corners = self.corner_rows
        out = np.empty(t.shape + (3,))
        for j in range(3):
            c = weights[0] * corners[j].take(t)
            c += weights[1] * corners[3 + j].take(t)
            c += weights[2] * corners[6 + j].take(t)
            out[..., j] = c
        return out, t

    @cached_property
    def corner_rows(self) -> np.ndarray:
        """The triangles' corners coordinate by coordinate (9, T): row 3·k + j is corner k's coordinate j."""
        return np.ascontiguousarray(self.tris.reshape(-1, 9).T)

    @cached_property
    def normal_rows(self) -> np.ndarray:
        """The triangles' unit normals coordinate by coordinate (3, T)."""
        return np.ascontiguousarray(self.normals.T)

    @cached_property
    def radiance_luminance(self) -> np.ndarray:
        """Luminance of each triangle's radiance (T,)."""
        return luminance(self.radiance)


def area_light_emitter(lamp: AreaLight, segments: int = 48) -> Emitter:
    """A Blender area light as triangles: a rectangle's two, or a fan inscribed in the ellipse with its
    radius scaled so the polygon's area is the ellipse's."""
    u, v = lamp.axes
    c = lamp.center
    if lamp.shape in ("DISK", "ELLIPSE"):
        a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        scale = np.sqrt(2 * np.pi / (segments * np.sin(2 * np.pi / segments)))
        ring = c + scale * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
        tris = np.stack([np.broadcast_to(c, ring.shape), ring, np.roll(ring, -1, axis=0)], axis=1)
    else:
        k = lamp.corners
        tris = np.array([[k[0], k[1], k[2]], [k[0], k[2], k[3]]])
    # Cycles: radiance c·P/(π·A), one-sided (light_units.area_light_radiance).
    radiance = light_units.area_light_radiance(1.0, lamp.area) * lamp.color
    normal = lamp.normal
    return Emitter(tris, np.broadcast_to(normal, (len(tris), 3)).copy(),
                   np.broadcast_to(radiance, (len(tris), 3)).copy(), one_sided=True)


def emissive_mesh_emitter(elements: Elements, emitter_elements: np.ndarray) -> Emitter:
    """The pieces of an emissive mesh's emitting elements; radiance per unit strength on both sides
    (Cycles: emission strength S, colour c -> radiance c·S per side, light_units.emission_radiance)."""
    pieces = np.concatenate([np.arange(elements.piece_start[e], elements.piece_start[e + 1]) for e in emitter_elements])
    return Emitter(elements.piece_tri[pieces], elements.piece_normal[pieces],
                   elements.emission[elements.piece_element[pieces]], one_sided=False)


def emitter_irradiance(emitter: Emitter, points: np.ndarray, normals: np.ndarray, caster: RayCaster, eps: float,
                       rng, analytic_points: int, same_point: bool = False, all_near: bool = False,
                       progress=None) -> np.ndarray:
    """Irradiance per unit strength (G, 2, 3) on the front (along the normals) and back of G groups of S
    sample points (points, normals: (G, S, 3); or an ElementSamples as ``points`` and None), averaged
    over each group: an element's sample points, or one sensor repeated S times (``same_point``).

    For the emitter triangles near a point (within NEAR_RADII of their radii) the unoccluded integral is
    taken in closed form (``polygon_factor_pairs``, at the first ``analytic_points`` points of the
    group) and multiplied by the visible fraction that the shadow rays to paired emitter points on those
    triangles find: exact when nothing is in the way, however close the point (a contact edge, 1 cm
    from a strip). The farther triangles get the paired points' estimate as it is (their integrand
    varies little over them), so the cost grows with the receivers near the emitter, not with all.
    ``all_near``: the closed form for every triangle (sensors, when points × triangles is affordable)."""
    g, s = points.shape[:2]
    out = np.zeros((g, 2, 3))
    if g == 0:
        return out
    rows = max(1, DIRECT_PAIRS_PER_CHUNK // s)
    base = int(rng.integers(1 << 62))  # each chunk its own generator: the result does not depend on threads

    def chunk(a: int):
        b = min(a + rows, g)
        at = points.place(a, b) if normals is None else (points[a:b], normals[a:b])
        out[a:b] = _emitter_chunk(emitter, *at, caster, eps, np.random.default_rng([base, a]), analytic_points,
                                  same_point, all_near)
        return b - a

    with ThreadPoolExecutor(caster.threads) as pool:
        done = 0
        for future in as_completed([pool.submit(chunk, a) for a in range(0, g, rows)]):  # as each chunk ends
            done += future.result()
            if progress is not None:
                progress(done / g)
    return out


def _emitter_chunk(emitter, points, normals, caster, eps, rng, analytic_points, same_point, all_near):
    """One chunk of emitter_irradiance (its shadow rays on the calling thread)."""
    g, s = points.shape[:2]
    uv = stratified_unit_square(rng, g, s)
    lpts, lt = emitter.sample(uv[..., 0].astype(np.float64), uv[..., 1].astype(np.float64), rng.random((g, s)))
    blocked, _, _, to_light, r = _shadow_rays(caster, points, normals, lpts, eps, threads=1)
    visible = ~blocked
    cos_r = to_light[0] * normals[..., 0]
    cos_r += to_light[1] * normals[..., 1]
    cos_r += to_light[2] * normals[..., 2]
    emitter_normal = emitter.normal_rows
    cos_e = to_light[0] * emitter_normal[0].take(lt)
    cos_e += to_light[1] * emitter_normal[1].take(lt)
    cos_e += to_light[2] * emitter_normal[2].take(lt)
    cos_e = np.maximum(-cos_e, 0.0) if emitter.one_sided else np.abs(cos_e)
    cos_r *= cos_e
    cos_r /= r * r
    w = np.where(r < 10 * eps, 0.0, cos_r)  # signed by the receiver's side
    del cos_r, cos_e, to_light
    # (point, emitter triangle) pairs nearer than NEAR_RADII of the triangle's radii, compared squared
    centroid = emitter.centroid
    gap = (points[..., 0] - centroid[:, 0].take(lt)) ** 2
    gap += (points[..., 1] - centroid[:, 1].take(lt)) ** 2
    gap += (points[..., 2] - centroid[:, 2].take(lt)) ** 2
    near_pair = gap < (NEAR_RADII * emitter.tri_radius.take(lt)) ** 2
    near_pair |= all_near
    radiance = [emitter.radiance[:, c].take(lt) for c in range(3)]
    lum = emitter.radiance_luminance.take(lt)
    # closed form at the first analytic points of each group, for the triangles near each point
    na = 1 if same_point else min(s, analytic_points)
    p = points[:, :na].reshape(-1, 3)
    nrm = normals[:, :na].reshape(-1, 3)
    if all_near:
        pi, ti = np.repeat(np.arange(len(p)), len(emitter.tris)), np.tile(np.arange(len(emitter.tris)), len(p))
    else:
        reach = NEAR_RADII * float(emitter.tri_radius.max())
        box_gap = np.maximum(np.maximum(emitter.lo - p, p - emitter.hi), 0.0)
        cand = np.nonzero(np.einsum("qk,qk->q", box_gap, box_gap) < reach * reach)[0]  # near its bounding box
        # every (point, triangle centroid) pair within reach, as arrays (a list per point cost a Python
        # loop over the points: ~10% of the direct-light stage on the living room), in (point, triangle) order
        pairs = (cKDTree(p[cand]).sparse_distance_matrix(emitter.tree, reach, output_type="ndarray")
                 if len(cand) else np.zeros(0, dtype=[("i", np.int64), ("j", np.int64), ("v", np.float64)]))
        order = np.lexsort((pairs["j"], pairs["i"]))
        pi, ti = cand[pairs["i"][order]], pairs["j"][order].astype(np.int64)
        keep = np.linalg.norm(p[pi] - emitter.centroid[ti], axis=1) < NEAR_RADII * emitter.tri_radius[ti]
        pi, ti = pi[keep], ti[keep]
    out = np.zeros((g, 2, 3))
    total_area = float(emitter.area.sum())
    for k, sign in enumerate((1.0, -1.0)):
        ws = np.maximum(sign * w, 0.0)
        # far triangles: the paired points' estimate E = A · ⟨L cos cos / r² · V⟩ over samples on them
        far = ws * visible * ~near_pair
        for c in range(3):
            out[:, k, c] = total_area * np.mean(far * radiance[c], axis=1)
        if not len(pi):
            continue
        factor = polygon_factor_pairs(p[pi], sign * nrm[pi], emitter.tris[ti], PLANE_TOLERANCE * eps)
        if emitter.one_sided:
            factor *= np.einsum("qk,qk->q", p[pi] - emitter.tris[ti, 0], emitter.normals[ti]) > 0
        unoccluded = sum_rows(pi, factor[:, None] * emitter.radiance[ti], len(p)).reshape(g, na, 3).mean(axis=1)
        # near triangles' visible fraction, from the samples that fell on them
        wn = ws * lum * near_pair
        ratio = np.divide((wn * visible).sum(1), wn.sum(1), out=np.ones(g), where=wn.sum(1) > 0)
        out[:, k] += unoccluded * ratio[:, None]
    return out


def _groups(points) -> tuple:
    """emitter_irradiance's (points, normals) from ElementSamples or a (points, normals) pair."""
    return (points, None) if isinstance(points, ElementSamples) else points


def _area_source(lamp: AreaLight, caster, points, eps, rng, same_point=False, progress=None) -> Source:
    emitter = area_light_emitter(lamp)
    h = emitter_irradiance(emitter, *_groups(points), caster, eps, rng, ANALYTIC_POINTS, same_point,
                           all_near=same_point, progress=progress)
    h = np.concatenate([h[:, 0], h[:, 1]])  # (2N, 3) per watt
    return Source(
        name=lamp.name, kind="area", strength=float(lamp.power), color=lamp.color.copy(),
        unit=h, reach=np.any(h > 0, axis=1), flux_per_strength=float(luminance(lamp.color)),
        emitter=emitter,
    )


def _emissive_source(oid, mesh, elements, caster, points, eps, rng, progress=None) -> Source | None:
    em = np.nonzero((elements.object_id == oid) & np.any(elements.emission > 0, axis=1))[0]
    if not len(em):
        return None
    emitter = emissive_mesh_emitter(elements, em)
    h = emitter_irradiance(emitter, *_groups(points), caster, eps, rng, ANALYTIC_POINTS, progress=progress)
    h = np.concatenate([h[:, 0], h[:, 1]])
    # Emitted flux per unit strength: radiance·π per side, both sides.
    flux = float(np.sum(luminance(elements.emission[em]) * elements.area[em]) * np.pi * 2.0)
    return Source(
        name=mesh.name, kind="emissive", strength=float(mesh.emission_strength),
        color=np.ones(3), unit=h, reach=np.any(h > 0, axis=1), emitter_elements=em,
        flux_per_strength=flux, emitter=emitter,
    )


def sources_at_points(scene: Scene, sources: list[Source], caster: RayCaster, points: np.ndarray,
                      normals: np.ndarray, eps: float, visibility_samples: int, seed: int,
                      front_only: bool = False) -> list[Source]:
    """The scene's sources (``sources``, as build_sources made them) evaluated at M points with unit
    normals (M, 3) instead of on elements: each unit (2M, 3) holds the irradiance per unit strength
    along each normal in its first M rows (the rest: behind). Point and spot lights exactly (one shadow
    ray each); area lights and emissive meshes in closed form times the visible fraction of
    ``visibility_samples`` shadow rays per point. cos^n spots keep their sample geometry, so
    ``cosn_unit`` and ``cosn_gradients`` work at the points as on elements. ``front_only``: point and
    spot lights cast shadow rays only from the points facing them (their rows behind stay 0)."""
    rng = np.random.default_rng([seed, 12])
    single = (points[:, None, :], normals[:, None, :])
    repeated = (np.repeat(points[:, None, :], visibility_samples, axis=1),
                np.repeat(normals[:, None, :], visibility_samples, axis=1))
    lamps = {id(src): lamp for src, lamp in zip(sources, [*scene.point_lights, *scene.spot_lights,
                                                              *scene.area_lights], strict=False)}
    out = []
    for src in sources:
        if src.kind == "point":
            out.append(_point_source(lamps[id(src)], caster, single, eps, front_only=front_only))
        elif src.kind in ("spot", "spot_blender"):
            at = _spot_source(lamps[id(src)], caster, single, eps, front_only=front_only)
            if src.kind == "spot":  # keep the model's current state (an optimization may have moved it)
                at.direction, at.exponent = src.direction.copy(), src.exponent
                at.unit = at.cosn_unit(at.direction, at.exponent)[:, None] * at.color[None, :]
            out.append(at)
        elif src.kind == "area":
            out.append(_area_source(lamps[id(src)], caster, repeated, eps, rng, same_point=True))
        else:
            h = emitter_irradiance(src.emitter, *repeated, caster, eps, rng, 1, same_point=True,
                                   all_near=len(points) * len(src.emitter.tris) <= SENSOR_CLOSED_FORM_PAIRS)
            h = np.concatenate([h[:, 0], h[:, 1]])
            out.append(Source(name=src.name, kind=src.kind, strength=src.strength, color=src.color, unit=h,
                              reach=np.any(h > 0, axis=1), emitter_elements=src.emitter_elements,
                              flux_per_strength=src.flux_per_strength, emitter=src.emitter))
    return out
