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
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..photometry import luminance
from ..problem import OptimizerOptions
from ..radiosity import BYTES_PER_NONZERO, RadiosityModel, Solution, available_memory_gb
from .evaluation import BoundProblem
from .multistart import POLISH_ITERATIONS, OptimizationResult, optimize

RECAST_RAYS = 8192  # rays per recast side (64× the default rays_per_side): 800 sides take ~1 s on 2 cores
RECAST_STAGE = "recast model, polish"  # the polish's iterations' stage (IterationInfo.stage)


def hot_sides(model: RadiosityModel, solution: Solution, count: int) -> np.ndarray:
    """The ``count`` active sides of largest Y²·A in a solution of ``model`` (indices into its active
    sides; fewer when fewer are lit)."""
    y = luminance(solution.radiosity)
    score = y * y * model.elements.area[model.side_element]
    order = np.argsort(-score, kind="stable")[:count]
    return np.sort(order[score[order] > 0])


def recast_and_polish(problem: BoundProblem, result: OptimizationResult, options: OptimizerOptions,
                      callback=None, iterations_seen: int = 0) -> tuple[BoundProblem, OptimizationResult]:
    """The problem on the result's own model and the result polished there (module docstring). The
    result's bookkeeping (starts, iterations, evaluations, seconds) adds the polish's to the search's;
    its winning start stays the search's, with ``, recast and polished`` after its method. ``callback``
    gets the polish's iterations numbered on from ``iterations_seen`` (the last the search gave it)."""
    sides = hot_sides(problem.model, result.solution, options.recast_sides)
    # the recast model's form factors and Transport sit beside this model's (the panel keeps it cached)
    need = (problem.model.form_factor_nnz + len(sides) * RECAST_RAYS) * BYTES_PER_NONZERO / 1e9
    available = available_memory_gb()
    if available is not None and need > available:
        return problem, replace(result, warnings=[*result.warnings, (
            f"optimizer.recast_sides: the design's {len(sides)} brightest sides were not recast: that needs "
            f"about {need:.1f} GB of memory, more than the {available:.1f} GB available; the result is the "
            f"search's (lower recast_sides or close other programs)")])
    recast = problem.on_model(problem.model.with_sides_recast(sides, RECAST_RAYS))
    polish = replace(options, method="auto", multi_start=1,
                     max_iterations=min(options.max_iterations, POLISH_ITERATIONS))
    seen = [iterations_seen]

    def report(info):
        """The polish's iterations as the search's last stage (counted on from the search's)."""
        seen[0] += 1
        return callback(replace(info, iteration=seen[0], stage=RECAST_STAGE, search_done=1.0))

    run = optimize(recast, options=polish, plan=[("polish", recast.variables.to_unit(result.x))],
                   callback=report if callback else None)
    return recast, replace(
        run,
        method=result.method,
        iterations=result.iterations + run.iterations,
        history=list(result.history) + list(run.history),
        reason=f"{result.reason}; {len(sides)} sides recast, polished: {run.reason}",
        evaluations=result.evaluations + run.evaluations,
        gradient_evaluations=result.gradient_evaluations + run.gradient_evaluations,
        seconds=result.seconds + run.seconds,
        starts=result.starts + 1,
        total_iterations=result.total_iterations + run.total_iterations,
        best_start=result.best_start,
        best_method=f"{result.best_method}, recast and polished",
        start_methods=[*result.start_methods, "polish"],
        start_objectives=[*result.start_objectives, run.objective],
        start_designs=[*result.start_designs, run.x],
        start_iterations=[*result.start_iterations, run.iterations],
        start_evaluations=[*result.start_evaluations, run.evaluations],
        workers=result.workers,
        warnings=list(dict.fromkeys(result.warnings + run.warnings)),
    )
