"""Point sensors: the scene's light evaluated at points, not averaged over elements.

A sensor is a point with a unit normal (the side it measures). Its irradiance is

    H_s = Σ_k strength_k · unit_k(s)   +   G R
          direct light, exact at the point      indirect light gathered from the light-mesh solution

- direct: every source evaluated at the point (``lights.sources_at_points``): point and spot lights with
  one shadow ray, area lights and emissive meshes in closed form times the visible fraction of
  ``visibility_samples`` shadow rays (exact next to an emitter or at a contact edge when unshadowed);
- indirect: G (sensors × active sides, sparse) holds the fraction of the point's cosine-weighted
  hemisphere that sees each element side first (final gathering, ``form_factors.gather_matrix``),
  applied to the reflected radiosity R (emitted light is already in the direct part, as in solver.py).

Both parts are linear in the source strengths and in R, so a goal on sensors, q = Σ_s g_s · H_s, has the
adjoint gradient of an element goal plus one sparse product: ``pullback`` returns ∂q/∂strength of the
direct part and Gᵀ g, the cotangent on R that goes into the usual adjoint solve (``sensor_gradient``
does the whole chain for strengths and reflectances). These are the operators the goal-targets issue
(work planes, face sets) and corner bakes use.
"""

from __future__ import annotations

import itertools
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .errors import InputError
from .form_factors import gather_matrix, ray_offset
from .lights import (
    PLANE_TOLERANCE,
    Emitter,
    Source,
    emitter_irradiance,
    polygon_factor_pairs,
    sources_at_points,
)
from .meshing import packed_rows, sum_rows
from .photometry import luminance
from .sampling import stratified_unit_square


@dataclass
class SensorLight:
    """The scene's light at M sensors, for a built RadiosityModel (same sources, same active sides)."""

    points: np.ndarray  # (M, 3)
    normals: np.ndarray  # (M, 3) unit
    sources: list[Source]  # parallel to model.sources; unit[:M] is the irradiance per unit strength
    gather: sp.csr_matrix  # (M × na): indirect irradiance = gather @ R

    @property
    def count(self) -> int:
        return len(self.points)

    def units(self, units: list[np.ndarray] | None = None) -> list[np.ndarray]:
        """Per source (M, 3) irradiance per unit strength; ``units`` overrides some (e.g. a cos^n spot
        at another direction: ``source.cosn_unit(direction, exponent)[:M]`` times its colour)."""
        m = self.count
        return [src.unit[:m] if units is None or units[k] is None else units[k]
                for k, src in enumerate(self.sources)]

    def direct(self, strengths: np.ndarray | None = None, units: list[np.ndarray] | None = None) -> np.ndarray:
        """Direct irradiance (M, 3) for the given source strengths (default: the sources' own)."""
        h = np.zeros((self.count, 3))
        for k, u in enumerate(self.units(units)):
            s = self.sources[k].strength if strengths is None else strengths[k]
            if s != 0:
                h += s * u
        return h

    def indirect(self, reflected: np.ndarray) -> np.ndarray:
        """Indirect irradiance (M, 3) gathered from the reflected radiosity R (na, 3) of a Solution."""
        return np.asarray(self.gather @ reflected)

    def irradiance(self, solution, strengths: np.ndarray | None = None,
                   units: list[np.ndarray] | None = None) -> np.ndarray:
        """Incident irradiance (M, 3) W/m² at the sensors for a solved lighting state (pass the same
        strengths/units as to model.solve)."""
        return self.direct(strengths, units) + self.indirect(solution.reflected)

    def pullback(self, g: np.ndarray, units: list[np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """For q = Σ g ∘ H_s (g: (M, 3)): ∂q/∂strength_k of the direct part (K,), and Gᵀ g (na, 3), the
        sensitivity of q to the reflected radiosity R."""
        d_strength = np.array([float(np.sum(g * u)) for u in self.units(units)])
        return d_strength, np.asarray(self.gather.T @ g)


def evaluate_sensors(model, points, normals, gather_rays: int | None = None,
                     visibility_samples: int | None = None, seed: int | None = None,
                     progress=None) -> SensorLight:
    """Sensors at ``points`` (M, 3) with ``normals`` (M, 3) in a built RadiosityModel. ``gather_rays``
    defaults to the model's rays_per_side, ``visibility_samples`` to its area_samples, ``seed`` to its
    seed. ``progress(fraction)`` is called while gathering."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if len(points) != len(normals):
        raise InputError(f"sensors: {len(points)} points but {len(normals)} normals")
    length = np.linalg.norm(normals, axis=1)
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(length)) and np.all(length > 0)):
        raise InputError("sensors: points and normals must be finite, normals non-zero")
    normals = normals / length[:, None]
    s = model.settings
    rays = int(gather_rays or s.rays_per_side)
    vis = int(visibility_samples or s.area_samples)
    seed = s.seed if seed is None else int(seed)
    if model.elements.count == 0:
        empty = [Source(name=src.name, kind=src.kind, strength=src.strength, color=src.color,
                        unit=np.zeros((2 * len(points), 3)), reach=np.zeros(2 * len(points), bool))
                 for src in model.sources]
        return SensorLight(points, normals, empty, sp.csr_matrix((len(points), 0)))
    eps = ray_offset(model.elements)
    sources = sources_at_points(model.scene, model.sources, model.caster, points, normals, eps, vis, seed)
    full = gather_matrix(model.elements, model.caster, points, normals, rays, seed, progress)
    gather = full[:, model.active].tocsr()
    return SensorLight(points, normals, sources, gather)


def sensor_gradient(model, sensors: SensorLight, solution, g: np.ndarray, strengths: np.ndarray | None = None,
                    reflectance: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Gradient of q = Σ g ∘ H_s (sensor irradiance, g: (M, 3)) for a solved state: with respect to
    the source strengths (K,) and the element reflectances (N, 3). One adjoint solve:
    (I − Fᵀ diag ρ) λ = Gᵀ g; then ∂q/∂s_k = g·unit_k(s) + (ρ∘λ)·unit_k(elements) and
    ∂q/∂ρ_side = λ ∘ (H + F R), summed over each element's active sides."""
    el = model.elements
    rho = model.side_values(el.reflectance if reflectance is None else reflectance)
    d_strength, d_reflected = sensors.pullback(g)
    lam, _ = model.transport.solve_adjoint(rho, d_reflected)
    w = rho * lam
    for k, src in enumerate(model.sources):
        d_strength[k] += float(np.sum(w * src.unit[model.active]))
    d_side = lam * solution.irradiance
    return d_strength, sum_rows(model.side_element, d_side, el.count)


CORNER_INSET = 1e-3  # corners are read this fraction of the way towards their triangle's centre


def corner_sensors(model, names=None, **kwargs) -> dict[str, tuple]:
    """Sensors at the mesh corners of the named objects (default: all): per object, (the SensorLight,
    the corners it covers, the triangle of each). A corner is read just inside its triangle (CORNER_INSET of the way to
    its centre) with the triangle's normal, so at a contact edge it gets the limit from its own face."""
    out = {}
    for m in model.scene.meshes:
        if names is not None and m.name not in names:
            continue
        tri = m.triangle_points()
        if not len(tri):
            continue
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(cross, axis=1)
        good = np.nonzero(np.isfinite(norm) & (norm > 1e-12))[0]
        tri_of_corner = np.full(len(m.corner_vertex), -1, dtype=np.int64)
        tri_of_corner[m.triangles[good].reshape(-1)] = np.repeat(good, 3)
        corners = np.nonzero(tri_of_corner >= 0)[0]
        t = tri_of_corner[corners]
        pos = m.vertices[m.corner_vertex[corners]]
        pos = pos + CORNER_INSET * (tri[t].mean(axis=1) - pos)
        out[m.name] = (evaluate_sensors(model, pos, cross[t] / norm[t, None], **kwargs), corners, t)
    return out


def corner_radiance(model, solution, sensors=None) -> dict[str, np.ndarray]:
    """Outgoing radiance B/π (W/(m²·sr) per channel) at every mesh corner evaluated by point sensors
    (what the ``Radiosity`` attribute stores, design.md §2): ρ·H/π of the corner's triangle plus its
    emitted radiance, at the scene's own strengths. Corners of degenerate triangles stay 0. ``sensors``: from
    corner_sensors."""
    sensors = corner_sensors(model) if sensors is None else sensors
    out = {}
    for m in model.scene.meshes:
        values = np.zeros((len(m.corner_vertex), 3))
        if m.name in sensors:
            light, corners, t = sensors[m.name]
            h = light.irradiance(solution)
            emitted = m.emission[t] * m.emission_strength
            values[corners] = np.clip(m.corner_albedo(corners, t), 0, 1) * h / np.pi + emitted
        out[m.name] = values
    return out


# ------------------------------------------------------------------ corner colours: fast point evaluation
#
# Millions of corners cannot each gather rays_per_side rays. Corners are shared instead (one sensor per
# vertex and smooth normal group), the direct light is exact at each sensor (sources_at_points, in bounded
# chunks) and the indirect irradiance F R, which varies slowly, is interpolated from the light-mesh
# elements of the same object that face the same way (IndirectField).

CORNER_POINTS_PER_CHUNK = 1 << 13  # sensors per chunk of direct light: memory, and a progress report per chunk
SHARED_NORMAL_COS = np.cos(np.radians(20.0))  # corners of a vertex within 20° of its mean normal share a sensor
FACING_COS = np.cos(np.radians(45.0))  # elements that face within 45° of a point feed its indirect light
BACK_PLANE_TOLERANCE = 0.05  # element sizes: how far off its plane a point may read an element's back side
INDIRECT_NEIGHBOURS = 8  # elements interpolated per point (default quality)
INDIRECT_WIDTH = 0.5  # Gaussian width of the interpolation, in element sizes (default quality)
FINAL_NEIGHBOURS = 48  # "Final quality": wider smoothing of the indirect field (removes the mottle)
FINAL_WIDTH = 1.5
FINAL_VISIBILITY = 4  # "Final quality": × the area sources' shadow rays per sensor


class IndirectField:
    """The solution's indirect irradiance F R (= irradiance − direct) as a field on the surfaces: at a
    point of object ``oid`` with normal n, the Gaussian-weighted (width ``width`` element sizes), area-
    weighted mean over the ``neighbours`` nearest elements of the same object that face within 45° of n
    (their side towards n; a back side only within BACK_PLANE_TOLERANCE of its plane). ``final``: wider
    smoothing, which removes the Monte Carlo mottle of the form factors at the cost of blurring indirect
    detail over about three elements."""

    def __init__(self, model, solution, final: bool = False):
        el = model.elements
        n = el.count
        self.elements = el
        self.neighbours = FINAL_NEIGHBOURS if final else INDIRECT_NEIGHBOURS
        self.width = FINAL_WIDTH if final else INDIRECT_WIDTH
        side = np.zeros((2 * n, 3))
        side[model.active] = solution.irradiance - solution.direct
        self.front, self.back = side[:n], side[n:]
        self._objects: dict[int, tuple] = {}

    def _object(self, oid: int):
        if oid not in self._objects:
            idx = np.nonzero(self.elements.object_id == oid)[0]
            size = float(np.sqrt(np.median(self.elements.area[idx]))) if len(idx) else 1.0
            self._objects[oid] = (idx, cKDTree(self.elements.centroid[idx]) if len(idx) else None, size)
        return self._objects[oid]

    def at(self, oid: int, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Indirect irradiance (M, 3) at points of object ``oid`` with unit normals (M, 3)."""
        idx, tree, size = self._object(oid)
        out = np.zeros((len(points), 3))
        if tree is None or not len(points):
            return out
        k = min(self.neighbours, len(idx))
        d, j = tree.query(points, k=k)
        d, j = d.reshape(len(points), k), j.reshape(len(points), k)
        e = idx[j]
        facing = np.einsum("mk,mjk->mj", normals, self.elements.normal[e])
        value = np.where((facing >= 0)[..., None], self.front[e], self.back[e])
        # an element's back side counts only where the point lies on its plane (a flipped face of the
        # same surface): the far face of a slab (a desk's underside seen from its top) faces the same way
        # through its back, the dark inside of the box
        offset = np.abs(np.einsum("mjk,mjk->mj", points[:, None, :] - self.elements.centroid[e],
                                  self.elements.normal[e]))
        ok = (np.abs(facing) >= FACING_COS) & ((facing >= 0) | (offset <= BACK_PLANE_TOLERANCE * size))
        w = self.elements.area[e] * np.exp(-0.5 * (d / (self.width * size)) ** 2) * ok
        # beyond the Gaussian's reach (a point far from its object's elements): the nearest facing element
        w = np.where(w.sum(axis=1, keepdims=True) > 0, w, ok * (d == d.min(1, keepdims=True)))
        total = w.sum(axis=1)
        good = total > 0
        out[good] = np.einsum("mj,mjc->mc", w[good], value[good]) / total[good, None]
        return out


@dataclass
class LightingOverride:
    """A lighting state other than the model's own sources (an optimization's result): per source
    strengths (K,), free cos^n spots' direction and exponent, and per-element reflectance (N, 3)."""

    strengths: np.ndarray
    spot_direction: dict
    spot_exponent: dict
    reflectance: np.ndarray | None = None

    @classmethod
    def of(cls, state) -> LightingOverride | None:
        """From a variables.LightingState (None stays None)."""
        if state is None:
            return None
        return cls(np.asarray(state.strengths, np.float64), dict(state.spot_direction), dict(state.spot_exponent),
                   state.reflectance)


def direct_at_points(model, points: np.ndarray, normals: np.ndarray, state: LightingOverride | None = None,
                     visibility_samples: int | None = None, seed: int | None = None, progress=None) -> np.ndarray:
    """Direct irradiance (M, 3) W/m² at points with unit normals, exact per point, in chunks of
    CORNER_POINTS_PER_CHUNK run in a thread pool (each chunk's rays on its own thread, one chunk per thread
    in flight; ``progress(fraction)`` after each chunk, by points); at the model's own source strengths
    or ``state``'s. Point and spot lights: one shadow ray (sources_at_points). Area lights and emissive
    meshes of at most PROBE_MAX_TRIANGLES triangles (their own triangles, or the light mesh's pieces): closed form along
    the normal times the visible fraction (``_closed_form_units``). Larger emissive meshes: closed form
    for their near triangles, paired shadow-ray samples for the far ones (lights.emitter_irradiance)."""
    s = model.settings
    vis = int(visibility_samples or s.area_samples)
    seed = s.seed if seed is None else int(seed)
    out = np.zeros((len(points), 3))
    if model.elements.count == 0 or not len(points):
        return out
    strengths = model.strengths() if state is None else state.strengths
    emitters = _probed_emitters(model)

    def chunk(a: int) -> int:
        b = min(a + CORNER_POINTS_PER_CHUNK, len(points))
        for k, src, unit in _source_units(model, points[a:b], normals[a:b], vis, seed + a, emitters):
            if strengths[k] == 0:
                continue
            if state is not None and k in state.spot_direction:
                unit = src.cosn_unit(state.spot_direction[k], state.spot_exponent.get(k, src.exponent))[: b - a]
                unit = unit[:, None] * src.color[None, :]
            elif state is not None and k in state.spot_exponent:
                unit = src.cosn_unit(src.direction, state.spot_exponent[k])[: b - a][:, None] * src.color[None, :]
            out[a:b] += strengths[k] * unit
        return b - a

    # a chunk per thread in flight, the next one submitted only after a report: the work between two
    # reports stays at most one chunk per thread, however late the calling thread is scheduled
    starts = iter(range(0, len(points), CORNER_POINTS_PER_CHUNK))
    threads = model.caster.threads
    with ThreadPoolExecutor(threads) as pool:
        pending = {pool.submit(chunk, a) for a in itertools.islice(starts, threads)}
        try:
            done = 0
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in finished:
                    done += future.result()
                    if progress is not None:
                        progress(done / len(points))
                    pending |= {pool.submit(chunk, a) for a in itertools.islice(starts, 1)}
        except BaseException:  # cancelled (progress raised) or failed: drop the chunks not started
            for future in pending:
                future.cancel()
            raise
    return out


PROBE_SAMPLES = 4  # shadow rays of each of the two visibility probes of an area source (direct_at_points)
PROBE_MAX_TRIANGLES = 64  # emissive meshes up to this many triangles are probed like area lights


def _probed_emitters(model) -> dict[int, Emitter]:
    """Per source index, the Emitter evaluated in closed form at points: every area light, and each
    emissive mesh whose emitting triangles (its own, before the light mesh split them, or else the
    light mesh's pieces) number at most PROBE_MAX_TRIANGLES. The own triangles tile the same surface as
    the pieces, so the closed form is the same integral: a 16 m LED strip modelled as a box is 12
    triangles, not the ~1,000 strips the light mesh cuts it into."""
    out = {}
    for k, src in enumerate(model.sources):
        if src.kind == "area":
            out[k] = src.emitter
        elif src.kind == "emissive":
            mesh = model.scene.meshes[int(model.elements.object_id[src.emitter_elements[0]])]
            tri = mesh.triangle_points()
            cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            norm = np.linalg.norm(cross, axis=1)
            radiance = np.maximum(mesh.emission, 0.0)
            good = (np.all(np.isfinite(tri), axis=(1, 2)) & np.isfinite(norm) & (norm > 1e-12)
                    & np.all(np.isfinite(radiance), axis=1) & np.any(radiance > 0, axis=1))
            if 0 < good.sum() <= PROBE_MAX_TRIANGLES:
                out[k] = Emitter(tri[good], cross[good] / norm[good, None], radiance[good], one_sided=False)
            elif len(src.emitter.tris) <= PROBE_MAX_TRIANGLES:
                out[k] = src.emitter
    return out


def _closed_form_units(emitter: Emitter, points, normals, caster, eps: float, vis: int, seed: int) -> np.ndarray:
    """Irradiance per unit strength (M, 3) along the normals from an emitter: the unoccluded integral in
    closed form over all its triangles (lights.polygon_factor_pairs, exact however close the point),
    times the visible fraction. Two independent probes of PROBE_SAMPLES shadow rays first; where both
    see all of the emitter or both none (most points) that is the fraction, elsewhere (penumbrae)
    ``vis`` rays decide. Only the points the emitter reaches cast rays."""
    m = len(points)
    unoccluded = np.zeros((m, 3))
    for t in range(len(emitter.tris)):  # one triangle at a time: pairs stay M, not M × T
        tri = np.broadcast_to(emitter.tris[t], (m, 3, 3))
        factor = polygon_factor_pairs(points, normals, tri, PLANE_TOLERANCE * eps)
        if emitter.one_sided:
            factor *= (points - emitter.tris[t, 0]) @ emitter.normals[t] > 0
        unoccluded += factor[:, None] * emitter.radiance[t]
    lit = np.nonzero(np.any(unoccluded > 0, axis=1))[0]
    if not len(lit):
        return unoccluded
    p, n = points[lit], normals[lit]
    first = _visible_fraction(emitter, p, n, caster, eps, PROBE_SAMPLES, np.random.default_rng([seed, 21]))
    second = _visible_fraction(emitter, p, n, caster, eps, PROBE_SAMPLES, np.random.default_rng([seed, 22]))
    fraction = first
    open_ = ~(((first == 0) & (second == 0)) | ((first == 1) & (second == 1)))
    if open_.any():
        fraction[open_] = _visible_fraction(emitter, p[open_], n[open_], caster, eps, vis,
                                            np.random.default_rng([seed, 23]))
    unoccluded[lit] *= fraction[:, None]
    return unoccluded


def _visible_fraction(emitter: Emitter, points, normals, caster, eps: float, samples: int, rng) -> np.ndarray:
    """(M,) share of the emitter's light that reaches each point unblocked, from ``samples`` stratified
    shadow rays to points on it, each weighted by its integrand L·cos θ_e·cos θ_r / r² (1 where no
    sample lies in front of the point)."""
    g = len(points)
    uv = stratified_unit_square(rng, g, samples)
    target, t = emitter.sample(uv[..., 0].astype(np.float64), uv[..., 1].astype(np.float64), rng.random((g, samples)))
    origin = points + normals * eps
    v = target - origin[:, None, :]
    r = np.maximum(np.linalg.norm(v, axis=-1), 1e-9)
    v /= r[..., None]
    cos_r = np.maximum(np.einsum("gsk,gk->gs", v, normals), 0.0)
    cos_e = -np.einsum("gsk,gsk->gs", v, emitter.normals[t])
    cos_e = np.maximum(cos_e, 0.0) if emitter.one_sided else np.abs(cos_e)
    w = np.where(r < 10 * eps, 0.0, cos_r * cos_e / (r * r)) * luminance(emitter.radiance[t])
    blocked = caster.occluded(np.repeat(origin, samples, axis=0), v.reshape(-1, 3),
                              np.maximum(r - 2 * eps, 0).reshape(-1), threads=1).reshape(g, samples)
    total = w.sum(axis=1)
    return np.divide((w * ~blocked).sum(axis=1), total, out=np.ones(g), where=total > 0)


def _source_units(model, points, normals, vis: int, seed: int, emitters: dict[int, Emitter]):
    """(k, source at the points, irradiance per unit strength (M, 3)) for every source of the model;
    ``emitters``: the sources evaluated in closed form (_probed_emitters)."""
    from types import SimpleNamespace

    sc, m = model.scene, len(points)
    eps = ray_offset(model.elements)
    index = {id(src): k for k, src in enumerate(model.sources)}
    lamps = [src for src in model.sources if src.kind in ("point", "spot", "spot_blender")]
    # visibility_samples 1: lamps cast one shadow ray per point (the area sources are done below), and
    # only from the points that face them (the front rows are all that is read)
    at = sources_at_points(SimpleNamespace(point_lights=sc.point_lights, spot_lights=sc.spot_lights, area_lights=[]),
                           lamps, model.caster, points, normals, eps, 1, seed, front_only=True)
    for src, here in zip(lamps, at, strict=True):
        yield index[id(src)], here, here.unit[:m]
    for k, emitter in emitters.items():
        yield k, model.sources[k], _closed_form_units(emitter, points, normals, model.caster, eps, vis, seed + 31 * k)
    # large emissive meshes: the closed form for their triangles near each point, paired shadow-ray
    # samples for the far ones (as on elements), so the cost does not grow with points × triangles
    rng = np.random.default_rng([seed, 13])
    repeated = (np.repeat(points[:, None, :], vis, axis=1), np.repeat(normals[:, None, :], vis, axis=1))
    for k, src in enumerate(model.sources):
        if src.kind == "emissive" and k not in emitters:
            h = emitter_irradiance(src.emitter, *repeated, model.caster, eps, rng, 1, same_point=True)
            yield k, src, h[:, 0]


def shared_sensors(m) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One sensor per vertex and smooth normal group of a MeshObject's valid corners: corners whose
    triangle normal lies within 20° of their vertex's area-weighted mean normal share the vertex's sensor
    (with that mean normal); the others (hard edges) get one per vertex and triangle normal. Each sensor
    sits CORNER_INSET of the way from the vertex towards the mean centre of its corners' triangles.
    Returns (points (S, 3), normals (S, 3), corners (C,), sensor of each corner (C,), triangle of each
    corner (C,)) — the last three over the corners of non-degenerate triangles."""
    tri = m.triangle_points()
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    good = np.nonzero(np.isfinite(norm) & (norm > 1e-12))[0]
    corners = m.triangles[good].reshape(-1)
    t = np.repeat(good, 3)
    tn = cross[t] / norm[t, None]
    vert = m.corner_vertex[corners]
    mean = sum_rows(vert, cross[t], len(m.vertices))  # area-weighted
    mlen = np.linalg.norm(mean, axis=1)
    mean = np.divide(mean, mlen[:, None], out=np.zeros_like(mean), where=mlen[:, None] > 0)
    shared = np.einsum("ck,ck->c", tn, mean[vert]) >= SHARED_NORMAL_COS
    q = np.where(shared[:, None], 0, np.round(tn * 1e4).astype(np.int64) + 20_000)
    key = np.column_stack([vert, q])
    _, first, sensor = np.unique(packed_rows(key), return_index=True, return_inverse=True)
    sensor = np.asarray(sensor).reshape(-1)
    normals = np.where(shared[first, None], mean[vert[first]], tn[first])
    centre = sum_rows(sensor, tri[t].mean(axis=1), len(first))
    centre /= np.bincount(sensor, minlength=len(first))[:, None]
    pos = m.vertices[vert[first]]
    return pos + CORNER_INSET * (centre - pos), normals, corners, sensor, t


def element_reflectance_ratio(model, oid: int, triangles: np.ndarray, state: LightingOverride | None) -> np.ndarray:
    """(len(triangles), 3) factor that an optimized reflectance applies to those triangles of object
    ``oid`` (1 without a state): the state's reflectance over the scene's, of the element they belong to."""
    el = model.elements
    if state is None or state.reflectance is None:
        return np.ones((len(triangles), 3))
    pieces = np.nonzero(el.piece_object() == oid)[0]
    element_of_tri = np.full(max(int(triangles.max(initial=-1)) + 1, 1), -1, dtype=np.int64)
    src = el.piece_source[pieces]
    inside = src < len(element_of_tri)
    element_of_tri[src[inside]] = el.piece_element[pieces[inside]]
    e = element_of_tri[triangles]
    base, new = el.reflectance[np.maximum(e, 0)], state.reflectance[np.maximum(e, 0)]
    ratio = np.divide(new, base, out=np.ones_like(new), where=base > 0)
    return np.where((e >= 0)[:, None], ratio, 1.0)


@dataclass
class CornerLight:
    """Per object (engine mesh name), values at every corner of its evaluated mesh: ``radiance`` B/π (the
    ``Radiosity`` attribute) and ``lighting`` H/π (the ``Lighting`` attribute), W/(m²·sr) per channel;
    ``sensors`` points evaluated, ``seconds`` spent."""

    radiance: dict
    lighting: dict
    sensors: int = 0
    seconds: float = 0.0


def shade(model, oid: int, irradiance: np.ndarray, triangles: np.ndarray, state: LightingOverride | None = None,
          corners: np.ndarray | None = None):
    """Outgoing radiance B/π and lighting H/π (M, 3) of points on ``triangles`` of object ``oid`` that
    receive ``irradiance`` H (M, 3): ρ·H/π of the triangle (or, given ``corners``, of those mesh corners:
    a texture's value there) scaled as ``state`` optimized it, plus its emitted radiance at the state's
    emission strength."""
    m = model.scene.meshes[oid]
    albedo = m.reflectance[triangles] if corners is None else m.corner_albedo(corners, triangles)
    rho = np.clip(albedo * element_reflectance_ratio(model, oid, triangles, state), 0, 1)
    strength = m.emission_strength
    if state is not None:
        k = next((k for k, src in enumerate(model.sources) if src.kind == "emissive" and src.name == m.name), None)
        strength = strength if k is None else float(state.strengths[k])
    lighting = irradiance / np.pi
    return rho * lighting + m.emission[triangles] * strength, lighting


def surface_values(model, oid: int, points, normals, triangles, field: IndirectField,
                   state: LightingOverride | None = None, visibility_samples: int | None = None):
    """``shade`` at points (M, 3) with unit normals on ``triangles`` of object ``oid``: direct light exact
    at the point, indirect from ``field``."""
    h = direct_at_points(model, points, normals, state, visibility_samples) + field.at(oid, points, normals)
    return shade(model, oid, h, triangles, state)


CORNER_SHARES = (0.1, 0.8, 0.1)  # of corner_light's progress: placing sensors, direct light, indirect + shading


def corner_light(model, solution, state=None, final: bool | None = None, names=None, progress=None) -> CornerLight:
    """``CornerLight`` of every mesh (or the named ones) for a solved lighting state (``state``: a
    variables.LightingState when it is not the scene's own, e.g. an optimization's result). ``final``:
    "Final quality" (IndirectField's wide smoothing, FINAL_VISIBILITY × the area shadow rays; default: the
    model's ``final_quality`` setting). ``progress(fraction)`` after each object placed and shaded (by
    triangles, by sensors) and each chunk of direct light (CORNER_SHARES); it may raise to cancel."""
    t0 = time.perf_counter()
    final = model.settings.final_quality if final is None else final
    state = state if isinstance(state, LightingOverride) or state is None else LightingOverride.of(state)
    field = IndirectField(model, solution, final)
    vis = model.settings.area_samples * (FINAL_VISIBILITY if final else 1)
    place, direct, _ = CORNER_SHARES

    def report(fraction: float):
        if progress is not None:
            progress(min(1.0, fraction))

    radiance, lighting = {}, {}
    groups = []  # (oid, corners, sensor of each corner, triangle of each corner, first sensor row)
    points, normals = [], []
    start = 0
    meshes = [(oid, m) for oid, m in enumerate(model.scene.meshes)
              if (names is None or m.name in names) and len(m.triangles)]
    triangles, done = max(1, sum(len(m.triangles) for _, m in meshes)), 0
    for oid, m in meshes:
        p, n, corners, sensor, t = shared_sensors(m)
        groups.append((oid, corners, sensor, t, start))
        points.append(p)
        normals.append(n)
        start += len(p)
        done += len(m.triangles)
        report(place * done / triangles)
    # one direct-light pass over every sensor: chunks stay full whatever the objects' sizes
    h = direct_at_points(model, np.concatenate(points), np.concatenate(normals), state, vis,
                         progress=lambda f: report(place + direct * f)) if groups else None
    for (oid, corners, sensor, t, first), p, n in zip(groups, points, normals, strict=True):
        m = model.scene.meshes[oid]
        rad, lit = np.zeros((len(m.corner_vertex), 3)), np.zeros((len(m.corner_vertex), 3))
        hp = h[first:first + len(p)] + field.at(oid, p, n)
        rad[corners], lit[corners] = shade(model, oid, hp[sensor], t, state, corners)
        radiance[m.name], lighting[m.name] = rad, lit
        report(place + direct + (1 - place - direct) * (first + len(p)) / max(start, 1))
    for m in model.scene.meshes:
        if (names is None or m.name in names) and m.name not in radiance:
            radiance[m.name] = lighting[m.name] = np.zeros((len(m.corner_vertex), 3))
    report(1.0)
    return CornerLight(radiance, lighting, start, time.perf_counter() - t0)
