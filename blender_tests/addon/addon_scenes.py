"""Small scenes and fixtures shared by the add-on tests (test_addon_*.py).

Each test starts from factory settings with an empty scene and the add-on registered from the repo;
teardown unregisters it. Scenes are small (a 3 m room in 0.375 m faces) so a whole test file runs in
seconds; meshing uses ``max_element_size`` 0.5 and 64 rays per side unless a test needs more.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import bpy  # noqa: E402
import cycles_bake as cb  # noqa: E402

import radioptimization_addon  # noqa: E402
from radioptimization_addon.blender.session import SESSION  # noqa: E402

ROOM = (3.0, 3.0, 2.5)


@pytest.fixture
def addon():
    """Factory-empty scene (black world, Cycles CPU settings from cycles_bake), add-on registered."""
    cb.reset_scene()
    radioptimization_addon.register()
    scene = bpy.context.scene
    scene.radiopt.max_element_size = 0.5
    scene.radiopt.rays_per_side = 64
    yield scene
    SESSION.forget()
    radioptimization_addon.unregister()


def grid_quad(name, origin, u, v, cuts, material):
    """A planar quad origin + [0,1]·u + [0,1]·v in cuts × cuts faces (normal u × v)."""
    o, u, v = (np.asarray(x, float) for x in (origin, u, v))
    s = np.linspace(0, 1, cuts + 1)
    verts = [o + a * u + b * v for b in s for a in s]
    faces = [(j * (cuts + 1) + i, j * (cuts + 1) + i + 1, (j + 1) * (cuts + 1) + i + 1, (j + 1) * (cuts + 1) + i)
             for j in range(cuts) for i in range(cuts)]
    return cb.make_mesh_object(name, verts, faces, material)


def room_quads(size, cuts, material, west=None, east=None):
    """The six inward-facing grid quads Floor, Ceiling, South, North, West, East of a room
    [0, sx] × [0, sy] × [0, sz]; ``west``/``east`` override those walls' material."""
    sx, sy, sz = size
    return [
        grid_quad("Floor", (0, 0, 0), (sx, 0, 0), (0, sy, 0), cuts, material),
        grid_quad("Ceiling", (0, 0, sz), (0, sy, 0), (sx, 0, 0), cuts, material),
        grid_quad("South", (0, 0, 0), (0, 0, sz), (sx, 0, 0), cuts, material),
        grid_quad("North", (0, sy, 0), (sx, 0, 0), (0, 0, sz), cuts, material),
        grid_quad("West", (0, 0, 0), (0, sy, 0), (0, 0, sz), cuts, west or material),
        grid_quad("East", (sx, 0, 0), (0, 0, sz), (0, sy, 0), cuts, east or material),
    ]


def build_room(cuts=8, desk=True, wall_material=None):
    """A closed 3 × 3 × 2.5 m room (white diffuse, a red Principled west wall) and a 1 × 1 m desk top
    at 0.75 m. Returns {name: object}."""
    white = cb.diffuse_material("White", (0.7, 0.7, 0.7))
    red = wall_material or cb.principled_material("Red", (0.7, 0.15, 0.1), specular_ior_level=0.5)
    objs = room_quads(ROOM, cuts, white, west=red)
    if desk:
        objs.append(grid_quad("Desk", (1, 1, 0.75), (1, 0, 0), (0, 1, 0), 2, cb.diffuse_material("Wood", (0.5, 0.35,
                                                                                                          0.2))))
    return {o.name: o for o in objs}


def add_goal(scene, objects, quantity="illuminance", stat="min", op=">=", value=300.0):
    goal = scene.radiopt.goals.add()
    goal.objects = ", ".join(objects) if not isinstance(objects, str) else objects
    goal.quantity, goal.stat, goal.op, goal.value = quantity, stat, op, value
    return goal


def only_power_objective(scene):
    obj = scene.radiopt.objective
    for term in ("energy", "power", "brightness", "non_uniform", "peripheral", "clear", "pleasant", "private"):
        setattr(obj, f"{term}_weight", 0.0)
    obj.power_weight = 1.0
    obj.power_sense = "MIN"


configure_bounces = cb.configure_bounces
