"""Perceived brightness (brils) of every element: Tumblin & Rushmeier's model in object space
(paper §2.3.1, design.md §2).

Per element i (its visible side, ``model.primary``):

    M_i     = 683 · Y(B_i)                        luminous exitance, lm/m²
    L_i     = (M_i + M_floor) / 10⁴               luminance in lamberts (the paper's B/10,000)
    ℓ_i     = log10 L_i
    α       = Σ_j A_j ℓ_j / Σ_j A_j               adaptation: area-weighted mean over the *considered*
                                                  elements (visible, not CLASS_EXCLUDED)
    u       = log10 Lw = α + 0.84                 white adapting luminance
    aa      = 0.4 u + 2.92
    bb      = −0.4 u² − 2.584 u + 2.0208
    P_i     = 10^(aa · ℓ_i + bb)                  brightness, brils

``M_floor`` (``LUMINOUS_EXITANCE_FLOOR`` = 10⁻³ lm/m², i.e. a luminance of about 3·10⁻⁴ cd/m², the
low end of scotopic vision) is *added* to every exitance, so unlit elements have a finite log and the
model stays smooth; it changes the brightness of any element lit above ~1 lm/m² by less than 0.1%.

Adaptation is either

- ``"differentiated"`` (default): α follows the lighting, and its derivative is part of the gradient
  (the paper's ∂α/∂E_k term), or
- ``"fixed"``: α is a constant (``fixed_adaptation``; if not given, the adaptation of the first state
  evaluated, which in an optimization is the starting design), the paper's ∂α/∂E_k = 0 variant. The
  value and the gradient then describe the same function, so both variants have exact gradients.

Derivatives, as a vector-Jacobian product (given ∂f/∂P_i, return ∂f/∂B_i per channel):

    r_i        = ∂f/∂P_i · P_i · ln 10                    (= ∂f/∂ log10 P_i)
    ∂f/∂ℓ_i    = r_i · aa  +  a_i · Σ_j r_j (0.4 ℓ_j − 0.8 u − 2.584)   (second part if differentiated;
                                                                     a_i = A_i/ΣA over considered)
    ∂f/∂B_i,c  = ∂f/∂ℓ_i / ((M_i + M_floor) ln 10) · 683 · Y_c
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .meshing import CLASS_EXCLUDED
from .photometry import LUMINOUS_EFFICACY, luminous_exitance, y_weights

LUMINOUS_EXITANCE_FLOOR = 1e-3  # lm/m², added to M before the logarithm
LAMBERT_PER_LM_M2 = 1e-4  # L (lambert) = M (lm/m²) / 10⁴
WHITE_OFFSET = 0.84  # log10 Lw = α + 0.84
ADAPTATION_MODES = ("differentiated", "fixed")
LN10 = np.log(10.0)


def adaptation_coefficients(log_white: float) -> tuple[float, float]:
    """Tumblin–Rushmeier aa, bb for a white adapting luminance log10 Lw."""
    aa = 0.4 * log_white + 2.92
    bb = -0.4 * log_white**2 - 2.584 * log_white + 2.0208
    return aa, bb


@dataclass
class BrightnessField:
    """Brightness of every element and the intermediate values its derivative needs."""

    brightness: np.ndarray  # P (N,) brils (also computed for excluded elements, with the same α)
    log_luminance: np.ndarray  # ℓ (N,) log10 lamberts
    exitance: np.ndarray  # max(M, 0) + M_floor (N,) lm/m²
    lit: np.ndarray  # (N,) bool: M >= 0 (elsewhere M is clamped to 0 and has no derivative)
    adaptation: float  # α
    aa: float
    bb: float


class Perception:
    """Brightness in brils of the elements of a model, with object-space, area-weighted adaptation."""

    def __init__(
        self,
        model,
        adaptation: str = "differentiated",
        fixed_adaptation: float | None = None,
        exitance_floor: float = LUMINOUS_EXITANCE_FLOOR,
    ):
        if adaptation not in ADAPTATION_MODES:
            raise InputError(
                f"perception.adaptation: '{adaptation}' is not one of {', '.join(ADAPTATION_MODES)}"
            )
        if not exitance_floor > 0:
            raise InputError(f"perception.exitance_floor: must be positive, got {exitance_floor!r}")
        el = model.elements
        self.model = model
        self.adaptation_mode = adaptation
        self.fixed_adaptation = fixed_adaptation
        self.exitance_floor = float(exitance_floor)
        self.visible = model.primary >= 0
        self.considered = self.visible & (el.surface_class != CLASS_EXCLUDED)
        area = np.where(self.considered, el.area, 0.0)
        total = area.sum()
        self.adaptation_weights = area / total if total > 0 else area  # a_i (N,)

    @property
    def differentiated(self) -> bool:
        return self.adaptation_mode == "differentiated"

    def _exitance(self, element_radiosity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """max(M, 0) + M_floor (N,) lm/m² and where M >= 0. Luminous exitance M is clamped at 0: a dark
        element's radiosity can come out of the solver a hair below 0 (an error within the solve's
        tolerance), which the logarithm must not see."""
        lum = luminous_exitance(element_radiosity)
        lit = lum >= 0
        return np.where(lit, lum, 0.0) + self.exitance_floor, lit

    def adaptation_level(self, element_radiosity: np.ndarray) -> float:
        """α = area-weighted mean log10 luminance (lamberts) over the considered elements."""
        m, _ = self._exitance(element_radiosity)
        return float(self.adaptation_weights @ np.log10(m * LAMBERT_PER_LM_M2))

    def evaluate(self, element_radiosity: np.ndarray) -> BrightnessField:
        """Brightness of every element from its radiosity B (N, 3) W/m²."""
        m, lit = self._exitance(element_radiosity)
        ell = np.log10(m * LAMBERT_PER_LM_M2)
        if self.adaptation_mode == "fixed" and self.fixed_adaptation is not None:
            alpha = float(self.fixed_adaptation)
        else:
            alpha = float(self.adaptation_weights @ ell)
            if self.adaptation_mode == "fixed":
                self.fixed_adaptation = alpha  # frozen at the first state evaluated
        aa, bb = adaptation_coefficients(alpha + WHITE_OFFSET)
        p = 10.0 ** (aa * ell + bb)
        return BrightnessField(
            brightness=p, log_luminance=ell, exitance=m, lit=lit, adaptation=alpha, aa=aa, bb=bb
        )

    def vjp(self, field: BrightnessField, d_brightness: np.ndarray) -> np.ndarray:
        """∂f/∂B (N, 3) for a scalar f with ∂f/∂P = ``d_brightness`` (N,)."""
        r = d_brightness * field.brightness * LN10
        d_ell = r * field.aa
        if self.differentiated:
            u = field.adaptation + WHITE_OFFSET
            d_alpha = float(r @ (0.4 * field.log_luminance - 0.8 * u - 2.584))
            d_ell = d_ell + d_alpha * self.adaptation_weights
        d_m = np.where(field.lit, d_ell / (field.exitance * LN10), 0.0)
        return (d_m * LUMINOUS_EFFICACY)[:, None] * y_weights()[None, :]
