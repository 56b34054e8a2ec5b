"""The engine's input: plain arrays describing surfaces and lights in world space (metres).

Nothing here knows Blender. The Blender layer (``blender/extract.py``) fills these from an evaluated
depsgraph; tests and benchmarks build them directly.

Units (design.md §2):
- ``reflectance``: diffuse albedo per triangle and RGB channel (0..1): what the light transport reflects
  (for an image texture, its area mean over the triangle). ``corner_reflectance`` (optional, per corner):
  the albedo where a corner is read (an image texture at the corner's UV), which corner colours multiply.
- ``emission``: emitted *radiance* per triangle and channel, W/(m²·sr) per side, per unit of the object's
  ``emission_strength`` S: the radiance is ``emission·S``. Cycles' emission shader of strength S and
  colour c gives radiance c·S on both sides of a face, so the Blender layer passes ``emission = c`` and
  ``emission_strength = S``; engine-only callers keep S = 1 and pass the radiance itself.
- Lights carry Blender's own parameters (power in W, colour, cone); the conversion to intensity or
  radiance lives in ``lights.py`` next to the code that applies it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import InputError

SURFACE_CLASSES = ("auto", "wall", "horizontal", "excluded")


@dataclass
class MeshObject:
    """One object's evaluated, world-space triangle mesh.

    ``corner_vertex[c]`` is the vertex of corner (Blender loop) ``c``; ``triangles[t]`` holds three corner
    indices, so results can be written back per corner. ``polygon_of_triangle[t]`` is the source polygon.
    """

    name: str
    vertices: np.ndarray  # (V, 3) float64, world space, metres
    corner_vertex: np.ndarray  # (L,) int
    triangles: np.ndarray  # (T, 3) int, corner indices
    reflectance: np.ndarray  # (T, 3) albedo
    emission: np.ndarray | None = None  # (T, 3) radiance W/(m^2 sr) per unit strength, or None
    emission_strength: float = 1.0
    polygon_of_triangle: np.ndarray | None = None  # (T,) int
    surface_class: str = "auto"
    materials: tuple = ()  # material slot names (goal targets: faces by material)
    material_index: np.ndarray | None = None  # (T,) int, index into ``materials`` (-1: none)
    face_attributes: dict = field(default_factory=dict)  # boolean FACE attributes: name -> (T,) bool
    corner_reflectance: np.ndarray | None = None  # (L, 3) albedo at each corner (textures), or None

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.corner_vertex = np.asarray(self.corner_vertex, dtype=np.int64).reshape(-1)
        self.triangles = np.asarray(self.triangles, dtype=np.int64).reshape(-1, 3)
        t = len(self.triangles)
        self.reflectance = np.broadcast_to(
            np.asarray(self.reflectance, dtype=np.float64), (t, 3)
        ).copy()
        if self.emission is None:
            self.emission = np.zeros((t, 3))
        else:
            self.emission = np.broadcast_to(np.asarray(self.emission, dtype=np.float64), (t, 3)).copy()
        if self.polygon_of_triangle is None:
            self.polygon_of_triangle = np.arange(t)
        self.materials = tuple(str(n) for n in self.materials)
        if self.material_index is None:
            self.material_index = np.zeros(t, np.int64) if self.materials else np.full(t, -1, np.int64)
        self.material_index = np.asarray(self.material_index, dtype=np.int64).reshape(-1)
        self.face_attributes = {str(k): np.asarray(v, dtype=bool).reshape(-1) for k, v in self.face_attributes.items()}
        for key, v in self.face_attributes.items():
            if len(v) != t:
                raise InputError(f"object '{self.name}': face attribute '{key}' has {len(v)} values for {t} triangles")
        if self.corner_reflectance is not None:
            self.corner_reflectance = np.asarray(self.corner_reflectance, dtype=np.float64)
            if self.corner_reflectance.shape != (len(self.corner_vertex), 3):
                raise InputError(f"object '{self.name}': corner reflectance of shape {self.corner_reflectance.shape} "
                                 f"for {len(self.corner_vertex)} corners")
        if len(self.material_index) != t:
            raise InputError(f"object '{self.name}': {len(self.material_index)} material indices for {t} triangles")
        if self.surface_class not in SURFACE_CLASSES:
            raise InputError(
                f"object '{self.name}': surface class '{self.surface_class}' is not one of "
                + ", ".join(SURFACE_CLASSES)
            )
        if len(self.corner_vertex) and (
            self.corner_vertex.min() < 0 or self.corner_vertex.max() >= len(self.vertices)
        ):
            raise InputError(f"object '{self.name}': a corner refers to a vertex that does not exist")
        if t and (self.triangles.min() < 0 or self.triangles.max() >= len(self.corner_vertex)):
            raise InputError(f"object '{self.name}': a triangle refers to a corner that does not exist")

    @property
    def is_emissive(self) -> bool:
        """Has an emission colour (even at strength 0, so its strength can be a free variable)."""
        return bool(np.any(self.emission > 0))

    def material_groups(self, triangles: np.ndarray) -> np.ndarray:
        """(len(triangles),) int: equal for triangles of one material, which the light mesh may cluster
        together: equal reflectance and emission, or, where a texture varies the reflectance per triangle
        (``corner_reflectance`` given), the same material slot and emission."""
        textured = self.corner_reflectance is not None
        look = self.material_index[triangles, None] if textured else self.reflectance[triangles]
        values = np.hstack([look, self.emission[triangles]])
        if not len(values) or np.all(values == values[0]):  # one material (most objects): no sort of rows
            return np.zeros(len(values), dtype=np.int64)
        groups = np.unique(values, axis=0, return_inverse=True)[1]
        return np.asarray(groups).reshape(-1)

    def corner_albedo(self, corners: np.ndarray, triangles: np.ndarray) -> np.ndarray:
        """Albedo (M, 3) where corners are read: ``corner_reflectance`` if given, else the reflectance of
        their ``triangles``."""
        if self.corner_reflectance is None:
            return self.reflectance[triangles]
        return self.corner_reflectance[corners]

    def triangle_points(self) -> np.ndarray:
        """(T, 3, 3) world positions of each triangle's corners."""
        return self.vertices[self.corner_vertex[self.triangles]]

    @staticmethod
    def from_polygons(name, vertices, polygons, reflectance, emission=None, surface_class="auto"):
        """Build from a vertex array and a list of convex polygons (vertex index lists), fan-triangulated.

        Corners are numbered polygon by polygon, as Blender numbers loops.
        """
        corner_vertex, tris, poly_of_tri = [], [], []
        for p, poly in enumerate(polygons):
            base = len(corner_vertex)
            corner_vertex.extend(int(v) for v in poly)
            for k in range(1, len(poly) - 1):
                tris.append((base, base + k, base + k + 1))
                poly_of_tri.append(p)
        refl = np.asarray(reflectance, dtype=np.float64)
        if refl.ndim == 2 and len(refl) == len(polygons):
            refl = refl[np.asarray(poly_of_tri)]
        em = None
        if emission is not None:
            em = np.asarray(emission, dtype=np.float64)
            if em.ndim == 2 and len(em) == len(polygons):
                em = em[np.asarray(poly_of_tri)]
        return MeshObject(
            name=name,
            vertices=np.asarray(vertices, dtype=np.float64),
            corner_vertex=np.asarray(corner_vertex, dtype=np.int64),
            triangles=np.asarray(tris, dtype=np.int64).reshape(-1, 3),
            reflectance=refl,
            emission=em,
            polygon_of_triangle=np.asarray(poly_of_tri, dtype=np.int64),
            surface_class=surface_class,
        )


@dataclass
class PointLight:
    """Blender point light: power ``power`` W renders with intensity colour·power/(4π) W/sr.

    ``radius`` (Blender's shadow_soft_size) with ``soft_falloff`` on dims the irradiance at distance d
    by d²/(d² + r²), exactly as Cycles does (measured); the light stays a point for shadows."""

    name: str
    position: np.ndarray
    power: float
    color: np.ndarray = field(default_factory=lambda: np.ones(3))
    radius: float = 0.0
    soft_falloff: bool = True

    def __post_init__(self):
        self.position = np.asarray(self.position, dtype=np.float64).reshape(3)
        self.color = np.asarray(self.color, dtype=np.float64).reshape(3)


@dataclass
class SpotLight:
    """A spot light.

    ``model='cosn'``: the paper's distribution I(φ) = Φ·(n+1)/(2π)·cos^n φ (φ < 90°), ``flux`` Φ in W.
    ``model='blender'``: Blender's native cone, on-axis intensity power/(4π) times the smoothstep edge
    of ``spot_size``/``spot_blend`` (what Cycles renders for an unmodified spot light).
    """

    name: str
    position: np.ndarray
    direction: np.ndarray
    color: np.ndarray = field(default_factory=lambda: np.ones(3))
    model: str = "cosn"
    flux: float = 0.0  # Φ for model 'cosn'
    exponent: float = 1.0  # n for model 'cosn'
    power: float = 0.0  # Blender power for model 'blender'
    spot_size: float = np.pi / 4  # full cone angle, radians
    spot_blend: float = 0.15
    radius: float = 0.0  # as PointLight
    soft_falloff: bool = True
    max_exponent: float = 0.0  # the narrowest beam a study may give it (its free exponent's max; 0: none)

    def __post_init__(self):
        self.position = np.asarray(self.position, dtype=np.float64).reshape(3)
        d = np.asarray(self.direction, dtype=np.float64).reshape(3)
        norm = np.linalg.norm(d)
        if not np.isfinite(norm) or norm == 0:
            raise InputError(f"spot light '{self.name}': direction is zero or not finite")
        self.direction = d / norm
        self.color = np.asarray(self.color, dtype=np.float64).reshape(3)
        if self.model not in ("cosn", "blender"):
            raise InputError(f"spot light '{self.name}': model '{self.model}' is not cosn or blender")


@dataclass
class AreaLight:
    """Blender area light: ``power`` W over area A gives radiance colour·power/(π·A), one-sided
    (emitting along ``normal``). ``corners`` (4, 3) span a rectangle/square; ``shape='DISK'`` or
    ``'ELLIPSE'`` uses the inscribed ellipse of that rectangle."""

    name: str
    corners: np.ndarray
    power: float
    color: np.ndarray = field(default_factory=lambda: np.ones(3))
    shape: str = "RECTANGLE"

    def __post_init__(self):
        self.corners = np.asarray(self.corners, dtype=np.float64).reshape(4, 3)
        self.color = np.asarray(self.color, dtype=np.float64).reshape(3)

    @property
    def center(self) -> np.ndarray:
        return self.corners.mean(axis=0)

    @property
    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Half-extent vectors along the two sides."""
        u = (self.corners[1] - self.corners[0]) / 2
        v = (self.corners[3] - self.corners[0]) / 2
        return u, v

    @property
    def normal(self) -> np.ndarray:
        u, v = self.axes
        n = np.cross(u, v)
        return n / np.linalg.norm(n)

    @property
    def area(self) -> float:
        u, v = self.axes
        rect = 4 * np.linalg.norm(np.cross(u, v))
        return rect * np.pi / 4 if self.shape in ("DISK", "ELLIPSE") else rect


@dataclass
class Scene:
    meshes: list[MeshObject] = field(default_factory=list)
    point_lights: list[PointLight] = field(default_factory=list)
    spot_lights: list[SpotLight] = field(default_factory=list)
    area_lights: list[AreaLight] = field(default_factory=list)

    @property
    def lights(self) -> list:
        return [*self.point_lights, *self.spot_lights, *self.area_lights]

    def mesh(self, name: str) -> MeshObject:
        for m in self.meshes:
            if m.name == name:
                return m
        raise KeyError(name)

    def light(self, name: str):
        for lamp in self.lights:
            if lamp.name == name:
                return lamp
        raise KeyError(name)
