"""Method auto's hops (multistart.py, stage 2): the discrete moves a gradient does not make, from a design.

``hop_plan`` makes them in normalized coordinates alone: each free spot direction turned by ±0.2 in u or
v (one spot at a time; a 49° turn for the default 80° range) and sent to each of the four edges of its
range (u or v at −1 or +1, the other held: the far aims that a turn does not reach; measured on the
conference room's *private*, seed 1: the east spot from the floor to the west end wall above the table,
80° from its start, took the design from −2.36 to −3.35), each free power switched off
if on, on at the level of the brightest if off, each free reflectance sent to the far end of its range
(measured on the conference room's *clear*, seed 2: the north wall from 0.85 to 0.20 took the design
from +0.073 to −0.199, a step no gradient of the starts took), and each free exponent ``EXPONENT_STEP``
of its log range narrower and wider (×/÷ 1.85 for [1, 60]; *clear*, seed 1: the east spot from n = 13.9
to 7.3 took the design from −0.955 to −1.233, where its gradient had stopped).

``mirror_hops`` makes the move a lighting designer makes with a symmetric pair of fixtures: each spot
and its nearest aimed spot exchange their beams, each mirrored through the plane that bisects the two,
with their exponents and powers. In the conference room the two spots face each other across the room,
and the designs with the west spot on the east wall and the east spot on the south wall and their
mirror images came out as separate basins that no turn of one spot at a time crossed.

``exponent_swaps`` makes another move on such a pair: the wide beam made narrow and the narrow one wide,
the aims held. Measured on *private*, seed 0: from the default's design (−3.444; west spot down at
n = 46, east spot up at n = 7.7) the swap and three polishes reached −4.23, a basin that seed 2's default
had found (−4.56 there; −4.45 on seed 0's model, polished) and no exponent step reached (46 to 15 is
three steps, each losing on its own).

``target_hops`` makes the move a lighting designer makes for a task: each aimed spot pointed at the
centre of a goal's target that asks for light (a ``>=`` or ``=`` goal: at least so many lux on the
table), its
beam, where the exponent is free, made as wide as the target (the half-intensity cone reaching the
target's edge as the spot sees it; ``_covering_exponent``). Measured on *private*: at seeds 4 and 1 the
default ended with two lamps at the ceiling's cap (−3.964, −4.222) while the best designs found on those
models light one (−4.740, −4.569); from those ends, the east (seed 4) or west (seed 1) spot on the table
as a wide beam and three polishes reached the one-lamp family, −4.638 and −4.500 — a move no turn, edge
or exponent step makes, since the spot must turn onto the table and widen at once, and only then can a
lamp go off.

``mirror_hops`` also makes the whole design's mirror image: the spots' exchange with every lamp's power
moved to the lamp at its mirror image (within ``MIRROR_TOLERANCE``). The conference room is symmetric
about the plane between its spots, and its *private* designs come in mirror pairs: lamp 2 with the east
spot up into the ceiling beside its pool and the west spot down on the table, or lamp 1 with the west
spot up and the east one down. The spots' exchange alone left the lamp where it was and led nowhere;
measured at seed 0, the search ended at −4.6871 (lamp 1) without the whole mirror, at −4.8145 (lamp 2)
with it (on the recast model the first is the better: recast.py's runner-up).

``lamp_swaps`` moves the light to another fixture: each lamp that is on and each that is off trade
powers, a move the power re-solve of a switch-off hop makes only when its SLSQP happens to reach it.

``substitution_hops`` (multistart.py's stage 4 alone) switch a lamp off while a spot takes its place: each
spot's beam ``SUBSTITUTION_STEPS`` exponent steps wider or narrower, or pointed at the task as
``target_hops`` point it. Measured on *private*, seed 3: the search ended with two lamps at the
ceiling's cap (−4.2066); a lamp switched off came back on when the powers were solved again, one
exponent step with it went back too, and with the east spot's beam two steps wider the polishes
reached the one-lamp family (−4.5200).

At every hop the powers are then solved again (multistart.py, ``_scan_start``).
"""

from __future__ import annotations

import numpy as np

from ..scene import AreaLight

# hop_plan: the turns of a spot's (u, v), the level (normalized) above which a power counts as on, and
# an exponent's step (normalized, on its log scale)
AIMS = ((0.2, 0.0), (-0.2, 0.0), (0.0, 0.2), (0.0, -0.2))
SWITCH_OFF = 0.01
MIRROR_TOLERANCE = 0.05  # m: a lamp within this of another's mirror image is its image (mirror_hops)
EXPONENT_STEP = 0.15
SUBSTITUTION_STEPS = (-3, -2, 2, 3)  # substitution_hops: a spot's exponent steps while a lamp goes off


def lamps_on(z: np.ndarray, power: np.ndarray) -> tuple:
    """Which free powers of a design (normalized ``z``, ``power`` the mask of its power variables) are on:
    above ``SWITCH_OFF`` of their range, as ``hop_plan`` switches them."""
    return tuple(z[power] > SWITCH_OFF)


def all_hops(problem, z_best: np.ndarray) -> list[np.ndarray]:
    """Every hop from a design, in this order: ``hop_plan``'s, ``lamp_swaps``', ``mirror_hops``',
    ``exponent_swaps``', ``target_hops``'."""
    return (hop_plan(z_best, problem.variables.names) + lamp_swaps(problem, z_best) + mirror_hops(problem, z_best)
            + exponent_swaps(problem, z_best) + target_hops(problem, z_best))


def _lamps(v) -> list[tuple[int, int]]:
    """(variable index, source index) of the free powers of the sources that are not the problem's spots:
    its lamps."""
    return [(i, k) for i, k in v.power_variables if k not in v.spots]


def lamp_swaps(problem, z_best: np.ndarray) -> list[np.ndarray]:
    """Each lamp that is on (above ``SWITCH_OFF``) and each lamp that is off trade powers: the light moved
    to another fixture (module docstring)."""
    v = problem.variables
    x = v.from_unit(z_best)
    lamps = [i for i, _ in _lamps(v)]
    out = []
    for i in lamps:
        for j in lamps:
            if z_best[i] > SWITCH_OFF >= z_best[j]:
                z = z_best.copy()
                _trade(v, z, z_best, x, i, j)
                out.append(z)
    return out


def hop_plan(z_best: np.ndarray, names: list[tuple[str, str]]) -> list[np.ndarray]:
    """The hops from a design (module docstring): every free spot direction turned by each of ``AIMS``
    ((u, v) of variables.py's direction map, one spot at a time) and sent to each edge of its range
    (u or v at ±1, the other held), every free power switched
    off if it is on (above ``SWITCH_OFF`` of its range), else on at the level of the brightest, and
    every free reflectance sent to the far end of its range (the lower bound from the upper half, else
    the upper bound), and every free exponent ``EXPONENT_STEP`` up and down (within [0, 1])."""
    power = np.array([label == "power" for _, label in names], dtype=bool)
    out = []
    for i in (i for i, (_, label) in enumerate(names) if label == "direction.u"):
        for du, dv in AIMS:
            z = z_best.copy()
            z[i] += 0.5 * du  # u ∈ [−1, 1] is z = (u + 1)/2
            z[i + 1] += 0.5 * dv
            z = np.clip(z, 0.0, 1.0)
            if np.any(z != z_best):  # a turn past the range's edge from the edge is no hop
                out.append(z)
        for j in (i, i + 1):  # the edges of the range: u, then v, at −1 and +1 (z = 0, 1)
            for end in (0.0, 1.0):
                if z_best[j] != end:
                    z = z_best.copy()
                    z[j] = end
                    out.append(z)
    level = float(np.max(z_best[power]))
    for i in np.nonzero(power)[0]:
        z = z_best.copy()
        z[i] = 0.0 if z_best[i] > SWITCH_OFF else level
        out.append(z)
    for i in (i for i, (_, label) in enumerate(names) if label == "reflectance"):
        z = z_best.copy()
        z[i] = 0.0 if z_best[i] > 0.5 else 1.0
        out.append(z)
    for i in (i for i, (_, label) in enumerate(names) if label == "exponent"):
        for step in (EXPONENT_STEP, -EXPONENT_STEP):
            z = z_best.copy()
            z[i] = np.clip(z[i] + step, 0.0, 1.0)
            if z[i] != z_best[i]:
                out.append(z)
    return out


def _positions(problem, keys: list[int]) -> dict[int, np.ndarray]:
    """Where the lights ``keys`` (source indices: spots and lamps, an area light at its centre) are."""
    sources, scene = problem.model.sources, problem.model.scene
    lights = {k: scene.light(sources[k].name) for k in keys}
    return {k: np.asarray(light.center if isinstance(light, AreaLight) else light.position, dtype=np.float64)
            for k, light in lights.items()}


def _aimed(v) -> list[int]:
    """The spots (source indices) whose direction is free."""
    return [k for k, spot in v.spots.items() if spot.direction_index is not None]


def _set_aim(z: np.ndarray, v, k: int, uv) -> None:
    """Spot ``k``'s (u, v) written into normalized ``z`` (u ∈ [−1, 1] is z = (u + 1)/2)."""
    i = v.spots[k].direction_index
    z[i:i + 2] = (np.asarray(uv) + 1.0) / 2.0


def _nearest_pairs(at: dict[int, np.ndarray]) -> list[tuple[int, int]]:
    """Each spot of ``at`` (source index: position) with its nearest other one (ties to the lower index),
    each pair once, in order of first appearance; spots at one position are not paired."""
    pairs = []
    for a in at:
        others = [b for b in at if b != a and np.linalg.norm(at[b] - at[a]) > 0]
        if others:
            b = min(others, key=lambda b: (np.linalg.norm(at[b] - at[a]), b))
            if (min(a, b), max(a, b)) not in pairs:
                pairs.append((min(a, b), max(a, b)))
    return pairs


def _trade(v, z: np.ndarray, z_best: np.ndarray, x: np.ndarray, i: int | None, j: int | None):
    """Variables ``i`` and ``j`` of ``z`` trade the values they have at the design (``z_best``, its
    ``x``): where their ranges agree, the normalized values exactly; else the values, each clipped to
    its new range. A missing variable (None) trades nothing."""
    if i is None or j is None:
        return
    if v.lower[i] == v.lower[j] and v.upper[i] == v.upper[j]:
        z[i], z[j] = z_best[j], z_best[i]
    else:
        _set_values(z, v, [i, j], [x[j], x[i]])


def _set_values(z: np.ndarray, v, indices: list[int], values) -> None:
    """Variables ``indices`` of normalized ``z`` set to the (unnormalized) ``values``, each clipped to
    [0, 1] of its range."""
    xs = v.from_unit(z)
    xs[indices] = values
    z[indices] = np.clip(v.to_unit(xs)[indices], 0.0, 1.0)


def mirror_hops(problem, z_best: np.ndarray) -> list[np.ndarray]:
    """Each free-aimed spot and its nearest free-aimed spot exchange their beams, each mirrored through
    the plane that bisects the two (the plane that maps one spot's position onto the other's), with
    their exponents and powers (module docstring), and after each such hop the whole design mirrored with
    its lamps (``_mirrored_lamps``; emissive meshes keep their power) where that moves a lamp's power; a
    pair whose mirrored axes leave a range is skipped."""
    v = problem.variables
    x = v.from_unit(z_best)
    power_of = {k: i for i, k in v.power_variables}
    aimed = _aimed(v)
    at = _positions(problem, aimed)
    axes = {k: v._direction(v.spots[k], x)[0] for k in aimed}
    # the lamps with a position (an emissive mesh's power stays where it is in the mirror image)
    lamps = [(i, k) for i, k in _lamps(v) if problem.model.sources[k].kind != "emissive"]
    lamps_at = _positions(problem, [k for _, k in lamps])
    out = []
    for a, b in _nearest_pairs(at):
        n = (at[b] - at[a]) / np.linalg.norm(at[b] - at[a])
        uv_a = v.aim(a, axes[b] - 2.0 * (axes[b] @ n) * n)
        uv_b = v.aim(b, axes[a] - 2.0 * (axes[a] @ n) * n)
        if uv_a is None or uv_b is None:
            continue
        z = z_best.copy()
        for k, uv in ((a, uv_a), (b, uv_b)):
            _set_aim(z, v, k, uv)
        _trade(v, z, z_best, x, v.spots[a].exponent_index, v.spots[b].exponent_index)
        _trade(v, z, z_best, x, power_of.get(a), power_of.get(b))
        out.append(z)
        whole = _mirrored_lamps(v, z, x, lamps, lamps_at, (at[a] + at[b]) / 2.0, n)
        if whole is not None:
            out.append(whole)
    return out


def _mirrored_lamps(v, z: np.ndarray, x: np.ndarray, lamps: list[tuple[int, int]], at: dict[int, np.ndarray],
                    centre: np.ndarray, n: np.ndarray) -> np.ndarray | None:
    """``z`` (a mirror hop) with every lamp's power (``lamps``: ``_lamps``' pairs, ``at``: their
    positions) moved to the lamp at its mirror image through the plane (``centre``, normal ``n``), within
    ``MIRROR_TOLERANCE``: the whole design mirrored. None when no lamp has an image or the powers do
    not change."""
    out = z.copy()
    for i, k in lamps:
        image = at[k] - 2.0 * ((at[k] - centre) @ n) * n
        partner = [j for j, m in lamps if np.linalg.norm(at[m] - image) <= MIRROR_TOLERANCE]
        if partner:
            _set_values(out, v, [partner[0]], [x[i]])
    return None if np.array_equal(out, z) else out


def exponent_swaps(problem, z_best: np.ndarray) -> list[np.ndarray]:
    """Each spot whose exponent is free and its nearest such spot trade exponents, their aims held: the
    wide beam made narrow and the narrow one wide (module docstring); a pair with one exponent is no hop."""
    v = problem.variables
    x = v.from_unit(z_best)
    free = [k for k, spot in v.spots.items() if spot.exponent_index is not None]
    out = []
    for a, b in _nearest_pairs(_positions(problem, free)):
        z = z_best.copy()
        _trade(v, z, z_best, x, v.spots[a].exponent_index, v.spots[b].exponent_index)
        if np.any(z != z_best):
            out.append(z)
    return out


def _covering_exponent(axis: np.ndarray, spot_at: np.ndarray, points: np.ndarray, weights: np.ndarray) -> float:
    """The cos^n exponent whose half-intensity cone (cos^n θ½ = ½) reaches the edge of a target seen from
    ``spot_at`` along ``axis``: θ½ = atan(R / d), d the distance to the target's centre along the axis and
    R = √2 × the area-weighted RMS distance of its ``points`` from the axis (a disc's radius, from its
    RMS). ``axis`` points at the weighted centre, so d > 0; a target of no width gets the narrowest beam
    (inf, clipped by the caller)."""
    rel = points - spot_at
    along = rel @ axis
    across = rel - np.outer(along, axis)
    radius = np.sqrt(2.0 * float(weights @ np.einsum("ij,ij->i", across, across)))
    if radius == 0.0:
        return np.inf
    return float(np.log(0.5) / np.log(np.cos(np.arctan2(radius, float(weights @ along)))))


def target_hops(problem, z_best: np.ndarray) -> list[np.ndarray]:
    """Each free-aimed spot pointed at the area-weighted centre of each face target of a ``>=`` or ``=`` goal,
    with, where its exponent is free, the beam that covers that target (``_covering_exponent``, clipped
    to its range); an aim outside the spot's range is no hop (module docstring)."""
    v = problem.variables
    aimed = _aimed(v)
    targets = [g for g in problem.goals if g.goal.op in (">=", "=") and g.plane is None]
    if not aimed or not targets:
        return []
    at = _positions(problem, aimed)
    centroid = problem.model.elements.centroid
    out = []
    for g in targets:
        points = centroid[g.elements]
        centre = g.area_weight @ points
        for k in aimed:
            distance = float(np.linalg.norm(centre - at[k]))
            if not distance > 0:
                continue
            axis = (centre - at[k]) / distance
            uv = v.aim(k, axis)
            if uv is None:
                continue
            z = z_best.copy()
            _set_aim(z, v, k, uv)
            e = v.spots[k].exponent_index
            if e is not None:
                _set_values(z, v, [e], [np.clip(_covering_exponent(axis, at[k], points, g.area_weight),
                                                v.lower[e], v.upper[e])])
            if np.any(z != z_best):
                out.append(z)
    return out


def substitution_hops(problem, z_best: np.ndarray) -> list[np.ndarray]:
    """Each lamp that is on (a free power above ``SWITCH_OFF`` of a source that is not one of the
    problem's spots) switched off while a spot takes its place: each spot whose exponent is free with its beam
    ``SUBSTITUTION_STEPS`` exponent steps wider or narrower, and each of ``target_hops`` from the design
    with the lamp off (module docstring)."""
    v = problem.variables
    spots = [k for k, spot in v.spots.items() if spot.exponent_index is not None]
    out = []
    for i, _ in _lamps(v):
        if z_best[i] <= SWITCH_OFF:
            continue
        off = z_best.copy()
        off[i] = 0.0
        for s in spots:
            e = v.spots[s].exponent_index
            for steps in SUBSTITUTION_STEPS:
                z = off.copy()
                z[e] = np.clip(z[e] + steps * EXPONENT_STEP, 0.0, 1.0)
                if z[e] != z_best[e]:
                    out.append(z)
        out += target_hops(problem, off)
    return out
