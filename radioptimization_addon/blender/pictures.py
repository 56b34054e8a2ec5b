"""Pictures of a solved scene (PNG): the Radiosity colours and a false-colour illuminance map with a
legend in lux, rendered headless with Workbench from the scene camera (or a default view framing the
scene), and a convergence chart of the objective.

The pictures use a temporary element-resolution mesh (Gouraud colours per element corner) so they show
the solution at full resolution whatever the user's mesh density. Everything temporary is removed and
every changed render setting restored, so the scene is as it was.
"""

from __future__ import annotations

import math
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector

from ..engine.meshing import piece_corner_interpolation
from ..engine.photometry import illuminance_lx, luminance, srgb_encode

PICTURE_OBJECT = "Radiopt Picture"
RESOLUTION = (960, 600)

# A perceptually ordered false-colour scale (dark blue -> cyan -> green -> yellow -> red -> white),
# control points in linear RGB.
FALSE_COLOUR = np.array([
    [0.00, 0.00, 0.20], [0.00, 0.10, 0.80], [0.00, 0.60, 0.90], [0.05, 0.80, 0.30],
    [0.70, 0.90, 0.05], [1.00, 0.60, 0.00], [0.90, 0.10, 0.05], [1.00, 0.85, 0.85],
])


def false_colour(t: np.ndarray) -> np.ndarray:
    """Map t in [0, 1] to the false-colour scale (linear RGB)."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0, 1) * (len(FALSE_COLOUR) - 1)
    i = np.minimum(t.astype(int), len(FALSE_COLOUR) - 2)
    f = (t - i)[..., None]
    return FALSE_COLOUR[i] * (1 - f) + FALSE_COLOUR[i + 1] * f


def _nice(value: float, up: bool) -> float:
    """The next 1-2-5 number at or above (``up``) or at or below ``value``."""
    decade = 10 ** math.floor(math.log10(value))
    steps = [1, 2, 5, 10]
    if up:
        return float(next(s for s in steps if s * decade >= value * (1 - 1e-9)) * decade)
    return float(next(s for s in reversed(steps) if s * decade <= value * (1 + 1e-9)) * decade)


def lux_scale(lux_values: np.ndarray) -> tuple[float, float]:
    """A logarithmic legend range (lx) from the 5th to the 99th percentile of the lit elements, rounded
    out to 1-2-5 numbers and at least one decade wide."""
    pos = lux_values[lux_values > 0]
    if not len(pos):
        return 1.0, 10.0
    lo, hi = np.percentile(pos, [5, 99])
    lo = _nice(max(float(lo), 1e-3), up=False)
    hi = _nice(max(float(hi), lo * 10), up=True)
    return lo, hi


def exposure_for(radiance_luminance: np.ndarray) -> float:
    """Scale that maps the 95th percentile of displayed luminance to 0.8 (shared by before/after)."""
    pos = radiance_luminance[radiance_luminance > 0]
    return 0.8 / float(np.percentile(pos, 95)) if len(pos) else 1.0


class PictureMesh:
    """The light mesh of a model (drawn as its pieces, coloured by their elements) as a temporary Blender
    object with two colour attributes."""

    def __init__(self, model, unit_scale: float = 1.0):
        el = model.elements
        self.model = model
        self.interp = piece_corner_interpolation(el)
        verts = el.piece_tri.reshape(-1, 3) / unit_scale  # engine metres -> Blender units
        mesh = bpy.data.meshes.new(PICTURE_OBJECT)
        n = el.piece_count
        mesh.vertices.add(3 * n)
        mesh.vertices.foreach_set("co", verts.astype(np.float32).ravel())
        mesh.loops.add(3 * n)
        mesh.loops.foreach_set("vertex_index", np.arange(3 * n, dtype=np.int32))
        mesh.polygons.add(n)
        mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * n, 3, dtype=np.int32))
        mesh.polygons.foreach_set("loop_total", np.full(n, 3, dtype=np.int32))
        mesh.update(calc_edges=True)
        self.mesh = mesh
        self.object = bpy.data.objects.new(PICTURE_OBJECT, mesh)

    def set_colours(self, name: str, per_element_rgb: np.ndarray) -> None:
        corner = np.asarray(self.interp @ per_element_rgb)  # (3P, 3)
        attr = self.mesh.color_attributes.get(name) or self.mesh.color_attributes.new(name, "FLOAT_COLOR", "CORNER")
        rgba = np.ones((len(corner), 4), dtype=np.float32)
        rgba[:, :3] = corner
        attr.data.foreach_set("color", rgba.ravel())
        self.mesh.color_attributes.active_color = attr

    def remove(self) -> None:
        bpy.data.objects.remove(self.object, do_unlink=True)
        bpy.data.meshes.remove(self.mesh)


def _default_camera(bscene, model):
    """A camera in a top corner of the scene's bounding box, looking at its centre."""
    pts = model.elements.piece_tri.reshape(-1, 3)
    lo, hi = pts.min(0), pts.max(0)
    centre = (lo + hi) / 2
    eye = (lo + (hi - lo) * np.array([0.03, 0.03, 0.92])) / (float(bscene.unit_settings.scale_length) or 1.0)
    centre = centre / (float(bscene.unit_settings.scale_length) or 1.0)
    cam = bpy.data.objects.new("Radiopt Camera", bpy.data.cameras.new("Radiopt Camera"))
    cam.data.lens = 18
    cam.location = Vector(eye)
    cam.rotation_euler = (Vector(centre) - Vector(eye)).to_track_quat("-Z", "Y").to_euler()
    return cam


def _camera_if_none(bscene, model):
    """A default camera made the scene's camera when it has none (returned, for ``_remove_camera``)."""
    if bscene.camera is not None:
        return None
    camera = _default_camera(bscene, model)
    bscene.collection.objects.link(camera)
    bscene.camera = camera
    return camera


def _remove_camera(camera) -> None:
    if camera is not None:
        cam_data = camera.data
        bpy.data.objects.remove(camera, do_unlink=True)
        bpy.data.cameras.remove(cam_data)


def _render_still(bscene, path: Path) -> None:
    """Render the scene to ``path``, without Blender's GPU start-up noise (gpu_output.py)."""
    from .gpu_output import filtered_output

    bscene.render.filepath = str(path)
    with filtered_output(), bpy.context.temp_override(scene=bscene):
        bpy.ops.render.render(write_still=True, scene=bscene.name)


def _stamp_flags(render) -> list[str]:
    """The render settings that write metadata (file name, host, date, ...) into the image."""
    return [k for k in dir(render) if k.startswith("use_stamp") and isinstance(getattr(render, k), bool)]


class _RenderSetup:
    """Workbench flat-colour render of one object; restores everything on exit."""

    def __init__(self, bscene, model):
        self.bscene = bscene
        self.model = model

    def __enter__(self):
        s = self.bscene
        r, sh, vs = s.render, s.display.shading, s.view_settings
        self.saved = dict(
            engine=r.engine, res=(r.resolution_x, r.resolution_y, r.resolution_percentage), path=r.filepath,
            light=sh.light, color_type=sh.color_type, outline=sh.show_object_outline,
            view=vs.view_transform, look=vs.look, exposure=vs.exposure, gamma=vs.gamma,
            camera=s.camera, fmt=r.image_settings.file_format,
            hidden={ob.name: ob.hide_render for ob in s.objects},
            stamps={k: getattr(r, k) for k in _stamp_flags(r)},
        )
        # No metadata in the PNGs: Blender would stamp the .blend's path, the host name and the date.
        for k in self.saved["stamps"]:
            setattr(r, k, False)
        r.engine = "BLENDER_WORKBENCH"
        r.resolution_x, r.resolution_y = RESOLUTION
        r.resolution_percentage = 100
        r.image_settings.file_format = "PNG"
        sh.light = "FLAT"
        sh.color_type = "VERTEX"  # the active colour attribute
        sh.show_object_outline = False
        vs.view_transform = "Standard"
        vs.look = "None"
        vs.exposure = 0.0
        vs.gamma = 1.0
        for ob in s.objects:
            ob.hide_render = True
        self.picture = PictureMesh(self.model, float(s.unit_settings.scale_length) or 1.0)
        s.collection.objects.link(self.picture.object)
        self.camera = _camera_if_none(s, self.model)
        return self

    def render(self, path: Path) -> None:
        _render_still(self.bscene, path)

    def __exit__(self, *exc):
        s, saved = self.bscene, self.saved
        self.picture.remove()
        _remove_camera(self.camera)
        r, sh, vs = s.render, s.display.shading, s.view_settings
        r.engine = saved["engine"]
        r.resolution_x, r.resolution_y, r.resolution_percentage = saved["res"]
        r.filepath = saved["path"]
        r.image_settings.file_format = saved["fmt"]
        sh.light, sh.color_type, sh.show_object_outline = saved["light"], saved["color_type"], saved["outline"]
        vs.view_transform, vs.look, vs.exposure, vs.gamma = saved["view"], saved["look"], saved["exposure"], \
            saved["gamma"]
        s.camera = saved["camera"]
        for k, v in saved["stamps"].items():
            setattr(r, k, v)
        for ob in s.objects:
            if ob.name in saved["hidden"]:
                ob.hide_render = saved["hidden"][ob.name]
        return False


def render_state_pictures(bscene, model, solution, label: str, exposure: float, lux_range: tuple[float, float],
                          target) -> list[str]:
    """Two PNGs for one lighting state, ``{label}_radiosity.png`` and ``{label}_illuminance.png``, each
    written to ``target(name)`` (the caller's temporary name for it); returns the names."""
    radiance = model.element_values(solution.radiosity) / np.pi
    lux = illuminance_lx(model.element_values(solution.irradiance))
    lo, hi = lux_range
    t = (np.log10(np.maximum(lux, lo * 1e-3)) - math.log10(lo)) / (math.log10(hi) - math.log10(lo))
    names = [f"{label}_radiosity.png", f"{label}_illuminance.png"]
    with _RenderSetup(bscene, model) as setup:
        setup.picture.set_colours("Display", np.clip(radiance * exposure, 0, None))
        setup.render(target(names[0]))
        # Interpolate lux at corners, then colour (so the colour scale stays exact at the legend).
        setup.picture.set_colours("FalseColour", false_colour(t))
        path = target(names[1])
        setup.render(path)
        add_lux_legend(path, lo, hi)
    return names


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # older Pillow
        return ImageFont.load_default()


def add_lux_legend(path: Path, lo: float, hi: float) -> None:
    """Append a vertical false-colour bar with lux ticks (log scale) to the right of a PNG."""
    from PIL import Image, ImageDraw

    img = Image.open(path).convert("RGB")
    w, h = img.size
    bar_w, pad = 110, 16
    out = Image.new("RGB", (w + bar_w, h), (255, 255, 255))
    out.paste(img, (0, 0))
    draw = ImageDraw.Draw(out)
    top, bottom = pad + 24, h - pad
    t = np.linspace(1, 0, bottom - top)
    rgb = false_colour(t)
    for k, c in enumerate((srgb_encode(rgb) * 255).astype(int)):
        draw.line([(w + pad, top + k), (w + pad + 22, top + k)], fill=tuple(int(v) for v in c))
    draw.text((w + pad, pad), "lux", fill=(0, 0, 0), font=_font(16))
    decades = np.arange(math.log10(lo), math.log10(hi) + 1e-9)
    ticks = sorted({v for d in decades for v in (10 ** d, 2 * 10 ** d, 5 * 10 ** d) if lo <= v <= hi * 1.0001})
    for v in ticks:
        y = bottom - (math.log10(v) - math.log10(lo)) / (math.log10(hi) - math.log10(lo)) * (bottom - top)
        draw.line([(w + pad + 22, y), (w + pad + 28, y)], fill=(0, 0, 0))
        draw.text((w + pad + 32, y - 7), f"{v:g}", fill=(0, 0, 0), font=_font(13))
    out.save(path)


def convergence_chart(history: list[float], path: Path, title: str = "objective") -> Path:
    """A PNG line chart of the objective per iteration."""
    from PIL import Image, ImageDraw

    W, H, m = 640, 360, 84
    img = Image.new("RGB", (W, H), (255, 255, 255))
    d = ImageDraw.Draw(img)
    d.rectangle([m, 20, W - 20, H - m], outline=(0, 0, 0))
    d.text((m, 2), f"{title} per iteration", fill=(0, 0, 0), font=_font(14))
    ys = np.asarray(history, dtype=np.float64)
    if len(ys):
        lo, hi = float(ys.min()), float(ys.max())
        if hi - lo < 1e-12 * max(1.0, abs(hi)):
            lo, hi = lo - 0.5, hi + 0.5
        xs = np.arange(len(ys))
        px = m + (xs / max(len(ys) - 1, 1)) * (W - 20 - m)
        py = (H - m) - (ys - lo) / (hi - lo) * (H - m - 20)
        d.line(list(zip(px.tolist(), py.tolist(), strict=True)), fill=(20, 90, 200), width=2)
        for x, y in zip(px.tolist(), py.tolist(), strict=True):
            d.ellipse([x - 2, y - 2, x + 2, y + 2], fill=(20, 90, 200))
        d.text((4, 20), f"{hi:.4g}", fill=(0, 0, 0), font=_font(12))
        d.text((4, H - m - 12), f"{lo:.4g}", fill=(0, 0, 0), font=_font(12))
        d.text((m, H - m + 6), "0", fill=(0, 0, 0), font=_font(12))
        d.text((W - 40, H - m + 6), str(len(ys) - 1), fill=(0, 0, 0), font=_font(12))
    d.text((W // 2 - 30, H - 24), "iteration", fill=(0, 0, 0), font=_font(13))
    img.save(path)
    return path


def luminance_of_elements(model, solution) -> np.ndarray:
    return luminance(model.element_values(solution.radiosity) / np.pi)


# ------------------------------------------------------- the user's own meshes: Workbench and Cycles


def attribute_exposure_stops(bscene) -> float:
    """Exposure (stops) that maps the median luminance of the scene's ``Radiosity`` colour attributes
    to 0.18 (photographic mid grey); 0 without them."""
    values = []
    for ob in bscene.objects:
        attr = ob.data.color_attributes.get("Radiosity") if ob.type == "MESH" else None
        if attr is not None and len(attr.data):
            buf = np.empty(len(attr.data) * 4, dtype=np.float32)
            attr.data.foreach_get("color", buf)
            values.append(luminance(buf.reshape(-1, 4)[:, :3]))
    lum = np.concatenate(values) if values else np.zeros(0)
    lum = lum[lum > 0]
    return float(np.log2(0.18 / np.median(lum))) if len(lum) else 0.0


class _OwnMeshRender:
    """A render of the scene as the user has it (its own meshes, lights and materials, after Apply):
    ``engine`` 'BLENDER_WORKBENCH' shows the active colour attribute (``Radiosity``) flat, 'CYCLES' renders
    the design (CPU, ``samples``, no denoising). Every changed setting is restored on exit."""

    def __init__(self, bscene, model, engine: str, samples: int = 16):
        self.bscene, self.model, self.engine, self.samples = bscene, model, engine, samples

    def __enter__(self):
        s = self.bscene
        r, sh, vs = s.render, s.display.shading, s.view_settings
        self.saved = dict(
            engine=r.engine, res=(r.resolution_x, r.resolution_y, r.resolution_percentage), path=r.filepath,
            fmt=r.image_settings.file_format, light=sh.light, color_type=sh.color_type,
            view=vs.view_transform, look=vs.look, exposure=vs.exposure, camera=s.camera,
            stamps={k: getattr(r, k) for k in _stamp_flags(r)},
            cycles={k: getattr(s.cycles, k) for k in ("device", "samples", "use_denoising")} if hasattr(s, "cycles")
            else {},
        )
        for k in self.saved["stamps"]:
            setattr(r, k, False)
        r.engine = self.engine
        r.resolution_x, r.resolution_y = RESOLUTION
        r.resolution_percentage = 100
        r.image_settings.file_format = "PNG"
        vs.view_transform, vs.look = "Standard", "None"
        vs.exposure = attribute_exposure_stops(s)
        if self.engine == "CYCLES":
            s.cycles.device, s.cycles.samples, s.cycles.use_denoising = "CPU", int(self.samples), False
        else:
            sh.light, sh.color_type = "FLAT", "VERTEX"  # the active colour attribute, unshaded
        self.camera = _camera_if_none(s, self.model)
        return self

    render = _RenderSetup.render

    def __exit__(self, *exc):
        s, saved = self.bscene, self.saved
        _remove_camera(self.camera)
        r, sh, vs = s.render, s.display.shading, s.view_settings
        r.engine = saved["engine"]
        r.resolution_x, r.resolution_y, r.resolution_percentage = saved["res"]
        r.filepath, r.image_settings.file_format = saved["path"], saved["fmt"]
        sh.light, sh.color_type = saved["light"], saved["color_type"]
        vs.view_transform, vs.look, vs.exposure = saved["view"], saved["look"], saved["exposure"]
        s.camera = saved["camera"]
        for k, v in saved["stamps"].items():
            setattr(r, k, v)
        for k, v in saved["cycles"].items():
            setattr(s.cycles, k, v)
        return False


def render_own_meshes(bscene, model, path: Path) -> Path:
    """What the user got, Workbench, written to ``path`` (the caller's temporary name for it): the scene's
    own meshes with their active colour attribute (``Radiosity`` unless the bake chose another), or, when
    the run made bake copies, the bake copies in their place (restored afterwards)."""
    from . import bake_copy

    copies = bake_copy.bake_copies()
    in_use = {c.name: (c.hide_render, c.hide_viewport) for c in copies}
    originals = {c[bake_copy.BAKE_TAG]: bpy.data.objects.get(c[bake_copy.BAKE_TAG]) for c in copies}
    saved = {n: (o.hide_render, o.hide_viewport) for n, o in originals.items() if o is not None}
    try:
        if copies:
            bake_copy.use_bake_copies(True)
        with _OwnMeshRender(bscene, model, "BLENDER_WORKBENCH") as setup:
            setup.render(path)
    finally:
        for c in copies:
            c.hide_render, c.hide_viewport = in_use[c.name]
        for n, (r, v) in saved.items():
            originals[n].hide_render, originals[n].hide_viewport = r, v
    return path


def render_cycles(bscene, model, path: Path, samples: int) -> Path:
    """A Cycles render (CPU, ``samples`` samples) of the scene as it is, e.g. after Apply, written to
    ``path`` (the caller's temporary name for it)."""
    with _OwnMeshRender(bscene, model, "CYCLES", samples) as setup:
        setup.render(path)
    return path


# ------------------------------------------------------------------- work planes (design.md §3)

def isolux_segments(values: np.ndarray, level: float) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """Marching squares on a grid of point values (ny, nx): the segments, in grid coordinates (x along a
    row, y along a column, points at integers), where the bilinear interpolant crosses ``level``."""
    v = np.asarray(values, dtype=np.float64)
    out = []
    if v.shape[0] < 2 or v.shape[1] < 2:
        return out
    a, b, c, d = v[:-1, :-1], v[:-1, 1:], v[1:, 1:], v[1:, :-1]  # corners: (x,y), (x+1,y), (x+1,y+1), (x,y+1)
    ys, xs = np.nonzero((np.minimum.reduce([a, b, c, d]) < level) & (np.maximum.reduce([a, b, c, d]) >= level))
    for y, x in zip(ys.tolist(), xs.tolist(), strict=True):
        corners = [(x, y, v[y, x]), (x + 1, y, v[y, x + 1]), (x + 1, y + 1, v[y + 1, x + 1]), (x, y + 1, v[y + 1, x])]
        hits = []
        for (x0, y0, v0), (x1, y1, v1) in zip(corners, corners[1:] + corners[:1], strict=True):
            if (v0 < level) != (v1 < level):
                t = (level - v0) / (v1 - v0)
                hits.append((x0 + t * (x1 - x0), y0 + t * (y1 - y0)))
        out.extend((hits[k], hits[k + 1]) for k in range(0, len(hits) - 1, 2))
    return out


def isolux_levels(lo: float, hi: float, count: int = 5) -> list[float]:
    """Round lux levels (1-2-5 steps) strictly between lo and hi, at most about ``count``."""
    if not hi > lo > -1 or hi <= 0:
        return []
    step = _nice((hi - lo) / count, up=True)
    first = math.floor(lo / step) * step + step
    return [float(v) for v in np.arange(first, hi, step) if lo < v < hi]


def work_plane_picture(row: dict, path: Path, title: str | None = None) -> Path:
    """A PNG of a work plane as lighting reports show it: each cell in false colour (linear, 0 to the
    largest value) with its lux written in it, isolux lines, and Ē, Emin, Emax, U0 with the EN 12464-1
    requirement of its preset beside them. ``row``: the report's ``work_planes[]`` entry."""
    from PIL import Image, ImageDraw

    lux = np.asarray(row["values_lx"], dtype=np.float64)  # (ny, nx), row 0 at the lowest Y
    ny, nx = lux.shape
    cell = int(np.clip(900 / max(nx, ny * 1.4), 14, 72))
    text_cells = cell >= 30
    margin, head, legend = 16, 92, 90
    w, h = margin * 2 + nx * cell + legend, head + ny * cell + margin * 2 + 18
    img = Image.new("RGB", (max(w, 560), h), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    top = lux.max() if lux.max() > 0 else 1.0
    rgb = false_colour(lux / top)
    srgb = (srgb_encode(rgb) * 255).astype(int)
    font = _font(max(9, min(14, cell // 3)))

    def px(gx: float, gy: float) -> tuple[float, float]:
        """Grid coordinates (cell centres at integers, y up) to pixels."""
        return margin + (gx + 0.5) * cell, head + (ny - 0.5 - gy) * cell

    for j in range(ny):
        for i in range(nx):
            x0, y0 = px(i - 0.5, j + 0.5)
            colour = tuple(int(c) for c in srgb[j, i])
            draw.rectangle([x0, y0, x0 + cell - 1, y0 + cell - 1], fill=colour, outline=(255, 255, 255))
            if text_cells:
                dark = sum(colour) < 330
                draw.text((x0 + cell / 2, y0 + cell / 2), f"{lux[j, i]:.0f}", fill=(255, 255, 255) if dark else
                          (0, 0, 0), font=font, anchor="mm")
    for level in isolux_levels(float(lux.min()), float(lux.max())):
        for p0, p1 in isolux_segments(lux, level):
            draw.line([px(*p0), px(*p1)], fill=(0, 0, 0), width=2)
        k = np.argmin(np.abs(lux - level))
        draw.text(px(k % nx, k // nx), f"{level:g}", fill=(0, 0, 0), font=_font(11), anchor="lb")
    # the colour bar, 0 to the largest value
    bar_x = margin * 2 + nx * cell
    for k in range(ny * cell):
        c = false_colour(np.array([1 - k / max(ny * cell - 1, 1)]))[0]
        c = srgb_encode(c)
        draw.line([(bar_x, head + k), (bar_x + 18, head + k)], fill=tuple(int(v) for v in c * 255))
    draw.text((bar_x + 22, head), f"{top:.0f} lx", fill=(0, 0, 0), font=_font(12))
    draw.text((bar_x + 22, head + ny * cell - 14), "0 lx", fill=(0, 0, 0), font=_font(12))
    u0 = row.get("uniformity")
    draw.text((margin, 6), title or row.get("target", "work plane"), fill=(0, 0, 0), font=_font(16))
    # (ASCII only: Pillow's default font has no Ē, ≥ or ×)
    draw.text((margin, 28), f"E avg {row['avg']:.0f} lx   E min {row['min']:.0f} lx   E max {row['max']:.0f} lx   "
              f"U0 {'-' if u0 is None else f'{u0:.2f}'}   ({nx} x {ny} points, {row['spacing']:.2f} m)",
              fill=(0, 0, 0), font=_font(14))
    need = row.get("preset")
    if need is not None:
        draw.text((margin, 50), f"{need['reference']} {need['task']}: E avg >= {need['illuminance_lx']:g} lx, "
                  f"U0 >= {need['uniformity']:g}: {'met' if need['met'] else 'NOT met'}",
                  fill=(0, 120, 0) if need["met"] else (180, 0, 0), font=_font(14))
    draw.text((margin, h - margin - 12), "x to the right, y up; cells: lux at their centres; lines: isolux",
              fill=(90, 90, 90), font=_font(11))
    img.save(path)
    return path
