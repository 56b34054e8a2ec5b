"""The penalty methods (paper §3.4 and its modern form): goals enter the merit function.

- ``lbfgsb`` (default): L-BFGS-B with the bounds as true bounds and the goals as quadratic penalties
  on normalized residuals, shifted and weighted between rounds (augmented Lagrangian, PHR): a goal
  ``min >= K`` or ``max <= K`` says every element meets K, so it is imposed element by element,
  c_i = (K − q_i)/σ (``uniformity >=`` and ``ratio <=`` likewise: goals.py), with penalty
  μ/2 · Σ_i a_i max(0, c_i + λ_i/μ)² (a_i the area fraction) and one multiplier per element, which is
  exact; other goals use their smooth stat. μ starts at 10 and grows
  ×10 when the PHR measure max |max(c, −λ/μ)| shrinks by less than 10× in a round; λ ← max(0, λ + μc)
  (λ starts at 1, i.e. a goal is first assumed to be worth one objective scale). Inner solves are
  inexact at first (ftol 10⁻⁴, pgtol 10⁻³, tightened ×10⁻³ / ×10⁻² per round down to 10⁻¹² / 10⁻⁸)
  and take at most ``INNER_MAX_ITERATIONS`` (40) L-BFGS-B iterations: a longer round grinds on
  multipliers that are still off. A round's forward solves stop at 0.1 × its ftol, between the model's
  tolerance and 10× it (the first round at 10⁻⁵ by default, the later ones at the model's). The
  rounds end when the measure is ≤ ``PENALTY_TOLERANCE`` (0.5%)
  after a round that converged at the final tolerances, or μ reaches 10⁸ (goals infeasible). A feasible
  goal therefore ends within 0.5% (design.md promises 1%): a user who asks for 300 lx gets ≥ 298.5 lx.
  Convergence on problems with many active goals and nonlinear variables (spot directions) can take a
  few hundred iterations.
- ``paper``: the paper's method: unconstrained BFGS on objective + W · Σ_j A_j · violation_j²
  (area-weighted quadratic penalties, A_j the goal's area in m², W = ``penalty_weight``, default 1000)
  + barrier terms μ_b · ((z − 0)⁻⁴ + (1 − z)⁻⁴) (μ_b = 10⁻¹⁶) with z clamped to [ε, 1 − ε]
  (ε = 10⁻⁴) inside the bounds. The penalties leave a slack: at the optimum a goal misses by about
  |∂f̃/∂h| / (2 W A_j) of its value (f̃ the scaled objective), typically well under 1% for A ~ 1 m².
Both take a ``run.Run`` (normalized functions, callback) and return (z, converged, reason).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

PENALTY_TOLERANCE = 5e-3  # lbfgsb: goals met within 0.5% of their scale before the rounds stop
PENALTY_START, PENALTY_GROWTH, PENALTY_MAX = 10.0, 10.0, 1e8
PENALTY_ROUNDS = 30
PENALTY_SHRINK = 0.1  # μ grows ×PENALTY_GROWTH unless a round shrinks the PHR measure at least 10×
PENALTY_MULTIPLIER_START = 1.0
LINE_SEARCH_STEPS = 50  # L-BFGS-B maxls: the narrow step window in front of a steep penalty needs more
STATIONARY_GRADIENT = 1e-4  # an "ABNORMAL" L-BFGS-B exit counts as converged below this projected gradient
INNER_FTOL, INNER_GTOL = 1e-12, 1e-8  # final L-BFGS-B tolerances (relative f reduction, projected gradient)
INNER_FTOL_START, INNER_FTOL_SHRINK = 1e-4, 1e-3  # with goals: round k uses max(final, start·shrink^k)
INNER_GTOL_START, INNER_GTOL_SHRINK = 1e-3, 1e-2
# L-BFGS-B iterations per penalty round: past this, a round is grinding on a merit whose multipliers are
# still off (measured on scripts/bench_optimize.py: 99 iterations for 0.5% of objective); updating them
# does more. A capped round does not count as converged.
INNER_MAX_ITERATIONS = 40
# A round's forward solves stop at FORWARD_NOISE_SHARE × its ftol, within [1, FORWARD_TOLERANCE_FACTOR] ×
# the model's tolerance: the first round (ftol 10⁻⁴) at 10× the model's default 10⁻⁶, the later ones at
# the model's. Measured on scripts/bench_living_room.py's L-BFGS-B run (40 iterations, all in the first
# round): 14 forward GMRES steps per solve instead of 19 (3 channels). With 10× in every round,
# scripts/bench_optimize.py's run stopped on f's relative reduction after 90 iterations at 48.7 W (153
# and 47.5 W at the model's): the noise then reached the later rounds' ftol.
FORWARD_TOLERANCE_FACTOR = 10.0
FORWARD_NOISE_SHARE = 0.1
PAPER_PENALTY_WEIGHT = 1000.0
PAPER_BARRIER_WEIGHT = 1e-16
PAPER_CLAMP = 1e-4


def _projected_gradient(z, g) -> float:
    """max |projected gradient| on the box [0, 1]ⁿ."""
    z, g = np.asarray(z), np.asarray(g)
    pg = np.where(z <= 0.0, np.minimum(g, 0.0), np.where(z >= 1.0, np.maximum(g, 0.0), g))
    return float(np.max(np.abs(pg))) if len(pg) else 0.0


def lbfgsb(run, z0):
    """Augmented Lagrangian (PHR) rounds of L-BFGS-B. Goals of the form ``min >= K`` / ``max <= K``
    are imposed element by element (c_i = (K − q_i)/σ ≤ 0 with a multiplier each, area-weighted),
    which is exact; the others through their smooth stat. Each round sets the problem's forward
    tolerance from its ftol (FORWARD_NOISE_SHARE); the problem's own is restored at the end."""
    saved = run.p.forward_tolerance
    try:
        return _lbfgsb_rounds(run, z0)
    finally:
        run.p.forward_tolerance = saved


def _lbfgsb_rounds(run, z0):
    p = run.p
    model_tolerance = p.model.settings.tolerance
    n_goals = p.n_goals
    elementwise = [g.elementwise for g in p.goals]
    weights = [g.area_weight for g in p.goals]
    mu = PENALTY_START
    lam = [
        np.full(len(g.elements), PENALTY_MULTIPLIER_START) if e else PENALTY_MULTIPLIER_START
        for g, e in zip(p.goals, elementwise, strict=True)
    ]
    z = z0
    bounds = [(0.0, 1.0)] * p.variables.size
    previous = np.inf
    reason, converged = "", False

    for round_index in range(PENALTY_ROUNDS if n_goals else 1):
        # Inexact inner solves: loose early, while the multipliers are still far off.
        ftol, gtol = INNER_FTOL, INNER_GTOL
        if n_goals:
            ftol = max(INNER_FTOL, INNER_FTOL_START * INNER_FTOL_SHRINK**round_index)
            gtol = max(INNER_GTOL, INNER_GTOL_START * INNER_GTOL_SHRINK**round_index)
        final_tolerance = ftol == INNER_FTOL and gtol == INNER_GTOL
        p.forward_tolerance = max(model_tolerance, min(FORWARD_TOLERANCE_FACTOR * model_tolerance,
                                                       FORWARD_NOISE_SHARE * ftol))

        def merit(zz, mu=mu, lam=lam):
            ev = p.evaluate(run.x_of(zz))
            f = ev.objective / run.f_scale
            dpsi = np.zeros(n_goals)
            element_coefs = {}
            for j, c in enumerate(p.goal_constraints(ev)):
                if elementwise[j]:
                    shifted = np.maximum(0.0, c + lam[j] / mu)
                    f += 0.5 * mu * float(weights[j] @ (shifted**2 - (lam[j] / mu) ** 2))
                    element_coefs[j] = mu * weights[j] * shifted
                elif run.equality[j]:
                    f += lam[j] * c + 0.5 * mu * c**2
                    dpsi[j] = (lam[j] + mu * c) / run.goal_scales[j]
                else:
                    shifted = max(0.0, c + lam[j] / mu)
                    f += 0.5 * mu * (shifted**2 - (lam[j] / mu) ** 2)
                    dpsi[j] = mu * shifted * run.signs[j] / run.goal_scales[j]
            g = run.grad_z(ev, 1.0 / run.f_scale, dpsi if n_goals else None, "merit", element_coefs)
            return f, g

        res = minimize(
            merit,
            z,
            jac=True,
            method="L-BFGS-B",
            bounds=bounds,
            callback=run.scipy_callback,
            options={
                "maxiter": min(run.remaining(), INNER_MAX_ITERATIONS),
                "ftol": ftol,
                "gtol": gtol,
                "maxcor": 20,
                "maxls": LINE_SEARCH_STEPS,
            },
        )
        z = np.clip(res.x, 0.0, 1.0)
        reason = f"L-BFGS-B: {res.message}"
        # Converged: L-BFGS-B's own tests, or a line search that can make no more progress at the
        # solver's precision ("ABNORMAL") at a point that is stationary all the same.
        inner_done = res.status == 0 or (
            res.status == 2 and _projected_gradient(res.x, res.jac) <= STATIONARY_GRADIENT
        )
        if n_goals == 0:
            converged = inner_done
            break
        cs = p.goal_constraints(p.evaluate(run.x_of(z)))
        # PHR measure: feasibility and complementarity, max |max(c, −λ/μ)| (|c| for equalities).
        measure = max(
            float(
                np.max(
                    np.abs(c if run.equality[j] and not elementwise[j] else np.maximum(c, -lam[j] / mu))
                )
            )
            for j, c in enumerate(cs)
        )
        if measure <= PENALTY_TOLERANCE and inner_done and final_tolerance:
            converged = True
            reason += f"; goals met within {PENALTY_TOLERANCE:.1%}"
            break
        if run.start_iterations >= run.max_iterations:
            break
        if mu >= PENALTY_MAX and inner_done:
            converged = True
            reason += "; penalty limit reached (goals cannot all be met)"
            break
        lam = [
            lam[j] + mu * c
            if (run.equality[j] and not elementwise[j])
            else np.maximum(0.0, lam[j] + mu * c)
            for j, c in enumerate(cs)
        ]
        if measure > PENALTY_SHRINK * previous:
            mu = min(PENALTY_MAX, mu * PENALTY_GROWTH)
        previous = measure
    if run.start_iterations >= run.max_iterations and not converged:
        reason = "iteration limit reached"
    return z, converged, reason


def paper(run, z0):
    """The paper's method: BFGS on objective + area-weighted quadratic penalties + barrier terms."""
    p = run.p
    mu_b = PAPER_BARRIER_WEIGHT

    def merit(zz):
        zc = np.clip(zz, PAPER_CLAMP, 1.0 - PAPER_CLAMP)
        ev = p.evaluate(run.x_of(zc))
        f, coefs = run.penalty_merit(ev)
        g = run.grad_z(ev, 1.0 / run.f_scale, coefs, "merit")
        f += mu_b * float(np.sum(zc**-4 + (1.0 - zc) ** -4))
        g = g + mu_b * (-4.0 * zc**-5 + 4.0 * (1.0 - zc) ** -5)
        return f, g

    res = minimize(
        merit,
        np.clip(z0, PAPER_CLAMP, 1 - PAPER_CLAMP),
        jac=True,
        method="BFGS",
        callback=run.scipy_callback,
        options={"maxiter": run.remaining(), "gtol": 1e-7},
    )
    z = np.clip(res.x, PAPER_CLAMP, 1.0 - PAPER_CLAMP)
    converged = bool(res.success) or "precision loss" in str(res.message)
    reason = (
        "iteration limit reached"
        if run.start_iterations >= run.max_iterations and not res.success
        else f"BFGS: {res.message}"
    )
    return z, converged, reason
