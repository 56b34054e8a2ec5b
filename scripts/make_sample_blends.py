"""Write the sample scenes to sample_blends/: each a .blend with a spec JSON beside it.

    python scripts/make_sample_blends.py            (with the bpy module)

1. conference_room: the paper's colour-plate room: table, chairs, a TV, ceiling lamps and spots.
2. open_office: an open-plan office with desks and rows of ceiling lamps.
3. cornell_box: the Cornell box with its classic dimensions and reflectances.

Built with the bpy data API only (no operators but the final save), deterministic. Materials are
Diffuse BSDFs so a material's colour is exactly its albedo. The add-on's per-object roles and scene
goals are filled from the spec too, so each scene optimizes out of the box from the panel.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import bpy
from mathutils import Vector

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "sample_blends"


def reset():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    world = bpy.data.worlds.new("Black")
    world.color = (0.0, 0.0, 0.0)
    scene.world = world
    return scene


def material(name, color, emission=None):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    if emission is None:
        sh = nt.nodes.new("ShaderNodeBsdfDiffuse")
        sh.inputs["Color"].default_value = (*color, 1.0)
        mat.diffuse_color = (*color, 1.0)
    else:
        sh = nt.nodes.new("ShaderNodeEmission")
        sh.inputs["Color"].default_value = (*color, 1.0)
        sh.inputs["Strength"].default_value = emission
    nt.links.new(sh.outputs[0], out.inputs["Surface"])
    return mat


def mesh_object(name, verts, faces, mat, collection=None):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(v) for v in verts], [], [tuple(f) for f in faces])
    me.update()
    me.materials.append(mat)
    ob = bpy.data.objects.new(name, me)
    (collection or bpy.context.scene.collection).objects.link(ob)
    return ob


def quad(name, corners, mat):
    return mesh_object(name, corners, [[0, 1, 2, 3]], mat)


def box(name, lo, hi, mat):
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    v = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0),
         (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)]
    f = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    return mesh_object(name, v, f, mat)


def room(size, mats: dict):
    """Floor, Ceiling and four walls as separate inward-facing quads (so each can be free)."""
    sx, sy, sz = size
    quad("Floor", [(0, 0, 0), (sx, 0, 0), (sx, sy, 0), (0, sy, 0)], mats["Floor"])
    quad("Ceiling", [(0, 0, sz), (0, sy, sz), (sx, sy, sz), (sx, 0, sz)], mats["Ceiling"])
    quad("South Wall", [(0, 0, 0), (0, 0, sz), (sx, 0, sz), (sx, 0, 0)], mats["South Wall"])
    quad("North Wall", [(0, sy, 0), (sx, sy, 0), (sx, sy, sz), (0, sy, sz)], mats["North Wall"])
    quad("West Wall", [(0, 0, 0), (0, sy, 0), (0, sy, sz), (0, 0, sz)], mats["West Wall"])
    quad("East Wall", [(sx, 0, 0), (sx, 0, sz), (sx, sy, sz), (sx, sy, 0)], mats["East Wall"])


def light(name, kind, location, power, direction=None, spot_size=1.0472, blend=0.3, size=0.5):
    data = bpy.data.lights.new(name, kind)
    data.energy = power
    data.shadow_soft_size = 0.0
    if kind == "SPOT":
        data.spot_size = spot_size
        data.spot_blend = blend
    if kind == "AREA":
        data.size = size
    ob = bpy.data.objects.new(name, data)
    ob.location = location
    if direction is not None:
        ob.rotation_euler = Vector((0, 0, -1)).rotation_difference(Vector(direction).normalized()).to_euler()
    bpy.context.scene.collection.objects.link(ob)
    return ob


def camera(location, target, lens=20):
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = lens
    cam.location = location
    cam.rotation_euler = (Vector(target) - Vector(location)).to_track_quat("-Z", "Y").to_euler()
    bpy.context.scene.collection.objects.link(cam)
    bpy.context.scene.camera = cam


def conference_room():
    grey = {n: material(n, c) for n, c in [
        ("Floor", (0.25, 0.2, 0.16)), ("Ceiling", (0.8, 0.8, 0.8)), ("South Wall", (0.6, 0.58, 0.52)),
        ("North Wall", (0.6, 0.58, 0.52)), ("West Wall", (0.55, 0.6, 0.62)), ("East Wall", (0.55, 0.6, 0.62))]}
    room((6.0, 4.5, 2.7), grey)
    wood = material("Wood", (0.35, 0.22, 0.12))
    box("Table", (1.5, 1.5, 0.70), (4.5, 2.9, 0.75), wood)
    fabric = material("Chair Fabric", (0.15, 0.2, 0.35))
    for i, x in enumerate((2.0, 3.0, 4.0)):
        box(f"Chair S{i + 1}", (x - 0.25, 0.85, 0.0), (x + 0.25, 1.3, 0.45), fabric)
        box(f"Chair N{i + 1}", (x - 0.25, 3.1, 0.0), (x + 0.25, 3.55, 0.45), fabric)
    box("TV", (2.3, 4.38, 1.0), (3.7, 4.48, 1.8), material("TV", (0.03, 0.03, 0.03)))
    for i, (x, y) in enumerate([(1.5, 1.3), (4.5, 1.3), (1.5, 3.2), (4.5, 3.2)]):
        light(f"Ceiling Lamp {i + 1}", "POINT", (x, y, 2.5), 4.0)
    light("Spot West", "SPOT", (0.4, 2.25, 2.5), 6.0, direction=(1.0, 0.0, -1.2))
    light("Spot East", "SPOT", (5.6, 2.25, 2.5), 6.0, direction=(-1.0, 0.0, -1.2))
    camera((0.3, 0.3, 2.2), (4.0, 3.2, 0.6))
    free = [{"object": f"Ceiling Lamp {i + 1}", "variable": "power", "min": 0, "max": 40} for i in range(4)]
    for s in ("Spot West", "Spot East"):
        free += [{"object": s, "variable": "power", "min": 0, "max": 40},
                 {"object": s, "variable": "direction"},
                 {"object": s, "variable": "exponent", "min": 1, "max": 60}]
    free += [{"object": w, "variable": "reflectance", "min": 0.2, "max": 0.85} for w in ("North Wall", "South Wall")]
    return {
        "version": 1,
        "settings": {"max_element_size": 0.3, "seed": 0},
        "free": free,
        "goals": [{"term": "power", "sense": "min", "weight": 1.0}, {"term": "clear", "sense": "max", "weight": 1.0}],
        # A small amount of light on the table (colour plate 3), and, as the paper found it needed (§5), caps
        # that keep the optimizer from buying brightness with hot spots: on the walls; a luminance ratio
        # (max / avg) on the table and floor, against a narrow spot's hot spot on them; and the paper's own
        # ceiling limit: the lamps hang 0.2 m below it, so a spot turned up (or one lamp driven far past the
        # scene's 4 W) makes a ceiling hot spot of 10⁵–10⁶ bril that outweighs the whole room in the
        # brightness mean. 5000 lx is about what the scene's 4 W lamps give right above them (4,100 lx).
        "constraints": [{"objects": ["Table"], "quantity": "illuminance", "stat": "avg", "op": ">=", "value": 150},
                        {"objects": ["North Wall", "South Wall", "West Wall", "East Wall"], "quantity": "illuminance",
                         "stat": "max", "op": "<=", "value": 600},
                        {"objects": ["Table", "Floor"], "quantity": "luminance", "stat": "ratio", "op": "<=",
                         "value": 5},
                        {"objects": ["Ceiling"], "quantity": "illuminance", "stat": "max", "op": "<=", "value": 5000}],
        "optimizer": {"max_iterations": 500},  # the default method: lbfgsb and paper starts, the best kept
    }


def open_office():
    mats = {n: material(n, c) for n, c in [
        ("Floor", (0.3, 0.3, 0.32)), ("Ceiling", (0.85, 0.85, 0.85)), ("South Wall", (0.7, 0.7, 0.68)),
        ("North Wall", (0.7, 0.7, 0.68)), ("West Wall", (0.7, 0.7, 0.68)), ("East Wall", (0.7, 0.7, 0.68))]}
    room((12.0, 8.0, 3.0), mats)
    desk = material("Desk", (0.6, 0.55, 0.45))
    desks = []
    for r, y in enumerate((2.0, 5.5)):
        for c, x in enumerate((2.5, 6.0, 9.5)):
            name = f"Desk {r + 1}{'ABC'[c]}"
            box(name, (x - 0.8, y - 0.4, 0.72), (x + 0.8, y + 0.4, 0.75), desk)
            desks.append(name)
    lamps = []
    for r, y in enumerate((2.0, 4.0, 6.0)):
        for c, x in enumerate((2.0, 4.7, 7.3, 10.0)):
            name = f"Lamp {r + 1}.{c + 1}"
            light(name, "POINT", (x, y, 2.8), 6.0)
            lamps.append(name)
    camera((0.4, 0.4, 2.6), (8.0, 6.0, 0.5), lens=18)
    return {
        "version": 1,
        "settings": {"max_element_size": 0.5, "seed": 0},
        "free": [{"object": n, "variable": "power", "min": 0, "max": 50} for n in lamps],
        "goals": [{"term": "power", "sense": "min", "weight": 1.0}],
        "constraints": [{"objects": desks, "quantity": "illuminance", "stat": "min", "op": ">=", "value": 300}],
        "optimizer": {"method": "lbfgsb", "max_iterations": 500},
    }


def cornell_box():
    # Classic Cornell box (mm -> m): 0.556 wide, 0.559 deep, 0.549 high; white 0.73, red and green walls,
    # the 0.13 × 0.105 m light just under the ceiling.
    white = material("White", (0.73, 0.73, 0.73))
    red = material("Red", (0.63, 0.065, 0.05))
    green = material("Green", (0.14, 0.45, 0.091))
    w, d, h = 0.556, 0.559, 0.549
    quad("Floor", [(0, 0, 0), (w, 0, 0), (w, d, 0), (0, d, 0)], white)
    quad("Ceiling", [(0, 0, h), (0, d, h), (w, d, h), (w, 0, h)], white)
    quad("Back Wall", [(0, d, 0), (w, d, 0), (w, d, h), (0, d, h)], white)
    quad("Left Wall", [(0, 0, 0), (0, d, 0), (0, d, h), (0, 0, h)], red)
    quad("Right Wall", [(w, 0, 0), (w, 0, h), (w, d, h), (w, d, 0)], green)
    cx, cy = w / 2, d / 2
    quad("Light", [(cx - 0.065, cy - 0.0525, h - 0.02), (cx - 0.065, cy + 0.0525, h - 0.02),
                   (cx + 0.065, cy + 0.0525, h - 0.02), (cx + 0.065, cy - 0.0525, h - 0.02)],
         material("Light", (1.0, 0.85, 0.6), emission=15.0))
    box("Short Block", (0.13, 0.065, 0.0), (0.29, 0.225, 0.165), white)
    box("Tall Block", (0.265, 0.295, 0.0), (0.43, 0.46, 0.33), white)
    camera((cx, -1.0, h / 2), (cx, cy, h / 2), lens=35)
    return {
        "version": 1,
        "settings": {"max_element_size": 0.04, "seed": 0},
        "free": [{"object": "Light", "variable": "power", "min": 0, "max": 100},
                 {"object": "Back Wall", "variable": "reflectance", "min": 0.2, "max": 0.9}],
        "goals": [{"term": "power", "sense": "min", "weight": 1.0}],
        "constraints": [{"objects": ["Floor"], "quantity": "illuminance", "stat": "avg", "op": ">=", "value": 200}],
        "optimizer": {"method": "lbfgsb", "max_iterations": 60},
    }


SAMPLES = {"conference_room": conference_room, "open_office": open_office, "cornell_box": cornell_box}


def store_spec_in_scene(spec: dict) -> None:
    """Fill the add-on's properties from the spec, so the scene optimizes out of the box in the panel."""
    sys.path.insert(0, str(ROOT))
    from radioptimization_addon.blender import problem_properties
    from radioptimization_addon.engine.spec import parse_spec

    problem_properties.ensure_registered()
    problem_properties.problem_to_scene(bpy.context.scene, parse_spec(spec))


def main(names=None):
    OUT.mkdir(exist_ok=True)
    for name in names or SAMPLES:
        reset()
        spec = SAMPLES[name]()
        store_spec_in_scene(spec)
        path = OUT / f"{name}.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=True)
        (OUT / f"{name}.json").write_text(json.dumps(spec, indent=2) + "\n")
        print(f"wrote {path.relative_to(ROOT)} and {name}.json")


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    main(argv or None)
