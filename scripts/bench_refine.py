"""Light-mesh refinement rounds (settings.refine_error, engine/refine.py): what each round costs, against
building every round's light mesh in full (what a round cost before its rounds reused anything).

Scenes: ``spot`` (a 0.8 × 0.6 × 0.6 m box on a 6 m floor under a 60° Blender spot: a sharp shadow, a
spot edge and contact edges) and ``living`` (scripts/bench_living_room.py's room). Prints, per light mesh
of the refinement, its elements, the estimated error of the worst object and the seconds of its build and
estimate; then the whole refinement's rays, wall and CPU seconds against full builds of the same light
meshes (the regions each round made, built from scratch with RadiosityModel(refine=...)).

    python scripts/bench_refine.py [--scene spot|living] [--refine-error 0.01] [--repeat 1]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from radioptimization_addon.engine import raycast, shapes  # noqa: E402
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings  # noqa: E402
from radioptimization_addon.engine.scene import Scene, SpotLight  # noqa: E402


def spot_box() -> Scene:
    floor = shapes.quad("Floor", [[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]], reflectance=0.5)
    box = shapes.box("Box", (-0.4, -0.3, 0.0), (0.4, 0.3, 0.6), reflectance=0.6)
    spot = SpotLight("Spot", [0.8, 0.5, 3.0], [-0.1, -0.1, -1.0], model="blender", power=1000.0,
                     spot_size=np.radians(60), spot_blend=0.1)
    return Scene(meshes=[floor, box], spot_lights=[spot])


class RayCount:
    """Counts the rays every RayCaster casts (closest-hit and occlusion queries) while installed."""

    def __init__(self):
        self.rays = 0
        self._saved = {}

    def __enter__(self):
        for name in ("intersect", "occluded"):
            original = self._saved[name] = getattr(raycast.RayCaster, name)

            def counting(caster, origins, *args, _original=original, **kwargs):
                self.rays += len(np.asarray(origins).reshape(-1, 3))
                return _original(caster, origins, *args, **kwargs)

            setattr(raycast.RayCaster, name, counting)
        return self

    def __exit__(self, *exc):
        for name, original in self._saved.items():
            setattr(raycast.RayCaster, name, original)


def refined_and_full(scene: Scene, settings: Settings):
    """The refined model with its rays, wall and CPU seconds; then the same for full builds of the first
    light mesh and of each round's."""
    meshes = []
    build = RadiosityModel.__init__

    def recording(model, *args, **kwargs):  # the regions of each round's light mesh
        if kwargs.get("direct_only"):
            meshes.append(kwargs["refine"])
        build(model, *args, **kwargs)

    RadiosityModel.__init__ = recording
    try:
        with RayCount() as count:
            t, c = time.perf_counter(), time.process_time()
            model = RadiosityModel(scene, settings)
            refined = (count.rays, time.perf_counter() - t, time.process_time() - c)
    finally:
        RadiosityModel.__init__ = build
    plain = Settings(**{**settings.__dict__, "refine_error": 0.0})
    full = []
    for regions in [None, *meshes]:
        with RayCount() as count:
            t, c = time.perf_counter(), time.process_time()
            built = RadiosityModel(scene, plain, refine=regions)
            full.append((built.elements.count, count.rays, time.perf_counter() - t, time.process_time() - c))
    return model, refined, full


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", choices=("spot", "living"), default="spot")
    ap.add_argument("--refine-error", type=float, default=0.01)
    ap.add_argument("--repeat", type=int, default=1, help="runs; the seconds printed are the best")
    args = ap.parse_args(argv)
    if args.scene == "living":
        from bench_living_room import living_room

        scene = living_room()
    else:
        scene = spot_box()
    settings = Settings(max_elements=10**6, refine_error=args.refine_error)
    runs = [refined_and_full(scene, settings) for _ in range(max(1, args.repeat))]
    model = runs[0][0]
    print(f"cores: {len(os.sched_getaffinity(0))}; {args.scene}, refine_error {args.refine_error:g}: "
          f"{model.refinement_rounds} rounds")
    for k, h in enumerate(model.refinement_history):
        print(f"  light mesh {k}: {h['elements']:,} elements, worst object's estimated error {100 * h['error']:.2f}%, "
              f"built in {h['build_seconds']:.1f} s, estimated in {h['estimate_seconds']:.1f} s")
    rays, wall, cpu = runs[0][1][0], min(r[1][1] for r in runs), min(r[1][2] for r in runs)
    full = runs[0][2]
    full_wall = min(sum(f[2] for f in r[2]) for r in runs)
    full_cpu = min(sum(f[3] for f in r[2]) for r in runs)
    print(f"  refinement: {rays / 1e6:.1f} M rays, {wall:.1f} s wall, {cpu:.1f} s CPU")
    print(f"  full builds of the same light meshes: {sum(f[1] for f in full) / 1e6:.1f} M rays, {full_wall:.1f} s "
          f"wall, {full_cpu:.1f} s CPU (" + ", ".join(f"{f[0]:,} elements {f[1] / 1e6:.1f} M rays" for f in full) + ")")


if __name__ == "__main__":
    main()
