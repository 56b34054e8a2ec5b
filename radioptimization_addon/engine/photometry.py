"""Photometry of scene-linear Rec.709 RGB (Blender's working space), after design.md §2.

Luminance weights come from colour-science's ITU-R BT.709 RGB -> XYZ matrix (its Y row:
0.2126, 0.7152, 0.0722). Luminous quantities are 683 lm/W × Y of the radiometric ones.
"""

from __future__ import annotations

import warnings
from functools import cache

import numpy as np

LUMINOUS_EFFICACY = 683.0  # lm/W


@cache
def y_weights() -> np.ndarray:
    """The Y row of colour-science's BT.709 RGB -> XYZ matrix. colour-science is imported here, on the first
    luminance, not with the module: its import takes ~0.8 s (all of its subpackages), which every process
    importing the add-on paid (Blender's start-up with the extension enabled, each CLI run that stops at a
    bad file or spec)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # colour warns about optional matplotlib at import
        import colour

    w = np.asarray(colour.RGB_COLOURSPACES["ITU-R BT.709"].matrix_RGB_to_XYZ[1], dtype=np.float64)
    w.setflags(write=False)
    return w


def srgb_decode(values) -> np.ndarray:
    """The sRGB transfer function, decoding (IEC 61966-2-1; colour-science's ``eotf_sRGB``, which the
    tests compare it with): what Cycles applies to an 8-bit sRGB texture's blended texels. Written here in
    numpy because colour-science's is ~20× slower on the million-value arrays a texture's mean blends."""
    v = np.asarray(values, dtype=np.float32)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def srgb_encode(linear) -> np.ndarray:
    """The sRGB transfer function, encoding (colour-science's ``eotf_inverse_sRGB``), of linear values
    clipped to [0, 1]: display values for pictures."""
    v = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1 / 2.4) - 0.055)


def luminance(rgb) -> np.ndarray:
    """Y of linear Rec.709 RGB, over the last axis."""
    return np.asarray(rgb, dtype=np.float64) @ y_weights()


def illuminance_lx(irradiance_rgb) -> np.ndarray:
    """Illuminance (lx) from incident irradiance (W/m² per channel)."""
    return LUMINOUS_EFFICACY * luminance(irradiance_rgb)


def luminous_exitance(radiosity_rgb) -> np.ndarray:
    """Luminous exitance M (lm/m²) from radiosity B (W/m² per channel)."""
    return LUMINOUS_EFFICACY * luminance(radiosity_rgb)


def luminance_cd_m2(radiosity_rgb) -> np.ndarray:
    """Luminance (cd/m²) of a diffuse surface of radiosity B: 683·Y(B)/π."""
    return luminous_exitance(radiosity_rgb) / np.pi
