"""Results back into Blender: the ``Radiosity`` colour attribute, element-resolution result meshes, the
viewport switch, and Apply/Revert of optimized variables (light power, spot aim and cos^n beam,
emission strength, material base colour) with an exact, saved record of what was replaced.

Only data-API writes; no numerics beyond unit conversion.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterable

import bpy
import numpy as np

from ..engine.photometry import luminance

ATTRIBUTE = "Radiosity"
RESULTS_COLLECTION = "Radioptimization Results"
RESULT_TAG = "radiopt_result"  # custom property on result objects (value: the source object's name)
RESULT_SUFFIX = " Radiosity"
MAX_CHANNEL = 1.0
# Solid shading colour type that shows the active colour attribute (UI name "Attribute", RNA id VERTEX).
ATTRIBUTE_COLOR_TYPE = "VERTEX"  # base colour channels are clamped to this when a reflectance is applied


# --------------------------------------------------------------------------- Radiosity colour attribute


def _ensure_attribute(mesh):
    attrs = mesh.color_attributes
    attr = attrs.get(ATTRIBUTE)
    if attr is not None and (attr.data_type != "FLOAT_COLOR" or attr.domain != "CORNER"):
        attrs.remove(attr)
        attr = None
    if attr is None:
        attr = attrs.new(ATTRIBUTE, "FLOAT_COLOR", "CORNER")
    return attr


def write_corner_colors(mesh, rgb: np.ndarray) -> None:
    """Store (corners, 3) radiance as the FLOAT_COLOR CORNER attribute ``Radiosity`` (alpha 1)."""
    attr = _ensure_attribute(mesh)
    rgba = np.ones((len(rgb), 4), dtype=np.float32)
    rgba[:, :3] = rgb
    attr.data.foreach_set("color", rgba.reshape(-1))
    mesh.update_tag()


def read_corner_colors(mesh) -> np.ndarray | None:
    attr = mesh.color_attributes.get(ATTRIBUTE)
    if attr is None:
        return None
    buf = np.empty(len(attr.data) * 4, dtype=np.float32)
    attr.data.foreach_get("color", buf)
    return buf.reshape(-1, 4)[:, :3].astype(np.float64)


def attribute_targets(names: Iterable[str], corner_counts: dict[str, int]) -> tuple[dict, list[str], list[str]]:
    """Which engine objects get the attribute on their own mesh.

    Returns ({name: mesh} written in place, [names that need a result mesh], [one-line notes]). The
    own mesh is used only when it is a mesh whose corner count equals the evaluated one (modifiers
    that change topology would misplace the colours) and no other object shares it.
    """
    targets, fallback, notes = {}, [], []
    for name in names:
        obj = bpy.data.objects.get(name)
        if obj is None:
            fallback.append(name)  # an instance ("Chair [2]") or a realized object: result mesh only
            continue
        if obj.type != "MESH":
            fallback.append(name)
            notes.append(f"'{name}' is a {obj.type.lower()} object: its colours go to a result mesh")
            continue
        mesh = obj.data
        if len(mesh.loops) != corner_counts[name]:
            fallback.append(name)
            notes.append(f"'{name}': modifiers change its corners ({len(mesh.loops)} -> {corner_counts[name]}); "
                         "its colours go to a result mesh")
            continue
        if mesh.users > 1 and any(o.data == mesh and o.name != name for o in bpy.data.objects):
            fallback.append(name)
            notes.append(f"'{name}' shares its mesh '{mesh.name}' with other objects: its colours go to a "
                         "result mesh")
            continue
        targets[name] = mesh
    return targets, fallback, notes


def write_radiosity(model, solution, result_meshes: bool = False, corner=None) -> list[str]:
    """Write ``model.corner_radiance(solution)`` to every object's ``Radiosity`` attribute; objects
    whose own mesh cannot take it (and all objects when ``result_meshes``) get an element-resolution
    result mesh. Returns notes for the user. The original geometry is never changed."""
    corner = model.corner_radiance(solution) if corner is None else corner
    targets, fallback, notes = attribute_targets(corner, {k: len(v) for k, v in corner.items()})
    for name, mesh in targets.items():
        write_corner_colors(mesh, corner[name])
    wanted = set(corner) if result_meshes else set(fallback)
    write_result_meshes(model, solution, wanted)
    return notes


def clear_radiosity(objects: Iterable | None = None) -> None:
    for obj in objects if objects is not None else bpy.data.objects:
        if obj.type == "MESH" and obj.data.color_attributes.get(ATTRIBUTE) is not None:
            obj.data.color_attributes.remove(obj.data.color_attributes[ATTRIBUTE])


# ------------------------------------------------------------------------------------------ result meshes


def _results_collection(bscene, create: bool):
    col = bpy.data.collections.get(RESULTS_COLLECTION)
    if col is None and create:
        col = bpy.data.collections.new(RESULTS_COLLECTION)
    if col is not None and create and col.name not in bscene.collection.children:
        bscene.collection.children.link(col)
    return col


def remove_result_meshes(keep: set[str] | None = None) -> None:
    for obj in [o for o in bpy.data.objects if RESULT_TAG in o]:
        if keep is not None and obj[RESULT_TAG] in keep:
            continue
        mesh = obj.data
        bpy.data.objects.remove(obj)
        if mesh is not None and mesh.users == 0:
            bpy.data.meshes.remove(mesh)


def element_colors(model, solution) -> np.ndarray:
    """Per element (N, 3) outgoing radiance B/π of its visible side."""
    return model.element_values(solution.radiosity) / np.pi


def write_result_meshes(model, solution, names: set[str], bscene=None) -> None:
    """One mesh per named engine object, the pieces of its light-mesh elements, each coloured flat with
    its element's B/π, in the collection "Radioptimization Results" (hidden from rendering, excluded from the
    model). Result meshes of other objects are removed."""
    bscene = bscene or bpy.context.scene
    remove_result_meshes(keep=None)
    if not names:
        return
    el = model.elements
    colors = element_colors(model, solution)
    scale = float(bscene.unit_settings.scale_length) or 1.0
    col = _results_collection(bscene, create=True)
    for oid, name in enumerate(el.object_names):
        if name not in names:
            continue
        idx = np.nonzero(el.object_id[el.piece_element] == oid)[0]  # its pieces
        if not len(idx):
            continue
        verts = el.piece_tri[idx].reshape(-1, 3) / scale
        faces = np.arange(3 * len(idx)).reshape(-1, 3)
        mesh = bpy.data.meshes.new(name + RESULT_SUFFIX)
        mesh.from_pydata(verts.tolist(), [], faces.tolist())
        mesh.update()
        write_corner_colors(mesh, np.repeat(colors[el.piece_element[idx]], 3, axis=0))
        obj = bpy.data.objects.new(name + RESULT_SUFFIX, mesh)
        obj[RESULT_TAG] = name
        obj.hide_render = True
        obj.radiopt.include = False
        col.objects.link(obj)


def result_objects() -> list:
    return [o for o in bpy.data.objects if RESULT_TAG in o]


# ------------------------------------------------------------------------------------------- viewport


def show_attribute_colors(objects: Iterable | None = None) -> int:
    """Make ``Radiosity`` the active colour attribute of the meshes that have it and switch every 3D
    viewport to Solid shading with attribute colours. Returns the number of viewports switched."""
    for obj in objects if objects is not None else bpy.data.objects:
        if obj.type == "MESH":
            attrs = obj.data.color_attributes
            attr = attrs.get(ATTRIBUTE)
            if attr is not None:
                attrs.active_color = attr
    switched = 0
    for screen in bpy.data.screens:
        for area in screen.areas:
            if area.type != "VIEW_3D":
                continue
            for space in area.spaces:
                if space.type == "VIEW_3D":
                    space.shading.type = "SOLID"
                    space.shading.color_type = ATTRIBUTE_COLOR_TYPE
                    switched += 1
            area.tag_redraw()
    return switched


def redraw_viewports() -> None:
    wm = bpy.context.window_manager
    for window in wm.windows if wm else []:
        for area in window.screen.areas:
            if area.type in ("VIEW_3D", "PROPERTIES"):
                area.tag_redraw()


# ============================================================================== Apply / Revert

# The pre-Apply record (JSON in ``scene.radiopt.backup``) is a list of restore steps, undone in reverse:
#   {"op": "set", "id": [collection, name], "path": rna path, "value": v}
#   {"op": "idprop", "id": [collection, name], "key": k, "value": v | null}        (null: was absent)
#   {"op": "slot", "object": name, "index": i, "link": "DATA"|"OBJECT", "material": name | null}
#   {"op": "remove", "id": ["materials", name]}                                   (a copy Apply made)
#   {"op": "cosn", "object": name, "state": spot_writeback state}                 (see _cosn_backup)


def _id(ref):
    coll, name = ref
    return getattr(bpy.data, coll).get(name)


def _ref(idblock) -> list[str]:
    for cls, coll in ((bpy.types.Object, "objects"), (bpy.types.Light, "lights"), (bpy.types.Material, "materials"),
                      (bpy.types.Mesh, "meshes")):
        if isinstance(idblock, cls):
            return [coll, idblock.name]
    raise TypeError(f"cannot record changes of {type(idblock).__name__}")


def _plain(value):
    if hasattr(value, "__len__") and not isinstance(value, str):
        return [float(v) for v in value]
    if isinstance(value, bool):
        return value
    if isinstance(value, int | float):
        return value
    return value


def _split_path(path: str) -> tuple[str, str]:
    """'a.b["x"].c' -> ('a.b["x"]', 'c')."""
    head, _, attr = path.rpartition(".")
    return head, attr


def _get(idblock, path: str):
    return idblock.path_resolve(path)


def _set(idblock, path: str, value):
    head, attr = _split_path(path)
    owner = idblock.path_resolve(head) if head else idblock
    setattr(owner, attr, value)


class Recorder:
    """Collects the restore steps while Apply changes the scene; each (id, path) is recorded once, with
    the value it had before the first change (so Apply twice still reverts to the original)."""

    def __init__(self, existing: list | None = None):
        self.steps: list[dict] = list(existing or [])
        self._seen = {self._key(s) for s in self.steps}

    @staticmethod
    def _key(step):
        op = step["op"]
        if op == "set":
            return ("set", *step["id"], step["path"])
        if op == "idprop":
            return ("idprop", *step["id"], step["key"])
        if op == "slot":
            return ("slot", step["object"], step["index"])
        if op == "cosn":
            return ("cosn", step["object"])
        return (op, *step.get("id", ()), len(step))

    def _add(self, step) -> bool:
        key = self._key(step)
        if key in self._seen:
            return False
        self._seen.add(key)
        self.steps.append(step)
        return True

    def set(self, idblock, path: str, value) -> None:
        self._add({"op": "set", "id": _ref(idblock), "path": path, "value": _plain(_get(idblock, path))})
        _set(idblock, path, value)

    def idprop(self, idblock, key: str, value) -> None:
        old = idblock.get(key)
        if old is not None and hasattr(old, "to_dict"):
            old = old.to_dict()
        self._add({"op": "idprop", "id": _ref(idblock), "key": key, "value": old})
        if value is None:
            if key in idblock:
                del idblock[key]
        else:
            idblock[key] = value

    def slot(self, obj, index: int) -> None:
        """Record a material slot: its link and the material under both links (object and mesh)."""
        slot = obj.material_slots[index]
        link = slot.link
        per_link = {}
        for which in ("OBJECT", "DATA"):
            slot.link = which
            per_link[which] = slot.material.name if slot.material else None
        slot.link = link
        self._add({"op": "slot", "object": obj.name, "index": index, "link": link, "materials": per_link})

    def created(self, idblock) -> None:
        self.steps.append({"op": "remove", "id": _ref(idblock)})

    def step(self, step: dict) -> bool:
        return self._add(step)


def load_backup(bscene) -> list[dict]:
    text = bscene.radiopt.backup
    if not text:
        return []
    data = json.loads(text)
    return list(data.get("steps", []))


def save_backup(bscene, steps: list[dict]) -> None:
    bscene.radiopt.backup = json.dumps({"version": 1, "steps": steps}) if steps else ""


# ------------------------------------------------------------------------------------------ materials


def _material_users(material) -> list:
    return [o for o in bpy.data.objects if any(s.material == material for s in o.material_slots)]


def single_user_materials(obj, rec: Recorder) -> list:
    """The object's materials, with a single-user copy for each material other objects use too (so a
    free reflectance or emission of this object does not change the others)."""
    out = []
    for i, slot in enumerate(obj.material_slots):
        mat = slot.material
        if mat is None:
            continue
        others = [o for o in _material_users(mat) if o != obj]
        if others or (slot.link == "DATA" and obj.data.users > 1):
            rec.slot(obj, i)
            copy = mat.copy()
            copy.name = f"{mat.name} ({obj.name})"
            rec.created(copy)
            if slot.link == "DATA" and obj.data.users > 1:
                slot.link = "OBJECT"  # the mesh is shared: give only this object the copy
            slot.material = copy
            mat = copy
        out.append(mat)
    return out


def _default_material(obj, rec: Recorder):
    """Give a mesh without materials the surface Cycles renders for it (a Principled BSDF of base colour
    0.8), as a new material of its own, so that its reflectance can be changed."""
    mat = bpy.data.materials.new(f"{obj.name} (Radioptimization)")
    if mat.node_tree is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            mat.use_nodes = True
    rec.created(mat)
    mesh = obj.data
    if len(obj.material_slots) == 0:
        mesh.materials.append(mat)
        rec.step({"op": "pop_material", "id": ["meshes", mesh.name], "count": len(mesh.materials)})
    else:  # empty slots
        for i, slot in enumerate(obj.material_slots):
            if slot.material is None:
                rec.slot(obj, i)
                slot.material = mat
    return mat


def _color_sockets(material):
    """Base colour inputs of a material: (socket-or-node, rna path relative to the material)."""
    tree = material.node_tree
    if tree is None:
        return []
    out = []
    for node in tree.nodes:
        name = None
        if node.bl_idname == "ShaderNodeBsdfPrincipled":
            name = "Base Color"
        elif node.bl_idname == "ShaderNodeBsdfDiffuse":
            name = "Color"
        if name is not None:
            out.append((node, node.inputs[name]))
    return out


def _emission_sockets(material):
    tree = material.node_tree
    if tree is None:
        return []
    out = []
    for node in tree.nodes:
        if node.bl_idname == "ShaderNodeEmission":
            out.append(node.inputs["Strength"])
        elif node.bl_idname == "ShaderNodeBsdfPrincipled":
            out.append(node.inputs["Emission Strength"])
    return out


def _socket_path(socket) -> str:
    node = socket.node
    index = list(node.inputs).index(socket)
    return f'node_tree.nodes["{_escape(node.name)}"].inputs[{index}].default_value'


def _escape(name: str) -> str:
    return name.replace("\\", "\\\\").replace('"', '\\"')


def apply_reflectance(obj, ratio: float, rec: Recorder, notes: list[str]) -> None:
    """Scale every base colour of the object's (single-user) materials by ``ratio``, keeping the hue."""
    mats = single_user_materials(obj, rec)
    if not mats:
        mats = [_default_material(obj, rec)]
    for mat in mats:
        sockets = _color_sockets(mat)
        if not sockets:
            old = np.array(mat.diffuse_color[:])
            new = old.copy()
            new[:3] = np.clip(old[:3] * ratio, 0.0, MAX_CHANNEL)
            rec.set(mat, "diffuse_color", new.tolist())
            continue
        for node, socket in sockets:
            if socket.is_linked:
                src = socket.links[0].from_node
                if src.bl_idname == "ShaderNodeRGB":
                    path = f'node_tree.nodes["{_escape(src.name)}"].outputs[0].default_value'
                else:
                    notes.append(f"material '{mat.name}': '{node.name}' colour comes from '{src.name}'; "
                                 "its reflectance is not applied")
                    continue
            else:
                path = _socket_path(socket)
            old = np.array(mat.path_resolve(path)[:])
            new = old.copy()
            scaled = old[:3] * ratio
            if np.any(scaled > MAX_CHANNEL):
                notes.append(f"material '{mat.name}': base colour clamped to {MAX_CHANNEL}")
            new[:3] = np.clip(scaled, 0.0, MAX_CHANNEL)
            rec.set(mat, path, new.tolist())


def apply_emission(obj, ratio: float, rec: Recorder, notes: list[str], value: float | None = None) -> None:
    """Scale the emission strength of the object's (single-user) emissive materials by ``ratio``
    (or set it to ``value`` when the strength was 0 before)."""
    done = False
    for mat in single_user_materials(obj, rec):
        for socket in _emission_sockets(mat):
            if socket.is_linked:
                continue
            old = float(socket.default_value)
            if old == 0 and value is None:
                continue
            if socket.node.bl_idname == "ShaderNodeBsdfPrincipled":
                color = socket.node.inputs["Emission Color"]
                if not color.is_linked and not any(color.default_value[:3]):
                    continue
            new = old * ratio if old != 0 else float(value)
            rec.set(mat, _socket_path(socket), new)
            done = True
    if not done:
        notes.append(f"'{obj.name}': no emission strength input found; its power is not applied")


# -------------------------------------------------------------------------------------------- lights


def set_light_power(obj, strength: float, rec: Recorder, before: float | None = None,
                    raw_before: float | None = None) -> None:
    """Set a light to the engine strength ``strength``. With the strength and the Blender power
    (energy × 2^exposure) it started from, the power scales by strength/before, which carries any
    conversion the extraction made (e.g. an area light without normalize); otherwise strength = power."""
    data = obj.data
    exposure = float(getattr(data, "exposure", 0.0))
    if before and raw_before:
        power = raw_before * float(strength) / float(before)
    else:
        power = float(strength)
    rec.set(data, "energy", power / 2.0**exposure)


def _transform_paths(obj) -> list[str]:
    """The aim is written through ``matrix_basis``, which rewrites location, rotation and scale."""
    return ["rotation_mode", "location", "rotation_euler", "rotation_quaternion", "rotation_axis_angle", "scale"]


def record_light(obj, rec: Recorder) -> None:
    """Record everything a cos^n spot write-back may change on the light object and its data."""
    from . import spot_writeback

    for path in _transform_paths(obj):
        rec.set(obj, path, _plain(_get(obj, path)))
    data = obj.data
    for path in ("energy", "spot_size", "spot_blend", "color", "use_nodes"):
        if hasattr(data, path):
            rec.set(data, path, _plain(_get(data, path)))
    rec.step({"op": "cosn", "object": obj.name, "state": spot_writeback.save_state(obj)})
    key = spot_writeback.COSN_PROPERTY
    for idblock in (obj, data):
        rec.idprop(idblock, key, idblock.get(key) if key in idblock else None)


def apply_spot(obj, flux: float, exponent: float, direction, rec: Recorder, color=None,
               cone: str | None = None) -> None:
    """Make the light the cos^n spot (flux Φ, exponent n, world direction) via spot_writeback, recording
    everything it changes. ``cone``: 'closest' or 'full' (default: the add-on preference)."""
    from . import preferences, spot_writeback

    record_light(obj, rec)
    cone = cone or preferences.get().spot_cone
    spot_writeback.apply_cosn_spot(obj, float(flux), float(exponent), np.asarray(direction, dtype=float), color,
                                   cone=cone)


# ------------------------------------------------------------------------------------------- revert


def revert(steps: list[dict]) -> list[str]:
    """Undo the recorded steps (newest first). Returns notes for steps whose target is gone."""
    from . import spot_writeback

    notes = []
    for step in reversed(steps):
        op = step["op"]
        if op == "set":
            idblock = _id(step["id"])
            if idblock is None:
                notes.append(f"'{step['id'][1]}' no longer exists; not restored")
                continue
            try:
                _set(idblock, step["path"], step["value"])
            except (AttributeError, ValueError, TypeError, KeyError):
                notes.append(f"'{step['id'][1]}': {step['path']} could not be restored")
        elif op == "idprop":
            idblock = _id(step["id"])
            if idblock is None:
                continue
            if step["value"] is None:
                if step["key"] in idblock:
                    del idblock[step["key"]]
            else:
                idblock[step["key"]] = step["value"]
        elif op == "slot":
            obj = bpy.data.objects.get(step["object"])
            if obj is None or step["index"] >= len(obj.material_slots):
                notes.append(f"'{step['object']}' material slot {step['index']} not restored")
                continue
            slot = obj.material_slots[step["index"]]
            for which in ("OBJECT", "DATA"):
                name = step["materials"][which]
                slot.link = which
                slot.material = bpy.data.materials.get(name) if name else None
            slot.link = step["link"]
        elif op == "pop_material":
            mesh = _id(step["id"])
            if mesh is not None and len(mesh.materials) == step["count"]:
                mesh.materials.pop(index=step["count"] - 1)
        elif op == "remove":
            idblock = _id(step["id"])
            if idblock is not None and idblock.users == 0:
                getattr(bpy.data, step["id"][0]).remove(idblock)
        elif op == "cosn":
            obj = bpy.data.objects.get(step["object"])
            if obj is None:
                continue
            spot_writeback.restore_state(obj, step["state"])
    return notes


def luminance_of(rgb) -> float:
    return float(luminance(np.asarray(rgb, dtype=float)))
