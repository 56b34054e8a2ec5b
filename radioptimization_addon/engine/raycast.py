"""Embree ray casting (embreex) over the element triangles, in threaded batches.

embreex releases the GIL inside ``run``, so batches are spread over a thread pool (one thread per
core by default). Rays are passed as float32 arrays; no per-ray Python code.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

BATCH = 1 << 18


def default_threads() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


class RayCaster:
    """Closest-hit and occlusion queries against a fixed triangle soup (T, 3, 3)."""

    def __init__(self, triangles: np.ndarray, threads: int | None = None, progress=None):
        """``progress(fraction)``: called between the build's two steps (the triangles copied into
        Embree, then its BVH built), each a few seconds at a million triangles."""
        self.triangles = np.ascontiguousarray(triangles, dtype=np.float32)
        self.threads = threads or default_threads()
        self.rays_cast = 0
        self._build(progress)

    def _build(self, progress=None):
        # Embree's robust mode (embreex's default) is ~15% slower per ray; without it, measured on the
        # living room's 201k pieces, 1 ray in 9,000 meets a different piece at a shared edge (the same
        # element mostly) and 1 in 1.6 M slips through an edge: far below the rays' own sampling noise.
        self.scene = rtcore_scene.EmbreeScene(robust=False)
        self._mesh = TriangleMesh(self.scene, self.triangles)
        self._count_lock = threading.Lock()
        if progress:
            progress(0.7)  # measured: the copy takes ~3/4 of the set-up, the BVH build the rest
        # Warm-up: embreex builds the BVH lazily on the first query.
        self.scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))

    # A model sent to a worker process (optimize/multistart.py) takes its triangles; the worker builds
    # the same Embree scene again.
    def __getstate__(self):
        return {"triangles": self.triangles, "threads": self.threads, "rays_cast": self.rays_cast}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._build()

    def _batched(self, fn, n: int, threads: int | None = None):
        starts = list(range(0, n, BATCH))
        if (threads or self.threads) == 1 or len(starts) == 1:
            return [fn(s, min(s + BATCH, n)) for s in starts]
        with ThreadPoolExecutor(threads or self.threads) as pool:
            return list(pool.map(lambda s: fn(s, min(s + BATCH, n)), starts))

    def intersect(self, origins: np.ndarray, directions: np.ndarray, threads: int | None = None,
                  distances: bool = True):
        """Closest hit of each ray: (triangle index or -1, distance). ``threads=1`` when the caller
        parallelizes itself. ``distances=False``: the triangles only (distance None; Embree's
        index-only query, measured ~15% faster)."""
        o = np.ascontiguousarray(origins, dtype=np.float32).reshape(-1, 3)
        d = np.ascontiguousarray(directions, dtype=np.float32).reshape(-1, 3)
        n = len(o)
        with self._count_lock:
            self.rays_cast += n
        prim = np.empty(n, dtype=np.int64)
        dist = np.empty(n, dtype=np.float32) if distances else None

        def run(a, b):
            if not distances:  # one geometry: a miss's primID is Embree's invalid id, -1 as int32
                prim[a:b] = self.scene.run(o[a:b], d[a:b])
                return
            r = self.scene.run(o[a:b], d[a:b], output=1)
            prim[a:b] = np.where(r["geomID"] >= 0, r["primID"], -1)
            dist[a:b] = r["tfar"]

        self._batched(run, n, threads)
        return prim, dist

    def occluded(self, origins: np.ndarray, directions: np.ndarray, distances: np.ndarray,
                 threads: int | None = None) -> np.ndarray:
        """True where something lies between each origin and origin + direction·distance. ``threads=1``
        when the caller parallelizes itself."""
        o = np.ascontiguousarray(origins, dtype=np.float32).reshape(-1, 3)
        d = np.ascontiguousarray(directions, dtype=np.float32).reshape(-1, 3)
        t = np.ascontiguousarray(distances, dtype=np.float32).reshape(-1)
        n = len(o)
        with self._count_lock:
            self.rays_cast += n
        out = np.empty(n, dtype=bool)

        def run(a, b):
            # 'OCCLUDED' returns the geometry id of a blocker (>= 0) or -1 (embreex convention).
            r = self.scene.run(o[a:b], d[a:b], dists=t[a:b], query="OCCLUDED")
            out[a:b] = np.asarray(r) >= 0

        self._batched(run, n, threads)
        return out
