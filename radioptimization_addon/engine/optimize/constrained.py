"""The constrained methods: the goals as true (normalized) constraints, the bounds as bounds.

- ``slsqp``: sequential least-squares quadratic programming.
- ``trust-constr``: scipy's trust-region interior point with BFGS Hessian approximations.

Goals that say every element meets a bound (``min >= K``, ``max <= K``, ``uniformity >= U``,
``ratio <= K``: ``BoundGoal.elementwise``) are
imposed element by element, through an exact **active set**: a round constrains c_i = (K − q_i)/σ ≤ 0
(resp. (q_i − K)/σ) for the group's elements within ``ACTIVE_MARGIN`` of the bound (at most
``ACTIVE_ROWS`` per goal, the closest first, always the worst); after the round, every element of the
group is checked exactly, the violated ones join the set and the method runs again from the round's end
while any element violates its bound (at most ``ACTIVE_ROUNDS`` rounds, sharing the start's iteration
budget; a new round also restarts a method that stalled). When no element violates its bound the
round's optimum is an optimum of the element-by-element problem: the elements left out are slack.
An SLSQP round that stalls (status 8) outside the goals hands the start to L-BFGS-B's element-wise
augmented Lagrangian (penalty.py) from where it stopped.
Each row's Jacobian is one adjoint solve (none for power-only problems, influence factors, whose rows of
goals linear in the fields are one matrix made once: ``BoundProblem.element_constraint_jacobian``). The
other goals (``avg``, ``ratio >=``, ``max >=``, ``min <=``, ``=`` on min / max) are one constraint on their
smooth stat (goals.py states its bounded error). ``sqp`` (sqp.py) models every element of every
elementwise goal at each iterate instead.

Takes a ``run.Run`` and returns (z, converged, reason).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.optimize import BFGS, Bounds, NonlinearConstraint, minimize

from . import penalty

ACTIVE_MARGIN = 0.05  # normalized: elements within 5% of the bound are constrained in a round
ACTIVE_ROWS = 24  # per elementwise goal and round (the set may grow by the violated ones)
ACTIVE_ROUNDS = 4
VIOLATED = 1e-6  # normalized: an element outside the set beyond this joins it


class _Rows:
    """The constraint rows of one round: per goal, either its element indices (elementwise goals) or
    None (the smooth stat). Values are normalized and met when ≥ 0 (scipy's convention) for
    inequalities, = 0 for equalities."""

    def __init__(self, run, active: list[np.ndarray | None]):
        self.run, self.p, self.active = run, run.p, active
        self.goal_values = np.array([g.goal.value for g in self.p.goals])
        self.signs = np.array([1.0 if g.goal.op in (">=", "=") else -1.0 for g in self.p.goals])
        self._jacobian: tuple[bytes, np.ndarray] | None = None  # the last one (SLSQP asks per kind)

    def count(self) -> int:
        return sum(1 if a is None else len(a) for a in self.active)

    def values(self, zz) -> np.ndarray:
        ev = self.p.evaluate(self.run.x_of(zz))
        out = []
        for j, (g, a) in enumerate(zip(self.p.goals, self.active, strict=True)):
            if a is None:
                out.append([self.signs[j] * (ev.goal_smooth[j] - self.goal_values[j]) / self.run.goal_scales[j]])
            else:
                out.append(-g.element_constraints(ev.measures)[a])
        return np.concatenate(out) if out else np.zeros(0)

    def jacobian(self, zz) -> np.ndarray:
        key = np.asarray(zz, dtype=np.float64).tobytes()
        if self._jacobian is None or self._jacobian[0] != key:
            self._jacobian = (key, self._rows(zz))
        return self._jacobian[1]

    def _rows(self, zz) -> np.ndarray:
        ev = self.p.evaluate(self.run.x_of(zz))
        rows = []
        for j, (g, a) in enumerate(zip(self.p.goals, self.active, strict=True)):
            if a is None:
                e = np.zeros(self.p.n_goals)
                e[j] = self.signs[j] / self.run.goal_scales[j]
                rows.append(self.run.grad_z(ev, 0.0, e, f"goal{j}"))
                continue
            linear = self.p.element_constraint_jacobian(j)
            if linear is not None:  # the rows of constraints linear in the design (power-only problems)
                rows.extend(-linear[a] * self.run.dx_dz(ev))
                continue
            for i in a:
                one = np.zeros(len(g.elements))
                one[i] = -1.0
                rows.append(self.run.grad_z(ev, 0.0, None, f"goal{j}", {j: one}))
        return np.array(rows).reshape(len(rows), self.p.variables.size)

    def equality(self) -> np.ndarray:
        return np.concatenate([
            np.full(1 if a is None else len(a), self.run.equality[j]) for j, a in enumerate(self.active)
        ]) if self.active else np.zeros(0, dtype=bool)


def _closest(c: np.ndarray, already: np.ndarray | None) -> np.ndarray:
    """Element indices for a round: the set so far, the violated, and the closest to the bound."""
    near = np.nonzero(c >= -ACTIVE_MARGIN)[0]
    near = near[np.argsort(-c[near], kind="stable")][:ACTIVE_ROWS]
    keep = [np.array([int(np.argmax(c))]), near]
    if already is not None:
        keep.append(already)
        keep.append(np.nonzero(c > VIOLATED)[0])
    return np.unique(np.concatenate(keep))


def constrained(run, z0):
    """SLSQP or trust-constr (``run.method``) with the goals as true normalized constraints."""
    p = run.p
    elementwise = [g.elementwise for g in p.goals]
    active: list[np.ndarray | None] = [None] * p.n_goals
    z = z0
    res = None
    # goals whose every row is linear in the design (a power subproblem: multistart.py's hops)
    linear = all(p.element_constraint_jacobian(j) is not None for j, e in enumerate(elementwise) if e)
    for _round in range(ACTIVE_ROUNDS):
        ev = p.evaluate(run.x_of(z))
        active = [
            _closest(g.element_constraints(ev.measures), a) if e else None
            for g, e, a in zip(p.goals, elementwise, active, strict=True)
        ]
        rows = _Rows(run, active)
        res = _solve(run, z, rows)
        z = np.clip(res.x, 0.0, 1.0)
        ev = p.evaluate(run.x_of(z))
        violated = any(np.any(g.element_constraints(ev.measures) > VIOLATED)
                       for g, e in zip(p.goals, elementwise, strict=True) if e)
        if (violated and run.method == "slsqp" and res.status == 8 and run.start_iterations < run.max_iterations
                and not (linear and _round < ACTIVE_ROUNDS - 1)):
            # SLSQP stalled outside the goals: its line search finds no descent from there, even with no
            # objective (measured with scipy 1.18 when a round's new rows start 16% violated). L-BFGS-B's
            # element-wise augmented Lagrangian finishes the start from that point, and the reason says so.
            # Rows linear in the design (a hop's powers) first get the rounds left: the violated rows join
            # the set and SLSQP starts again (measured on the conference room's *private*, seed 0: the 12
            # hops of a default run that stalled took 4.3 s so against 10.4 s with L-BFGS-B at once, 10 of
            # them to the same objective within 0.5%, the others within 4%).
            z, converged, reason = penalty.lbfgsb(run, z)
            return z, converged, f"SLSQP stalled outside the goals ({res.message}); finished by lbfgsb: {reason}"
        if not violated or run.start_iterations >= run.max_iterations:
            break
    name = "SLSQP" if run.method == "slsqp" else "trust-constr"
    # SLSQP's "positive directional derivative for linesearch" (status 8) means no further progress
    # is possible at the solver's precision: converged if the goals hold.
    converged = bool(res.success) or (
        run.method == "slsqp" and res.status == 8 and p.evaluate(run.x_of(z)).goals_met
    )
    reason = (
        "iteration limit reached"
        if run.start_iterations >= run.max_iterations and not res.success
        else f"{name}: {res.message}"
    )
    return z, converged, reason


def _solve(run, z0, rows: _Rows):
    p = run.p

    def fun(zz):
        ev = p.evaluate(run.x_of(zz))
        return ev.objective / run.f_scale, run.grad_z(ev, 1.0 / run.f_scale, None, "objective")

    n = rows.count()
    if run.method == "slsqp":
        constraints = []
        if n:
            eq = rows.equality()
            for kind, mask in (("eq", eq), ("ineq", ~eq)):
                if mask.any():
                    constraints.append({
                        "type": kind,
                        "fun": lambda zz, m=mask: rows.values(zz)[m],
                        "jac": lambda zz, m=mask: rows.jacobian(zz)[m],
                    })
        return minimize(
            fun, z0, jac=True, method="SLSQP", bounds=[(0.0, 1.0)] * p.variables.size,
            constraints=constraints, callback=run.scipy_callback,
            options={"maxiter": run.remaining(), "ftol": 1e-10},
        )
    constraints = []
    if n:
        eq = rows.equality()
        constraints = [NonlinearConstraint(rows.values, np.zeros(n), np.where(eq, 0.0, np.inf),
                                           jac=rows.jacobian, hess=BFGS())]
    with warnings.catch_warnings():
        # BFGS updates of a linear function (power) are skipped; scipy says so at every step.
        warnings.filterwarnings("ignore", message="delta_grad == 0.0")
        return minimize(
            fun, z0, jac=True, method="trust-constr", hess=BFGS(),
            bounds=Bounds(np.zeros(p.variables.size), np.ones(p.variables.size)),
            constraints=constraints, callback=run.scipy_callback,
            options={"maxiter": run.remaining(), "gtol": 1e-11, "xtol": 1e-12, "barrier_tol": 1e-10},
        )
