"""The objective library (paper §3.3): terms of the lighting state, their values and gradients.

Every term reads each element's visible side (``model.primary``); P_i is the brightness in brils from
perception.py, A_i the element area. Sets: *all* = visible elements that are not CLASS_EXCLUDED and not
emitting, *walls* / *horizontal* = those of that surface class (meshing.py: |n_z| ≥ cos 30° is
horizontal). CLASS_EXCLUDED elements take part in no perception term (nor in the adaptation).

Emitting surfaces (the elements of emissive meshes, even at strength 0) are left out of the impression
terms by default: the paper's terms describe how the lit room looks, and a glowing surface in the sums
lets an optimizer "brighten the room" by driving a fixture's own luminance to its bound (a hot spot
10⁵× brighter than the walls dominates every area-weighted mean). ``include_emitters=True``
(``optimizer.perception_includes_emitters``) keeps the paper's all-element sums. Emitters still count
in the adaptation level (the eye adapts to what it sees; a brighter adaptation only lowers the
brightness of the rest, so it gives no reason to raise an emitter) and in goals that name them.

    energy       = Σ_i A_i · Y(B_i)                    over all visible elements (W, luminance-weighted;
                                                       the paper's f_energy = Σ B_i A_i)
    power        = Σ_k s_k · flux_per_strength_k      total emitted flux of the sources (W); a cos^n spot
                                                       emits its flux Φ whatever its exponent
    brightness   = Σ_all P_i A_i / Σ_all A_i
    non_uniform  = −( Σ_walls (P̄_i − P_i)² A_i / Σ_walls A_i + ε )^½        (the paper's sign)
                   P̄_i: area-weighted mean brightness of the considered elements sharing a vertex with
                   i (``model.neighbours``); a wall element without such neighbours contributes 0;
                   ε = 10⁻¹² bril² keeps the square root differentiable when the walls are uniform
    peripheral   = Σ_horizontal P_i A_i / Σ_horizontal A_i − Σ_walls P_i A_i / Σ_walls A_i
    clear        = 0.89963 brightness − 0.38098 non_uniform − 0.58060 peripheral
    pleasant     = 0.78437 brightness − 0.52679 non_uniform + 0.23984 peripheral
    private      = 0.89064 brightness + 0.31562 non_uniform − 0.08648 peripheral

(INDSCAL coefficients exactly as the paper.) A set with no elements gives a mean of 0.

The objective is Σ weight · (+1 for ``min``, −1 for ``max``) · term: a minimization. The three
impressions are linear in the three pattern terms, so the objective reduces to coefficients on the
five base terms (energy, power, brightness, non_uniform, peripheral) and its gradient is one
cotangent: ∂f/∂B, ∂f/∂P and ∂f/∂s, which the optimization layer pulls back through perception and the
radiosity adjoint.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .meshing import CLASS_HORIZONTAL, CLASS_WALL
from .perception import BrightnessField, Perception
from .photometry import y_weights
from .problem import TERMS, ObjectiveTerm

BASE_TERMS = ("energy", "power", "brightness", "non_uniform", "peripheral")
INDSCAL = {
    "clear": {"brightness": 0.89963, "non_uniform": -0.38098, "peripheral": -0.58060},
    "pleasant": {"brightness": 0.78437, "non_uniform": -0.52679, "peripheral": 0.23984},
    "private": {"brightness": 0.89064, "non_uniform": 0.31562, "peripheral": -0.08648},
}
assert TERMS == BASE_TERMS + tuple(INDSCAL), "problem.TERMS names the library's terms"
NON_UNIFORM_EPSILON = 1e-12  # bril², inside the square root
PERCEPTUAL_TERMS = ("brightness", "non_uniform", "peripheral", *INDSCAL)


@dataclass
class Measures:
    """The per-element quantities of a solved lighting state that terms and goals read."""

    element_radiosity: np.ndarray  # B (N, 3) of the visible sides, W/m²
    element_irradiance: np.ndarray  # incident irradiance (N, 3), W/m²
    field: BrightnessField  # brightness P (N,) brils and its intermediates
    strengths: np.ndarray  # (K,)
    flux_per_strength: np.ndarray  # (K,)
    points: dict = field(default_factory=dict)  # work planes' irradiance at their points: {WorkPlane: (M, 3)}


@dataclass
class Cotangent:
    """∂f/∂(measures) of a scalar f: what the adjoint pulls back to the variables."""

    radiosity: np.ndarray  # (N, 3)
    irradiance: np.ndarray  # (N, 3)
    brightness: np.ndarray  # (N,)
    strength: np.ndarray  # (K,)
    points: dict = field(default_factory=dict)  # {WorkPlane: (M, 3)} on the work planes' point irradiance

    @classmethod
    def zeros(cls, n: int, k: int) -> Cotangent:
        return cls(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.zeros(k))


class Objective:
    """Σ weight · (±1) · term over ObjectiveTerms (problem.py), minimized."""

    def __init__(self, terms=()):
        self.terms: list[ObjectiveTerm] = list(terms)

    def coefficients(self) -> dict[str, float]:
        """The objective as coefficients on the base terms."""
        c = dict.fromkeys(BASE_TERMS, 0.0)
        for t in self.terms:
            for base, w in INDSCAL.get(t.term, {t.term: 1.0}).items():
                c[base] += t.signed_weight * w
        return c

    def value(self, terms: dict[str, float]) -> float:
        return float(sum(t.signed_weight * terms[t.term] for t in self.terms))


class TermLibrary:
    """All terms of the library for one model: the element sets and the neighbour-difference operator
    are built once."""

    def __init__(self, model, perception: Perception, include_emitters: bool = False):
        el = model.elements
        self.model = model
        self.perception = perception
        self.visible = model.primary >= 0
        self.emitting = np.any(el.emission > 0, axis=1)
        considered = perception.considered if include_emitters else perception.considered & ~self.emitting
        self.considered = considered
        self.area = el.area
        self.energy_weight = np.where(self.visible, el.area, 0.0)  # (N,) times Y(B)
        self.all_weight = self._mean_weights(considered)
        self.wall = considered & (el.surface_class == CLASS_WALL)
        self.wall_weight = self._mean_weights(self.wall)
        self.horizontal_weight = self._mean_weights(considered & (el.surface_class == CLASS_HORIZONTAL))
        # D @ P = (P̄_i − P_i) on wall rows that have considered neighbours, 0 elsewhere.
        nb = (model.neighbours @ sp.diags(considered.astype(np.float64))).tocsr()
        rowsum = np.asarray(nb.sum(axis=1)).ravel()
        has = self.wall & (rowsum > 0)
        inv = np.divide(1.0, rowsum, out=np.zeros_like(rowsum), where=has)
        mean_op = sp.diags(inv) @ nb
        self.difference = (mean_op - sp.diags(has.astype(np.float64))).tocsr()
        self.difference_T = self.difference.T.tocsr()

    def _mean_weights(self, mask: np.ndarray) -> np.ndarray:
        a = np.where(mask, self.area, 0.0)
        total = a.sum()
        return a / total if total > 0 else a

    # ---- values ----
    def values(self, m: Measures) -> dict[str, float]:
        """Every term of the library."""
        p = m.field.brightness
        base = {
            "energy": float(self.energy_weight @ (m.element_radiosity @ y_weights())),
            "power": float(m.strengths @ m.flux_per_strength),
            "brightness": float(self.all_weight @ p),
            "non_uniform": -float(np.sqrt(self._wall_mean_square(p) + NON_UNIFORM_EPSILON)),
            "peripheral": float(self.horizontal_weight @ p - self.wall_weight @ p),
        }
        for name, combo in INDSCAL.items():
            base[name] = float(sum(w * base[b] for b, w in combo.items()))
        return base

    def _wall_mean_square(self, p: np.ndarray) -> float:
        d = self.difference @ p
        return float(self.wall_weight @ (d * d))

    # ---- gradients ----
    def add_cotangent(self, m: Measures, coefficients: dict[str, float], cot: Cotangent, scale: float = 1.0):
        """cot += scale · ∂(Σ_b c_b · base term b)/∂(measures)."""
        c = {b: scale * coefficients.get(b, 0.0) for b in BASE_TERMS}
        if c["energy"]:
            cot.radiosity += c["energy"] * self.energy_weight[:, None] * y_weights()[None, :]
        if c["power"]:
            cot.strength += c["power"] * m.flux_per_strength
        if c["brightness"]:
            cot.brightness += c["brightness"] * self.all_weight
        if c["peripheral"]:
            cot.brightness += c["peripheral"] * (self.horizontal_weight - self.wall_weight)
        if c["non_uniform"]:
            p = m.field.brightness
            d = self.difference @ p
            root = np.sqrt(float(self.wall_weight @ (d * d)) + NON_UNIFORM_EPSILON)
            cot.brightness += c["non_uniform"] * (-(self.difference_T @ (self.wall_weight * d)) / root)
