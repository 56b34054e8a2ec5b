"""Light next to emitters and at contact edges, against closed forms: element averages (the light
mesh) and point values (sensors.py)."""

import sys
from pathlib import Path

import numpy as np
import pytest

from radioptimization_addon.engine import shapes
from radioptimization_addon.engine.lights import SampleGeometry, Source, polygon_factor
from radioptimization_addon.engine.problem import with_beam_bounds
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings
from radioptimization_addon.engine.scene import AreaLight, MeshObject, PointLight, Scene, SpotLight
from radioptimization_addon.engine.sensors import corner_light, corner_radiance, corner_sensors, shared_sensors
from radioptimization_addon.engine.spec import parse_sections

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_form_factors import parallel_rectangles, perpendicular_rectangles  # noqa: E402  (the catalogue)


def test_polygon_factor_matches_monte_carlo_integration_also_when_clipped():
    rng = np.random.default_rng(0)
    p, n = np.zeros(3), np.array([0.0, 0.0, 1.0])
    for tri in (np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1.0]]),  # above the plane
                np.array([[-1, 0, -0.5], [1, 0.3, 1], [0, 1, 0.5]]),  # crosses it: clipped
                np.array([[0.2, 0, 0], [1, 0, 1], [0.2, 1, 0.0]])):  # an edge in the plane
        u, v = rng.random(1_000_000), rng.random(1_000_000)
        su = np.sqrt(u)
        q = (1 - su)[:, None] * tri[0] + (su * (1 - v))[:, None] * tri[1] + (su * v)[:, None] * tri[2]
        ne = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        area = 0.5 * np.linalg.norm(ne)
        d = q - p
        r = np.linalg.norm(d, axis=1)
        d /= r[:, None]
        mc = area * np.mean(np.maximum(d @ n, 0) * np.abs(d @ ne) / (2 * area) / r**2)
        assert polygon_factor(p[None], n[None], tri[None])[0, 0] == pytest.approx(mc, rel=3e-3)


def plates(emitting_wall_radiance=1.0):
    floor = shapes.quad("Floor", [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], reflectance=0.0)  # normal +z
    wall = shapes.quad("Wall", [[0, 0, 0], [0, 0, 1], [1, 0, 1], [1, 0, 0]], reflectance=0.0,
                       emission=emitting_wall_radiance)  # normal +y, emitting on both sides
    return Scene(meshes=[floor, wall])


@pytest.mark.parametrize("size", [0.25, 0.1])
def test_perpendicular_plates_sharing_an_edge_average_within_1_percent(size):
    """An emitting unit square standing on a black one: the floor's average irradiance is π L F."""
    model = RadiosityModel(plates(), Settings(max_element_size=size))
    got = model.object_stats(model.solve())["Floor"].irradiance_avg[0]
    assert got == pytest.approx(np.pi * perpendicular_rectangles(1, 1, 1), rel=0.01)


def test_area_light_over_a_floor_closed_form_average():
    """A 1 m square area light 0.5 m over a 1 m square floor (directly opposed): E = P/A · F12."""
    floor = shapes.quad("Floor", [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], reflectance=0.0)
    lamp = AreaLight("Panel", [[0, 0, 0.5], [0, 1, 0.5], [1, 1, 0.5], [1, 0, 0.5]], power=100.0)
    assert lamp.normal == pytest.approx([0, 0, -1])
    model = RadiosityModel(Scene(meshes=[floor], area_lights=[lamp]), Settings(max_element_size=0.25))
    got = model.object_stats(model.solve())["Floor"].irradiance_avg[0]
    # radiance P/(πA), so E_avg = π L F = P F / A (reciprocity: A1 F12 = A2 F21, equal areas)
    assert got == pytest.approx(100.0 * parallel_rectangles(1, 1, 0.5), rel=0.01)


def unit_wall_integral(points):
    """∫ cos θ_p cos θ_q / r² dA over the unit wall x, z ∈ [0, 1] in the plane y = 0, seen from floor points
    (x, y, 0), y ≥ 0, normal +z; in closed form (the integrand z·y / ((x_q − x)² + y² + z²)², integrated
    over z and then over x_q by hand), so the corners on the shared edge cost no adaptive quadrature; checked
    against that quadrature (test_sensors.rectangle_integral) below."""
    x, y = np.asarray(points, float)[:, 0], np.asarray(points, float)[:, 1]
    s = np.sqrt(y * y + 1.0)
    return 0.5 * (np.arctan((1 - x) / y) + np.arctan(x / y)) - 0.5 * y / s * (
        np.arctan((1 - x) / s) + np.arctan(x / s))


def test_the_unit_walls_closed_form_is_the_quadrature():
    from test_sensors import rectangle_integral

    points = np.array([[0.5, 0.5, 0.0], [0.1, 0.05, 0.0], [0.9, 0.3, 0.0], [1.4, 0.2, 0.0]])
    expect = [rectangle_integral(p, [0, 0, 1], [0, 0, 0], [1.0, 0, 0], [0, 0, 1.0]) for p in points]
    np.testing.assert_allclose(unit_wall_integral(points), expect, rtol=1e-7)
    assert unit_wall_integral([[0.5, 1e-9, 0.0]])[0] == pytest.approx(np.pi / 2, rel=1e-6)  # on the edge: F = 1/2


def grid_floor_under_emitting_wall(rho, radiance, cuts=4):
    """A unit floor of cuts × cuts quads (reflectance rho) and a unit wall of radiance L standing on its
    edge y = 0: (the floor, the model)."""
    g = np.linspace(0.0, 1.0, cuts + 1)
    verts = np.array([[x, y, 0.0] for y in g for x in g])
    polys = [[j * (cuts + 1) + i, j * (cuts + 1) + i + 1, (j + 1) * (cuts + 1) + i + 1, (j + 1) * (cuts + 1) + i]
             for j in range(cuts) for i in range(cuts)]
    floor = MeshObject.from_polygons("Floor", verts, polys, rho)
    wall = shapes.quad("Wall", [[0, 0, 0], [0, 0, 1], [1, 0, 1], [1, 0, 0]], reflectance=0.0, emission=radiance)
    return floor, RadiosityModel(Scene(meshes=[floor, wall]), Settings(max_element_size=0.25))


def test_radiosity_at_the_corners_of_plates_sharing_an_edge_within_1_percent():
    """The floor's corner values by point sensors (the Radiosity attribute's quantity, B/π = ρ E/π) on a
    4 × 4 grid of quads against adaptive quadrature at the same points, the shared edge included."""
    rho, radiance = 0.5, 2.0
    floor, model = grid_floor_under_emitting_wall(rho, radiance)
    sensors = corner_sensors(model, ["Floor"])
    got = corner_radiance(model, model.solve(), sensors)["Floor"][:, 0]
    points = sensors["Floor"][0].points
    expect = rho * radiance / np.pi * unit_wall_integral(points)
    assert np.min(points[:, 1]) < 1e-3  # corners on the shared edge are read just inside the floor
    assert np.mean(got) == pytest.approx(np.mean(expect), rel=0.01)
    assert np.max(np.abs(got / expect - 1)) < 0.01


def rectangle_solid_angle_over_corner(a, b, h):
    """Solid angle of an a × b rectangle seen from a point at height h above one of its corners."""
    return np.arctan(a * b / (h * np.sqrt(h * h + a * a + b * b)))


@pytest.mark.parametrize("height", [0.03, 0.1])
def test_a_floor_right_under_a_point_lamp_is_exact_and_the_same_for_every_seed(height):
    """A lamp just over a black floor: the mean of cos θ / r² over the floor is its solid angle over its
    area (four quadrants over a corner), exact on the elements near the lamp, whatever the ray seed
    (a handful of samples per element used to swing it by percents)."""
    floor = shapes.quad("Floor", [[0, 0, 0], [0.4, 0, 0], [0.4, 0.4, 0], [0, 0.4, 0]], reflectance=0.0)
    lamp = PointLight("Lamp", np.array([0.2, 0.2, height]), power=4 * np.pi)  # intensity 1 W/sr
    expected = 4 * rectangle_solid_angle_over_corner(0.2, 0.2, height) / 0.16
    got = []
    for seed in (0, 1, 2):
        model = RadiosityModel(Scene(meshes=[floor], point_lights=[lamp]), Settings(max_element_size=0.25, seed=seed))
        got.append(model.object_stats(model.solve())["Floor"].irradiance_avg[0])
    assert got[0] == pytest.approx(expected, rel=1e-9)
    assert got[1] == got[0] and got[2] == got[0]


def test_written_corner_colours_of_plates_sharing_an_edge_within_1_percent():
    """The colours the add-on writes (corner_light: one sensor per vertex, direct light exact there) on
    the same floor: every corner within 1% of ρ L/π · ∫ over the wall at its vertex's sensor (the issue
    measured the Radiosity attribute 3.0% low here). At the wall's end the value depends on the
    direction a point approaches the vertex from, so the reference is taken at the sensor itself."""
    rho, radiance = 0.5, 2.0
    floor, model = grid_floor_under_emitting_wall(rho, radiance)
    got = corner_light(model, model.solve(), names=["Floor"]).radiance["Floor"][:, 0]
    points, _, corners, sensor, _ = shared_sensors(floor)
    expect = rho * radiance / np.pi * unit_wall_integral(points)  # per sensor (vertex)
    assert np.min(points[:, 1]) < 1e-3  # the shared edge's corners are among them
    assert np.max(np.abs(got[corners] / expect[sensor] - 1)) < 0.01


def test_written_corner_colours_next_to_an_emissive_strip_within_2_percent():
    """A grey wall with a vertex row 1 cm under an emitting strip that touches it (1 m × 5 cm, standing
    out of the wall): the colours written at those corners within 2% of ρ/π · L ∫ over the strip
    (the issue measured ~10% low at 1 cm)."""
    from test_sensors import rectangle_integral

    rho, radiance = 0.5, 3.0
    xs = np.linspace(-1.0, 1.0, 9)
    zs = np.array([0.0, 0.75, 1.2, 1.45, 1.49, 1.5, 2.0])  # a row at 1 cm under the strip's z = 1.5
    verts = np.array([[x, 0.0, z] for z in zs for x in xs])
    nx = len(xs)
    polys = [[j * nx + i, j * nx + i + 1, (j + 1) * nx + i + 1, (j + 1) * nx + i]  # x × z: normal −y
             for j in range(len(zs) - 1) for i in range(nx - 1)]
    wall = MeshObject.from_polygons("Wall", verts, polys, rho)
    strip = shapes.quad("Strip", [[-0.5, 0, 1.5], [0.5, 0, 1.5], [0.5, -0.05, 1.5], [-0.5, -0.05, 1.5]],
                        reflectance=0.0, emission=radiance)
    model = RadiosityModel(Scene(meshes=[wall, strip]), Settings(max_element_size=0.25))
    got = corner_light(model, model.solve(), names=["Wall"]).radiance["Wall"][:, 0]
    points, normals, corners, sensor, _ = shared_sensors(wall)
    assert np.allclose(normals, [0, -1, 0])
    near = np.abs(points[:, 2] - 1.49) < 1e-3  # sensors 1 cm under the strip, within its length
    near &= np.abs(points[:, 0]) < 0.5 - 1e-3
    assert near.sum() >= 3
    expect = np.array([rho / np.pi * radiance * rectangle_integral(p, [0, -1, 0], [-0.5, 0, 1.5], [1.0, 0, 0],
                                                                   [0, -0.05, 0]) for p in points[near]])
    value_at_sensor = np.zeros(len(points))
    value_at_sensor[sensor] = got[corners]
    np.testing.assert_allclose(value_at_sensor[near], expect, rtol=0.02)


def dense_points(elements, k=24):
    """Points (P, k², 3) on every piece: the centroids of its k² equal sub-triangles (a midpoint rule)."""
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    keep = i + j < k
    # centroids of the "upward" sub-triangles (i + j < k) and of the "downward" ones (i + j < k − 1)
    up = np.stack([(i[keep] + 1 / 3) / k, (j[keep] + 1 / 3) / k], axis=1)
    down_keep = i + j < k - 1
    down = np.stack([(i[down_keep] + 2 / 3) / k, (j[down_keep] + 2 / 3) / k], axis=1)
    bary = np.vstack([up, down])  # k² equal-area points (weights a, b of corners 1, 2)
    tri = elements.piece_tri
    return (tri[:, None, 0] + bary[None, :, :1] * (tri[:, None, 1] - tri[:, None, 0])
            + bary[None, :, 1:] * (tri[:, None, 2] - tri[:, None, 0]))


def element_means(elements, per_point):
    """Each element's area mean of values (P, k²) at dense_points."""
    per_piece = per_point.mean(axis=1) * elements.piece_area
    return np.bincount(elements.piece_element, weights=per_piece, minlength=elements.count) / elements.area


def dense_spot_means(elements, position, axis, exponent, k=24):
    """Each element's mean of a cos^n spot's irradiance per unit flux, (n+1)/(2π) cos^n φ cos θ / r²,
    by the midpoint rule on k² sub-triangles of every piece (independent of the engine's sampling)."""
    v = dense_points(elements, k) - position
    r = np.linalg.norm(v, axis=-1)
    d = v / r[..., None]
    cos_n = np.maximum(d @ axis, 0.0) ** exponent
    cos_t = np.abs(np.einsum("pmk,pk->pm", d, elements.piece_normal))
    return element_means(elements, (exponent + 1) / (2 * np.pi) * cos_n * cos_t / r**2)


@pytest.mark.parametrize(("exponent", "height"), [(60.0, 1.0), (20.0, 0.5), (5.0, 0.3)])
def test_a_narrow_spot_over_a_floor_is_resolved_on_every_element_whatever_the_seed(exponent, height):
    """A cos^n spot over a black floor of 0.3 m elements: every element's mean within 1.5% of the
    brightest element's, against a dense midpoint rule, at seeds 0-2. Four samples per element were
    9-26% off where the pool is smaller than an element (and an optimizer used the seed whose samples
    missed it)."""
    floor = shapes.quad("Floor", [[0, 0, 0], [3, 0, 0], [3, 3, 0], [0, 3, 0]], reflectance=0.0)
    axis = np.array([0.1, 0.05, -1.0]) / np.linalg.norm([0.1, 0.05, -1.0])
    spot = SpotLight("Spot", (1.37, 1.52, height), axis, flux=1.0, exponent=exponent)
    for seed in (0, 1, 2):
        model = RadiosityModel(Scene(meshes=[floor], spot_lights=[spot]), Settings(max_element_size=0.3, seed=seed))
        ref = dense_spot_means(model.elements, spot.position, axis, exponent)
        got = model.sources[0].unit[: model.elements.count, 0]
        assert np.max(np.abs(got - ref)) <= 0.015 * ref.max(), seed


def test_a_spot_whose_exponent_is_free_is_resolved_up_to_its_max():
    """A wide spot (n = 2) whose exponent a study may raise to 60: the model, built for the study
    (with_beam_bounds), resolves the n = 60 beam too (cosn_unit at n = 60, as the optimizer asks it)."""
    floor = shapes.quad("Floor", [[0, 0, 0], [3, 0, 0], [3, 3, 0], [0, 3, 0]], reflectance=0.0)
    axis = np.array([0.0, 0.0, -1.0])
    scene = Scene(meshes=[floor], spot_lights=[SpotLight("Spot", (1.37, 1.52, 1.0), axis, flux=1.0, exponent=2.0)])
    design = parse_sections([{"object": "Spot", "variable": "exponent", "min": 1, "max": 60}],
                            [{"term": "power", "sense": "min"}], [])
    bounded = with_beam_bounds(design, scene)
    assert bounded.spot_lights[0].max_exponent == 60.0 and scene.spot_lights[0].max_exponent == 0.0
    assert with_beam_bounds(design, bounded) is bounded  # already bounded: the same scene (and model key)
    model = RadiosityModel(bounded, Settings(max_element_size=0.3))
    ref = dense_spot_means(model.elements, bounded.spot_lights[0].position, axis, 60.0)
    got = model.sources[0].cosn_unit(axis, 60.0)[: model.elements.count]
    assert np.max(np.abs(got - ref)) <= 0.015 * ref.max()


def test_a_spot_that_reaches_no_sample_gives_zero_irradiance_and_gradients():
    """Sensors (a bake's probes) that all face away from a spot store no sample: its irradiance is
    float zeros (numpy's bincount of nothing is int64), and so are its gradients."""
    geo = SampleGeometry(direction=np.zeros((0, 3), np.float32), g=np.zeros(0), side=np.zeros(0, np.int64),
                         sides=6, samples=1)
    src = Source(name="Spot", kind="spot", strength=1.0, color=np.ones(3), unit=np.zeros((6, 3)),
                 reach=np.zeros(6, bool), geometry=geo, direction=np.array([0.0, 0.0, -1.0]), exponent=20.0)
    unit = src.cosn_unit(src.direction, 20.0)
    assert unit.dtype == np.float64 and unit.shape == (6,) and not unit.any()
    d_dir, d_exp = src.cosn_gradients(src.direction, 20.0, np.ones(6))
    assert not np.any(d_dir) and d_exp == 0.0



def test_every_element_lit_by_a_point_lamp_gets_its_exact_mean_whatever_the_seed():
    """A lamp 0.2 m over a black 2 m floor: every element's mean of cos θ / r² is its solid angle over its
    area, against a dense midpoint rule (dense_spot_means with n = 0: cos⁰ = 1), at seeds 0-2, also
    beyond the four element radii around the lamp (the conference room's ceiling elements just beyond
    them came out 1.5× apart from seed to seed with four samples each)."""
    from radioptimization_addon.engine.light_units import point_intensity

    floor = shapes.quad("Floor", [[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]], reflectance=0.0)
    lamp = PointLight("Lamp", np.array([0.61, 0.74, 0.2]), power=1.0)
    for seed in (0, 1, 2):
        model = RadiosityModel(Scene(meshes=[floor], point_lights=[lamp]), Settings(max_element_size=0.25, seed=seed))
        el = model.elements
        far = np.linalg.norm(el.centroid - lamp.position, axis=1) > 4 * np.sqrt(el.area / np.pi)
        assert far.sum() > el.count / 2
        expected = 2 * np.pi * dense_spot_means(el, lamp.position, np.array([0.0, 0.0, -1.0]), 0.0, k=48)
        got = model.sources[0].unit[: el.count, 0] / point_intensity(1.0)
        assert got == pytest.approx(expected, rel=2e-3), seed


def test_elements_in_a_shadow_next_to_a_lamp_are_lit_by_their_fraction_whatever_the_seed():
    """A lamp 0.2 m under a black ceiling, a black plate halfway between them: the partly shaded elements
    near the lamp count their visible fraction from NEAR_POINT_SHADOW_SAMPLES points, within 0.06 of the
    area fraction a dense midpoint rule finds lit, at seeds 0-4 (from four points it was off by up to ½)."""
    from radioptimization_addon.engine.light_units import point_intensity

    ceiling = shapes.quad("Ceiling", [[0, 0, 1], [0, 1, 1], [1, 1, 1], [1, 0, 1]], reflectance=0.0)
    lo, hi = np.array([0.56, 0.3]), np.array([0.7, 0.62])
    plate = shapes.quad("Plate", [[lo[0], lo[1], 0.9], [lo[0], hi[1], 0.9], [hi[0], hi[1], 0.9], [hi[0], lo[1], 0.9]],
                        reflectance=0.0)
    lamp = PointLight("Lamp", np.array([0.5, 0.5, 0.8]), power=1.0)
    for seed in range(5):
        model = RadiosityModel(Scene(meshes=[ceiling, plate], point_lights=[lamp]),
                               Settings(max_element_size=0.25, seed=seed))
        el = model.elements
        midway = 0.5 * (dense_points(el, 32) + lamp.position)  # where a point's ray to the lamp crosses z = 0.9
        shaded = np.all((midway[..., :2] > lo) & (midway[..., :2] < hi), axis=-1)
        lit = element_means(el, (~shaded).astype(float))
        whole = 2 * np.pi * dense_spot_means(el, lamp.position, np.array([0.0, 0.0, 1.0]), 0.0, k=32)
        near = np.linalg.norm(el.centroid - lamp.position, axis=1) < 4 * np.sqrt(el.area / np.pi)
        partly = near & (el.object_id == el.object_names.index("Ceiling")) & (lit > 0.15) & (lit < 0.85)
        assert partly.sum() >= 3
        unit = model.sources[0].unit[:, 0] / point_intensity(1.0)
        fraction = np.maximum(unit[: el.count], unit[el.count:])[partly] / whole[partly]
        assert fraction == pytest.approx(lit[partly], abs=0.06), seed


def test_a_spot_just_under_a_ceiling_is_resolved_on_the_elements_beside_it_whatever_the_seed():
    """A cos^60 spot 0.2 m under a black ceiling of 0.3 m elements, aimed 45° up at it (the conference
    room's spots beside their pools, whose exponent a study may raise to 60): every element's mean within
    0.5% of the brightest element's, against a dense midpoint rule, at seeds 0-2. The elements next to
    the spot need thousands of points to resolve its beam; capped at 256 they came out 0.9-1.1% off (in
    the conference room the pool's brightest element, the one its ceiling cap binds on, ±2.6% from seed
    to seed)."""
    ceiling = shapes.quad("Ceiling", [[0, 0, 1], [0, 1.6, 1], [1.6, 1.6, 1], [1.6, 0, 1]], reflectance=0.0)
    axis = np.array([1.0, 0.2, 1.0]) / np.linalg.norm([1.0, 0.2, 1.0])
    spot = SpotLight("Spot", (0.31, 0.77, 0.8), axis, flux=1.0, exponent=60.0)
    for seed in (0, 1, 2):
        model = RadiosityModel(Scene(meshes=[ceiling], spot_lights=[spot]), Settings(max_element_size=0.3, seed=seed))
        ref = dense_spot_means(model.elements, spot.position, axis, 60.0, k=64)
        got = model.sources[0].unit[:, 0]
        got = np.maximum(got[: model.elements.count], got[model.elements.count:])
        assert np.max(np.abs(got - ref)) <= 0.005 * ref.max(), seed


@pytest.mark.parametrize("exponent", [1.0, 5.0, 60.0])
def test_a_spots_negligible_samples_are_left_out_without_changing_its_light(exponent):
    """cosn_unit evaluates only the samples whose cos^n exceeds COSN_NEGLIGIBLE: the irradiance is the
    sum over every sample to 1e-9, and a narrow beam leaves samples in front of the spot out (n = 60: those
    more than 51° off its axis)."""
    from radioptimization_addon.engine.lights import COSN_NEGLIGIBLE

    floor = shapes.quad("Floor", [[0, 0, 0], [3, 0, 0], [3, 3, 0], [0, 3, 0]], reflectance=0.0)
    axis = np.array([0.3, 0.1, -1.0]) / np.linalg.norm([0.3, 0.1, -1.0])
    spot = SpotLight("Spot", (1.37, 1.52, 1.0), axis, flux=1.0, exponent=60.0)
    model = RadiosityModel(Scene(meshes=[floor], spot_lights=[spot]), Settings(max_element_size=0.3))
    src, geo = model.sources[0], model.sources[0].geometry
    c = np.maximum(geo.direction.astype(np.float64) @ axis, 0.0)
    full = np.bincount(geo.side, weights=c**exponent * geo.g, minlength=geo.sides) * (exponent + 1) / (2 * np.pi)
    full /= geo.samples
    np.testing.assert_allclose(src.cosn_unit(axis, exponent), full, rtol=1e-9, atol=1e-9 * full.max())
    kept = src._cosn_lit(axis, exponent)[1]
    assert np.all(c[kept] ** exponent > COSN_NEGLIGIBLE)
    if exponent == 60.0:
        assert len(kept) < 0.8 * np.count_nonzero(c > 0)
