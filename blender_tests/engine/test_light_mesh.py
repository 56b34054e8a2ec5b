"""The light mesh (meshing.py): elements sized by area, independent of how finely a mesh is cut."""

import numpy as np
import pytest

from radioptimization_addon.engine import light_units, shapes
from radioptimization_addon.engine.meshing import build_elements, estimate_elements, split_long_triangles
from radioptimization_addon.engine.photometry import luminance
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings
from radioptimization_addon.engine.scene import MeshObject, PointLight, Scene, SpotLight

ROOM = (4.0, 3.0, 2.6)
DESK = ((1.2, 1.0, 0.0), (2.8, 1.8, 0.75))


def cut_box(name, lo, hi, cuts, reflectance):
    """An axis-aligned box whose six faces are each cut into a grid of about ``cuts`` cm-sized quads
    (``cuts`` quads per metre), outward normals: the same shape as shapes.box, many more faces."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    verts, polys = [], []
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    faces = [  # origin, u edge, v edge (u × v points outward)
        ((x0, y0, z0), (0, y1 - y0, 0), (x1 - x0, 0, 0)),
        ((x0, y0, z1), (x1 - x0, 0, 0), (0, y1 - y0, 0)),
        ((x0, y0, z0), (x1 - x0, 0, 0), (0, 0, z1 - z0)),
        ((x1, y0, z0), (0, y1 - y0, 0), (0, 0, z1 - z0)),
        ((x1, y1, z0), (x0 - x1, 0, 0), (0, 0, z1 - z0)),
        ((x0, y1, z0), (0, y0 - y1, 0), (0, 0, z1 - z0)),
    ]
    for origin, u, v in faces:
        o, u, v = (np.asarray(a, float) for a in (origin, u, v))
        nu = max(1, int(round(np.linalg.norm(u) * cuts)))
        nv = max(1, int(round(np.linalg.norm(v) * cuts)))
        base = len(verts)
        for j in range(nv + 1):
            for i in range(nu + 1):
                verts.append(o + u * i / nu + v * j / nv)
        for j in range(nv):
            for i in range(nu):
                a = base + j * (nu + 1) + i
                polys.append([a, a + 1, a + nu + 2, a + nu + 1])
    return MeshObject.from_polygons(name, np.array(verts), polys, reflectance)


def office(desk: MeshObject) -> Scene:
    walls = shapes.room_walls(ROOM, 0.6)
    walls[0].reflectance[:] = (0.4, 0.35, 0.3)
    return Scene(
        meshes=[*walls, desk],
        point_lights=[PointLight("Lamp", (2.0, 1.4, 2.3), 150.0)],
        spot_lights=[SpotLight("Spot", (0.5, 0.5, 2.4), (0.6, 0.4, -1.0), flux=80.0, exponent=6.0)],
    )


def stats(desk: MeshObject):
    model = RadiosityModel(office(desk), Settings(max_element_size=0.25, rays_per_side=128))
    return model, model.object_stats(model.solve())


def test_splitting_cuts_long_edges_only_and_keeps_the_surface():
    tri = np.array([[[0, 0, 0], [2.0, 0, 0], [1.0, 0.05, 0]], [[0, 0, 1], [0.1, 0, 1], [0, 0.1, 1]]])
    pieces, bary, src = split_long_triangles(tri, 0.25)
    area = 0.5 * np.linalg.norm(np.cross(pieces[:, 1] - pieces[:, 0], pieces[:, 2] - pieces[:, 0]), axis=1)
    assert np.bincount(src, area) == pytest.approx([0.05, 0.005])
    edges = np.linalg.norm(pieces[:, [1, 2, 0]] - pieces, axis=2)
    assert edges.max() <= 0.25 + 1e-12
    # a 2 m sliver is cut across its length (k² subdivision made 64 slivers of it); small ones stay whole
    assert np.sum(src == 0) < 64 and np.sum(src == 1) == 1
    # barycentric coordinates reproduce the pieces from their source triangles
    assert np.einsum("pjb,pbd->pjd", bary, tri[src]) == pytest.approx(pieces)


def test_a_thin_strip_is_sliced_into_strips_not_slivers():
    # a 16 m × 5 cm LED strip face: 64 cells of 0.25 m along it; midpoint bisection alone made 4,246 slivers
    tri = np.array([[[0, 0, 0], [16.0, 0, 0], [16.0, 0.05, 0]], [[0, 0, 0], [16.0, 0.05, 0], [0, 0.05, 0]]])
    pieces, bary, src = split_long_triangles(tri, 0.25)
    edges = np.linalg.norm(pieces[:, [1, 2, 0]] - pieces, axis=2)
    assert edges.max() <= 0.25 + 1e-12
    assert len(pieces) < 2.5 * 2 * 64
    cross = np.cross(pieces[:, 1] - pieces[:, 0], pieces[:, 2] - pieces[:, 0])
    assert np.all(cross[:, 2] > 0)  # winding (the normal) kept
    assert 0.5 * cross[:, 2].sum() == pytest.approx(0.8)
    assert np.einsum("pjb,pbd->pjd", bary, tri[src]) == pytest.approx(pieces)


def test_small_triangles_are_clustered_by_area_not_by_count():
    coarse = build_elements(Scene(meshes=[shapes.box("Desk", *DESK, 0.5)]), 0.25)
    fine = build_elements(Scene(meshes=[cut_box("Desk", *DESK, 50, 0.5)]), 0.25)
    assert fine.source_triangles > 40 * coarse.source_triangles  # 9,000+ triangles against 12
    assert fine.count < 1.5 * coarse.count
    assert fine.area.sum() == pytest.approx(coarse.area.sum())
    # element size follows max_element_size over the area: about s²/4 per element
    assert np.median(fine.area) == pytest.approx(0.25**2 / 4, rel=0.5)
    assert estimate_elements(Scene(meshes=[cut_box("Desk", *DESK, 50, 0.5)]), 0.25) == fine.count
    # every piece belongs to an element of its own object, pieces stored element by element
    assert np.all(np.diff(fine.piece_element) >= 0)
    assert np.bincount(fine.piece_element, fine.piece_area) == pytest.approx(fine.area)


def test_a_high_poly_sphere_becomes_a_few_hundred_elements():
    # a UV sphere of radius 0.5 m with 32k triangles
    nu, nv = 256, 64
    th = np.linspace(0, np.pi, nv + 1)
    ph = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    verts = np.array([[0.5 * np.sin(t) * np.cos(p), 0.5 * np.sin(t) * np.sin(p), 0.5 * np.cos(t)]
                      for t in th for p in ph])
    polys = [[j * nu + i, (j + 1) * nu + i, (j + 1) * nu + (i + 1) % nu, j * nu + (i + 1) % nu]
             for j in range(nv) for i in range(nu)]
    sphere = MeshObject.from_polygons("Sphere", verts, polys, 0.5)
    el = build_elements(Scene(meshes=[sphere]), 0.25)
    assert len(sphere.triangles) > 30_000
    assert 100 < el.count < 600, el.count


def test_cutting_a_desk_into_many_faces_moves_no_object_figure_by_more_than_1_percent():
    coarse_model, coarse = stats(shapes.box("Desk", *DESK, (0.5, 0.35, 0.2)))
    fine_model, fine = stats(cut_box("Desk", *DESK, 40, (0.5, 0.35, 0.2)))
    assert fine_model.elements.source_triangles > 50 * coarse_model.elements.source_triangles
    moved = {}
    for name, c in coarse.items():
        f = fine[name]
        moved[name] = max(
            abs(f.area_m2 / c.area_m2 - 1),
            abs(f.illuminance_avg_lx / c.illuminance_avg_lx - 1),
            abs(luminance(f.radiosity_avg) / luminance(c.radiosity_avg) - 1),
            abs(f.luminance_avg_cd_m2 / c.luminance_avg_cd_m2 - 1),
        )
    assert max(moved.values()) < 0.01, moved


def shadow_scene():
    """A 4 m black floor under a far point lamp (30 m up: nearly uniform light) with a 1.14 m plate 1 m
    above it: a hard-edged square shadow, the light flat elsewhere; and its closed form at points."""
    lamp = np.array([0.23, 0.17, 30.0])
    floor = shapes.quad("Floor", [[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], reflectance=0.0)
    plate = shapes.quad("Plate", [[-0.57, -0.57, 1], [-0.57, 0.57, 1], [0.57, 0.57, 1], [0.57, -0.57, 1]],
                        reflectance=0.0)

    def exact(p):
        d = lamp - p
        hit = p + ((1.0 - p[:, 2]) / d[:, 2])[:, None] * d
        shadow = (np.abs(hit[:, 0]) < 0.57) & (np.abs(hit[:, 1]) < 0.57)
        return np.where(shadow, 0.0, light_units.point_intensity(57600.0) * d[:, 2] / np.linalg.norm(d, axis=1) ** 3)

    return Scene(meshes=[floor, plate], point_lights=[PointLight("Lamp", lamp, 57600.0)]), exact


def floor_error(model, exact) -> float:
    """Mean |element irradiance − closed form| over a 400 × 400 grid of floor points, relative to the
    mean: the light mesh's piecewise-constant field against the exact one."""
    g = (np.arange(400) + 0.5) / 400 * 4 - 2
    x, y = np.meshgrid(g, g)
    p = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    piece, _ = model.caster.intersect(p - [0, 0, 0.1], np.tile([0, 0, 1.0], (len(p), 1)))  # from below
    got = model.element_values(model.solve().irradiance)[model.elements.piece_element[piece], 0]
    want = exact(p)
    return float(np.mean(np.abs(got - want)) / np.mean(want))


SHADOW_SETTINGS = dict(max_element_size=0.25, rays_per_side=16, direct_samples=64)


@pytest.fixture(scope="module")
def shadow_models():
    """The shadow scene's light mesh at 0.25 m, refined at a 0.2% bound, and uniform at 6 cm."""
    scene, exact = shadow_scene()
    coarse = RadiosityModel(scene, Settings(**SHADOW_SETTINGS))
    refined = RadiosityModel(scene, Settings(**SHADOW_SETTINGS, refine_error=0.002))
    uniform = RadiosityModel(scene, Settings(**{**SHADOW_SETTINGS, "max_element_size": 0.0625}))
    return scene, exact, coarse, refined, uniform


def test_refinement_at_a_shadow_edge_beats_uniform_meshing_with_fewer_elements(shadow_models):
    """settings.refine_error bounds each object's interpolation error (refine.py): the mean |direct light at
    probe points − element value| relative to the object's mean, which is what floor_error measures against
    the closed form. Measured: 0.25 m elements 2.3% off (estimated 2.1%); refined at 0.002 (3 rounds, down
    to 3 cm along the shadow's edge) 0.41% (estimated 0.37%) with 2.7k elements, where uniform 6 cm
    elements (13.5k) give 0.52%."""
    scene, exact, coarse, refined, uniform = shadow_models
    assert coarse.refinement_rounds == 0 and refined.refinement_rounds == 3
    e_coarse, e_refined, e_uniform = (floor_error(m, exact) for m in (coarse, refined, uniform))
    assert e_refined < 0.25 * e_coarse, (e_refined, e_coarse)
    assert e_refined < e_uniform, (e_refined, e_uniform)
    assert refined.elements.count < 0.5 * uniform.elements.count, (refined.elements.count, uniform.elements.count)
    # the estimate is the error: the start's and the last mesh's within 20% of the closed form's
    history = refined.refinement_history
    assert [h["elements"] for h in history][0] == coarse.elements.count
    assert history[0]["error"] == pytest.approx(e_coarse, rel=0.2)
    assert history[-1]["error"] == pytest.approx(e_refined, rel=0.2)
    assert all(b["error"] < a["error"] for a, b in zip(history, history[1:], strict=False))
    # the flat, lit floor far from the edge keeps the coarse size
    far = (np.abs(refined.elements.centroid[:, :2]) > 1.2).any(axis=1) & (refined.elements.object_id == 0)
    assert np.median(refined.elements.area[far]) == pytest.approx(np.median(coarse.elements.area[
        (np.abs(coarse.elements.centroid[:, :2]) > 1.2).any(axis=1) & (coarse.elements.object_id == 0)]))


def test_a_refinement_round_reuses_and_solves_as_a_full_rebuild_of_its_mesh(shadow_models, monkeypatch):
    """The rounds reuse the pieces and the probed errors of every object whose regions did not change (the
    plate, evenly lit, is split and probed once for all four light meshes), and the refined model solves
    as a model built from scratch on its final light mesh does (to 1e-9)."""
    from radioptimization_addon.engine import meshing, sensors

    scene, _, _, refined, _ = shadow_models
    calls, probed = [], []
    original = meshing._object_pieces
    monkeypatch.setattr(meshing, "_object_pieces", lambda oid, *a, **k: calls.append(oid) or original(oid, *a, **k))
    direct = sensors.direct_at_points
    monkeypatch.setattr(sensors, "direct_at_points", lambda m, p, *a, **k: probed.append(p) or direct(m, p, *a, **k))
    again = RadiosityModel(scene, Settings(**SHADOW_SETTINGS, refine_error=0.002))
    assert again.refinement_rounds == 3 and calls.count(1) == 1 and calls.count(0) == 4, calls
    assert 1 not in again.refinement_regions
    on_plate = [int(np.sum(np.isclose(p[:, 2], 1.0))) for p in probed]
    assert len(probed) == 4 and on_plate[0] > 0 and on_plate[1:] == [0, 0, 0], on_plate
    fresh = RadiosityModel(scene, Settings(**SHADOW_SETTINGS), refine=refined.refinement_regions)
    assert fresh.elements.count == refined.elements.count
    a, b = refined.solve(), fresh.solve()
    for field in ("radiosity", "irradiance", "direct"):
        x, y = getattr(a, field), getattr(b, field)
        assert np.abs(x - y).max() <= 1e-9 * np.abs(y).max(), field
