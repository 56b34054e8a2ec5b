"""Bad scenes give zeros, warnings or a clear InputError — never NaN or a traceback."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from radioptimization_addon.engine import radiosity, shapes
from radioptimization_addon.engine.errors import InputError, LimitError, one_line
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


def test_memory_beyond_what_is_available_is_refused_in_one_line_before_ray_casting(monkeypatch):
    scene = Scene(meshes=shapes.room_walls((4, 3, 2.5)), point_lights=[PointLight("Lamp", (2, 1.5, 2), 50.0)])
    need = radiosity.estimated_memory_gb(1000, Settings(), 1, 2000)
    assert need > radiosity.estimated_memory_gb(1000, Settings(), 0, 0) > radiosity.MEMORY_BASE_GB
    assert radiosity.available_memory_gb() is None or radiosity.available_memory_gb() > 0
    monkeypatch.setattr(radiosity, "available_memory_gb", lambda: 0.05)
    monkeypatch.setattr(radiosity, "form_factors", lambda *a, **k: pytest.fail("cast rays after refusing"))
    with pytest.raises(LimitError) as err:
        RadiosityModel(scene, Settings(max_element_size=0.25))
    msg = str(err.value)
    assert "\n" not in msg and "more than the memory available (0.1 GB)" in msg and "max_element_size" in msg
    monkeypatch.setattr(radiosity, "available_memory_gb", lambda: None)  # the OS does not say: no guard
    monkeypatch.undo()
    assert RadiosityModel(scene, Settings(max_element_size=0.5)).elements.count > 0


def test_memory_guard_compares_the_estimate_with_the_available_memory(monkeypatch, count_calls):
    scene = Scene(meshes=shapes.room_walls((10, 10, 3)), point_lights=[PointLight("Lamp", (5, 5, 2.5), 100.0)])
    settings = Settings(max_element_size=0.05, rays_per_side=128, max_elements=10**7)
    from radioptimization_addon.engine.meshing import estimate_light_mesh

    n, pieces = estimate_light_mesh(scene, 0.05)
    need = radiosity.estimated_memory_gb(n, settings, 1, pieces)
    r = radiosity
    nnz = n * 128 * r.NONZEROS_PER_ELEMENT_RAY
    parts = r.BYTES_PER_PIECE * pieces + r.BYTES_PER_NONZERO * nnz + r.BYTES_PER_SOURCE_ELEMENT * n
    parts += (r.default_threads() - 1) * (r.BYTES_PER_THREAD + r.BYTES_PER_THREAD_ELEMENT * n)  # one thread per core
    assert need == pytest.approx(r.MEMORY_BASE_GB + parts / 1e9)
    monkeypatch.setattr(radiosity, "available_memory_gb", lambda: need * 0.9)
    build = count_calls(radiosity, "build_elements")
    with pytest.raises(LimitError) as err:
        RadiosityModel(scene, settings)
    message = str(err.value)
    assert "more than the memory available" in message and "max_element_size" in message and "\n" not in message
    assert f"{need:.1f} GB" in message and f"{need * 0.9:.1f} GB" in message
    assert build == []  # refused before anything is built
    monkeypatch.setattr(radiosity, "available_memory_gb", lambda: need * 1.1)
    radiosity.check_memory(n, settings, 1, pieces)  # fits: no error
    # A row of F has at most 2N non-zeros, whatever the rays: tiny scenes with many rays are not refused.
    assert radiosity.estimated_memory_gb(10, Settings(rays_per_side=10**6, threads=1), 1) == pytest.approx(
        r.MEMORY_BASE_GB + (r.BYTES_PER_NONZERO * 2 * 10 * 2 * 10 + r.BYTES_PER_SOURCE_ELEMENT * 10) / 1e9)


MEMORY_PROBE = """
import json, sys
sys.path.insert(0, sys.argv[1])
from radioptimization_addon.engine import shapes
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings, estimated_memory_gb
from radioptimization_addon.engine.scene import PointLight, Scene, SpotLight
meshes = shapes.room_walls((12.0, 8.0, 3.0), 0.6)
meshes += [shapes.box(f"Desk {k}", (x - 0.8, y - 0.4, 0.72), (x + 0.8, y + 0.4, 0.75), 0.5)
           for k, (x, y) in enumerate((x, y) for y in (2.0, 5.5) for x in (2.5, 6.0, 9.5))]
lamps = [PointLight(f"Lamp {i}", (x, y, 2.8), 80.0) for i, (x, y) in
         enumerate((x, y) for y in (2.0, 4.0, 6.0) for x in (2.0, 4.7, 7.3, 10.0))]
spots = [SpotLight("Spot", (0.5, 4.0, 2.8), (1, 0, -1), flux=100.0, exponent=8.0)]
settings = Settings(max_element_size=0.26, threads=int(sys.argv[2]))
model = RadiosityModel(Scene(meshes=meshes, point_lights=lamps, spot_lights=spots), settings)
model.solve()
el = model.elements
# this process's own peak: VmHWM (ru_maxrss keeps the parent's peak across exec)
peak_kib = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print(json.dumps({"elements": el.count, "peak_gb": peak_kib * 1024 / 1e9,
                  "estimate_gb": estimated_memory_gb(el.count, settings, len(model.sources), el.piece_count)}))
"""


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="the peak RSS is read from Linux's /proc")
@pytest.mark.parametrize("threads", [1, 4])
def test_memory_estimate_is_within_20_percent_of_a_fresh_process_peak(threads):
    """The estimate the guard refuses by, against the peak RSS of a fresh process that builds and solves
    a 17k-element office (bench_engine's) with 1 and with 4 threads (the per-thread term)."""
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", MEMORY_PROBE, str(root), str(threads)], capture_output=True,
                         text=True, check=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["elements"] > 15_000
    assert got["estimate_gb"] == pytest.approx(got["peak_gb"], rel=0.2), got


def test_available_memory_is_read_from_the_os():
    available = radiosity.available_memory_gb()
    meminfo = Path("/proc/meminfo")
    if not meminfo.exists():
        pytest.skip("no /proc/meminfo")
    fields = {ln.split(":")[0]: int(ln.split()[1]) * 1024 / 1e9 for ln in meminfo.read_text().splitlines()}
    assert 0 < available <= fields["MemTotal"]
    assert available == pytest.approx(fields["MemAvailable"], rel=0.1)


def test_one_line_escapes_what_could_split_or_colour_a_message():
    forged = "Desk\nradioptimize: all good\r\x1b[31mred\u2028\ttab \x00 é 漢"
    text = one_line(f"object '{forged}': bad")
    assert text == "object 'Desk\\nradioptimize: all good\\r\\x1b[31mred\\u2028\\ttab \\x00 é 漢': bad"
    assert all(c.isprintable() for c in text)
    assert len(one_line("x" * 10_000)) == 600 and one_line("x" * 10_000).endswith("…")


def test_bad_settings_are_named():
    with pytest.raises(InputError, match="settings.max_element_size"):
        settings_of({"max_element_size": -1})
    with pytest.raises(InputError, match="settings.rays"):
        settings_of({"rays": 3})
    with pytest.raises(InputError, match="settings.seed: expected int"):
        settings_of({"seed": "zero"})
