"""Work planes (design.md §3 "Goal targets"): virtual calculation surfaces, a grid of points measuring
horizontal illuminance, as lighting designers state goals (EN 12464-1 task areas).

A ``WorkPlane`` (problem.py) over some objects becomes a ``PlaneGrid``: the bounding rectangle, in world
X/Y, of the objects' upward faces (normal within 30° of +Z), shrunk by ``margin`` on every side, at
``height`` above their highest such face, cut into ``round(side/spacing)`` cells per side (at least 1);
one point at each cell centre with normal +Z. Without ``spacing``, EN 12464-1's grid rule gives it:

    p = 0.2 · 5^log10(d) m         d: the longer side of the plane in metres

The points are point sensors (sensors.py): direct light exact at the point (one shadow ray per point
or spot light, closed form times visibility for area lights and emissive meshes), indirect gathered from
the light-mesh solution. The plane is not part of the scene: it casts no shadow and reflects nothing,
but the scene shadows it (a plane under a table is dark).

``PlaneSensors`` gives the irradiance at the points for any lighting state (linear in the strengths and
in the reflected radiosity R) and the pieces of its exact gradient: the direct part's derivative with
respect to the free variables (``VariableSet.point_gradient``) and Gᵀg, the cotangent on R that joins
the adjoint solve (optimize/evaluation.py). Sensors are built once per model and plane (``plane_sensors``).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .photometry import illuminance_lx
from .problem import FACING_DEFAULT_DEG, WorkPlane, preset_goals
from .sensors import SensorLight, evaluate_sensors

UPWARD_COS = math.cos(math.radians(FACING_DEFAULT_DEG))  # an "upward face" of the objects a plane is over


def en12464_spacing(d: float) -> float:
    """EN 12464-1's grid spacing p = 0.2 · 5^log10(d) m for a calculation area whose longer side is d m."""
    return 0.2 * 5.0 ** math.log10(max(d, 1e-9))


@dataclass(frozen=True)
class PlaneGrid:
    """The points of a work plane: ``ny`` rows (along +Y, the first at the lowest Y) of ``nx`` points."""

    plane: WorkPlane
    x0: float
    x1: float
    y0: float
    y1: float
    z: float
    nx: int
    ny: int
    spacing: float  # the spacing asked (or the EN 12464-1 rule's)

    @property
    def count(self) -> int:
        return self.nx * self.ny

    @property
    def area(self) -> float:
        return (self.x1 - self.x0) * (self.y1 - self.y0)

    @property
    def cell(self) -> tuple[float, float]:
        return (self.x1 - self.x0) / self.nx, (self.y1 - self.y0) / self.ny

    def points(self) -> np.ndarray:
        """(ny · nx, 3) cell centres, row by row."""
        dx, dy = self.cell
        xs = self.x0 + dx * (np.arange(self.nx) + 0.5)
        ys = self.y0 + dy * (np.arange(self.ny) + 0.5)
        gx, gy = np.meshgrid(xs, ys)
        return np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, self.z)])

    def corners(self) -> np.ndarray:
        """(4, 3) the rectangle, counter-clockwise from (x0, y0)."""
        return np.array([[self.x0, self.y0, self.z], [self.x1, self.y0, self.z],
                         [self.x1, self.y1, self.z], [self.x0, self.y1, self.z]])


def plane_grid(scene, plane: WorkPlane, path: str = "constraints[0].work_plane") -> PlaneGrid:
    """The grid of a work plane over the named meshes of an engine Scene."""
    pts = []
    for name in plane.over:
        try:
            m = scene.mesh(name)
        except KeyError:
            raise InputError(f"{path}.over: no mesh object named '{name}'") from None
        tri = m.triangle_points()
        if not len(tri):
            continue
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(cross, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            up = (norm > 1e-12) & (cross[:, 2] >= UPWARD_COS * norm)
        pts.append(tri[up].reshape(-1, 3))
    pts = np.concatenate(pts) if pts else np.zeros((0, 3))
    if not len(pts):
        raise InputError(f"{path}.over: {', '.join(repr(o) for o in plane.over)} "
                         f"{'has' if len(plane.over) == 1 else 'have'} no upward-facing face to lay a work plane over")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    x0, y0, x1, y1 = lo[0] + plane.margin, lo[1] + plane.margin, hi[0] - plane.margin, hi[1] - plane.margin
    if x1 - x0 <= 1e-9 or y1 - y0 <= 1e-9:
        raise InputError(f"{path}.margin: {plane.margin:g} m on every side leaves nothing of the "
                         f"{hi[0] - lo[0]:.3g} m × {hi[1] - lo[1]:.3g} m over {' + '.join(plane.over)}")
    spacing = plane.spacing if plane.spacing is not None else en12464_spacing(max(x1 - x0, y1 - y0))
    nx = max(1, round((x1 - x0) / spacing))
    ny = max(1, round((y1 - y0) / spacing))
    if nx * ny > MAX_POINTS:
        raise InputError(f"{path}.spacing: {spacing:g} m makes {nx} × {ny} points (at most {MAX_POINTS:,})")
    return PlaneGrid(plane, float(x0), float(x1), float(y0), float(y1), float(hi[2] + plane.height), int(nx), int(ny),
                     float(spacing))


MAX_POINTS = 250_000


class PlaneSensors:
    """A work plane's grid and its point sensors in one model."""

    def __init__(self, model, grid: PlaneGrid):
        self.grid = grid
        points = grid.points()
        self.light: SensorLight = evaluate_sensors(model, points, np.tile([0.0, 0.0, 1.0], (len(points), 1)))

    @property
    def count(self) -> int:
        return self.grid.count

    def units(self, state=None) -> list[np.ndarray]:
        """Per source (M, 3) irradiance per unit strength in a lighting state; the scene's own without one."""
        return self.light.units() if state is None else state_units(self.light.sources, self.count, state)

    def irradiance(self, reflected: np.ndarray, strengths=None, units=None) -> np.ndarray:
        """(M, 3) W/m² at the points for the reflected radiosity R (na, 3) of a solution."""
        return self.light.direct(strengths, units) + self.light.indirect(reflected)

    def illuminance(self, irradiance: np.ndarray) -> np.ndarray:
        return illuminance_lx(irradiance)

    def reflected_cotangent(self, g: np.ndarray) -> np.ndarray:
        """Gᵀ g (na, 3): the sensitivity of Σ g ∘ H to the reflected radiosity R."""
        return np.asarray(self.light.gather.T @ g)


_SENSORS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def plane_sensors(model, plane: WorkPlane, path: str = "constraints[0].work_plane") -> PlaneSensors:
    """The sensors of a work plane in a model, built once per (model, plane)."""
    per_model = _SENSORS.setdefault(model, {})
    found = per_model.get(plane)
    if found is None:
        found = per_model[plane] = PlaneSensors(model, plane_grid(model.scene, plane, path))
    return found


def state_units(sources: list, m: int, state) -> list[np.ndarray]:
    """Per source (M, 3) irradiance per unit strength at M points (``sources``: as
    lights.sources_at_points made them, parallel to the model's) in a variables.LightingState: its
    free cos^n spots at the state's direction and exponent."""
    out = []
    for k, src in enumerate(sources):
        if k in state.spot_direction:
            unit = src.cosn_unit(state.spot_direction[k], state.spot_exponent[k])[:m]
            out.append(unit[:, None] * src.color[None, :])
        else:
            out.append(src.unit[:m])
    return out


def plane_irradiance(planes: dict, reflected: np.ndarray, state=None) -> dict:
    """{plane: (M, 3) irradiance} of the given PlaneSensors ({WorkPlane: PlaneSensors}) for the reflected
    radiosity of a solution and its lighting state (variables.LightingState; None: the scene's own)."""
    strengths = None if state is None else state.strengths
    return {key: s.irradiance(reflected, strengths, s.units(state)) for key, s in planes.items()}


def plane_row(sensors: PlaneSensors, irradiance: np.ndarray, preset=None) -> dict:
    """Report ``work_planes[]`` row (design.md §3): height, nx, ny, spacing, values_lx (ny rows of nx),
    avg, min, max, uniformity, and where it lies; ``preset``: a problem.TaskPreset the goals came from."""
    g = sensors.grid
    lux = sensors.illuminance(irradiance)
    avg = float(lux.mean())
    row = {
        "target": g.plane.describe(), "over": list(g.plane.over), "height": g.plane.height, "margin": g.plane.margin,
        "nx": g.nx, "ny": g.ny, "spacing": g.spacing, "cell_m": [float(c) for c in g.cell],
        "z": g.z, "x_range": [g.x0, g.x1], "y_range": [g.y0, g.y1], "points": g.count,
        "values_lx": lux.reshape(g.ny, g.nx).tolist(),
        "avg": avg, "min": float(lux.min()), "max": float(lux.max()),
        "uniformity": float(lux.min() / avg) if avg > 0 else None,
    }
    if preset is not None:
        row["preset"] = {"name": preset.name, "task": preset.label, "reference": f"EN 12464-1 {preset.reference}",
                         "illuminance_lx": preset.illuminance_lx, "uniformity": preset.uniformity,
                         "met": all(goal.satisfied(v) for goal, v in zip(
                             preset_goals(preset.name, work_plane=g.plane), (avg, row["uniformity"] or 0.0),
                             strict=True))}
    return row
