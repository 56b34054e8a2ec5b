"""The found design's own model: method auto's last stage (the study driver runs it after the search,
``OptimizerOptions.recast_sides``; 0 turns it off).

A model's form factors come from ``Settings.rays_per_side`` rays per side (128 by default): a side j
sees a small bright side i through about K·F_ji of its K rays, one or two, so what i sends to j is a
count of a few. The search's designs end where such counts let them: on the conference room's
*private*, the table's indirect light (a third of its illuminance) comes mostly from a few hot pools of
light on the ceiling, each table element reaches one through ~1 of its 128 rays, and the design sits
on its luminance-ratio cap as that model counts it, 4.96–5.43 as the other seeds' models count it
(README, *What the model's own noise is made of*).

So once the search has found its design, the sides that carry its light, the ``recast_sides`` active
sides of largest Y²·A at that design (luminance Y of their radiosity, area A: the variance of what side
i sends to every receiver together goes as B_i² A_i), are cast again with ``RECAST_RAYS`` rays each,
and every other side's form factor *to* them follows by reciprocity from those rays
(``RadiosityModel.with_sides_recast``, form_factors.with_rows_replaced). The design is then polished
there once (``POLISH_ITERATIONS`` of sqp, as the search polishes), and the result, its model and its
problem are the recast ones: the study reports the design on the model that counts its own light best.
Measured on *private* (README): the designs score 1.0–5.7% better on two 1,024-ray models than the
search's did, their luminance ratios within 1.5% of the cap there (the search's 2–8% under it). Only
the columns recast (the recast sides' own rows kept at 128 rays: 0.6× the non-zeros), a fixed
design's ratio spread less over five seeds' models (0.53% against 0.91%), but the designs scored
0.4–1.1% worse on both 1,024-ray models; a polish repeated while it gained ended at the same designs
to four digits, 1.5 s later. The sides come from the design: from the sides nearest each light
instead, the ratio's spread was unchanged.

The sides that decide a lower bound are recast too (``deciding_sides``): a ``min >=`` over the desks
is set by its least lit element, whose gathered light at 128 rays is a count of a few per bright side
(no hot side is ever among them), so the search's design meets it where that element's own rays fell
short or long. Each ``min >=`` or ``uniformity >=`` goal's elements whose row lies within
``DECIDING_BAND`` of its largest (the binding element and those the noise could put in its place; at
most ``recast_sides`` per goal) get their own rows cast again. Measured on *open_office* (least power,
every desk ≥ 300 lx; seeds 0–4): a default design meets its goal at 300 lx on its own recast model and
at 283–296 lx on the others' (the desks' minimum moved by the model), 291–299 lx with the deciding sides
recast (19–53 of them); the defaults spread 0.43% instead of 1.04%, and every seed's needs less power
(objective 2.720–2.732 against 2.728–2.757). Caps (``max <=``, ``ratio <=``) are left to the hot sides:
their deciding elements recast as well (857 more sides on the conference room's *clear*), the designs
read their caps no nearer two 1,024-ray models' values than before (those two themselves 3.5% apart on
*private*'s ratio), each run took 10–25 s longer, and *clear*'s defaults spread 1.44% instead of 0.77%.

The polish there is a *finish* (``run.Run``'s method "finish": sqp that counts a point as meeting
its goals only within ``run.STRICT_VIOLATION``, 0.2%, of them instead of the 1% a goal is met within):
it ends on the goals' bounds, not where the search left it inside the 1%. Without it a search's design
0.7% under a goal that least power presses against stayed there, 0.7% cheaper than one on the bound:
on the Cornell box (least power, the floor's average ≥ 200 lx) seed 0 ended at 198.6 lx and seeds 1–4
at 199.8–200.0, a 1.04% spread of the defaults made of that alone (0.66% with the finish).

The search ranks its designs on its own model, and two designs in different basins that it scores
alike need not stay in that order once each counts its own light well: on *private* the designs come
in near-equal mirror pairs and lamp choices (lamp 1 with the west spot up, lamp 2 with the east spot
up). So the search's best design in another basin, within ``RUNNER_UP_WITHIN`` of the best's objective
(``runner_up``), goes through the same stage on its own recast model, and the better of the two is the
result. Measured on *private*: at seed 0 the search's best recast and polished reached −4.8904, its
runner-up −4.9387; at seed 2 −4.8039 and −4.8506.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..photometry import luminance
from ..problem import OptimizerOptions
from ..radiosity import BYTES_PER_NONZERO, RadiosityModel, Solution, available_memory_gb
from .evaluation import BoundProblem
from .multistart import DISTINCT, POLISH_ITERATIONS, OptimizationResult, optimize

RECAST_RAYS = 8192  # rays per recast side (64× the default rays_per_side): 800 sides take ~1 s on 2 cores
RECAST_STAGE = "recast model, polish"  # the polish's iterations' stage (IterationInfo.stage)
# runner_up: how far (relative) above the best design's objective the search's best in another basin may be
RUNNER_UP_WITHIN = 0.05
# deciding_sides: a lower bound's elements whose normalized row is within this of its largest
DECIDING_BAND = 0.05


def hot_sides(model: RadiosityModel, solution: Solution, count: int) -> np.ndarray:
    """The ``count`` active sides of largest Y²·A in a solution of ``model`` (indices into its active
    sides; fewer when fewer are lit)."""
    y = luminance(solution.radiosity)
    score = y * y * model.elements.area[model.side_element]
    order = np.argsort(-score, kind="stable")[:count]
    return np.sort(order[score[order] > 0])


def deciding_sides(problem: BoundProblem, ev, count: int) -> np.ndarray:
    """The visible sides of the elements that decide the lower bounds (``min >=``, ``uniformity >=`` over
    faces; a work plane's points gather their own rays) at the evaluated design ``ev``: per goal, those
    whose row c_i lies within ``DECIDING_BAND`` of the goal's largest, at most ``count``, the largest
    first (indices into the model's active sides, sorted)."""
    picked = [np.zeros(0, dtype=np.int64)]
    for g in filter(_lower_bound_on_faces, problem.goals):
        c = g.element_constraints(ev.measures)
        near = np.flatnonzero(c >= c.max() - DECIDING_BAND)
        near = near[np.argsort(-c[near], kind="stable")][:count]
        picked.append(problem.model.primary[g.elements[near]])
    sides = np.concatenate(picked)
    return np.unique(sides[sides >= 0])


def _lower_bound_on_faces(goal) -> bool:
    """A ``min >=`` or ``uniformity >=`` goal over faces (a BoundGoal): one that ``deciding_sides`` reads."""
    return goal.elementwise and goal.plane is None and goal.goal.op == ">="


def runner_up(problem: BoundProblem, result: OptimizationResult) -> int | None:
    """The start whose design is the search's best in another basin: the lowest objective among the
    finished starts that meet every goal, more than ``DISTINCT`` (max normalized distance) from the
    result's design, within ``RUNNER_UP_WITHIN`` of its objective (None if no start is)."""
    v = problem.variables
    z_best = v.to_unit(result.x)
    limit = result.objective + RUNNER_UP_WITHIN * abs(result.objective)
    order = sorted(range(len(result.start_objectives)), key=lambda i: (result.start_objectives[i], i))
    for i in order:
        if result.start_objectives[i] > limit:
            return None
        if np.max(np.abs(v.to_unit(result.start_designs[i]) - z_best)) > DISTINCT:
            problem.reset()
            if problem.evaluate(result.start_designs[i]).goals_met:
                return i
    return None


def recast_and_polish(problem: BoundProblem, result: OptimizationResult, options: OptimizerOptions,
                      callback=None, iterations_seen: int = 0) -> tuple[BoundProblem, OptimizationResult]:
    """The problem on the result's own model and the result polished there (module docstring), and the
    same for the search's runner-up in another basin (``runner_up``): the better of the two is kept
    (goals met first, then the lower objective). The result's bookkeeping (starts, iterations,
    evaluations, seconds) adds the polishes' to the search's; its winning start is the search's start
    whose design won, with ``, recast and polished`` after its method. ``callback`` gets the polishes'
    iterations numbered on from ``iterations_seen`` (the last the search gave it)."""
    sides = _sides_of(problem, result, result.x, options)
    too_big = _memory_warning(problem, sides)
    if too_big is not None:
        return problem, replace(result, warnings=[*result.warnings, too_big])
    recast, run, seen = _recast_one(problem, sides, result.x, options, callback, iterations_seen)
    kept, index, runs = (recast, run), result.best_start, [run]
    other = None if run.cancelled else runner_up(problem, result)  # (a stop in the first polish ends it)
    if other is not None:
        sides = _sides_of(problem, result, result.start_designs[other], options)
        if _memory_warning(problem, sides) is None:
            second = _recast_one(problem, sides, result.start_designs[other], options, callback, seen)
            runs.append(second[1])
            if (0 if second[1].feasible else 1, second[1].objective) < (0 if run.feasible else 1, run.objective):
                kept, index = (second[0], second[1]), other
    recast, run = kept
    method, polished = result.best_method, f"{len(recast.model.recast_sides)} sides recast, polished"
    if index != result.best_start:
        method = f"{result.start_methods[index]} (runner-up)"
        polished = (f"{polished} (the runner-up, start {index}, recast and polished too, did better: "
                    f"{run.objective:.6g} against {runs[0].objective:.6g})")
    return recast, replace(
        run,
        method=result.method,
        iterations=result.iterations + run.iterations,
        history=list(result.history) + list(run.history),
        reason=f"{result.reason}; {polished}: {run.reason}",
        evaluations=result.evaluations + sum(r.evaluations for r in runs),
        gradient_evaluations=result.gradient_evaluations + sum(r.gradient_evaluations for r in runs),
        seconds=result.seconds + sum(r.seconds for r in runs),
        cancelled=any(r.cancelled for r in runs),
        starts=result.starts + len(runs),
        total_iterations=result.total_iterations + sum(r.total_iterations for r in runs),
        best_start=index,
        best_method=f"{method}, recast and polished",
        start_methods=[*result.start_methods, *("polish" for _ in runs)],
        start_objectives=[*result.start_objectives, *(r.objective for r in runs)],
        start_designs=[*result.start_designs, *(r.x for r in runs)],
        start_iterations=[*result.start_iterations, *(r.iterations for r in runs)],
        start_evaluations=[*result.start_evaluations, *(r.evaluations for r in runs)],
        workers=result.workers,
        warnings=list(dict.fromkeys(result.warnings + [w for r in runs for w in r.warnings])),
    )


def _sides_of(problem: BoundProblem, result: OptimizationResult, x: np.ndarray,
              options: OptimizerOptions) -> np.ndarray:
    """The sides to recast for design ``x``: its ``hot_sides`` (from the result's own solution for its
    design, else ``x`` solved cold) and the ``deciding_sides`` of its lower bounds."""
    problem.reset()
    lower = any(map(_lower_bound_on_faces, problem.goals))
    ev = problem.evaluate(x) if x is not result.x or lower else None
    solution = result.solution if x is result.x else ev.solution
    sides = hot_sides(problem.model, solution, options.recast_sides)
    if ev is None:
        return sides
    return np.union1d(sides, deciding_sides(problem, ev, options.recast_sides))


def _memory_warning(problem: BoundProblem, sides: np.ndarray) -> str | None:
    """Why ``sides`` cannot be recast (the recast model's form factors and Transport sit beside this
    model's: the panel keeps it cached), or None when they fit in the memory available."""
    need = (problem.model.form_factor_nnz + len(sides) * RECAST_RAYS) * BYTES_PER_NONZERO / 1e9
    available = available_memory_gb()
    if available is None or need <= available:
        return None
    return (f"optimizer.recast_sides: the design's {len(sides)} brightest sides were not recast: that needs "
            f"about {need:.1f} GB of memory, more than the {available:.1f} GB available; the result is the "
            "search's (lower recast_sides or close other programs)")


def _recast_one(problem: BoundProblem, sides: np.ndarray, x: np.ndarray, options: OptimizerOptions,
                callback, iterations_seen: int):
    """The model with ``sides`` recast and design ``x`` polished there: (recast problem, the polish's
    result, the callback's iterations so far)."""
    recast = problem.on_model(problem.model.with_sides_recast(sides, RECAST_RAYS))
    polish = replace(options, method="auto", multi_start=1,
                     max_iterations=min(options.max_iterations, POLISH_ITERATIONS))
    seen = [iterations_seen]

    def report(info):
        """The polish's iterations as the search's last stage (counted on from the search's)."""
        seen[0] += 1
        return callback(replace(info, iteration=seen[0], stage=RECAST_STAGE, search_done=1.0))

    run = optimize(recast, options=polish, plan=[("finish", recast.variables.to_unit(x))],
                   callback=report if callback else None)
    return recast, run, seen[0]
