"""Light-mesh refinement (``Settings.refine_error``, off at 0): the light mesh made finer where the
solution changes fast between neighbouring elements (shadow boundaries, spot edges, contact edges).

After a solve, every pair of elements that share a vertex (``meshing.adjacency``) is compared: the jump
of incident irradiance (luminance) between them, relative to their object's area-weighted mean. An
element whose largest jump exceeds the bound is marked, and the region it covers (a ball around its
centroid reaching its farthest corner) is meshed again at half its size (``meshing._refined_pieces``);
the model is rebuilt and solved, up to REFINE_ROUNDS times (elements down to s/8) or until no element
is marked. Regions only grow, so a later round never coarsens an earlier one. The element limit
(``Settings.max_elements``) caps each round: the worst-marked elements are refined first, about 3 new
elements per marked one.
"""

from __future__ import annotations

import numpy as np

from .meshing import region_levels
from .photometry import luminance

REFINE_ROUNDS = 3
NEW_ELEMENTS_PER_SPLIT = 3  # a halved element becomes about four


def element_jumps(model, solution) -> np.ndarray:
    """(N,) largest relative jump of incident irradiance (luminance) from each element to a neighbour."""
    el = model.elements
    value = np.asarray(luminance(model.element_values(solution.irradiance)), dtype=np.float64)
    objects = len(el.object_names)
    area = np.bincount(el.object_id, el.area, minlength=objects)
    mean = np.bincount(el.object_id, el.area * value, minlength=objects) / np.maximum(area, 1e-300)
    pairs = model.neighbours.tocoo()
    jump = np.abs(value[pairs.row] - value[pairs.col]) / np.maximum(mean[el.object_id[pairs.row]], 1e-300)
    worst = np.zeros(el.count)
    np.maximum.at(worst, pairs.row, jump)
    return worst


def refinement_regions(model, solution, bound: float, previous: dict) -> dict | None:
    """The regions ({object index: (centres, radii, levels)}) for the next round: ``previous`` plus one
    finer level around each element whose largest jump exceeds ``bound``; None when none is marked."""
    el = model.elements
    worst = element_jumps(model, solution)
    level = np.zeros(el.count, dtype=np.int64)
    for oid, regions in previous.items():
        on = np.nonzero(el.object_id == oid)[0]
        level[on] = region_levels(el.centroid[on], regions)
    marked = np.nonzero((worst > bound) & (level < REFINE_ROUNDS))[0]
    room = (model.settings.max_elements - el.count) // NEW_ELEMENTS_PER_SPLIT
    if len(marked) > room:
        marked = marked[np.argsort(worst[marked])[::-1][:max(room, 0)]]
    if not len(marked):
        return None
    reach = np.linalg.norm(el.piece_tri - el.centroid[el.piece_element][:, None, :], axis=2).max(axis=1)
    radius = np.zeros(el.count)
    np.maximum.at(radius, el.piece_element, reach)
    out = dict(previous)
    for oid in np.unique(el.object_id[marked]):
        mine = marked[el.object_id[marked] == oid]
        new = (el.centroid[mine], radius[mine] * (1 + 1e-9), level[mine] + 1)
        old = out.get(int(oid))
        out[int(oid)] = new if old is None else tuple(np.concatenate([a, b]) for a, b in zip(old, new, strict=True))
    return out
