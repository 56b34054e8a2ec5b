"""``sqp``: a trust-region SQP that sees every goal element by element, with an exact first-order model.

At each iterate z the problem's ``sensitivities`` give the objective's gradient and every constraint
row's (``BoundProblem.constraint_rows``: each element of a ``min >=``, ``max <=``, ``uniformity >=`` or
``ratio <=`` goal, one row per other goal), all variables' changes solved as delta systems in one
lockstep solve (warm-started from the last iterate's). The step d solves the elastic quadratic program

    min  g·d + ½ dᵀB d + ν t     s.t.  c_r + J_r d ≤ t  (rows within ``ROW_MARGIN`` of their bound),
         t ≥ 0,  0 ≤ z + d ≤ 1,  |d|∞ ≤ Δ

(SLSQP on the QP, a problem it solves exactly; t keeps it feasible when the linearized goals cannot
all be met within Δ). B is a damped BFGS approximation of the Lagrangian's Hessian, its multipliers
the QP's (non-negative least squares on the rows it keeps active: scipy < 1.16's SLSQP reports none).
The step is kept when the merit φ = f/f_scale + ν · max(0, max_r c_r − ``MERIT_SLACK``) falls by more
than ``ACCEPT`` of the model's prediction; Δ shrinks to ``SHRINK`` × the step below ``POOR`` and
doubles above ``GOOD`` when the step reached Δ's edge. ν stays above ``NU_MARGIN`` × Σ λ (an exact
penalty), and it is raised (``_steer``) until each step removes a share of the linearized violation
that the best step within Δ can remove: the QP's slack is otherwise a cheap way to buy objective where
the objective's gradient outgrows ν (found on a living room whose washer's hot spot put *clear* at 10⁵
of its start's scale: the recast polish stopped at once, 5% under a goal that one more lamp would meet).
``MERIT_SLACK`` (10⁻³ of each goal's scale, far inside the 1% a goal is met within) lets a step trade a
violation of the linearization's second-order size for a lower objective: with an exact penalty on every
violation, steps near active goals were rejected again and again (Maratos), and a polish crawled at Δ ~
10⁻³.

Why: the penalty methods see a goal only after a trial step has crossed it (penalty.py), and their
line searches spend most evaluations in front of a stiff penalty's wall; SLSQP with an active set
(constrained.py) sees ~24 elements per goal, and its first steps left the others far behind. Here every
iterate's model holds every element, so a step lands where the goals hold to first order.

Measured on the conference room's *clear* (seed 4), four polishes from the same four hops of a default's
design: −1.356, −1.339, −1.339, −1.106 in 25.5 s (23, 47, 56 and 60 iterations), against the previous
polish, L-BFGS-B's augmented Lagrangian from μ = 10³ (and the ratio goal through its soft maximum),
−1.340, −1.260, −1.111, −0.605 in 22.8 s (150 iterations each).

Takes a ``run.Run`` and returns (z, converged, reason).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize, nnls

ROW_MARGIN = 0.3  # normalized: rows farther than this inside their bound are left out of a step's QP
MERIT_SLACK = 1e-3  # normalized violation the merit does not count (see the module docstring)
SENSITIVITY_TOLERANCE = 1e-3  # the delta solves' relative residual (their changes, not the fields)
TRUST_START, TRUST_MAX, TRUST_MIN = 0.1, 0.5, 1e-4  # Δ, in normalized coordinates
# actual / predicted merit decrease: keep the step above ACCEPT, shrink Δ below POOR, widen it above GOOD
ACCEPT, POOR, GOOD = 1e-3, 0.25, 0.75
SHRINK = 0.3
MERIT_WEIGHT_START, NU_MARGIN = 10.0, 1.5
STEP_TOLERANCE = 1e-5  # a step smaller than this (max norm) ends the run: converged
PREDICTED_TOLERANCE = 1e-10  # ... as does a predicted merit decrease below this
DAMPING = 0.2  # Powell's damped BFGS update
QP_ITERATIONS = 200
ACTIVE = 1e-7  # a QP row within this of its bound counts as active for the multipliers
QP_FEASIBLE = 1e-6  # a QP solution whose rows break their bound by more is solved again, scaled
QP_GAIN = 1e-9  # ... as is one that gains less than this × the QP's size (scale · Δ) on the step d = 0
# _steer: a step must remove STEER_SHARE of the linearized violation the best step can; ν grows by
# STEER_FACTOR at most STEER_RAISES times per step
STEER_SHARE, STEER_FACTOR, STEER_RAISES = 0.1, 10.0, 12


def _violation(rows: np.ndarray, slack: float = MERIT_SLACK) -> float:
    """The rows' largest violation beyond ``slack`` (the merit's; 0: the plain largest violation)."""
    return max(0.0, float(np.max(rows)) - slack) if len(rows) else 0.0


class _Point:
    """An iterate: its evaluation, normalized objective and rows, and (once asked) their derivatives."""

    def __init__(self, run, ev):
        self.ev = ev
        self.z = run.p.variables.to_unit(ev.x)
        self.f = ev.objective / run.f_scale
        self.rows = run.p.constraint_rows(ev)
        self.gradient: np.ndarray | None = None
        self.jacobian: np.ndarray | None = None

    def differentiate(self, run, warm: np.ndarray | None) -> np.ndarray | None:
        g, jac, dr = run.p.sensitivities(self.ev, SENSITIVITY_TOLERANCE, warm)
        self.gradient, self.jacobian = g / run.f_scale, jac
        return dr

    def merit(self, nu: float) -> float:
        return self.f + nu * _violation(self.rows)


def _step(point: _Point, B: np.ndarray, delta: float, nu: float, feasibility: bool = False):
    """The QP's step d, its slack t and the multipliers of all rows (zeros for the rows left out).
    ``feasibility``: the QP without the objective (min t alone): the least slack any step within Δ leaves."""
    z, g = point.z, point.gradient
    if feasibility:
        g, B, nu = np.zeros_like(g), np.zeros_like(B), 1.0
    keep = np.flatnonzero(point.rows > -ROW_MARGIN)
    c, J = point.rows[keep], point.jacobian[keep]
    n = len(z)

    gap = np.hstack([-J, np.ones((len(c), 1))])
    constraints = [{"type": "ineq", "fun": lambda y: y[n] - c - J @ y[:n], "jac": lambda y: gap}] if len(c) else []
    lower, upper = np.maximum(-delta, -z), np.minimum(delta, 1.0 - z)
    bounds = list(zip(np.append(lower, 0.0), np.append(upper, np.inf), strict=True))
    y0 = np.zeros(n + 1)
    y0[n] = max(0.0, float(np.max(c))) if len(c) else 0.0
    # SLSQP's tolerance is absolute: where the objective's gradient or a steered ν is large (a hot spot's
    # clear at 10⁵ of its start's scale) it stopped with its rows violated, or at y0 (no step: "success"
    # or "inequality constraints incompatible", which the slack rules out) though the QP had a descent
    # step; then the QP is solved again with its objective divided by that size, and that solution taken
    # when the rows were broken, or when it is feasible and lower by more than QP_GAIN of the QP's size
    scale = max(1.0, float(np.max(np.abs(g))) if n else 0.0, nu)

    gain = QP_GAIN * scale * delta

    def value(y):
        d = y[:n]
        return float(g @ d + 0.5 * d @ (B @ d) + nu * y[n])

    def solve(size):
        res = minimize(lambda y: (value(y) / size, np.concatenate([g + B @ y[:n], [nu]]) / size), y0, jac=True,
                       method="SLSQP", constraints=constraints, bounds=bounds,
                       options={"maxiter": QP_ITERATIONS, "ftol": 1e-12})
        return res, float(np.max(c + J @ res.x[:n] - res.x[n])) if len(c) else 0.0

    res, broken = solve(1.0)
    # (SLSQP's "positive directional derivative" at a feasible point is its end)
    if scale > 1.0 and (broken > QP_FEASIBLE or value(res.x) >= value(y0) - gain):
        again, broken_again = solve(scale)
        if broken > QP_FEASIBLE or (broken_again <= QP_FEASIBLE and value(again.x) < value(res.x) - gain):
            res = again
    d = np.clip(res.x[:n], lower, upper)
    t = max(0.0, float(res.x[n]))
    lam = np.zeros(len(point.rows))
    if len(c):
        # KKT on the step's free components: g + B d + J_Aᵀ λ = 0, λ ≥ 0 on the active rows
        active = np.flatnonzero(t - c - J @ d <= ACTIVE)
        free = (d > lower + ACTIVE) & (d < upper - ACTIVE)
        if len(active) and free.any():
            lam_active, _ = nnls(J[np.ix_(active, np.flatnonzero(free))].T, -(g + B @ d)[free])
            lam[keep[active]] = lam_active
    return d, t, lam


def _steer(point: _Point, B: np.ndarray, delta: float, nu: float, d, t, lam):
    """Raise ν until the step removes at least ``STEER_SHARE`` of the linearized violation that the best
    step within Δ can remove (the steering rule of Byrd, Nocedal & Waltz 2008): (d, t, λ, ν). Without
    it, where the objective's gradient outweighs ν (a hot spot's clear at 10⁵× its start's scale), the QP
    bought objective with slack: the step stayed outside the goals, or left them further behind."""
    violation = _violation(point.rows, 0.0)
    if t <= MERIT_SLACK or violation <= MERIT_SLACK:
        return d, t, lam, nu
    least = _step(point, B, delta, nu, feasibility=True)[1]
    for _ in range(STEER_RAISES):
        if violation - t >= STEER_SHARE * (violation - least) - ACTIVE:
            break
        nu *= STEER_FACTOR
        d, t, lam = _step(point, B, delta, nu)
    return d, t, lam, nu


def _bfgs(B: np.ndarray, s: np.ndarray, y: np.ndarray, first: bool) -> np.ndarray:
    """Powell's damped BFGS update (B stays positive definite); the first update rescales B to yᵀy/sᵀy."""
    if first and s @ y > 0:
        B = np.eye(len(s)) * float(y @ y / (s @ y))
    Bs = B @ s
    sBs = float(s @ Bs)
    if sBs <= 0:
        return B
    sy = float(s @ y)
    theta = 1.0 if sy >= DAMPING * sBs else (1.0 - DAMPING) * sBs / (sBs - sy)
    r = theta * y + (1.0 - theta) * Bs
    return B - np.outer(Bs, Bs) / sBs + np.outer(r, r) / float(s @ r)


def sqp(run, z0):
    p = run.p
    v = p.variables
    point = _Point(run, p.evaluate(run.x_of(z0)))
    warm = point.differentiate(run, None)
    B = np.eye(v.size)
    first = True
    delta, nu = TRUST_START, MERIT_WEIGHT_START
    reason, converged = "iteration limit reached", False
    for _trial in range(2 * run.max_iterations):
        d, t, lam = _step(point, B, delta, nu)
        d, t, lam, nu = _steer(point, B, delta, nu, d, t, lam)
        nu = max(nu, NU_MARGIN * float(lam.sum()))
        predicted = -(point.gradient @ d + 0.5 * d @ B @ d) + nu * (_violation(point.rows) - max(0.0, t - MERIT_SLACK))
        size = float(np.max(np.abs(d))) if len(d) else 0.0
        if size < STEP_TOLERANCE or predicted <= PREDICTED_TOLERANCE:
            converged, reason = True, f"SQP: step {size:.1e}, the model predicts no decrease"
            break
        trial = _Point(run, p.evaluate(run.x_of(np.clip(point.z + d, 0.0, 1.0))))
        ratio = (point.merit(nu) - trial.merit(nu)) / predicted
        if ratio < POOR:
            delta = max(TRUST_MIN, SHRINK * size)
        elif ratio > GOOD and size > 0.9 * delta:
            delta = min(TRUST_MAX, 2.0 * delta)
        if ratio <= ACCEPT:
            if size <= TRUST_MIN:
                converged, reason = True, "SQP: no step within the smallest trust region decreases the merit"
                break
            continue
        warm = trial.differentiate(run, warm)
        s = trial.z - point.z
        y = (trial.gradient + trial.jacobian.T @ lam) - (point.gradient + point.jacobian.T @ lam)
        B = _bfgs(B, s, y, first)
        first = False
        point = trial
        run.record(point.z)
        if run.start_iterations >= run.max_iterations:
            break
    return point.z, converged, reason
