"""Point sensors (sensors.py): direct light exact at the point, indirect gathered from the light mesh,
and the adjoint gradient of a sensor quantity against finite differences."""

import numpy as np
import pytest
from scipy import integrate

from radioptimization_addon.engine import light_units, shapes
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings
from radioptimization_addon.engine.scene import PointLight, Scene, SpotLight
from radioptimization_addon.engine.sensors import evaluate_sensors, sensor_gradient


def rectangle_integral(p, n, origin, u, v):
    """∫ cos θ_p cos θ_q / r² dA over the rectangle origin + a·u + b·v (a, b in [0, 1]), by adaptive
    quadrature (scipy): the closed-form reference, independent of the engine's polygon formula."""
    p, n, origin, u, v = (np.asarray(x, float) for x in (p, n, origin, u, v))
    ne = np.cross(u, v)
    area = np.linalg.norm(ne)
    ne /= area

    def f(b, a):
        d = origin + a * u + b * v - p
        r2 = d @ d
        return max(d @ n, 0.0) * abs(d @ ne) / r2**2

    val, _ = integrate.dblquad(f, 0, 1, 0, 1, epsabs=1e-10, epsrel=1e-8)
    return val * area


def test_point_light_exact_at_points_and_shadowed():
    floor = shapes.quad("Floor", [[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], reflectance=0.0)
    blocker = shapes.rectangle("Blocker", [1.0, 0, 1.0], [0.2, 0, 0], [0, 0.2, 0], reflectance=0.0)
    lamp = PointLight("Lamp", (0.0, 0.0, 2.0), 100.0)
    model = RadiosityModel(Scene(meshes=[floor, blocker], point_lights=[lamp]), Settings(max_element_size=0.5))
    pts = np.array([[0.0, 0.0, 0.0], [0.7, -0.4, 0.0], [1.33, 1.2, 0.0], [2.0, 0.0, 0.0]])  # the last: shadowed
    s = evaluate_sensors(model, pts, np.tile([0.0, 0.0, 1.0], (4, 1)))
    d = lamp.position - pts
    r = np.linalg.norm(d, axis=1)
    expect = light_units.point_intensity(100.0) * d[:, 2] / r**3
    expect[3] = 0.0
    got = s.irradiance(model.solve())[:, 0]  # black surfaces: direct only
    assert got == pytest.approx(expect, rel=1e-6, abs=1e-9)


def strip_on_wall_scene():
    """An emitting strip 1 m long and 5 cm deep standing out of a black wall (touching it)."""
    wall = shapes.quad("Wall", [[-1, 0, 0], [1, 0, 0], [1, 0, 2], [-1, 0, 2]], reflectance=0.0)  # normal -y
    wall.vertices[:, 1] = 0.0
    strip = shapes.quad("Strip", [[-0.5, 0, 1.5], [0.5, 0, 1.5], [0.5, -0.05, 1.5], [-0.5, -0.05, 1.5]],
                        reflectance=0.0, emission=3.0)
    return Scene(meshes=[wall, strip])


@pytest.mark.parametrize("below", [0.01, 0.002])
def test_next_to_an_emissive_strip_within_2_percent(below):
    scene = strip_on_wall_scene()
    model = RadiosityModel(scene, Settings(max_element_size=0.25))
    p = np.array([[0.1, 0.0, 1.5 - below]])
    s = evaluate_sensors(model, p, [[0.0, -1.0, 0.0]])
    expect = 3.0 * rectangle_integral(p[0], [0, -1, 0], [-0.5, 0, 1.5], [1.0, 0, 0], [0, -0.05, 0])
    assert s.direct()[0, 0] == pytest.approx(expect, rel=0.02)


def test_corner_direct_light_of_a_long_strip_is_its_closed_form_or_nothing():
    """The corner colours' direct light (sensors.direct_at_points) of an 8 m × 3 cm emitting strip that
    the light mesh cuts into more than PROBE_MAX_TRIANGLES pieces: the closed form over the strip's own
    two triangles where nothing is in the way (1 cm to 0.5 m from it), zero under an opaque board."""
    from radioptimization_addon.engine import sensors

    strip = shapes.quad("Strip", [[-4, -0.03, 1.5], [4, -0.03, 1.5], [4, 0, 1.5], [-4, 0, 1.5]], reflectance=0.0,
                        emission=2.0)
    board = shapes.quad("Board", [[1, -2, 1.0], [6, -2, 1.0], [6, 2, 1.0], [1, 2, 1.0]], reflectance=0.0)
    model = RadiosityModel(Scene(meshes=[strip, board]), Settings(max_element_size=0.25))
    assert len(model.sources[0].emitter.tris) > sensors.PROBE_MAX_TRIANGLES
    pts = np.array([[0.3, -0.015, 1.49], [-1.0, 0.2, 1.4], [0.0, -0.5, 1.0], [3.9, -0.015, 0.9]])
    got = sensors.direct_at_points(model, pts, np.tile([0.0, 0.0, 1.0], (4, 1)))[:, 0]
    expect = [2.0 * rectangle_integral(p, [0, 0, 1], [-4, -0.03, 1.5], [8.0, 0, 0], [0, 0.03, 0]) for p in pts[:3]]
    assert got[:3] == pytest.approx(expect, rel=1e-5)
    assert got[3] == 0.0  # under the board: every probe ray blocked


@pytest.mark.parametrize("off", [0.01, 0.001])
def test_at_a_wall_floor_corner_within_2_percent(off):
    floor = shapes.quad("Floor", [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], reflectance=0.0)
    wall = shapes.quad("Wall", [[0, 0, 0], [0, 0, 1], [1, 0, 1], [1, 0, 0]], reflectance=0.0, emission=2.0)
    model = RadiosityModel(Scene(meshes=[floor, wall]), Settings(max_element_size=0.25))
    p = np.array([[0.5, off, 0.0], [0.02, off, 0.0]])
    s = evaluate_sensors(model, p, [[0, 0, 1.0]] * 2)
    for k in range(2):
        expect = 2.0 * rectangle_integral(p[k], [0, 0, 1], [0, 0, 0], [1.0, 0, 0], [0, 0, 1.0])
        assert s.direct()[k, 0] == pytest.approx(expect, rel=0.02)


def test_indirect_light_in_a_closed_emitting_box_is_exact():
    """Every wall of a closed box emits radiance L and reflects ρ: at any point inside, whatever its
    normal, H = πL/(1 − ρ) (direct πL, gathered indirect ρπL/(1 − ρ))."""
    rho, radiance = 0.6, 1.5
    room = shapes.box("Room", [0, 0, 0], [2, 3, 2.5], reflectance=rho, emission=radiance, inward=True)
    model = RadiosityModel(Scene(meshes=[room]), Settings(max_element_size=0.5, rays_per_side=64))
    pts = np.array([[1.0, 1.5, 1.2], [0.3, 0.2, 0.01], [1.7, 2.9, 2.4], [0.5, 0.5, 0.0]])
    nrm = np.array([[0.3, -0.2, 0.9], [0, 0, 1.0], [0, -1.0, 0], [0, 0, 1.0]])
    s = evaluate_sensors(model, pts, nrm, gather_rays=64)
    sol = model.solve()
    expect = np.pi * radiance / (1 - rho)
    assert s.direct()[:, 1] == pytest.approx(np.pi * radiance, rel=0.01)
    assert s.irradiance(sol)[:, 1] == pytest.approx(expect, rel=0.01)


def gradient_scene():
    walls = shapes.room_walls((3.0, 2.5, 2.4), 0.5)
    for k, m in enumerate(walls):
        m.reflectance[:] = (0.3 + 0.08 * k, 0.5, 0.6 - 0.05 * k)
    panel = shapes.rectangle("Panel", (1.5, 2.49, 1.5), (0.25, 0, 0), (0, 0, 0.2), 0.3, emission=(1.0, 0.8, 0.6))
    desk = shapes.box("Desk", (1.0, 0.8, 0.0), (2.0, 1.6, 0.75), (0.4, 0.3, 0.2))
    return Scene(
        meshes=[*walls, desk, panel],
        point_lights=[PointLight("Lamp", (1.5, 1.2, 2.2), 60.0, (1.0, 0.9, 0.8))],
        spot_lights=[SpotLight("Spot", (0.4, 0.4, 2.3), (0.5, 0.4, -1.0), flux=30.0, exponent=5.0)],
    )


def test_sensor_quantity_gradient_matches_finite_differences():
    model = RadiosityModel(gradient_scene(), Settings(max_element_size=0.5, rays_per_side=64, tolerance=1e-12))
    rng = np.random.default_rng(4)
    pts = np.column_stack([rng.uniform(1.1, 1.9, 9), rng.uniform(0.9, 1.5, 9), np.full(9, 0.8)])
    sensors = evaluate_sensors(model, pts, np.tile([0, 0, 1.0], (9, 1)))
    g = rng.uniform(0.5, 1.5, (9, 3))
    strengths = model.strengths()
    rho = model.elements.reflectance.copy()

    def q(st, refl):
        return float(np.sum(g * sensors.irradiance(model.solve(st, refl), st)))

    sol = model.solve(strengths, rho)
    d_strength, d_rho = sensor_gradient(model, sensors, sol, g, strengths, rho)
    for k in range(len(strengths)):
        e = np.zeros_like(strengths)
        e[k] = 1.0
        fd = q(strengths + e, rho) - q(strengths, rho)  # linear in the strengths
        assert d_strength[k] == pytest.approx(fd, rel=1e-6), model.sources[k].name
    # reflectance of the desk's elements (red channel) and of the whole north wall (green channel)
    desk = model.elements.object_mask(["Desk"])
    north = model.elements.object_mask(["North Wall"])
    for mask, c in ((desk, 0), (north, 1)):
        h = 1e-4
        up, down = rho.copy(), rho.copy()
        up[mask, c] += h
        down[mask, c] -= h
        fd = (q(strengths, up) - q(strengths, down)) / (2 * h)
        assert d_rho[mask, c].sum() == pytest.approx(fd, rel=1e-5)
    assert abs(d_rho[desk, 0].sum()) > 0 and abs(d_rho[north, 1].sum()) > 0
