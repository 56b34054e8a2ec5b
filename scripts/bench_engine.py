"""Radiosity engine benchmark: synthetic offices of about 2k, 20k and 100k elements.

    python scripts/bench_engine.py [--sizes 2000 20000 100000] [--no-cycles]

For each size it prints elements, active sides, rays cast and rays per second, the seconds for meshing,
form factors, direct light and solve, and the peak memory of a fresh process beside the memory guard's
estimate. With the bpy module it also times a Cycles vertex-colour bake (DIFFUSE) of the same scene at
matched noise: the per-vertex noise of both is measured from two seeds, and Cycles' sample count is
scaled (noise ∝ 1/√samples) to match the engine's (both per element: the bake runs on a mesh of the
engine's own elements, and an element's value is the mean of its corners); the ratio says how much
longer a user would wait with the bake.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as scripts/radioptimize.py: before numpy loads
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from radioptimization_addon.engine import shapes  # noqa: E402
from radioptimization_addon.engine.meshing import estimate_elements, estimate_light_mesh  # noqa: E402
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings, estimated_memory_gb  # noqa: E402
from radioptimization_addon.engine.scene import PointLight, Scene, SpotLight  # noqa: E402


def office(size_scale: float = 1.0) -> Scene:
    """A 12 × 8 × 3 m office: walls, 6 desks (boxes), 12 ceiling lamps and 2 spots."""
    meshes = shapes.room_walls((12.0, 8.0, 3.0), 0.6)
    for r, y in enumerate((2.0, 5.5)):
        for c, x in enumerate((2.5, 6.0, 9.5)):
            meshes.append(shapes.box(f"Desk {r}{c}", (x - 0.8, y - 0.4, 0.72), (x + 0.8, y + 0.4, 0.75), 0.5))
    lamps = [PointLight(f"Lamp {i}", (x, y, 2.8), 80.0) for i, (x, y) in
             enumerate((x, y) for y in (2.0, 4.0, 6.0) for x in (2.0, 4.7, 7.3, 10.0))]
    spots = [SpotLight("Spot A", (0.5, 4.0, 2.8), (1, 0, -1), flux=100.0, exponent=8.0),
             SpotLight("Spot B", (11.5, 4.0, 2.8), (-1, 0, -1), flux=100.0, exponent=8.0)]
    return Scene(meshes=meshes, point_lights=lamps, spot_lights=spots)


def element_size_for(scene: Scene, target: int) -> float:
    lo, hi = 0.01, 5.0
    for _ in range(40):
        mid = np.sqrt(lo * hi)
        if estimate_elements(scene, mid) > target:
            lo = mid
        else:
            hi = mid
    return hi


def run_engine(target: int, seed: int = 0) -> dict:
    scene = office()
    size = element_size_for(scene, target)
    settings = Settings(max_element_size=size, seed=seed, max_elements=10**7)
    # The memory guard's estimate (engine/radiosity.py): the process's peak, its base included.
    elements, pieces = estimate_light_mesh(scene, size)
    estimate_gb = estimated_memory_gb(elements, settings, len(scene.lights), pieces)
    t0 = time.perf_counter()
    model = RadiosityModel(scene, settings)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    sol = model.solve()
    solve = time.perf_counter() - t0
    element_radiance = model.element_values(sol.radiosity) / np.pi
    ff = model.seconds["form_factors"]
    return {
        "target": target,
        "elements": model.elements.count,
        "active_sides": model.n_active,
        "max_element_size_m": round(size, 4),
        "rays": model.rays_cast,
        "rays_per_s": model.rays_cast / (ff + model.seconds["direct"]),
        "meshing_s": model.seconds["meshing"],
        "form_factors_s": ff,
        "direct_s": model.seconds["direct"],
        "solve_s": solve,
        "solve_iterations": sol.info.iterations,
        "total_s": build + solve,
        "ff_nnz": model.form_factor_nnz,
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9,  # KiB -> 10^9 B
        "estimated_gb": estimate_gb,
        "element_radiance": element_radiance.tolist() if target <= 5000 else None,
    }


def relative_noise(a, b) -> float:
    """Median per-element relative difference of two independent estimates, divided by √2 (one run's)."""
    x, y = np.asarray(a).mean(axis=1), np.asarray(b).mean(axis=1)
    ok = (x + y) > 1e-3 * max(x.max(), y.max())
    return float(np.median(np.abs(x - y)[ok] / (0.5 * (x + y)[ok])) / np.sqrt(2))


def cycles_bake(target: int, samples: int, seed: int) -> dict:
    """Bake the same office with Cycles (in a subprocess with the bpy module)."""
    code = f"""
import sys, json, time
sys.path.insert(0, {str(ROOT)!r})
sys.path.insert(0, {str(ROOT / 'scripts')!r})
from bench_engine import office, element_size_for
from bench_cycles_scene import bake_scene
scene = office()
print(json.dumps(bake_scene(scene, element_size_for(scene, {target}), {samples}, {seed})))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[2000, 20000, 100000])
    ap.add_argument("--no-cycles", action="store_true")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(run_engine(args.child, args.seed)))
        return
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"cores: {cores}")
    print(f"{'elements':>9} {'sides':>7} {'rays':>10} {'Mrays/s':>8} {'mesh s':>7} {'ff s':>6} {'direct s':>8} "
          f"{'solve s':>7} {'iters':>5} {'total s':>7} {'peak GB':>7} {'est. GB':>7}")
    results = {}
    for target in args.sizes:
        out = subprocess.run([sys.executable, __file__, "--child", str(target)], capture_output=True, text=True,
                             check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        results[target] = r
        print(f"{r['elements']:>9} {r['active_sides']:>7} {r['rays']:>10} {r['rays_per_s'] / 1e6:>8.1f} "
              f"{r['meshing_s']:>7.2f} {r['form_factors_s']:>6.2f} {r['direct_s']:>8.2f} {r['solve_s']:>7.2f} "
              f"{r['solve_iterations']:>5} {r['total_s']:>7.2f} {r['peak_rss_gb']:>7.2f} {r['estimated_gb']:>7.2f}",
              flush=True)
    if args.no_cycles:
        return
    try:
        import bpy  # noqa: F401
    except ImportError:
        print("(no bpy module: Cycles comparison skipped)")
        return
    target = min(args.sizes)
    a = results[target]
    b = json.loads(subprocess.run([sys.executable, __file__, "--child", str(target), "--seed", "1"],
                                  capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1])
    engine_noise = relative_noise(a["element_radiance"], b["element_radiance"])
    probe = 16
    c1, c2 = cycles_bake(target, probe, 1), cycles_bake(target, probe, 2)
    cycles_noise = relative_noise(c1["element_radiance"], c2["element_radiance"])
    matched = probe * (cycles_noise / engine_noise) ** 2
    bake_s = c1["bake_s"] * matched / probe
    print(f"\nCycles bake at matched noise, {a['elements']} elements: engine per-element noise {engine_noise:.2%}, "
          f"Cycles {cycles_noise:.2%} at {probe} samples -> {matched:.0f} samples, ~{bake_s:.1f} s "
          f"(measured {c1['bake_s']:.2f} s at {probe}); engine total {a['total_s']:.2f} s; "
          f"ratio bake/engine {bake_s / a['total_s']:.1f}x")


if __name__ == "__main__":
    main()
