"""The constrained methods: the goals as true (normalized) constraints, the bounds as bounds.

- ``slsqp``: sequential least-squares quadratic programming.
- ``trust-constr``: scipy's trust-region interior point with BFGS Hessian approximations.

A feasible design meets the goals (within the solver's tolerance, and the soft-min's conservative
margin). Takes a ``run.Run`` and returns (z, converged, reason).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.optimize import BFGS, Bounds, NonlinearConstraint, minimize


def constrained(run, z0):
    """SLSQP or trust-constr (``run.method``) with the goals as true normalized constraints."""
    p = run.p
    n_goals = p.n_goals
    goal_values = np.array([g.goal.value for g in p.goals])

    def fun(zz):
        ev = p.evaluate(run.x_of(zz))
        return ev.objective / run.f_scale, run.grad_z(ev, 1.0 / run.f_scale, None, "objective")

    def h_of(zz):
        ev = p.evaluate(run.x_of(zz))
        return (ev.goal_smooth - goal_values) / run.goal_scales

    def h_jac(zz):
        ev = p.evaluate(run.x_of(zz))
        rows = []
        for j in range(n_goals):
            e = np.zeros(n_goals)
            e[j] = 1.0 / run.goal_scales[j]
            rows.append(run.grad_z(ev, 0.0, e, f"goal{j}"))
        return np.array(rows).reshape(n_goals, p.variables.size)

    if run.method == "slsqp":
        constraints = []
        for j in range(n_goals):
            sign = 1.0 if p.goals[j].goal.op in (">=", "=") else -1.0
            constraints.append(
                {
                    "type": "eq" if run.equality[j] else "ineq",
                    "fun": lambda zz, j=j, s=sign: s * h_of(zz)[j],
                    "jac": lambda zz, j=j, s=sign: s * h_jac(zz)[j],
                }
            )
        res = minimize(
            fun,
            z0,
            jac=True,
            method="SLSQP",
            bounds=[(0.0, 1.0)] * p.variables.size,
            constraints=constraints,
            callback=run.scipy_callback,
            options={"maxiter": run.remaining(), "ftol": 1e-10},
        )
        name = "SLSQP"
    else:
        constraints = []
        if n_goals:
            lo = np.where([g.goal.op in (">=", "=") for g in p.goals], 0.0, -np.inf)
            hi = np.where([g.goal.op in ("<=", "=") for g in p.goals], 0.0, np.inf)
            constraints = [NonlinearConstraint(h_of, lo, hi, jac=h_jac, hess=BFGS())]
        with warnings.catch_warnings():
            # BFGS updates of a linear function (power) are skipped; scipy says so at every step.
            warnings.filterwarnings("ignore", message="delta_grad == 0.0")
            res = minimize(
                fun,
                z0,
                jac=True,
                method="trust-constr",
                hess=BFGS(),
                bounds=Bounds(np.zeros(p.variables.size), np.ones(p.variables.size)),
                constraints=constraints,
                callback=run.scipy_callback,
                options={"maxiter": run.remaining(), "gtol": 1e-11, "xtol": 1e-12, "barrier_tol": 1e-10},
            )
        name = "trust-constr"
    z = np.clip(res.x, 0.0, 1.0)
    # SLSQP's "positive directional derivative for linesearch" (status 8) means no further progress
    # is possible at the solver's precision: converged if the goals hold.
    converged = bool(res.success) or (
        run.method == "slsqp"
        and res.status == 8
        and p.evaluate(run.x_of(z)).goals_met
    )
    reason = (
        "iteration limit reached"
        if run.start_iterations >= run.max_iterations and not res.success
        else f"{name}: {res.message}"
    )
    return z, converged, reason
