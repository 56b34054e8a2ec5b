"""How close the default optimizer comes to the best design found by a wide search, per study and seed.

    PYTHONPATH=. .venv/bin/python scripts/bench_optimum.py [--studies clear private open_office cornell_box
        bench] [--seeds 0 1 2 3 4] [--search-starts 32] [--workers N] [--cross] [--cross-polish]
        [--json OUT.json]

Studies: the demo's two conference-room studies (``clear``, ``private``: scripts/demo.py's specs), the
other samples (sample_blends/*.json, their scenes read from the .blend with the bpy module) and ``bench``,
scripts/bench_optimize.py's 23-variable office. For every study and form-factor seed: the model is built
once; then the *default* run (the spec's optimizer options with method and starts left at their
defaults: method ``auto``, its first starts, hops and polish) and a *search* of ``--search-starts``
starts on the same model, mixing methods (lbfgsb, paper, slsqp in turn, each from the scene's values and
from random points; each start keeping the best point it crossed, no hops), its best feasible design
kept. Prints per line: study, seed, elements, the default's objective and time, the search's best
objective and the start that found it, the gap (default − best) / |best|, whether the default meets every
goal (within 1%), its power and the luminance ratio of the room's surfaces, and on a second line the
default's cost per method (starts, iterations, evaluations). Then, per study, the spread
of the default's objective across seeds. Targets (issue 15): gap ≤ 2%, conference default ≤ 40 s on 2
cores, spread ≤ 1%.

``--cross`` then evaluates every seed's default design on every seed's model (no optimization) and prints,
per design, the spread of its objective over the models: the model's own noise at a fixed design (its
direct-light samples and form-factor rays), which bounds how closely the defaults of different seeds can
agree. ``--cross-polish`` polishes every seed's default design on every other seed's model, as method
auto polishes, and takes it through the recast stage there (cross_polish): the best feasible of them is
a reference found by other runs of this product on the same model, and each default's gap to it is
printed (the wide search from random points
ends far from the conference room's defaults, so its gap says little there).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # see bench_optimize.py: BLAS threads cost more than they give here

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import numpy as np  # noqa: E402

from radioptimization_addon.engine.optimize import optimize  # noqa: E402
from radioptimization_addon.engine.optimize.multistart import POLISH_ITERATIONS, REPOLISH_ROUNDS  # noqa: E402
from radioptimization_addon.engine.optimize.recast import recast_and_polish  # noqa: E402
from radioptimization_addon.engine.photometry import luminance  # noqa: E402
from radioptimization_addon.engine.problem import OptimizerOptions  # noqa: E402
from radioptimization_addon.engine.spec import parse_sections, parse_spec  # noqa: E402
from radioptimization_addon.engine.study import StudyDriver  # noqa: E402

SEARCH_METHODS = ("lbfgsb", "paper", "slsqp")
SEARCH_KEYS = ("best", "best_where", "best_feasible", "search_seconds", "search_starts")
SAMPLES = ROOT / "sample_blends"


def sample_scene(name: str):
    """The engine scene of a sample .blend (bpy module)."""
    import bpy

    from radioptimization_addon.blender.extract import extract_scene
    from radioptimization_addon.blender.problem_properties import ensure_registered

    bpy.ops.wm.open_mainfile(filepath=str(SAMPLES / f"{name}.blend"), load_ui=False, use_scripts=False)
    ensure_registered()
    scene, _warnings = extract_scene(bpy.context)
    return scene


def with_default_optimizer(spec: dict) -> dict:
    """The spec with method and starts at their defaults (the other optimizer options kept)."""
    spec = dict(spec)
    spec["optimizer"] = {k: v for k, v in spec.get("optimizer", {}).items() if k not in ("method", "multi_start")}
    return spec


def studies(names):
    from demo import study_spec

    for name in names:
        if name in ("clear", "private"):
            yield name, lambda: sample_scene("conference_room"), parse_spec(with_default_optimizer(study_spec(name)))
        elif name == "bench":
            import bench_optimize

            free, goals, constraints = bench_optimize.spec(power_only=False)
            yield name, bench_optimize.office_scene, parse_sections(
                free, goals, constraints, settings={"max_element_size": 0.23})
        else:
            spec = json.loads((SAMPLES / f"{name}.json").read_text())
            yield name, (lambda n=name: sample_scene(n)), parse_spec(with_default_optimizer(spec))


def search(problem, design, starts: int, seed: int, workers):
    """Best of ``starts`` starts on the problem's model, mixing methods: each method from the scene's
    values, then seeded random points with the methods in turn; all in one process pool (the model is
    pickled to the workers once)."""
    v = problem.variables
    z_initial = v.to_unit(v.initial)
    rng = np.random.default_rng(10_000 + seed)
    plan = [(m, z_initial) for m in SEARCH_METHODS][:starts]
    plan += [(SEARCH_METHODS[k % len(SEARCH_METHODS)], rng.random(len(z_initial))) for k in range(len(plan), starts)]
    options = replace(design.optimizer, method="auto", multi_start=len(plan), workers=workers)
    r = optimize(problem, options=options, seed=seed, plan=plan)
    return r, r.kept_start


def start_cost(result) -> dict[str, dict[str, int]]:
    """Per method of the default's starts (lbfgsb, paper, scan: the hops, polish): how many ran, their
    iterations and their evaluations (repeats of an earlier start count as none). A polish's evaluations per
    iteration say how much its line searches spend (README, *Where the polish's time goes*)."""
    cost: dict[str, dict[str, int]] = {}
    for method, iterations, evaluations in zip(result.start_methods, result.start_iterations,
                                               result.start_evaluations, strict=True):
        c = cost.setdefault(method, {"starts": 0, "iterations": 0, "evaluations": 0})
        c["starts"] += 1 if evaluations else 0
        c["iterations"] += iterations
        c["evaluations"] += evaluations
    return cost


def luminance_ratio(model, result) -> float:
    lum = luminance(model.element_values(result.solution.radiosity))
    ok = (model.primary >= 0) & ~np.any(model.elements.emission > 0, axis=1)
    a = model.elements.area[ok]
    return float(lum[ok].max() / (a @ lum[ok] / a.sum()))


def cross_evaluate(name: str, problems: dict, designs: dict) -> None:
    """Each seed's default design evaluated on every seed's model: a row per design, its objective on
    each model (* where a goal misses by more than 1%), its spread over the models (% of |mean|) and the
    largest spread of a goal's achieved value (a goal-bound design moves with it)."""
    noise, goal_noise = [], []
    for s, x in designs.items():
        evs = [problems[m].evaluate(x) for m in problems]
        values = np.array([ev.objective for ev in evs])
        spread = (values.max() - values.min()) / max(abs(values.mean()), 1e-12)
        noise.append(spread)
        achieved = np.array([ev.goal_exact for ev in evs])  # (models, goals)
        goal_spread = float(np.max((achieved.max(0) - achieved.min(0)) / np.maximum(np.abs(achieved.mean(0)), 1e-12),
                                   initial=0.0))
        goal_noise.append(goal_spread)
        cells = "  ".join(f"{v:+.4f}{'' if ev.goals_met else '*'}" for v, ev in zip(values, evs, strict=True))
        print(f"{name:12s} design of seed {s} on the models of seeds {list(problems)}: {cells}  "
              f"spread {100 * spread:.2f}%, goals' achieved values {100 * goal_spread:.2f}%", flush=True)
    print(f"{name:12s} the model's own noise at a fixed design: objective spread {100 * min(noise):.2f}-"
          f"{100 * max(noise):.2f}% (median {100 * float(np.median(noise)):.2f}%), goals' achieved values up to "
          f"{100 * max(goal_noise):.2f}%", flush=True)


def cross_polish(name: str, problems: dict, designs: dict, options, rows: list[dict]) -> None:
    """The reference of the issue's first target where a wide search falls short: on every seed's model
    (its search's, before the recast stage), every other seed's default design polished as method auto
    polishes (``POLISH_ITERATIONS`` of sqp, ``1 + REPOLISH_ROUNDS`` rounds, each from the last one's end;
    a round's designs in one process pool) and then through the recast stage as the default's own design
    is (optimize/recast.py: the design's own brightest sides cast again, one polish there): what this
    product reports for that design on that seed. The best feasible of them and of the model's own
    default is "the best found by other runs of this product"; each row gets it (``cross_best``,
    ``cross_from``: the seed whose design it came from) and the default's gap to it (``cross_gap``),
    printed per seed. (Polished on the default's recast model instead, another design counts its own
    bright pools with the search's rays and scores up to 2% better than on its own recast model.)"""
    for m, problem in problems.items():
        row = next(r for r in rows if r["study"] == name and r["seed"] == m)
        others = [s for s in designs if s != m]
        zs = [problem.variables.to_unit(designs[s]) for s in others]
        polish = replace(options, method="auto", multi_start=len(zs), max_iterations=POLISH_ITERATIONS)
        best, where = (row["default"], m) if row["feasible"] else (np.inf, None)
        t0 = time.perf_counter()
        for _ in range(REPOLISH_ROUNDS):
            r = optimize(problem, options=polish, plan=[("polish", z) for z in zs])
            zs = [problem.variables.to_unit(x) for x in r.start_designs]
        for s, z in zip(others, zs, strict=True):
            searched = optimize(problem, options=replace(polish, multi_start=1), plan=[("polish", z)])
            _recast, reported = recast_and_polish(problem, searched, options)
            if reported.feasible and reported.objective < best:
                best, where = reported.objective, s
        gap = (row["default"] - best) / max(abs(best), 1e-12)
        row.update(cross_best=best, cross_from=where, cross_gap=gap)
        print(f"{name:12s} seed {m} default {row['default']:.5g}; the other seeds' designs polished and recast "
              f"on its model: best {best:.5g} (seed {where}'s design; {time.perf_counter() - t0:.0f} s) "
              f"gap {100 * gap:+.2f}%", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--studies", nargs="+", default=["clear", "private", "open_office", "cornell_box", "bench"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--search-starts", type=int, default=32)
    ap.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    ap.add_argument("--json", help="write the rows to this file")
    ap.add_argument("--cross", action="store_true",
                    help="evaluate each seed's default design on every seed's model (the model's own noise)")
    ap.add_argument("--cross-polish", action="store_true",
                    help="polish each seed's default design on every other seed's model: the best is the "
                         "reference of the default's gap (cross_gap) where the search's is weaker")
    ap.add_argument("--best-from", nargs="+", default=[], metavar="JSON",
                    help="earlier --json files: their search's best (same study and seed) is the reference "
                         "when this run searches less (the default can be re-measured without the search)")
    args = ap.parse_args()
    rows = []
    earlier = {}
    for path in args.best_from:
        for r in json.loads(Path(path).read_text()):
            key = (r["study"], r["seed"])
            if "best" in r and (key not in earlier or r["search_starts"] > earlier[key]["search_starts"]):
                earlier[key] = r
    print(f"cores {os.cpu_count()}, load {os.getloadavg()[0]:.1f}; default options: method "
          f"{OptimizerOptions().method}, {OptimizerOptions().multi_start} starts", flush=True)
    for name, scene_of, design in studies(args.studies):
        scene = scene_of()
        # per seed: its default's model (--cross), its search's model (--cross-polish) and its default's x
        problems, searched, designs = {}, {}, {}
        for seed in args.seeds:
            d = design.with_settings(seed=seed)
            if args.workers is not None:
                d = replace(d, optimizer=replace(d.optimizer, workers=args.workers))
            driver = StudyDriver(d, scene=scene)
            t0 = time.perf_counter()
            problem = driver.set_up()
            t1 = time.perf_counter()
            default = driver.optimize()
            seconds = time.perf_counter() - t1
            if args.cross or args.cross_polish:
                designs[seed] = default.x
            if args.cross_polish:
                searched[seed] = problem  # the search's model (cross_polish)
            problem = driver.problem  # the default's own model (its brightest sides recast: optimize/recast.py)
            if args.cross:
                problems[seed] = problem
            row = {"study": name, "seed": seed, "elements": int(driver.model.elements.count),
                   "default": default.objective, "seconds": seconds, "setup_seconds": t1 - t0,
                   "feasible": default.feasible,
                   "power_W": float(default.terms["power"]), "winner": default.kept_start,
                   "ratio": luminance_ratio(driver.model, default), "terms": dict(default.terms),
                   "design": {f"{v.object} {v.variable}": np.round(v.value, 4).tolist() for v in default.variables}}
            if args.search_starts > 0:
                t2 = time.perf_counter()
                best, where = search(problem, d, args.search_starts, seed, args.workers)
                row.update(best=best.objective, best_where=where, best_feasible=best.feasible,
                           search_seconds=time.perf_counter() - t2, search_starts=args.search_starts,
                           search_objectives=best.start_objectives, search_methods=best.start_methods)
            if (name, seed) in earlier and earlier[(name, seed)]["search_starts"] > row.get("search_starts", 0):
                e = earlier[(name, seed)]
                row.update({k: e[k] for k in SEARCH_KEYS})
            if "best" in row:
                row["gap"] = (default.objective - row["best"]) / max(abs(row["best"]), 1e-12)
            rows.append(row)
            gap = (f"best of {row['search_starts']} {row['best']:.5g} ({row['best_where']}, "
                   f"{row['search_seconds']:.0f} s) gap {100 * row['gap']:+.2f}%" if "best" in row else "")
            print(f"{name:12s} seed {seed} N={row['elements']:6d} default {row['default']:.5g} "
                  f"({row['winner']}) {seconds:6.1f} s (set-up {row['setup_seconds']:.1f} s)  {gap}  "
                  f"goals met {row['feasible']}  "
                  f"power {row['power_W']:.2f} W  ratio {row['ratio']:.1f}", flush=True)
            row["cost"] = start_cost(default)
            print(f"{name:12s} seed {seed} cost: " + "; ".join(
                f"{m} {c['starts']} starts, {c['iterations']} iterations, {c['evaluations']} evaluations"
                + (f" ({c['evaluations'] / c['iterations']:.2f} per iteration)" if c["iterations"] else "")
                for m, c in row["cost"].items()), flush=True)
        values = [r["default"] for r in rows if r["study"] == name]
        if len(values) > 1:
            spread = (max(values) - min(values)) / max(abs(np.mean(values)), 1e-12)
            print(f"{name:12s} spread of the default over seeds {args.seeds}: {100 * spread:.2f}%", flush=True)
        if args.cross and len(problems) > 1:
            cross_evaluate(name, problems, designs)
        if args.cross_polish and len(searched) > 1:
            cross_polish(name, searched, designs, d.optimizer, rows)
            worst = max(r["cross_gap"] for r in rows if r["study"] == name)
            print(f"{name:12s} the default's largest gap to the other seeds' polished designs: "
                  f"{100 * worst:+.2f}%", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
