"""The radiosity model of a scene: elements, form factors, direct light and solves, with results per
element, per object and per mesh corner.

``RadiosityModel(scene, settings)`` does everything that depends on geometry only (meshing, ray
casting); ``model.solve(...)`` then evaluates any lighting state (source strengths, reflectances, spot
directions) in a sparse solve. The optimization layer builds on exactly these two steps.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.linalg.blas import daxpy

from .errors import LimitError
from .form_factors import form_factors, piece_side_frames, ray_offset, with_rows_replaced
from .lights import Source, build_sources
from .meshing import Elements, adjacency, build_elements, corner_interpolation, estimate_light_mesh
from .photometry import illuminance_lx, luminance_cd_m2
from .raycast import RayCaster, default_threads
from .scene import Scene
from .solver import SolutionSpan, SolveInfo, Transport

RAYS_SHARE = 0.95  # of the form-factor stage's progress: the rays' rounds (then assembly and the Transport)
RECAST_SEED = 7  # added to the settings' seed for the rays of recast sides (with_sides_recast)


@dataclass
class Settings:
    """The engine's settings; their ranges, checked for the spec and the panel alike, are
    ``problem.SETTING_RANGES``."""

    max_element_size: float = 0.25  # metres
    rays_per_side: int = 128  # form-factor rays per element side
    direct_samples: int = 4  # shadow-ray sample points per element for point and spot lights
    area_samples: int = 32  # (element point, emitter point) pairs per element for area sources
    seed: int = 0
    max_elements: int = 250_000
    tolerance: float = 1e-6  # relative residual of the radiosity solve
    max_iterations: int = 1000
    threads: int | None = None
    final_quality: bool = False  # colours at corners and bakes: smoothed indirect light, 4× area shadow rays
    refine_error: float = 0.0  # light-mesh refinement (refine.py): interpolation error bound per object; 0: off


# Peak memory of building and solving a model: peak RSS of a fresh process, fitted over
# scripts/bench_engine.py's offices (2k, 20k, 100k elements), scripts/bench_scale.py's (10k, 200k, 1M
# triangles) and scripts/bench_living_room.py's room (15.7k and 67k elements), with 1, 2, 4 and 8 threads:
# within 13% on each of the 21 runs (README).
MEMORY_BASE_GB = 0.11  # interpreter, numpy/scipy/embree, one thread's form-factor block
BYTES_PER_PIECE = 830  # the scene's triangles, piece arrays, Embree's copy and BVH, sampling's float32 corners
BYTES_PER_NONZERO = 28  # F (float32 while built, float64 blocks), Fᵀ, and the assembly's index arrays
NONZEROS_PER_ELEMENT_RAY = 0.93  # form-factor non-zeros per element per ray of a side (measured 0.74–0.97)
BYTES_PER_SOURCE_ELEMENT = 135  # each source's irradiance per unit strength on both sides, its samples
# each thread beyond the first: its form-factor block, its point light's shadow rays (per element) and
# what its allocator keeps (measured 7-50 MB per thread on 2k-85k elements)
BYTES_PER_THREAD = 6_000_000
BYTES_PER_THREAD_ELEMENT = 450


def estimated_memory_gb(elements: int, settings: Settings, sources: int = 1, pieces: int = 0) -> float:
    """Peak memory of building and solving a model, in GB (10^9 bytes): a fixed base, the pieces (true
    triangles), the form-factor matrix (about NONZEROS_PER_ELEMENT_RAY · rays_per_side non-zeros per
    element, whatever share of the sides light reaches; a side's row has at most 2N), per-source arrays
    and each thread's working arrays (settings.threads, by default one per core). Fitted on
    scripts/bench_engine.py's, scripts/bench_scale.py's and scripts/bench_living_room.py's scenes (README)."""
    elements = int(elements)
    nnz = elements * min(int(settings.rays_per_side) * NONZEROS_PER_ELEMENT_RAY, 4 * elements)
    threads = int(settings.threads or default_threads())
    total = (int(pieces) * BYTES_PER_PIECE + nnz * BYTES_PER_NONZERO
             + int(sources) * elements * BYTES_PER_SOURCE_ELEMENT
             + (threads - 1) * (BYTES_PER_THREAD + elements * BYTES_PER_THREAD_ELEMENT))
    return MEMORY_BASE_GB + total / 1e9


def available_memory_gb() -> float | None:
    """Memory the OS can give this process now (GB): Linux's MemAvailable (free memory plus what the page
    cache can release), Windows' available physical memory, elsewhere the physical memory (an upper
    bound); None when the OS does not say."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024 / 1e9
    except (OSError, ValueError, IndexError):
        pass
    if sys.platform == "win32":
        import ctypes

        class MemoryStatus(ctypes.Structure):
            _fields_ = [("length", ctypes.c_ulong), ("load", ctypes.c_ulong), ("total", ctypes.c_ulonglong),
                        ("available", ctypes.c_ulonglong), ("page_total", ctypes.c_ulonglong),
                        ("page_available", ctypes.c_ulonglong), ("virtual_total", ctypes.c_ulonglong),
                        ("virtual_available", ctypes.c_ulonglong), ("extended", ctypes.c_ulonglong)]

        status = MemoryStatus(length=ctypes.sizeof(MemoryStatus))
        if ctypes.windll.kernel32.GlobalMemoryStatusEx(ctypes.byref(status)):
            return status.available / 1e9
        return None
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 1e9
    except (AttributeError, ValueError, OSError):
        return None


def check_memory(elements: int, settings: Settings, sources: int = 1, pieces: int = 0) -> float:
    """Refuse (LimitError, one line naming the settings) a model whose estimated peak exceeds the memory
    available now: the single place that checks it (the CLI and the add-on get it through RadiosityModel).
    Arguments in the order of estimated_memory_gb. Returns the estimate in GB."""
    need, available = estimated_memory_gb(elements, settings, sources, pieces), available_memory_gb()
    if available is not None and need > available:
        raise LimitError(
            f"the scene would need about {need:.1f} GB of memory ({elements:,} elements at max_element_size "
            f"{settings.max_element_size:g} m, {settings.rays_per_side} rays per side), more than the memory "
            f"available ({available:.1f} GB); raise max_element_size, lower rays_per_side or close other programs"
        )
    return need


@dataclass
class Solution:
    """A solved lighting state over the active sides (see RadiosityModel.active)."""

    radiosity: np.ndarray  # B (na, 3) W/m²
    reflected: np.ndarray  # R = B − E
    irradiance: np.ndarray  # incident irradiance H_direct + F R (na, 3) W/m²
    direct: np.ndarray  # H_direct (na, 3)
    info: SolveInfo


@dataclass
class ObjectStats:
    area_m2: float
    radiosity_avg: list
    irradiance_avg: list
    illuminance_avg_lx: float
    illuminance_min_lx: float
    illuminance_max_lx: float
    luminance_avg_cd_m2: float


def _add_seconds(totals: tuple[dict, dict], stages: tuple[dict, dict], already: tuple[dict, dict] = ({}, {})):
    """Add a model's wall and CPU seconds per stage (beyond ``already``'s) to the totals."""
    for total, stage, before in zip(totals, stages, already, strict=True):
        for name, value in stage.items():
            total[name] = total.get(name, 0.0) + value - before.get(name, 0.0)


class RadiosityModel:
    def __init__(self, scene: Scene, settings: Settings | None = None, progress=None, refine: dict | None = None,
                 pieces: dict | None = None, direct_only: bool = False):
        """``refine``: regions meshed finer (refine.py); with ``settings.refine_error`` > 0 and no
        ``refine`` given, the model refines itself (``_refine``: ``refinement_rounds`` rounds, each one's
        figures in ``refinement_history``). ``pieces``: meshing.build_elements' cache of objects' pieces,
        shared by the rounds. ``direct_only``: stop after the direct light (a refinement round's light mesh:
        no form factors, no solve until ``_transport_stage`` runs)."""
        self.scene = scene
        self.settings = settings or Settings()
        self.seconds: dict[str, float] = {}  # wall-clock seconds per stage
        self.cpu_seconds: dict[str, float] = {}  # CPU seconds of this process per stage (all threads)
        self.warnings: list[str] = []
        s = self.settings
        t0 = self._clock()
        # meshing's bar: the estimate's pass over the triangles (10%), then the build (90%); a refinement
        # round skips the estimate (the first build checked the scene, the built count is checked below)
        if pieces is None and s.refine_error > 0 and refine is None:
            pieces = {}  # the rounds reuse the unrefined objects' pieces
        self._pieces = pieces
        estimating = (lambda f: progress("meshing", 0.1 * f)) if progress else None
        estimate = (estimate_light_mesh(scene, s.max_element_size, estimating)
                    if np.isfinite(s.max_element_size) and refine is None else (0, 0))
        sources = len(scene.lights) + sum(1 for m in scene.meshes if m.is_emissive)
        self._check_size(*estimate, sources, "about ")  # before anything is built
        self.elements: Elements = build_elements(scene, s.max_element_size,
                                                 progress=(lambda f: progress("meshing", 0.1 + 0.9 * f))
                                                 if progress else None, refine=refine, cache=pieces)
        self._check_size(self.elements.count, self.elements.piece_count, sources, "")  # before ray casting
        if self.elements.dropped_faces:
            self.warnings.append(
                f"{self.elements.dropped_faces} degenerate faces (zero area or NaN) were ignored"
            )
        n = self.elements.count
        self._lap("meshing", t0)

        t0 = self._clock()
        if progress:
            progress("ray_setup", 0.0)
        self.caster = (RayCaster(self.elements.piece_tri, threads=s.threads,
                                 progress=(lambda f: progress("ray_setup", f)) if progress else None)
                       if n else None)
        eps = ray_offset(self.elements)
        if progress:
            progress("ray_setup", 1.0)
        self._lap("ray_setup", t0)

        t0 = self._clock()
        self.sources: list[Source] = (
            build_sources(scene, self.elements, self.caster, eps, s.direct_samples, s.area_samples,
                          seed=s.seed + 1, progress=(lambda f: progress("direct_light", f)) if progress else None)
            if n else []
        )
        self._lap("direct", t0)
        self.refinement_rounds = 0
        self.refinement_history: list[dict] = []
        self.refinement_regions: dict = {} if refine is None else refine  # the regions this light mesh refines
        if direct_only:
            return
        self._transport_stage(progress)
        if s.refine_error > 0 and refine is None and n:
            self._refine(progress)

    def _transport_stage(self, progress) -> None:
        """Everything after the direct light: the active sides, form factors, the Transport and each
        element's visible side."""
        s, n = self.settings, self.elements.count
        # Active sides: those light can reach, directly or through any chain of form factors, plus the
        # emitting ones. The rest (outer faces of closed rooms, insides of closed boxes) stay dark in
        # every lighting state: they are dropped from the system, and no form-factor ray is cast from
        # them (a third to a half of all sides in rooms).
        t0 = self._clock()
        emitting = np.concatenate([np.any(self.elements.emission > 0, axis=1)] * 2)
        reach = emitting.copy()
        for src in self.sources:
            reach |= src.reach
        F = self._reached_form_factors(reach, progress) if n else sp.csr_matrix((0, 0))
        self.active = np.nonzero(reach)[0]
        self._lap("form_factors", t0)
        self.rays_cast = self.caster.rays_cast if self.caster else 0
        self.recast_sides = np.zeros(0, dtype=np.int64)  # sides cast again with more rays (with_sides_recast)
        self.recast_rays = 0  # ... and the rays each of them cast
        self.side_element = self.active % n if n else self.active
        self.side_is_back = self.active >= n
        self.form_factor_rowsum = np.asarray(F.sum(axis=1)).ravel()  # per active side: escape = 1 − rowsum
        # Which side of each element is the one people see (written back, used for stats): the one with
        # more potential light; front on ties. -1 where neither side is active.
        potential = np.zeros(2 * n)
        for src in self.sources:
            potential += np.abs(src.unit).sum(axis=1) + src.reach * 1e-12
        potential += emitting
        potential[self.active] += np.asarray(F @ potential[self.active])
        self.form_factor_nnz = int(F.nnz)
        if progress:  # the matrix is assembled; its transpose and float64 row blocks follow (~1 s at 8 M non-zeros)
            progress("form_factors", 0.5 * (1 + RAYS_SHARE))
        self.transport = Transport(F, s.tolerance, s.max_iterations, threads=s.threads)
        del F
        if progress:
            progress("form_factors", 1.0)
        self._primary = np.full(n, -1, dtype=np.int64)
        pos = np.full(2 * n, -1, dtype=np.int64)
        pos[self.active] = np.arange(len(self.active))
        front, back = pos[:n], pos[n:]
        use_back = (back >= 0) & ((front < 0) | (potential[n:] > potential[:n] * (1 + 1e-9)))
        self._primary = np.where(use_back, back, front)
        self.primary_is_back = use_back
        self._interp = None
        self._adjacency = None
        self._side_owner = None  # each active side's element (or 0), and the sides no element shows (visible_sides)
        self._unowned_sides = None
        self._hidden = None  # elements without one, and each element's side or 0 (element_values)
        self._element_side = None

    def _refine(self, progress) -> None:
        """Refine this model's light mesh where its elements miss the point-evaluated direct light by more
        than settings.refine_error of their object's mean irradiance (refine.py), and rebuild it on the
        finest mesh. The objects' means come from this model's solve and stay fixed; the rounds need direct
        light only, so a round builds the finer mesh (an object whose regions did not change keeps its
        pieces and its elements' errors), its ray setup and direct light, and no form factors: the last
        round's mesh, ray setup and direct light are kept and only its form factors and Transport are
        built. The stages' seconds add up (the estimates' in ``seconds["refinement"]``).
        ``refinement_history``: per light mesh, its elements, estimated error (largest over the objects),
        the seconds of its build and of its error estimate (the last: plus its form factors)."""
        from .refine import REFINE_ROUNDS, light_mesh_errors, object_means, refinement_regions

        means = object_means(self, self.solve())
        seconds, cpu = dict(self.seconds), dict(self.cpu_seconds)
        current, regions, history, known = self, {}, [], {}
        built = sum(seconds.values())
        for rounds in range(REFINE_ROUNDS + 1):
            t0 = self._clock()
            errors = light_mesh_errors(current, means, (lambda f: progress("refinement", f)) if progress else None,
                                       known)
            grown = None if rounds == REFINE_ROUNDS else refinement_regions(
                current, errors, self.settings.refine_error, regions)
            wall, cpu_now = self._clock()
            _add_seconds((seconds, cpu), ({"refinement": wall - t0[0]}, {"refinement": cpu_now - t0[1]}))
            history.append({"elements": current.elements.count, "error": float(errors[2].max(initial=0)),
                            "build_seconds": built, "estimate_seconds": wall - t0[0]})
            if grown is None:
                break
            try:
                finer = RadiosityModel(self.scene, self.settings, progress, refine=grown, pieces=self._pieces,
                                       direct_only=True)
            except LimitError as exc:  # the finer mesh would not fit: keep this one
                self.warnings.append(f"light-mesh refinement stopped after {rounds} rounds: {exc}")
                break
            _add_seconds((seconds, cpu), (finer.seconds, finer.cpu_seconds))
            current, regions, built = finer, grown, sum(finer.seconds.values())
        if current is not self:
            before = dict(current.seconds), dict(current.cpu_seconds)
            current._transport_stage(progress)
            _add_seconds((seconds, cpu), (current.seconds, current.cpu_seconds), before)
            history[-1]["build_seconds"] += current.seconds["form_factors"]
            warnings = self.warnings
            self.__dict__.update(current.__dict__)
            self.warnings = warnings + [w for w in current.warnings if w not in warnings]
        self.seconds, self.cpu_seconds = seconds, cpu
        self.refinement_history, self.refinement_rounds = history, len(history) - 1
        self._pieces = None

    @staticmethod
    def _clock() -> tuple[float, float]:
        return time.perf_counter(), time.process_time()

    def _lap(self, stage: str, t0: tuple[float, float]) -> None:
        wall, cpu = self._clock()
        self.seconds[stage] = wall - t0[0]
        self.cpu_seconds[stage] = cpu - t0[1]

    def _reached_form_factors(self, reach: np.ndarray, progress) -> sp.csr_matrix:
        """The form factors among the sides light reaches (``reach`` (2N,) bool, grown in place): rays are
        cast from the sides the sources reach; every side those rays hit is reached too and casts its
        own, round after round, until no new side is hit (visibility is mutual, so this is the set that
        a chain of form factors joins to a source). Returns F over the active sides, in their order."""
        s, n = self.settings, self.elements.count
        blocks, rows = [], []
        todo = np.nonzero(reach)[0]
        start, share = 0.0, 0.95  # of the progress bar: the first round, then each later one of the rest
        frames = piece_side_frames(self.elements) if len(todo) else None  # the rounds share them
        if progress is not None:
            progress("form_factors", 0.0)
        while len(todo):
            report = ((lambda f, a=start, w=share: progress("form_factors", RAYS_SHARE * (a + w * f)))
                      if progress else None)
            block = form_factors(self.elements, self.caster, s.rays_per_side, seed=s.seed, progress=report,
                                 sides=todo, frames=frames)
            blocks.append(block)
            rows.append(todo)
            hit = np.zeros(2 * n, dtype=bool)
            hit[block.indices] = True
            todo = np.nonzero(hit & ~reach)[0]
            reach |= hit
            start, share = start + share, (1 - start - share) * 0.9
        if progress is not None:
            progress("form_factors", RAYS_SHARE)
        if not blocks:  # no light at all: nothing is active
            return sp.csr_matrix((0, 0), dtype=np.float32)
        active = np.nonzero(reach)[0]
        pos = np.full(2 * n, -1, dtype=np.int64)
        pos[active] = np.arange(len(active))
        # every column hit is active: renumber them in place (monotone, so each row stays sorted; a
        # renumbered copy was 100 MB of fresh memory at 8 M non-zeros)
        for block in blocks:
            np.take(pos.astype(block.indices.dtype, copy=False), block.indices, out=block.indices, mode="clip")
        F = sp.vstack(blocks, format="csr")[np.argsort(np.concatenate(rows))] if len(blocks) > 1 else blocks[0]
        del blocks
        return sp.csr_matrix((F.data, F.indices, F.indptr), shape=(len(active), len(active)))

    def with_sides_recast(self, sides: np.ndarray, rays: int) -> RadiosityModel:
        """A copy of this model whose form factors from ``sides`` (indices into the active sides) are cast
        again with ``rays`` rays each, and whose form factors *to* them from every other side follow by
        reciprocity (form_factors.with_rows_replaced). Everything else (mesh, rays' scene, direct light,
        active sides and which side each element shows) is shared, so its solutions compare entry by entry
        with this model's. A recast ray that hits a side this model left dark (no light reached it)
        counts for nothing. ``recast_sides`` and ``recast_rays`` record the sides and their rays."""
        sides = np.unique(np.asarray(sides, dtype=np.int64))
        out = object.__new__(RadiosityModel)
        out.__dict__.update(self.__dict__)
        out.seconds, out.cpu_seconds, out.warnings = dict(self.seconds), dict(self.cpu_seconds), list(self.warnings)
        t0 = self._clock()
        n, s = self.elements.count, self.settings
        R = form_factors(self.elements, self.caster, rays, seed=s.seed + RECAST_SEED, sides=self.active[sides])
        pos = np.full(2 * n, -1, dtype=np.int64)
        pos[self.active] = np.arange(self.n_active)
        R = R.tocoo()
        hit = pos[R.col] >= 0
        R = sp.csr_matrix((R.data[hit], (R.row[hit], pos[R.col[hit]])), shape=(len(sides), self.n_active))
        F = with_rows_replaced(self.transport.F.matrix(), sides, R, self.elements.area[self.side_element])
        out.transport = Transport(F, s.tolerance, s.max_iterations, threads=self.transport.F.threads)
        out.form_factor_rowsum = np.asarray(F.sum(axis=1)).ravel()
        out.form_factor_nnz = int(F.nnz)
        out.rays_cast = self.rays_cast + len(sides) * int(rays)
        out.recast_sides, out.recast_rays = sides, int(rays)
        out._lap("recast", t0)
        return out

    def _check_size(self, elements: int, pieces: int, sources: int, about: str) -> None:
        """Refuse a light mesh beyond settings.max_elements or beyond the memory available (one line each)."""
        s = self.settings
        if elements > s.max_elements:
            raise LimitError(
                f"the scene would need {about}{elements:,} elements "
                f"(~{estimated_memory_gb(elements, s, sources, pieces):.1f} GB) at max_element_size "
                f"{s.max_element_size:g} m, more than settings.max_elements ({s.max_elements:,}); raise "
                "max_elements or max_element_size"
            )
        check_memory(elements, s, sources, pieces)

    # ---- per-side arrays ----
    @property
    def n_active(self) -> int:
        return len(self.active)

    @property
    def primary(self) -> np.ndarray:
        """(N,) index into the active sides of each element's visible side, -1 if none."""
        return self._primary

    def side_values(self, per_element: np.ndarray) -> np.ndarray:
        """Broadcast a per-element (N, ...) array to the active sides."""
        return np.take(per_element, self.side_element, axis=0)  # as fancy indexing, ~5× faster

    def emission(self, strengths: np.ndarray | None = None) -> np.ndarray:
        """Emitted exitance E (na, 3) of the active sides: π·radiance·strength, both sides of emitters."""
        e = np.zeros((self.n_active, 3))
        for k, src in enumerate(self.sources):
            if src.kind != "emissive":
                continue
            s = src.strength if strengths is None else strengths[k]
            mask = np.isin(self.side_element, src.emitter_elements)
            e[mask] += np.pi * self.elements.emission[self.side_element[mask]] * s
        return e

    def direct(self, strengths: np.ndarray | None = None, units: list[np.ndarray] | None = None) -> np.ndarray:
        """Direct irradiance H (na, 3) for the given source strengths (and per-unit irradiances)."""
        total = np.zeros(2 * self.elements.count * 3)  # over all sides: in-place sums, one gather at the end
        for k, src in enumerate(self.sources):
            s = src.strength if strengths is None else strengths[k]
            if s != 0:
                u = src.unit if units is None else units[k]
                total = daxpy(np.ascontiguousarray(u, dtype=np.float64).reshape(-1), total, a=float(s))
        return total.reshape(-1, 3)[self.active]

    def strengths(self) -> np.ndarray:
        return np.array([src.strength for src in self.sources], dtype=np.float64)

    def solve(
        self,
        strengths: np.ndarray | None = None,
        reflectance: np.ndarray | None = None,
        units: list[np.ndarray] | None = None,
        x0: np.ndarray | SolutionSpan | None = None,
        tolerance: float | None = None,
    ) -> Solution:
        """Radiosity for a lighting state. ``reflectance`` is per element (N, 3); defaults are the
        scene's own values. ``x0``: a starting guess for the reflected radiosity, or a SolutionSpan to
        start from its best combination (and to which this solution is added). ``tolerance``: the
        solve's relative residual (default Settings.tolerance)."""
        t0 = self._clock()
        rho = self.side_values(self.elements.reflectance if reflectance is None else reflectance)
        h = self.direct(strengths, units)
        e = self.emission(strengths)
        r, info = self.transport.solve(rho, rho * h, x0=x0, tolerance=tolerance)
        irr = h + info.product
        self._lap("solve", t0)
        return Solution(radiosity=e + r, reflected=r, irradiance=irr, direct=h, info=info)

    # ---- results on elements, objects and corners ----
    def element_values(self, side_array: np.ndarray) -> np.ndarray:
        """Per element (N, 3) values of the visible side (zeros where no side is active)."""
        if self._hidden is None:
            self._hidden = np.flatnonzero(self.primary < 0)
            self._element_side = np.where(self.primary >= 0, self.primary, 0)
        side_array = np.asarray(side_array, dtype=np.float64)
        if not len(side_array):  # no active side
            return np.zeros((self.elements.count,) + side_array.shape[1:])
        out = np.take(side_array, self._element_side, axis=0)  # one gather
        out[self._hidden] = 0.0
        return out

    def visible_sides(self, per_element: np.ndarray) -> np.ndarray:
        """The active sides' (na, 3) values that are each element's value on its visible side and zero on
        the other sides: the transpose of element_values (e.g. a cotangent on the elements)."""
        if self._side_owner is None:  # each active side's element if it is that element's visible side
            visible = np.flatnonzero(self.primary >= 0)
            owner = np.full(self.n_active, -1, dtype=np.int64)
            owner[self.primary[visible]] = visible
            self._unowned_sides = np.flatnonzero(owner < 0)  # the sides that are no element's visible side
            self._side_owner = np.maximum(owner, 0)
        per_element = np.asarray(per_element, dtype=np.float64)
        if not len(per_element):
            return np.zeros((self.n_active,) + per_element.shape[1:])
        out = np.take(per_element, self._side_owner, axis=0)  # one gather, as element_values
        out[self._unowned_sides] = 0.0
        return out

    @property
    def interpolation(self) -> dict[str, sp.csr_matrix]:
        if self._interp is None:
            self._interp = corner_interpolation(self.elements, self.scene)
        return self._interp

    @property
    def neighbours(self) -> sp.csr_matrix:
        if self._adjacency is None:
            self._adjacency = adjacency(self.elements)
        return self._adjacency

    def corner_radiance(self, solution: Solution) -> dict[str, np.ndarray]:
        """Outgoing radiance B/π (W/(m²·sr) per channel) at every mesh corner, per object: what the
        ``Radiosity`` colour attribute stores (design.md §2)."""
        per_elem = self.element_values(solution.radiosity) / np.pi
        return {name: np.asarray(m @ per_elem) for name, m in self.interpolation.items()}

    def object_stats(self, solution: Solution) -> dict[str, ObjectStats]:
        el = self.elements
        b = self.element_values(solution.radiosity)
        h = self.element_values(solution.irradiance)
        lux = illuminance_lx(h)
        out = {}
        for oid, name in enumerate(el.object_names):
            mask = el.object_id == oid
            a = el.area[mask]
            total = float(a.sum())
            if total <= 0:
                out[name] = ObjectStats(0.0, [0.0] * 3, [0.0] * 3, 0.0, 0.0, 0.0, 0.0)
                continue
            bavg = (b[mask] * a[:, None]).sum(0) / total
            havg = (h[mask] * a[:, None]).sum(0) / total
            out[name] = ObjectStats(
                area_m2=total,
                radiosity_avg=bavg.tolist(),
                irradiance_avg=havg.tolist(),
                illuminance_avg_lx=float(illuminance_lx(havg)),
                illuminance_min_lx=float(lux[mask].min()),
                illuminance_max_lx=float(lux[mask].max()),
                luminance_avg_cd_m2=float(luminance_cd_m2(bavg)),
            )
        return out
