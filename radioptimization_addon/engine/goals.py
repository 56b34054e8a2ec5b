"""Design goals (paper §3.2): equality and inequality goals on a quantity of one object or a group.

A goal ``{"objects": [...], "quantity": q, "stat": s, "op": o, "value": K}`` reads, per element i of the
named objects (its visible side):

    radiosity    Y(B_i)               W/m² (luminance-weighted)
    illuminance  683 · Y(H_i)         lx, from the incident irradiance H
    luminance    683 · Y(B_i) / π     cd/m²
    brightness   P_i                  bril (perception.py; the room's adaptation)

and states ``stat(values) op K`` with stat ``min``, ``max``, ``avg`` (area-weighted), ``uniformity``
(U0 = min/avg, illuminance only) or ``ratio`` = max / avg (dimensionless; with luminance, the luminance
ratio that lighting standards bound against glare and hot spots). The values are those of the goal's
*target* (targets.py): the elements of its objects, or only those of some faces (each element weighted
by the area of its chosen pieces), or the points of a work plane (work_planes.py: exact point values,
equal weights), whose cotangent goes to the points' irradiance (``Cotangent.points``). The achieved
value reported is the exact min / max / avg / U0 / ratio. Gradient-based methods see a smooth stand-in
for min and max, a log-sum-exp over the values relative to the goal's scale σ (= |K|, or the starting
value when K = 0) with sharpness β = ``SOFT_EXTREMUM_SHARPNESS``:

    softmin = −(σ/β) · ln Σ_i exp(−β q_i / σ)       softmax = (σ/β) · ln Σ_i exp(β q_i / σ)

Unweighted, softmin ≤ min ≤ softmin + σ·ln(m)/β (m: the number of elements within a few σ/β of the
minimum), so a met smooth ``min >= K`` guarantees the exact minimum, and errs on the safe side by at
most ln(m)/500 relative (0.3% for 4 tied elements); softmax mirrors it.

Uniformity's smooth form is softmin/avg with the softmin at the scale of the values (σ = avg), and
``uniformity >= U`` has the exact per-value form q_i ≥ U·avg, a linear map of the values like
``min >= K`` (q_i ≥ K) and ``max <= K`` (q_i ≤ K), which the penalty method imposes value by value.

The ratio's stand-in is the soft maximum relative to the group's average a = Σ_i w_i q_i:

    softratio = (1/β) · ln Σ_i exp(β q_i / a)

which is exactly differentiable (∂/∂q_i = s_i/a − a_i · Σ_j s_j q_j / a², s the softmax weights, a_i the
area weights) and bounded: max/a ≤ softratio ≤ max/a + ln(n)/β, n the number of elements in the group
(0.018 for 8,000 elements; 0.4% of a ratio of 5). So a met ``ratio <= K`` guarantees the exact ratio.
``ratio <= K`` also has an exact per-value form, q_i ≤ K·a (every value at most K times the average, a
linear map of the values like uniformity's), normalized by K·a₀ (a₀ the starting average: a residual
of the same size as the ratio's relative miss); the element-wise methods impose it value by value, so
the soft maximum's kinks (which element is brightest) do not reach them. On the conference room's
*clear* (seed 4), four polishes from the same hops ended at −1.355, −1.335, −1.170, −0.609 with it,
against −1.340, −1.260, −1.111, −0.605 through the soft ratio (1,088 against 1,046 evaluations).

Every goal has a normalized residual h = (value − K)/σ and a violation: max(0, −h) for ``>=``,
max(0, h) for ``<=``, |h| for ``=``, which the optimizers and the progress lines use. Whether a goal is
*satisfied* has one rule, ``DesignGoal.satisfied`` (problem.py): within 1% of K (design.md §3). The
paper method's penalty for a goal is the area-weighted square of its violation, A_group · violation²
(§3.4), the other methods' use lives in optimize/ (``min >=``, ``max <=``, ``uniformity >=`` and
``ratio <=`` goals element by element in lbfgsb, sqp, slsqp and trust-constr: ``elementwise``).
"""

from __future__ import annotations

import numpy as np

from .errors import InputError
from .objectives import Cotangent, Measures
from .photometry import LUMINOUS_EFFICACY, illuminance_lx, luminance, y_weights
from .problem import DesignGoal
from .targets import check_selection, element_areas
from .work_planes import plane_sensors

SOFT_EXTREMUM_SHARPNESS = 500.0


def soft_extremum(values: np.ndarray, scale: float, kind: str) -> tuple[float, np.ndarray]:
    """Smooth min or max (see module docstring) and its gradient with respect to the values."""
    t = (SOFT_EXTREMUM_SHARPNESS / scale) * (values if kind == "max" else -values)
    # log-sum-exp and its softmax weights from one exponential (scipy.special's logsumexp and softmax
    # each make their own, with array-API checks: ~0.1 ms a pair of calls against 5–12 µs here, measured
    # on 50–3,000 values; under the profiler they were a fifth of a hop's time)
    top = float(t.max())
    e = np.exp(t - top)
    total = float(e.sum())
    value = (top + np.log(total)) * scale / SOFT_EXTREMUM_SHARPNESS
    return (value if kind == "max" else -value), e / total


def _ratio(largest: float, average: float) -> float:
    return largest / average if average > 0 else 1.0


class BoundGoal:
    """A DesignGoal over its target in a model (its objects checked by ``problem.check_scene``): the
    target's values q (per element of the target's faces, or per work-plane point), their weights w
    (area fractions; equal for points) and the linear map from the measures to q (``add_value_cotangent``)."""

    def __init__(self, goal: DesignGoal, model, path: str = "constraints[0]"):
        self.goal = goal
        self.path = path
        self.plane = None  # work_planes.PlaneSensors of a work-plane goal
        el = model.elements
        missing = [o for o in self.goal.objects if o not in el.object_names]
        if missing:
            where = "work_plane.over" if goal.work_plane is not None else "objects"
            raise InputError(f"{path}.{where}: '{missing[0]}' has no surface in the model")
        if goal.work_plane is not None:
            self.plane = plane_sensors(model, goal.work_plane, f"{path}.work_plane")
            m = self.plane.count
            self.elements = np.arange(m)  # the values' indices (here: points)
            self.area = np.full(m, self.plane.grid.area / m)
        else:
            areas = element_areas(model, goal)
            check_selection(model, goal, areas, path)
            mask = (areas > 0) & (model.primary >= 0)
            if not mask.any():
                verb = "has" if len(goal.objects) == 1 and goal.faces is None else "have"
                raise InputError(f"{path}.objects: {goal.target} {verb} no surface that light can reach")
            self.elements = np.nonzero(mask)[0]
            self.area = areas[self.elements]
        self.group_area = float(self.area.sum())
        self.area_weight = self.area / self.group_area
        self._scale = abs(self.goal.value) if self.goal.value != 0 else None
        self._value_scale = None  # uniformity goals' elementwise form: the target's average at the start
        # the last measures and their values (an evaluation asks for them three times: stat, smooth, cotangent)
        self._values_of: tuple[Measures, np.ndarray] | None = None

    def __getstate__(self):
        return {**self.__dict__, "_values_of": None}  # a worker process gets no stale measures

    @property
    def count(self) -> int:
        return len(self.elements)

    def extent(self) -> dict:
        """The target's true extent (report rows): ``points`` of a work plane or ``area_m2`` of faces."""
        return {"points": self.count} if self.plane is not None else {"area_m2": self.group_area}

    def describe_extent(self) -> str:
        return (f"{self.count} points" if self.plane is not None else f"{self.group_area:.3g} m²")

    # ---- per-element values ----
    def element_values(self, m: Measures) -> np.ndarray:
        """q: the target's values (per element, or per point of a work plane)."""
        if self._values_of is not None and self._values_of[0] is m:
            return self._values_of[1]
        v = self._values(m)
        v.setflags(write=False)
        self._values_of = (m, v)
        return v

    def _values(self, m: Measures) -> np.ndarray:
        q = self.goal.quantity
        i = self.elements
        if self.plane is not None:
            return illuminance_lx(m.points[self.goal.work_plane])
        if q == "brightness":
            return m.field.brightness[i]
        return self._field_values(m.element_radiosity, m.element_irradiance)

    def _field_values(self, radiosity: np.ndarray, irradiance: np.ndarray) -> np.ndarray:
        """q of the elements from the fields (N, 3) B and irradiance: linear in them (not brightness)."""
        i = self.elements
        if self.goal.quantity == "illuminance":
            return illuminance_lx(irradiance[i])
        y = luminance(radiosity[i])
        return y * (LUMINOUS_EFFICACY / np.pi) if self.goal.quantity == "luminance" else y

    def set_scale(self, baseline: float, measures: Measures | None = None):
        """For K = 0: normalize by the starting value (or 1). A uniformity or ratio goal also keeps its
        target's starting average (its elementwise form's scale)."""
        if self._scale is None:
            self._scale = abs(baseline) if baseline != 0 else 1.0
        if measures is not None and self.goal.stat in ("uniformity", "ratio"):
            avg = float(self.area_weight @ self.element_values(measures))
            self._value_scale = avg if avg > 0 else 1.0

    @property
    def scale(self) -> float:
        """σ: |K|, or for K = 0 the starting value once set (1 before)."""
        return self._scale if self._scale is not None else 1.0

    # ---- stats ----
    def exact(self, m: Measures) -> float:
        v = self.element_values(m)
        s = self.goal.stat
        if s == "ratio":
            return _ratio(float(v.max()), float(self.area_weight @ v))
        if s == "uniformity":
            avg = float(self.area_weight @ v)
            return float(v.min() / avg) if avg > 0 else 0.0
        return float(v.min() if s == "min" else v.max() if s == "max" else self.area_weight @ v)

    def smooth(self, m: Measures) -> float:
        return self._smooth_and_weights(self.element_values(m))[0]

    def _smooth_and_weights(self, v: np.ndarray) -> tuple[float, np.ndarray]:
        """The smooth stat and its gradient with respect to the values. Uniformity: softmin/avg (the
        softmin at the scale of the values, σ_q = avg, so its margin is the same relative one)."""
        stat = self.goal.stat
        if stat == "avg":
            return float(self.area_weight @ v), self.area_weight
        if stat == "uniformity":
            avg = float(self.area_weight @ v)
            if avg <= 0:
                return 0.0, np.zeros_like(v)
            soft, p = soft_extremum(v, avg, "min")
            # d(soft/avg): soft depends on avg through its scale too: ∂soft/∂σ = (soft − p·v)/σ.
            d_sigma = (soft - float(p @ v)) / avg
            return soft / avg, p / avg + (d_sigma / avg - soft / avg**2) * self.area_weight
        if stat == "ratio":
            return self._soft_ratio(v)
        return soft_extremum(v, self.scale, stat)

    def _soft_ratio(self, v: np.ndarray) -> tuple[float, np.ndarray]:
        """softratio (module docstring) and its gradient with respect to the values. A dark group
        (a = 0) has ratio 1 and no gradient."""
        a = float(self.area_weight @ v)
        if not a > 0:
            return 1.0, np.zeros_like(v)
        value, s = soft_extremum(v / a, 1.0, "max")
        return value, s / a - self.area_weight * (float(s @ v) / (a * a))

    def add_cotangent(self, m: Measures, coefficient: float, cot: Cotangent):
        """cot += coefficient · ∂smooth/∂(measures)."""
        if coefficient == 0:
            return
        w = self._smooth_and_weights(self.element_values(m))[1]
        self._add_value_cotangent(coefficient * w, cot)

    # ---- per-value form (min >= K, max <= K, uniformity >= U: every value satisfies a linear bound) ----
    @property
    def elementwise(self) -> bool:
        """True when the goal says every value satisfies a bound: ``min >=`` or ``max <=`` (q_i ≥ K,
        q_i ≤ K), ``uniformity >=`` (q_i ≥ U · avg) or ``ratio <=`` (q_i ≤ K · avg), so that it can be
        imposed value by value, exactly, without a soft extremum."""
        return (self.goal.stat, self.goal.op) in (("min", ">="), ("max", "<="), ("uniformity", ">="),
                                                  ("ratio", "<="))

    def element_constraints(self, m: Measures) -> np.ndarray:
        """c_i (normalized, met when ≤ 0) of an elementwise goal: (K − q_i)/σ for ``min >=``,
        (q_i − K)/σ for ``max <=``, (U · avg − q_i)/σ_q for ``uniformity >=`` and (q_i − K · avg)/(K σ_q)
        for ``ratio <=`` (σ_q: the starting avg)."""
        v = self.element_values(m)
        if self.goal.stat == "uniformity":
            return (self.goal.value * float(self.area_weight @ v) - v) / self.value_scale
        if self.goal.stat == "ratio":
            return (v - self.goal.value * float(self.area_weight @ v)) / (self.goal.value * self.value_scale)
        c = (v - self.goal.value) / self.scale
        return -c if self.goal.op == ">=" else c

    def add_element_cotangent(self, m: Measures, coefficients: np.ndarray, cot: Cotangent):
        """cot += Σ_i coefficients[i] · ∂c_i/∂(measures) for an elementwise goal."""
        if self.goal.stat == "uniformity":
            coefficients = np.asarray(coefficients, dtype=np.float64)
            w = (self.goal.value * coefficients.sum() * self.area_weight - coefficients) / self.value_scale
        elif self.goal.stat == "ratio":
            coefficients = np.asarray(coefficients, dtype=np.float64)
            w = (coefficients - self.goal.value * coefficients.sum() * self.area_weight) / (
                self.goal.value * self.value_scale)
        else:
            w = coefficients * ((-1.0 if self.goal.op == ">=" else 1.0) / self.scale)
        self._add_value_cotangent(w, cot)

    @property
    def linear_in_fields(self) -> bool:
        """The values are a linear map of the elements' B and irradiance (not brightness, not a work
        plane's points): a power-only problem's constraints are then linear in its powers."""
        return self.plane is None and self.goal.quantity != "brightness"

    def element_constraint_slopes(self, radiosity: np.ndarray, irradiance: np.ndarray) -> np.ndarray:
        """∂c_i/∂s of an elementwise goal (``linear_in_fields``) for a source whose unit strength gives
        the element fields (N, 3) B and irradiance: the constraints' linear part at those fields."""
        dv = self._field_values(radiosity, irradiance)
        if self.goal.stat == "uniformity":
            return (self.goal.value * float(self.area_weight @ dv) - dv) / self.value_scale
        if self.goal.stat == "ratio":
            return (dv - self.goal.value * float(self.area_weight @ dv)) / (self.goal.value * self.value_scale)
        return dv * ((-1.0 if self.goal.op == ">=" else 1.0) / self.scale)

    @property
    def value_scale(self) -> float:
        return self._value_scale if self._value_scale is not None else 1.0

    def _add_value_cotangent(self, w: np.ndarray, cot: Cotangent):
        """cot += Σ_i w[i] · ∂q_i/∂(measures): the target's linear map, transposed."""
        q = self.goal.quantity
        i = self.elements
        if self.plane is not None:
            g = LUMINOUS_EFFICACY * w[:, None] * y_weights()[None, :]
            key = self.goal.work_plane
            cot.points[key] = cot.points[key] + g if key in cot.points else g
        elif q == "brightness":
            cot.brightness[i] += w
        elif q == "illuminance":
            cot.irradiance[i] += LUMINOUS_EFFICACY * w[:, None] * y_weights()[None, :]
        else:
            k = LUMINOUS_EFFICACY / np.pi if q == "luminance" else 1.0
            cot.radiosity[i] += k * w[:, None] * y_weights()[None, :]

    # ---- normalized residuals ----
    def residual(self, value: float) -> float:
        """h = (value − K)/σ."""
        return (value - self.goal.value) / self.scale

    def violation(self, value: float) -> float:
        h = self.residual(value)
        op = self.goal.op
        return max(0.0, -h) if op == ">=" else max(0.0, h) if op == "<=" else abs(h)

    def satisfied(self, value: float) -> bool:
        return self.goal.satisfied(value)

    def miss(self, value: float) -> str:
        """How far an achieved value misses the goal, in the goal's units and percent."""
        gap = self.violation(value) * self.scale
        unit = f" {self.goal.unit}" if self.goal.unit else ""
        return (
            f"{self.goal.describe()} ({self.describe_extent()}): achieved {value:.4g}{unit}, misses by "
            f"{gap:.4g}{unit} ({100 * self.violation(value):.1f}%)"
        )
