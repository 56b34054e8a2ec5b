"""Form factors against the radiative-transfer catalog (Howell), reciprocity, closure, energy balance."""

import numpy as np
import pytest

from radioptimization_addon.engine import shapes
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings
from radioptimization_addon.engine.scene import Scene


def surface_factor(model: RadiosityModel, a: str, b: str) -> float:
    """F from the front of surface a to either side of surface b (area-weighted over a's elements)."""
    from radioptimization_addon.engine.form_factors import form_factors

    el = model.elements
    F = form_factors(el, model.caster, model.settings.rays_per_side, seed=3)
    n = el.count
    ia = np.nonzero(el.object_id == el.object_names.index(a))[0]
    ib = np.nonzero(el.object_id == el.object_names.index(b))[0]
    cols = np.concatenate([ib, ib + n])
    row_to_b = np.asarray(F[ia][:, cols].sum(axis=1)).ravel()
    return float(np.sum(row_to_b * el.area[ia]) / el.area[ia].sum())


def parallel_rectangles(a, b, c):
    """Howell C-11: directly opposed parallel rectangles a × b at distance c."""
    x, y = a / c, b / c
    xs, ys = 1 + x * x, 1 + y * y
    return (2 / (np.pi * x * y)) * (
        np.log(np.sqrt(xs * ys / (1 + x * x + y * y)))
        + x * np.sqrt(ys) * np.arctan(x / np.sqrt(ys))
        + y * np.sqrt(xs) * np.arctan(y / np.sqrt(xs))
        - x * np.arctan(x)
        - y * np.arctan(y)
    )


def perpendicular_rectangles(l, n, w):
    """Howell C-14: from rectangle (w × l, in the plane of the common edge length l... ) — here:
    rectangle 1 of width l (along the common edge) and depth w, rectangle 2 of height n, sharing the
    edge of length l. Returns F_1->2."""
    H, W = n / l, w / l
    a = (1 + W * W) * (1 + H * H) / (1 + W * W + H * H)
    b = W * W * (1 + W * W + H * H) / ((1 + W * W) * (W * W + H * H))
    c = H * H * (1 + H * H + W * W) / ((1 + H * H) * (H * H + W * W))
    return (1 / (np.pi * W)) * (
        W * np.arctan(1 / W) + H * np.arctan(1 / H) - np.sqrt(H * H + W * W) * np.arctan(1 / np.sqrt(H * H + W * W))
        + 0.25 * np.log(a * b**(W * W) * c**(H * H))
    )


def coaxial_disks(r1, r2, h):
    """Howell C-41: parallel coaxial disks of radii r1 (from) and r2 at distance h."""
    R1, R2 = r1 / h, r2 / h
    X = 1 + (1 + R2 * R2) / (R1 * R1)
    return 0.5 * (X - np.sqrt(X * X - 4 * (R2 / R1) ** 2))


def model_of(*meshes, rays=80000, size=10.0):
    return RadiosityModel(Scene(meshes=list(meshes)), Settings(max_element_size=size, rays_per_side=rays))


@pytest.mark.parametrize("a,b,c", [(1.0, 1.0, 1.0), (2.0, 1.0, 0.5), (1.0, 3.0, 2.0)])
def test_parallel_rectangles(a, b, c):
    lo = shapes.rectangle("A", [0, 0, 0], [a / 2, 0, 0], [0, b / 2, 0])
    hi = shapes.rectangle("B", [0, 0, c], [a / 2, 0, 0], [0, -b / 2, 0])
    got = surface_factor(model_of(lo, hi), "A", "B")
    assert got == pytest.approx(parallel_rectangles(a, b, c), rel=0.02)


@pytest.mark.parametrize("l,w,h", [(1.0, 1.0, 1.0), (2.0, 1.0, 0.5)])
def test_perpendicular_rectangles_with_common_edge(l, w, h):
    floor = shapes.quad("A", [[0, 0, 0], [l, 0, 0], [l, w, 0], [0, w, 0]])  # normal +z
    wall = shapes.quad("B", [[0, 0, 0], [0, 0, h], [l, 0, h], [l, 0, 0]])  # normal +y
    got = surface_factor(model_of(floor, wall), "A", "B")
    assert got == pytest.approx(perpendicular_rectangles(l, h, w), rel=0.02)


@pytest.mark.parametrize("r1,r2,h", [(0.5, 0.5, 1.0), (1.0, 0.5, 0.5)])
def test_coaxial_disks(r1, r2, h):
    d1 = shapes.disk("A", [0, 0, 0], [0, 0, 1], r1, segments=96)
    d2 = shapes.disk("B", [0, 0, h], [0, 0, -1], r2, segments=96)
    got = surface_factor(model_of(d1, d2, rays=200_000), "A", "B")  # one element per disk
    assert got == pytest.approx(coaxial_disks(r1, r2, h), rel=0.02)


def test_catalog_formulas_themselves():
    # Tabulated values (Howell): unit squares at unit distance 0.1998; perpendicular unit squares 0.2000.
    assert parallel_rectangles(1, 1, 1) == pytest.approx(0.1998, abs=2e-4)
    assert perpendicular_rectangles(1, 1, 1) == pytest.approx(0.2000, abs=2e-4)
    assert coaxial_disks(1, 1, 1) == pytest.approx(0.382, abs=1e-3)


def closed_room(reflectance=0.5, size=0.5, rays=256):
    walls = shapes.room_walls((2.0, 3.0, 2.5), reflectance)
    return RadiosityModel(Scene(meshes=walls), Settings(max_element_size=size, rays_per_side=rays))


def test_closed_enclosure_rows_sum_to_one_and_reciprocity_per_surface_pair():
    from radioptimization_addon.engine.form_factors import form_factors

    model = closed_room(rays=16)
    el = model.elements
    n = el.count
    F = form_factors(el, model.caster, 2048, seed=5)  # ~500 elements: 2048 rays keep the noise well under 1%
    front = np.asarray(F[:n].sum(axis=1)).ravel()
    assert np.abs(front - 1).max() < 0.01  # inward sides: every ray hits the room
    # Reciprocity A_a F_ab = A_b F_ba, per pair of walls (inner sides).
    names = el.object_names
    G = np.zeros((6, 6))
    for a in range(6):
        ia = np.nonzero(el.object_id == a)[0]
        for b in range(6):
            ib = np.nonzero(el.object_id == b)[0]
            G[a, b] = np.sum(np.asarray(F[ia][:, ib].sum(axis=1)).ravel() * el.area[ia])
    off = ~np.eye(6, dtype=bool)
    rel = np.abs(G - G.T)[off] / (0.5 * (G + G.T))[off]
    assert rel.max() < 0.01, (names, rel.max())


@pytest.mark.parametrize("rho", [0.3, 0.7])
def test_energy_balance_closed_box(rho):
    room = shapes.box("Room", [0, 0, 0], [2, 3, 2.5], reflectance=rho, inward=True)
    lamp = shapes.rectangle("Lamp", [1, 1.5, 1.6], [0.2, 0, 0], [0, -0.2, 0], reflectance=rho, emission=5.0)
    model = RadiosityModel(Scene(meshes=[room, lamp]), Settings(max_element_size=0.3, rays_per_side=128))
    sol = model.solve()
    area = model.elements.area[model.side_element]
    phi_e = float(np.sum(model.emission()[:, 1] * area))
    phi_b = float(np.sum(sol.radiosity[:, 1] * area))
    assert phi_e == pytest.approx(np.pi * 5.0 * 0.16 * 2)
    assert phi_b == pytest.approx(phi_e / (1 - rho), rel=0.02)
    assert sol.info.converged and sol.info.residual < 1e-5


# ---- the transport's products and solves (solver.py) ----


def _random_transport_matrix(n=6000, per_row=60, seed=3):
    import scipy.sparse as sp

    rng = np.random.default_rng(seed)
    rows = np.repeat(np.arange(n), per_row)
    cols = rng.integers(0, n, n * per_row)
    vals = rng.random(n * per_row)
    F = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
    F = sp.diags(0.9 / np.asarray(F.sum(axis=1)).ravel()) @ F  # rows sum to 0.9, as a leaky enclosure
    return F.tocsr()


@pytest.mark.parametrize("threads", [2, 3, 5])
def test_threaded_products_are_bit_identical_to_one_product(threads):
    from radioptimization_addon.engine.solver import PARALLEL_MIN_NNZ, RowBlocks

    F = _random_transport_matrix()
    assert F.nnz >= PARALLEL_MIN_NNZ  # large enough to be split
    blocks = RowBlocks(F, threads)
    assert len(blocks.blocks) == threads
    assert sum(b.nnz for b in blocks.blocks) == F.nnz
    rng = np.random.default_rng(0)
    x, X = rng.random(F.shape[0]), rng.random((F.shape[0], 3))
    np.testing.assert_array_equal(blocks @ x, F @ x)
    np.testing.assert_array_equal(blocks @ X, F @ X)


@pytest.mark.parametrize("columns", [1, 2, 3, 5, 6, 9])
def test_products_column_by_column_are_bit_identical_to_scipys_multi_vector_product(columns):
    """sparse_product multiplies 2–COLUMNWISE_MAX_COLUMNS columns one by one: the same sums in the same
    order as scipy's multi-vector kernel, so the same bits, for CSR and (transpose_rows') CSC; a float32
    matrix (a huge model's F) takes scipy's own product."""
    from radioptimization_addon.engine.solver import COLUMNWISE_MAX_COLUMNS, RowBlocks, sparse_product

    F = _random_transport_matrix()
    X = np.random.default_rng(columns).random((F.shape[0], columns)) - 0.3
    for A in (F, F.T, F.astype(np.float32)):
        product = sparse_product(A, X)
        assert product.shape == (F.shape[0], columns) and product.dtype == np.float64
        np.testing.assert_array_equal(product, A @ X)
    np.testing.assert_array_equal(RowBlocks(F, 2) @ X, F @ X)
    np.testing.assert_array_equal(sparse_product(F, X[:, 0]), F @ X[:, 0])
    assert COLUMNWISE_MAX_COLUMNS >= 3  # the three colour channels of a solve go column by column


def test_solves_meet_their_tolerance_and_do_not_depend_on_threads():
    from radioptimization_addon.engine.solver import Transport

    F = _random_transport_matrix()
    rng = np.random.default_rng(1)
    rho = rng.uniform(0.2, 0.9, (F.shape[0], 3))
    rhs = rng.random((F.shape[0], 3))
    rhs[:, 2] = 0.0  # a dark channel: skipped, exactly zero
    out = {}
    for threads in (1, 2):
        tr = Transport(F, tolerance=1e-8, threads=threads)
        x, info = tr.solve(rho, rhs)
        lam, info_t = tr.solve_adjoint(rho, rhs)
        out[threads] = (x, lam)
        for c in range(2):
            residual = rhs[:, c] - (x[:, c] - rho[:, c] * (F @ x[:, c]))
            assert np.linalg.norm(residual) <= 1e-8 * np.linalg.norm(rhs[:, c])
            residual_t = rhs[:, c] - (lam[:, c] - F.T @ (rho[:, c] * lam[:, c]))
            assert np.linalg.norm(residual_t) <= 1e-8 * np.linalg.norm(rhs[:, c])
        assert np.all(x[:, 2] == 0) and np.all(lam[:, 2] == 0)
        assert info.converged and info_t.converged and 0 < info.residual <= 1e-8
    np.testing.assert_array_equal(out[1][0], out[2][0])
    np.testing.assert_array_equal(out[1][1], out[2][1])


def test_channels_are_solved_side_by_side_with_one_product_per_step():
    """The three channels share each product with F (an (n, 3) product per GMRES step, not one per channel
    and step), and agree with an exact sparse LU solve of each channel's system."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    from radioptimization_addon.engine.solver import Transport

    F = _random_transport_matrix(n=1500, per_row=20)
    n = F.shape[0]
    rng = np.random.default_rng(7)
    rho = rng.uniform(0.2, 0.95, (n, 3))
    rhs = rng.random((n, 3))
    tr = Transport(F, tolerance=1e-10, threads=1)
    widths = []
    inner = tr.F

    class Counting:
        def __matmul__(self, x):
            widths.append(x.shape[1] if x.ndim == 2 else 1)
            return inner @ x

    tr.F = Counting()
    x, info = tr.solve(rho, rhs)
    assert info.converged and info.residual <= 1e-10
    assert set(widths) == {3}  # every product carries all three channels
    assert len(widths) < 0.5 * info.iterations  # info.iterations counts steps per channel
    for c in range(3):
        exact = splu((sp.identity(n) - sp.diags(rho[:, c]) @ F).tocsc()).solve(rhs[:, c])
        np.testing.assert_allclose(x[:, c], exact, rtol=1e-8, atol=1e-12 * np.abs(exact).max())


def test_chained_channels_start_from_the_previous_channel():
    """Grey surfaces under white light: channel 1 and 2 solve from channel 0's solution, which is theirs."""
    from radioptimization_addon.engine.solver import Transport

    F = _random_transport_matrix()
    rng = np.random.default_rng(2)
    rho = np.repeat(rng.uniform(0.2, 0.9, (F.shape[0], 1)), 3, axis=1)
    rhs = np.repeat(rng.random((F.shape[0], 1)), 3, axis=1) * rho
    tr = Transport(F, tolerance=1e-8, threads=1)
    plain, info = tr.solve(rho, rhs)
    chained, info_chained = tr.solve(rho, rhs, chain_channels=True)
    assert info_chained.converged and info_chained.residual <= 1e-8
    assert info_chained.iterations * 2 < info.iterations  # channels 1 and 2 start converged
    np.testing.assert_allclose(chained, plain, rtol=1e-6)


def test_solves_from_a_span_of_earlier_solutions():
    """A right-hand side in the span of the last solutions (forward or adjoint, same reflectance) is
    solved from the span's combination without a GMRES step; the products F x and Fᵀ(ρ∘λ) come with
    every solve; a solution that fell out of the span needs steps again; after a change of one object's
    reflectance it still converges to a cold solve's answer, in fewer steps."""
    from radioptimization_addon.engine.solver import SolutionSpan, Transport

    F = _random_transport_matrix()
    n = F.shape[0]
    rng = np.random.default_rng(4)
    tr = Transport(F, tolerance=1e-8, threads=1)
    rho = rng.uniform(0.2, 0.9, (n, 3))
    rhs = [rng.random((n, 3)) for _ in range(4)]
    mix = 0.3 * rhs[1] - 1.2 * rhs[2] + 2.0 * rhs[3]
    for solve, product in ((tr.solve, lambda x: F @ x), (tr.solve_adjoint, lambda x: F.T @ (rho * x))):
        span = SolutionSpan(n, size=3)
        for b in rhs:  # solved 1000× tighter than the mix below, so their combination meets its tolerance
            x, info = solve(rho, b, x0=span, tolerance=1e-11)
            assert info.iterations > 0 and info.converged
            np.testing.assert_allclose(info.product, product(x), rtol=1e-9)  # adjoint: Fᵀ w, w ≈ ρ∘λ
        cold, _ = solve(rho, mix)
        x, info = solve(rho, mix, x0=span)
        assert info.iterations == 0 and info.converged and info.residual <= 1e-8
        np.testing.assert_allclose(x, cold, rtol=1e-6, atol=1e-7 * np.abs(cold).max())
        np.testing.assert_allclose(info.product, product(x), rtol=1e-6)
        assert solve(rho, rhs[0], x0=span)[1].iterations > 0  # the oldest of four fell out of three
        rho2 = rho.copy()  # one object's reflectance changed, as an optimizer step does
        rho2[: n // 20] *= 1.1
        x, info = solve(rho2, rhs[3], x0=span)
        cold, cold_info = solve(rho2, rhs[3])
        assert info.converged and info.residual <= 1e-8
        assert info.iterations < cold_info.iterations
        np.testing.assert_allclose(x, cold, rtol=1e-6)


def test_a_span_fit_kept_between_fits_equals_a_fit_made_whole():
    """An optimizer changes the reflectance of a few objects between solves: the span makes again only
    those columns of its fit (and the rows of pairs added since), and its Gram matrix by their share. The
    result equals the fit made whole from the same pairs, through ring-buffer wraps and a change of most
    rows, and the fit's residual is the least one (orthogonal to every A y_j)."""
    from radioptimization_addon.engine.solver import SolutionSpan

    n, rng = 3000, np.random.default_rng(11)
    span = SolutionSpan(n, size=4)
    rho = rng.uniform(0.2, 0.9, n)
    for step in range(9):
        span.add(0, rng.random(n), rng.random(n))
        rho = rho.copy()
        if step == 6:  # most rows: made whole
            rho *= 1.01
        elif step % 2:  # one object's sides, or none
            rho[rng.integers(0, n - 200):][:200] = rng.uniform(0.1, 0.9)
        kept = span.recycled(0, rho)
        whole = SolutionSpan(n, size=4)
        m = min(step + 1, 4)
        whole.y[0, :m], whole.my[0, :m], whole.count[0] = span.y[0, :m], span.my[0, :m], m
        made = whole.recycled(0, rho)
        np.testing.assert_array_equal(kept.ay, made.ay)
        np.testing.assert_allclose(kept.gram_pinv, made.gram_pinv, rtol=1e-9, atol=1e-12 * np.abs(made.gram_pinv).max())
        target = rng.random(n)
        residual = target - kept.coefficients(target) @ kept.ay
        assert np.abs(kept.ay @ residual).max() <= 1e-9 * np.abs(kept.ay @ target).max()


def test_a_slow_system_converges_over_restarts_to_an_exact_solve():
    """Reflectance up to 0.99: GMRES needs more than one restart cycle, its Gram–Schmidt repeating only when
    the basis would lose orthogonality; the answer still meets a 1e-12 residual and an exact LU solve."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    from radioptimization_addon.engine.solver import RESTART, Transport

    F = _random_transport_matrix(n=2000, per_row=20, seed=5)
    F = (F / 0.9).tocsr()  # a closed enclosure: rows sum to 1
    n = F.shape[0]
    rng = np.random.default_rng(12)
    rho = rng.uniform(0.95, 0.99, (n, 3))
    rhs = rng.random((n, 3))
    tr = Transport(F, tolerance=1e-12, threads=1)
    x, info = tr.solve(rho, rhs)
    assert info.converged and info.residual <= 1e-12
    assert info.iterations > 3 * RESTART  # more than one cycle per channel
    for c in range(3):
        exact = splu((sp.identity(n) - sp.diags(rho[:, c]) @ F).tocsc()).solve(rhs[:, c])
        np.testing.assert_allclose(x[:, c], exact, rtol=1e-9)


def test_span_solves_in_row_chunks_do_not_depend_on_threads(monkeypatch):
    """lockstep_gmres's bookkeeping in row chunks and channel by channel on the products' thread pool:
    the chunks are fixed by n, so solves from a span (recycling, forward and adjoint) give the same bits
    on 1, 2 or 3 threads, and meet their tolerance."""
    from radioptimization_addon.engine import solver

    monkeypatch.setattr(solver, "GMRES_CHUNK_ROWS", 1000)  # 6000 rows: 4 chunks
    assert len(solver._chunks(6000)) == solver.GMRES_CHUNKS == 4
    F = _random_transport_matrix()
    n = F.shape[0]
    rng = np.random.default_rng(11)
    rho = rng.uniform(0.2, 0.9, (n, 3))
    rhs = [rng.random((n, 3)) for _ in range(3)]
    out = {}
    for threads in (1, 2, 3):
        tr = solver.Transport(F, tolerance=1e-9, threads=threads)
        assert (tr.F.pool is None) == (threads == 1)
        forward, adjoint = solver.SolutionSpan(n, size=4), solver.SolutionSpan(n, size=4)
        results = []
        for i, b in enumerate(rhs):
            r = rho * (1 - 0.1 * i)  # reflectance changes between solves: the spans' fit is made again
            x, info = tr.solve(r, b, x0=forward)
            lam, info_t = tr.solve_adjoint(r, b, x0=adjoint)
            assert info.converged and info_t.converged
            for c in range(3):
                assert np.linalg.norm(b[:, c] - (x[:, c] - r[:, c] * (F @ x[:, c]))) <= 2e-9 * np.linalg.norm(b[:, c])
            # the returned residual is GMRES's last check, ‖b − (x − r ∘ F x)‖ / ‖b‖ with its product F x
            assert info.residual == pytest.approx(float(np.max(
                np.linalg.norm(b - (x - r * info.product), axis=0) / np.linalg.norm(b, axis=0))), rel=1e-6)
            results += [x, lam, info.product]
        out[threads] = results
    for threads in (2, 3):
        for a, b in zip(out[1], out[threads], strict=True):
            np.testing.assert_array_equal(a, b)


def test_spread_gives_the_same_bits_on_any_thread_count():
    """Fᵀ g read from a few rows (an optimizer's goals) sums in row order whatever the row blocks that
    the thread count makes, so gradients, and the designs that follow them, are the same on any machine
    (partial sums per block, added after, differed in the last bits between 1 and 2 threads)."""
    from radioptimization_addon.engine.solver import Transport

    F = _random_transport_matrix()
    n = F.shape[0]
    rng = np.random.default_rng(5)
    rows = np.sort(rng.choice(n, 400, replace=False))
    g = np.zeros((n, 3))
    g[rows] = rng.random((len(rows), 3))
    spreads = {}
    for threads in (1, 2, 3, 4):
        tr = Transport(F, threads=threads)
        assert len(tr.F.blocks) == threads
        spreads[threads] = tr.spread(g)
    for threads in (2, 3, 4):
        np.testing.assert_array_equal(spreads[threads], spreads[1])
    # the thread count changed on a built transport (an optimizer's processes run one each): the same bits
    rho, b = rng.uniform(0.2, 0.9, (n, 3)), rng.random((n, 3))
    x3, _ = tr.solve(rho, b)
    assert tr.set_threads(1) == 4 and tr.F.pool is None and tr.FT.pool is None
    x1, _ = tr.solve(rho, b)
    np.testing.assert_array_equal(x1, x3)
    np.testing.assert_array_equal(tr.spread(g), spreads[1])
    assert tr.set_threads(8) == 1 and tr.F.threads == 4  # at most a thread per block


@pytest.mark.parametrize("threads", [1, 3])
def test_spread_keeps_the_rows_sub_blocks_and_stays_exact(threads):
    """transpose_rows keeps the sub-blocks of the rows it read: asked again for the same rows, for other
    rows and for the first ones again (new values each time), it is still Fᵀ g."""
    from radioptimization_addon.engine.solver import Transport

    F = _random_transport_matrix()
    n = F.shape[0]
    rng = np.random.default_rng(9)
    tr = Transport(F, threads=threads)
    first, second = np.sort(rng.choice(n, 30, replace=False)), np.sort(rng.choice(n, 50, replace=False))
    for rows in (first, first, second, first, second):
        g = np.zeros((n, 3))
        g[rows] = rng.random((len(rows), 3))
        np.testing.assert_allclose(tr.spread(g), F.T @ g, rtol=1e-12, atol=1e-14)
    assert len(tr.F._rows_cache) == 2  # one entry per set of rows


@pytest.mark.parametrize("threads", [1, 3])
def test_spread_reads_only_the_rows_a_cotangent_touches(threads):
    from radioptimization_addon.engine.solver import Transport

    F = _random_transport_matrix()
    n = F.shape[0]
    rng = np.random.default_rng(5)
    tr = Transport(F, threads=threads)
    sparse = np.zeros((n, 3))
    rows = rng.choice(n, 40, replace=False)
    sparse[rows] = rng.random((40, 3))
    dense = rng.random((n, 3))
    for g in (sparse, dense, np.zeros((n, 3))):
        np.testing.assert_allclose(tr.spread(g), F.T @ g, rtol=1e-12, atol=1e-14)


def test_piece_side_frames_are_orthonormal_frames_of_both_sides():
    """The rays' frames (9, 2P), written row by row, are sampling.orthonormal_frames of the pieces' front
    and back normals to the bit, and right-handed orthonormal frames."""
    from radioptimization_addon.engine.form_factors import piece_side_frames
    from radioptimization_addon.engine.meshing import build_elements
    from radioptimization_addon.engine.sampling import orthonormal_frames

    meshes = shapes.room_walls((3.0, 2.0, 2.5), 0.5)  # normals ±x, ±y, ±z: both branches of the sign
    meshes.append(shapes.disk("Tilted", (1.5, 1.0, 1.0), (0.3, -0.5, -0.8), 0.4, segments=24))  # n_z < 0, tilted
    meshes.append(shapes.disk("Up", (1.0, 0.6, 0.5), (-0.2, 0.7, 0.6), 0.3, segments=12))
    el = build_elements(Scene(meshes=meshes), 0.3)
    normal = np.concatenate([el.piece_normal32, -el.piece_normal32])
    t1, t2 = orthonormal_frames(normal)
    expected = np.concatenate([t1, t2, normal], axis=1).astype(np.float32).T
    got = piece_side_frames(el)
    assert got.shape == (9, 2 * len(el.piece_normal32)) and got.flags.c_contiguous
    np.testing.assert_array_equal(got, expected)
    a, b, n = got[0:3].astype(np.float64), got[3:6].astype(np.float64), got[6:9].astype(np.float64)
    np.testing.assert_allclose(np.cross(a.T, b.T), n.T, atol=1e-6)
    np.testing.assert_allclose(np.einsum("kn,kn->n", a, n), 0.0, atol=1e-6)


def test_a_sides_rays_do_not_depend_on_which_other_sides_are_cast():
    """A side's rays are its own (seeded by its block of side indices): the rows of any subset, in any
    order, are the whole matrix's rows to the bit (a light that reaches more sides leaves the rows of
    those it reached before as they were)."""
    from radioptimization_addon.engine import form_factors as ff

    model = closed_room(rays=16)
    el = model.elements
    full = ff.form_factors(el, model.caster, 64, seed=9)
    rng = np.random.default_rng(1)
    for sides in (np.sort(rng.choice(2 * el.count, 37, replace=False)), rng.permutation(2 * el.count)[:300],
                  np.arange(el.count, 2 * el.count)):
        part = ff.form_factors(el, model.caster, 64, seed=9, sides=sides)
        assert (part != full[sides]).nnz == 0
    other = ff.form_factors(el, model.caster, 64, seed=10, sides=np.arange(50))
    assert (other != full[:50]).nnz > 0
