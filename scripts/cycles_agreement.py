"""Check an optimized .blend's predicted colours against a Cycles bake, object by object.

    python scripts/cycles_agreement.py OUT.blend [--samples 64]

OUT.blend is what the CLI writes with ``--out`` (or the panel's file after Apply): its meshes carry the
``Radiosity`` colours the engine predicted, on each object's bake copy (``NAME Bake``) where the run
made one. The script renders the bake copies in place of their originals (as the panel's switch
does; every other object stays as the file has it, so its shadows and reflections count), bakes
Cycles' DIFFUSE pass (direct, indirect and colour: outgoing diffuse radiance, what ``Radiosity``
stores) to a scratch attribute with converged light paths (64 bounces, no clamping), and prints per
object the mean corner luminance predicted / baked − 1. The file is read, never written.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import bpy

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "blender_tests" / "addon"))  # the project's Cycles bake helpers

import cycles_bake  # noqa: E402

from radioptimization_addon.blender import color_attributes  # noqa: E402
from radioptimization_addon.blender.bake_copy import BAKE_TAG, bake_copies, use_bake_copies  # noqa: E402
from radioptimization_addon.engine.photometry import luminance  # noqa: E402


def predicted_meshes(scene) -> list:
    """The meshes that hold the prediction: each object's bake copy if it has one, else the object, of
    those with a ``Radiosity`` attribute."""
    copy_of = {c[BAKE_TAG]: c for c in bake_copies()}
    shown = (copy_of.get(o.name, o) for o in scene.objects if o.type == "MESH" and BAKE_TAG not in o)
    return [o for o in shown if o.data.color_attributes.get(color_attributes.ATTRIBUTE) is not None]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("blend")
    ap.add_argument("--samples", type=int, default=64)
    args = ap.parse_args(argv)
    bpy.ops.wm.open_mainfile(filepath=args.blend, load_ui=False, use_scripts=False)
    scene = bpy.context.scene
    meshes = predicted_meshes(scene)
    if not meshes:
        print(f"{args.blend}: no mesh carries '{color_attributes.ATTRIBUTE}' colours", file=sys.stderr)
        return 2
    use_bake_copies(True)
    for o in meshes:  # the bake operator takes selectable, visible objects
        o.hide_viewport = o.hide_select = False
        o.hide_set(False)
    predicted = {o.name: color_attributes.read_corner_colors(o.data) for o in meshes}
    cycles_bake.configure_bounces()
    t0 = time.perf_counter()
    baked = cycles_bake.bake_diffuse(meshes, samples=args.samples)
    print(f"{args.blend}: Cycles DIFFUSE bake of {len(meshes)} meshes, {args.samples} samples, "
          f"{time.perf_counter() - t0:.1f} s; mean corner luminance predicted / baked − 1:")
    worst = 0.0
    for o in meshes:
        p, b = luminance(predicted[o.name]).mean(), luminance(baked[o.name]).mean()
        error = p / b - 1.0 if b > 0 else float("inf")
        worst = max(worst, abs(error))
        print(f"  {o.name:24s} {error:+.3f}   ({len(predicted[o.name])} corners)")
    print(f"  largest |error| {worst:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
