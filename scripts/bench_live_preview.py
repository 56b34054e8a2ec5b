"""Benchmark the live preview: how long one update of the ``Radiosity`` colours takes when only light
powers change (influence factors of the cached baseline, no solve), at about 20k elements.

    python scripts/bench_live_preview.py [--elements 20000] [--updates 50]

Prints the scene size and the time per update: the preview's own work (recombining per-source corner
colours and writing the attributes) and the full round trip through Blender's depsgraph update
handler. Target: <= 30 ms per update.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import radioptimization_addon  # noqa: E402
from radioptimization_addon.blender import live_preview  # noqa: E402
from radioptimization_addon.blender.session import SESSION  # noqa: E402


def grid(name, origin, u, v, nu, nv, material):
    o, u, v = (np.asarray(x, float) for x in (origin, u, v))
    a, b = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1))
    verts = o + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
    j, i = np.meshgrid(np.arange(nv), np.arange(nu), indexing="ij")
    k = (j * (nu + 1) + i).reshape(-1)
    faces = np.stack([k, k + 1, k + nu + 2, k + nu + 1], axis=1)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts.tolist(), [], faces.tolist())
    mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def material(name, color):
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = (*color, 1.0)
    if mat.node_tree is not None:
        bsdf = next((n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"), None)
        if bsdf is not None:
            bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    return mat


def light(name, kind, location, power, rotation=(0.0, 0.0, 0.0), **props):
    data = bpy.data.lights.new(name, kind)
    data.energy = power
    data.shadow_soft_size = 0.0
    for k, val in props.items():
        setattr(data, k, val)
    obj = bpy.data.objects.new(name, data)
    obj.location, obj.rotation_euler = location, rotation
    bpy.context.scene.collection.objects.link(obj)
    return obj


def build(target_elements: int):
    """A 6 × 5 × 3 m room, a table and three lights, meshed so that faces ≈ elements."""
    sx, sy, sz = 6.0, 5.0, 3.0
    area = 2 * sx * sy + 2 * (sx + sy) * sz + 2.0
    h = math.sqrt(2 * area / target_elements)  # two triangle elements per quad face of side h
    white, red, wood = material("White", (0.7, 0.7, 0.7)), material("Red", (0.7, 0.15, 0.1)), material(
        "Wood", (0.5, 0.35, 0.2))

    def n(length):
        return max(1, round(length / h))

    grid("Floor", (0, 0, 0), (sx, 0, 0), (0, sy, 0), n(sx), n(sy), white)
    grid("Ceiling", (0, 0, sz), (0, sy, 0), (sx, 0, 0), n(sy), n(sx), white)
    grid("South", (0, 0, 0), (0, 0, sz), (sx, 0, 0), n(sz), n(sx), white)
    grid("North", (0, sy, 0), (sx, 0, 0), (0, 0, sz), n(sx), n(sz), white)
    grid("West", (0, 0, 0), (0, sy, 0), (0, 0, sz), n(sy), n(sz), red)
    grid("East", (sx, 0, 0), (0, 0, sz), (0, sy, 0), n(sz), n(sy), white)
    grid("Table", (2.5, 2.0, 0.75), (1.0, 0, 0), (0, 1.0, 0), n(1.0), n(1.0), wood)
    grid("TableBottom", (2.5, 2.0, 0.74), (0, 1.0, 0), (1.0, 0, 0), n(1.0), n(1.0), wood)
    lamps = [
        light("Lamp", "POINT", (3.0, 2.5, 2.6), 300.0),
        light("Spot", "SPOT", (0.5, 0.5, 2.8), 500.0, (math.radians(45), 0, math.radians(-45)),
              spot_size=math.radians(60)),
        light("Panel", "AREA", (4.5, 3.5, 2.95), 200.0, size=0.6),
    ]
    return h, lamps


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--elements", type=int, default=20000)
    ap.add_argument("--updates", type=int, default=50)
    args = ap.parse_args(argv)

    bpy.ops.wm.read_factory_settings(use_empty=True)
    radioptimization_addon.register()
    try:
        h, lamps = build(args.elements)
        scene = bpy.context.scene
        scene.radiopt.max_element_size = h * 1.5  # each quad's two triangles stay single elements
        scene.radiopt.rays_per_side = 16  # the benchmark is about the update, not the form factors
        scene.radiopt.use_attribute_colors = False
        t0 = time.perf_counter()
        assert bpy.ops.radiopt.compute_baseline() == {"FINISHED"}
        baseline = time.perf_counter() - t0
        entry = SESSION.cached(scene)
        corners = sum(c.shape[1] for c in entry.basis.corner.values())
        print(f"elements {entry.model.elements.count:,}, corners {corners:,}, sources {len(entry.model.sources)}, "
              f"baseline {baseline:.2f} s (incl. influence factors)")

        rng = np.random.default_rng(0)
        own, round_trip = [], []
        for _ in range(args.updates):
            for lamp in lamps:
                lamp.data.energy = float(rng.uniform(50, 800))
            t = time.perf_counter()
            assert live_preview.update(scene)
            own.append(time.perf_counter() - t)
        for _ in range(args.updates):
            lamps[0].data.energy = float(rng.uniform(50, 800))
            t = time.perf_counter()
            bpy.context.view_layer.update()  # depsgraph_update_post -> live preview (immediate in background)
            round_trip.append(time.perf_counter() - t)
        own_ms = 1000 * np.median(own)
        trip_ms = 1000 * np.median(round_trip)
        print(f"live preview update: {own_ms:.2f} ms median ({1000 * np.max(own):.2f} ms max) per update")
        print(f"through the depsgraph handler: {trip_ms:.2f} ms median per update")
        print(f"target <= 30 ms: {'met' if max(own_ms, trip_ms) <= 30 else 'NOT met'}")
    finally:
        SESSION.forget()
        radioptimization_addon.unregister()


if __name__ == "__main__":
    main()
