"""Scale benchmark (issue 12): a deterministic artist-style office at ~10k, 200k and 1M triangles.

The office (20 × 14 × 3 m): 24 desk stations, each a desk (rounded-box top and legs), an instanced
chair (the same mesh moved and turned: seat, back, legs) and a subdivided prop (a UV sphere vase); a
two-tone tiled floor, walls and ceiling, an emissive LED strip along one wall, 24 ceiling point lights,
6 cos^n spots and 2 area lights. Only the modelling detail changes between sizes (bevel grid and sphere
resolution): the light mesh, and so the cost, should hardly change.

Each size runs in its own process (so peak memory is that size's own) and prints: triangles,
light-mesh elements, pieces and active sides, form-factor non-zeros, seconds per stage (wall and CPU),
measured peak RSS beside the engine's memory estimate, and the longest gap between progress reports
(the model's stages and, with ``--corners``, the corner colours').
With ``--corners`` also the corner colours' stage (sensors.corner_light, the colours the add-on writes on
every mesh); ``--sensors 10000,40000`` times work-plane sensors (engine/sensors.py) after the solve;
``--cycles 10k`` compares a Cycles DIFFUSE bake of the same scene at matched per-element noise (needs bpy):
two probe bakes at ``--cycles-samples`` (default 16) give Cycles' noise, and its time at the engine's noise
is scaled from them by noise ∝ 1/√samples (the line printed says so).

    python scripts/bench_scale.py [--sizes 10k,200k,1m] [--corners] [--sensors 10000,40000] [--cycles 10k]
                                  [--cycles-samples 16]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from radioptimization_addon.engine import shapes  # noqa: E402
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings, estimated_memory_gb  # noqa: E402
from radioptimization_addon.engine.scene import AreaLight, MeshObject, PointLight, Scene, SpotLight  # noqa: E402
from radioptimization_addon.engine.sensors import corner_light, evaluate_sensors  # noqa: E402

ROOM = (20.0, 14.0, 3.0)
# detail per size: (grid cells per rounded-box face side, sphere segments, floor tiles per metre)
DETAIL = {"10k": (0, 12, 1), "200k": (6, 64, 4), "1m": (13, 128, 5)}


def rounded_box(name, lo, hi, radius, cells, reflectance, transform=None) -> MeshObject:
    """A box with rounded edges (radius) from a cells × cells grid on each face, every grid vertex
    pushed out from the inner box: flat faces, bevelled edges and corners as an artist models them."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    g = np.linspace(0.0, 1.0, cells + 2)  # one extra ring so the bevel has its own faces
    verts, polys = [], []
    for axis in range(3):
        for side in (0, 1):
            a, b = (axis + 1) % 3, (axis + 2) % 3
            base = len(verts)
            for i in g:
                for j in g:
                    p = np.empty(3)
                    p[axis] = hi[axis] if side else lo[axis]
                    p[a] = lo[a] + i * (hi[a] - lo[a])
                    p[b] = lo[b] + j * (hi[b] - lo[b])
                    verts.append(p)
            m = len(g)
            for i in range(m - 1):
                for j in range(m - 1):
                    q = [base + i * m + j, base + (i + 1) * m + j, base + (i + 1) * m + j + 1, base + i * m + j + 1]
                    polys.append(q if side else q[::-1])
    verts = np.array(verts)
    inner_lo, inner_hi = lo + radius, hi - radius
    q = np.clip(verts, inner_lo, inner_hi)
    d = verts - q
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    verts = q + radius * d / np.maximum(norm, 1e-12)
    if transform is not None:
        verts = transform(verts)
    return MeshObject.from_polygons(name, verts, polys, reflectance)


def uv_sphere(name, center, radius, segments, reflectance) -> MeshObject:
    rings = segments // 2
    th = np.linspace(0, np.pi, rings + 1)
    ph = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    verts = np.array([[np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)] for t in th for p in ph])
    verts = np.asarray(center) + radius * verts * [1.0, 1.0, 1.6]
    polys = [[j * segments + i, j * segments + (i + 1) % segments, (j + 1) * segments + (i + 1) % segments,
              (j + 1) * segments + i] for j in range(rings) for i in range(segments)]
    return MeshObject.from_polygons(name, verts, polys, reflectance)


def tiled_floor(tiles_per_metre: int) -> MeshObject:
    """The floor as tiles of two tones (the per-face reflectance of a textured floor)."""
    sx, sy, _ = ROOM
    nx, ny = int(sx * tiles_per_metre), int(sy * tiles_per_metre)
    xs, ys = np.linspace(0, sx, nx + 1), np.linspace(0, sy, ny + 1)
    verts = np.array([[x, y, 0.0] for y in ys for x in xs])
    polys, refl = [], []
    for j in range(ny):
        for i in range(nx):
            a = j * (nx + 1) + i
            polys.append([a, a + 1, a + nx + 2, a + nx + 1])
            refl.append((0.45, 0.33, 0.22) if (i // max(1, tiles_per_metre) + j // max(1, tiles_per_metre)) % 2
                        else (0.35, 0.25, 0.17))
    return MeshObject.from_polygons("Floor", verts, polys, np.array(refl))


def office(size: str) -> Scene:
    cells, segments, tiles = DETAIL[size]
    sx, sy, sz = ROOM
    walls = [m for m in shapes.room_walls(ROOM, 0.7) if m.name != "Floor"]
    meshes = [tiled_floor(tiles), *walls]
    rng = np.random.default_rng(12)
    for k in range(24):
        cx, cy = 2.5 + (k % 6) * 3.0, 2.5 + (k // 6) * 3.0
        wood = (0.55, 0.4, 0.25)
        meshes.append(rounded_box(f"Desk {k:02d}", (cx - 0.8, cy - 0.4, 0.72), (cx + 0.8, cy + 0.4, 0.75), 0.01,
                                  cells, wood))
        for i, (dx, dy) in enumerate(((-0.75, -0.35), (0.75, -0.35), (-0.75, 0.35), (0.75, 0.35))):
            meshes.append(rounded_box(f"Desk {k:02d} Leg {i}", (cx + dx - 0.03, cy + dy - 0.03, 0.0),
                                      (cx + dx + 0.03, cy + dy + 0.03, 0.72), 0.008, cells, (0.2, 0.2, 0.2)))
        turn = rng.uniform(-0.4, 0.4)

        def place(v, cx=cx, cy=cy, turn=turn):  # the chair "instance": rotate about z, move under the desk
            c, s = np.cos(turn), np.sin(turn)
            out = v.copy()
            out[:, 0] = cx + c * v[:, 0] - s * v[:, 1]
            out[:, 1] = cy - 0.7 + s * v[:, 0] + c * v[:, 1]
            return out

        chair = (0.25, 0.3, 0.5)
        meshes.append(rounded_box(f"Chair {k:02d} Seat", (-0.25, -0.25, 0.42), (0.25, 0.25, 0.48), 0.02, cells,
                                  chair, place))
        meshes.append(rounded_box(f"Chair {k:02d} Back", (-0.25, -0.3, 0.5), (0.25, -0.25, 0.95), 0.015, cells,
                                  chair, place))
        for i, (dx, dy) in enumerate(((-0.2, -0.2), (0.2, -0.2), (-0.2, 0.2), (0.2, 0.2))):
            meshes.append(rounded_box(f"Chair {k:02d} Leg {i}", (dx - 0.015, dy - 0.015, 0.0),
                                      (dx + 0.015, dy + 0.015, 0.42), 0.005, cells, (0.15, 0.15, 0.15), place))
        meshes.append(uv_sphere(f"Vase {k:02d}", (cx + 0.5, cy + 0.15, 0.88), 0.08, segments, (0.7, 0.2, 0.15)))
    meshes.append(shapes.box("LED Strip", (2.0, sy - 0.06, 2.6), (18.0, sy - 0.01, 2.64), 0.5, emission=4.0))
    points = [PointLight(f"Lamp {i:02d}", (2.5 + (i % 6) * 3.0, 2.5 + (i // 6) * 3.0, 2.8), 60.0) for i in range(24)]
    spots = [SpotLight(f"Spot {i}", (1.0 + 3.6 * i, 0.6, 2.9), (0.0, 0.5, -1.0), flux=40.0, exponent=8.0)
             for i in range(6)]
    areas = [AreaLight(f"Panel {i}", [[x, 6.5, 2.98], [x, 7.5, 2.98], [x + 1.0, 7.5, 2.98], [x + 1.0, 6.5, 2.98]],
                       power=150.0) for i, x in enumerate((5.0, 14.0))]
    return Scene(meshes=meshes, point_lights=points, spot_lights=spots, area_lights=areas)


def run_one(size: str, corners: bool, seed: int = 0, radiance: bool = False, sensors: tuple = ()) -> dict:
    t0 = time.perf_counter()
    scene = office(size)
    t_build = time.perf_counter() - t0
    triangles = sum(len(m.triangles) for m in scene.meshes)
    settings = Settings(seed=seed)
    gap = {"s": 0.0, "between": ""}
    last = [time.perf_counter(), "start"]

    def progress(stage, fraction):
        now = time.perf_counter()
        where = f"{stage} {fraction:.2f}"
        if now - last[0] > gap["s"]:
            gap.update(s=now - last[0], between=f"{last[1]} -> {where}")
        last[:] = [now, where]

    t0, c0 = time.perf_counter(), time.process_time()
    corner_sensors = 0
    model = RadiosityModel(scene, settings, progress=progress)
    sol = model.solve()
    t1, c1 = time.perf_counter(), time.process_time()
    if corners:  # the Radiosity and Lighting colours of every mesh corner (point sensors, sensors.corner_light)
        light = corner_light(model, sol, progress=lambda f: progress("corner_colours", f))
        assert all(np.all(np.isfinite(v)) for v in light.radiance.values())
        corner_sensors = light.sensors
    model.seconds["corners"], model.cpu_seconds["corners"] = time.perf_counter() - t1, time.process_time() - c1
    total, cpu_total = time.perf_counter() - t0, time.process_time() - c0
    el = model.elements
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9  # KiB -> GB (10^9 B): the model's own peak
    sensor_seconds = {}
    for count in sensors:  # work-plane sensors at random points 0.76 m above the floor, facing up
        rng = np.random.default_rng(count)
        points = np.column_stack([rng.uniform(0.1, ROOM[0] - 0.1, count), rng.uniform(0.1, ROOM[1] - 0.1, count),
                                  np.full(count, 0.76)])
        t, c = time.perf_counter(), time.process_time()
        evaluate_sensors(model, points, np.tile([0.0, 0.0, 1.0], (count, 1)))
        sensor_seconds[count] = (round(time.perf_counter() - t, 2), round(time.process_time() - c, 2))
    return {
        "size": size, "triangles": triangles, "elements": el.count, "pieces": el.piece_count,
        "active_sides": model.n_active, "nnz": model.form_factor_nnz,
        "seconds": {**{k: round(v, 2) for k, v in model.seconds.items()}, "total": round(total, 2),
                    "scene_generation": round(t_build, 2)},
        "cpu_seconds": {**{k: round(v, 2) for k, v in model.cpu_seconds.items()},
                        "total": round(cpu_total, 2)},
        "rays_m": round(model.rays_cast / 1e6, 2), "corner_sensors": corner_sensors,
        "max_progress_gap_s": round(gap["s"], 2), "max_progress_gap_between": gap["between"],
        "peak_gb": round(peak, 2),
        "estimate_gb": round(estimated_memory_gb(el.count, settings, len(model.sources), el.piece_count), 2),
        "sensor_seconds": sensor_seconds,
        "element_radiance": (model.element_values(sol.radiosity) / np.pi).tolist() if radiance else None,
    }


def child(args: list[str]) -> dict:
    out = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(out.stderr.strip().splitlines()[-1] if out.stderr.strip() else str(out.returncode))
    return json.loads(out.stdout.strip().splitlines()[-1])


def cycles_ratio(size: str, probe: int = 16) -> str:
    """A Cycles DIFFUSE bake of the same office at matched per-element noise, as a time ratio: the
    engine's per-element noise from two seeds, Cycles' from two bakes at ``probe`` samples, Cycles'
    samples scaled to the engine's noise (noise ∝ 1/√samples) and its bake time with them (as
    scripts/bench_engine.py does; the bake runs on the light mesh's pieces)."""
    from bench_engine import relative_noise

    a, b = child(["--one", size, "--radiance"]), child(["--one", size, "--radiance", "--seed", "1"])
    engine_noise = relative_noise(a["element_radiance"], b["element_radiance"])
    code = (f"import sys, json; sys.path.insert(0, {str(ROOT)!r}); sys.path.insert(0, {str(ROOT / 'scripts')!r})\n"
            "from bench_scale import office; from bench_cycles_scene import bake_scene\n"
            "from radioptimization_addon.engine.radiosity import Settings\n"
            f"print(json.dumps(bake_scene(office({size!r}), Settings().max_element_size, {probe}, int(sys.argv[1]))))")
    bakes = []
    for seed in (1, 2):
        out = subprocess.run([sys.executable, "-c", code, str(seed)], capture_output=True, text=True, check=True)
        bakes.append(json.loads(out.stdout.strip().splitlines()[-1]))
    cycles_noise = relative_noise(bakes[0]["element_radiance"], bakes[1]["element_radiance"])
    matched = probe * (cycles_noise / engine_noise) ** 2
    bake_s = bakes[0]["bake_s"] * matched / probe
    return (f"Cycles at matched noise (scaled from {probe}-sample bakes by noise ∝ 1/√samples), {size} "
            f"({a['elements']:,} elements): engine per-element noise "
            f"{engine_noise:.2%} in {a['seconds']['total']:.1f} s; Cycles {cycles_noise:.2%} at {probe} samples "
            f"({bakes[0]['bake_s']:.1f} s) -> {matched:.0f} samples, ~{bake_s:.0f} s: "
            f"{bake_s / a['seconds']['total']:.0f}x the engine")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10k,200k,1m")
    ap.add_argument("--corners", action="store_true",
                    help="also evaluate the Radiosity and Lighting colours at every corner (point sensors)")
    ap.add_argument("--cycles", help="sizes to compare with a Cycles bake at matched noise (needs bpy), e.g. 10k")
    ap.add_argument("--cycles-samples", type=int, default=16,
                    help="samples of the two Cycles probe bakes; the matched-noise time is scaled from them by "
                         "noise ∝ 1/√samples (fewer samples: a faster, rougher figure at 200k and 1M)")
    ap.add_argument("--sensors", default="", help="work-plane sensor counts to time after the solve, e.g. 10000,40000")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--radiance", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        counts = tuple(int(c) for c in args.sensors.split(",") if c)
        print(json.dumps(run_one(args.one, args.corners, args.seed, args.radiance, counts)))
        return
    print(f"cores: {len(os.sched_getaffinity(0))}; seconds as wall/CPU (CPU: all threads of the process)")
    print("size   triangles  elements    pieces   active  F nnz(M)  meshing    direct     ff         solve     "
          "total       peak GB  est GB")
    for size in args.sizes.split(","):
        cmd = [sys.executable, __file__, "--one", size, "--sensors", args.sensors]
        out = subprocess.run(cmd + (["--corners"] if args.corners else []), capture_output=True, text=True)
        if out.returncode:
            print(size, "failed:", out.stderr.strip().splitlines()[-1] if out.stderr.strip() else out.returncode)
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        s, c = r["seconds"], r["cpu_seconds"]
        cells = " ".join(f"{s.get(k, 0):5.1f}/{c.get(k, 0):<4.1f}" for k in ("meshing", "direct", "form_factors",
                                                                               "solve", "total"))
        print(f"{r['size']:5s} {r['triangles']:10,d} {r['elements']:9,d} {r['pieces']:9,d} {r['active_sides']:8,d} "
              f"{r['nnz'] / 1e6:8.1f}  {cells} {r['peak_gb']:7.2f} {r['estimate_gb']:7.2f}", flush=True)
        print(f"      rays {r['rays_m']:.1f} M; longest gap between progress reports {r['max_progress_gap_s']} s "
              f"({r['max_progress_gap_between']})", flush=True)
        if args.corners:
            print(f"      corner colours ({r['corner_sensors']:,} sensors): {s['corners']:.1f} s wall, "
                  f"{c['corners']:.1f} s CPU", flush=True)
        for count, (wall, cpu) in r["sensor_seconds"].items():
            print(f"      {int(count):,} work-plane sensors: {wall:.1f} s wall, {cpu:.1f} s CPU", flush=True)
    for size in (args.cycles.split(",") if args.cycles else []):
        print(cycles_ratio(size, args.cycles_samples), flush=True)


if __name__ == "__main__":
    main()
