"""Refinement by interpolation error: the one criterion of the light mesh (``Settings.refine_error``, off
at 0) and of the bake copies (bake_mesh.py, ``max_error``).

A *patch* stands for the light over it by an interpolant: a light-mesh element by its one value (the
solve is piecewise constant: goals and per-object figures read it), a bake triangle by the linear
interpolation of its corner colours. How badly a patch misses is the mean, over probe points on it, of
|light evaluated at the point − interpolant| (largest channel): ``interpolation_errors``. The light at
the probes is the point sensors' (sensors.py): direct light exact at the point, indirect from the
light-mesh solution. An object's error is the area-weighted mean over its patches relative to its own
area-weighted mean value; while it exceeds the bound, the patches that hold SPLIT_SHARE of it (largest
contributions first) are split (``split_selection``), so flat regions stay as they are.

What a split is depends on the mesh: a bake triangle splits its edges at their midpoints, conformingly
(bake_mesh._split); a light-mesh element marks the region it covers (a ball around its centroid reaching
its farthest corner), which is meshed again at half the element size (meshing._refined_pieces), up to
REFINE_ROUNDS levels (s/8). The light mesh's probes are ELEMENT_PROBES stratified points per element on
its lit side; its interpolant's indirect part is the element's own (the same field at the probes), so
what the probes measure is how far the exact direct light strays from the element's value: shadow and
spot edges, the fall-off next to lamps and emitters. That needs no solve: a round's light mesh gets its
direct light only (radiosity.RadiosityModel._refine), the objects' means (irradiance, at least
DARK_SHARE of the scene's) staying those of the first solve. With only REFINE_ROUNDS rounds, a light-mesh
object splits at least the share of its error that the bound asks to remove. Regions only grow, so a
later round never coarsens an earlier one; the element limit (``Settings.max_elements``) caps each round
(about 3 new elements per marked one).
"""

from __future__ import annotations

import numpy as np

from .meshing import object_runs, region_levels, sample_elements, sum_rows
from .photometry import luminance
from .sampling import stratified_unit_square

SPLIT_SHARE = 0.6  # each round splits the patches holding this share of the object's interpolation error
REFINE_ROUNDS = 3  # light mesh: at most this many rounds (elements down to s/8)
NEW_ELEMENTS_PER_SPLIT = 3  # a halved element becomes about four
ELEMENT_PROBES = 2  # light mesh: probe points per element (4 cost twice as much and refined no better per element)
DARK_SHARE = 0.01  # light mesh: an object's mean counts as at least this share of the scene's mean


def probe_pattern(n: int) -> np.ndarray:
    """Barycentric grid points i/n of a triangle (excluding its three corners): (K, 3)."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = i + j <= n
    a, b = i[keep] / n, j[keep] / n
    pts = np.column_stack([1 - a - b, a, b])
    return pts[~np.isclose(pts.max(axis=1), 1.0)]


def interpolation_errors(values: np.ndarray, interpolated: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per patch, the mean and the worst over its K probes of |value − interpolant|, largest channel:
    ``values`` and ``interpolated`` (T, K, C). Returns ((T,), (T,))."""
    diff = np.abs(np.asarray(values) - np.asarray(interpolated)).max(axis=2)
    return diff.mean(axis=1), diff.max(axis=1)


def relative_error(error: np.ndarray, area: np.ndarray, mean: float) -> float:
    """An object's area-weighted mean patch error relative to its mean value ``mean`` (0 when unlit)."""
    return float(np.sum(error * area)) / max(mean * float(np.sum(area)), 1e-300) if mean > 0 else 0.0


def split_selection(error: np.ndarray, area: np.ndarray, mean: float, bound: float,
                    splittable: np.ndarray | None = None, reach_bound: bool = False) -> np.ndarray | None:
    """Which of an object's patches to split (bool (T,)): none (None) when its error (``relative_error``)
    is within ``bound`` or nothing splittable holds any; else those holding SPLIT_SHARE of the
    splittable error, largest contributions (error × area) first. ``reach_bound``: at least the share
    1 − bound/error, what the split patches must hold for the bound to be met if splitting removed their
    error (the light mesh, which has few rounds; the bakes refine SPLIT_SHARE at a time)."""
    total = relative_error(error, area, mean)
    if mean <= 0 or total <= bound:
        return None
    share = max(SPLIT_SHARE, 1.0 - bound / total) if reach_bound else SPLIT_SHARE
    contribution = error * area if splittable is None else error * area * splittable
    order = np.argsort(contribution)[::-1]
    cum = np.cumsum(contribution[order])
    if not len(cum) or cum[-1] <= 0:
        return None
    take = order[: int(np.searchsorted(cum, share * cum[-1])) + 1]
    split = np.zeros(len(error), dtype=bool)
    split[take] = contribution[take] > 0
    return split


# ------------------------------------------------------------------------------------------- light mesh


def object_means(model, solution) -> np.ndarray:
    """(objects,) each object's area-weighted mean irradiance (largest channel) in a solved state, at
    least DARK_SHARE of the scene's: a dark object's errors count against the light people see (books in
    a shelf at 10⁻⁶ of the room's light would otherwise be refined for their noise)."""
    el = model.elements
    objects = len(el.object_names)
    irradiance = model.element_values(solution.irradiance)
    area = np.bincount(el.object_id, el.area, minlength=objects)
    mean = sum_rows(el.object_id, el.area[:, None] * irradiance, objects).max(axis=1) / np.maximum(area, 1e-300)
    return np.maximum(mean, DARK_SHARE * float(np.sum(mean * area)) / max(float(area.sum()), 1e-300))


def light_mesh_errors(model, means: np.ndarray, progress=None, known: dict | None = None):
    """The light mesh's interpolation error, from its direct light alone (a model built ``direct_only``
    will do): per element the mean |direct light at its probes − its value| (largest channel, W/m², at
    ELEMENT_PROBES stratified points on the side with more direct light, the front where neither has
    any), and per object its ``relative_error`` against ``means`` (``object_means``); ``progress(fraction)``
    after each chunk of probes. ``known``: {object index: (its regions, its elements' errors)} from an
    earlier light mesh of the same scene, updated in place: an object whose regions (``refinement_regions``)
    are the same object as then has the same elements, which keep their errors (only the others are
    probed). Returns ((N,) errors, (N,) their object's mean, (objects,) relative errors)."""
    from .sensors import direct_at_points

    el = model.elements
    n, k = el.count, ELEMENT_PROBES
    known = {} if known is None else known
    error = np.zeros(n)
    probe = np.ones(n, dtype=bool)
    runs = object_runs(el.object_id)
    for oid, lo, hi in runs:
        regions = model.refinement_regions.get(oid)
        if oid in known and known[oid][0] is regions and len(known[oid][1]) == hi - lo:
            error[lo:hi], probe[lo:hi] = known[oid][1], False
    todo = np.nonzero(probe)[0]
    sides = np.zeros((2 * len(todo), 3))
    for src in model.sources:
        sides += src.strength * src.unit[np.r_[todo, n + todo]]
    back = luminance(sides[len(todo):]) > luminance(sides[:len(todo)])
    value = np.where(back[:, None], sides[len(todo):], sides[:len(todo)])
    points, piece = sample_elements(el, todo, stratified_unit_square(
        np.random.default_rng([model.settings.seed, 31]), len(todo), k))
    normals = el.piece_normal[piece] * np.where(back, -1.0, 1.0)[:, None, None]
    direct = direct_at_points(model, points.reshape(-1, 3), normals.reshape(-1, 3),
                              progress=progress).reshape(len(todo), k, 3)
    error[todo] = interpolation_errors(direct, np.broadcast_to(value[:, None, :], direct.shape))[0]
    for oid, lo, hi in runs:
        known[oid] = (model.refinement_regions.get(oid), error[lo:hi].copy())
    objects = len(el.object_names)
    area = np.bincount(el.object_id, el.area, minlength=objects)
    weighted = np.bincount(el.object_id, error * el.area, minlength=objects)
    relative = np.divide(weighted, means * area, out=np.zeros(objects), where=means * area > 0)
    return error, means[el.object_id], relative


def refinement_regions(model, errors, bound: float, previous: dict) -> dict | None:
    """The regions ({object index: (centres, radii, levels)}) for the next round: ``previous`` plus one
    finer level around each element ``split_selection`` picks in the objects whose interpolation error
    (``errors``: ``light_mesh_errors`` of this model) exceeds ``bound``; None when no object needs one
    (or none can be refined further)."""
    el = model.elements
    error, mean, _ = errors
    level = np.zeros(el.count, dtype=np.int64)
    for oid, regions in previous.items():
        on = np.nonzero(el.object_id == oid)[0]
        level[on] = region_levels(el.centroid[on], regions)
    marked = np.zeros(el.count, dtype=bool)
    for _, lo, hi in object_runs(el.object_id):
        split = split_selection(error[lo:hi], el.area[lo:hi], float(mean[lo]), bound, level[lo:hi] < REFINE_ROUNDS,
                                reach_bound=True)
        if split is not None:
            marked[lo:hi] = split
    marked = np.nonzero(marked)[0]
    room = (model.settings.max_elements - el.count) // NEW_ELEMENTS_PER_SPLIT
    if len(marked) > room:
        marked = marked[np.argsort((error * el.area)[marked])[::-1][:max(room, 0)]]
    if not len(marked):
        return None
    reach = np.linalg.norm(el.piece_tri - el.centroid[el.piece_element][:, None, :], axis=2).max(axis=1)
    radius = np.zeros(el.count)
    np.maximum.at(radius, el.piece_element, reach)
    out = dict(previous)
    for oid in np.unique(el.object_id[marked]):
        mine = marked[el.object_id[marked] == oid]
        new = (el.centroid[mine], radius[mine] * (1 + 1e-9), level[mine] + 1)
        old = out.get(int(oid))
        out[int(oid)] = new if old is None else tuple(np.concatenate([a, b]) for a, b in zip(old, new, strict=True))
    return out
