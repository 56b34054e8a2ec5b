"""Optimize: in background mode it runs synchronously and reaches a known optimum; the worker thread
hands every iteration (with colours) to the main thread and stops cooperatively, keeping the best
design so far."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import addon_scenes as scenes  # noqa: E402
import bpy  # noqa: E402
import cycles_bake as cb  # noqa: E402

from radioptimization_addon.blender import (
    color_attributes,  # noqa: E402
    operators,  # noqa: E402
)
from radioptimization_addon.blender import job as job_module  # noqa: E402
from radioptimization_addon.blender.extract import extract_scene  # noqa: E402
from radioptimization_addon.blender.session import SESSION  # noqa: E402
from radioptimization_addon.blender.worker import Worker  # noqa: E402
from radioptimization_addon.engine.photometry import illuminance_lx  # noqa: E402
from radioptimization_addon.engine.radiosity import RadiosityModel, Settings  # noqa: E402

pytestmark = pytest.mark.bpy
addon = scenes.addon  # fixture
GOAL_LX = 300.0


def one_lamp_desk(scene, power=100.0):
    objs = scenes.build_room(cuts=4)
    lamp = cb.add_light("Lamp", "POINT", (1.4, 1.6, 2.2), power)
    lamp.radiopt.role = "EMITTER"
    lamp.radiopt.power_max = 5000.0
    scenes.add_goal(scene, ["Desk"], quantity="illuminance", stat="min", op=">=", value=GOAL_LX)
    scenes.only_power_objective(scene)
    return objs, lamp


def desk_with_a_free_spot(scene):
    """one_lamp_desk plus a spot with free direction and exponent, and brightness in the objective: a
    problem that takes many iterations."""
    objs, lamp = one_lamp_desk(scene)
    spot = cb.add_light("Spot", "SPOT", (0.6, 0.6, 2.3), 300.0, spot_size=np.radians(70))
    spot.rotation_euler = (np.radians(35), 0, np.radians(-45))
    spot.radiopt.role = "SPOT"
    spot.radiopt.spot_free_exponent = True
    scene.radiopt.objective.brightness_weight = 0.3
    return objs, lamp, spot


def least_power(scene, lamp):
    """The known optimum: radiosity is linear in the lamp's power, so the least power meeting
    min E ≥ 300 lx scales the current power by 300 / min E."""
    engine_scene, _ = extract_scene(bpy.context)
    p = scene.radiopt
    model = RadiosityModel(engine_scene, Settings(max_element_size=p.max_element_size, rays_per_side=p.rays_per_side,
                                                  seed=p.seed))
    sol = model.solve()
    desk = model.elements.object_mask(["Desk"]) & (model.primary >= 0)
    e_min = illuminance_lx(model.element_values(sol.irradiance))[desk].min()
    return lamp.data.energy * GOAL_LX / e_min


class _Reporter:
    def __init__(self):
        self.reports = []

    def report(self, level, message):
        self.reports.append((sorted(level)[0], message))


@pytest.mark.parametrize("method", ["lbfgsb", "slsqp", "paper"])
def test_known_optimum_in_background(addon, method):
    scene = addon
    objs, lamp = one_lamp_desk(scene)
    scene.radiopt.method = method
    optimum = least_power(scene, lamp)
    assert bpy.app.background
    assert bpy.ops.radiopt.optimize("INVOKE_DEFAULT") == {"FINISHED"}  # synchronous in background mode

    goal = scene.radiopt.goals[0]
    assert goal.has_result and goal.satisfied
    assert goal.achieved == pytest.approx(GOAL_LX, rel=0.01)  # met with equality within 1%
    plan = json.loads(scene.radiopt.result_plan)
    (light,) = plan["lights"]
    assert light["object"] == "Lamp" and light["kind"] == "point"
    assert light["strength"] == pytest.approx(optimum, rel=0.01)
    st = scene.radiopt.status
    assert st.has_result and not st.running and st.iteration >= 1
    assert st.total_power == pytest.approx(light["strength"], rel=1e-6)
    assert [(r.object, r.variable) for r in scene.radiopt.result] == [("Lamp", "power")]
    assert scene.radiopt.result[0].before == pytest.approx(100.0)
    assert lamp.data.energy == 100.0  # Optimize does not change the scene; Apply does

    # The colours shown are those of the optimized design: a baseline of the applied scene agrees.
    shown = {n: color_attributes.read_corner_colors(o.data) for n, o in objs.items()}
    assert bpy.ops.radiopt.apply() == {"FINISHED"}
    assert lamp.data.energy == pytest.approx(light["strength"], rel=1e-6)
    assert bpy.ops.radiopt.compute_baseline() == {"FINISHED"}
    for name, obj in objs.items():
        np.testing.assert_allclose(color_attributes.read_corner_colors(obj.data), shown[name], rtol=1e-4, atol=1e-7)
    assert scene.radiopt.goals[0].achieved == pytest.approx(goal.achieved, rel=1e-4)


def test_worker_thread_hands_iterations_to_the_main_thread(addon):
    scene = addon
    objs, lamp = one_lamp_desk(scene)
    job = job_module.gather(bpy.context, optimize=True)
    worker = Worker(operators._optimize_target(job))  # a real thread, as in the UI
    worker.start()
    worker.thread.join(timeout=60)
    assert not worker.alive
    messages = worker.drain()
    kinds = [m.kind for m in messages]
    assert kinds[-1] == "done" and "iteration" in kinds and "progress" in kinds
    iterations = [m.data for m in messages if m.kind == "iteration"]
    assert [d["iteration"] for d in iterations] == list(range(1, len(iterations) + 1))
    for d in iterations:
        assert set(d["corner"]) == set(objs) and len(d["achieved"]) == 1
        assert d["corner"]["Desk"].shape == (len(objs["Desk"].data.loops), 3)
    op = _Reporter()
    operators.finish_optimization(op, bpy.context, job, messages[-1].data["result"])
    assert scene.radiopt.status.has_result and scene.radiopt.goals[0].satisfied
    assert any("Optimized" in m for _, m in op.reports)
    kept = messages[-1].data["result"]["result"]  # the message says which start won
    assert f"{kept.kept_start} kept" in scene.radiopt.status.message
    assert kept.best_method.startswith(kept.start_methods[kept.best_start])


def test_cancel_keeps_the_best_design_so_far(addon):
    scene = addon
    desk_with_a_free_spot(scene)
    job = job_module.gather(bpy.context, optimize=True)
    worker = Worker(operators._optimize_target(job), synchronous=True)
    seen = []
    plain = worker.report

    def report(kind, **data):  # the user presses Esc after the third iteration
        if kind == "iteration":
            seen.append(data["objective"])
            if len(seen) == 3:
                worker.cancel()
        return plain(kind, **data)

    worker.report = report
    worker.start()
    messages = worker.drain()
    assert messages[-1].kind == "done" and len(seen) == 3
    result = messages[-1].data["result"]["result"]
    assert result.cancelled and result.iterations <= 3
    # the kept design is solved again from cold (the same in any process) at the model's tolerance: equal
    # to the tolerance its iterations were solved at (L-BFGS-B's first round: penalty.FORWARD_TOLERANCE_FACTOR
    # × the model's 1e-6), relative to the light, so to the objective's terms: the size of the objective at
    # the start, not of the kept objective, a difference of terms that nearly cancel (−0.02 against 0.33)
    from radioptimization_addon.engine.optimize.penalty import FORWARD_TOLERANCE_FACTOR

    tolerance = FORWARD_TOLERANCE_FACTOR * 1e-6
    assert result.objective <= min(seen) + tolerance * max(abs(v) for v in seen) or not result.feasible

    # A cancel while the model is built (form factors) ends without a result and changes nothing.
    worker = Worker(operators._optimize_target(job), synchronous=True)
    SESSION.forget()
    worker.cancel()
    worker.start()
    assert [m.kind for m in worker.drain()] == ["cancelled"]


class _Event:
    def __init__(self, type_, value="PRESS"):
        self.type, self.value = type_, value


def test_modal_loop_with_a_worker_thread_and_escape(addon, monkeypatch):
    """The modal operator's event handling, driven by hand (background mode has no event loop): TIMER
    events drain the worker's queue, write status and colours each iteration; ESC cancels and the best
    design so far is kept."""
    scene = addon
    objs, _, _ = desk_with_a_free_spot(scene)
    scene.radiopt.max_iterations = 40

    plain = Worker.report

    def slow_report(self, kind, **data):  # leave the main thread time to see each iteration
        plain(self, kind, **data)
        if kind == "iteration":
            import time

            time.sleep(0.05)

    monkeypatch.setattr(Worker, "report", slow_report)

    class Modal(operators._JobOperator):
        _start_message = operators.RADIOPT_OT_optimize._start_message
        _make_job = operators.RADIOPT_OT_optimize._make_job
        _target = operators.RADIOPT_OT_optimize._target
        _iteration_status = operators.RADIOPT_OT_optimize._iteration_status
        _iteration_colors = operators.RADIOPT_OT_optimize._iteration_colors
        _finish = operators.RADIOPT_OT_optimize._finish

        def __init__(self):
            self.reports = []

        def report(self, level, message):
            self.reports.append(message)

    op = Modal()
    op._job = op._make_job(bpy.context)
    op._scene_name = scene.name_full
    op._worker = Worker(op._target(bpy.context))
    SESSION.workers[op._scene_name] = op._worker
    scene.radiopt.status.running = True
    op._worker.start()
    assert op.modal(bpy.context, _Event("MOUSEMOVE")) == {"PASS_THROUGH"}
    desk_before = color_attributes.read_corner_colors(objs["Desk"].data)
    result, iterations_seen, pressed = None, 0, False
    for _ in range(3000):
        result = op.modal(bpy.context, _Event("TIMER"))
        if scene.radiopt.status.iteration > 0 and not pressed:
            iterations_seen = scene.radiopt.status.iteration
            assert color_attributes.read_corner_colors(objs["Desk"].data) is not None  # colours of that iteration
            assert op.modal(bpy.context, _Event("ESC")) == {"RUNNING_MODAL"}
            pressed = True
        if result != {"RUNNING_MODAL"}:
            break
        op._worker.thread.join(timeout=0.01)
    assert result == {"FINISHED"} and pressed and iterations_seen >= 1
    st = scene.radiopt.status
    assert not st.running and st.has_result and "Cancelled" in st.message
    assert 1 <= st.iteration < scene.radiopt.max_iterations
    assert scene.name_full not in SESSION.workers
    assert desk_before is None or color_attributes.read_corner_colors(objs["Desk"].data) is not None
    plan = json.loads(scene.radiopt.result_plan)
    assert {e["object"] for e in plan["lights"]} == {"Lamp", "Spot"}
