"""The radiosity system and its adjoint.

Forward, per RGB channel c:   (I − diag(ρ_c) F) R_c = ρ_c ∘ H_c,    B_c = E_c + R_c
where H is the direct irradiance, E the emitted exitance (emissive meshes) and R the reflected
radiosity; F carries only R, because emitted light reaches other surfaces through H (emissive meshes
are sampled as area sources in lights.py), so nothing is counted twice.

Adjoint (for exact gradients, optimization issue):   (I − F^T diag(ρ_c)) λ_c = g_c
so that for any scalar f(R), df = λ · d(ρ∘H) + λ · (dρ ∘ F R).

Both are solved by restarted GMRES (``lockstep_gmres``) to a relative residual tolerance, the three
channels side by side: each step is one product of F with an (n, 3) block, which costs about twice a
one-column product (scipy's kernel) instead of three times. The operator's spectral radius is at most
max ρ < 1, so it converges in tens of steps (the residual falls ~3× per step in rooms); warm starts
(x0) make re-solves during an optimization cheap.

A ``SolutionSpan`` keeps the last few solutions of one kind with their products (forward: R and F R;
adjoint: w = ρ∘λ and Fᵀ w). The product of any combination of them is then known, so the combination
with the least residual for a new reflectance and right-hand side costs no product; a forward solve
only solves for the remainder. Each GMRES cycle gets the product of its correction from its steps' own
products (kept for the purpose), and that is also the product the span (and the irradiance H + F R)
needs: no solve makes a product of its own for them. During scripts/bench_optimize.py's optimization a
forward solve takes about 3 products per channel instead of 8 (measured). The span keeps its fit between
solves and makes again only the columns where ρ changed (an optimizer's free reflectors).

The products with F and Fᵀ (nearly all of a solve's time) run on row blocks of equal non-zeros in a
thread pool: scipy's sparse kernels release the GIL, and each row's sum is the same as in one product,
so results are bit-identical for any thread count (measured on 2 cores: 1.8× faster products). Fᵀ g
from a few rows (``Transport.spread``) takes those rows as one matrix, so its sums too run in row order
whatever the blocks. ``set_threads`` changes the pool's size on a built transport (an optimizer's
processes that fill the cores run one thread each).
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import numpy as np
import scipy.sparse as sp
from scipy.linalg import solve_triangular

from .raycast import default_threads

FLOAT64_COPY_MAX_NNZ = 40_000_000  # below this, keep a float64 copy of F for faster, exact matvecs
RESTART = 16  # GMRES restart length: solves converge in ~10 steps per channel (the basis: 3 × 17 vectors of n)
SPAN_MEMORY = 64_000_000  # bytes per SolutionSpan (12 pairs up to ~110k active sides, fewer above)
# SolutionSpan: a fit whose reflectance changed on at most this share of the rows updates the previous
# fit's state there (else it is made whole), and is made whole after SPAN_GRAM_REFRESH such updates
SPAN_PARTIAL_ROWS = 0.25
SPAN_GRAM_REFRESH = 32
SPREAD_MAX_ROWS = 0.2  # Transport.spread reads only the non-zero rows of F below this fraction of them
# RowBlocks.transpose_rows keeps the sub-blocks of this many sets of rows, each if within this share of A's
# non-zeros
ROWS_CACHE_SIZE = 4
ROWS_CACHE_SHARE = 0.02
PARALLEL_MIN_NNZ = 200_000  # smaller products run in the calling thread (pool overhead ~ 50 µs)
# lockstep_gmres: a Gram–Schmidt pass repeats when the basis's estimated loss of orthogonality would pass
# this (one pass's own error is ~ROUNDING, times ‖w‖/‖w⊥‖ for the new vector)
ORTHOGONALITY_LOSS = 1e-8
ROUNDING = 1e-14
# lockstep_gmres's bookkeeping (the step's vector updates and Gram–Schmidt) runs in row chunks of at least
# this many rows, at most GMRES_CHUNKS of them (fixed by n, never by the thread count: the same sums)
GMRES_CHUNK_ROWS = 16_384
GMRES_CHUNKS = 4


# A product with at most this many columns runs column by column (each column scipy's one-vector kernel).
# The multi-vector kernel adds the same products in the same order, so the bits are the same, but it
# costs ~1.3 ms for 2–5 columns on the conference room's F (589k non-zeros), where one column costs
# ~0.3 ms (3 columns: 1.33 against 0.98 ms; 2: 1.45 against 0.6 ms). From 6 columns on (the hops'
# lockstep solves of several sources) the multi-vector kernel is faster.
COLUMNWISE_MAX_COLUMNS = 5


def sparse_product(A, x: np.ndarray) -> np.ndarray:
    """A @ x for a scipy sparse ``A`` and a 1-D or 2-D ``x``. When x has 2–``COLUMNWISE_MAX_COLUMNS``
    columns and A's dtype, the columns are multiplied one by one (the same bits, faster)."""
    if x.ndim == 2 and 1 < x.shape[1] <= COLUMNWISE_MAX_COLUMNS and A.dtype == x.dtype:
        return np.stack([A @ column for column in np.ascontiguousarray(x.T)], axis=1)
    return np.asarray(A @ x)


def _row_block(A: sp.csr_matrix, a: int, b: int, dtype=None) -> sp.csr_matrix:
    """Rows a:b of CSR ``A`` on views of its column indices (scipy's row slicing copies and checks them:
    ~1 s for the blocks of 8 M non-zeros), the values converted to ``dtype`` (None: a view too)."""
    s, e = int(A.indptr[a]), int(A.indptr[b])
    data = A.data[s:e] if dtype is None else A.data[s:e].astype(dtype)
    return sp.csr_matrix((data, A.indices[s:e], A.indptr[a:b + 1] - s), shape=(b - a, A.shape[1]), copy=False)


class RowBlocks:
    """A CSR matrix as row blocks of about equal non-zeros (the blocks replace the matrix: no extra
    memory), multiplied in a thread pool."""

    def __init__(self, A: sp.csr_matrix, threads: int | None = None, dtype=None):
        """``dtype``: the blocks' value type, converted block by block (no whole converted copy)."""
        self.shape, self.nnz = A.shape, A.nnz
        threads = threads or default_threads()
        if threads == 1 or A.nnz < PARALLEL_MIN_NNZ:
            self.blocks, self.starts, self.pool, self.threads = [_row_block(A, 0, A.shape[0], dtype)], [0], None, 1
            return
        cuts = np.searchsorted(A.indptr, np.linspace(0, A.nnz, threads + 1)[1:-1])
        edges = [0, *sorted(set(int(c) for c in cuts)), A.shape[0]]
        ranges = [(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]
        self.blocks = [_row_block(A, a, b, dtype) for a, b in ranges]
        self.starts = [a for a, _ in ranges]  # first row of each block
        self.threads = len(self.blocks)  # the pool's threads (set_threads)
        self.pool = ThreadPoolExecutor(self.threads, thread_name_prefix="radiopt-matvec")

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        if len(self.blocks) == 1:
            return sparse_product(self.blocks[0], x)
        return np.concatenate(pool_map(self.pool, lambda block: sparse_product(block, x), self.blocks))

    def set_threads(self, threads: int) -> int:
        """Multiply the blocks in ``threads`` threads from now on (1: in the calling thread); the blocks,
        and so every product's bits, stay as they are. Returns the count before."""
        before, threads = self.threads, min(max(int(threads), 1), len(self.blocks))
        if threads != before:
            if self.pool is not None:
                self.pool.shutdown(wait=True)
            self.threads = threads
            self.pool = ThreadPoolExecutor(threads, thread_name_prefix="radiopt-matvec") if threads > 1 else None
        return before

    def transpose_rows(self, x: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Aᵀ x for an x that vanishes outside ``rows`` (sorted): only those rows of A are read, as one
        matrix, so the sums run in row order whatever the blocks (the same bits with any thread count).
        The rows' matrix is kept for the last few sets of rows (an optimizer's goals read the same rows at
        every gradient; taking them out of the blocks was most of the product)."""
        return sparse_product(self._rows_matrix(np.asarray(rows)).T, x[rows])

    def _rows_matrix(self, rows: np.ndarray) -> sp.csr_matrix:
        """Rows ``rows`` (sorted) of A, taken from the blocks that hold them."""
        cache = self.__dict__.setdefault("_rows_cache", {})
        key = rows.tobytes()
        hit = cache.get(key)
        if hit is not None:
            return hit
        parts = []
        for start, block in zip(self.starts, self.blocks, strict=True):
            local = rows[(rows >= start) & (rows < start + block.shape[0])]
            if len(local):
                parts.append(block[local - start])
        if len(parts) > 1:
            sub = sp.vstack(parts, format="csr")
        else:  # one block's rows as they are (no rows: an empty matrix)
            sub = parts[0] if parts else sp.csr_matrix((0, self.shape[1]))
        if sub.nnz <= ROWS_CACHE_SHARE * self.nnz:  # kept: small beside A
            if len(cache) >= ROWS_CACHE_SIZE:
                cache.pop(next(iter(cache)))
            cache[key] = sub
        return sub

    def matrix(self) -> sp.csr_matrix:
        """The whole matrix again, from its blocks (a copy)."""
        return self.blocks[0].copy() if len(self.blocks) == 1 else sp.vstack(self.blocks, format="csr")

    def __del__(self):
        if getattr(self, "pool", None) is not None:
            self.pool.shutdown(wait=False)

    # Sent to a worker process (optimize/multistart.py): the blocks travel, the worker starts its own pool.
    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k not in ("pool", "_rows_cache")}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.pool = (ThreadPoolExecutor(self.threads, thread_name_prefix="radiopt-matvec")
                     if self.threads > 1 else None)


class SolutionSpan:
    """Recent solutions of one kind of system, per channel, as pairs (y_j, M y_j) with M = F (forward:
    y = R) or M = Fᵀ (adjoint: y = ρ ∘ λ). Both systems read (I − diag(ρ) M) y = c (forward c = b;
    adjoint c = ρ ∘ b, and λ = b + M y), so for any ρ the residual of a combination Σ α_j y_j is known
    without a product with F, and the least-residual combination is a small least-squares problem.
    The products come free with each solve (lockstep_gmres returns M y)."""

    def __init__(self, n: int, size: int = 12):
        # 9 arrays of n float64 per pair (y, M y and the fit's buffer, for 3 channels), within SPAN_MEMORY
        self.size = max(1, min(int(size), SPAN_MEMORY // (72 * max(n, 1))))
        self.y = np.zeros((3, self.size, n))
        self.my = np.zeros((3, self.size, n))
        self.count = np.zeros(3, dtype=int)  # pairs added per channel (the newest at (count − 1) % size)
        # y_j − ρ ∘ M y_j (allocating it per fit took half the fit); zeros, not empty: a partial update reads
        # the rows not made yet too (their entries unused), and garbage there overflowed in its products
        self._ay = np.zeros((3, self.size, n))
        # The fit's state per channel, kept between fits: the ρ that _ay's rows were made with, which
        # rows are made (a pair added since is not), their Gram matrix ay ayᵀ and the fits since it was
        # last made whole. Between an optimizer's evaluations ρ changes only on the free reflectors'
        # sides: only those columns of ay, and the Gram matrix by their share, are made again.
        self._rho: list[np.ndarray | None] = [None] * 3
        self._made = np.zeros((3, self.size), dtype=bool)
        self._gram = np.zeros((3, self.size, self.size))
        self._updates = np.zeros(3, dtype=int)

    def add(self, c: int, y: np.ndarray, my: np.ndarray):
        k = self.count[c] % self.size
        self.y[c, k], self.my[c, k] = y, my
        self._made[c, k] = False
        self.count[c] += 1

    def recycled(self, c: int, rho: np.ndarray) -> Recycled | None:
        """Channel c's pairs as a Recycled space for reflectance ``rho``; None while it has no pairs."""
        m = min(int(self.count[c]), self.size)
        if m == 0:
            return None
        y, my, ay, gram = self.y[c, :m], self.my[c, :m], self._ay[c, :m], self._gram[c]
        made = self._made[c, :m]
        changed = None if self._rho[c] is None else np.flatnonzero(rho != self._rho[c])
        if (changed is None or len(changed) > SPAN_PARTIAL_ROWS * len(rho) or not made.any()
                or self._updates[c] >= SPAN_GRAM_REFRESH):
            np.multiply(my, rho, out=ay)
            np.subtract(y, ay, out=ay)
            gram[:m, :m] = ay @ ay.T
            self._updates[c] = 0
        else:
            old = np.ix_(made, made)
            if len(changed):  # the made rows: their changed columns, and the Gram matrix by the difference
                # (over all m rows, as whole-row slices are faster to index; the rows not made yet are
                # made whole below, and their entries of the difference are not used)
                before, after = ay[:, changed], y[:, changed] - rho[changed] * my[:, changed]
                gram[:m, :m][old] += (after @ after.T - before @ before.T)[old]
                ay[:, changed] = after
            new = np.flatnonzero(~made)
            if len(new):  # pairs added since: made whole, with their rows of the Gram matrix
                ay[new] = y[new] - rho * my[new]
                cross = ay[new] @ ay.T
                gram[new, :m] = cross
                gram[:m, new] = cross.T
            self._updates[c] += 1
        self._rho[c] = np.array(rho, dtype=np.float64)
        self._made[c, :m] = True
        return Recycled(ay, np.linalg.pinv(gram[:m, :m], rcond=1e-12, hermitian=True), y, my)


@dataclass
class Recycled:
    """Earlier solutions y_j of one channel's system A y = y − ρ ∘ M y with their products: rows ``y``,
    ``my`` = M y_j and ``ay`` = A y_j (m, n), and ``gram_pinv`` = (ay ayᵀ)⁺. A solve whose Krylov space
    is augmented by them (lockstep_gmres) keeps every residual orthogonal to the ay_j: the directions
    the earlier solutions found cost no further product (GCRO-style recycling)."""

    ay: np.ndarray
    gram_pinv: np.ndarray
    y: np.ndarray
    my: np.ndarray

    def coefficients(self, v: np.ndarray) -> np.ndarray:
        """α of the least-squares projection Σ α_j ay_j of v."""
        return self.gram_pinv @ (self.ay @ v)


def pool_map(pool: ThreadPoolExecutor | None, f, items: list) -> list:
    """[f(item) for item in items], in ``pool`` when there is one and more than one item (numpy releases
    the GIL on large arrays). Each f must give the same result on any thread."""
    return list(pool.map(f, items)) if pool is not None and len(items) > 1 else [f(i) for i in items]


def _chunks(n: int) -> list[tuple[int, int]]:
    """lockstep_gmres's row chunks for n rows (a function of n alone)."""
    count = max(1, min(GMRES_CHUNKS, n // GMRES_CHUNK_ROWS))
    edges = [n * i // count for i in range(count + 1)]
    return list(zip(edges[:-1], edges[1:], strict=True))


def _rows_into(buffer: np.ndarray, a: np.ndarray, columns: list[int]) -> np.ndarray:
    """``buffer`` (k, n) filled with the ``columns`` of (n, ·) ``a`` as rows."""
    if len(columns) == a.shape[1]:
        np.copyto(buffer, a.T)
    else:
        for i, c in enumerate(columns):
            np.copyto(buffer[i], a[:, c])
    return buffer


class KrylovWork:
    """The buffers of lockstep_gmres, kept between solves (per thread): allocating them per step (fresh
    pages of a few MB each) took as long as the arithmetic on them (measured on the living room at 67k
    elements). Not pickled: a worker process makes its own."""

    def __init__(self):
        self._local = threading.local()

    def get(self, name: str, shape: tuple) -> np.ndarray:
        arrays = self._local.__dict__.setdefault("arrays", {})
        a = arrays.get(name)
        if a is None or a.shape != shape:
            a = arrays[name] = np.empty(shape)
        return a

    def __getstate__(self):
        return {}

    def __setstate__(self, state):
        self.__init__()


def lockstep_gmres(M, r: np.ndarray, b: np.ndarray, x0: np.ndarray | None, atol: np.ndarray, restart: int,
                   max_steps: int, recycled: list[Recycled | None] | None = None, work: KrylovWork | None = None
                   ) -> tuple[np.ndarray, np.ndarray, int, bool, np.ndarray]:
    """Solve (I − diag(r_c) M) y_c = b_c for the columns c of (n, k) ``r`` and ``b`` at once: restarted
    GMRES, one Krylov space per column, all extended by one product M @ (n, k) per step (one pass over
    the matrix for all columns: ~2× the cost of a one-column product for three). A column stops when
    its residual is within ``atol[c]``. Each cycle's correction d gets M d from the steps' own products
    (kept, so no product of its own), and the next cycle checks the residual b − (y − r ∘ M y).
    ``recycled[c]``: earlier solutions of column c's system; each cycle that has not converged starts
    from the least-residual combination of them (their products are known: no product). Returns (y,
    M y, steps summed over the columns, converged, the residual norms ‖b_c − (y_c − r_c ∘ M y_c)‖ (k,)),
    y and M y (n, k) as views of (k, n) rows: inside, the columns are rows, so every update is
    contiguous; only the product's input and output are (n, k). Classical Gram–Schmidt as batched matrix
    products on reused buffers (``work``), repeated only when the basis's estimated loss of orthogonality
    would pass ``ORTHOGONALITY_LOSS`` (each pass multiplies it by ‖w‖ / ‖w⊥‖). With M's thread pool
    (RowBlocks), a step's vector work runs in fixed row chunks (``_chunks``) and the recycling and
    corrections column by column, so that the second core does not idle between products; the result
    is the same for any thread count."""
    n, k = b.shape
    work = work if work is not None else KrylovWork()
    recycled = recycled if recycled is not None else [None] * k
    rt, bt = np.ascontiguousarray(r.T, dtype=np.float64), np.ascontiguousarray(b.T, dtype=np.float64)
    if x0 is None:
        y, p = np.zeros((k, n)), np.zeros((k, n))
    else:
        guess = np.ascontiguousarray(x0, dtype=np.float64)
        y, p = np.ascontiguousarray(guess.T), np.ascontiguousarray(np.asarray(M @ guess).T)
    steps = np.zeros(k, dtype=np.int64)
    V = work.get("basis", (k, restart + 1, n))  # the Krylov bases, one per column (rows)
    MV = work.get("products", (k, restart, n))  # M v_j of each step: the correction's product without a new one
    x, w, res = work.get("x", (n, k)), work.get("w", (k, n)), work.get("residual", (k, n))
    # The bookkeeping of a step, row chunk by row chunk in M's thread pool (numpy releases the GIL): the
    # chunks depend on n alone and their partial sums are added in chunk order, so the result does not
    # depend on the thread count.
    pool = getattr(M, "pool", None) if n >= GMRES_CHUNK_ROWS else None
    chunks = _chunks(n)

    def each(f) -> list:
        return pool_map(pool, f, chunks)

    def total(parts: list) -> np.ndarray:
        out = parts[0]
        for part in parts[1:]:
            out = out + part
        return out

    def scale_into_basis(src: np.ndarray, j: int, scale: np.ndarray):
        """v_j = src · scale per column, and x = v_jᵀ: the next product's input."""
        def run(ab):
            a, b = ab
            np.multiply(src[:, a:b], scale[:, None], out=V[:, j, a:b])
            np.copyto(x[a:b], V[:, j, a:b].T)
        each(run)

    def projections(j: int, a: int, b: int) -> np.ndarray:
        """Rows a:b's share of h = V_{≤j} w."""
        return np.matmul(V[:, : j + 1, a:b], w[:, a:b, None])[:, :, 0]

    def step_parts(product: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
        """M v_j kept, w = A v_j = v_j − r ∘ M v_j; returns ‖w‖² and the projections h = V_{≤j} w."""
        def run(ab):
            a, b = ab
            mv, wc = MV[:, j, a:b], w[:, a:b]
            np.copyto(mv, product[a:b].T)
            np.multiply(rt[:, a:b], mv, out=wc)
            np.subtract(V[:, j, a:b], wc, out=wc)
            return np.einsum("kn,kn->k", wc, wc), projections(j, a, b)
        parts = each(run)
        return total([p[0] for p in parts]), total([p[1] for p in parts])

    def project(j: int) -> np.ndarray:
        """h = V_{≤j} w (a second Gram–Schmidt pass)."""
        return total(each(lambda ab: projections(j, *ab)))

    def orthogonalize(h: np.ndarray, j: int) -> np.ndarray:
        """w −= hᵀ V_{≤j}; returns ‖w‖²."""
        def run(ab):
            a, b = ab
            wc = w[:, a:b]
            wc -= np.matmul(h[:, None, :], V[:, : j + 1, a:b])[:, 0]
            return np.einsum("kn,kn->k", wc, wc)
        return total(each(run))

    def recycle(c: int, beta: np.ndarray):
        """Column c from the least-residual combination of its recycled solutions, and its residual."""
        space = recycled[c]
        alpha = space.coefficients(res[c])
        y[c] += alpha @ space.y
        p[c] += alpha @ space.my
        np.multiply(rt[c], p[c], out=res[c])
        res[c] += bt[c]
        res[c] -= y[c]
        beta[c] = np.sqrt(res[c] @ res[c])

    def correct(c: int, m: np.ndarray, H: np.ndarray, g: np.ndarray):
        """Column c's correction from its m[c] steps of this cycle."""
        z = solve_triangular(H[c, : m[c], : m[c]], g[c, : m[c]])
        y[c] += z @ V[c, : m[c]]
        p[c] += z @ MV[c, : m[c]]  # M of the correction, from the steps' own products

    while True:
        np.multiply(rt, p, out=res)  # res = b − (y − r ∘ p)
        res += bt
        res -= y
        beta = np.sqrt(np.einsum("kn,kn->k", res, res))
        active = (beta > atol) & (steps < max_steps)
        if not active.any():
            return y.T, p.T, int(steps.sum()), bool(np.all(beta <= atol)), beta
        pool_map(pool, partial(recycle, beta=beta), [c for c in range(k) if recycled[c] is not None and active[c]])
        active = (beta > atol) & (steps < max_steps)
        if not active.any():
            return y.T, p.T, int(steps.sum()), bool(np.all(beta <= atol)), beta
        scale_into_basis(res, 0, active / np.where(active, beta, 1.0))
        H = np.zeros((k, restart + 1, restart))
        g = np.zeros((k, restart + 1))
        g[:, 0] = np.where(active, beta, 0.0)
        cs, sn = np.zeros((k, restart)), np.zeros((k, restart))
        used = np.zeros(k, dtype=np.int64)  # this cycle's steps per column
        loss = np.zeros(k)  # the basis's estimated loss of orthogonality, per column
        for j in range(restart):
            product = np.asarray(M @ x)
            before, h = step_parts(product, j)
            before = np.sqrt(before)
            after = np.sqrt(orthogonalize(h, j))
            growth = before / np.maximum(after, 1e-300)
            estimate = (loss + ROUNDING) * growth
            if np.any(active & (estimate > ORTHOGONALITY_LOSS)):  # orthogonalize once more
                h2 = project(j)
                h += h2
                again = np.sqrt(orthogonalize(h2, j))
                estimate = np.maximum(loss, ROUNDING * after / np.maximum(again, 1e-300))
                after = again
            loss = np.maximum(loss, estimate)
            col = np.zeros((k, j + 2))
            col[:, : j + 1], col[:, j + 1] = h, after
            for i in range(j):  # the earlier Givens rotations, for all columns at once
                a, c2 = col[:, i].copy(), col[:, i + 1].copy()
                col[:, i], col[:, i + 1] = cs[:, i] * a + sn[:, i] * c2, cs[:, i] * c2 - sn[:, i] * a
            den = np.hypot(col[:, j], col[:, j + 1])
            safe = np.where(den > 0, den, 1.0)
            cs[:, j] = np.where(den > 0, col[:, j] / safe, 1.0)
            sn[:, j] = np.where(den > 0, col[:, j + 1] / safe, 0.0)
            col[:, j], col[:, j + 1] = den, 0.0
            H[:, : j + 2, j] = np.where(active[:, None], col, 0.0)
            g[:, j + 1] = np.where(active, -sn[:, j] * g[:, j], 0.0)
            g[:, j] = np.where(active, cs[:, j] * g[:, j], g[:, j])
            used += active
            steps += active
            breakdown = after <= 1e-14 * np.maximum(before, 1e-300)
            active &= (np.abs(g[:, j + 1]) > atol) & ~breakdown & (steps < max_steps)
            if not active.any():
                break
            scale_into_basis(w, j + 1, active / np.where(active, after, 1.0))
        pool_map(pool, partial(correct, m=used, H=H, g=g), [c for c in range(k) if used[c]])


@dataclass
class SolveInfo:
    iterations: int  # total GMRES inner iterations over the three channels
    residual: float  # worst relative residual ||t − A y|| / ||t|| (Transport._solve's form of the system)
    converged: bool
    product: np.ndarray | None = None  # (n, 3): F x (forward) or Fᵀ w (adjoint), GMRES's last product


class Transport:
    """F over the active element sides, with forward and adjoint solves."""

    def __init__(
        self, F: sp.csr_matrix, tolerance: float = 1e-6, max_iterations: int = 1000, threads: int | None = None
    ):
        F = F.tocsr()
        dtype = np.float64 if F.nnz <= FLOAT64_COPY_MAX_NNZ else None
        # Fᵀ first, its float32 transpose dropped as soon as its blocks are made, and each block converted
        # on its own: never a whole float64 copy beside the blocks (the build held F and Fᵀ in float32 and
        # float64 and the blocks of both at once)
        self.FT = RowBlocks(F.T.tocsr(), threads, dtype)
        self.F = RowBlocks(F, threads, dtype)
        self.n = F.shape[0]
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self._work = KrylovWork()

    def spread(self, g: np.ndarray) -> np.ndarray:
        """Fᵀ g for (n, 3) g, e.g. an illuminance cotangent pulled back to the radiosities. Goals read a
        few elements, so when g vanishes on most rows only the others are read (no full product)."""
        rows = np.flatnonzero(np.any(g != 0, axis=1))
        if len(rows) > SPREAD_MAX_ROWS * self.n:
            return self.FT @ g
        return self.F.transpose_rows(g, rows)

    def set_threads(self, threads: int) -> int:
        """The products' (and ``map``'s) thread count from now on, the same bits (RowBlocks.set_threads);
        returns the count before: an optimizer whose processes fill the cores runs each on one thread."""
        self.FT.set_threads(threads)
        return self.F.set_threads(threads)

    def map(self, f, items: list) -> list:
        """pool_map in the products' thread pool (e.g. the spots of an optimizer's evaluation, variables.py)."""
        return pool_map(self.F.pool, f, items)

    def gather(self, x: np.ndarray) -> np.ndarray:
        """F @ x for (n, 3) x: irradiance gathered from radiosities x."""
        return self.F @ x

    def _solve(
        self, adjoint: bool, rho: np.ndarray, rhs: np.ndarray, x0, tolerance: float | None = None,
        chain_channels: bool = False,
    ) -> tuple[np.ndarray, SolveInfo]:
        """Per channel: (I − diag(ρ) M) y = t, forward with M = F, t = b, x = y; adjoint with M = Fᵀ,
        t = ρ ∘ b (y = w = ρ ∘ λ), λ = b + Fᵀ w. ``x0``: None, an (n, 3) guess of x or a SolutionSpan
        (start from its best combination and solve for the rest; the solution is added to it). The
        channels are solved side by side (lockstep_gmres: one product with F for all of them)."""
        tol = self.tolerance if tolerance is None else float(tolerance)
        M = self.FT if adjoint else self.F
        span = x0 if isinstance(x0, SolutionSpan) else None
        t = rho * rhs if adjoint else rhs
        lit = np.flatnonzero(np.any(t, axis=0)).tolist()
        if len(lit) < rhs.shape[1]:  # channels with nothing to solve: y = 0 (adjoint: λ = b)
            out = np.array(rhs, dtype=np.float64) if adjoint else np.zeros_like(rhs, dtype=np.float64)
            product = np.zeros_like(out)
            if not lit:
                return out, SolveInfo(0, 0.0, True, product)
        # (n, k) views of (k, n) rows, the layout lockstep_gmres works in (no second copy there), in
        # buffers kept between solves (fresh pages of a few MB cost as much as filling them)
        k = len(lit)
        t = _rows_into(self._work.get("rhs", (k, len(t))), t, lit).T
        r = _rows_into(self._work.get("rho", (k, len(rho))), rho, lit).T
        guess, recycled = None, None
        if span is not None:  # the channels side by side (each channel's work is its own)
            recycled = self.map(lambda ic: span.recycled(ic[1], r[:, ic[0]]), list(enumerate(lit)))
        elif x0 is not None:
            guess = (rho * x0 if adjoint else x0)[:, lit]
        t_norm = np.sqrt(np.einsum("kn,kn->k", t.T, t.T))
        atol = tol * t_norm
        if chain_channels and not adjoint and span is None and x0 is None and len(lit) > 1:
            # the first channel alone, the others from its solution scaled by the ratio of right-hand sides
            y0, p0, steps0, ok0, beta0 = lockstep_gmres(M, r[:, :1], t[:, :1], None, atol[:1], RESTART,
                                                        self.max_iterations)
            prev = rhs[:, lit[0]]
            ratio = np.divide(rhs[:, lit[1:]], prev[:, None], out=np.zeros((len(prev), len(lit) - 1)),
                              where=prev[:, None] != 0)
            y1, p1, steps1, ok1, beta1 = lockstep_gmres(M, r[:, 1:], t[:, 1:], y0 * ratio, atol[1:], RESTART,
                                                        self.max_iterations)
            y, p, steps, ok = np.hstack([y0, y1]), np.hstack([p0, p1]), steps0 + steps1, ok0 and ok1
            beta = np.concatenate([beta0, beta1])
        else:
            y, p, steps, ok, beta = lockstep_gmres(M, r, t, guess, atol, RESTART, self.max_iterations, recycled,
                                                   self._work)
        residual = beta / t_norm  # GMRES's last check: ‖t − (y − r ∘ p)‖ per channel
        if k == rhs.shape[1]:  # every channel solved: GMRES's own arrays ((n, k) views of its rows)
            out, product = (rhs + p if adjoint else y), p
        else:
            out[:, lit] = rhs[:, lit] + p if adjoint else y
            product[:, lit] = p
        if span is not None:
            for i, c in enumerate(lit):
                span.add(c, y[:, i], p[:, i])
        worst = float(residual.max())
        return out, SolveInfo(int(steps), worst, bool(ok and worst <= 10 * tol), product)

    def solve(
        self, rho: np.ndarray, rhs: np.ndarray, x0: np.ndarray | SolutionSpan | None = None,
        tolerance: float | None = None, chain_channels: bool = False,
    ):
        """Solve (I − diag(ρ_c) F) x_c = rhs_c for each channel c. ``rho``, ``rhs``: (n, 3).
        ``x0``: a guess, or a SolutionSpan. ``tolerance``: relative residual, default the transport's own.
        ``chain_channels`` (without x0): each channel starts from the previous one's solution scaled by
        the ratio of their right-hand sides, exact for grey surfaces under white light (~20% fewer GMRES
        steps than cold starts, measured on scripts/bench_optimize.py's lamps). ``info.product`` is F x."""
        return self._solve(False, rho, rhs, x0, tolerance, chain_channels)

    def solve_adjoint(
        self, rho: np.ndarray, rhs: np.ndarray, x0: np.ndarray | SolutionSpan | None = None,
        tolerance: float | None = None,
    ):
        """Solve the transposed system (I − F^T diag(ρ_c)) λ_c = rhs_c for each channel c, as
        (I − diag(ρ_c) Fᵀ) w_c = ρ_c ∘ rhs_c with λ_c = rhs_c + Fᵀ w_c: the same form as the forward
        system (one code path; the span's pairs (w, Fᵀ w) do not depend on ρ), and λ needs no product
        beyond GMRES's own. ``info.residual`` is w's; ``info.product`` is Fᵀ w = Fᵀ(ρ ∘ λ)."""
        return self._solve(True, rho, rhs, x0, tolerance)
