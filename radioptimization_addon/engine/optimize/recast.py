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
and every other side's form factor to them follows by reciprocity (``RadiosityModel.with_sides_recast``,
form_factors.with_rows_replaced). The design is then polished on that model as the search polishes
(``POLISH_ITERATIONS`` of sqp, again while it gains ``REPOLISH_GAIN``, at most ``1 + REPOLISH_ROUNDS``
rounds), and the result, its model and its problem are the refined ones: the study reports the design
on the model that counts its own light best. The sides come from the design: from the sides nearest
each light instead, the luminance ratio's noise across seeds was unchanged (README).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..photometry import luminance
from ..problem import OptimizerOptions
from .evaluation import BoundProblem
from .multistart import POLISH_ITERATIONS, REPOLISH_GAIN, REPOLISH_ROUNDS, OptimizationResult, optimize

RECAST_RAYS = 8192  # rays per recast side (64× the default rays_per_side): 800 sides take ~1 s on 2 cores
RECAST_STAGE = "recast model, polish"  # the polish's iterations' stage (IterationInfo.stage)


def hot_sides(problem: BoundProblem, x: np.ndarray, count: int) -> np.ndarray:
    """The ``count`` active sides of largest Y²·A at design ``x`` (indices into the model's active
    sides; fewer when fewer are lit)."""
    model = problem.model
    y = luminance(problem.evaluate(x).solution.radiosity)
    score = y * y * model.elements.area[model.side_element]
    order = np.argsort(-score, kind="stable")[:count]
    return np.sort(order[score[order] > 0])


def recast_and_polish(problem: BoundProblem, result: OptimizationResult, options: OptimizerOptions,
                      callback=None, iterations_seen: int = 0) -> tuple[BoundProblem, OptimizationResult]:
    """The problem on the result's own model and the result polished there (module docstring). The
    result's bookkeeping (starts, iterations, evaluations, seconds) adds the polish's to the search's;
    its winning start stays the search's, with ``, recast and polished`` after its method. ``callback``
    gets the polish's iterations numbered on from ``iterations_seen`` (the last the search gave it)."""
    sides = hot_sides(problem, result.x, options.recast_sides)
    refined = problem.on_model(problem.model.with_sides_recast(sides, RECAST_RAYS))
    polish = replace(options, method="auto", multi_start=1, max_iterations=min(options.max_iterations,
                                                                               POLISH_ITERATIONS))
    z = refined.variables.to_unit(result.x)
    runs = []

    seen = [iterations_seen]

    def report(info):
        """The polish's iterations as the search's last stage (counted on from the search's)."""
        seen[0] += 1
        return callback(replace(info, iteration=seen[0], stage=RECAST_STAGE, search_done=1.0))

    for round_index in range(1 + REPOLISH_ROUNDS):
        run = optimize(refined, options=polish, plan=[("polish", z)], callback=report if callback else None)
        runs.append(run)
        z = refined.variables.to_unit(run.x)
        if run.cancelled or run.iterations == 0:
            break
        if round_index and not (run.objective < runs[-2].objective - REPOLISH_GAIN * abs(runs[-2].objective)):
            break
    last = runs[-1]
    return refined, replace(
        last,
        method=result.method,
        iterations=result.iterations + sum(r.iterations for r in runs),
        history=list(result.history) + [h for r in runs for h in r.history],
        reason=f"{result.reason}; recast {len(sides)} sides and polished ({len(runs)} rounds)",
        evaluations=result.evaluations + sum(r.evaluations for r in runs),
        gradient_evaluations=result.gradient_evaluations + sum(r.gradient_evaluations for r in runs),
        seconds=result.seconds + sum(r.seconds for r in runs),
        starts=result.starts + len(runs),
        total_iterations=result.total_iterations + sum(r.total_iterations for r in runs),
        baseline_objective=last.baseline_objective,
        best_start=result.best_start,
        best_method=f"{result.best_method}, recast and polished",
        start_methods=list(result.start_methods) + ["polish"] * len(runs),
        start_objectives=list(result.start_objectives) + [r.objective for r in runs],
        start_designs=list(result.start_designs) + [r.x for r in runs],
        start_iterations=list(result.start_iterations) + [r.iterations for r in runs],
        start_evaluations=list(result.start_evaluations) + [r.evaluations for r in runs],
        workers=result.workers,
        warnings=list(dict.fromkeys(result.warnings + last.warnings)),
    )
