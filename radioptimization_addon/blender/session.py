"""What the add-on keeps in memory while Blender runs (never in the .blend), in one object, ``SESSION``:

- ``models``: per scene, the radiosity model of the last job with its baseline solution and what the
  live preview needs, reused while the geometry, materials and light placement are unchanged;
- ``workers``: per scene, the running job's worker (one job per scene);
- ``preview_busy``: set while a job writes the colours itself, so the live preview stays out of its way.

``scene_key`` hashes everything a model depends on except source strengths.
"""

from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass, field

import numpy as np

from ..engine.radiosity import RadiosityModel, Settings


@dataclass
class CachedModel:
    key: str
    model: RadiosityModel
    solution: object = None
    influence: object = None
    raw: dict = field(default_factory=dict)  # raw_strengths at the time ``solution`` was computed
    strengths: np.ndarray | None = None  # model source strengths for ``solution``
    colors: list = field(default_factory=list)  # names of the objects the live preview writes to
    stale: bool = False
    basis: object = None  # live_preview.Basis
    last_raw: dict = field(default_factory=dict)


class Session:
    def __init__(self):
        self.models: dict[str, CachedModel] = {}
        self.workers: dict[str, object] = {}  # scene name -> worker.Worker
        self.preview_busy = False
        self._lock = threading.Lock()

    # ---- model cache ----
    def cached(self, bscene) -> CachedModel | None:
        return self.models.get(bscene.name_full)

    def remember(self, scene_name: str, entry: CachedModel) -> CachedModel:
        with self._lock:
            self.models[scene_name] = entry
        return entry

    def forget(self, bscene=None) -> None:
        with self._lock:
            if bscene is None:
                self.models.clear()
            else:
                self.models.pop(bscene.name_full, None)

    # ---- running jobs ----
    def running(self, scene_name: str) -> bool:
        return scene_name in self.workers

    def worker(self, scene_name: str):
        return self.workers.get(scene_name)


SESSION = Session()


def scene_key(scene, settings: Settings) -> str:
    """Hash of everything the model depends on except source strengths (light power, cos^n flux)."""
    h = hashlib.sha1()
    h.update(repr((settings.max_element_size, settings.rays_per_side, settings.direct_samples,
                   settings.area_samples, settings.seed, settings.refine_error)).encode())
    for m in scene.meshes:
        h.update(m.name.encode())
        for arr in (m.vertices, m.corner_vertex, m.triangles, m.reflectance, m.emission):
            h.update(np.ascontiguousarray(arr).tobytes())
        if m.corner_reflectance is not None:  # a texture's values at the corners (the colours written)
            h.update(np.ascontiguousarray(m.corner_reflectance).tobytes())
        h.update(m.surface_class.encode())
    for lamp in scene.lights:
        for k, v in sorted(vars(lamp).items()):
            if k in ("power", "flux"):
                continue
            h.update(f"{k}={v if isinstance(v, str) else np.asarray(v, dtype=float).tolist()!r};".encode())
    return h.hexdigest()
