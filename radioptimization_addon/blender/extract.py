"""Blender scene -> engine :class:`~..engine.scene.Scene` (design.md §1-2).

:func:`extract_scene` reads the *evaluated* depsgraph, so modifiers, geometry nodes and instances
(collection instances, particles, instancing by vertices/faces) are what the engine sees. Geometry goes
to world space with ``matrix_world`` and is multiplied by ``scene.unit_settings.scale_length`` so the
engine works in metres. Arrays are read with ``foreach_get``; there are no per-vertex Python loops.

What is read, and the conventions it relies on (measured with Cycles, pinned by
``blender_tests/addon/test_cycles_conventions.py``):

Meshes (and curves, surfaces, text, metaballs through ``to_mesh()``)
    ``corner_vertex`` are the evaluated mesh's loop vertex indices, ``triangles`` its loop triangles
    (corner indices) and ``polygon_of_triangle`` their polygons, so per-corner results map to the
    *evaluated* mesh's loops (the same as the original mesh's loops only when the modifiers keep the
    topology). The depsgraph is the one of the context (viewport evaluation: a modifier's viewport
    levels apply, not its render levels).

Materials -> per triangle diffuse albedo (``reflectance``) and emitted radiance (``emission``)
    - Principled BSDF: base colour × ``principled_diffuse_factor(Specular IOR Level)`` ×
      (1 − Metallic) × (1 − Transmission Weight); emission ``Emission Color × Emission Strength``.
    - Diffuse BSDF: its colour. Emission shader: colour × strength, albedo 0.
    - Add Shader / Mix Shader (constant factor) of the above combine linearly.
    - A colour input linked to an Image Texture (flat projection, read through the mesh's UV map: the
      Vector input unlinked, or linked to a UV Map node or a Texture Coordinate's UV) is sampled as
      Cycles samples it (``engine/textures.py``: the stored values blended, then 8-bit sRGB decoded):
      each triangle gets the texture's area mean over it, each corner the value at its UV
      (``MeshObject.corner_reflectance``). Without a UV map, or through other coordinates, the image's
      area mean. Float images are already scene linear. Linked to an RGB node, that node's colour.
    - No material (or an empty slot): Cycles' default surface, a Principled BSDF of base colour 0.8, so
      albedo 0.8 × 0.9626. A material without a node tree (or, before Blender 5, with ``use_nodes``
      off): its viewport ``diffuse_color``. Any other setup falls back to ``diffuse_color`` with a
      warning naming the object and the material; approximations (coat, sheen, subsurface, rough
      diffuse, unusual IOR, transparency) are warned about too.

Lights (power = ``energy`` × 2^``exposure``; colour = ``color`` × the blackbody colour when
``use_temperature`` is on)
    - POINT -> :class:`PointLight`. SPOT -> :class:`SpotLight` ``model='blender'`` (power, spot_size,
      spot_blend, direction = the object's −Z axis), or ``model='cosn'`` when the light object or its
      data carry the custom property ``radiopt_cosn = {"flux": Φ, "exponent": n}`` (written when an
      optimized spot is applied).
    - AREA -> :class:`AreaLight` with the four world corners of its rectangle (SQUARE and DISK use
      ``size`` for both sides, RECTANGLE and ELLIPSE ``size``/``size_y``; object scale applies), emitting
      along the object's −Z. With ``normalize`` off Cycles gives radiance ``P/π`` whatever the size, so
      the power passed on is ``P × area``.
    - SUN lights are skipped with a warning (no position; not part of the radiosity model).
    - The light radius (``shadow_soft_size``) and ``use_soft_falloff`` are passed on: Cycles dims a
      soft-falloff light by exactly d²/(d² + r²) (measured), which the engine applies; shadows stay those
      of a point.

Visibility
    What renders is extracted, whatever the viewport shows: objects with ``hide_render`` (or only in
    collections disabled for rendering) are skipped, and so is an instancer whose "show instancer for
    render" is off; instances follow their instancer's visibility. Objects hidden in the viewport are
    still extracted (the viewport depsgraph lacks them: their instances are then missing, and an object
    disabled in viewports has no modifiers applied; both are warned about).

Names
    A real object keeps its name. Instanced copies are named after the instanced object: the first free
    one keeps the plain name, later ones get ``"Name [2]"``, ``"Name [3]"``, ... in depsgraph order.

Unit scale
    Lengths are converted to metres; powers stay in watts. With ``scale_length ≠ 1`` the engine therefore
    reads a light of P W at d Blender units as being ``d·scale_length`` metres away, which is physically
    right but not what Cycles (which ignores the unit scale) renders.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Mapping

import bpy
import numpy as np

from ..engine import light_units
from ..engine.errors import InputError
from ..engine.scene import SURFACE_CLASSES, AreaLight, MeshObject, PointLight, Scene, SpotLight
from ..engine.textures import Albedo, ImageTexture
from .spot_writeback import light_nodes_in_use

# Cycles' surface for objects without a material: a Principled BSDF, base colour 0.8, Specular IOR Level
# 0.5 (measured: a DIFFUSE bake gives 0.770 = 0.8 × 0.9626).
DEFAULT_ALBEDO = 0.8 * float(light_units.principled_diffuse_factor(0.5))
MESH_LIKE = {"MESH", "CURVE", "SURFACE", "FONT", "META"}
COSN_PROPERTY = "radiopt_cosn"
# The largest coordinate (metres from the origin) a scene may have: beyond it float32 ray casting has
# no precision left for rooms (its spacing at 1e5 m is 8 mm) and welding on a 1e-6 m grid would
# overflow int64 (a 1e30-scaled object crashed meshing). 100 km holds any building or site.
MAX_COORDINATE_M = 1e5
# Colour spaces whose stored values are already scene linear (Rec.709 primaries) or raw data.
_RAW_COLORSPACES = {"Non-Color", "Linear Rec.709", "scene_linear", "Raw", "Linear"}


class _Unsupported(Exception):
    """A node setup the extraction does not understand (falls back to ``diffuse_color``)."""


# -------------------------------------------------------------------------------------------- public


def extract_scene(context_or_depsgraph, objects: Iterable[str] | None = None, settings=None):
    """Build the engine scene from Blender's evaluated depsgraph.

    ``context_or_depsgraph``: a ``bpy.types.Context`` (its evaluated depsgraph is used) or a
    ``bpy.types.Depsgraph``. ``objects``: optional object names to restrict to (an instance counts when
    its instanced object or its instancer is named). ``settings``: optional mapping or object with
    ``surface_classes`` ({object name: 'auto' | 'wall' | 'horizontal' | 'excluded'}, overriding the
    add-on's ``Object.radiopt.surface_class``) and ``use_unit_scale`` (default True). Objects whose
    ``Object.radiopt.include`` is off are skipped like objects hidden from rendering.

    Returns ``(scene, warnings)``; warnings are one-line strings naming the object (and material).
    """
    depsgraph = _depsgraph(context_or_depsgraph)
    bscene = depsgraph.scene
    scale = float(bscene.unit_settings.scale_length) if _setting(settings, "use_unit_scale", True) else 1.0
    if not np.isfinite(scale) or scale <= 0:
        raise InputError(f"scene '{bscene.name}': unit scale {scale} is not a positive number")
    surface_classes = dict(_setting(settings, "surface_classes", None) or {})
    wanted = None if objects is None else set(objects)

    ex = _Extractor(scale)
    visible_collections = _render_visible_collections(bscene)
    stand_ins = _bake_stand_ins()

    seen: set[int] = set()
    for inst in depsgraph.object_instances:
        ob = inst.object
        if ob.type not in MESH_LIKE and ob.type != "LIGHT":
            continue
        original = ob.original
        if not inst.is_instance:
            seen.add(original.as_pointer())
        parent = inst.parent.original if inst.is_instance and inst.parent is not None else None
        if inst.is_instance:
            if parent is not None and not _renders(parent, visible_collections, stand_ins):
                continue
            if original.hide_render or not _included(original):
                continue
            if parent is not None and parent.type != "MESH" and parent == original:
                # The realized mesh of a curve/text/surface/metaball object itself: read once below,
                # through to_mesh() of the object.
                continue
        else:
            if not _renders(original, visible_collections, stand_ins):
                continue
            if ob.is_instancer and not original.show_instancer_for_render:
                continue
        if wanted is not None and original.name not in wanted and (
            parent is None or parent.name not in wanted
        ):
            continue
        matrix = np.array(inst.matrix_world, dtype=np.float64)
        if ob.type == "LIGHT":
            ex.add_light(ob, original.name, matrix, inst.is_instance)
        else:
            ex.add_mesh(ob, original.name, matrix, inst.is_instance)

    # Objects hidden in the viewport (eye or monitor icon, or in a hidden collection) are missing from a
    # viewport depsgraph's instances, but Cycles renders them.
    for original in depsgraph.view_layer.objects:
        if original.type not in MESH_LIKE and original.type != "LIGHT":
            continue
        if original.as_pointer() in seen or not _renders(original, visible_collections, stand_ins):
            continue
        if wanted is not None and original.name not in wanted:
            continue
        ex.add_hidden(original, depsgraph)

    scene = ex.finish()
    for mesh in scene.meshes:
        base = ex.base_names.get(mesh.name, mesh.name)
        cls = surface_classes.get(mesh.name) or surface_classes.get(base) or ex.object_classes.get(base)
        if cls is not None:
            if cls not in SURFACE_CLASSES:
                raise InputError(
                    f"object '{mesh.name}': surface class '{cls}' is not one of " + ", ".join(SURFACE_CLASSES)
                )
            mesh.surface_class = cls
    return scene, ex.warnings()


# ------------------------------------------------------------------------------------------- helpers


def _depsgraph(x):
    if isinstance(x, bpy.types.Depsgraph):
        return x
    if hasattr(x, "evaluated_depsgraph_get"):
        return x.evaluated_depsgraph_get()
    raise TypeError(f"expected a bpy Context or Depsgraph, got {type(x).__name__}")


def _setting(settings, key, default):
    if settings is None:
        return default
    if isinstance(settings, Mapping):
        return settings.get(key, default)
    return getattr(settings, key, default)


BAKE_TAG = "radiopt_bake_of"  # bake_copy.py's custom property: the copy of that object


def _bake_stand_ins() -> set[str]:
    """Objects whose bake copy renders in their place (``radiopt.use_bake_copies``): they are still what
    the model reads, hidden from rendering or not."""
    return {o[BAKE_TAG] for o in bpy.data.objects if BAKE_TAG in o and not o.hide_render}


def _render_visible_collections(bscene) -> set:
    """Pointers of the collections whose objects render (not disabled for rendering, nor inside one)."""
    seen = set()
    stack = [bscene.collection]
    while stack:
        col = stack.pop()
        if col.as_pointer() in seen:
            continue
        seen.add(col.as_pointer())
        stack.extend(child for child in col.children if not child.hide_render)
    return seen


def _renders(obj, visible_collections, stand_ins=frozenset()) -> bool:
    """Renders (or its bake copy renders in its place: in ``stand_ins``) and is included."""
    if not _included(obj):
        return False
    if obj.hide_render and obj.name not in stand_ins:
        return False
    return any(c.as_pointer() in visible_collections for c in obj.users_collection)


def _included(obj) -> bool:
    """The add-on's per-object switch ``Object.radiopt.include`` (True when the add-on is not registered)."""
    props = getattr(obj, "radiopt", None)
    return bool(getattr(props, "include", True))


def _object_surface_class(obj) -> str | None:
    props = getattr(obj, "radiopt", None)
    value = getattr(props, "surface_class", None)
    return value.lower() if isinstance(value, str) else None


def _flag(idblock, attr: str, default: bool) -> bool:
    """A boolean property that may be deprecated (``use_nodes`` in Blender 5) or missing."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return bool(getattr(idblock, attr, default))


def _world(points: np.ndarray, matrix: np.ndarray, scale: float) -> np.ndarray:
    return (points @ matrix[:3, :3].T + matrix[:3, 3]) * scale


def _check_placement(kind: str, name: str, matrix: np.ndarray, points: np.ndarray, scale: float) -> None:
    """Geometry the engine cannot mesh is bad input naming the object: non-finite transform or
    coordinates, or coordinates beyond ``MAX_COORDINATE_M``."""
    with np.errstate(all="ignore"):
        if not np.all(np.isfinite(matrix)):
            raise InputError(f"{kind} '{name}': its transform is not finite (NaN or infinite location, "
                             "rotation or scale)")
        if not np.all(np.isfinite(points)):
            raise InputError(f"{kind} '{name}': has vertices with NaN or infinite coordinates")
        far = float(np.max(np.abs(points))) if points.size else 0.0
    if far > MAX_COORDINATE_M:
        raise InputError(f"{kind} '{name}': reaches {far:.3g} m from the origin, beyond the {MAX_COORDINATE_M:g} m "
                         f"the engine can mesh (check its scale {_scale_text(matrix)} and the unit scale {scale:g})")


def _check_area(name: str, local: np.ndarray, world: np.ndarray, tris: np.ndarray, matrix: np.ndarray,
                scale: float) -> None:
    """A mesh whose faces have area but lose all of it to the object's transform (zero scale) cannot
    be meshed: bad input naming the object."""
    if np.linalg.svd(matrix[:3, :3] * scale, compute_uv=False)[-1] >= 1e-3:
        return  # no axis shrunk below 1/1000: areas shrink by at most 10⁻⁶, nothing to look at

    def doubled_areas(points):
        t = points[tris]
        return np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)

    if np.any(doubled_areas(local) > 0) and not np.any(doubled_areas(world) > 1e-12):
        raise InputError(f"object '{name}': its faces have no area after its transform (scale "
                         f"{_scale_text(matrix)}); fix the scale or exclude the object")


def _scale_text(matrix: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.3g}" for v in np.linalg.norm(matrix[:3, :3], axis=0)) + ")"


# -------------------------------------------------------------------------------------------- extract


class _Extractor:
    def __init__(self, scale: float):
        self.scale = scale
        self.meshes: list[tuple[MeshObject, str, bool]] = []
        self.lights: list[tuple[object, str, bool]] = []
        self.geometry_cache: dict[int, tuple] = {}
        self.material_cache: dict[int, tuple] = {}
        self.image_cache: dict[tuple, ImageTexture] = {}
        self.uv_cache: dict[tuple, np.ndarray | None] = {}
        self.notes: list[str] = []
        self.material_notes: dict[tuple[str, str], list[str]] = {}
        self.base_names: dict[str, str] = {}
        self.object_classes: dict[str, str] = {}  # Object.radiopt.surface_class, lower case

    # ---- warnings
    def warn(self, message: str):
        if message not in self.notes:
            self.notes.append(message)

    def warn_material(self, obj_name: str, mat_name: str, issue: str):
        users = self.material_notes.setdefault((mat_name, issue), [])
        if obj_name not in users:
            users.append(obj_name)

    def warnings(self) -> list[str]:
        out = list(self.notes)
        for (mat_name, issue), users in self.material_notes.items():
            who = f"object '{users[0]}'" + (f" (and {len(users) - 1} more)" if len(users) > 1 else "")
            out.append(f"{who}, material '{mat_name}': {issue}")
        return out

    # ---- meshes
    def add_mesh(self, ob, name: str, matrix: np.ndarray, is_instance: bool):
        if ob.type == "MESH":
            mesh = ob.data
            key = mesh.as_pointer()
            geom = self.geometry_cache.get(key)
            if geom is None:
                geom = self.geometry_cache[key] = _read_geometry(mesh)
            slot_materials = [s.material for s in ob.material_slots] or list(mesh.materials)
            looks = [self.material(mat, name) for mat in slot_materials]
            uv_maps = self._uv_maps(mesh, looks, key)
        else:
            mesh = ob.to_mesh()
            try:
                geom = _read_geometry(mesh) if mesh is not None else None
                slot_materials = [s.material for s in ob.material_slots] or (
                    list(mesh.materials) if mesh is not None else []
                )
                looks = [self.material(mat, name) for mat in slot_materials]
                uv_maps = self._uv_maps(mesh, looks, None) if mesh is not None else {}
            finally:
                ob.to_mesh_clear()
        if geom is None or len(geom[2]) == 0:
            return
        co, corner_vertex, tris, poly, mat_index, face_attributes = geom
        cls = _object_surface_class(ob.original)
        if cls is not None:
            self.object_classes[name] = cls

        n = len(slot_materials)
        refl_table = np.empty((max(n, 1), 3))
        emit_table = np.zeros((max(n, 1), 3))
        if n == 0:
            refl_table[:] = DEFAULT_ALBEDO
        for i, (refl, emit) in enumerate(looks):
            refl_table[i], emit_table[i] = refl.mean() if isinstance(refl, Albedo) else refl, emit
        idx = np.clip(mat_index, 0, max(n - 1, 0))
        emission = emit_table[idx]
        reflectance, corner_reflectance = _textured_albedo(looks, refl_table, idx, tris, len(corner_vertex), uv_maps)
        # The engine's emission is radiance per unit of the object's emission strength S (the
        # Strength input the add-on's power variable drives): S = the largest emission strength among
        # its materials, so materials keep their ratios when S changes.
        strengths = [float(sock.default_value) for mat in slot_materials
                     if (sock := emission_strength_input(mat)) is not None and sock.default_value > 0]
        strength = max(strengths) if strengths and np.any(emission) else 1.0
        with np.errstate(all="ignore"):
            world = _world(co, matrix, self.scale)
        _check_placement("object", name, matrix, world, self.scale)
        _check_area(name, co, world, corner_vertex[tris], matrix, self.scale)
        self.meshes.append((
            MeshObject(
                name=name,
                vertices=world,
                corner_vertex=corner_vertex,
                triangles=tris,
                reflectance=reflectance,
                emission=emission / strength if np.any(emission) else None,
                emission_strength=strength,
                polygon_of_triangle=poly,
                materials=tuple(mat.name if mat is not None else "" for mat in slot_materials),
                material_index=idx if n else np.full(len(tris), -1),
                face_attributes=face_attributes,
                corner_reflectance=corner_reflectance,
            ),
            name,
            is_instance,
        ))

    def _uv_maps(self, mesh, looks, key) -> dict[str, np.ndarray | None]:
        """{UV map name: (L, 2) corner UVs or None if the mesh lacks it} for the maps the textured
        materials in ``looks`` read ("" = the render UV map); cached per mesh when ``key`` is given."""
        names = {t.uv_map for refl, _ in looks if isinstance(refl, Albedo) for _, t in refl.terms}
        out = {}
        for uv_name in names:
            if key is not None and (key, uv_name) in self.uv_cache:
                out[uv_name] = self.uv_cache[key, uv_name]
                continue
            layers = mesh.uv_layers
            layer = layers.get(uv_name) if uv_name else next((lay for lay in layers if lay.active_render), None)
            uv = None
            if layer is not None and len(mesh.loops):
                uv = np.empty(len(mesh.loops) * 2, dtype=np.float32)
                layer.uv.foreach_get("vector", uv)
                uv = uv.reshape(-1, 2).astype(np.float64)
            out[uv_name] = uv
            if key is not None:
                self.uv_cache[key, uv_name] = uv
        return out

    def add_hidden(self, original, depsgraph):
        """An object that renders but is hidden in the viewport: evaluated if the depsgraph has it
        (eye icon), otherwise its data without modifiers (disabled in viewports), with a warning."""
        ob = original.evaluated_get(depsgraph)
        name = original.name
        if not ob.is_evaluated:
            if original.type != "MESH" and original.type != "LIGHT":
                self.warn(f"object '{name}' is disabled in viewports and cannot be evaluated; it is "
                          "skipped (enable it in viewports)")
                return
            if original.type == "MESH" and any(m.show_render for m in original.modifiers):
                self.warn(f"object '{name}' is disabled in viewports: its modifiers are not applied "
                          "(enable it in viewports)")
        if original.is_instancer:
            self.warn(f"object '{name}' is hidden in the viewport: the instances it generates are not "
                      "extracted (unhide it)")
        matrix = np.array(ob.matrix_world, dtype=np.float64)
        if original.type == "LIGHT":
            self.add_light(ob, name, matrix, False)
        else:
            self.add_mesh(ob, name, matrix, False)

    # ---- materials
    def material(self, mat, obj_name: str):
        """(albedo RGB, emitted radiance RGB) of a material; warnings are attributed to ``obj_name``."""
        if mat is None:
            return np.full(3, DEFAULT_ALBEDO), np.zeros(3)
        key = mat.as_pointer()
        cached = self.material_cache.get(key)
        if cached is None:
            cached = self.material_cache[key] = self._evaluate_material(mat)
        refl, emit, issues = cached
        for issue in issues:
            self.warn_material(obj_name, mat.name, issue)
        return refl, emit

    def _evaluate_material(self, mat):
        issues: list[str] = []
        fallback = np.array(mat.diffuse_color[:3], dtype=np.float64)
        tree = mat.node_tree
        if tree is None or (bpy.app.version < (5, 0, 0) and not _flag(mat, "use_nodes", True)):
            # Blender 5 always renders the node tree (use_nodes is deprecated and ignored).
            return fallback, np.zeros(3), issues
        out = _output_node(tree)
        if out is None:
            issues.append("no Material Output node for Cycles; using the viewport diffuse colour")
            return fallback, np.zeros(3), issues
        try:
            refl, emit = self._shader(out.inputs["Surface"], issues, depth=0)
        except _Unsupported as exc:
            issues.append(f"{exc}; using the viewport diffuse colour {tuple(round(c, 3) for c in fallback)}")
            return fallback, np.zeros(3), issues
        if refl is None:
            issues.append("nothing is connected to the Surface output; treated as black")
            refl, emit = np.zeros(3), np.zeros(3)
        return refl, emit, issues

    def _shader(self, socket, issues, depth):
        """(albedo, radiance) of what feeds a shader socket; (None, None) if nothing does."""
        node = _source_node(socket)
        if node is None:
            return None, None
        if depth > 32:
            raise _Unsupported("shader nodes nested too deeply")
        kind = node.bl_idname
        if kind == "ShaderNodeBsdfPrincipled":
            return self._principled(node, issues)
        if kind == "ShaderNodeBsdfDiffuse":
            if self._value(node.inputs["Roughness"], issues) > 0:
                issues.append("Diffuse BSDF roughness > 0 is treated as Lambertian")
            return self._color(node.inputs["Color"], issues), np.zeros(3)
        if kind == "ShaderNodeEmission":
            strength = self._value(node.inputs["Strength"], issues)
            color = _plain(self._color(node.inputs["Color"], issues))
            return np.zeros(3), light_units.emission_radiance(strength, color)
        if kind in ("ShaderNodeAddShader", "ShaderNodeMixShader"):
            if kind == "ShaderNodeMixShader":
                fac_socket, a_socket, b_socket = node.inputs[0], node.inputs[1], node.inputs[2]
                if _source_node(fac_socket) is not None:
                    raise _Unsupported("a Mix Shader with a linked factor is not supported")
                fac = float(np.clip(fac_socket.default_value, 0.0, 1.0))
                weights = (1.0 - fac, fac)
            else:
                a_socket, b_socket = node.inputs[0], node.inputs[1]
                weights = (1.0, 1.0)
            refl, emit = np.zeros(3), np.zeros(3)
            for w, s in zip(weights, (a_socket, b_socket), strict=True):
                r, e = self._shader(s, issues, depth + 1)
                if r is not None:
                    refl, emit = refl + w * r, emit + w * e
            return refl, emit
        raise _Unsupported(f"shader node '{node.name}' ({kind}) is not supported")

    def _principled(self, node, issues):
        inp = node.inputs
        base = self._color(inp["Base Color"], issues)
        level = self._value(inp["Specular IOR Level"], issues)
        metallic = float(np.clip(self._value(inp["Metallic"], issues), 0.0, 1.0))
        transmission = float(np.clip(self._value(inp["Transmission Weight"], issues), 0.0, 1.0))
        share = float(light_units.principled_diffuse_factor(level)) * (1 - metallic) * (1 - transmission)
        refl = base * share
        ior = self._value(inp["IOR"], issues)
        if not 1.4 <= ior <= 1.6:
            issues.append(f"Principled IOR {ior:.3g}: the diffuse share is calibrated for IOR 1.5")
        for label in ("Coat Weight", "Sheen Weight", "Subsurface Weight", "Diffuse Roughness"):
            if label in inp and self._value(inp[label], issues) > 0:
                issues.append(f"Principled '{label}' > 0 is ignored (treated as plain diffuse)")
        if self._value(inp["Alpha"], issues) < 1:
            issues.append("Principled Alpha < 1 (transparency) is ignored")
        strength = self._value(inp["Emission Strength"], issues)
        emit = np.zeros(3)
        if strength != 0:
            emit = light_units.emission_radiance(strength, _plain(self._color(inp["Emission Color"], issues)))
        return refl, np.asarray(emit, dtype=np.float64)

    def _value(self, socket, issues) -> float:
        node = _source_node(socket)
        if node is None:
            return float(socket.default_value)
        if node.bl_idname == "ShaderNodeValue":
            return float(node.outputs[0].default_value)
        issues.append(f"input '{socket.name}' is linked to '{node.name}'; using its unlinked value")
        return float(socket.default_value)

    def _color(self, socket, issues):
        """The colour feeding a socket: an RGB array, or an ``Albedo`` when an image texture read through UVs
        feeds it (``_plain`` makes that its mean where a plain colour is needed)."""
        node = _source_node(socket)
        if node is None:
            return np.array(socket.default_value[:3], dtype=np.float64)
        if node.bl_idname == "ShaderNodeRGB":
            return np.array(node.outputs[0].default_value[:3], dtype=np.float64)
        if node.bl_idname == "ShaderNodeTexImage":
            link_from = socket.links[0].from_socket if socket.links else None
            if link_from is not None and link_from.name != "Color":
                raise _Unsupported(f"input '{socket.name}' is linked to the image's {link_from.name} output")
            if node.image is None:
                raise _Unsupported(f"image texture node '{node.name}' has no image")
            texture = self._image_texture(node, issues)
            uv_map = _texture_uv_map(node)
            if uv_map is None:
                return texture.mean()
            texture.uv_map = uv_map
            return Albedo.of(texture)
        raise _Unsupported(f"input '{socket.name}' is linked to '{node.name}' ({node.bl_idname})")

    def _image_texture(self, node, issues) -> ImageTexture:
        """The node's image as stored (a fresh ImageTexture sharing the cached pixels and mean)."""
        image = node.image
        extension = str(getattr(node, "extension", "REPEAT"))
        key = (image.as_pointer(), extension)
        cached = self.image_cache.get(key)
        if cached is None:
            n = len(image.pixels)
            channels = int(image.channels) or 4
            if n == 0 or n % channels:
                raise _Unsupported(f"image '{image.name}' has no pixels")
            px = np.empty(n, dtype=np.float32)
            image.pixels.foreach_get(px)
            px = px.reshape(-1, channels)
            rgb = px[:, :3] if channels >= 3 else np.repeat(px[:, :1], 3, axis=1)
            space = image.colorspace_settings.name
            srgb = not (image.is_float or getattr(image.colorspace_settings, "is_data", False)
                        or space in _RAW_COLORSPACES)
            if srgb and space != "sRGB":
                issues.append(f"image '{image.name}' colour space '{space}' is decoded as sRGB")
            if image.source == "TILED":
                issues.append(f"image '{image.name}' is tiled (UDIM); only its first tile is read")
            width, height = (int(v) for v in image.size)
            if width * height != len(rgb):
                width, height = len(rgb), 1
            cached = self.image_cache[key] = ImageTexture(rgb.reshape(height, width, 3), srgb=srgb,
                                                          extension=extension)
        texture = ImageTexture(cached.pixels, cached.srgb, cached.extension)
        texture._mean = cached.mean()
        return texture

    # ---- lights
    def add_light(self, ob, name: str, matrix: np.ndarray, is_instance: bool):
        data = ob.data
        kind = data.type
        power = float(data.energy) * 2.0 ** float(getattr(data, "exposure", 0.0))
        color = np.array(data.color[:3], dtype=np.float64)
        if getattr(data, "use_temperature", False):
            color = color * np.array(data.temperature_color[:3], dtype=np.float64)
        has_cosn = COSN_PROPERTY in ob.original or COSN_PROPERTY in data.original
        if light_nodes_in_use(data) and not has_cosn:
            self.warn(f"light '{name}': its node setup is ignored (power and colour are used)")
        position = matrix[:3, 3] * self.scale
        _check_placement("light", name, matrix, position[None], self.scale)
        soft = dict(radius=float(getattr(data, "shadow_soft_size", 0.0)) * self.scale,
                    soft_falloff=bool(getattr(data, "use_soft_falloff", True)))
        if kind == "POINT":
            lamp = PointLight(name=name, position=position, power=power, color=color, **soft)
        elif kind == "SPOT":
            direction = -matrix[:3, 2]
            sx, sy = np.linalg.norm(matrix[:3, 0]), np.linalg.norm(matrix[:3, 1])
            if abs(sx - sy) > 1e-6 * max(sx, sy):
                self.warn(f"spot light '{name}': non-uniform object scale (elliptic cone) is not modelled")
            if getattr(data, "use_square", False):
                self.warn(f"spot light '{name}': a square spot is modelled as a round cone")
            # Custom properties from the originals: editing one does not re-evaluate the depsgraph.
            cosn = _cosn_property(ob.original, data.original, name)
            common = dict(name=name, position=position, direction=direction, color=color, power=power,
                          spot_size=float(data.spot_size), spot_blend=float(data.spot_blend), **soft)
            if cosn is None:
                lamp = SpotLight(model="blender", **common)
            else:
                lamp = SpotLight(model="cosn", flux=cosn[0], exponent=cosn[1], **common)
        elif kind == "AREA":
            lamp = self._area_light(data, name, matrix, power, color)
        elif kind == "SUN":
            self.warn(f"light '{name}': sun lights are not supported and are skipped")
            return
        else:
            self.warn(f"light '{name}': light type {kind} is not supported and is skipped")
            return
        self.lights.append((lamp, name, is_instance))

    def _area_light(self, data, name, matrix, power, color):
        shape = data.shape
        sx = float(data.size)
        sy = sx if shape in ("SQUARE", "DISK") else float(data.size_y)
        hx, hy = sx / 2, sy / 2
        # Corner order gives normal = cross(c1 - c0, c3 - c0) along local -Z (the emitting side).
        local = np.array([[-hx, -hy, 0.0], [-hx, hy, 0.0], [hx, hy, 0.0], [hx, -hy, 0.0]])
        corners = _world(local, matrix, self.scale)
        emit_dir = -matrix[:3, 2]
        if np.cross(corners[1] - corners[0], corners[3] - corners[0]) @ emit_dir < 0:  # mirrored object
            corners = corners[[0, 3, 2, 1]]
        engine_shape = shape if shape in ("DISK", "ELLIPSE") else "RECTANGLE"
        lamp = AreaLight(name=name, corners=corners, power=power, color=color, shape=engine_shape)
        if not getattr(data, "normalize", True):
            lamp.power = power * lamp.area  # Cycles: radiance P/π independent of size
        spread = float(getattr(data, "spread", np.pi))
        if spread < np.pi - 1e-6:
            self.warn(f"area light '{name}': spread {np.degrees(spread):.0f}° is modelled as 180°")
        return lamp

    # ---- names
    def finish(self) -> Scene:
        taken = {name for _, name, inst in self.meshes + self.lights if not inst}
        counters: dict[str, int] = {}

        def unique(base: str) -> str:
            if base not in taken:
                taken.add(base)
                return base
            k = counters.get(base, 1)
            while True:
                k += 1
                candidate = f"{base} [{k}]"
                if candidate not in taken:
                    counters[base] = k
                    taken.add(candidate)
                    return candidate

        scene = Scene()
        for item, base, inst in self.meshes:
            if inst:
                item.name = unique(base)
                self.base_names[item.name] = base
            scene.meshes.append(item)
        for item, base, inst in self.lights:
            if inst:
                item.name = unique(base)
                self.base_names[item.name] = base
            if isinstance(item, PointLight):
                scene.point_lights.append(item)
            elif isinstance(item, SpotLight):
                scene.spot_lights.append(item)
            else:
                scene.area_lights.append(item)
        return scene


def _read_geometry(mesh):
    """Local-space arrays of a mesh: (vertices (V,3), corner_vertex (L,), triangles (T,3),
    polygon_of_triangle (T,), material_index (T,), {name: (T,) bool} of its boolean FACE attributes
    (goal targets; internal ones, named with a leading dot, left out))."""
    nv, nl = len(mesh.vertices), len(mesh.loops)
    co = np.empty(nv * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    corner_vertex = np.empty(nl, dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", corner_vertex)
    tris = mesh.loop_triangles
    nt = len(tris)
    loops = np.empty(nt * 3, dtype=np.int32)
    tris.foreach_get("loops", loops)
    poly = np.empty(nt, dtype=np.int32)
    tris.foreach_get("polygon_index", poly)
    mat_index = np.empty(nt, dtype=np.int32)
    tris.foreach_get("material_index", mat_index)
    poly = poly.astype(np.int64)
    face_attributes = {}
    for attr in mesh.attributes:
        if attr.domain == "FACE" and attr.data_type == "BOOLEAN" and not attr.name.startswith("."):
            values = np.zeros(len(mesh.polygons), dtype=bool)
            attr.data.foreach_get("value", values)
            face_attributes[attr.name] = values[poly]
    return (co.reshape(-1, 3).astype(np.float64), corner_vertex.astype(np.int64),
            loops.reshape(-1, 3).astype(np.int64), poly, mat_index, face_attributes)


def _plain(color) -> np.ndarray:
    """An RGB array for a colour that may be a textured ``Albedo`` (its mean)."""
    return color.mean() if isinstance(color, Albedo) else color


def _texture_uv_map(node) -> str | None:
    """The UV map an Image Texture node reads ("" = the render UV map), or None when it is not read
    through UVs as they are (another projection or coordinates, a mapping in between)."""
    if getattr(node, "projection", "FLAT") != "FLAT":
        return None
    vector = node.inputs.get("Vector")
    source = _source_node(vector) if vector is not None else None
    if source is None:
        return ""
    if source.bl_idname == "ShaderNodeUVMap":
        return str(source.uv_map)
    if source.bl_idname == "ShaderNodeTexCoord" and vector.links[0].from_socket.name == "UV":
        return ""
    return None


def _textured_albedo(looks, refl_table, idx, tris, corners: int, uv_maps):
    """(per-triangle reflectance (T, 3), per-corner reflectance (L, 3) or None) of a mesh whose slots have
    the looks (albedo, emission) and triangles the slots ``idx``: a textured slot's triangles get the
    texture's area mean over their UVs and its corners the value at their UV (``engine/textures.py``);
    other slots, and textured ones whose UV map the mesh lacks, their (mean) colour."""
    reflectance = refl_table[idx]
    textured = [i for i, (refl, _) in enumerate(looks) if isinstance(refl, Albedo)
                and all(uv_maps.get(t.uv_map) is not None for _, t in refl.terms)]
    if not textured:
        return reflectance, None
    corner_slot = np.full(corners, -1, dtype=np.int64)
    corner_slot[tris.reshape(-1)] = np.repeat(idx, 3)
    corner_reflectance = refl_table[np.maximum(corner_slot, 0)]
    for i in textured:
        albedo = looks[i][0]
        on = np.nonzero(idx == i)[0]
        at = np.nonzero(corner_slot == i)[0]
        reflectance[on] = albedo.over_triangles(lambda t, on=on: uv_maps[t.uv_map][tris[on]])
        corner_reflectance[at] = albedo.at_corners(lambda t, at=at: uv_maps[t.uv_map][at])
    return reflectance, corner_reflectance


def _output_node(tree):
    outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"
               and getattr(n, "target", "ALL") in ("ALL", "CYCLES")]
    for n in outputs:
        if n.is_active_output:
            return n
    return outputs[0] if outputs else None


def emission_strength_input(mat):
    """The socket holding a material's emission strength: the Strength of an Emission shader or the
    Emission Strength of a Principled BSDF feeding the output (first one found), else None."""
    if mat is None or mat.node_tree is None:
        return None
    out = _output_node(mat.node_tree)
    if out is None:
        return None
    stack, seen = [out.inputs["Surface"]], 0
    while stack and seen < 64:
        seen += 1
        try:
            node = _source_node(stack.pop())
        except _Unsupported:
            continue
        if node is None:
            continue
        if node.bl_idname == "ShaderNodeEmission":
            return node.inputs["Strength"]
        if node.bl_idname == "ShaderNodeBsdfPrincipled":
            return node.inputs["Emission Strength"]
        if node.bl_idname in ("ShaderNodeAddShader", "ShaderNodeMixShader"):
            stack.extend(i for i in node.inputs if i.type == "SHADER")
    return None


def _source_node(socket):
    """The node feeding ``socket`` (through reroutes), or None when unlinked (or the link is muted)."""
    seen = 0
    while socket.is_linked and seen < 64:
        link = socket.links[0]
        if getattr(link, "is_muted", False) or not getattr(link, "is_valid", True):
            return None
        node = link.from_node
        if node.bl_idname == "NodeReroute":
            socket = node.inputs[0]
            seen += 1
            continue
        if node.mute:
            raise _Unsupported(f"node '{node.name}' is muted")
        return node
    return None


def _cosn_property(ob, data, name):
    """(flux, exponent) from the ``radiopt_cosn`` custom property of the light object or its data."""
    prop = ob.get(COSN_PROPERTY)
    if prop is None:
        prop = data.get(COSN_PROPERTY)
    if prop is None:
        return None
    try:
        flux, exponent = float(prop["flux"]), float(prop["exponent"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(
            f"spot light '{name}': custom property '{COSN_PROPERTY}' needs numbers 'flux' and 'exponent'"
        ) from exc
    return flux, exponent
