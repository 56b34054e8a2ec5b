"""Progress of a study by measured work, monotone, with a time estimate (the panel's bar and the CLI's
lines).

Two phases: building the model (meshing, direct light, form factors: each stage's own done fraction by
its work, weighted by BUILD_WEIGHTS), then the optimizer's iterations. The build fills the first
``FORM_FACTOR_SHARE`` of the bar of an optimization (all of it for a baseline). During the
optimization the iterations still to come are estimated from the convergence: the relative change of
the objective plus the worst goal violation, ``m_k``, falls roughly geometrically; its rate over the
last iterations (a least-squares line through log m) gives the iterations until ``m`` reaches
``CONVERGED`` (at least a quarter of those done, at most the iterations left); the estimated total is
smoothed from iteration to iteration. The bar is ``k / total`` of the optimizer's share, never moves
back, and stays below 1 until the study ends; the time left is ``(total − k) × the measured time per
iteration``. Method auto's search (optimize/multistart.py) runs far more iterations than one start's
budget over its stages; its iterations carry the share of its planned stages done, which the bar then
follows, without a time estimate.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

FORM_FACTOR_SHARE = 0.2  # of an optimization's bar: building the model
# the model's stages in the order RadiosityModel runs them, with their share of its build (measured on
# scripts/bench_scale.py's office: meshing ~10%, direct light ~40%, form factors ~50% of the CPU time)
BUILD_WEIGHTS = {"meshing": 0.1, "direct_light": 0.4, "form_factors": 0.5}
CONVERGED = 1e-9  # relative objective change + violation at which an optimizer stops, roughly
RATE_WINDOW = 10  # iterations the convergence rate is measured over
MIN_REMAINING_SHARE = 0.25  # at least this share of the iterations done is assumed still to come
SMOOTHING = 0.3  # weight of a new estimate of the total iterations (the rest: the previous estimate)
NOT_DONE = 0.99  # the bar's largest value before the study ends


@dataclass
class ProgressState:
    fraction: float  # 0..1, monotone
    seconds_left: float | None  # None while unknown
    text: str  # e.g. "Form factors 40%", "Iteration 12 (about 25 more)"

    def describe(self) -> str:
        left = "" if self.seconds_left is None else f", about {format_seconds(self.seconds_left)} left"
        return f"{self.text}{left}"


def format_seconds(seconds: float) -> str:
    seconds = max(0.0, float(seconds))
    if seconds < 60:
        return f"{seconds:.0f} s"
    return f"{seconds // 60:.0f} min {seconds % 60:02.0f} s"


class StudyProgress:
    """Feed it ``form_factors(fraction)`` and ``iteration(k, objective, violation)``; read ``state``.
    ``optimizing``: the study optimizes after its form factors (else they are all the work)."""

    def __init__(self, max_iterations: int = 200, optimizing: bool = True, clock=time.perf_counter):
        self.max_iterations = max(int(max_iterations), 1)
        self.share = FORM_FACTOR_SHARE if optimizing else 1.0
        self.clock = clock
        self.t0 = clock()
        self.t_optimize: float | None = None  # when the first iteration was reported (and its number)
        self.k_first = 0
        self.measures: list[float] = []
        self.last_objective: float | None = None
        self.total_estimate: float | None = None
        self.state = ProgressState(0.0, None, "Starting")

    def _advance(self, fraction: float, seconds_left, text: str) -> ProgressState:
        fraction = max(self.state.fraction, min(fraction, NOT_DONE))
        self.state = ProgressState(fraction, seconds_left, text)
        return self.state

    def form_factors(self, fraction: float) -> ProgressState:
        """The model's build as one fraction (the form factors of old, and a study's first phase)."""
        fraction = min(max(float(fraction), 0.0), 1.0)
        elapsed = self.clock() - self.t0
        left = elapsed * (1 - fraction) / fraction if fraction > 0 else None
        return self._advance(self.share * fraction, left, f"Form factors {100 * fraction:.0f}%")

    def build(self, stage: str, fraction: float) -> ProgressState:
        """A stage of the model's build (RadiosityModel's progress: meshing, direct_light, form_factors)
        at its own done fraction; other stages (gathering, writing) keep the bar and name the stage."""
        if stage not in BUILD_WEIGHTS:
            return self._advance(self.state.fraction, None,
                                 f"{stage.replace('_', ' ').capitalize()} {100 * fraction:.0f}%")
        fraction = min(max(float(fraction), 0.0), 1.0)
        names = list(BUILD_WEIGHTS)
        done = sum(BUILD_WEIGHTS[s] for s in names[:names.index(stage)]) + BUILD_WEIGHTS[stage] * fraction
        elapsed = self.clock() - self.t0
        left = elapsed * (1 - done) / done if done > 0 else None
        return self._advance(self.share * done, left, f"{stage.replace('_', ' ').capitalize()} {100 * fraction:.0f}%")

    def remaining_iterations(self, k: int) -> float:
        """Iterations still to come, from the convergence of the last ``RATE_WINDOW`` measures."""
        left = max(self.max_iterations - k, 0)
        m = [v for v in self.measures[-RATE_WINDOW:] if v > 0]
        if len(m) < 3:
            return float(left)
        y = [math.log(v) for v in m]
        n = len(y)
        xbar, ybar = (n - 1) / 2, sum(y) / n
        slope = sum((i - xbar) * (v - ybar) for i, v in enumerate(y)) / sum((i - xbar) ** 2 for i in range(n))
        current = ybar + slope * (n - 1 - xbar)
        if slope >= 0:
            return float(left)
        return float(min(left, max(1.0, (math.log(CONVERGED) - current) / slope)))

    def iteration(self, k: int, objective: float, violation: float = 0.0, stage: str = "",
                  search_done: float | None = None) -> ProgressState:
        """An optimizer's iteration ``k``. Method auto's search passes its ``stage`` and the share of its
        planned stages done (``search_done``): the bar follows that plan, and no time is estimated (the
        stages differ in cost, and the ones not needed are skipped)."""
        if search_done is not None:
            return self._advance(self.share + (1 - self.share) * float(search_done), None,
                                 f"Search: {stage}, iteration {k}")
        now = self.clock()
        if self.t_optimize is None:
            self.t_optimize, self.k_first = now, k
        if self.last_objective is not None:
            change = abs(objective - self.last_objective) / max(abs(objective), 1e-12)
            self.measures.append(change + max(float(violation), 0.0))
        self.last_objective = float(objective)
        left_at_most = max(self.max_iterations - k, 0)
        estimate = k + min(left_at_most, max(self.remaining_iterations(k), MIN_REMAINING_SHARE * k))
        self.total_estimate = estimate if self.total_estimate is None else \
            (1 - SMOOTHING) * self.total_estimate + SMOOTHING * estimate
        self.total_estimate = min(max(self.total_estimate, float(k)), float(self.max_iterations))
        remaining = self.total_estimate - k
        per_iteration = (now - self.t_optimize) / (k - self.k_first) if k > self.k_first else None
        left = None if per_iteration is None else remaining * per_iteration
        done = k / self.total_estimate if self.total_estimate > 0 else 1.0
        return self._advance(self.share + (1 - self.share) * done, left,
                             f"Iteration {k} (about {remaining:.0f} more)")

    def finish(self) -> ProgressState:
        self.state = ProgressState(1.0, 0.0, "Done")
        return self.state
