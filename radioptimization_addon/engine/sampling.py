"""Seeded, stratified sample patterns: points on triangles, cosine-weighted hemisphere directions.

Every function takes a ``numpy.random.Generator`` so results are deterministic for a seed.
"""

from __future__ import annotations

import functools

import numpy as np

PERMUTATION_BANK = 256  # the form-factor chunks' cell orders: drawn per call, more rows pick from them


def stratified_unit_square(rng: np.random.Generator, count: int, samples: int,
                           bank: int | None = None) -> np.ndarray:
    """(count, samples, 2) jittered-grid samples of [0,1)², one independent jitter per row.

    The grid is ceil(sqrt(samples)) wide; each row takes ``samples`` of its cells in a random order, so
    sample j of one pattern is uncorrelated with sample j of another (patterns are paired index by index:
    origins with directions, receiver points with emitter points). The orders: one independent
    permutation per row, or with ``bank``, up to ``bank`` of them and the further rows each pick one of
    those at random (a row's pattern has the same distribution, its jitter stays its own; a permutation
    per row was ~15% of the form factors' arithmetic besides the rays). Up to ``bank`` rows draw the same
    bits either way.
    """
    m = int(np.ceil(np.sqrt(samples)))
    bank = count if bank is None else min(count, bank)
    order = rng.permuted(np.broadcast_to(np.arange(m * m, dtype=np.int32), (bank, m * m)), axis=1)[:, :samples]
    cells = _grid_cells(m).take(order, axis=0)  # the cells' corners (column, row) (bank, samples, 2)
    jitter = rng.random((count, samples, 2), dtype=np.float32)
    jitter += cells if count == bank else cells.take(rng.integers(0, bank, count), axis=0)
    jitter /= np.float32(m)
    return jitter


@functools.lru_cache(maxsize=8)
def _grid_cells(m: int) -> np.ndarray:
    """(m², 2) float32 corners (column, row) of an m × m grid's cells, in row-major order (read-only)."""
    row, column = np.divmod(np.arange(m * m), m)
    cells = np.stack([column, row], axis=1).astype(np.float32)
    cells.flags.writeable = False
    return cells


def points_on_triangles(tri: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Map unit-square samples ``uv`` (T, S, 2) to uniform points on triangles ``tri`` (T, 3, 3)."""
    su = np.sqrt(uv[..., 0])
    b0 = 1.0 - su
    b1 = su * (1.0 - uv[..., 1])
    b2 = su * uv[..., 1]
    return (
        b0[..., None] * tri[:, None, 0]
        + b1[..., None] * tri[:, None, 1]
        + b2[..., None] * tri[:, None, 2]
    )


def tangent_rows(n0: np.ndarray, n1: np.ndarray, n2: np.ndarray) -> tuple[np.ndarray, ...]:
    """The coordinates (x, y, z of the first tangent, then of the second) of two tangents completing each
    unit normal (n0, n1, n2) to a right-handed frame (Duff et al. 2017), one array each."""
    sign = np.where(n2 >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n2)
    b = n0 * n1 * a
    return 1.0 + sign * n0**2 * a, sign * b, -sign * n0, b, sign + n1**2 * a, -n1


def orthonormal_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two tangents (T, 3) completing each unit normal to a right-handed frame (tangent_rows)."""
    rows = tangent_rows(normals[:, 0], normals[:, 1], normals[:, 2])
    return np.stack(rows[:3], axis=-1), np.stack(rows[3:], axis=-1)


def cosine_directions(normals: np.ndarray, uv: np.ndarray, frames: tuple | None = None) -> np.ndarray:
    """Cosine-weighted directions (T, S, 3) about unit ``normals`` (T, 3) from samples ``uv`` (T, S, 2).
    ``frames``: ``orthonormal_frames(normals)`` when the caller has them (e.g. gathered per piece)."""
    x, y, z = cosine_local(uv)
    t1, t2 = orthonormal_frames(normals) if frames is None else frames
    # coordinate by coordinate: arithmetic on (T, S, 3) arrays runs numpy's loops 3 values at a time
    out = np.empty(x.shape + (3,), dtype=np.result_type(x, t1, normals))
    for j in range(3):
        c = x * t1[:, None, j]
        c += y * t2[:, None, j]
        c += z * normals[:, None, j]
        out[..., j] = c
    return out


def cosine_local(uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cosine-weighted directions from unit-square samples ``uv`` (..., 2) in a local frame whose z is the
    normal: their coordinates x, y, z (...), each an array of uv's shape without its last axis."""
    r = np.sqrt(uv[..., 0])
    phi = 2.0 * np.pi * uv[..., 1]
    return r * np.cos(phi), r * np.sin(phi), np.sqrt(np.clip(1.0 - uv[..., 0], 0.0, 1.0))
