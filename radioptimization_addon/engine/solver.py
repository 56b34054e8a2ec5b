"""The radiosity system and its adjoint.

Forward, per RGB channel c:   (I − diag(ρ_c) F) R_c = ρ_c ∘ H_c,    B_c = E_c + R_c
where H is the direct irradiance, E the emitted exitance (emissive meshes) and R the reflected
radiosity; F carries only R, because emitted light reaches other surfaces through H (emissive meshes
are sampled as area sources in lights.py), so nothing is counted twice.

Adjoint (for exact gradients, optimization issue):   (I − F^T diag(ρ_c)) λ_c = g_c
so that for any scalar f(R), df = λ · d(ρ∘H) + λ · (dρ ∘ F R).

Both are solved by GMRES (scipy.sparse.linalg) to a relative residual tolerance; the operator's
spectral radius is at most max ρ < 1, so it converges in tens of iterations. Warm starts (x0) make
re-solves during an optimization cheap.

The products with F and Fᵀ (nearly all of a solve's time) run on row blocks of equal non-zeros in a
thread pool: scipy's sparse kernels release the GIL, and each row's sum is the same as in one product,
so results are bit-identical for any thread count (measured on 2 cores: 1.8× faster products).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator, gmres

from .raycast import default_threads

FLOAT64_COPY_MAX_NNZ = 40_000_000  # below this, keep a float64 copy of F for faster, exact matvecs
RESTART = 40  # GMRES restart length (solves converge in ~10 steps per channel; restarts are rare)
PARALLEL_MIN_NNZ = 200_000  # smaller products run in the calling thread (pool overhead ~ 50 µs)


class RowBlocks:
    """A CSR matrix as row blocks of about equal non-zeros (the blocks replace the matrix: no extra
    memory), multiplied in a thread pool."""

    def __init__(self, A: sp.csr_matrix, threads: int | None = None):
        self.shape, self.nnz = A.shape, A.nnz
        threads = threads or default_threads()
        if threads == 1 or A.nnz < PARALLEL_MIN_NNZ:
            self.blocks, self.pool = [A], None
            return
        cuts = np.searchsorted(A.indptr, np.linspace(0, A.nnz, threads + 1)[1:-1])
        edges = [0, *sorted(set(int(c) for c in cuts)), A.shape[0]]
        self.blocks = [A[a:b] for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]
        self.pool = ThreadPoolExecutor(len(self.blocks), thread_name_prefix="radiopt-matvec")

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        if self.pool is None:
            return np.asarray(self.blocks[0] @ x)
        return np.concatenate(list(self.pool.map(lambda block: block @ x, self.blocks)))

    def __del__(self):
        if getattr(self, "pool", None) is not None:
            self.pool.shutdown(wait=False)


@dataclass
class SolveInfo:
    iterations: int  # total GMRES inner iterations over the three channels
    residual: float  # worst relative residual ||b − A x|| / ||b||
    converged: bool


class Transport:
    """F over the active element sides, with forward and adjoint solves."""

    def __init__(
        self, F: sp.csr_matrix, tolerance: float = 1e-6, max_iterations: int = 1000, threads: int | None = None
    ):
        F = F.tocsr()
        FT = F.T.tocsr()
        if F.nnz <= FLOAT64_COPY_MAX_NNZ:
            F, FT = F.astype(np.float64), FT.astype(np.float64)
        self.F = RowBlocks(F, threads)
        self.FT = RowBlocks(FT, threads)
        self.n = F.shape[0]
        self.tolerance = tolerance
        self.max_iterations = max_iterations

    def gather(self, x: np.ndarray) -> np.ndarray:
        """F @ x for (n, 3) x: irradiance gathered from radiosities x."""
        return self.F @ x

    def _solve(
        self, matvec_factory, rhs: np.ndarray, x0: np.ndarray | None, tolerance: float | None = None,
        chain_channels: bool = False,
    ) -> tuple[np.ndarray, SolveInfo]:
        tol = self.tolerance if tolerance is None else float(tolerance)
        out = np.zeros_like(rhs)
        total_iters = 0
        worst = 0.0
        ok = True
        for c in range(rhs.shape[1]):
            b = rhs[:, c]
            if not np.any(b):
                continue
            op = LinearOperator((self.n, self.n), matvec=matvec_factory(c), dtype=np.float64)
            # GMRES's residual estimate after each inner step, relative to ||b||. On success (info 0) scipy
            # has checked the true residual ||b − A x|| <= rtol ||b|| itself, so no extra product is needed.
            history = [1.0]
            guess = None if x0 is None else x0[:, c]
            if guess is None and chain_channels and c > 0 and np.any(out[:, c - 1]):
                prev = rhs[:, c - 1]
                guess = out[:, c - 1] * np.divide(b, prev, out=np.zeros(len(prev)), where=prev != 0)
            x, info = gmres(
                op, b, x0=guess, rtol=tol, atol=0.0, restart=RESTART,
                maxiter=max(1, self.max_iterations // RESTART), callback=history.append, callback_type="pr_norm",
            )
            out[:, c] = x
            total_iters += len(history) - 1
            if info != 0 or len(history) == 1:  # not converged, or converged from the guess: measure it
                history.append(np.linalg.norm(b - op.matvec(x)) / np.linalg.norm(b))
            worst = max(worst, float(history[-1]))
            ok &= info == 0
        return out, SolveInfo(total_iters, worst, bool(ok and worst <= 10 * tol))

    def solve(
        self, rho: np.ndarray, rhs: np.ndarray, x0: np.ndarray | None = None, tolerance: float | None = None,
        chain_channels: bool = False,
    ):
        """Solve (I − diag(ρ_c) F) x_c = rhs_c for each channel c. ``rho``, ``rhs``: (n, 3).
        ``tolerance``: relative residual, default the transport's own. ``chain_channels`` (without x0):
        each channel starts from the previous one's solution scaled by the ratio of their right-hand sides,
        exact for grey surfaces under white light (~20% fewer GMRES steps than cold starts, measured on
        scripts/bench_optimize.py's lamps)."""

        def factory(c):
            r = rho[:, c]
            return lambda x: x - r * (self.F @ x)

        return self._solve(factory, rhs, x0, tolerance, chain_channels)

    def solve_adjoint(
        self, rho: np.ndarray, rhs: np.ndarray, x0: np.ndarray | None = None, tolerance: float | None = None
    ):
        """Solve the transposed system (I − F^T diag(ρ_c)) λ_c = rhs_c for each channel c."""

        def factory(c):
            r = rho[:, c]
            return lambda x: x - self.FT @ (r * x)

        return self._solve(factory, rhs, x0, tolerance)
