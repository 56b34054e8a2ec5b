"""Meshing: the light mesh, made for light, independent of how finely the artist modelled.

The solution lives on *elements*; the artist's triangles are only where light is stopped and where
values are read. Two steps, both sized by ``max_element_size`` s over the surface area:

1. Large triangles are split until no edge is longer than s: thin ones are sliced across their
   length into strips, the others bisected at the midpoint of their longest edge, never into k²
   slivers. The results, and every triangle that was small already, are the *pieces*: the true
   surface, triangle for triangle.
2. Pieces are clustered into elements by object, material (reflectance and emission; one textured
   material is one, its elements get the area mean of their triangles' reflectance), normal
   direction (24 bins of a cube map, about ±30°) and position (cells of side ``CELL_FRACTION``·s,
   anchored at the object's bounding box), by the centre of each piece. A 31k-face Suzanne becomes a
   few hundred elements; a single large quad becomes its split triangles.

Rays are cast against the pieces (raycast.py), and a hit maps piece -> element through
``piece_element``; the side hit is read from the piece's own normal, so a curved cluster is lit and
seen with its true orientation. Sample points on an element (``sample_elements``) are stratified over
the area of its pieces.

Also here: element adjacency (neighbours for the paper's P_avg), the surface class of each element
(horizontal when |n_z| >= cos 30°, else wall; per-object override) and interpolation to mesh corners.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .errors import InputError
from .scene import Scene

HORIZONTAL_COS = np.cos(np.radians(30.0))
CLASS_WALL, CLASS_HORIZONTAL, CLASS_EXCLUDED = 0, 1, 2
WELD_TOLERANCE = 1e-6  # metres; element vertices closer than this are one vertex
CELL_FRACTION = 0.5  # cluster cell side / max_element_size: elements of about s²/4, like a bisected square
NORMAL_BINS = 2  # bins per cube-map face side and axis (6·2² = 24 direction bins)


@dataclass
class Elements:
    """N elements, each a set of pieces (true triangles of the scene), with their geometry and
    provenance. Pieces are stored element by element: element e owns pieces
    ``piece_start[e]:piece_start[e + 1]``."""

    area: np.ndarray  # (N,)
    normal: np.ndarray  # (N,) unit, area-weighted mean of its pieces' normals
    centroid: np.ndarray  # (N, 3) area-weighted
    object_id: np.ndarray  # (N,) index into object_names
    reflectance: np.ndarray  # (N, 3)
    emission: np.ndarray  # (N, 3) radiance per side
    surface_class: np.ndarray  # (N,) CLASS_*
    object_names: list[str]
    piece_tri: np.ndarray  # (P, 3, 3) world positions
    piece_area: np.ndarray  # (P,)
    piece_normal: np.ndarray  # (P, 3) unit, the source face's orientation
    piece_element: np.ndarray  # (P,) element of each piece
    piece_start: np.ndarray  # (N + 1,) first piece of each element
    piece_source: np.ndarray  # (P,) index into the object's triangles
    piece_barycentric: np.ndarray  # (P, 3, 3): piece corner j = Σ_b piece_barycentric[j, b] · source corner b
    source_triangles: int = 0  # valid triangles of the scene
    dropped_faces: int = 0

    @property
    def count(self) -> int:
        return len(self.area)

    @property
    def piece_count(self) -> int:
        return len(self.piece_area)

    def object_mask(self, names) -> np.ndarray:
        ids = [self.object_names.index(n) for n in names]
        return np.isin(self.object_id, ids)

    def piece_object(self) -> np.ndarray:
        return self.object_id[self.piece_element]

    @functools.cached_property
    def extent(self) -> float:
        """The largest side of the pieces' bounding box (m), computed once (form_factors.ray_offset reads
        it for every stage and chunk: 0.2–0.5 s each at a million pieces)."""
        return float(np.ptp(self.piece_tri.reshape(-1, 3), axis=0).max()) if len(self.piece_tri) else 0.0

    @functools.cached_property
    def piece_cumulative_area(self) -> np.ndarray:
        """0, then the running sum of the piece areas (P + 1,), in piece order (sample_elements picks
        pieces by it)."""
        return np.concatenate([[0.0], np.cumsum(self.piece_area)])

    @functools.cached_property
    def piece_corner_rows32(self) -> np.ndarray:
        """``piece_corner_rows`` in float32, kept (the form-factor rays' origins, every chunk)."""
        return piece_corner_rows(self).astype(np.float32)

    @functools.cached_property
    def piece_normal_rows(self) -> np.ndarray:
        """The pieces' unit normals as float32, coordinate by coordinate (3, P) (the form-factor tally
        gathers one coordinate at a time)."""
        return np.ascontiguousarray(self.piece_normal32.T)

    @functools.cached_property
    def piece_normal32(self) -> np.ndarray:
        """The pieces' unit normals as float32 (P, 3), for the ray casters' hot loops."""
        return self.piece_normal.astype(np.float32)


def _triangle_geometry(tri: np.ndarray):
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    return cross, norm


THIN_RATIO = 3.0  # a triangle whose longest edge exceeds this many shortest edges is sliced, not bisected


def _bisect(tri: np.ndarray, bary: np.ndarray, edges: np.ndarray):
    """Both halves of each triangle cut at the midpoint of its longest edge (winding kept)."""
    j = edges.argmax(axis=1)
    order = np.stack([j, (j + 1) % 3, (j + 2) % 3], axis=1)  # longest edge first: a -> b, c opposite
    rows = np.arange(len(tri))[:, None]
    halves = []
    for arr in (tri[rows, order], bary[rows, order]):
        mid = 0.5 * (arr[:, 0] + arr[:, 1])
        halves.append(np.concatenate([np.stack([arr[:, 0], mid, arr[:, 2]], 1),
                                      np.stack([mid, arr[:, 1], arr[:, 2]], 1)]))
    return halves[0], halves[1], np.concatenate([np.arange(len(tri))] * 2)


def _slice(tri: np.ndarray, bary: np.ndarray, edges: np.ndarray, max_edge: float):
    """Thin triangles cut across their length into k strips parallel to the shortest edge: the apex
    triangle and k − 1 trapezoids of two triangles each (2k − 1 pieces, winding kept). k makes the strips
    at most ``max_edge`` long, and their diagonal too where the short edge allows."""
    rows = np.arange(len(tri))
    j = edges.argmin(axis=1)  # shortest edge j -> j+1; the apex is corner j + 2
    order = np.stack([(j + 2) % 3, j, (j + 1) % 3], axis=1)  # apex A, then B, C: a rotation
    width = edges[rows, j]
    length = np.maximum(edges[rows, (j + 1) % 3], edges[rows, (j + 2) % 3])
    usable = np.where(width < 0.9 * max_edge, np.sqrt(np.maximum(max_edge**2 - width**2, 0.0)), max_edge)
    k = np.maximum(np.ceil(length / usable - 1e-9), 2).astype(np.int64)
    count = 2 * k - 1
    owner = np.repeat(rows, count)
    local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)  # 0 .. 2k − 2
    strip = (local + 1) // 2  # strip 0 is the apex triangle; strip i >= 1 holds pieces 2i − 1 and 2i
    upper = ((local % 2 == 0) & (strip > 0))[:, None]
    near, far = (strip / k[owner])[:, None], ((strip + 1) / k[owner])[:, None]
    out = []
    for arr in (tri[rows[:, None], order], bary[rows[:, None], order]):
        a, ab, ac = arr[owner, 0], arr[owner, 1] - arr[owner, 0], arr[owner, 2] - arr[owner, 0]
        p0, q0, p1, q1 = a + near * ab, a + near * ac, a + far * ab, a + far * ac
        # strip pieces (P0, P1, Q1) and (P0, Q1, Q0); the apex piece (A, P1, Q1) is the first with P0 = A
        out.append(np.stack([p0, np.where(upper, q1, p1), np.where(upper, q0, q1)], axis=1))
    return out[0], out[1], owner


def split_long_triangles(tri: np.ndarray, max_edge: float):
    """Split triangles (T, 3, 3) until no edge exceeds ``max_edge``: thin ones (longest edge over
    THIN_RATIO shortest) are sliced across their length into strips, the others bisected at the
    midpoint of their longest edge, round after round. A 16 m × 5 cm strip becomes ~130 pieces per
    triangle (midpoint bisection alone made 2,100 slivers of it). Returns the pieces, their source
    triangle and the barycentric coordinates of their corners in it. Winding (and so the normal) is kept."""
    cur_tri = np.asarray(tri, dtype=np.float64)
    cur_bary = np.broadcast_to(np.eye(3), (len(cur_tri), 3, 3))
    cur_src = np.arange(len(cur_tri))
    done_tri, done_bary, done_src = [], [], []
    limit = max_edge * (1 + 1e-9)
    while len(cur_tri):
        edges = np.linalg.norm(cur_tri[:, [1, 2, 0]] - cur_tri, axis=2)  # edge j: corner j -> j+1
        big = edges.max(axis=1) > limit
        done_tri.append(cur_tri[~big])
        done_bary.append(cur_bary[~big])
        done_src.append(cur_src[~big])
        if not big.any():
            break
        thin = big & (edges.min(axis=1) * THIN_RATIO < edges.max(axis=1))
        fat = big & ~thin
        parts = [_slice(cur_tri[thin], cur_bary[thin], edges[thin], max_edge),
                 _bisect(cur_tri[fat], cur_bary[fat], edges[fat])]
        srcs = [cur_src[thin], cur_src[fat]]
        cur_tri = np.concatenate([p[0] for p in parts])
        cur_bary = np.concatenate([p[1] for p in parts])
        cur_src = np.concatenate([s[p[2]] for p, s in zip(parts, srcs, strict=True)])
    return np.concatenate(done_tri), np.concatenate(done_bary), np.concatenate(done_src)


def packed_rows(key: np.ndarray) -> np.ndarray:
    """One int64 per row of an integer array (R, C), ordered as the rows are lexicographically, equal
    exactly where the rows are: the columns in mixed radix (each shifted to start at 0), the part packed
    so far replaced by its dense ranks where the next column would overflow. ``np.unique`` of it gives
    the same groups, in the same order, as ``np.unique(key, axis=0)`` (measured 20–40× faster at a
    million rows: no lexicographic sort of structured rows)."""
    key = np.asarray(key)
    packed = np.zeros(len(key), dtype=np.int64)
    if not len(key):
        return packed
    span = 1
    for c in range(key.shape[1]):
        col = key[:, c].astype(np.int64)
        col = col - col.min()
        width = int(col.max()) + 1
        if span * width >= 1 << 62:  # dense ranks of the columns so far, then go on
            packed = np.unique(packed, return_inverse=True)[1].reshape(-1).astype(np.int64)
            span = int(packed.max()) + 1
        if span * width >= 1 << 62:
            col = np.unique(col, return_inverse=True)[1].reshape(-1).astype(np.int64)
            width = int(col.max()) + 1
        packed = packed * width + col
        span *= width
    return packed


def object_runs(object_id: np.ndarray) -> list[tuple[int, int, int]]:
    """(object, lo, hi) of each run of equal values in ``object_id``, which comes sorted by object (the
    light mesh's elements and pieces do): rows lo:hi are that object's."""
    n = len(object_id)
    bounds = np.flatnonzero(np.diff(object_id)) + 1
    return [(int(object_id[lo]), int(lo), int(hi)) for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, n], strict=True)
            if hi > lo]


def sum_rows(index: np.ndarray, values: np.ndarray, count: int) -> np.ndarray:
    """(count, C) float64: the rows of ``values`` (M, C) summed by ``index`` (M,), one bincount per column
    (np.add.at does the same ~10× slower; bincount of no rows is int64, weights or not)."""
    return np.stack([np.bincount(index, values[:, c], minlength=count) for c in range(values.shape[1])],
                    axis=1).astype(np.float64, copy=False)


def normal_bins(normal: np.ndarray) -> np.ndarray:
    """Cube-map direction bin (0..24) of unit normals: dominant axis and sign, then NORMAL_BINS² cells
    of the other two components on that face."""
    axis = np.abs(normal).argmax(axis=1)
    rows = np.arange(len(normal))
    major = normal[rows, axis]
    face = 2 * axis + (major < 0)
    others = np.stack([normal[rows, (axis + 1) % 3], normal[rows, (axis + 2) % 3]], axis=1)
    uv = others / np.maximum(np.abs(major), 1e-12)[:, None]  # in [-1, 1]
    cell = np.clip(np.floor((uv + 1) / 2 * NORMAL_BINS), 0, NORMAL_BINS - 1).astype(np.int64)
    return face * NORMAL_BINS * NORMAL_BINS + cell[:, 0] * NORMAL_BINS + cell[:, 1]


def _empty_elements(names, dropped, triangles=0) -> Elements:
    z3 = np.zeros((0, 3))
    zi = np.zeros(0, np.int64)
    return Elements(
        area=np.zeros(0), normal=z3, centroid=z3, object_id=zi, reflectance=z3, emission=z3,
        surface_class=zi, object_names=names, piece_tri=np.zeros((0, 3, 3)), piece_area=np.zeros(0),
        piece_normal=z3, piece_element=zi, piece_start=np.zeros(1, np.int64), piece_source=zi,
        piece_barycentric=np.zeros((0, 3, 3)), source_triangles=triangles, dropped_faces=dropped,
    )


def _object_pieces(oid: int, m, max_element_size: float, refine=None):
    """One object's valid triangles as pieces with their cluster keys; None if it has none. ``refine``:
    (centres (K, 3), radii (K,), levels (K,)) of regions meshed finer (``refine.py``): a piece whose
    centre lies in a region of level L is split again to s/2^L and clustered in cells of that size."""
    tri = m.triangle_points()
    if not len(tri):
        return None, 0, 0
    _, norm = _triangle_geometry(tri)
    good = np.all(np.isfinite(tri), axis=(1, 2)) & np.isfinite(norm) & (norm > 1e-12)
    good &= np.all(np.isfinite(m.reflectance), axis=1) & np.all(np.isfinite(m.emission), axis=1)
    dropped = int(np.sum(~good))
    idx = np.nonzero(good)[0]
    if not len(idx):
        return None, dropped, 0
    material = m.material_groups(idx)
    ptri, pbary, local = split_long_triangles(tri[idx], max_element_size)
    level = np.zeros(len(ptri), dtype=np.int64)
    if refine is not None:
        ptri, pbary, local, level = _refined_pieces(ptri, pbary, local, max_element_size, *refine)
    cross, norm = _triangle_geometry(ptri)
    keep = norm > 1e-14
    ptri, pbary, local, cross, norm, level = ptri[keep], pbary[keep], local[keep], cross[keep], norm[keep], level[keep]
    normal = cross / norm[:, None]
    centre = ptri.mean(axis=1)
    cell_size = CELL_FRACTION * max_element_size / 2.0 ** level[:, None]
    cell = np.floor((centre - tri[idx].reshape(-1, 3).min(axis=0)) / cell_size).astype(np.int64)
    key = np.column_stack([np.full(len(ptri), oid), material[local], normal_bins(normal), cell, level])
    return dict(tri=ptri, bary=pbary, source=idx[local], area=0.5 * norm, normal=normal, key=key), dropped, len(idx)


def region_levels(points: np.ndarray, regions) -> np.ndarray:
    """Refinement level (M,) at points: the finest of one object's regions (centres (K, 3), radii (K,),
    levels (K,)) that contains each point, 0 outside them all (or with no regions)."""
    from scipy.spatial import cKDTree

    level = np.zeros(len(points), dtype=np.int64)
    if regions is None or not len(points):
        return level
    centres, radii, levels = regions
    hits = cKDTree(points).query_ball_point(centres, radii)  # per region, the points inside
    counts = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
    if counts.sum():
        np.maximum.at(level, np.concatenate([np.asarray(h, dtype=np.int64) for h in hits]),
                      np.repeat(np.asarray(levels, dtype=np.int64), counts))
    return level


def _refined_pieces(ptri, pbary, local, s: float, centres, radii, levels):
    """Pieces in refinement regions split again to s/2^level (the finest region containing the piece's
    centre); returns the pieces, their barycentric corners in the source triangle, source, level."""
    level = region_levels(ptri.mean(axis=1), (centres, radii, levels))
    out = [(ptri[level == 0], pbary[level == 0], local[level == 0], level[level == 0])]
    for lv in np.unique(level[level > 0]):
        sel = np.nonzero(level == lv)[0]
        sub, sub_bary, parent = split_long_triangles(ptri[sel], s / 2.0**lv)
        bary = np.einsum("pjb,pbk->pjk", sub_bary, pbary[sel[parent]])
        out.append((sub, bary, local[sel[parent]], np.full(len(sub), lv)))
    return tuple(np.concatenate([o[i] for o in out]) for i in range(4))


def build_elements(scene: Scene, max_element_size: float, progress=None, refine=None, cache=None) -> Elements:
    """The light mesh of a scene (the element limit is checked by the caller, before the expensive
    steps). ``progress(fraction)`` is called after each object (by triangles done, pieces clustered per
    object) and while the objects' pieces are joined and gathered per element (the last 10%). ``refine``:
    {object index: regions} meshed finer (``_object_pieces``). ``cache``: a dict kept across builds of
    the same scene and size (refinement rounds): an object whose regions are the same object as last
    time gets its pieces from it instead of splitting its triangles again."""
    if not np.isfinite(max_element_size) or max_element_size <= 0:
        raise InputError(f"settings.max_element_size: must be a positive number of metres, got {max_element_size}")
    names = [m.name for m in scene.meshes]
    parts, dropped, triangles = [], 0, 0
    total = max(1, sum(len(m.triangles) for m in scene.meshes))
    done = n = 0
    for oid, m in enumerate(scene.meshes):
        regions = None if refine is None else refine.get(oid)
        if cache is not None and oid in cache and cache[oid][0] is regions:
            part, d, t = cache[oid][1]
        else:
            part, d, t = _object_pieces(oid, m, max_element_size, regions)
            if cache is not None:
                cache[oid] = (regions, (part, d, t))
        part = None if part is None else dict(part)  # the cached arrays stay as they are
        dropped += d
        triangles += t
        done += len(m.triangles)
        if part is not None:
            # the object's clusters, its pieces sorted by them: clusters never span objects, so the
            # objects' sorted parts, one after the other, are the whole scene's pieces sorted by element
            local = np.unique(packed_rows(part.pop("key")[:, 1:]), return_inverse=True)[1].reshape(-1)
            order = np.argsort(local, kind="stable")
            part = {k: v[order] for k, v in part.items()}
            part["element"] = local[order] + n
            part["object"] = np.full(int(local.max()) + 1, oid, dtype=np.int64)
            n += len(part["object"])
            parts.append(part)
        if progress is not None:
            progress(0.9 * done / total)
    if not parts:
        return _empty_elements(names, dropped, triangles)
    cat = {}
    for k in parts[0]:  # each array of the pieces (~0.2 s apiece at a million pieces)
        cat[k] = np.concatenate([p[k] for p in parts])
        if progress is not None:
            progress(0.9 + 0.05 * len(cat) / len(parts[0]))
    del parts
    piece_element, object_id = cat["element"], cat["object"]
    piece_start = np.searchsorted(piece_element, np.arange(n + 1))
    piece_tri, piece_area, piece_normal = cat["tri"], cat["area"], cat["normal"]
    first = piece_start[:-1]
    area = np.bincount(piece_element, piece_area, minlength=n)
    weighted = piece_normal * piece_area[:, None]
    normal = sum_rows(piece_element, weighted, n)
    length = np.linalg.norm(normal, axis=1)
    normal = np.where(length[:, None] > 1e-12 * area[:, None], normal, piece_normal[first])
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    centre = piece_tri.mean(axis=1) * piece_area[:, None]
    centroid = sum_rows(piece_element, centre, n) / area[:, None]
    if progress is not None:
        progress(0.97)
    source = cat["source"]
    reflectance = _piece_area_mean(scene, object_id[piece_element], source, piece_area, piece_element, area)
    emission = _per_element(scene, object_id, source[first], "emission")
    surface_class = np.where(np.abs(normal[:, 2]) >= HORIZONTAL_COS, CLASS_HORIZONTAL, CLASS_WALL)
    override = np.array([m.surface_class for m in scene.meshes], dtype=object)[object_id]
    surface_class[override == "wall"] = CLASS_WALL
    surface_class[override == "horizontal"] = CLASS_HORIZONTAL
    surface_class[override == "excluded"] = CLASS_EXCLUDED
    if progress is not None:
        progress(1.0)
    return Elements(
        area=area, normal=normal, centroid=centroid, object_id=object_id.astype(np.int64),
        reflectance=np.clip(reflectance, 0.0, 1.0), emission=np.maximum(emission, 0.0),
        surface_class=surface_class.astype(np.int64), object_names=names,
        piece_tri=piece_tri, piece_area=piece_area, piece_normal=piece_normal, piece_element=piece_element,
        piece_start=piece_start, piece_source=source, piece_barycentric=cat["bary"],
        source_triangles=triangles, dropped_faces=dropped,
    )


def _per_element(scene: Scene, object_id: np.ndarray, source: np.ndarray, field: str) -> np.ndarray:
    """Per element (N, 3): the per-triangle ``field`` of its first piece's source triangle (uniform
    within an element: clusters never mix materials)."""
    out = np.zeros((len(object_id), 3))
    for oid in np.unique(object_id):
        sel = object_id == oid
        out[sel] = getattr(scene.meshes[oid], field)[source[sel]]
    return out


def _piece_area_mean(scene: Scene, piece_object: np.ndarray, source: np.ndarray, piece_area: np.ndarray,
                     piece_element: np.ndarray, area: np.ndarray) -> np.ndarray:
    """Per element (N, 3): the area-weighted mean reflectance of its pieces' source triangles (a textured
    material's triangles differ; elsewhere it is the uniform value of the element's material)."""
    value = np.zeros((len(source), 3))
    for oid, lo, hi in object_runs(piece_object):
        value[lo:hi] = scene.meshes[oid].reflectance[source[lo:hi]]
    weighted = value * piece_area[:, None]
    return sum_rows(piece_element, weighted, len(area)) / area[:, None]


def estimate_light_mesh(scene: Scene, max_element_size: float, progress=None) -> tuple[int, int]:
    """Element and piece counts of the light mesh, estimated without building it (linear in the
    triangles). Elements: the clusters of the triangles no longer than ``max_element_size`` s, plus for
    each longer triangle the pieces its bisection makes (about max(L/s, 4·area/s²)); exact for scenes of
    small triangles, for large triangles an upper estimate (it counts pieces that may still share a
    cell). Pieces: the small triangles themselves plus those bisection pieces. ``progress(fraction)``
    after each object, by triangles."""
    s = float(max_element_size)
    total = pieces = done = 0
    all_triangles = max(1, sum(len(m.triangles) for m in scene.meshes))
    for m in scene.meshes:
        done += len(m.triangles)
        if progress is not None:
            progress(done / all_triangles)
        tri = m.triangle_points()
        if not len(tri):
            continue
        cross, norm = _triangle_geometry(tri)
        good = np.all(np.isfinite(tri), axis=(1, 2)) & np.isfinite(norm) & (norm > 1e-12)
        tri, cross, norm = tri[good], cross[good], norm[good]
        longest = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2).max(axis=1)
        large = longest > s * (1 + 1e-9)
        bisected = int(np.sum(np.maximum(np.ceil(longest[large] / s), np.ceil(2 * norm[large] / (s * s)))))
        total += bisected
        small = ~large
        pieces += bisected + int(small.sum())
        if small.any():
            material = m.material_groups(np.nonzero(good)[0][small])
            centre = tri[small].mean(axis=1)
            cell = np.floor((centre - tri.reshape(-1, 3).min(axis=0)) / (CELL_FRACTION * s)).astype(np.int64)
            key = np.column_stack([np.asarray(material).reshape(-1), normal_bins(cross[small] / norm[small, None]),
                                   cell])
            total += len(np.unique(packed_rows(key)))
    return total, pieces


def estimate_elements(scene: Scene, max_element_size: float) -> int:
    """Element count of the light mesh, estimated without building it (see estimate_light_mesh)."""
    return estimate_light_mesh(scene, max_element_size)[0]


def piece_corner_rows(elements: Elements) -> np.ndarray:
    """Each piece's first corner and two edges, a, b − a and c − b, coordinate by coordinate (9, P) float64:
    row 3·k + j is vector k's coordinate j (what sample_elements gathers per sample point)."""
    tri = elements.piece_tri
    return np.ascontiguousarray(np.concatenate([tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1]], axis=1).T)


FEW_PIECES = 4  # elements of at most this many pieces pick them by comparisons, not a binary search


def _pick_pieces(cum: np.ndarray, start: np.ndarray, end: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The piece p of each sample (M, S) with cum[p] <= u < cum[p + 1], within its element's pieces
    start..end − 1 (M,): what ``searchsorted(cum[1:], u, "right")`` clipped to them gives. An element of at
    most FEW_PIECES pieces (95% of the living room's) counts the boundaries below u, one broadcast
    comparison per boundary; the rest search (a binary search over all pieces per sample was half of
    the points' placement)."""
    count = end - start
    piece = np.repeat(start, u.shape[1]).reshape(u.shape)
    for j in range(1, FEW_PIECES):
        has = count > j
        if not has.any():
            break
        bound = np.where(has, cum.take(np.minimum(start + j, len(cum) - 1)), np.inf)
        piece += u >= bound[:, None]
    many = np.flatnonzero(count > FEW_PIECES)
    if len(many):
        found = np.searchsorted(cum[1:], u[many], side="right")
        np.clip(found, start[many, None], end[many, None] - 1, out=found)
        piece[many] = found
    return piece


def sample_elements(elements: Elements, elem: np.ndarray, uv: np.ndarray, dtype=np.float64,
                    corners: np.ndarray | None = None):
    """Uniform points on elements ``elem`` (M,) from unit-square samples ``uv`` (M, S, 2), stratified
    over the area of each element's pieces: u picks the piece (by area) and, rescaled within it, the
    point, so a stratified pattern stays stratified. Returns points (M, S, 3) of ``dtype`` and pieces
    (M, S). float64 by default (float32 weights put points ~1e-7 m off their plane: fine for ray origins
    lifted off the surface, not for the closed forms of direct light). ``corners``: piece_corner_rows,
    when the caller places many chunks (float32 keeps its own)."""
    el = elements
    cum = el.piece_cumulative_area  # (P + 1,): 0, then the running sum
    start = el.piece_start[elem]
    u = uv[..., 0].astype(np.float64)  # the piece is picked in float64: a float32 sum of 10^5 areas is too coarse
    u *= el.area[elem][:, None]
    u += cum[start][:, None]
    piece = _pick_pieces(cum, start, el.piece_start[elem + 1], u)
    a = el.piece_area.take(piece)
    u -= cum.take(piece + 1) - a
    u /= a
    np.clip(u, 0.0, 1.0 - 1e-7, out=u)
    np.sqrt(u, out=u)
    v = uv[..., 1].astype(dtype)
    u = u.astype(dtype, copy=False)
    # (1 − √u)·a + √u(1 − v)·b + √u·v·c = a + √u·((b − a) + v·(c − b)), coordinate by coordinate from
    # gathers of (a, b − a, c − b) (arithmetic on (M, S, 3) arrays runs numpy's loops 3 values at a time)
    if corners is None:  # float64 rows are not kept: 72 bytes per piece
        corners = piece_corner_rows(el) if dtype == np.float64 else el.piece_corner_rows32
    points = np.empty(piece.shape + (3,), dtype=dtype)
    for j in range(3):
        c = corners[6 + j].take(piece)
        c *= v
        c += corners[3 + j].take(piece)
        c *= u
        c += corners[j].take(piece)
        points[..., j] = c
    return points, piece


def _weld(elements: Elements) -> tuple[np.ndarray, np.ndarray]:
    """Welded piece vertices: the sorted unique (object id, quantized position) keys and, per piece
    corner, its index among them (P, 3). Vertices of different objects stay apart."""
    q = np.round(elements.piece_tri.reshape(-1, 3) / WELD_TOLERANCE).astype(np.int64)
    key = np.column_stack([np.repeat(elements.piece_object(), 3), q])
    uniq, inverse = np.unique(key, axis=0, return_inverse=True)
    return uniq, np.asarray(inverse).reshape(-1, 3)


def _incidence(elements: Elements, welded: np.ndarray, vertex_count: int) -> sp.csr_matrix:
    """Binary (vertices × N) matrix: 1 where an element has the vertex as a corner of one of its pieces."""
    p = len(welded)
    inc = sp.csr_matrix((np.ones(3 * p), (welded.reshape(-1), np.repeat(elements.piece_element, 3))),
                        shape=(vertex_count, elements.count))
    inc.sum_duplicates()
    inc.data[:] = 1.0
    return inc


def _gouraud(elements: Elements, inc: sp.csr_matrix, vertex_of_row: np.ndarray, normal_of_row: np.ndarray,
             smooth_cos: float) -> sp.csr_matrix:
    """Row-normalized, area-weighted (rows × N) interpolation: row r averages the elements touching vertex
    ``vertex_of_row[r]`` (-1: none) that face within arccos(smooth_cos) of ``normal_of_row[r]``."""
    rows_total = len(vertex_of_row)
    idx = np.nonzero(vertex_of_row >= 0)[0]
    cand = inc[vertex_of_row[idx]].tocoo()
    rows, cols = idx[cand.row], cand.col
    keep = np.einsum("ij,ij->i", normal_of_row[rows], elements.normal[cols]) >= smooth_cos
    rows, cols = rows[keep], cols[keep]
    mat = sp.csr_matrix((elements.area[cols], (rows, cols)), shape=(rows_total, elements.count))
    rs = np.asarray(mat.sum(axis=1)).ravel()
    return (sp.diags(np.divide(1.0, rs, out=np.zeros_like(rs), where=rs > 0)) @ mat).tocsr()


def adjacency(elements: Elements) -> sp.csr_matrix:
    """Row-normalized, area-weighted neighbour averaging matrix W: (W @ x)_i is the mean of x over the
    elements sharing a vertex with element i (same object, i itself excluded). Rows of isolated
    elements are zero."""
    uniq, welded = _weld(elements)
    inc = _incidence(elements, welded, len(uniq)).T.tocsr()  # (N × vertices)
    touch = (inc @ inc.T).tocsr()
    touch.setdiag(0)
    touch.eliminate_zeros()
    touch.data[:] = 1.0
    weighted = touch @ sp.diags(elements.area)
    rowsum = np.asarray(weighted.sum(axis=1)).ravel()
    inv = np.divide(1.0, rowsum, out=np.zeros_like(rowsum), where=rowsum > 0)
    return (sp.diags(inv) @ weighted).tocsr()


def corner_interpolation(
    elements: Elements, scene: Scene, smooth_cos: float = np.cos(np.radians(45))
) -> dict[str, sp.csr_matrix]:
    """Per object, a sparse (corners × N) matrix that Gouraud-interpolates element values to the
    object's mesh corners: a corner takes the area-weighted mean of the elements of its object that
    touch its position and face within 45° of its triangle's normal."""
    n = elements.count
    if n == 0:
        return {m.name: sp.csr_matrix((len(m.corner_vertex), 0)) for m in scene.meshes}
    uniq, welded = _weld(elements)
    inc = _incidence(elements, welded, len(uniq))
    result: dict[str, sp.csr_matrix] = {}
    for oid, m in enumerate(scene.meshes):
        ncorner = len(m.corner_vertex)
        if ncorner == 0 or len(m.triangles) == 0:
            result[m.name] = sp.csr_matrix((ncorner, n))
            continue
        tri_of_corner, tn = corner_triangle_normals(m)
        # locate each corner's welded vertex among the piece vertices (same key as _weld)
        cq = np.round(m.vertices[m.corner_vertex] / WELD_TOLERANCE).astype(np.int64)
        vertex = _match_rows(uniq, np.column_stack([np.full(ncorner, oid), cq]))
        vertex[tri_of_corner < 0] = -1
        result[m.name] = _gouraud(elements, inc, vertex, tn[tri_of_corner], smooth_cos)
    return result


def corner_triangle_normals(m) -> tuple[np.ndarray, np.ndarray]:
    """For a mesh object: one triangle containing each corner (-1: none) and every triangle's unit
    normal (zero for degenerate triangles)."""
    tri_of_corner = np.full(len(m.corner_vertex), -1, dtype=np.int64)
    tri_of_corner[m.triangles.reshape(-1)] = np.repeat(np.arange(len(m.triangles)), 3)
    cross, norm = _triangle_geometry(m.triangle_points())
    tn = np.divide(cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 0)
    return tri_of_corner, tn


def _match_rows(table: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Index of each of ``rows`` in the lexicographically sorted unique ``table`` (or -1)."""
    if len(table) == 0:
        return np.full(len(rows), -1)
    dtype = np.dtype([(f"f{i}", table.dtype) for i in range(table.shape[1])])
    t = np.ascontiguousarray(table).view(dtype).ravel()
    r = np.ascontiguousarray(rows.astype(table.dtype)).view(dtype).ravel()
    idx = np.searchsorted(t, r)
    idx = np.clip(idx, 0, len(t) - 1)
    return np.where(t[idx] == r, idx, -1)


def piece_corner_interpolation(elements: Elements, smooth_cos: float = np.cos(np.radians(45))) -> sp.csr_matrix:
    """Sparse (3P × N) matrix giving each piece corner (row 3p + j) the Gouraud value at that point:
    the area-weighted mean over the elements of the same object that touch the vertex and face within
    45° of the piece. Used for result meshes and pictures (drawn as the pieces)."""
    if elements.count == 0:
        return sp.csr_matrix((0, 0))
    uniq, welded = _weld(elements)
    return _gouraud(elements, _incidence(elements, welded, len(uniq)), welded.reshape(-1),
                    np.repeat(elements.piece_normal, 3, axis=0), smooth_cos)
