"""Progress that moves while the model is built and its colours are gathered (issue 12): meshing, ray
setup, direct light, form factors and the corner colours (sensors.corner_light) each report fractions
often, by work, not only at their end.

Measured by work, not by the clock (a clock-timed test is flaky on a loaded machine): the rays cast
between two reports stay below a bound that costs well under 2 s on this project's slowest measured
throughput, and each stage's fractions rise monotonically to 1 in many steps.
"""

import numpy as np

from radioptimization_addon.engine import shapes
from radioptimization_addon.engine.progress import StudyProgress
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings
from radioptimization_addon.engine.scene import AreaLight, MeshObject, PointLight, Scene, SpotLight
from radioptimization_addon.engine.sensors import corner_light

# ~2.6 M rays/s per core measured on scripts/bench_scale.py's office (README): a report at least every
# 1.2 M rays keeps a gap under ~1 s of ray casting on 2 cores (the rest of 2 s for the numpy around it).
MAX_RAYS_BETWEEN_REPORTS = 1_200_000
# The test runs the same mechanism 8× smaller (chunks and bound alike), so that a small scene has many
# chunks and a stage that reported only at its end would fail. Point and spot lights report once per
# light: direct_samples rays per element, at most 4 × 250,000 (max_elements) = 1 M rays.
SCALE = 8


def grid(name, lo, hi, z, cells) -> MeshObject:
    """A horizontal grid of cells × cells quads (a finely modelled floor: many corners to colour)."""
    a = np.linspace(0.0, 1.0, cells + 1)
    x, y = np.meshgrid(lo[0] + a * (hi[0] - lo[0]), lo[1] + a * (hi[1] - lo[1]), indexing="ij")
    verts = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, z)])
    polys = [[i * (cells + 1) + j, (i + 1) * (cells + 1) + j, (i + 1) * (cells + 1) + j + 1, i * (cells + 1) + j + 1]
             for i in range(cells) for j in range(cells)]
    return MeshObject.from_polygons(name, verts, polys, 0.4)


def scene() -> Scene:
    meshes = shapes.room_walls((8.0, 6.0, 3.0), 0.6)
    meshes.append(grid("Rug", (2.0, 1.0), (6.0, 5.0), 0.01, 120))
    for k in range(4):
        x = 1.0 + 1.8 * k
        meshes.append(shapes.box(f"Desk {k}", (x, 2.0, 0.0), (x + 1.2, 2.8, 0.75), 0.5))
    meshes.append(shapes.box("Strip", (1.0, 5.9, 2.5), (7.0, 5.95, 2.55), 0.5, emission=3.0))
    return Scene(
        meshes=meshes,
        point_lights=[PointLight(f"Lamp {i}", (1.5 + 2.5 * i, 3.0, 2.8), 80.0) for i in range(3)],
        spot_lights=[SpotLight("Spot", (4.0, 1.0, 2.9), (0.0, 0.4, -1.0), flux=50.0, exponent=6.0)],
        area_lights=[AreaLight("Panel", [[3, 3, 2.98], [3, 4, 2.98], [4, 4, 2.98], [4, 3, 2.98]], power=100.0)],
    )


def test_every_build_stage_reports_often_by_work(monkeypatch):
    import radioptimization_addon.engine.form_factors as form_factors
    import radioptimization_addon.engine.lights as lights
    import radioptimization_addon.engine.radiosity as radiosity

    monkeypatch.setattr(form_factors, "RAYS_PER_CHUNK", form_factors.RAYS_PER_CHUNK // SCALE)
    monkeypatch.setattr(lights, "DIRECT_PAIRS_PER_CHUNK", lights.DIRECT_PAIRS_PER_CHUNK // SCALE)
    bound = MAX_RAYS_BETWEEN_REPORTS // SCALE
    casters, reports = [], []

    class Recording(radiosity.RayCaster):  # the model's caster, so that each report reads the rays cast
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            casters.append(self)

    monkeypatch.setattr(radiosity, "RayCaster", Recording)
    model = RadiosityModel(scene(), Settings(max_element_size=0.25, rays_per_side=128, area_samples=32),
                           progress=lambda stage, f: reports.append((stage, f, casters[0].rays_cast if casters else 0)))
    assert len(casters) == 1 and model.rays_cast > 15 * bound
    assert Settings().direct_samples * Settings().max_elements <= MAX_RAYS_BETWEEN_REPORTS
    stages = [r[0] for r in reports]
    assert set(stages) == {"meshing", "ray_setup", "direct_light", "form_factors"}
    rays = np.array([r[2] for r in reports])
    gaps = np.diff(np.concatenate([[0], rays, [model.rays_cast]]))
    # rays are counted when a chunk starts casting: a report may come after the next chunks on the other
    # threads have started (one chunk per thread in flight)
    in_flight = casters[0].threads * form_factors.RAYS_PER_CHUNK
    assert gaps.max() <= bound + in_flight, (gaps.max(), bound, in_flight)
    for stage in set(stages):
        f = np.array([r[1] for r in reports if r[0] == stage])
        assert np.all(np.diff(f) >= 0) and f[-1] == 1.0, stage
        # ray setup is one Embree build (its start and end: ~1 s at a million triangles)
        assert len(f) >= (2 if stage == "ray_setup" else 5), (stage, len(f))
    # the bar of a baseline study: monotone over the whole build, in small steps, full at the end
    bar = StudyProgress(optimizing=False)
    fractions = [bar.build(stage, f).fraction for stage, f, _ in reports]
    assert np.all(np.diff(fractions) >= 0) and fractions[-1] >= 0.99
    assert max(np.diff(fractions)) < 0.2


def test_corner_colours_report_often_by_work(monkeypatch):
    """The corner colours' stage (every mesh corner's direct light, exact at the point) reports after
    each chunk of sensors; a stage that reported only at its end, or in chunks of far more rays, fails."""
    import radioptimization_addon.engine.sensors as sensors

    model = RadiosityModel(scene(), Settings(max_element_size=0.25, rays_per_side=32, area_samples=32))
    monkeypatch.setattr(sensors, "CORNER_POINTS_PER_CHUNK", sensors.CORNER_POINTS_PER_CHUNK // SCALE)
    # the most rays one chunk of sensors can cast: a shadow ray per lamp, both probes and the penumbra's
    # rays per area source (area lights and emissive meshes)
    areas = len(model.scene.area_lights) + sum(1 for m in model.scene.meshes if m.is_emissive)
    lamps = len(model.scene.point_lights) + len(model.scene.spot_lights)
    per_chunk = sensors.CORNER_POINTS_PER_CHUNK * (lamps + areas * (2 * sensors.PROBE_SAMPLES + 32))
    assert per_chunk <= MAX_RAYS_BETWEEN_REPORTS // SCALE
    start, reports = model.rays_cast, []
    light = corner_light(model, model.solve(), progress=lambda f: reports.append((f, model.caster.rays_cast)))
    assert light.sensors > 8 * sensors.CORNER_POINTS_PER_CHUNK  # many chunks
    f = np.array([r[0] for r in reports])
    assert np.all(np.diff(f) >= 0) and f[-1] == 1.0 and len(f) >= 10
    rays = np.array([start] + [r[1] for r in reports])
    assert rays[-1] - rays[0] > 5 * per_chunk
    assert np.diff(rays).max() <= per_chunk * model.caster.threads, (np.diff(rays).max(), per_chunk)
