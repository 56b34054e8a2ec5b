"""The engine's outgoing radiance B/π against a Cycles DIFFUSE bake (direct + indirect + colour) to colour
attributes of the same scene: within 5% per object (average over its corners) and 10% median per vertex.

Scene 1: a room with coloured walls and a table, lit by a point light and a (Blender-cone) spot light.
Scene 2: the same room lit only by an emissive mesh panel.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bpy  # noqa: E402
import cycles_bake as cb  # noqa: E402
from addon_scenes import grid_quad, room_quads  # noqa: E402

from radioptimization_addon.blender.extract import extract_scene  # noqa: E402
from radioptimization_addon.engine.photometry import luminance  # noqa: E402
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings  # noqa: E402
from radioptimization_addon.engine.sensors import corner_light  # noqa: E402

ROOM = (3.0, 4.0, 2.7)
# Cycles bakes of whole rooms at many samples: run on the 3.13 line only (pyproject.toml, lines).
pytestmark = pytest.mark.cycles_rooms

SAMPLES = 128  # point/spot scene; the emissive scene needs more for the bake noise to settle


def build_room(cuts=8):
    white = cb.diffuse_material("White", (0.7, 0.7, 0.7))
    red = cb.diffuse_material("Red", (0.7, 0.12, 0.1))
    green = cb.diffuse_material("Green", (0.15, 0.6, 0.2))
    wood = cb.diffuse_material("Wood", (0.5, 0.35, 0.2))
    objs = room_quads(ROOM, cuts, white, west=red, east=green)
    # table top (a box would hide its inside; a thick top is enough here)
    top = cb.make_mesh_object(
        "Table",
        [(1.0, 1.5, 0.70), (2.0, 1.5, 0.70), (2.0, 2.5, 0.70), (1.0, 2.5, 0.70),
         (1.0, 1.5, 0.75), (2.0, 1.5, 0.75), (2.0, 2.5, 0.75), (1.0, 2.5, 0.75)],
        [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)],
        wood,
    )
    return objs + [top]


def compare(objs, settings: Settings, samples=SAMPLES, written=False, corner_samples=0):
    """{object: (object error, median vertex error)} of the engine's corner radiance against a Cycles bake
    at ``samples``. ``written``: the values the add-on writes (point sensors at the corners,
    ``corner_light``) instead of the light-mesh elements interpolated to the corners. ``corner_samples``:
    an object with few corners is baked at more samples, so that corners × samples reaches it (Cycles
    seeds its noise per vertex: a 6-quad box's mean over its 8 vertices is noisy at 128 samples)."""
    groups = {}
    for ob in objs:
        n = max(int(corner_samples // max(len(ob.data.loops), 1)), samples)
        groups.setdefault(1 << (n - 1).bit_length(), []).append(ob)  # a power of two
    baked = {}
    for count, group in groups.items():
        baked.update(cb.bake_diffuse(group, samples=count))
    scene, _ = extract_scene(bpy.context)
    model = RadiosityModel(scene, settings)
    solution = model.solve()
    corners = corner_light(model, solution).radiance if written else model.corner_radiance(solution)
    report = {}
    for ob in objs:
        eng = luminance(corners[ob.name])
        cyc = luminance(baked[ob.name])
        obj_err = abs(eng.mean() - cyc.mean()) / cyc.mean()
        lit = cyc > 0.05 * cyc.max()
        vert_err = float(np.median(np.abs(eng[lit] - cyc[lit]) / cyc[lit]))
        report[ob.name] = (obj_err, vert_err)
    return report


configure_bounces = cb.configure_bounces


def assert_agrees(report):
    bad = {k: v for k, v in report.items() if v[0] > 0.05 or v[1] > 0.10}
    assert not bad, f"(object error, median vertex error) beyond 5% / 10%: {bad}; all: {report}"


def test_point_and_spot_lights_coloured_walls():
    cb.reset_scene()
    objs = build_room()
    cb.add_light("Lamp", "POINT", (1.5, 2.0, 2.3), 200.0)
    spot = cb.add_light("Spot", "SPOT", (0.3, 0.3, 2.4), 300.0, spot_size=np.radians(50), spot_blend=0.3)
    spot.rotation_euler = (np.radians(50), 0.0, np.radians(-35))
    configure_bounces()
    report = compare(objs, Settings(max_element_size=0.2, rays_per_side=256))
    assert_agrees(report)


def test_emissive_mesh_panel():
    cb.reset_scene()
    objs = build_room()
    cb.make_mesh_object(
        "Panel", [(1.2, 1.7, 2.3), (1.8, 1.7, 2.3), (1.8, 2.3, 2.3), (1.2, 2.3, 2.3)], [(0, 3, 2, 1)],
        cb.emission_material("Glow", strength=20.0, color=(1.0, 0.9, 0.8)),
    )
    configure_bounces()
    # Cycles' per-vertex noise at 128 samples is ~8% here (measured); at 512 it is ~3%.
    report = compare(objs, Settings(max_element_size=0.2, rays_per_side=256, area_samples=64), samples=512)
    assert_agrees(report)


def test_point_light_radius_soft_falloff():
    """A point light of radius 0.3 m, 0.6 m above a floor: Cycles dims it by d²/(d²+r²) (20% below the
    light); the engine must predict the same direct light."""
    cb.reset_scene()
    floor = grid_quad("Floor", (-1, -1, 0), (2, 0, 0), (0, 2, 0), 10, cb.diffuse_material("W", (0.8, 0.8, 0.8)))
    lamp = cb.add_light("Lamp", "POINT", (0.0, 0.0, 0.6), 100.0)
    lamp.data.shadow_soft_size = 0.3
    baked = cb.bake_diffuse([floor], samples=64)["Floor"]
    scene, _ = extract_scene(bpy.context)
    assert scene.point_lights[0].radius == pytest.approx(0.3)
    model = RadiosityModel(scene, Settings(max_element_size=0.05, rays_per_side=16, direct_samples=1))
    eng = model.corner_radiance(model.solve())["Floor"]
    pos = cb.corner_positions(floor)
    centre = np.linalg.norm(pos[:, :2], axis=1) < 0.5
    ratio = luminance(eng[centre]).mean() / luminance(baked[centre]).mean()
    assert ratio == pytest.approx(1.0, abs=0.02)


def uv_sphere(name, center, radius, segments, material):
    """A UV sphere of segments × segments/2 quads (a high-poly prop: 128 segments -> 16k triangles)."""
    rings = segments // 2
    verts = [(center[0] + radius * np.sin(t) * np.cos(p), center[1] + radius * np.sin(t) * np.sin(p),
              center[2] + radius * np.cos(t))
             for t in np.linspace(0, np.pi, rings + 1) for p in np.linspace(0, 2 * np.pi, segments, endpoint=False)]
    faces = [((j + 1) * segments + i, (j + 1) * segments + (i + 1) % segments, j * segments + (i + 1) % segments,
              j * segments + i) for j in range(rings) for i in range(segments)]  # outward normals
    return cb.make_mesh_object(name, verts, faces, material)


def test_furnished_room_with_led_strip_textured_floor_and_high_poly_props():
    """Issue 12: an artist's room (a two-tone textured floor, a desk, a 16k-triangle sphere and a
    smaller vase, a 2.4 m emissive LED strip touching the wall, three lamps) within 5% of Cycles per
    object, for the colours the add-on writes (point sensors at the corners).

    What it measured before the fixes (engine / Cycles, per-object mean): the floor 1.16 — Cycles blends
    an 8-bit sRGB texture's stored values before decoding, so on this checker it reflects 10% less than
    the mean of the decoded texels the engine used (the texture is now sampled per triangle and corner
    as Cycles does); the desk 1.08 interpolated from elements and, through its top's indirect light
    mixing in the dark inside of the box (its underside's back side), 31% low on the top against a
    1024-sample bake of a cut copy. The desk has 24 corners on 8 vertices and Cycles seeds its noise per
    vertex: at 128 samples its mean read 7.5% under the same bake at 2048 samples, so small objects
    are baked at more samples here (``corner_samples``)."""
    cb.reset_scene()
    white = cb.diffuse_material("White", (0.7, 0.7, 0.7))
    objs = room_quads(ROOM, 8, white)
    floor = objs[0]
    tiles = np.ones((8, 8, 4))
    checker = (np.add.outer(np.arange(8), np.arange(8)) % 2).astype(bool)
    tiles[..., :3] = np.where(checker[..., None], (0.55, 0.42, 0.3), (0.3, 0.22, 0.15))
    floor.data.materials.clear()
    floor.data.materials.append(cb.image_diffuse_material("Tiles", cb.make_image("Tiles", tiles)))
    uv = floor.data.uv_layers.new(name="UVMap")  # the image spread once over the floor: its mean is the albedo
    corners = np.array([floor.data.vertices[i].co[:2] for i in (loop.vertex_index for loop in floor.data.loops)])
    uv.data.foreach_set("uv", (corners / np.array(ROOM[:2])).astype(np.float32).ravel())
    desk = cb.make_mesh_object(
        "Desk",
        [(0.8, 1.2, 0.70), (2.2, 1.2, 0.70), (2.2, 2.0, 0.70), (0.8, 2.0, 0.70),
         (0.8, 1.2, 0.75), (2.2, 1.2, 0.75), (2.2, 2.0, 0.75), (0.8, 2.0, 0.75)],
        [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)],
        cb.diffuse_material("Wood", (0.5, 0.35, 0.2)),
    )
    sphere = uv_sphere("Sphere", (2.2, 2.9, 0.35), 0.35, 128, cb.diffuse_material("Red", (0.7, 0.15, 0.1)))
    vase = uv_sphere("Vase", (1.2, 1.6, 0.88), 0.12, 64, cb.diffuse_material("Blue", (0.2, 0.3, 0.6)))
    x0, x1, y0, y1, z0, z1 = 0.3, 2.7, ROOM[1] - 0.03, ROOM[1], 2.3, 2.33  # touching the north wall
    cb.make_mesh_object(
        "LED Strip",
        [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0), (x0, y0, z1), (x1, y0, z1), (x1, y1, z1),
         (x0, y1, z1)],
        [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)],
        cb.emission_material("Glow", strength=30.0, color=(1.0, 0.9, 0.8)),
    )
    cb.add_light("Lamp A", "POINT", (0.8, 0.8, 2.3), 80.0)
    cb.add_light("Lamp B", "POINT", (2.2, 2.6, 2.3), 80.0, color=(1.0, 0.85, 0.7))
    cb.add_light("Lamp C", "POINT", (1.5, 3.3, 1.6), 40.0)
    configure_bounces()
    # per-object averages over thousands of corners: 128 samples keep Cycles' noise well under 1% there
    report = compare([*objs, desk, sphere, vase], Settings(max_element_size=0.2, rays_per_side=256,
                                                           area_samples=64), samples=128, written=True,
                     corner_samples=1 << 16)
    bad = {k: v for k, v in report.items() if v[0] > 0.05}
    assert not bad, f"(object error, median vertex error) beyond 5% per object: {bad}; all: {report}"
