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


def hot_sides(model: RadiosityModel, solution: Solution, count: int) -> np.ndarray:
    """The ``count`` active sides of largest Y²·A in a solution of ``model`` (indices into its active
    sides; fewer when fewer are lit)."""
    y = luminance(solution.radiosity)
    score = y * y * model.elements.area[model.side_element]
    order = np.argsort(-score, kind="stable")[:count]
    return np.sort(order[score[order] > 0])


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
    sides = _hot_sides_of(problem, result, result.x, options)
    too_big = _memory_warning(problem, sides)
    if too_big is not None:
        return problem, replace(result, warnings=[*result.warnings, too_big])
    recast, run, seen = _recast_one(problem, sides, result.x, options, callback, iterations_seen)
    kept, index, runs = (recast, run), result.best_start, [run]
    other = None if run.cancelled else runner_up(problem, result)  # (a stop in the first polish ends it)
    if other is not None:
        sides = _hot_sides_of(problem, result, result.start_designs[other], options)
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


def _hot_sides_of(problem: BoundProblem, result: OptimizationResult, x: np.ndarray,
                  options: OptimizerOptions) -> np.ndarray:
    """``hot_sides`` of design ``x`` (the result's own solution for its design, else ``x`` solved cold)."""
    problem.reset()
    solution = result.solution if x is result.x else problem.evaluate(x).solution
    return hot_sides(problem.model, solution, options.recast_sides)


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

    run = optimize(recast, options=polish, plan=[("polish", recast.variables.to_unit(x))],
                   callback=report if callback else None)
    return recast, run, seen[0]
