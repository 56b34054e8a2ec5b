"""The engine computes with one BLAS thread whatever the process started with (engine/blas_threads.py):
OpenBLAS's rounding follows its thread count, and inside Blender numpy is loaded with a thread per core
before the add-on, so without the limit a study's design would depend on the machine."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

PROBE = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
from threadpoolctl import threadpool_info

def blas_threads():
    return max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")

from radioptimization_addon.blender.worker import Worker
from radioptimization_addon.engine import shapes
from radioptimization_addon.engine.scene import PointLight, Scene, SpotLight
from radioptimization_addon.engine.spec import parse_spec
from radioptimization_addon.engine.study import run_study

meshes = shapes.room_walls((3.0, 3.0, 2.5), 0.5)
meshes.append(shapes.rectangle("Desk", (1.5, 1.5, 0.75), (0.5, 0, 0), (0, 0.4, 0), (0.8, 0.4, 0.2)))
scene = Scene(meshes=meshes, point_lights=[PointLight("White", (1.5, 1.5, 2.3), 100.0)],
              spot_lights=[SpotLight("Spot", (0.4, 0.4, 2.4), (0.2, 0.2, -1.0), flux=20.0, exponent=8.0)])
design = parse_spec({"version": 1, "settings": {"max_element_size": 0.5, "rays_per_side": 16},
                     "free": [{"object": "White", "variable": "power"}, {"object": "Spot", "variable": "power"},
                              {"object": "Spot", "variable": "direction", "max": 30}],
                     "goals": [{"term": "power"}, {"term": "clear", "sense": "max"}],
                     "constraints": [{"objects": ["Desk"], "quantity": "illuminance", "stat": "min",
                                      "op": ">=", "value": 200}],
                     "optimizer": {"max_iterations": 20, "workers": 1}})
seen = {"before": blas_threads(), "build": set(), "optimize": set()}
study = run_study(scene, design, progress=lambda stage, f: seen["build"].add(blas_threads()),
                  on_iteration=lambda info: seen["optimize"].add(blas_threads()))
seen["after"] = blas_threads()
worker = Worker(lambda report, cancelled: blas_threads(), synchronous=True)  # the panel's job thread
worker.start()
seen["worker"] = worker.drain()[-1].data["result"]
seen["x"] = [float(v) for v in study.result.x]
print(json.dumps({k: sorted(v) if isinstance(v, set) else v for k, v in seen.items()}))
"""


def probe(blas_threads_at_start: int) -> dict:
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": str(blas_threads_at_start), "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", PROBE, str(root)], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_study_runs_on_one_blas_thread_and_restores_the_count():
    got = probe(2)
    if got["before"] != 2:  # OpenBLAS takes at most one thread per core
        pytest.skip(f"this numpy's BLAS does not take OPENBLAS_NUM_THREADS (it has {got['before']} threads)")
    assert got["build"] == [1], got  # the model's build and baseline (progress callbacks)
    assert got["optimize"] == [1], got  # every optimizer iteration
    assert got["worker"] == 1, got  # the panel's job thread
    assert got["after"] == 2, got  # the process's own setting is given back


def test_the_design_does_not_depend_on_the_blas_threads_the_process_started_with():
    one, two = probe(1), probe(2)
    assert one["x"] == two["x"]  # bit for bit
