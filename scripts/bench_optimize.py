"""Benchmark of the optimization engine on a ~20k-element office.

    PYTHONPATH=. .venv/bin/python scripts/bench_optimize.py [--element-size 0.23] [--max-iterations 300]
        [--seed 0] [--methods lbfgsb] [--blas-threads 1] [--json OUT.json]

Scene (engine/shapes): an 8 × 6 × 3 m room, six desks (a pedestal box and a separate top), eight ceiling
point lamps with free power, four cos^n wall spots with free direction and exponent, the reflectance of
three walls free. Goals: least power and most pleasant (objective terms), at least 500 lx everywhere on
every desk top (design goals). 23 variables.

BLAS threads: numpy/scipy's OpenBLAS spins worker threads on the many small vector operations of GMRES;
on 2 cores that costs more than it gives (measured: a third of the time, mostly system time). The
script sets OPENBLAS_NUM_THREADS (and OMP_NUM_THREADS) to ``--blas-threads`` (default 1) before numpy
loads, unless they are already set; it prints what was used.

Prints: seconds of one (cold) forward solve, of one objective + adjoint gradient evaluation, of the
finite-difference gradient (the paper's, one delta solve per variable) and their ratio, then a full
optimization with the default method (iterations, total time, goals), and the power-only variant
(eight lamp powers, solved with influence factors). Targets on 2 cores: gradient ≤ 3× a forward solve,
adjoint ≥ 10× faster than finite differences, whole optimization ≤ 30 s, power-only ≤ 2 s.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def _blas_threads_from_argv(argv) -> str:
    for i, arg in enumerate(argv):
        if arg == "--blas-threads" and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith("--blas-threads="):
            return arg.split("=", 1)[1]
    return "1"


for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, _blas_threads_from_argv(sys.argv[1:]))

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from radioptimization_addon.engine import shapes  # noqa: E402
from radioptimization_addon.engine.optimize import build_problem, optimize  # noqa: E402
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings  # noqa: E402
from radioptimization_addon.engine.scene import PointLight, Scene, SpotLight  # noqa: E402
from radioptimization_addon.engine.spec import parse_sections  # noqa: E402

ROOM = (8.0, 6.0, 3.0)
DESKS = [(1.2 + 2.4 * i, 1.0 + 2.8 * j) for i in range(3) for j in range(2)]  # desk corners (x, y)
DESK_SIZE = (1.6, 0.8)
PLEASANT_WEIGHT = 0.1  # W per bril: the two terms are of similar size at the start


def office_scene() -> Scene:
    sx, sy, sz = ROOM
    meshes = shapes.room_walls(ROOM, reflectance=0.6)
    for mesh in meshes:
        if mesh.name == "Floor":
            mesh.reflectance[:] = (0.30, 0.25, 0.20)
        elif mesh.name == "Ceiling":
            mesh.reflectance[:] = 0.8
    for i, (x, y) in enumerate(DESKS):
        w, d = DESK_SIZE
        meshes.append(
            shapes.box(
                f"Desk {i} Body",
                (x + 0.05, y + 0.05, 0.0),
                (x + w - 0.05, y + d - 0.05, 0.72),
                reflectance=(0.45, 0.35, 0.25),
            )
        )
        meshes.append(
            shapes.rectangle(
                f"Desk {i}",
                (x + w / 2, y + d / 2, 0.75),
                (w / 2, 0, 0),
                (0, d / 2, 0),
                reflectance=(0.55, 0.45, 0.35),
            )
        )
    lamps = [
        PointLight(f"Lamp {i}", (1.0 + 2.0 * (i % 4), 1.5 + 3.0 * (i // 4), sz - 0.15), 30.0)
        for i in range(8)
    ]
    spots = [
        SpotLight("Spot W", (2.0, sy / 2, 2.4), (-1.0, 0.0, -0.3), flux=10.0, exponent=5.0),
        SpotLight("Spot E", (sx - 2.0, sy / 2, 2.4), (1.0, 0.0, -0.3), flux=10.0, exponent=5.0),
        SpotLight("Spot S", (sx / 2, 1.8, 2.4), (0.0, -1.0, -0.3), flux=10.0, exponent=5.0),
        SpotLight("Spot N", (sx / 2, sy - 1.8, 2.4), (0.0, 1.0, -0.3), flux=10.0, exponent=5.0),
    ]
    return Scene(meshes=meshes, point_lights=lamps, spot_lights=spots)


def spec(power_only: bool):
    free = [{"object": f"Lamp {i}", "variable": "power", "min": 0.0, "max": 300.0} for i in range(8)]
    if not power_only:
        for name in ("Spot W", "Spot E", "Spot S", "Spot N"):
            free += [
                {"object": name, "variable": "direction", "max": 30.0},
                {"object": name, "variable": "exponent", "min": 1.0, "max": 10.0},
            ]
        free += [
            {"object": w, "variable": "reflectance", "min": 0.1, "max": 0.9}
            for w in ("North Wall", "South Wall", "East Wall")
        ]
    goals = [
        {"term": "power", "sense": "min", "weight": 1.0},
        {"term": "pleasant", "sense": "max", "weight": PLEASANT_WEIGHT},
    ]
    constraints = [
        {"objects": [f"Desk {i}"], "quantity": "illuminance", "stat": "min", "op": ">=", "value": 500}
        for i in range(len(DESKS))
    ]
    return free, goals, constraints


def timed(fn, repeat=3):
    """Best of ``repeat`` wall-clock runs (this machine's timings vary by up to 2x between runs)."""
    best = np.inf
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def run_optimization(model, method, max_iterations, power_only=False):
    free, goals, constraints = spec(power_only)
    t0 = time.perf_counter()
    problem = build_problem(model, parse_sections(free, goals, constraints))
    result = optimize(problem, method=method, max_iterations=max_iterations)
    seconds = time.perf_counter() - t0
    label = "power-only" if power_only else "full"
    extra = f", influence factors ({problem.influence.solves} solves)" if problem.influence else ""
    print(
        f"{label} optimization ({method}, {problem.variables.size} variables, "
        f"{len(constraints)} goals{extra}): "
        f"{result.iterations} iterations, {result.evaluations} evaluations, {seconds:.1f} s "
        f"(target <= {2 if power_only else 30} s), converged={result.converged}: {result.reason}"
    )
    print(
        "  goals achieved (lx): "
        + ", ".join(f"{g.achieved:.1f}" for g in result.goals)
        + f"; power {result.terms['power']:.1f} W (from {result.baseline_terms['power']:.1f} W), "
        f"pleasant {result.terms['pleasant']:.2f} (from {result.baseline_terms['pleasant']:.2f})"
    )
    return {
        "seconds": seconds,
        "iterations": result.iterations,
        "evaluations": result.evaluations,
        "converged": result.converged,
        "objective": result.objective,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--element-size", type=float, default=0.23)
    ap.add_argument("--rays", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0, help="the form factors' ray seed (Settings.seed)")
    ap.add_argument("--max-iterations", type=int, default=300)
    ap.add_argument("--methods", default="lbfgsb", help="optimizer methods to time, e.g. lbfgsb,slsqp")
    ap.add_argument("--blas-threads", default="1", help="OPENBLAS_NUM_THREADS unless already set")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    figures: dict = {"blas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}
    print(f"BLAS threads: OPENBLAS_NUM_THREADS={figures['blas_threads']}, cores: {os.cpu_count()}")

    t0 = time.perf_counter()
    model = RadiosityModel(
        office_scene(), Settings(max_element_size=args.element_size, rays_per_side=args.rays, seed=args.seed)
    )
    figures["elements"] = model.elements.count
    figures["model_s"] = time.perf_counter() - t0
    print(
        f"model: {model.elements.count} elements, {model.n_active} active sides, "
        f"F nnz {model.form_factor_nnz:,}, "
        f"built in {figures['model_s']:.1f} s (form factors {model.seconds['form_factors']:.1f} s)"
    )

    free, goals, constraints = spec(power_only=False)
    problem = build_problem(model, parse_sections(free, goals, constraints))
    v = problem.variables
    figures["variables"] = v.size
    x = v.from_unit(np.clip(v.to_unit(v.initial) + 0.05, 0.0, 1.0))
    state = v.state(x)
    figures["forward_solve_s"], sol = timed(
        lambda: model.solve(state.strengths, state.reflectance, state.units)
    )
    print(
        f"one forward solve (cold): {figures['forward_solve_s']:.3f} s "
        f"({sol.info.iterations} GMRES iterations over 3 channels)"
    )
    coefs = np.ones(problem.n_goals)

    def evaluate_and_gradient():
        problem.reset()
        return problem.gradient(problem.evaluate(x), 1.0, coefs)

    figures["objective_gradient_s"], g_adjoint = timed(evaluate_and_gradient)
    ev = problem.evaluate(x)

    def cold_adjoint_gradient():
        problem.reset()  # no warm start, no gradient kept from the last call
        return problem.gradient(ev, 1.0, coefs)

    figures["adjoint_gradient_s"], _ = timed(cold_adjoint_gradient)
    figures["fd_gradient_s"], g_fd = timed(
        lambda: problem.gradient(ev, 1.0, coefs, mode="finite_difference"), 1
    )
    err = float(np.max(np.abs(g_fd - g_adjoint)) / max(np.max(np.abs(g_adjoint)), 1e-300))
    figures["objective_gradient_over_solve"] = figures["objective_gradient_s"] / figures["forward_solve_s"]
    figures["fd_over_adjoint"] = figures["fd_gradient_s"] / figures["adjoint_gradient_s"]
    print(
        f"objective + adjoint gradient (cold): {figures['objective_gradient_s']:.3f} s "
        f"= {figures['objective_gradient_over_solve']:.2f} x one forward solve (target <= 3)"
    )
    print(
        f"adjoint gradient alone (cold): {figures['adjoint_gradient_s']:.3f} s; finite differences "
        f"({v.size} variables): {figures['fd_gradient_s']:.3f} s; FD / adjoint = "
        f"{figures['fd_over_adjoint']:.1f} (target >= 10); max relative difference {err:.1e}"
    )

    for method in args.methods.split(","):
        figures[f"full_{method}"] = run_optimization(model, method.strip(), args.max_iterations)
    figures["power_only_lbfgsb"] = run_optimization(model, "lbfgsb", args.max_iterations, power_only=True)
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
