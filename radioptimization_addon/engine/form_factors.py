"""Form factors by Monte Carlo ray casting (gathering), stored sparse.

Why this method: each element *side* shoots K stratified, cosine-weighted rays from stratified points on
its surface; F_ij is the fraction of rays whose first hit is side j. This is an unbiased estimate of
the form factor integral (paper §2.2) including visibility, costs O(N·K) rays (not O(N²) pairs),
has at most K non-zeros per row (memory O(N·K)), and a closed enclosure's rows sum to exactly 1.
Measured (``scripts/bench_engine.py``, README): at K = 128 the analytic catalog cases agree within
~1%, and Embree casts the rays of 20k elements in a few seconds on 2 cores. Reciprocity
A_i F_ij = A_j F_ji holds in expectation (checked per surface pair in the tests).

Sides: every element has a front (along its normal) and a back side; side i < N is element i's front,
side N + i its back. Blender renders faces two-sided, so light reflects off both. Elements are sets of
pieces (meshing.py): rays start on the pieces, about each piece's own normal, and a hit on piece p is a
hit on element ``piece_element[p]``, on the side the piece's normal says.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor, as_completed

import numpy as np
import scipy.sparse as sp

from .meshing import Elements, sample_elements
from .raycast import RayCaster
from .sampling import PERMUTATION_BANK, cosine_directions, cosine_local, stratified_unit_square, tangent_rows

RAYS_PER_CHUNK = 1 << 19  # rays per chunk of sides: each chunk its own generator
RAYS_PER_BLOCK = 1 << 17  # rays sampled, cast and tallied at once within a chunk (~15 MB of arrays)


def ray_offset(elements: Elements) -> float:
    """Distance by which ray origins are lifted off their surface (scale-aware)."""
    if elements.count == 0:
        return 1e-5
    return float(max(elements.extent, 1e-3) * 1e-4)


def side_normals(elements: Elements) -> np.ndarray:
    return np.concatenate([elements.normal, -elements.normal])


def piece_side_frames(elements: Elements) -> np.ndarray:
    """Each piece side's tangent frame and normal, coordinate by coordinate (9, 2P) float32 as Embree takes
    them: rows 0–2 the first tangent, 3–5 the second, 6–8 the normal; columns < P the pieces' fronts, the
    rest their backs. The form-factor rays gather them per ray (computed per ray they were ~15% of the
    stage's arithmetic besides the rays; per call, 5% of the light's reach rounds at 200k pieces)."""
    p = len(elements.piece_normal32)
    out = np.empty((9, 2 * p), dtype=np.float32)
    for side, normal in ((slice(0, p), elements.piece_normal32), (slice(p, 2 * p), -elements.piece_normal32)):
        # written row by row into the output (orthonormal_frames' (2P, 3) copies, a float64 (2P, 9) array
        # and its transpose took 1.35 s at a million pieces: a 1.7 s pause of the progress bar)
        n0, n1, n2 = normal[:, 0], normal[:, 1], normal[:, 2]
        for k, row in enumerate((*tangent_rows(n0, n1, n2), n0, n1, n2)):
            out[k, side] = row
    return out


def form_factors(
    elements: Elements,
    caster: RayCaster,
    rays_per_side: int = 128,
    seed: int = 0,
    progress=None,
    dtype=np.float32,
    sides: np.ndarray | None = None,
    frames: np.ndarray | None = None,
) -> sp.csr_matrix:
    """(2N × 2N) CSR matrix F with F[i, j] = fraction of side i's cosine-weighted hemisphere that sees
    side j first. ``progress(done_fraction)`` is called after each chunk (it may raise Cancelled).
    ``sides``: only these rows (S,), in their order, as an (S × 2N) matrix (the light's reach, see
    radiosity.py); by default all 2N. ``frames``: piece_side_frames(elements), when the caller casts
    several rounds.

    Chunks of sides are sampled, cast and tallied in a thread pool (numpy and Embree release the GIL).
    A chunk is the sides asked for within one block of ``RAYS_PER_CHUNK // rays_per_side`` consecutive
    side indices; the block draws its generator's samples for all of its sides, seeded by (seed, block),
    and each side takes its own: a side's rays depend on its index, the seed and the rays per side only,
    not on scheduling nor on which other sides are cast (the light's reach rounds, a light added or moved
    reaching other sides: the sides reached before keep their rays).
    """
    n = elements.count
    ns = 2 * n
    rows = np.arange(ns) if sides is None else np.asarray(sides, dtype=np.int64)
    if n == 0 or not len(rows):
        return sp.csr_matrix((len(rows), ns), dtype=dtype)
    k = int(rays_per_side)
    frames = piece_side_frames(elements) if frames is None else frames
    pieces_total = len(elements.piece_normal32)
    eps = np.float32(ray_offset(elements))
    chunk = max(1, RAYS_PER_CHUNK // k)
    order = np.argsort(rows, kind="stable") if np.any(np.diff(rows) < 0) else None
    ordered = rows if order is None else rows[order]
    block = ordered // chunk
    starts = [0, *(np.flatnonzero(np.diff(block)) + 1).tolist()]
    ends = [*starts[1:], len(ordered)]

    def cast(sides, uv_origin, uv_direction):
        m = len(sides)
        origins, piece = sample_elements(elements, sides % n, uv_origin, np.float32)
        ray_piece = piece.reshape(-1)
        ray_piece += pieces_total * np.repeat(sides >= n, k)
        # cosine-weighted directions about each ray's piece side, coordinate by coordinate from 1-D gathers
        # of the frames' rows (strided (rays, 9) columns ran numpy's loops ~2× slower)
        x, y, z = cosine_local(uv_direction.reshape(-1, 2))
        dirs = np.empty((len(ray_piece), 3), dtype=np.float32)
        origins = origins.reshape(-1, 3)
        for j in range(3):
            normal = frames[6 + j].take(ray_piece)
            c = x * frames[j].take(ray_piece)
            c += y * frames[3 + j].take(ray_piece)
            c += z * normal
            dirs[:, j] = c
            normal *= eps
            origins[:, j] += normal  # lifted off the surface along the side's normal
        del piece, ray_piece, x, y, z
        return _tally_hits(elements, caster, origins, dirs, m, k, dtype)

    def tally(index: int):
        sides = ordered[starts[index]:ends[index]]
        b = int(block[starts[index]])
        first = b * chunk
        rng = np.random.default_rng([seed, b])
        m = len(sides)
        # Stratify origins and directions independently; strata are paired in random order. The block's
        # every side is drawn (its sides not cast here too), so each side's samples are its own.
        local = sides - first
        uv_origin = stratified_unit_square(rng, chunk, k, PERMUTATION_BANK)
        uv_direction = stratified_unit_square(rng, chunk, k, PERMUTATION_BANK)
        if m < chunk:
            uv_origin, uv_direction = uv_origin[local], uv_direction[local]
        # the chunk's rays cast in blocks: the same rays and tallies, a quarter of the arrays per thread
        step = max(1, RAYS_PER_BLOCK // k)
        parts = [cast(sides[a:a + step], uv_origin[a:a + step], uv_direction[a:a + step]) for a in range(0, m, step)]
        return tuple(np.concatenate(p) for p in zip(*parts, strict=True))

    F = _assemble(caster, tally, len(starts), ns, progress)
    return F if order is None else F[np.argsort(order)]


def _tally_hits(elements: Elements, caster: RayCaster, origins, dirs, m: int, k: int, dtype):
    """Cast m·k rays (k per row) and count, per row, the fraction that first hits each element side:
    piece hit -> its element, front side when the ray meets the piece against its normal. Returns the
    row's non-zero count, the side indices and the fractions (CSR pieces)."""
    n = elements.count
    ns = 2 * n
    prim, _ = caster.intersect(origins, dirs, threads=1, distances=False)
    # 32-bit keys (row · 2N + side) sort about twice as fast as 64-bit ones, where they fit
    key_type = np.int32 if m * ns < np.iinfo(np.int32).max else np.int64
    missed = prim < 0
    hit_piece = np.where(missed, 0, prim)  # keyed over all rays, the misses dropped after (few in rooms)
    # the back side is hit where the ray runs along the piece's normal: the sign of d·n, by coordinate
    normal = elements.piece_normal_rows
    facing = dirs[:, 0] * normal[0].take(hit_piece)
    facing += dirs[:, 1] * normal[1].take(hit_piece)
    facing += dirs[:, 2] * normal[2].take(hit_piece)
    key = np.repeat(np.arange(0, m * ns, ns, dtype=key_type), k)
    key += elements.piece_element.take(hit_piece).astype(key_type, copy=False)
    key += (facing >= 0).astype(key_type) * key_type(n)
    if missed.any():
        key = key[~missed]
    key.sort()
    first = np.ones(len(key), dtype=bool)
    np.not_equal(key[1:], key[:-1], out=first[1:])
    keys = key[first]
    counts = np.diff(np.append(np.nonzero(first)[0], len(key)))
    return np.bincount(keys // ns, minlength=m), (keys % ns).astype(np.int32), (counts / k).astype(dtype)



def _assemble(caster: RayCaster, tally, chunks: int, columns: int, progress) -> sp.csr_matrix:
    """Run ``tally`` over chunk indices in a thread pool and stack the rows in chunk order into one CSR
    matrix (the result does not depend on scheduling); progress is reported as each chunk ends."""
    results = [None] * chunks
    with ThreadPoolExecutor(caster.threads) as pool:
        futures = {pool.submit(tally, i): i for i in range(chunks)}
        for done, future in enumerate(as_completed(futures), 1):  # report as each chunk ends
            results[futures[future]] = future.result()
            if progress is not None:
                progress(done / chunks)
    row_counts = np.concatenate([r[0] for r in results])
    indptr = np.concatenate([[0], np.cumsum(row_counts)])
    return sp.csr_matrix(
        (np.concatenate([r[2] for r in results]), np.concatenate([r[1] for r in results]), indptr),
        shape=(len(row_counts), columns),
    )


def with_rows_replaced(F: sp.csr_matrix, rows: np.ndarray, R: sp.csr_matrix, area: np.ndarray) -> sp.csr_matrix:
    """F (S × S) with rows ``rows`` (distinct indices into its sides) replaced by the estimates R
    (len(rows) × S), and those sides' *columns* in every other row by reciprocity, F_ji = F_ij A_i / A_j
    (``area`` (S,) of each side): a row's rays reach a side i it rarely hits through a few counts, R's rows
    cast many more; entries between two replaced rows are R's own. Rows keep their sums in expectation; a
    row whose sum the exchange takes above 1 (a small side beside a large replaced one: one of R's counts is
    a large share of its hemisphere) is scaled back to 1, as a hemisphere cannot see more than itself."""
    S = F.shape[0]
    replaced = np.zeros(S, dtype=bool)
    replaced[rows] = True
    keep = sp.diags((~replaced).astype(F.dtype))
    R = R.tocoo()
    i, j, f = np.asarray(rows)[R.row], R.col, R.data.astype(np.float64)
    other = ~replaced[j]
    ji = sp.csr_matrix((f[other] * area[i[other]] / area[j[other]], (j[other], i[other])), shape=(S, S))
    out = (keep @ F @ keep + sp.csr_matrix((f, (i, j)), shape=(S, S)) + ji).tocsr()
    total = np.asarray(out.sum(axis=1)).ravel()
    out = (sp.diags(1.0 / np.maximum(total, 1.0)) @ out).tocsr().astype(F.dtype)
    out.sort_indices()
    return out


def gather_matrix(
    elements: Elements,
    caster: RayCaster,
    points: np.ndarray,
    normals: np.ndarray,
    rays: int = 128,
    seed: int = 0,
    progress=None,
) -> sp.csr_matrix:
    """(M × 2N) CSR matrix G: row m is the fraction of point m's cosine-weighted hemisphere (about its
    unit normal) that sees each element side first, from ``rays`` stratified rays. G @ B is the
    irradiance that radiosities B of the sides send to the points (final gathering)."""
    m_total = len(points)
    ns = 2 * elements.count
    if m_total == 0 or elements.count == 0:
        return sp.csr_matrix((m_total, ns))
    k = int(rays)
    eps = ray_offset(elements)
    chunk = max(1, RAYS_PER_CHUNK // k)
    starts = list(range(0, m_total, chunk))

    def tally(index: int):
        a = starts[index]
        b = min(a + chunk, m_total)
        rng = np.random.default_rng([seed, 1 << 20, index])
        nrm = normals[a:b]
        dirs = cosine_directions(nrm, stratified_unit_square(rng, b - a, k)).reshape(-1, 3)
        origins = np.repeat(points[a:b] + eps * nrm, k, axis=0)
        return _tally_hits(elements, caster, origins, dirs, b - a, k, np.float64)

    return _assemble(caster, tally, len(starts), ns, progress)
