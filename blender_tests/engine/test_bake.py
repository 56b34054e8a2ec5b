"""Bakes (design.md §3 "Bakes"): corner colours by point sensors, the bake copy's adaptive mesh against
a closed form, the Lighting/Radiosity relation, "Final quality" against the Monte Carlo mottle, and the
spec's bake section."""

import numpy as np
import pytest

from radioptimization_addon.engine import light_units, shapes
from radioptimization_addon.engine.bake_mesh import adaptive_bake, bake_object
from radioptimization_addon.engine.errors import InputError
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings
from radioptimization_addon.engine.scene import MeshObject, PointLight, Scene, SpotLight
from radioptimization_addon.engine.sensors import corner_light, corner_radiance, corner_sensors
from radioptimization_addon.engine.spec import parse_spec, spec_dict


def grid(name, origin, u, v, n, rho):
    """A planar n × n grid of quads origin + [0,1]·u + [0,1]·v (normal u × v)."""
    a = np.linspace(0, 1, n + 1)
    i, j = np.meshgrid(a, a, indexing="ij")
    verts = np.asarray(origin) + i.reshape(-1, 1) * np.asarray(u) + j.reshape(-1, 1) * np.asarray(v)
    polys = [[r * (n + 1) + c, (r + 1) * (n + 1) + c, (r + 1) * (n + 1) + c + 1, r * (n + 1) + c + 1]
             for r in range(n) for c in range(n)]
    return MeshObject.from_polygons(name, verts, polys, rho)


def room(size, cuts, north_cuts, rho=0.6):
    """Inward-facing walls of a box [0, W] × [0, D] × [0, H]; the north wall with its own grid."""
    w, d, h = size
    return [grid("Floor", [0, 0, 0], [w, 0, 0], [0, d, 0], cuts, 0.5),
            grid("Ceiling", [0, 0, h], [0, d, 0], [w, 0, 0], cuts, 0.8),
            grid("North", [0, d, 0], [w, 0, 0], [0, 0, h], north_cuts, rho),
            grid("South", [0, 0, 0], [0, 0, h], [w, 0, 0], cuts, rho),
            grid("East", [w, 0, 0], [0, d, 0], [0, 0, h], cuts, rho),
            grid("West", [0, 0, 0], [0, 0, h], [0, d, 0], cuts, rho)]


# ---- own mesh: corner sensors ----

def test_corner_direct_light_is_exact_at_every_vertex():
    """Black surfaces: a corner's value is the point light's closed form at the vertex (with the corner
    inset of 1e-3 towards its triangle's centre), not an element average."""
    floor = grid("Floor", [-2, -2, 0], [4, 0, 0], [0, 4, 0], 3, 0.5)  # coarse: 16 vertices
    floor.reflectance[:] = [0.8, 0.5, 0.2]
    lamp = PointLight("Lamp", (0.3, -0.2, 1.5), 100.0)
    model = RadiosityModel(Scene(meshes=[floor], point_lights=[lamp]), Settings(max_element_size=0.5))
    light = corner_light(model, model.solve())
    tri = floor.triangle_points()
    t_of_corner = np.zeros(len(floor.corner_vertex), dtype=int)
    t_of_corner[floor.triangles.reshape(-1)] = np.repeat(np.arange(len(tri)), 3)
    p = floor.vertices[floor.corner_vertex]
    d = lamp.position - p
    r = np.linalg.norm(d, axis=1)
    e = light_units.point_intensity(100.0) * d[:, 2] / r**3  # irradiance at the vertex itself
    np.testing.assert_allclose(light.lighting["Floor"][:, 0] * np.pi, e, rtol=2e-3)  # inset: < 0.2%
    np.testing.assert_allclose(light.radiance["Floor"], floor.reflectance[t_of_corner] * light.lighting["Floor"],
                               rtol=1e-12)  # Radiosity = base colour × Lighting on a diffuse surface
    assert light.sensors == 16  # one sensor per vertex of the flat grid, shared by its corners


def test_corner_values_agree_with_a_full_gather_at_every_corner():
    """The interpolated indirect part against the full final gather (1024 rays per corner): median
    per-corner difference within 3%, and "Final quality" closer still."""
    meshes = room((4.0, 3.0, 2.5), 10, 40)
    model = RadiosityModel(Scene(meshes=meshes, point_lights=[PointLight("L", (1.5, 1.2, 2.2), 200.0)]),
                           Settings(max_element_size=0.25))
    sol = model.solve()
    ref = corner_radiance(model, sol, corner_sensors(model, names=["North", "Floor"], gather_rays=1024))
    for final, limit in ((False, 0.03), (True, 0.02)):
        light = corner_light(model, sol, final=final)
        for name in ("North", "Floor"):
            rel = np.abs(light.radiance[name][:, 1] / ref[name][:, 1] - 1)
            assert np.median(rel) < limit, (final, name, np.median(rel))


def test_slab_top_does_not_read_the_dark_inside_of_its_box():
    """A closed 5 cm desk slab (a box of 6 quads) in a room: the indirect light at its top's corners
    comes from the top's elements, not from the underside's back side (the dark inside of the box, which
    faces up too and lies within the interpolation's reach). Against a full gather at every top corner:
    within 3% on average (it read 27% low here, and 31% in a furnished room, before)."""
    x0, x1, y0, y1, z0, z1 = 0.8, 2.2, 1.2, 2.0, 0.70, 0.75
    v = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0), (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)]
    box = MeshObject.from_polygons("Desk", v, [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6),
                                               (3, 0, 4, 7)], 0.5)
    model = RadiosityModel(Scene(meshes=[*room((3.0, 4.0, 2.7), 8, 8, rho=0.7), box],
                                 point_lights=[PointLight("L", (1.5, 3.0, 2.3), 200.0)]),
                           Settings(max_element_size=0.2, rays_per_side=256))
    sol = model.solve()
    ref = corner_radiance(model, sol, corner_sensors(model, names=["Desk"], gather_rays=4096))["Desk"]
    got = corner_light(model, sol, names=["Desk"]).radiance["Desk"]
    top = box.vertices[box.corner_vertex][:, 2] > z1 - 1e-9
    top &= np.repeat(np.arange(6), 4) == 1  # the top face's corners
    assert top.sum() == 4
    ratio = got[top, 1].mean() / ref[top, 1].mean()
    assert ratio == pytest.approx(1.0, abs=0.03), ratio


def test_final_quality_removes_the_mottle_on_a_wall():
    """A wall lit only by reflected light (the lamp lies in its plane): the corner colours of two runs
    with different seeds differ by the Monte Carlo noise of each. Final quality brings that noise
    (RMS, relative to the wall's mean) below 1%, below the default's, without moving the mean."""
    w, d, h = 6.0, 4.0, 3.0
    scene = Scene(meshes=room((w, d, h), 6, 40, rho=0.7), point_lights=[PointLight("L", (3.0, d, 2.0), 500.0)])
    north = scene.meshes[2]
    v = north.vertices[north.corner_vertex]
    inner = (v[:, 0] > 0.3) & (v[:, 0] < w - 0.3) & (v[:, 2] > 0.3) & (v[:, 2] < h - 0.3)
    noise, means = {}, {}
    for final in (False, True):
        runs = []
        for seed in (1, 2):
            model = RadiosityModel(scene, Settings(max_element_size=0.3, seed=seed, final_quality=final))
            runs.append(corner_light(model, model.solve()).radiance["North"][inner, 1])
        mean = 0.5 * (runs[0].mean() + runs[1].mean())
        noise[final] = float(np.sqrt(np.mean((runs[0] - runs[1]) ** 2) / 2) / mean)
        means[final] = mean
    assert noise[True] < 0.01, noise
    assert noise[True] < 0.75 * noise[False], noise
    assert means[True] == pytest.approx(means[False], rel=0.01)


# ---- bake copy: adaptive mesh ----

def spot_on_wall():
    wall = shapes.quad("Wall", [[-2, 0, 0], [2, 0, 0], [2, 0, 3], [-2, 0, 3]], reflectance=0.8)  # 4 vertices, -y
    spot = SpotLight("Spot", (0.3, -2.0, 1.6), (0, 1, 0), model="blender", power=500.0, spot_size=np.radians(30),
                     spot_blend=0.6)
    return wall, spot


def spot_radiance(spot, points, rho=0.8):
    """Closed form: ρ/π · I(θ) cos / r² of a Blender spot (smoothstep cone) on the wall y = 0."""
    d = spot.position - points
    r = np.linalg.norm(d, axis=1)
    cos_t = (-d / r[:, None]) @ spot.direction
    inten = light_units.blender_spot_intensity(spot.power, cos_t, spot.spot_size, spot.spot_blend)
    return rho * inten * np.abs(d[:, 1]) / r**3 / np.pi


def interpolate(baked, points):
    """Linear interpolation of a bake mesh's corner colours at points of the plane y = 0."""
    v = baked.vertices[:, [0, 2]][baked.triangles]  # (T, 3, 2)
    p = points[:, [0, 2]]
    e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    out = np.zeros((len(p), 3))
    for i in range(len(p)):
        q = p[i] - v[:, 0]
        b1 = (q[:, 0] * e2[:, 1] - q[:, 1] * e2[:, 0]) / det
        b2 = (e1[:, 0] * q[:, 1] - e1[:, 1] * q[:, 0]) / det
        k = np.nonzero((b1 >= -1e-9) & (b2 >= -1e-9) & (b1 + b2 <= 1 + 1e-9))[0][0]
        weights = np.array([1 - b1[k] - b2[k], b1[k], b2[k]])
        out[i] = weights @ baked.radiance[k]
    return out


def test_bake_copy_of_a_four_vertex_wall_shows_the_spot_disc():
    wall, spot = spot_on_wall()
    model = RadiosityModel(Scene(meshes=[wall], spot_lights=[spot]), Settings(max_element_size=0.25))
    baked = bake_object(model, model.solve(), "Wall", max_error=0.02)
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-2, 2, 4000), np.zeros(4000), rng.uniform(0, 3, 4000)])
    exact = spot_radiance(spot, pts)
    got = interpolate(baked, pts)[:, 0]
    err = np.abs(got - exact)
    disc = exact > 0.05 * exact.max()
    assert err[disc].mean() < 0.05 * exact[disc].mean()  # the disc, within 5%
    assert err.max() < 0.1 * exact.max()
    assert err.mean() < 1.5 * 0.02 * exact.mean()  # the max_error contract, area-weighted (sampled)
    assert baked.error <= 0.02
    # flat regions stay coarse: the triangles wholly outside the cone cover most of the wall, but few
    dark = np.all(spot_radiance(spot, baked.vertices)[baked.triangles] < 1e-9 * exact.max(), axis=1)
    pos = baked.vertices[baked.triangles]
    area = 0.5 * np.linalg.norm(np.cross(pos[:, 1] - pos[:, 0], pos[:, 2] - pos[:, 0]), axis=1)
    assert area[dark].sum() > 0.6 * 12.0 and dark.sum() < 0.25 * len(dark), (area[dark].sum(), dark.sum(), len(dark))
    assert len(baked.vertices) < 2000
    # welded and conforming: every interior edge is shared by exactly two triangles
    t = baked.triangles
    edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert set(np.unique(counts)) <= {1, 2}
    boundary = np.sum(counts == 1)
    assert boundary < 4 * np.sqrt(len(t)) + 8  # only the wall's outline is open


def test_adaptive_bake_is_linear_exact_and_carries_barycentrics():
    """A linear field needs no refinement; a quadratic one is refined until its interpolation error,
    measured independently at random points, meets max_error; corners map back to their source
    triangle through the barycentric coordinates."""
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0], [0, 1, 0]]], dtype=float)

    def evaluator(f):
        def evaluate(src, b):
            p = np.einsum("mb,mbk->mk", b, tri[src])
            v = f(p)[:, None] * np.ones(3)
            return v, v
        return evaluate

    linear = adaptive_bake(tri, evaluator(lambda p: 1 + p[:, 0] + 2 * p[:, 1]), 2.5, 0.01, 0.1, 1e-3)
    assert len(linear.triangles) == 2 and linear.error < 1e-12
    quad = adaptive_bake(tri, evaluator(lambda p: 1 + 4 * (p[:, 0] - 0.5) ** 2), 1.33, 0.005, 0.1, 1e-3)
    assert len(quad.triangles) > 8 and quad.error <= 0.005
    pos = np.einsum("tjb,tbk->tjk", quad.barycentric, tri[quad.source])
    np.testing.assert_allclose(pos, quad.vertices[quad.triangles], atol=1e-9)
    np.testing.assert_allclose(quad.radiance[..., 0], 1 + 4 * (pos[..., 0] - 0.5) ** 2, atol=1e-12)


# ---- spec ----

def test_spec_bake_section_round_trips_and_refuses_bad_values():
    spec = {"version": 1, "settings": {"final_quality": True},
            "bake": {"mesh": "bake_copy", "max_error": 0.05, "attribute": "lighting", "display": True}}
    problem = parse_spec(spec)
    assert problem.bake.mesh == "bake_copy" and problem.bake.max_error == 0.05 and problem.bake.display
    assert problem.engine_settings().final_quality is True
    again = spec_dict(problem)
    assert again["bake"] == spec["bake"] and again["settings"]["final_quality"] is True
    back = parse_spec(again)
    assert back.bake == problem.bake and back.settings == problem.settings
    assert "bake" not in spec_dict(parse_spec({"version": 1}))  # the default is not written
    for bad, field in ((({"mesh": "copy"}), "bake.mesh"), ({"max_error": 0}, "bake.max_error"),
                       ({"max_error": 2.0}, "bake.max_error"), ({"max_error": "0.1"}, "bake.max_error"),
                       ({"display": 1}, "bake.display"), ({"colour": "x"}, "bake.colour"),
                       ({"attribute": "Radiosity"}, "bake.attribute")):
        with pytest.raises(InputError, match=field.replace(".", r"\.")):
            parse_spec({"version": 1, "bake": bad})
    with pytest.raises(InputError, match=r"bake: expected an object"):
        parse_spec({"version": 1, "bake": [1]})
    with pytest.raises(InputError, match=r"settings\.final_quality"):
        parse_spec({"version": 1, "settings": {"final_quality": "yes"}})
