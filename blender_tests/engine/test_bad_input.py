"""Bad scenes give zeros, warnings or a clear InputError — never NaN or a traceback."""

import numpy as np
import pytest

from radioptimization_addon.engine import shapes
from radioptimization_addon.engine.errors import InputError, LimitError
from radioptimization_addon.engine.problem import settings_of
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings
from radioptimization_addon.engine.scene import MeshObject, PointLight, Scene


def test_empty_scene_solves_to_nothing():
    model = RadiosityModel(Scene())
    sol = model.solve()
    assert model.elements.count == 0 and sol.radiosity.shape == (0, 3)
    assert model.object_stats(sol) == {}


def test_no_lights_gives_zeros_not_nan():
    model = RadiosityModel(Scene(meshes=shapes.room_walls((2, 2, 2))), Settings(max_element_size=0.5,
                                                                                 rays_per_side=16))
    sol = model.solve()
    assert model.n_active == 0
    stats = model.object_stats(sol)
    assert all(np.isfinite(s.illuminance_avg_lx) and s.illuminance_avg_lx == 0 for s in stats.values())
    corners = model.corner_radiance(sol)
    assert all(np.all(c == 0) for c in corners.values())


def test_degenerate_and_nan_faces_are_dropped_with_one_warning():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [np.nan, 0, 0]], float)
    # a good quad, a zero-area sliver (collinear) and a NaN triangle
    mesh = MeshObject.from_polygons("M", v, [[0, 1, 2, 3], [0, 1, 4], [0, 1, 5]], 0.5)
    model = RadiosityModel(Scene(meshes=[mesh], point_lights=[PointLight("L", [0.5, 0.5, 1], 100)]),
                           Settings(max_element_size=1.0, rays_per_side=16))
    assert model.elements.dropped_faces == 2
    assert len(model.warnings) == 1 and "2 degenerate faces" in model.warnings[0]
    sol = model.solve()
    assert np.all(np.isfinite(sol.radiosity)) and sol.radiosity.max() > 0


def test_open_and_non_manifold_meshes_solve():
    # Three quads sharing one edge (non-manifold) and an open box (no lid), lit from inside.
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [1, 0, 1], [0, 0, 1], [0, -1, 0], [1, -1, 0]], float)
    fin = MeshObject.from_polygons("Fins", v, [[0, 1, 2, 3], [0, 1, 4, 5], [0, 1, 7, 6]], 0.6)
    cup = shapes.box("Cup", [3, 0, 0], [4, 1, 1], 0.5, inward=True)
    cup.triangles = cup.triangles[:-2]  # remove one face: open
    cup.reflectance = cup.reflectance[:-2]
    cup.emission = cup.emission[:-2]
    cup.polygon_of_triangle = cup.polygon_of_triangle[:-2]
    scene = Scene(meshes=[fin, cup], point_lights=[PointLight("L", [0.5, 0.3, 0.5], 50),
                                                   PointLight("M", [3.5, 0.5, 0.5], 50)])
    model = RadiosityModel(scene, Settings(max_element_size=0.25, rays_per_side=32))
    sol = model.solve()
    assert sol.info.converged and np.all(np.isfinite(sol.radiosity))
    stats = model.object_stats(sol)
    assert stats["Fins"].illuminance_avg_lx > 0 and stats["Cup"].illuminance_avg_lx > 0


def test_element_limit_refuses_before_building_and_names_the_setting():
    scene = Scene(meshes=shapes.room_walls((10, 10, 3)))
    with pytest.raises(LimitError) as err:
        RadiosityModel(scene, Settings(max_element_size=0.01, max_elements=100_000))
    assert "max_elements" in str(err.value) and "max_element_size" in str(err.value)


def test_bad_settings_are_named():
    with pytest.raises(InputError, match="settings.max_element_size"):
        settings_of({"max_element_size": -1})
    with pytest.raises(InputError, match="settings.rays"):
        settings_of({"rays": 3})
    with pytest.raises(InputError, match="settings.seed: expected int"):
        settings_of({"seed": "zero"})
