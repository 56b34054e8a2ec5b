"""A job: the user's setup gathered on the main thread, and its radiosity model.

- :func:`gather` (main thread): checks the setup, extracts the evaluated scene and maps the add-on's
  properties to the design problem (problem_properties.py); every user mistake raises
  :class:`InputError` with a message meant for ``self.report``.
- :func:`build_model` (any thread): the radiosity model, reused from the session's cache
  (session.py) while the geometry, materials and light placement are unchanged; :func:`remember` puts a
  solved model there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy
import numpy as np

from ..engine.errors import InputError, LimitError
from ..engine.meshing import estimate_elements
from ..engine.problem import DesignProblem, check_scene, with_beam_bounds
from ..engine.radiosity import RadiosityModel, Settings
from . import preferences
from .extract import COSN_PROPERTY, emission_strength_input, extract_scene
from .problem_properties import panel_words, problem_from_scene
from .session import SESSION, CachedModel, scene_key


@dataclass
class Job:
    """A user's problem, gathered on the main thread: engine scene, settings and design problem."""

    scene_name: str
    scene: object  # engine Scene
    settings: Settings
    problem: DesignProblem
    warnings: list[str] = field(default_factory=list)
    goal_rows: list[int] = field(default_factory=list)  # panel row of each of the problem's goals
    raw_strengths: dict = field(default_factory=dict)  # source name -> what Blender shows (live preview)

    @property
    def active_goal_rows(self) -> list[int]:
        """The panel row of each active goal: where its results (in ``problem.active_goals`` order) go."""
        return [self.goal_rows[k] for k in self.problem.active_goal_indices]

    def panel_words(self, text: str) -> str:
        """A message of the problem or the engine (JSON paths) in the panel's words (object, role, field)."""
        return panel_words(text, self.problem.free, self.goal_rows, self.problem.terms)


def gather(context, optimize: bool = False) -> Job:
    """Check the setup and extract the scene. Raises InputError (LimitError) with a user message."""
    bscene = context.scene
    # The extraction reads Object.radiopt.include and .surface_class itself.
    scene, warnings = extract_scene(context)
    if not scene.meshes:
        raise InputError("No mesh objects to light: the scene has no included, renderable mesh objects")
    has_emissive = any(m.is_emissive for m in scene.meshes)
    if not scene.lights and not has_emissive:
        suns = any(o.type == "LIGHT" and o.data.type == "SUN" for o in bscene.objects)
        raise InputError("No light sources: add a point, spot or area light or an emissive material"
                         + (" (sun lights are not modelled)" if suns else ""))
    problem, rows = problem_from_scene(bscene, scene)
    prefs = preferences.get(context)
    problem = problem.with_settings(max_elements=int(prefs.max_elements), threads=int(prefs.threads) or None)
    settings = problem.engine_settings()
    estimate = estimate_elements(scene, settings.max_element_size)
    if estimate > settings.max_elements:
        raise LimitError(
            f"The scene would need about {estimate:,} radiosity elements at Max Element Size "
            f"{settings.max_element_size:g} m, more than the Element Limit ({settings.max_elements:,}, "
            "add-on preferences): raise Max Element Size or the limit"
        )
    if optimize:
        if not problem.free:
            raise InputError("Nothing to optimize: give at least one object a role (Free Emitter, Free "
                             "Reflector or Spotlight)")
        if not problem.terms and not problem.active_goals:
            raise InputError("No design goals: set an objective weight above 0 or add (or enable) a goal")
    try:
        check_scene(problem, scene)
    except InputError as exc:
        raise InputError(f"Invalid setup: {panel_words(str(exc), problem.free, rows, problem.terms)}") from None
    return Job(bscene.name, with_beam_bounds(problem, scene), settings, problem, list(warnings), rows,
               raw_strengths(bscene, scene))


# ------------------------------------------------------------------------ Blender values of the sources


def raw_strengths(bscene, engine_scene) -> dict[str, float]:
    """Per source name, the Blender value its strength is proportional to (light power × 2^exposure,
    the cos^n flux, or the summed emission strength of an emissive mesh's materials)."""
    out = {}
    for lamp in engine_scene.lights:
        obj = bpy.data.objects.get(lamp.name)
        if obj is not None and obj.type == "LIGHT":
            out[lamp.name] = light_raw_strength(obj)
    for mesh in engine_scene.meshes:
        if mesh.is_emissive:
            obj = bpy.data.objects.get(mesh.name)
            if obj is not None:
                out[mesh.name] = emission_raw_strength(obj)
    return out


def light_raw_strength(obj) -> float:
    data = obj.data
    cosn = obj.get(COSN_PROPERTY) or data.get(COSN_PROPERTY)
    if data.type == "SPOT" and cosn is not None:
        return float(cosn["flux"])
    return float(data.energy) * 2.0 ** float(getattr(data, "exposure", 0.0))


def emission_raw_strength(obj) -> float:
    """The emission strength the extraction uses as the object's strength S (the largest among its
    materials)."""
    values = [float(sock.default_value) for slot in obj.material_slots
              if (sock := emission_strength_input(slot.material)) is not None]
    return max(values, default=0.0)


# ---------------------------------------------------------------------------------------- the model


def _source_strengths(model, scene) -> np.ndarray:
    """Source strengths of a (possibly reused) model for the lighting in ``scene``."""
    lights = {lamp.name: lamp for lamp in scene.lights}
    meshes = {m.name: m for m in scene.meshes}
    out = model.strengths().copy()
    for k, src in enumerate(model.sources):
        if src.name in lights:
            lamp = lights[src.name]
            out[k] = lamp.flux if src.kind == "spot" else lamp.power
        elif src.name in meshes:
            out[k] = meshes[src.name].emission_strength
    return out


def build_model(job: Job, progress=None) -> tuple[RadiosityModel, bool]:
    """The radiosity model of the job's scene: (model, reused). Source strengths are updated to the
    scene's current lighting. Safe to call from a worker thread."""
    key = scene_key(job.scene, job.settings)
    entry = SESSION.models.get(job.scene_name)
    if entry is not None and entry.key == key:
        model = entry.model
        model.settings.final_quality = job.settings.final_quality  # corner colours only: no rebuild
        for k, s in enumerate(_source_strengths(model, job.scene)):
            model.sources[k].strength = float(s)
        return model, True
    model = RadiosityModel(job.scene, job.settings, progress=progress)
    return model, False


def remember(job: Job, model, solution, influence=None) -> CachedModel:
    """Keep a solved model in the session's cache for the next job and the live preview."""
    entry = CachedModel(key=scene_key(job.scene, job.settings), model=model, solution=solution,
                        influence=influence, raw=dict(job.raw_strengths), strengths=model.strengths().copy())
    return SESSION.remember(job.scene_name, entry)
