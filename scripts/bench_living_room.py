"""Living-room benchmark (issue 12): a deterministic artist-style living room, its baseline and the cost
of one optimizer evaluation.

The room (7 × 5 × 2.7 m): a rounded-box sofa and armchair, a coffee table, a TV unit with an emissive LED
strip behind it (3 m, 3 cm), a bookshelf of 60 books, high-poly props (vases and bowls, 64–128-segment UV
spheres), a two-tone tiled floor (per-face reflectance: a textured floor) under a rug, 12 ceiling
downlights, 4 cos^n wall washers and a ceiling area panel. Props' bevel grids make it ~200k triangles.

Prints: triangles, light-mesh elements, active sides, seconds per stage (wall and CPU), peak memory and
the estimate, then one optimizer evaluation (objective + adjoint gradient, warm as inside an
optimization: the median over 10 nearby points) with 16 free lamp powers, the wall washers' directions
and two wall reflectances, a 300 lx minimum on the coffee table and the sofa seat: once with the solves
at the model's tolerance, once at the optimizers' own (forward 1e-5 as in L-BFGS-B's first round,
adjoint 1e-3: what an optimization's evaluations cost). With ``--optimizer-run ITERATIONS``, then one
real L-BFGS-B start on that problem (``optimize(problem, method="lbfgsb", max_iterations=ITERATIONS,
workers=1)``) and its seconds per evaluation (gradients included).

    python scripts/bench_living_room.py [--element-size 0.25] [--detail 6] [--refine-error 0.02]
        [--optimizer-run 40]

With ``--refine-error`` (settings.refine_error) the baseline refines the light mesh and prints, per
light mesh of the refinement, its elements, estimated interpolation error (largest over the objects)
and the seconds of its build and of its solve and error estimate.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from bench_scale import rounded_box, uv_sphere  # noqa: E402

from radioptimization_addon.engine import shapes  # noqa: E402
from radioptimization_addon.engine.optimize import build_problem  # noqa: E402
from radioptimization_addon.engine.optimize.multistart import OPTIMIZER_ADJOINT_TOLERANCE, optimize  # noqa: E402
from radioptimization_addon.engine.optimize.penalty import FORWARD_TOLERANCE_FACTOR  # noqa: E402
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings, estimated_memory_gb  # noqa: E402
from radioptimization_addon.engine.scene import AreaLight, MeshObject, PointLight, Scene, SpotLight  # noqa: E402
from radioptimization_addon.engine.spec import parse_sections  # noqa: E402

ROOM = (7.0, 5.0, 2.7)


def tiles(name, lo, hi, z, per_metre, tones) -> MeshObject:
    """A horizontal rectangle of square tiles in two tones (per-face reflectance)."""
    nx, ny = int((hi[0] - lo[0]) * per_metre), int((hi[1] - lo[1]) * per_metre)
    xs, ys = np.linspace(lo[0], hi[0], nx + 1), np.linspace(lo[1], hi[1], ny + 1)
    verts = np.array([[x, y, z] for y in ys for x in xs])
    polys = [[j * (nx + 1) + i, j * (nx + 1) + i + 1, (j + 1) * (nx + 1) + i + 1, (j + 1) * (nx + 1) + i]
             for j in range(ny) for i in range(nx)]
    refl = np.array([tones[(i + j) % 2] for j in range(ny) for i in range(nx)], float)
    return MeshObject.from_polygons(name, verts, polys, refl)


def living_room(detail: int = 6) -> Scene:
    sx, sy, sz = ROOM
    rng = np.random.default_rng(7)
    walls = [m for m in shapes.room_walls(ROOM, 0.75) if m.name != "Floor"]
    meshes = [tiles("Floor", (0, 0), (sx, sy), 0.0, 8, ((0.5, 0.38, 0.26), (0.36, 0.26, 0.18))), *walls,
              tiles("Rug", (2.0, 1.5), (5.0, 3.5), 0.01, 10, ((0.6, 0.55, 0.5), (0.3, 0.25, 0.35)))]
    fabric, wood = (0.35, 0.4, 0.5), (0.5, 0.36, 0.22)
    meshes += [rounded_box("Sofa Seat", (2.0, 0.3, 0.2), (5.0, 1.2, 0.45), 0.04, detail, fabric),
               rounded_box("Sofa Back", (2.0, 0.1, 0.2), (5.0, 0.35, 0.9), 0.04, detail, fabric),
               rounded_box("Sofa Arm L", (1.8, 0.1, 0.2), (2.05, 1.2, 0.65), 0.04, detail, fabric),
               rounded_box("Sofa Arm R", (4.95, 0.1, 0.2), (5.2, 1.2, 0.65), 0.04, detail, fabric),
               rounded_box("Armchair", (5.6, 1.8, 0.2), (6.5, 2.8, 0.85), 0.05, detail, (0.55, 0.3, 0.25)),
               rounded_box("Coffee Table", (2.8, 2.0, 0.38), (4.2, 2.8, 0.42), 0.01, detail, wood),
               rounded_box("TV Unit", (2.2, 4.5, 0.0), (4.8, 4.95, 0.5), 0.01, detail, (0.2, 0.2, 0.22)),
               rounded_box("TV", (2.7, 4.9, 0.9), (4.3, 4.96, 1.8), 0.005, detail, (0.05, 0.05, 0.05)),
               rounded_box("Shelf", (0.05, 1.0, 0.0), (0.4, 3.5, 2.0), 0.01, detail, wood)]
    for k in range(60):  # books on four shelves
        row, i = divmod(k, 15)
        y = 1.1 + i * 0.155 + rng.uniform(0, 0.02)
        h = rng.uniform(0.2, 0.32)
        meshes.append(rounded_box(f"Book {k:02d}", (0.08, y, 0.05 + 0.5 * row), (0.35, y + 0.04, 0.05 + 0.5 * row + h),
                                  0.003, max(detail // 2, 0), tuple(rng.uniform(0.15, 0.7, 3))))
    for k, (x, y, z, r, seg) in enumerate(((3.2, 2.4, 0.55, 0.1, 128), (3.8, 2.3, 0.5, 0.07, 96),
                                           (2.4, 4.7, 0.65, 0.12, 128), (4.6, 4.7, 0.62, 0.1, 96),
                                           (6.4, 0.5, 0.3, 0.25, 128), (0.6, 4.4, 0.35, 0.3, 128))):
        meshes.append(uv_sphere(f"Vase {k}", (x, y, z), r, seg, tuple(rng.uniform(0.2, 0.8, 3))))
    meshes.append(shapes.box("LED Strip", (2.0, 4.96, 1.9), (5.0, 4.99, 1.93), 0.5, emission=6.0))
    points = [PointLight(f"Downlight {i:02d}", (1.0 + 1.0 * (i % 6), 1.2 + 2.6 * (i // 6), 2.65), 15.0)
              for i in range(12)]
    spots = [SpotLight(f"Washer {i}", (0.3 + 2.1 * i, 0.25, 2.6), (0.0, 0.3, -1.0), flux=25.0, exponent=6.0)
             for i in range(4)]
    areas = [AreaLight("Panel", [[3.0, 2.0, 2.69], [3.0, 3.0, 2.69], [4.0, 3.0, 2.69], [4.0, 2.0, 2.69]], power=60.0)]
    return Scene(meshes=meshes, point_lights=points, spot_lights=spots, area_lights=areas)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--element-size", type=float, default=Settings().max_element_size)
    ap.add_argument("--detail", type=int, default=6, help="bevel grid cells per rounded-box face side")
    ap.add_argument("--refine-error", type=float, default=0.0, help="settings.refine_error (0: no refinement)")
    ap.add_argument("--optimizer-run", type=int, default=0, metavar="ITERATIONS",
                    help="also one L-BFGS-B start of at most this many iterations (0: none)")
    args = ap.parse_args(argv)
    scene = living_room(args.detail)
    triangles = sum(len(m.triangles) for m in scene.meshes)
    settings = Settings(max_element_size=args.element_size, max_elements=10**6, refine_error=args.refine_error)
    t0, c0 = time.perf_counter(), time.process_time()
    model = RadiosityModel(scene, settings)
    sol = model.solve()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    el = model.elements
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9  # KiB -> GB (10^9 bytes, as the estimate)
    stages = ", ".join(f"{k} {v:.1f}/{model.cpu_seconds.get(k, 0):.1f}" for k, v in model.seconds.items())
    print(f"cores: {len(os.sched_getaffinity(0))}; living room: {triangles:,} triangles, {el.count:,} elements "
          f"(max_element_size {args.element_size:g} m), {model.n_active:,} active sides, "
          f"{model.form_factor_nnz / 1e6:.1f} M form-factor non-zeros, {sol.info.iterations} GMRES iterations")
    print(f"baseline: {wall:.1f} s wall, {cpu:.1f} s CPU (stage wall/CPU s: {stages}); peak {peak:.2f} GB, "
          f"estimate {estimated_memory_gb(el.count, settings, len(model.sources), el.piece_count):.2f} GB")
    for k, r in enumerate(model.refinement_history):
        print(f"refinement {'start' if k == 0 else f'round {k}'}: {r['elements']:,} elements, estimated error "
              f"{100 * r['error']:.2f}% of the object's mean (worst object); built in {r['build_seconds']:.1f} s, "
              f"solved and estimated in {r['estimate_seconds']:.1f} s")
    free = [{"object": f"Downlight {i:02d}", "variable": "power", "min": 0.0, "max": 60.0} for i in range(12)]
    free += [{"object": f"Washer {i}", "variable": "power", "min": 0.0, "max": 100.0} for i in range(4)]
    free += [{"object": f"Washer {i}", "variable": "direction", "max": 30.0} for i in range(4)]
    free += [{"object": w, "variable": "reflectance", "min": 0.1, "max": 0.9} for w in ("North Wall", "East Wall")]
    goals = [{"term": "power", "sense": "min", "weight": 1.0}]
    constraints = [{"objects": [o], "quantity": "illuminance", "stat": "min", "op": ">=", "value": 300}
                   for o in ("Coffee Table", "Sofa Seat")]
    problem = build_problem(model, parse_sections(free, goals, constraints))
    v = problem.variables
    coefs = np.ones(problem.n_goals)
    # solves at the model's tolerance (BoundProblem outside an optimizer), then at the ones the optimizers
    # set (L-BFGS-B's first round: penalty.FORWARD_TOLERANCE_FACTOR × the model's; OPTIMIZER_ADJOINT_TOLERANCE)
    for label, forward_tolerance, adjoint_tolerance in (
            ("solves at the model's tolerance", None, None),
            ("solves at the optimizers' tolerances", FORWARD_TOLERANCE_FACTOR * settings.tolerance,
             OPTIMIZER_ADJOINT_TOLERANCE)):
        problem.reset()
        problem.forward_tolerance, problem.adjoint_tolerance = forward_tolerance, adjoint_tolerance
        rng = np.random.default_rng(0)
        x0 = v.to_unit(v.initial)
        problem.gradient(problem.evaluate(v.from_unit(x0)), 1.0, coefs)  # the first (cold) evaluation
        times, cpu_times, steps = [], [], []
        for _ in range(10):  # nearby points, as an optimizer's line search visits them
            x0 = np.clip(x0 + rng.normal(0, 0.01, x0.shape), 0.0, 1.0)
            t, c = time.perf_counter(), time.process_time()
            ev = problem.evaluate(v.from_unit(x0))
            problem.gradient(ev, 1.0, coefs)
            times.append(time.perf_counter() - t)
            cpu_times.append(time.process_time() - c)
            steps.append(ev.solution.info.iterations)
        print(f"optimizer evaluation (objective + adjoint gradient, {v.size} variables, warm; {label}): "
              f"median {np.median(times):.3f} s wall ({np.median(cpu_times):.3f} s CPU), "
              f"max {max(times):.3f} s over 10 nearby points; forward GMRES steps {np.mean(steps):.1f} (3 channels)")
    problem.forward_tolerance = problem.adjoint_tolerance = None
    if args.optimizer_run:  # what a real optimizer's evaluations cost: one L-BFGS-B start
        problem.reset()
        t, c = time.perf_counter(), time.process_time()
        res = optimize(problem, method="lbfgsb", max_iterations=args.optimizer_run, workers=1)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        print(f"L-BFGS-B ({args.optimizer_run} iterations at most, one start): {wall:.1f} s wall ({cpu:.1f} s CPU), "
              f"{res.evaluations} evaluations and {res.gradient_evaluations} gradients: {wall / res.evaluations:.3f} s "
              f"wall ({cpu / res.evaluations:.3f} s CPU) per evaluation; objective {res.objective:.6g}, "
              f"{res.total_iterations} iterations, goals {'met' if res.feasible else 'not met'}")

if __name__ == "__main__":
    main()
