"""Optimization of a lighting design (paper §3.4, §4.4, §4.5) with scipy.optimize: the entry point.

``optimize(problem, options)`` runs one of ``problem.METHODS`` on a BoundProblem (evaluation.py) in
normalized coordinates z ∈ [0, 1]ⁿ (variables.py), on the objective divided by
f_scale = max(|f(x0)|, max_j |∂f/∂z_j(x0)|) (1 if both vanish), and on goal residuals normalized by the
goal's scale, so powers of 1000 W and reflectances of 0.5 look alike to the methods (penalty.py:
``lbfgsb``, ``paper``; constrained.py: ``slsqp``, ``trust-constr``). Inside, adjoint solves stop at
``OPTIMIZER_ADJOINT_TOLERANCE``, and lbfgsb's first round solves forward at a looser tolerance
(penalty.py, ``FORWARD_TOLERANCE_FACTOR``); the reported design is solved at the model's.

Multi-start (``start_plan``): ``multi_start`` starts, the first from the scene's values, the others from
points drawn uniformly in the normalized box with ``numpy.random.default_rng(seed)``.

Method ``auto`` (the default) searches in four stages, each start from a reset problem (no cached
evaluation, cold warm-starts; the hops' column cache keeps only solves that start cold, the same bits
in any process), so a start's result does not depend on which process ran it, and a start that
repeats one run before (the same method, point, iterations and penalty; a polish from within
``NEAR_REPEAT`` of an earlier polish's point) takes that one's outcome:

1. the starts of ``start_plan``: ``lbfgsb`` (augmented Lagrangian rounds) and the ``paper`` method (its
   stiff penalty) from the scene's values, further starts alternating from the random points, each at
   most ``FIRST_ITERATIONS`` iterations when stages 2–4 follow (they find a region; the polish
   refines it). Each start ends at the best point it saw (ranked as below) when that beats where its
   method stopped: lbfgsb's first rounds, whose multipliers are still off, can cross a better design
   than the one they settle in (measured on the conference room's *clear*, seed 3: 0.762 at the end,
   0.231 crossed).
2. hops from the best design so far (hops.py: ``hop_plan``'s turns of each spot and aims at the edges
   of its range, switches of each power, far ends of each reflectance, steps of each exponent;
   ``mirror_hops``' exchanges between two spots, ``exponent_swaps``' trades of two spots' beam widths,
   ``target_hops``' spots pointed at a lit goal's target with a beam as wide as it).
   At every hop the powers are solved again with the other variables held
   (``BoundProblem.power_subproblem``: influence factors, no radiosity solve per evaluation; SLSQP with
   the goals as constraints, whose rows on the powers are one matrix, from the hop's powers and from
   every power at ``SCAN_LEVELS``, the best kept; each source's solve kept in the problem's column
   cache, so a hop that turns one spot solves that spot's influence alone). A hop that beats the best by
   more than ``HOP_GAIN`` starts the next round (at most ``HOP_ROUNDS``: a round of ~30 hops takes 2–3 s
   on the conference room, so the hops walk on until no move gains). These are the discrete choices a
   gradient does not cross: which wall a spot is aimed at, which lamps stay on, which wall is light or
   dark, a wide or a narrow beam, which spot lights the task.
3. the best ``multi_start`` hops that are distinct (``DISTINCT``) from the design they hopped from
   polished (at most ``POLISH_ITERATIONS`` iterations of ``sqp``, sqp.py: every goal element in its
   model, so it stays at the goals instead of walking out of them and back as lbfgsb's augmented
   Lagrangian did; on the conference room's *clear*, seed 0, the whole default −1.3771 in 48 s against
   −1.3733 in 100 s with lbfgsb polishes of 150 iterations), and polished again, at most
   ``REPOLISH_ROUNDS`` times, while the best gains more than ``REPOLISH_GAIN`` (a restart's fresh
   curvature model and trust region let the design move on from where the last one had narrowed).

Stages 2 and 3 run again from the best design while the best gains more than ``REPOLISH_GAIN``, at
most ``SEARCH_CYCLES`` times a pass: a polished design has hops of its own that win (measured on the
conference room's *private*, seeds 0, 2, 3: −3.31 → −4.06, −3.95 → −4.56, −3.46 → −4.14; *clear*'s
spread over seeds 0–4 went from 4.6% to 1.6%).

4. Other lamps: the best design's hops (those its own hop round ran are not run again) and its lamps'
   substitutions (``hops.substitution_hops``: a lamp off while a spot's beam widens or narrows, or turns
   onto the task), those whose lamps on (``hops.lamps_on``: the free powers above ``hops.SWITCH_OFF``)
   are not the best design's, the best ``multi_start`` of them that are distinct polished as in stage
   3, and polished again only while the best of them beats the best design by ``REPOLISH_GAIN`` (on the
   conference room's *clear*, seed 0, three rounds went −1.08, −1.34, −1.36 and never passed its
   −1.373, at ~10 s a round). Which lamps carry the light is the choice a hop's value tells worst: the
   hop re-solves the powers with the spots still aimed for the old lamps. Measured on
   ``scripts/bench_optimize.py``'s office at seed 0: the cycles kept lamp 3 at 300 W (−60.54); lamp 7
   instead was a hop at −58.90 that no cycle polished, and polished it reached −63.65, −63.70. On the
   conference room's *private*, seed 3, the search ended with two lamps at the ceiling's cap (−4.2066):
   switching one off, its powers solved again, turned it back on, and only with the east spot's beam
   two exponent steps wider at once did the polishes reach the one-lamp family (−4.5200).

Stages 2–4 make a pass; when stage 4 gains more than ``REPOLISH_GAIN`` the search makes another pass
from its best design, at most ``SEARCH_PASSES`` in all: a design that lights other lamps has hops of its
own. Measured on the bench office at seed 1: the first pass ended at −45.30 (lamps 3 and 7 at 300 W,
stage 4's polish of a substitution); from there switching either lamp off and polishing reaches
−62.8 / −62.2, and the second pass found −61.78 (−42.59 with one pass and no substitutions). A pass
never ends worse than the one before: the result is the best of all starts.

The best is kept by one deterministic rule: first the starts whose goals are all satisfied, lowest
objective; else the least violation; ties to the lower start index. The result names the winning start
(``best_start``; ``best_method`` says which start a hop or polish went on from). Problems with work
planes or no free power skip stages 2–4 (a power subproblem's work-plane points would see the
scene's spot shapes).

Processes: with ``workers`` > 1 (default: all cores) and a plain Python interpreter (``sys.executable``
named python*: the CLI or scripts with the ``bpy`` module), the starts of each stage run in a ``spawn``
process pool (bpy is not fork-safe; a spawned worker imports only the engine and receives the pickled
problem: the model's arrays, rebuilding its Embree scene; while the processes fill the cores each
multiplies on one thread, the same bits as on more: solver.RowBlocks) and in the calling process: each
worker is handed the next start from the front of the list when its last one ends, and the calling
process runs, with the callback, the next from the back (``_Starts.run``); a worker whose calling process
is killed ends with it (``_exit_with_parent``). Inside the Blender binary (the panel, ``blender -b``) no
process is started: spawning would start Blender again, so the starts run one after another, with the
same result. A
``callback(info)`` after every iteration of the calling process's starts gets an ``IterationInfo``
(in method auto's search with its stage and the share of the planned stages done: the first starts,
then per pass and cycle its hops (their rounds splitting one share) and ``1 + REPOLISH_ROUNDS``
polishes, an equal share each, each pass's stage 4 hops and polishes as one more cycle);
returning True or "stop", or raising ``errors.Cancelled``, stops the run: the workers are terminated
and the best of the finished starts and the point reached so far is returned. Everything is
deterministic for a seed, whatever the number of workers and of cores.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import sys
import tempfile
import threading
import time
from collections import deque
from concurrent.futures import CancelledError, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np

from ..blas_threads import one_blas_thread, with_one_blas_thread
from ..problem import OptimizerOptions
from ..radiosity import Solution
from ..raycast import default_threads
from ..results import GoalResult, LightSetting, VariableResult
from ..variables import LightingState
from .evaluation import BoundProblem
from .hops import all_hops, lamps_on, substitution_hops
from .penalty import PAPER_PENALTY_WEIGHT
from .run import Run, Stop

# Adjoint solves inside the optimizers stop at this relative residual, and L-BFGS-B's tests are on f
# (measured on scripts/bench_optimize.py: an optimum as good, half the adjoint's GMRES steps). The
# gradient is then not 0.1% off everywhere: on the conference room from a cold start its error was
# 1.3–4.7% of the largest component, and a small component may change sign; 1e-6 did not make the seeds
# agree better (README, Known limits). BoundProblem.gradient outside an optimizer solves at the model's.
OPTIMIZER_ADJOINT_TOLERANCE = 1e-3
# Method auto (module docstring): the distance (max over normalized coordinates) below which two designs
# count as one basin, the polish's iterations, the rounds of hops and the least relative gain that starts
# another, the first stage's iterations, the polish's repeats and the least relative gain that repeats
# it (or the whole of stages 2 and 3, at most SEARCH_CYCLES times a pass), and the passes of stages 2–4
# (another while stage 4 gains).
DISTINCT = 0.05
POLISH_ITERATIONS = 60
HOP_ROUNDS = 10
FIRST_ITERATIONS = 100
REPOLISH_ROUNDS = 2
REPOLISH_GAIN = 2e-3
HOP_GAIN = 2e-3
SEARCH_CYCLES = 2
SEARCH_PASSES = 3
# A polish whose point is within this (max over normalized coordinates) of an earlier polish's, with the
# same iterations, repeats it (_Starts.run): sqp from there ends where that one ended. Measured on the
# conference room (*private* seed 0, *clear* seeds 0 and 3, 47 polishes): 13 polishes started within
# 1.2·10⁻⁴ of an earlier one (hops of a design the search had reached twice, 7·10⁻⁵ apart), and each
# ended within 1.3·10⁻⁵ (relative) of that one's objective; 17.8 s of the 139 s its starts took in one
# process. Not for hops: their SLSQP power solves ended 7% apart from points 10⁻⁶ apart.
NEAR_REPEAT = 1e-3
NEAR_REPEAT_METHODS = ("polish",)
# Hops' power subproblems: their method (SLSQP: the goals as constraints, whose rows on the powers are one
# matrix; measured on the conference room's *private*, seed 0, 30 hops from the default's design: 1.1 s
# and the best hop −4.16, against 16.9 s and −3.95 with lbfgsb's augmented Lagrangian rounds)
SCAN_METHOD = "slsqp"
# ... and its further starts: every power at these normalized levels. The powers' problem is not convex
# (which lamps carry the light): on *private*, seed 0, a mirror hop's powers led SLSQP to lamps 2 and 4
# (−2.74), every power at 0.5 to lamps 1 and 3 (−3.90).
SCAN_LEVELS = (0.5,)
# Hops' power subproblems share their sources' solves (the problem's column cache) up to this size.
COLUMN_CACHE_BYTES = 512 * 2**20
# A stopped run waits at most this long for the threads that fed its workers (_Starts.run).
FEEDER_JOIN_SECONDS = 5.0


@dataclass
class OptimizationResult:
    method: str
    x: np.ndarray
    variables: list[VariableResult]  # each free variable before and after
    lights: list[LightSetting]  # what to write back per light source
    objective: float
    terms: dict[str, float]
    goals: list[GoalResult]
    iterations: int  # of the kept start
    history: list[float]  # objective at the start point and after every iteration of the kept start
    converged: bool
    reason: str
    cancelled: bool
    feasible: bool  # every goal satisfied (within 1% of its value)
    unmet_goals: list[str]  # one line per unmet goal: which, achieved, by how much it misses
    evaluations: int
    gradient_evaluations: int
    seconds: float
    starts: int
    total_iterations: int
    baseline_objective: float
    baseline_terms: dict[str, float]
    state: LightingState
    solution: Solution
    warnings: list[str] = field(default_factory=list)
    best_start: int = 0  # the start kept (start_plan's index)
    best_method: str = ""  # its method
    start_methods: list[str] = field(default_factory=list)  # the method of every start run
    start_objectives: list[float] = field(default_factory=list)  # each finished start's objective
    start_designs: list[np.ndarray] = field(default_factory=list)  # ... and its design x
    # ... and its iterations and evaluations (both 0 for a start that repeats an earlier one: not run)
    start_iterations: list[int] = field(default_factory=list)
    start_evaluations: list[int] = field(default_factory=list)
    workers: int = 1  # processes that ran starts (1: all in the calling process)

    @property
    def kept_start(self) -> str:
        """Which start won, for messages: 'start 1 (paper)'."""
        return f"start {self.best_start} ({self.best_method})"


@dataclass
class _Outcome:
    index: int
    method: str
    rank: tuple
    x: np.ndarray
    objective: float
    converged: bool
    reason: str
    history: list[float]
    iterations: int
    evaluations: int
    gradient_evaluations: int
    z: np.ndarray  # x in normalized coordinates
    repeat_of: int | None = None  # a start that repeats an earlier one: that start's index (_Starts.run)
    process: int = 0  # the process that ran it (os.getpid()): which process took which start


def start_plan(method: str, starts: int, seed: int, z_initial: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """(method, z0) of every start (module docstring)."""
    rng = np.random.default_rng(seed)
    if method != "auto":
        return [(method, z_initial)] + [(method, rng.random(len(z_initial))) for _ in range(starts - 1)]
    plan = [("lbfgsb", z_initial), ("paper", z_initial)][:starts]
    plan += [("lbfgsb" if k % 2 == 0 else "paper", rng.random(len(z_initial))) for k in range(2, starts)]
    return plan


# Method auto's plan for progress reports: the first starts, then per pass and cycle its hops (one share,
# split among its rounds) and polishes, each an equal share of the bar, and each pass's stage 4 as one
# more cycle (a stage or pass that is not needed is skipped, so the bar jumps ahead).
_CYCLE_STEPS = 1 + 1 + REPOLISH_ROUNDS
_PLAN_STEPS = 1 + SEARCH_PASSES * (SEARCH_CYCLES + 1) * _CYCLE_STEPS  # per pass its cycles, then stage 4


def _plan_step(label: str, step: float, width: float = 1.0) -> tuple[str, float, float]:
    """(label, share of the plan done before, after) of the plan's ``step`` (0: the first starts) that
    takes ``width`` of a step."""
    return label, step / _PLAN_STEPS, (step + width) / _PLAN_STEPS


def _gains(after: tuple, before: tuple, gain: float) -> bool:
    """A rank ``after`` (Run.rank) that beats ``before``: when both are feasible, an objective lower by
    more than ``gain`` of its size; else simply a better rank."""
    if after[0] == 0 and before[0] == 0:
        return after[1] < before[1] - gain * abs(before[1])
    return after < before


def _distinct_best(outcomes: list[_Outcome], count: int, taken: list[np.ndarray] = ()) -> list[_Outcome]:
    """Up to ``count`` outcomes by rank (ties to the lower index), each more than ``DISTINCT`` (max
    normalized distance) from those picked before and from the points ``taken``: other basins."""
    picked: list[_Outcome] = []
    zs = list(taken)
    for o in sorted(outcomes, key=lambda o: (o.rank, o.index)):
        if len(picked) == count:
            break
        if all(np.max(np.abs(o.z - z)) > DISTINCT for z in zs):
            picked.append(o)
            zs.append(o.z)
    return picked


def _other_lamps(hopped: list[_Outcome], best: _Outcome, power: np.ndarray, count: int) -> list[_Outcome]:
    """Stage 4's picks: up to ``count`` of the best design's hops whose lamps on (``hops.lamps_on``) are not
    the best design's, by rank and distinct (``_distinct_best``) from it and from each other."""
    own = lamps_on(best.z, power)
    return _distinct_best([o for o in hopped if lamps_on(o.z, power) != own], count, [best.z])


def processes_available() -> bool:
    """Worker processes can be spawned: a plain Python interpreter, not the Blender binary."""
    return os.path.basename(sys.executable or "").lower().startswith("python")


def _trim_columns(cache: dict):
    """Drop the oldest of a column cache's solves past COLUMN_CACHE_BYTES."""
    size = sum(r.nbytes + h.nbytes for r, h, _ in cache.values())
    while cache and size > COLUMN_CACHE_BYTES:
        r, h, _ = cache.pop(next(iter(cache)))
        size -= r.nbytes + h.nbytes


def _scan_start(problem, index, z0, max_iterations, penalty_weight, callback=None, t_start=None,
                iteration0=0) -> _Outcome:
    """A hop (method "scan"): the powers optimized (``SCAN_METHOD``) with every other variable held at
    z0's values, on the power subproblem (influence factors, no solve per evaluation; the sources' solves
    shared with earlier hops through the problem's column cache), from the hop's powers and from each of
    ``SCAN_LEVELS`` (every power there), the best kept (ranked as the starts, ties to the earlier). The
    outcome is ranked on the subproblem's own evaluation: its influence factors are the whole problem's
    radiosity at that shape, split by source, so no solve of the whole problem is made for it (one
    cold solve per hop, 9 ms of its ~100 on the conference room); a stage that starts from it, and the
    final result, evaluate it on the whole problem."""
    x0 = problem.variables.from_unit(np.clip(z0, 0.0, 1.0))
    sub = problem.power_subproblem(x0, problem.column_cache)
    _trim_columns(problem.column_cache)
    zs = sub.variables.to_unit(problem.powers_of(x0, sub))
    runs, stopped = [], None
    for z in [zs] + [np.full(len(zs), level) for level in SCAN_LEVELS]:
        try:
            runs.append(_run_start(sub, index, SCAN_METHOD, z, max_iterations, True, penalty_weight, callback,
                                   t_start, iteration0 + sum(o.iterations for o in runs)))
        except _Cancelled as stop:
            runs.append(stop.outcome)
            stopped = stop
            break
    o = min(runs, key=lambda o: o.rank)  # (min keeps the first of equals)
    x = problem.with_powers(x0, sub, o.x)
    outcome = _Outcome(index, "scan", o.rank, x, o.objective, o.converged, o.reason, o.history,
                       sum(r.iterations for r in runs), sum(r.evaluations for r in runs),
                       sum(r.gradient_evaluations for r in runs), problem.variables.to_unit(x),
                       process=os.getpid())
    if stopped is not None:
        raise _Cancelled(outcome)
    return outcome


def _run_start(problem, index, method, z0, max_iterations, keep_best, penalty_weight, callback=None,
               t_start=None, iteration0=0) -> _Outcome:
    """One start from a reset problem (the same in any process). ``keep_best``: the start ends at the best
    point it saw (Run.rank) if that beats where the method stopped (method auto's stages)."""
    if method == "scan":
        return _scan_start(problem, index, z0, max_iterations, penalty_weight, callback, t_start, iteration0)
    problem.reset()
    evaluations0, gradients0 = problem.evaluations, problem.gradient_evaluations
    saved_adjoint, problem.adjoint_tolerance = problem.adjoint_tolerance, OPTIMIZER_ADJOINT_TOLERANCE
    try:
        run = Run(problem, method, max_iterations, callback, penalty_weight,
                  time.perf_counter() if t_start is None else t_start)
        run.iteration = iteration0
        run.begin_start(index)
        try:
            z, converged, reason = run.solve(np.clip(z0, 0.0, 1.0))
        except Stop:
            z, converged, reason = run.best_z, False, "cancelled"
            stopped = True
        else:
            stopped = False
        ev = problem.evaluate(run.x_of(z))  # the method's end point (cancelled: the best point seen)
        if keep_best and not stopped and run.best_rank < run.rank(ev):
            z = run.best_z
            ev = problem.evaluate(run.x_of(z))
            reason = f"{reason}; the best point seen kept"
        outcome = _Outcome(index, method, run.rank(ev), ev.x.copy(), ev.objective, converged, reason,
                           list(run.history), run.start_iterations, problem.evaluations - evaluations0,
                           problem.gradient_evaluations - gradients0,
                           np.clip(np.asarray(z, dtype=np.float64), 0.0, 1.0), process=os.getpid())
    finally:
        problem.adjoint_tolerance = saved_adjoint
    if stopped:
        raise _Cancelled(outcome)
    return outcome


def _stop(pool: ProcessPoolExecutor):
    """Shut the pool down without waiting for starts still running (a cancelled run)."""
    processes = list(getattr(pool, "_processes", {}).values())  # the executor has no public kill
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join()


class _Cancelled(Exception):
    def __init__(self, outcome: _Outcome):
        super().__init__("cancelled")
        self.outcome = outcome


_WORKER_PROBLEM = None  # the problem of a worker process (_init_worker)


def _init_worker(path: str):
    global _WORKER_PROBLEM
    # one BLAS thread for the worker's life, as in the calling process's optimize (blas_threads.py)
    one_blas_thread().__enter__()
    threading.Thread(target=_exit_with_parent, daemon=True, name="radiopt-parent-watch").start()
    with open(path, "rb") as f:
        _WORKER_PROBLEM = pickle.load(f)


def _exit_with_parent():
    """A worker's watch (a daemon thread): when the calling process is gone without stopping the pool
    (killed, crashed, out of memory), the worker ends too. Without it a worker finished the start it had
    and then waited for work for ever, holding its copy of the model (measured: a *private* run's worker
    after its calling process got SIGKILL)."""
    parent = multiprocessing.parent_process()
    if parent is not None:
        parent.join()  # returns when the calling process's end of the pipe closes
        os._exit(1)


def _worker_start(args) -> _Outcome:
    return _run_start(_WORKER_PROBLEM, *args)


def _repeat_key(start: tuple) -> tuple:
    """What decides a start's outcome (index aside: every start begins from a reset problem)."""
    _, method, z0, max_iterations, keep_best, penalty_weight = start
    return method, np.asarray(z0, dtype=np.float64).tobytes(), max_iterations, keep_best, penalty_weight


class _Starts:
    """Runs lists of starts: with ``n_workers`` > 1 in a spawn process pool (made once, for every stage)
    besides the calling process, which runs (with the callback) the starts from the end of the list
    while the workers take them from the front, one at a time (``run``). A start that repeats one run
    before (the same method, point, iterations and penalty: a turn clipped onto the range's edge that an
    edge hop also makes, a polish of a design that its last polish left where it was) is not run again:
    its outcome is the earlier one's under its own index (``repeat_of``), which is what running it would
    give, bit for bit. A polish within ``NEAR_REPEAT`` of an earlier polish's point repeats it too (a hop
    of a design the search reached twice, a few 10⁻⁵ apart): its outcome is that one's, which running
    it gives to ~10⁻⁵."""

    def __init__(self, problem: BoundProblem, n_workers: int, penalty_weight: float, callback, t_start: float):
        self.problem, self.n_workers, self.penalty_weight = problem, n_workers, penalty_weight
        self.callback, self.t_start = callback, t_start
        self.pool: ProcessPoolExecutor | None = None
        self.problem_file: str | None = None
        self.reported = 0  # iterations the callback was told of
        self.known: dict[tuple, _Outcome] = {}  # outcomes by _repeat_key
        self.points: dict[tuple, list] = {}  # per (method, iterations, ...) its starts' (z0, key) (_near_repeat)

    def _near_repeat(self, start: tuple) -> tuple:
        """``start``'s repeat key (``_repeat_key``); for a method of ``NEAR_REPEAT_METHODS``, the key of
        the first start of that method, iterations and penalty whose point is within ``NEAR_REPEAT`` of
        its own, when one was planned before (in an earlier list or earlier in this one)."""
        key = _repeat_key(start)
        method, z0 = start[1], np.asarray(start[2], dtype=np.float64)
        if method not in NEAR_REPEAT_METHODS:
            return key
        points = self.points.setdefault((method, *key[2:]), [])
        for z, earlier in points:
            if np.max(np.abs(z - z0)) <= NEAR_REPEAT:
                return earlier
        points.append((z0.copy(), key))
        return key

    def earlier(self, method: str, z0: np.ndarray, max_iterations: int) -> _Outcome | None:
        """The outcome of a start (ending at its best point) that ran before with this method, point and
        iterations, if one did."""
        return self.known.get(_repeat_key((None, method, z0, max_iterations, True, self.penalty_weight)))

    def __enter__(self):
        if self.n_workers > 1:
            # The problem goes to the workers through a temporary file, not the spawn pipe: a worker that
            # fails while starting then breaks the pool (its starts run here) instead of blocking the pipe.
            with tempfile.NamedTemporaryFile("wb", suffix=".radiopt-problem", delete=False) as f:
                pickle.dump(self.problem, f, protocol=pickle.HIGHEST_PROTOCOL)
                self.problem_file = f.name
            self.pool = ProcessPoolExecutor(self.n_workers - 1, mp_context=multiprocessing.get_context("spawn"),
                                            initializer=_init_worker, initargs=(self.problem_file,))
        return self

    def __exit__(self, kind, value, traceback):
        if self.pool is not None:
            if kind is None:  # every start is in: let the workers and the pool's own thread end cleanly
                self.pool.shutdown(wait=True)
            else:  # failing: do not wait for starts still running
                _stop(self.pool)
        if self.problem_file is not None:
            os.unlink(self.problem_file)
        return False

    def run(self, starts: list[tuple], outcomes: list[_Outcome], stage: tuple[str, float, float] | None = None) -> bool:
        """Run ``starts`` ((index, method, z0, max_iterations, keep_best) each), append their outcomes;
        True if the callback stopped the run (the workers are then stopped, the finished starts kept).
        ``stage``: (label, share done before, share done after) of method auto's plan, for the callback's
        ``IterationInfo.stage`` and ``search_done`` (advanced by the starts finished in any process).

        Each worker holds one start at a time: a thread per worker (``_feed``) hands it the first start
        left at the front of the list when its last one ends, while this process takes the last one left
        at the back (without workers it runs them in the list's order). Offered all at once, the pool
        had queued starts for a worker that was not free (a queued start cannot be taken back), or this
        process had taken them back before the pool queued any: measured on the conference room's
        *private*, seed 4, a polish round's two 150-iteration polishes ran one after the other in this
        process (9.4 + 10.1 s) while the worker waited."""
        planned = [(i, m, z0, its, keep, self.penalty_weight) for i, m, z0, its, keep in starts]
        key_of = {a[0]: self._near_repeat(a) for a in planned}
        first_of: dict[tuple, int] = {}  # each key's first start in this list
        for a in planned:
            first_of.setdefault(key_of[a[0]], a[0])
        left = deque(a for a in planned if key_of[a[0]] not in self.known and first_of[key_of[a[0]]] == a[0])
        n_left, n0 = len(left), len(outcomes)
        lock, stopping = threading.Lock(), threading.Event()
        done_elsewhere: list[_Outcome] = []  # the workers' outcomes
        failed: list[tuple] = []  # starts whose worker could not run them (they run here)
        errors: list[BaseException] = []
        callback = self.callback
        if stage is not None and callback is not None:
            label, lo, hi = stage

            def callback(info, report=self.callback):
                info.stage = label
                finished = len(outcomes) - n0 + len(done_elsewhere)
                info.search_done = lo + (hi - lo) * min(finished, n_left) / max(n_left, 1)
                return report(info)
        feeders = []
        for _ in range(self.n_workers - 1 if self.pool is not None else 0):
            if not left:
                break
            # the first start of each worker is taken here, before this process takes any: the split of
            # the first ones does not depend on when the threads get going
            feeders.append(threading.Thread(target=self._feed, daemon=True, name="radiopt-start-feeder", args=(
                self.pool, left.popleft(), left, lock, stopping, done_elsewhere, failed, errors)))
            feeders[-1].start()
        cancelled = False
        while not errors:
            with lock:
                if not left:
                    break
                a = left.pop() if feeders else left.popleft()  # alone: in the list's order
            try:
                outcomes.append(_run_start(self.problem, *a, callback=callback, t_start=self.t_start,
                                           iteration0=self.reported))
            except _Cancelled as stop:
                outcomes.append(stop.outcome)
                cancelled = True
            self.reported += outcomes[-1].iterations  # the callback's iteration count runs on over stages
            if cancelled:
                break
        if cancelled or errors:
            stopping.set()
            if self.pool is not None:
                _stop(self.pool)
                self.pool = None
        for thread in feeders:
            thread.join(FEEDER_JOIN_SECONDS if stopping.is_set() else None)
        if errors:
            raise errors[0]
        with lock:
            outcomes.extend(done_elsewhere)
        if not cancelled:
            for a in failed:  # a worker could not start (or died): its start runs here
                outcomes.append(_run_start(self.problem, *a))
        ran = {o.index for o in outcomes[n0:]}
        self.known.update((key_of[o.index], o) for o in outcomes[n0:])
        for a in planned:
            earlier = self.known.get(key_of[a[0]])
            if a[0] not in ran and earlier is not None:  # a repeat (of a start that finished)
                outcomes.append(replace(earlier, index=a[0], repeat_of=earlier.index, evaluations=0,
                                        gradient_evaluations=0))
        return cancelled

    @staticmethod
    def _feed(pool, a, left: deque, lock, stopping, done: list, failed: list, errors: list):
        """One worker's thread (``run``): start ``a`` sent to the pool and waited for, then the next from
        the front of ``left``, until none is left or the run stops. A broken pool (a worker that could
        not start, or died) leaves the start to the calling process (``failed``), and the starts left to
        it; a start that raised in the worker raises there (``errors``)."""
        while a is not None and not stopping.is_set():
            try:
                future = pool.submit(_worker_start, a)
            except RuntimeError:  # BrokenProcessPool (a RuntimeError), or a pool shut down by a stop
                if not stopping.is_set():
                    failed.append(a)
                return
            try:
                outcome = future.result()
            except (BrokenProcessPool, CancelledError):
                if not stopping.is_set():
                    failed.append(a)
                return
            except BaseException as exc:
                if not stopping.is_set():
                    errors.append(exc)
                return
            with lock:
                done.append(outcome)
                a = left.popleft() if left else None


@contextmanager
def _one_thread_each(problem: BoundProblem, n_workers: int):
    """While ``n_workers`` > 1 processes fill the cores, each multiplies on one thread (the same bits:
    solver.RowBlocks); set before the problem is pickled for the workers, given back after. Measured on
    the conference room: two 60-iteration polishes side by side 3.4–3.7 s each against 3.6–3.9 s with two
    threads each; a whole default run within noise (65 and 77 s against 72 and 75 s)."""
    before = problem.model.transport.set_threads(1) if n_workers > 1 else None
    try:
        yield
    finally:
        if before is not None:
            problem.model.transport.set_threads(before)


@with_one_blas_thread
def optimize(
    problem: BoundProblem,
    method: str = "lbfgsb",
    max_iterations: int = 200,
    starts: int = 1,
    seed: int = 0,
    callback=None,
    penalty_weight: float = PAPER_PENALTY_WEIGHT,
    options: OptimizerOptions | None = None,
    workers: int | None = 1,
    plan: list[tuple[str, np.ndarray]] | None = None,
) -> OptimizationResult:
    """Optimize a BoundProblem with ``options`` (or the method, iterations and starts given one by one,
    checked as the spec's ``optimizer`` section is); see the module docstring. ``workers``: processes
    for the starts when ``options`` are not given (None: all cores). ``plan``: the starts as
    (method, z0) pairs instead of ``start_plan``'s (a benchmark's wide search on the same model; no
    hops)."""
    if options is None:
        options = OptimizerOptions.checked({"method": method, "max_iterations": max_iterations,
                                            "multi_start": starts, "workers": workers})
    t_start = time.perf_counter()
    v = problem.variables
    z_initial = v.to_unit(v.initial)
    searched = plan is None and options.method == "auto"
    power = np.array([label == "power" for _, label in v.names], dtype=bool)
    hops = searched and power.any() and not problem.planes
    first = plan if plan is not None else start_plan(options.method, options.multi_start, seed, z_initial)
    n_workers = min(max(len(first), options.multi_start), options.workers or default_threads())
    if n_workers > 1 and not processes_available():
        n_workers = 1
    outcomes: list[_Outcome] = []
    origin: dict[int, int] = {}  # a start of a later stage: the start whose design it went on from
    with (_one_thread_each(problem, n_workers),
          _Starts(problem, n_workers, penalty_weight, callback, t_start) as starts):

        def polish_rounds(picked: list[_Outcome], label: str, step: int, overtake: tuple | None = None) -> bool:
            """Stage 3 (and 4's): ``picked`` polished, and again while the best of them gains more than
            REPOLISH_GAIN (at most REPOLISH_ROUNDS times) and, with ``overtake`` (a rank), beats that by
            as much, from plan step ``step``. Cancelled?"""
            for round_index in range(1 + REPOLISH_ROUNDS):
                if not picked:
                    break
                stage = [(len(outcomes) + j, "polish", o.z, min(options.max_iterations, POLISH_ITERATIONS), True)
                         for j, o in enumerate(picked)]
                origin.update({a[0]: o.index for a, o in zip(stage, picked, strict=True)})
                if starts.run(stage, outcomes, _plan_step(f"polish, {label}, round {round_index + 1}",
                                                          step + round_index)):
                    return True
                before = min(o.rank for o in picked)
                sources = {o.index: o for o in picked}
                picked = sorted(outcomes[-len(stage):], key=lambda o: o.index)  # in start order, as in any process
                for o in picked:
                    if o.iterations == 0:
                        # no step taken: the design it started from (re-evaluated cold, its last bits differ),
                        # which must not win over that design's own start (the report's history would be empty)
                        o.rank, o.objective = sources[origin[o.index]].rank, sources[origin[o.index]].objective
                after = min(o.rank for o in picked)
                if round_index and not _gains(after, before, REPOLISH_GAIN):
                    break
                if overtake is not None and not _gains(after, overtake, REPOLISH_GAIN):
                    break
            return False

        first_iterations = min(options.max_iterations, FIRST_ITERATIONS) if hops else options.max_iterations
        stage = [(i, m, z0, first_iterations, searched or plan is not None) for i, (m, z0) in enumerate(first)]
        cancelled = starts.run(stage, outcomes, _plan_step("first starts", 0) if hops else None)
        for search_pass in range(SEARCH_PASSES if hops else 0):
            if cancelled:
                break
            slot = search_pass * (SEARCH_CYCLES + 1)  # the pass's first step of the plan: its cycles, then stage 4
            for within in range(SEARCH_CYCLES):
                cycle = search_pass * SEARCH_CYCLES + within
                # Hops from the best design: each spot turned, each power switched, ..., the powers solved
                # again at that shape (power subproblems, no solve per evaluation); again from a hop that won
                # by more than HOP_GAIN, at most HOP_ROUNDS times; then the best distinct hops polished, and
                # polished again while that gains; then all of it again from the best design, while that gains.
                base = best = min(outcomes, key=lambda o: (o.rank, o.index))
                n_before = len(outcomes)
                first_step = 1 + (slot + within) * _CYCLE_STEPS
                for hop_round in range(HOP_ROUNDS):
                    stage = [(len(outcomes) + j, "scan", z, options.max_iterations, True)
                             for j, z in enumerate(all_hops(problem, best.z))]
                    origin.update({a[0]: best.index for a in stage})
                    step = _plan_step(f"hops, cycle {cycle + 1}, round {hop_round + 1}",
                                      first_step + hop_round / HOP_ROUNDS, 1 / HOP_ROUNDS)
                    cancelled = starts.run(stage, outcomes, step)
                    won = min(outcomes[-len(stage):], key=lambda o: (o.rank, o.index))
                    if cancelled or not _gains(won.rank, best.rank, HOP_GAIN):
                        break
                    best = won
                picked = [] if cancelled else _distinct_best(outcomes[n_before:], options.multi_start, [base.z])
                if not cancelled:
                    cancelled = polish_rounds(picked, f"cycle {cycle + 1}", first_step + 1)
                if cancelled or not _gains(min(o.rank for o in outcomes), base.rank, REPOLISH_GAIN):
                    break
            if cancelled:
                break
            # Stage 4: the best design's hops that light other lamps (most run already, in its hop round)
            # and its lamps' substitutions, the best of them polished as the cycles polish theirs; another
            # pass of cycles and stage 4 from the best design when that gained.
            best = min(outcomes, key=lambda o: (o.rank, o.index))
            moves = all_hops(problem, best.z) + substitution_hops(problem, best.z)
            fresh = [z for z in moves if starts.earlier("scan", z, options.max_iterations) is None]
            stage = [(len(outcomes) + j, "scan", z, options.max_iterations, True) for j, z in enumerate(fresh)]
            origin.update({a[0]: best.index for a in stage})
            step = 1 + (slot + SEARCH_CYCLES) * _CYCLE_STEPS
            label = "other lamps" + (f" (pass {search_pass + 1})" if search_pass else "")
            cancelled = starts.run(stage, outcomes, _plan_step(f"hops, {label}", step))
            if not cancelled:
                hopped = [starts.earlier("scan", z, options.max_iterations) for z in moves]
                cancelled = polish_rounds(_other_lamps(hopped, best, power, options.multi_start), label,
                                          step + 1, overtake=best.rank)
            if cancelled or not _gains(min(o.rank for o in outcomes), best.rank, REPOLISH_GAIN):
                break
    problem.column_cache.clear()
    n_planned = len(outcomes) if not cancelled else len(first)
    outcomes.sort(key=lambda o: o.index)
    best = min(outcomes, key=lambda o: (o.rank, o.index))
    converged, reason = best.converged, best.reason
    if cancelled:
        converged, reason = False, "cancelled"
    problem.reset()  # the final evaluation as any process would make it
    x = best.x
    ev = problem.evaluate(x)
    goals = problem.goal_results(ev)
    unmet = [
        g.miss(val) for g, val, r in zip(problem.goals, ev.goal_exact, goals, strict=True) if not r.satisfied
    ]
    by_index = {o.index: o for o in outcomes}
    best_method = best.method
    if best.index in origin:
        came_from = by_index[origin[best.index]]
        best_method = f"{best.method} from start {came_from.index} ({came_from.method})"
    if n_planned > 1 and not cancelled:
        reason = f"start {best.index} ({best_method}) of {n_planned}: {reason}"
    if unmet and not cancelled:
        reason = f"{reason}; goals not met: " + "; ".join(unmet)
    return OptimizationResult(
        method=options.method,
        x=x,
        variables=v.results(x),
        lights=v.light_settings(x),
        objective=ev.objective,
        terms=dict(ev.terms),
        goals=goals,
        iterations=best.iterations,
        history=best.history,
        converged=bool(converged),
        reason=reason,
        cancelled=cancelled,
        feasible=not unmet,
        unmet_goals=unmet,
        evaluations=sum(o.evaluations for o in outcomes),
        gradient_evaluations=sum(o.gradient_evaluations for o in outcomes),
        seconds=time.perf_counter() - t_start,
        starts=len(outcomes),
        total_iterations=sum(o.iterations for o in outcomes if o.repeat_of is None),
        baseline_objective=problem.start.objective,
        baseline_terms=dict(problem.start.terms),
        state=ev.state,
        solution=ev.solution,
        warnings=list(v.warnings),
        best_start=best.index,
        best_method=best_method,
        start_methods=[o.method for o in outcomes],
        start_objectives=[o.objective for o in outcomes],
        start_designs=[o.x for o in outcomes],
        start_iterations=[0 if o.repeat_of is not None else o.iterations for o in outcomes],
        start_evaluations=[o.evaluations for o in outcomes],
        workers=n_workers,
    )
