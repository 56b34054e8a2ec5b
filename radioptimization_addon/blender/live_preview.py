"""Live preview (paper §4.3: influence factors allow near real-time lighting changes): while only light
powers change, the ``Radiosity`` colours are recombined from per-source contributions of the cached
baseline model instead of a new solve.

Radiosity is linear in the source strengths for fixed reflectances, so every object's corner colours
are ``Σ_k s_k · C_k`` with ``C_k`` the corner radiance of source k at unit strength (from the engine's
influence factors). A ``depsgraph_update_post`` handler notices changes to lights and materials and
schedules a throttled update (a timer; immediately in background mode). Moving a light, or changing
anything but powers, makes the preview stale until the next Compute Baseline.
"""

from __future__ import annotations

import time

import bpy
import numpy as np
from bpy.app.handlers import persistent

from . import color_attributes, preferences
from . import job as job_module
from .session import SESSION
from .stats import total_power

_pending: set[str] = set()
_timer_registered = False
_last_update = 0.0
last_update_ms = 0.0


class Basis:
    """Per-object corner radiance per unit strength of each source: ``corner[name]`` (K, corners, 3)."""

    def __init__(self, model, influence=None):
        self.names = [src.name for src in model.sources]
        k_count = len(model.sources)
        per_source = []
        if influence is not None and hasattr(influence, "radiosity"):
            for k in range(k_count):
                per_source.append(influence.radiosity(np.eye(k_count)[k]))
        else:
            for k in range(k_count):
                per_source.append(model.solve(strengths=np.eye(k_count)[k]).radiosity)
        interp = model.interpolation
        self.corner = {}
        for name, m in interp.items():
            stack = [m @ (model.element_values(b) / np.pi) for b in per_source]
            self.corner[name] = np.stack(stack) if stack else np.zeros((0, m.shape[0], 3))
        # float32 (K, corners, 4) with the alpha handled separately: the combination is then one
        # tensordot straight into the attribute's layout.
        self.rgba = {}
        for name, c in self.corner.items():
            a = np.zeros(c.shape[:2] + (4,), dtype=np.float32)
            a[..., :3] = c
            self.rgba[name] = a

    def colors(self, strengths: np.ndarray) -> dict[str, np.ndarray]:
        s = np.asarray(strengths, dtype=np.float32)
        out = {}
        for name, a in self.rgba.items():
            rgba = np.tensordot(s, a, axes=1)
            rgba[:, 3] = 1.0
            out[name] = rgba
        return out


def prepare(entry) -> None:
    """Attach the preview basis and the objects whose own meshes it writes to a cached baseline."""
    entry.basis = Basis(entry.model, entry.influence)
    counts = {name: c.shape[1] for name, c in entry.basis.corner.items()}
    targets, _, _ = color_attributes.attribute_targets(counts, counts)
    entry.colors = sorted(targets)  # object names: meshes are looked up at each update (undo-safe)
    entry.last_raw = dict(entry.raw)


def _lights_moved(entry, bscene) -> str | None:
    scale = float(bscene.unit_settings.scale_length or 1.0)
    for lamp in entry.model.scene.lights:
        obj = bpy.data.objects.get(lamp.name)
        if obj is None:
            return f"'{lamp.name}' was deleted"
        m = np.array(obj.matrix_world)
        pos = getattr(lamp, "position", None)
        if pos is not None and np.abs(m[:3, 3] * scale - pos).max() > 1e-5:
            return f"'{lamp.name}' moved"
        direction = getattr(lamp, "direction", None)
        if direction is not None:
            d = -m[:3, 2] / max(np.linalg.norm(m[:3, 2]), 1e-12)
            if np.abs(d - direction).max() > 1e-5:
                return f"'{lamp.name}' turned"
        if hasattr(obj.data, "color") and np.abs(np.array(obj.data.color[:3]) - lamp.color).max() > 1e-6 and \
                not getattr(obj.data, "use_temperature", False):
            return f"'{lamp.name}' changed colour"
    return None


def current_strengths(entry, bscene) -> tuple[np.ndarray, dict]:
    raw_now = job_module.raw_strengths(bscene, entry.model.scene)
    s = entry.strengths.copy()
    for k, name in enumerate(entry.basis.names):
        base = entry.raw.get(name)
        now = raw_now.get(name)
        if base is None or now is None:
            continue
        s[k] = entry.strengths[k] * (now / base) if base != 0 else now
    return s, raw_now


def update(bscene, force: bool = False) -> bool:
    """Recombine and write the colours of ``bscene`` if its light powers changed. Returns True when
    colours were written."""
    global last_update_ms
    entry = SESSION.cached(bscene)
    if entry is None or entry.stale or SESSION.preview_busy or getattr(entry, "basis", None) is None:
        return False
    t0 = time.perf_counter()
    why = _lights_moved(entry, bscene)
    if why:
        entry.stale = True
        bscene.radiopt.status.message = f"{why}: Compute Baseline again for the preview"
        return False
    strengths, raw_now = current_strengths(entry, bscene)
    if not force and raw_now == entry.last_raw:
        return False
    entry.last_raw = raw_now
    colors = entry.basis.colors(strengths)
    for name in entry.colors:
        obj = bpy.data.objects.get(name)
        if obj is None or obj.type != "MESH" or len(obj.data.loops) != len(colors[name]):
            continue  # deleted or remeshed since the baseline
        mesh = obj.data
        attr = color_attributes.ensure_attribute(mesh)
        attr.data.foreach_set("color", colors[name].reshape(-1))
        mesh.update_tag()
    bscene.radiopt.status.total_power = total_power(entry.model, strengths)
    last_update_ms = (time.perf_counter() - t0) * 1000.0
    return True


def _tick():
    global _timer_registered, _last_update
    _timer_registered = False
    for name in list(_pending):
        _pending.discard(name)
        bscene = bpy.data.scenes.get(name)
        if bscene is not None:
            if update(bscene):
                color_attributes.redraw_viewports()
    _last_update = time.perf_counter()
    return None


def _relevant(depsgraph) -> bool:
    for u in depsgraph.updates:
        idb = u.id
        if isinstance(idb, bpy.types.Light | bpy.types.Material | bpy.types.ShaderNodeTree):
            return True
        if isinstance(idb, bpy.types.Object) and idb.type == "LIGHT":
            return True
    return False


@persistent
def on_depsgraph_update(scene, depsgraph):
    global _timer_registered
    if SESSION.preview_busy or not SESSION.models:
        return
    entry = SESSION.cached(scene.original if hasattr(scene, "original") else scene)
    if entry is None or entry.stale or not _relevant(depsgraph):
        return
    prefs = preferences.get()
    if not prefs.live_preview:
        return
    if bpy.app.background:
        update(scene)
        return
    _pending.add(scene.name_full)
    if not _timer_registered:
        wait = max(0.0, prefs.live_interval - (time.perf_counter() - _last_update))
        bpy.app.timers.register(_tick, first_interval=max(wait, 0.001))
        _timer_registered = True


@persistent
def on_load(*_args):
    SESSION.forget()
    _pending.clear()


def register():
    if on_depsgraph_update not in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.append(on_depsgraph_update)
    if on_load not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(on_load)


def unregister():
    global _timer_registered
    for handlers, fn in ((bpy.app.handlers.depsgraph_update_post, on_depsgraph_update),
                         (bpy.app.handlers.load_post, on_load)):
        while fn in handlers:
            handlers.remove(fn)
    if _timer_registered and bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)
    _timer_registered = False
    _pending.clear()
    SESSION.forget()
