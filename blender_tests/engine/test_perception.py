"""Perception (Tumblin–Rushmeier brightness, object-space adaptation) and the pattern terms built on it."""

import numpy as np
import pytest

from radioptimization_addon.engine import shapes
from radioptimization_addon.engine.meshing import CLASS_EXCLUDED, CLASS_HORIZONTAL, CLASS_WALL
from radioptimization_addon.engine.objectives import INDSCAL, Measures, Objective, TermLibrary
from radioptimization_addon.engine.perception import LUMINOUS_EXITANCE_FLOOR, Perception
from radioptimization_addon.engine.photometry import y_weights
from radioptimization_addon.engine.problem import ObjectiveTerm
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings
from radioptimization_addon.engine.scene import PointLight, Scene


@pytest.fixture(scope="module")
def model():
    meshes = shapes.room_walls((2.0, 2.0, 2.0), 0.5)
    meshes.append(shapes.rectangle("Desk", (1.0, 1.0, 0.7), (0.4, 0, 0), (0, 0.3, 0), 0.6))
    meshes.append(shapes.box("Plant", (0.2, 0.2, 0.0), (0.5, 0.5, 0.6), 0.3, surface_class="excluded"))
    scene = Scene(meshes=meshes, point_lights=[PointLight("Lamp", (1.0, 1.0, 1.8), 50.0)])
    return RadiosityModel(scene, Settings(max_element_size=0.5, rays_per_side=64, tolerance=1e-12))


def reference_brightness(b, area, considered, floor=LUMINOUS_EXITANCE_FLOOR, alpha=None):
    """Paper §2.3.1 written out independently: L (lambert) = M/10⁴, α = area-weighted mean log10 L."""
    m = 683.0 * (b @ y_weights()) + floor  # Y of BT.709 (colour-science: 0.2126, 0.7152, 0.0722)
    log_l = np.log10(m / 1e4)
    if alpha is None:
        alpha = np.sum(area[considered] * log_l[considered]) / np.sum(area[considered])
    lw = alpha + 0.84
    aa = 0.4 * lw + 2.92
    bb = -0.4 * lw**2 - 2.584 * lw + 2.0208
    return 10 ** (aa * log_l + bb), alpha


def random_radiosity(model, rng):
    return rng.uniform(0.01, 5.0, (model.elements.count, 3)) * rng.uniform(
        0.1, 10.0, (model.elements.count, 1)
    )


def test_brightness_matches_the_paper_formula(model, rng):
    p = Perception(model)
    b = random_radiosity(model, rng)
    field = p.evaluate(b)
    expected, alpha = reference_brightness(b, model.elements.area, p.considered)
    assert field.adaptation == pytest.approx(alpha, rel=1e-12)
    np.testing.assert_allclose(field.brightness, expected, rtol=1e-12)


def test_luminance_weights_are_bt709():
    np.testing.assert_allclose(y_weights(), [0.2126, 0.7152, 0.0722], atol=1e-4)


def test_known_value():
    # M = 100 lm/m² everywhere: L = 0.01 lambert, α = −2, log10 Lw = −1.16, aa = 2.456,
    # bb = −0.4·1.3456 + 2.584·1.16 + 2.0208 = 4.47944, log10 P = −4.912 + 4.47944.
    from radioptimization_addon.engine.perception import adaptation_coefficients

    aa, bb = adaptation_coefficients(-2.0 + 0.84)
    assert aa == pytest.approx(2.456)
    assert bb == pytest.approx(-0.4 * 1.16**2 + 2.584 * 1.16 + 2.0208)


def test_floor_keeps_dark_elements_finite(model):
    p = Perception(model)
    field = p.evaluate(np.zeros((model.elements.count, 3)))
    assert np.all(np.isfinite(field.brightness)) and np.all(field.brightness > 0)
    np.testing.assert_allclose(field.log_luminance, np.log10(LUMINOUS_EXITANCE_FLOOR / 1e4))


def test_solver_undershoot_below_zero_counts_as_dark(model, rng):
    """A dark element's radiosity can come out of GMRES a hair below 0 (within the solve's tolerance):
    brightness must stay finite, equal to an exactly dark element's, with no derivative there."""
    p = Perception(model)
    b = random_radiosity(model, rng)
    dark = np.arange(model.elements.count) % 7 == 0
    b[dark] = 0.0
    reference = p.evaluate(b)
    b[dark] = -1e-5  # 683 · 1e-5 lm/m² below zero: more than the floor, so log10 would be NaN unclamped
    field = p.evaluate(b)
    np.testing.assert_array_equal(field.brightness, reference.brightness)
    assert field.adaptation == reference.adaptation
    grad = p.vjp(field, np.ones(model.elements.count))
    assert np.all(grad[dark] == 0.0) and np.all(grad[~dark] != 0.0)


def test_adaptation_is_area_weighted_and_ignores_excluded(model, rng):
    p = Perception(model)
    el = model.elements
    excluded = el.surface_class == CLASS_EXCLUDED
    assert excluded.any() and not p.considered[excluded].any()
    b = random_radiosity(model, rng)
    alpha = p.adaptation_level(b)
    b2 = b.copy()
    b2[excluded] *= 1000.0
    assert p.adaptation_level(b2) == pytest.approx(alpha, abs=1e-14)
    # a uniform field adapts to its own level, whatever the areas
    uniform = np.full_like(b, 0.3)
    m = 683.0 * 0.3 + LUMINOUS_EXITANCE_FLOOR
    assert p.adaptation_level(uniform) == pytest.approx(np.log10(m / 1e4), rel=1e-12)


def test_fixed_adaptation_is_frozen_at_the_first_state(model, rng):
    p = Perception(model, adaptation="fixed")
    b = random_radiosity(model, rng)
    first = p.evaluate(b)
    later = p.evaluate(b * 7.0)
    assert later.adaptation == first.adaptation
    expected, _ = reference_brightness(b * 7.0, model.elements.area, p.considered, alpha=first.adaptation)
    np.testing.assert_allclose(later.brightness, expected, rtol=1e-12)


@pytest.mark.parametrize("adaptation", ["differentiated", "fixed"])
def test_vjp_matches_finite_differences(model, rng, adaptation):
    p = Perception(model, adaptation=adaptation, fixed_adaptation=-1.7 if adaptation == "fixed" else None)
    b = random_radiosity(model, rng)
    weights = rng.normal(size=model.elements.count)

    def f(bb):
        return float(weights @ p.evaluate(bb).brightness)

    grad = p.vjp(p.evaluate(b), weights)
    # directional derivatives along random directions, and along single channels of single elements
    for _ in range(3):
        d = rng.normal(size=b.shape) * b
        h = 1e-6
        fd = (f(b + h * d) - f(b - h * d)) / (2 * h)
        assert np.sum(grad * d) == pytest.approx(fd, rel=1e-6)
    i = int(np.argmax(np.abs(grad[:, 1])))
    h = 1e-6 * b[i, 1]
    bp, bm = b.copy(), b.copy()
    bp[i, 1] += h
    bm[i, 1] -= h
    assert grad[i, 1] == pytest.approx((f(bp) - f(bm)) / (2 * h), rel=1e-5)


# ---- pattern terms (objectives.py) on given brightness fields ----


def measures_with_brightness(model, p_values):
    perception = Perception(model)
    b = np.full((model.elements.count, 3), 0.5)
    field = perception.evaluate(b)
    field.brightness = np.asarray(p_values, dtype=float)
    return Measures(b, b, field, np.array([50.0]), np.array([1.0])), perception


def test_pattern_terms_follow_the_paper(model, rng):
    el = model.elements
    p_values = rng.uniform(0.1, 3.0, el.count)
    m, perception = measures_with_brightness(model, p_values)
    lib = TermLibrary(model, perception)
    t = lib.values(m)
    considered = perception.considered & ~np.any(el.emission > 0, axis=1)  # emitters: in no term
    a = el.area

    def mean(mask):
        return np.sum(p_values[mask] * a[mask]) / np.sum(a[mask])

    walls = considered & (el.surface_class == CLASS_WALL)
    horizontal = considered & (el.surface_class == CLASS_HORIZONTAL)
    assert t["brightness"] == pytest.approx(mean(considered), rel=1e-12)
    assert t["peripheral"] == pytest.approx(mean(horizontal) - mean(walls), rel=1e-12)
    # non_uniform: −RMS of (P̄_i − P_i) over the walls, P̄_i the area-weighted mean of the neighbours
    nb = model.neighbours.toarray() > 0
    diffs = []
    for i in np.nonzero(walls)[0]:
        j = np.nonzero(nb[i] & considered)[0]
        diffs.append(np.sum(a[j] * p_values[j]) / np.sum(a[j]) - p_values[i] if len(j) else 0.0)
    diffs = np.array(diffs)
    rms = np.sqrt(np.sum(a[walls] * diffs**2) / np.sum(a[walls]))
    assert t["non_uniform"] == pytest.approx(-rms, rel=1e-9)
    assert t["energy"] == pytest.approx(np.sum(a * (np.full((el.count, 3), 0.5) @ y_weights())), rel=1e-12)
    assert t["power"] == pytest.approx(50.0)
    for name, coefficients in INDSCAL.items():
        assert t[name] == pytest.approx(sum(w * t[b] for b, w in coefficients.items()), rel=1e-12)
    assert INDSCAL["clear"] == {"brightness": 0.89963, "non_uniform": -0.38098, "peripheral": -0.58060}
    assert INDSCAL["pleasant"] == {"brightness": 0.78437, "non_uniform": -0.52679, "peripheral": 0.23984}
    assert INDSCAL["private"] == {"brightness": 0.89064, "non_uniform": 0.31562, "peripheral": -0.08648}


def test_excluded_elements_take_part_in_no_perception_term(model, rng):
    el = model.elements
    p_values = rng.uniform(0.1, 3.0, el.count)
    m, perception = measures_with_brightness(model, p_values)
    lib = TermLibrary(model, perception)
    before = lib.values(m)
    m.field.brightness = np.where(el.surface_class == CLASS_EXCLUDED, 1e6, p_values)
    after = lib.values(m)
    for name in ("brightness", "non_uniform", "peripheral", "clear", "pleasant", "private"):
        assert after[name] == pytest.approx(before[name], rel=1e-12)


def test_emitters_take_part_in_no_impression_term_unless_asked():
    meshes = shapes.room_walls((2.0, 2.0, 2.0), 0.5)
    meshes.append(shapes.rectangle("Glow", (1.0, 1.99, 1.2), (0.3, 0, 0), (0, 0, 0.3), 0.5, emission=(2, 2, 2)))
    model = RadiosityModel(Scene(meshes=meshes), Settings(max_element_size=0.5, rays_per_side=32))
    glow = model.elements.object_mask(["Glow"])
    p_values = np.random.default_rng(4).uniform(0.1, 3.0, model.elements.count)
    m, perception = measures_with_brightness(model, p_values)
    before = {flag: TermLibrary(model, perception, flag).values(m) for flag in (False, True)}
    m.field.brightness = np.where(glow, 1e6, p_values)
    after = {flag: TermLibrary(model, perception, flag).values(m) for flag in (False, True)}
    for name in ("brightness", "non_uniform", "peripheral", "clear", "pleasant", "private"):
        assert after[False][name] == pytest.approx(before[False][name], rel=1e-12)
    assert after[True]["brightness"] > 1e3 * before[True]["brightness"]  # the paper's all-element sums


def test_objective_is_a_signed_weighted_sum():
    terms = {
        "energy": 3.0,
        "power": 10.0,
        "brightness": 2.0,
        "non_uniform": -1.0,
        "peripheral": 0.5,
        "clear": 1.0,
        "pleasant": 4.0,
        "private": -2.0,
    }
    obj = Objective([ObjectiveTerm("power", "min", 0.5), ObjectiveTerm("pleasant", "max", 2.0)])
    assert obj.value(terms) == pytest.approx(0.5 * 10.0 - 2.0 * 4.0)
    c = obj.coefficients()
    assert c["power"] == 0.5
    assert c["brightness"] == pytest.approx(-2.0 * 0.78437)
    assert c["non_uniform"] == pytest.approx(2.0 * 0.52679)
