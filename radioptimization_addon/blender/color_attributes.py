"""The ``Radiosity`` and ``Lighting`` colour attributes, element-resolution result meshes and the viewport
display.

Only data-API writes; no numerics beyond unit conversion.
"""

from __future__ import annotations

from collections.abc import Iterable

import bpy
import numpy as np

from ..engine.bake_mesh import bake_objects
from ..engine.problem import BakeOptions
from ..engine.sensors import CornerLight, corner_light

ATTRIBUTE = "Radiosity"  # outgoing radiance B/π (design.md §2)
LIGHTING_ATTRIBUTE = "Lighting"  # irradiance/π: the light without the surface's own colour (design.md §3)
DISPLAY_SUFFIX = " Display"  # the display-ready byte copy of the chosen attribute (bake.display)
DISPLAY_IMAGE_WIDTH = 4096  # pixels per row of the temporary image display_ready converts through
RESULTS_COLLECTION = "Radioptimization Results"
RESULT_TAG = "radiopt_result"  # custom property on result objects (value: the source object's name)
RESULT_SUFFIX = " Radiosity"
# Solid shading colour type that shows the active colour attribute (UI name "Attribute", RNA id VERTEX).
ATTRIBUTE_COLOR_TYPE = "VERTEX"


# --------------------------------------------------------------------------- Radiosity colour attribute


def ensure_attribute(mesh, name: str = ATTRIBUTE, data_type: str = "FLOAT_COLOR"):
    attrs = mesh.color_attributes
    attr = attrs.get(name)
    if attr is not None and (attr.data_type != data_type or attr.domain != "CORNER"):
        attrs.remove(attr)
        attr = None
    if attr is None:
        attr = attrs.new(name, data_type, "CORNER")
    return attr


def write_corner_colors(mesh, rgb: np.ndarray, name: str = ATTRIBUTE, data_type: str = "FLOAT_COLOR") -> None:
    """Store (corners, 3) values as the CORNER colour attribute ``name`` (alpha 1)."""
    attr = ensure_attribute(mesh, name, data_type)
    rgba = np.ones((len(rgb), 4), dtype=np.float32)
    rgba[:, :3] = rgb
    attr.data.foreach_set("color", rgba.reshape(-1))
    mesh.update_tag()


def read_corner_colors(mesh, name: str = ATTRIBUTE) -> np.ndarray | None:
    attr = mesh.color_attributes.get(name)
    if attr is None:
        return None
    buf = np.empty(len(attr.data) * 4, dtype=np.float32)
    attr.data.foreach_get("color", buf)
    return buf.reshape(-1, 4)[:, :3].astype(np.float64)


def attribute_targets(names: Iterable[str], corner_counts: dict[str, int]) -> tuple[dict, list[str], list[str]]:
    """Which engine objects get the attribute on their own mesh.

    Returns ({name: mesh} written in place, [names whose own mesh cannot take it], [one summary line,
    or none]). The own mesh is used only when it is a mesh whose corner count equals the evaluated one
    (modifiers that change topology would misplace the colours) and no other object shares it.
    """
    targets, fallback = {}, []
    why: dict[str, list[str]] = {}
    for name in names:
        obj = bpy.data.objects.get(name)
        if obj is None:
            fallback.append(name)  # an instance ("Chair [2]") or a realized object: result mesh only
            continue
        mesh = obj.data if obj.type == "MESH" else None
        reason = None
        if mesh is None:
            reason = "not mesh objects"
        elif len(mesh.loops) != corner_counts[name]:
            reason = "modifiers change their corners"
        elif mesh.users > 1 and any(o.data == mesh and o.name != name for o in bpy.data.objects):
            reason = "they share their mesh"
        if reason is not None:
            fallback.append(name)
            why.setdefault(reason, []).append(name)
            continue
        targets[name] = mesh
    notes = []
    if why:
        parts = "; ".join(f"{reason}: {_names(found)}" for reason, found in why.items())
        notes.append(f"{sum(map(len, why.values()))} object(s) keep no Radiosity colours on their own mesh "
                     f"({parts}); set Bake Mesh to Bake Copy (or turn on Result Meshes) to see their colours")
    return targets, fallback, notes


def _names(names: list[str], limit: int = 4) -> str:
    shown = ", ".join(f"'{n}'" for n in names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def write_radiosity(model, solution, result_meshes: bool = False, corner=None, state=None, bake=None,
                    baked=None, stats: dict | None = None, progress=None) -> list[str]:
    """Write the corner colours of a solved state to every object's own mesh: ``Radiosity`` (B/π) and
    ``Lighting`` (H/π), evaluated at the corners by point sensors (``corner``: a ``sensors.CornerLight``
    computed already, or a plain {name: B/π} of an iteration preview, which writes Radiosity only; None:
    computed here). ``state``: the lighting state when it is not the scene's own (an optimization's
    result). ``bake``: problem.BakeOptions (default: own mesh, Radiosity active); with ``mesh ==
    "bake_copy"`` every lit object also gets its bake copy (``baked``: the engine's bake meshes, computed
    here when None; bake_copy.py); otherwise stale bake copies are removed. ``stats``, when given,
    receives the bake copies' sizes. ``progress(fraction)``: after each mesh's colours are written (by
    corners). Only when ``result_meshes`` is asked, every object also gets an
    element-resolution result mesh, in a collection hidden in the viewport by default
    (``write_result_meshes``). Returns the summary lines for the user. The original geometry is never
    changed."""
    from . import bake_copy

    bake = BakeOptions() if bake is None else bake
    if corner is None:
        corner = corner_light(model, solution, state=state)
    radiance = corner.radiance if isinstance(corner, CornerLight) else corner
    lighting = corner.lighting if isinstance(corner, CornerLight) else {}
    targets, _fallback, notes = attribute_targets(radiance, {k: len(v) for k, v in radiance.items()})
    corners, written = max(1, sum(len(radiance[name]) for name in targets)), 0
    for name, mesh in targets.items():
        write_corner_colors(mesh, radiance[name])
        if name in lighting:
            write_corner_colors(mesh, lighting[name], LIGHTING_ATTRIBUTE)
        written += len(radiance[name])
        if progress is not None:
            progress(written / corners)
    meshes = list(targets.values())
    if bake.mesh == "bake_copy":
        if baked is None:
            baked = bake_objects(model, solution, bake.max_error, state=state)
        notes = [n for n in notes if "Result Meshes" not in n]
        notes += bake_copy.write_bake_copies(model, baked, stats=stats)
        meshes += [c.data for c in bake_copy.bake_copies()]
    elif bake_copy.bake_copies():
        bake_copy.remove_bake_copies()
        notes.append("Bake copies removed (Bake Mesh is Own Mesh; their colours were of an earlier solve)")
    if lighting:
        activate(meshes, bake)
    write_result_meshes(model, solution, set(radiance) if result_meshes else set())
    if result_meshes:
        notes = [n for n in notes if "Result Meshes" not in n]
        notes.append(f"Result meshes of {len(radiance)} object(s) in the collection '{RESULTS_COLLECTION}' "
                     "(hidden in the viewport: show it in the Outliner)")
    return notes


def chosen_attribute(bake) -> str:
    """The name of the attribute a bake makes active (and glTF exports as COLOR_0)."""
    name = LIGHTING_ATTRIBUTE if bake.attribute == "lighting" else ATTRIBUTE
    return name + DISPLAY_SUFFIX if bake.display else name


def activate(meshes, bake, bscene=None) -> None:
    """Make the bake's chosen attribute active and the render colour of ``meshes`` (what the viewport's
    attribute colours show and the glTF exporter writes as COLOR_0); with ``bake.display`` first write it
    display-ready (``display_ready``) as a byte attribute "NAME Display"."""
    base = LIGHTING_ATTRIBUTE if bake.attribute == "lighting" else ATTRIBUTE
    name = chosen_attribute(bake)
    meshes = [m for m in meshes if m.color_attributes.get(base) is not None]
    if bake.display and meshes:
        values = [read_corner_colors(m, base) for m in meshes]
        shown = display_ready(np.concatenate(values), bscene or bpy.context.scene)
        start = 0
        for m, v in zip(meshes, values, strict=True):
            attr = ensure_attribute(m, name, "BYTE_COLOR")
            rgba = np.ones((len(v), 4), dtype=np.float32)
            rgba[:, :3] = shown[start:start + len(v)]
            attr.data.foreach_set("color_srgb", rgba.reshape(-1))
            start += len(v)
    for m in meshes:
        attrs = m.color_attributes
        index = attrs.find(name)
        if index >= 0:
            attrs.active_color_index = index
            attrs.render_color_index = index


def display_ready(linear: np.ndarray, bscene) -> np.ndarray:
    """Scene-linear colours (M, 3) as the scene's colour management shows them (its exposure, gamma,
    view transform and look, by Blender itself): 0–1 display values (sRGB-encoded for the usual sRGB
    display). The values go through an 8-bit PNG that ``Image.save_render`` writes with the scene's
    view settings, in a temporary folder removed afterwards."""
    import os
    import tempfile

    linear = np.asarray(linear, dtype=np.float32).reshape(-1, 3)
    m = len(linear)
    if m == 0:
        return np.zeros((0, 3))
    width = min(m, DISPLAY_IMAGE_WIDTH)
    height = -(-m // width)
    pixels = np.zeros((width * height, 4), dtype=np.float32)
    pixels[:m, :3] = np.clip(linear, 0, None)
    pixels[:, 3] = 1.0
    src = bpy.data.images.new("Radiopt Display", width, height, float_buffer=True, alpha=False)
    out = None
    settings = bscene.render.image_settings
    saved = (settings.file_format, settings.color_mode, settings.color_depth)
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "display.png")
        try:
            src.pixels.foreach_set(pixels.ravel())
            settings.file_format, settings.color_mode, settings.color_depth = "PNG", "RGBA", "8"
            src.save_render(path, scene=bscene)
            out = bpy.data.images.load(path)
            buf = np.empty(width * height * 4, dtype=np.float32)
            out.pixels.foreach_get(buf)
        finally:
            settings.file_format, settings.color_mode, settings.color_depth = saved
            bpy.data.images.remove(src)
            if out is not None:
                bpy.data.images.remove(out)
    return buf.reshape(-1, 4)[:m, :3].astype(np.float64)


def clear_radiosity(objects: Iterable | None = None) -> None:
    for obj in objects if objects is not None else bpy.data.objects:
        if obj.type != "MESH":
            continue
        for name in (ATTRIBUTE, LIGHTING_ATTRIBUTE):
            if obj.data.color_attributes.get(name) is not None:
                obj.data.color_attributes.remove(obj.data.color_attributes[name])


# ------------------------------------------------------------------------------------------ result meshes


def _results_collection(bscene, create: bool):
    """The results collection; a new one is hidden from rendering and, in every view layer, hidden in
    the viewport (the result meshes lie on top of the originals), so the user shows it when wanted."""
    col = bpy.data.collections.get(RESULTS_COLLECTION)
    new = col is None and create
    if new:
        col = bpy.data.collections.new(RESULTS_COLLECTION)
        col.hide_render = True
    if col is not None and create and col.name not in bscene.collection.children:
        bscene.collection.children.link(col)
        new = True
    if new:
        for layer in bscene.view_layers:
            child = layer.layer_collection.children.get(col.name)
            if child is not None:
                child.hide_viewport = True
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
    """Make ``Radiosity`` the active colour attribute of the meshes that have it (unless one of the bake's
    attributes is active already) and switch every 3D viewport to Solid shading with attribute colours.
    Returns the number of viewports switched."""
    ours = (ATTRIBUTE, LIGHTING_ATTRIBUTE, ATTRIBUTE + DISPLAY_SUFFIX, LIGHTING_ATTRIBUTE + DISPLAY_SUFFIX)
    for obj in objects if objects is not None else bpy.data.objects:
        if obj.type == "MESH":
            attrs = obj.data.color_attributes
            attr = attrs.get(ATTRIBUTE)
            active = attrs.active_color
            if attr is not None and (active is None or active.name not in ours):  # keep the bake's choice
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
