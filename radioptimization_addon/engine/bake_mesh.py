"""The bake copy's mesh (design.md §3 "Bakes"): an object's triangles, subdivided where the lighting varies
until linear interpolation of the corner colours reproduces the solution within ``max_error`` of the
object's mean radiance; flat regions stay as the artist modelled them.

Refinement works in each source triangle's barycentric coordinates, so UVs and any other corner data of
the source mesh carry over exactly (``barycentric``). The criterion is refine.py's, the light mesh's too:
a triangle is tested at a grid of probe points (``refine.probe_pattern``: edge and interior points,
spaced at most ``probe_spacing`` apart) against the linear interpolation of its corner values
(``refine.interpolation_errors``), and the triangles ``refine.split_selection`` picks get their three
edges split; every triangle then splits the edges marked on it (1 edge: 2 children, 2 edges: 3, 3 edges:
4), so the mesh stays conforming (no T-junctions) and welded. Values come from
``evaluate(triangle, barycentric)``: the point sensors (sensors.py), direct light exact, indirect from the
light mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .refine import interpolation_errors, probe_pattern, relative_error, split_selection

MAX_LEVELS = 14  # refinement rounds
MAX_PROBES_PER_EDGE = 12
WELD_QUANTUM = 1e-6  # metres: bake vertices closer than this are one vertex
DYADIC = float(2**30)  # barycentric coordinates of midpoints are dyadic: exact keys at this resolution


@dataclass
class BakeMesh:
    """A welded triangle mesh over an object's source triangles, with colours per corner."""

    vertices: np.ndarray  # (V, 3) world space, metres
    triangles: np.ndarray  # (T, 3) vertex indices
    source: np.ndarray  # (T,) source triangle of each
    barycentric: np.ndarray  # (T, 3, 3): corner j = Σ_b barycentric[t, j, b] · source corner b
    radiance: np.ndarray  # (T, 3, 3) B/π per corner and channel
    lighting: np.ndarray  # (T, 3, 3) H/π per corner and channel
    error: float  # area-weighted mean |interpolated − solution| at the probes, relative to the object's mean
    max_error: float  # the worst probe's, relative to the mean
    levels: int  # refinement rounds used
    evaluations: int  # points evaluated


class _Cache:
    """Values per (source triangle, barycentric point), each point evaluated once."""

    def __init__(self, evaluate):
        self.evaluate = evaluate
        self.keys = np.zeros((0, 3), dtype=np.int64)
        self.radiance = np.zeros((0, 3))
        self.lighting = np.zeros((0, 3))
        self.count = 0

    def get(self, tri: np.ndarray, bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = np.column_stack([tri, np.round(bary[:, :2] * DYADIC).astype(np.int64)])
        uniq, inverse = np.unique(key, axis=0, return_inverse=True)
        inverse = np.asarray(inverse).reshape(-1)
        known = _find_rows(self.keys, uniq)
        new = np.nonzero(known < 0)[0]
        if len(new):
            first = np.zeros(len(uniq), dtype=np.int64)
            first[inverse] = np.arange(len(inverse))
            rad, lit = self.evaluate(tri[first[new]], bary[first[new]])
            self.count += len(new)
            self.keys = np.concatenate([self.keys, uniq[new]])
            self.radiance = np.concatenate([self.radiance, rad])
            self.lighting = np.concatenate([self.lighting, lit])
            order = np.lexsort(self.keys.T[::-1])
            self.keys, self.radiance, self.lighting = self.keys[order], self.radiance[order], self.lighting[order]
            known = _find_rows(self.keys, uniq)
        return self.radiance[known[inverse]], self.lighting[known[inverse]]


def _find_rows(table: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Index of each row in the lexicographically sorted ``table`` (or -1)."""
    if not len(table):
        return np.full(len(rows), -1)
    dtype = np.dtype([(f"f{i}", np.int64) for i in range(table.shape[1])])
    t = np.ascontiguousarray(table).view(dtype).ravel()
    r = np.ascontiguousarray(rows).view(dtype).ravel()
    idx = np.clip(np.searchsorted(t, r), 0, len(t) - 1)
    return np.where(t[idx] == r, idx, -1)


def adaptive_bake(points: np.ndarray, evaluate, mean: float, max_error: float, probe_spacing: float,
                  min_edge: float, max_triangles: int = 400_000) -> BakeMesh:
    """Refine source triangles ``points`` (S, 3, 3) (world space) until the area-weighted mean difference
    between the solution and the linear interpolation of the corner values (largest channel, measured
    at the probes) is within ``max_error × mean``; triangles whose longest edge is below ``min_edge`` are
    not split, and refinement stops at ``max_triangles``. Each round splits the triangles that hold
    refine.SPLIT_SHARE of the error, so flat regions stay coarse.
    ``evaluate(source (M,), barycentric (M, 3))`` returns (radiance (M, 3), lighting (M, 3))."""
    s = len(points)
    cache = _Cache(evaluate)
    source = np.arange(s)
    bary = np.broadcast_to(np.eye(3), (s, 3, 3)).copy()
    levels = 0
    for level in range(MAX_LEVELS + 1):
        corner_rad, _ = cache.get(np.repeat(source, 3), bary.reshape(-1, 3))
        corner_rad = corner_rad.reshape(-1, 3, 3)
        pos = np.einsum("tjb,tbk->tjk", bary, points[source])
        edges = np.linalg.norm(pos - np.roll(pos, -1, axis=1), axis=2)
        longest = edges.max(axis=1)
        area = 0.5 * np.linalg.norm(np.cross(pos[:, 1] - pos[:, 0], pos[:, 2] - pos[:, 0]), axis=1)
        err_t, worst_t = _probe_errors(cache, source, bary, corner_rad, longest, probe_spacing)
        split = split_selection(err_t, area, mean, max_error, longest > min_edge)
        if split is None or level == MAX_LEVELS or len(source) >= max_triangles:
            break
        source, bary = _split(source, bary, pos, split)
        levels = level + 1
    corner_rad, corner_lit = cache.get(np.repeat(source, 3), bary.reshape(-1, 3))
    pos = np.einsum("tjb,tbk->tjk", bary, points[source])
    q = np.round(pos.reshape(-1, 3) / WELD_QUANTUM).astype(np.int64)
    _, first, inverse = np.unique(q, axis=0, return_index=True, return_inverse=True)
    area = 0.5 * np.linalg.norm(np.cross(pos[:, 1] - pos[:, 0], pos[:, 2] - pos[:, 0]), axis=1)
    return BakeMesh(
        vertices=pos.reshape(-1, 3)[first], triangles=np.asarray(inverse).reshape(-1, 3), source=source,
        barycentric=bary, radiance=corner_rad.reshape(-1, 3, 3), lighting=corner_lit.reshape(-1, 3, 3),
        error=relative_error(err_t, area, mean),
        max_error=float(worst_t.max(initial=0.0)) / mean if mean > 0 else 0.0, levels=levels, evaluations=cache.count,
    )


def _probe_errors(cache, source, bary, corner_rad, longest, probe_spacing):
    """Per triangle: mean and worst |value − linear interpolation| (largest channel) over its probes."""
    t = len(source)
    n_per = np.clip(np.ceil(longest / probe_spacing).astype(np.int64), 2, MAX_PROBES_PER_EDGE)
    mean_err, worst_err = np.zeros(t), np.zeros(t)
    for n in np.unique(n_per):
        idx = np.nonzero(n_per == n)[0]
        pattern = probe_pattern(int(n))  # (K, 3) in the sub-triangle's own coordinates
        k = len(pattern)
        b = np.einsum("kj,tjb->tkb", pattern, bary[idx])  # in the source triangle's coordinates
        rad, _ = cache.get(np.repeat(source[idx], k), b.reshape(-1, 3))
        interp = np.einsum("kj,tjc->tkc", pattern, corner_rad[idx])
        mean_err[idx], worst_err[idx] = interpolation_errors(rad.reshape(len(idx), k, 3), interp)
    return mean_err, worst_err


def _split(source, bary, pos, split):
    """Split the edges of the ``split`` triangles (and the same edges of their neighbours): each triangle
    splits into 2, 3 or 4 by the midpoints of its marked edges."""
    t = len(source)
    q = np.round(pos.reshape(-1, 3) / WELD_QUANTUM).astype(np.int64)
    _, vid = np.unique(q, axis=0, return_inverse=True)
    vid = np.asarray(vid).reshape(t, 3)
    a, b = vid, np.roll(vid, -1, axis=1)  # edge j: corner j -> corner j+1
    ekey = np.minimum(a, b) * (int(vid.max()) + 1) + np.maximum(a, b)
    marked_keys = np.unique(ekey[split].reshape(-1))
    marked = np.isin(ekey, marked_keys)  # (T, 3)
    count = marked.sum(axis=1)
    out_src, out_bary = [source[count == 0]], [bary[count == 0]]
    mid = 0.5 * (bary + np.roll(bary, -1, axis=1))  # (T, 3, 3): midpoint of edge j
    for c in (1, 2, 3):
        idx = np.nonzero(count == c)[0]
        if not len(idx):
            continue
        m = marked[idx]
        # rotate each triangle so that its pattern starts at edge 0
        if c == 1:
            r = np.argmax(m, axis=1)
        elif c == 2:
            r = (np.argmin(m, axis=1) + 1) % 3  # the unmarked edge becomes edge 2
        else:
            r = np.zeros(len(idx), dtype=np.int64)
        order = (r[:, None] + np.arange(3)[None, :]) % 3
        cb = np.take_along_axis(bary[idx], order[:, :, None], axis=1)
        mb = np.take_along_axis(mid[idx], order[:, :, None], axis=1)
        c0, c1, c2, m0, m1, m2 = cb[:, 0], cb[:, 1], cb[:, 2], mb[:, 0], mb[:, 1], mb[:, 2]
        if c == 1:  # edge 0 split
            kids = [(c0, m0, c2), (m0, c1, c2)]
        elif c == 2:  # edges 0 and 1 split, edge 2 not
            kids = [(c0, m0, c2), (m0, c1, m1), (m0, m1, c2)]
        else:
            kids = [(c0, m0, m2), (m0, c1, m1), (m2, m1, c2), (m0, m1, m2)]
        for kid in kids:
            out_src.append(source[idx])
            out_bary.append(np.stack(kid, axis=1))
    return np.concatenate(out_src), np.concatenate(out_bary)


def object_mean_radiance(model, solution, oid: int) -> float:
    """The object's area-weighted mean outgoing radiance B/π, largest channel (0 when unlit)."""
    el = model.elements
    mask = el.object_id == oid
    a = el.area[mask]
    if not mask.any() or a.sum() <= 0:
        return 0.0
    b = model.element_values(solution.radiosity)[mask] / np.pi
    return float(np.max((b * a[:, None]).sum(axis=0) / a.sum()))


def bake_object(model, solution, name: str, max_error: float = 0.02, state=None, final: bool | None = None,
                field=None) -> BakeMesh | None:
    """The bake copy's mesh of the engine object ``name`` for a solved state (None when it has no
    triangles or no light). Probes are spaced half a light-mesh element apart (``max_element_size``/2),
    triangles are not split below a 32nd of that."""
    from .sensors import CORNER_INSET, FINAL_VISIBILITY, IndirectField, LightingOverride, shared_sensors, surface_values

    oid = next(i for i, m in enumerate(model.scene.meshes) if m.name == name)
    m = model.scene.meshes[oid]
    final = model.settings.final_quality if final is None else final
    mean = object_mean_radiance(model, solution, oid)
    if not len(m.triangles) or mean <= 0:
        return None
    state = state if isinstance(state, LightingOverride) or state is None else LightingOverride.of(state)
    field = IndirectField(model, solution, final) if field is None else field
    _pts, normals, corners, sensor, t = shared_sensors(m)
    corner_normal = np.zeros((len(m.corner_vertex), 3))
    corner_normal[corners] = normals[sensor]
    valid = np.unique(t)
    tri_points = m.triangle_points()[valid]
    cn = corner_normal[m.triangles[valid]]
    vis = model.settings.area_samples * (FINAL_VISIBILITY if final else 1)

    def evaluate(src, b):
        p = np.einsum("mb,mbk->mk", b, tri_points[src])
        p = p + CORNER_INSET * (tri_points[src].mean(axis=1) - p)
        n = np.einsum("mb,mbk->mk", b, cn[src])
        n /= np.maximum(np.linalg.norm(n, axis=1), 1e-30)[:, None]
        return surface_values(model, oid, p, n, valid[src], field, state, vis)

    size = model.settings.max_element_size
    if not np.isfinite(size):
        size = float(np.linalg.norm(np.ptp(m.vertices, axis=0))) / 8
    mesh = adaptive_bake(tri_points, evaluate, mean, max_error, 0.5 * size, size / 64)
    mesh.source = valid[mesh.source]
    return mesh


def bake_objects(model, solution, max_error: float = 0.02, state=None, final: bool | None = None,
                 names=None) -> dict[str, BakeMesh]:
    """``bake_object`` of every lit mesh (or of the named ones), sharing one indirect field."""
    from .sensors import IndirectField

    final = model.settings.final_quality if final is None else final
    field = IndirectField(model, solution, final)
    out = {}
    for m in model.scene.meshes:
        if names is not None and m.name not in names:
            continue
        baked = bake_object(model, solution, m.name, max_error, state=state, final=final, field=field)
        if baked is not None:
            out[m.name] = baked
    return out
