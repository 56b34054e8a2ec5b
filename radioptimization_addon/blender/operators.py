"""Operators ``radiopt.*``: Compute Baseline, Optimize (modal, threaded), Cancel, Apply, Revert, goal list
editing, the viewport switch, and spec files (export the panel's problem, import one into it).

Long jobs run in a worker thread (``worker.Worker``) when invoked from the UI; the modal operator polls
its queue on a TIMER event, writes colours and status on the main thread and stops on ESC or Cancel,
keeping the best design so far. ``execute`` (scripts, background mode) runs the same job synchronously.
User mistakes (``InputError``) are reported with ``self.report``; only internal errors print a
traceback, to the console.
"""

from __future__ import annotations

import time

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ..engine import spec as spec_module
from ..engine.bake_mesh import bake_objects
from ..engine.errors import Cancelled, InputError
from ..engine.problem import TASK_PRESETS, check_scene
from ..engine.progress import StudyProgress, format_seconds
from ..engine.sensors import corner_light
from ..engine.study import StudyDriver
from . import apply as apply_module
from . import bake_copy, color_attributes, live_preview, stats, targets
from . import job as job_module
from .extract import extract_scene
from .problem_properties import panel_words, problem_from_scene, problem_to_scene
from .properties import TASK_PRESETS as TASK_PRESET_ITEMS
from .session import SESSION
from .worker import Worker


def _report_lines(op, level: str, lines, limit: int = 8) -> None:
    lines = list(lines)
    for line in lines[:limit]:
        op.report({level}, line)
    if len(lines) > limit:
        op.report({level}, f"... and {len(lines) - limit} more (see the console)")
        for line in lines[limit:]:
            print(f"Radioptimization: {line}")


# ============================================================================ job targets (worker side)


def _corner_colors(job, model, solution, report, state=None):
    """The colours to write (worker side): the corner sensors' values and, for bake copies, the bake
    meshes (engine numerics only; main-thread writes follow in write_radiosity)."""
    report("progress", stage="corner colours", fraction=0.0)
    corner = corner_light(model, solution, state=state,
                          progress=lambda f: report("progress", stage="corner colours", fraction=float(f)))
    bake = job.problem.bake
    baked = None
    if bake.mesh == "bake_copy":
        report("progress", stage="bake copies", fraction=0.0)
        baked = bake_objects(model, solution, bake.max_error, state=state)
    return corner, baked


def _baseline_target(job, want_preview: bool):
    def target(report, cancelled):
        t0 = time.perf_counter()
        model, reused = job_module.build_model(
            job, progress=lambda stage, f: report("progress", stage=stage, fraction=float(f)))
        driver = StudyDriver(job.problem, scene=job.scene, model=model)
        baseline = driver.solve_baseline()
        solution = driver.baseline_solution
        corner, baked = _corner_colors(job, model, solution, report)
        object_stats = stats.object_stats(model, solution)
        influence = None
        if want_preview:
            from ..engine.variables import InfluenceFactors

            influence = InfluenceFactors(model)
        return {"model": model, "solution": solution, "corner": corner, "baked": baked, "stats": object_stats,
                "achieved": baseline.goals, "influence": influence, "reused": reused,
                "goal_warnings": list(driver.warnings), "seconds": time.perf_counter() - t0}

    return target


def _optimize_target(job):
    def target(report, cancelled):
        t0 = time.perf_counter()
        model, reused = job_module.build_model(
            job, progress=lambda stage, f: report("progress", stage=stage, fraction=float(f)))
        report("progress", stage="setting up", fraction=1.0)
        driver = StudyDriver(job.problem, scene=job.scene, model=model)
        problem = driver.set_up()  # the same problem the headless CLI solves

        def on_iteration(info):
            """After every iteration: hand the state to the main thread (colours, status); stop when
            cancelled (the optimizer then returns the best design so far)."""
            ev = info.evaluation
            report("iteration", iteration=info.iteration, objective=float(info.objective),
                   violation=float(info.worst_violation), power=float(ev.terms.get("power", 0.0)),
                   stage=info.stage, search_done=info.search_done,
                   corner=model.corner_radiance(ev.solution), achieved=problem.goal_results(ev))
            if cancelled():
                raise Cancelled()

        # On a cancel the optimizer returns the best design so far (result.cancelled).
        result = driver.optimize(on_iteration)
        # the result's own model (its brightest sides recast: optimize/recast.py); the cache keeps the scene's
        model = driver.model
        # after a cancel the best design so far still gets its colours (no more progress messages)
        quiet = (lambda kind, **data: None) if cancelled() else report
        corner, baked = _corner_colors(job, model, result.solution, quiet, result.state)
        v = problem.variables
        before = {src.name: float(v.base_strengths[k]) for k, src in enumerate(model.sources)}
        return {"model": model, "result": result, "reused": reused, "power_only": v.power_only,
                "corner": corner, "baked": baked,
                "before": before, "goal_warnings": list(driver.warnings), "seconds": time.perf_counter() - t0}

    return target


# ================================================================================ main-thread helpers


def _status(context):
    return context.scene.radiopt.status


def _finish_baseline(op, context, job, out) -> None:
    bscene = context.scene
    props = bscene.radiopt
    model, solution = out["model"], out["solution"]
    notes = color_attributes.write_radiosity(model, solution, result_meshes=props.show_results_collection,
                                             corner=out["corner"], bake=job.problem.bake, baked=out["baked"])
    stats.store_stats(bscene, out["stats"])
    if out["achieved"]:
        stats.store_goal_results(bscene, job.active_goal_rows, out["achieved"])
    targets.show_work_planes(bscene, model, solution, job.problem.active_goals)
    entry = job_module.remember(job, model, solution, out["influence"])
    if out["influence"] is not None:
        live_preview.prepare(entry)
    st = props.status
    st.elements = model.elements.count
    st.seconds = out["seconds"]
    st.total_power = stats.total_power(model)
    st.iteration = 0
    st.objective = 0.0
    st.message = f"Baseline: {model.elements.count:,} elements in {out['seconds']:.2f} s" + (
        " (model reused)" if out["reused"] else "")
    if props.use_attribute_colors:
        color_attributes.show_attribute_colors()
    _report_lines(op, "WARNING", [job.panel_words(w) for w in job.warnings + model.warnings
                                  + out.get("goal_warnings", [])])
    _report_lines(op, "INFO", notes)
    op.report({"INFO"}, st.message)


# =============================================================================================== base


class _JobOperator:
    """Shared modal machinery: ``_make_job`` (main thread, may raise InputError), ``_target`` (worker),
    ``_on_message`` and ``_finish`` (main thread)."""

    _timer = None
    _worker: Worker | None = None
    _optimizing = False  # the job optimizes after its form factors (progress.py shares the bar)

    @classmethod
    def poll(cls, context):
        return context.scene is not None and not SESSION.running(context.scene.name_full)

    def _start(self, context, synchronous: bool):
        try:
            self._job = self._make_job(context)
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self._scene_name = context.scene.name_full
        self._worker = Worker(self._target(context), synchronous=synchronous)
        st = _status(context)
        st.running = True
        st.progress = 0.0
        st.message = self._start_message
        SESSION.preview_busy = True
        SESSION.workers[self._scene_name] = self._worker
        wm = context.window_manager
        if synchronous:
            try:
                self._worker.start()
                return self._process(context, final=True)
            finally:
                self._cleanup(context)
        wm.progress_begin(0.0, 1.0)
        self._worker.start()
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        self._status_bar(context, self._start_message)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        return self._start(context, synchronous=True)

    def invoke(self, context, event):
        return self._start(context, synchronous=bool(bpy.app.background))

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            self._worker.cancel()
            _status(context).message = "Cancelling..."
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        result = self._process(context, final=False)
        if result is not None:
            self._cleanup(context)
            return result
        return {"RUNNING_MODAL"}

    def cancel(self, context):  # Blender calls this when the operator is cancelled from outside
        if self._worker is not None:
            self._worker.cancel()
            if self._worker.thread is not None:
                self._worker.thread.join(timeout=30)
        self._cleanup(context)

    @property
    def _progress_tracker(self) -> StudyProgress:
        """The job's progress by measured work (engine/progress.py), made at its first report."""
        tracker = getattr(self, "_tracker", None)
        if tracker is None:
            options = self._job.problem.optimizer
            tracker = self._tracker = StudyProgress(options.max_iterations * options.multi_start,
                                                    optimizing=self._optimizing)
        return tracker

    def _status_bar(self, context, text):
        if bpy.app.background:
            return
        ws = getattr(context, "workspace", None)
        if ws is not None:
            ws.status_text_set(text)

    def _cleanup(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
            wm.progress_end()
            self._status_bar(context, None)
        SESSION.workers.pop(getattr(self, "_scene_name", None), None)
        SESSION.preview_busy = False
        bscene = bpy.data.scenes.get(getattr(self, "_scene_name", ""))
        if bscene is not None:
            bscene.radiopt.status.running = False

    def _process(self, context, final: bool):
        """Handle queued messages; return the operator's result once the job ended, else None."""
        messages = self._worker.drain()
        last_iteration = None
        for msg in messages:
            if msg.kind == "progress":
                self._progress(context, msg.data)
            elif msg.kind == "iteration":
                last_iteration = msg.data
                self._iteration_status(context, msg.data)
            elif msg.kind in ("done", "cancelled", "error"):
                if last_iteration is not None:
                    self._iteration_colors(context, last_iteration)
                return self._end(context, msg)
        if last_iteration is not None:
            self._iteration_colors(context, last_iteration)
        if final:  # synchronous run ended without a final message (should not happen)
            self.report({"ERROR"}, "The job ended without a result")
            return {"CANCELLED"}
        return None

    def _progress(self, context, data):
        st = _status(context)
        stage = data.get("stage", "")
        f = data.get("fraction", 0.0)
        state = self._progress_tracker.build(stage, f)
        st.progress, st.message = state.fraction, state.describe()
        if self._timer is not None:
            context.window_manager.progress_update(st.progress)
            self._status_bar(context, f"Radioptimization: {st.message} (Esc to cancel)")
        color_attributes.redraw_viewports()

    def _iteration_status(self, context, data):
        pass

    def _iteration_colors(self, context, data):
        pass

    def _end(self, context, msg):
        if msg.kind == "error":
            if msg.data.get("user"):
                msg.data["message"] = self._job.panel_words(msg.data["message"])
                self.report({"ERROR"}, msg.data["message"])
            else:
                print(msg.data.get("traceback", ""))
                self.report({"ERROR"}, f"Internal error: {msg.data['message']} (details in the console)")
            _status(context).message = msg.data["message"]
            return {"CANCELLED"}
        if msg.kind == "cancelled":
            _status(context).message = "Cancelled"
            self.report({"WARNING"}, "Cancelled before a result was available; the scene is unchanged")
            return {"CANCELLED"}
        self._finish(context, msg.data["result"])
        color_attributes.redraw_viewports()
        return {"FINISHED"}


# ============================================================================================ baseline


class RADIOPT_OT_compute_baseline(_JobOperator, bpy.types.Operator):
    """Solve the radiosity of the scene as it is and store it in the 'Radiosity' colour attribute"""

    bl_idname = "radiopt.compute_baseline"
    bl_label = "Compute Baseline"
    bl_options = {"REGISTER", "UNDO"}
    _start_message = "Computing baseline..."

    def _make_job(self, context):
        return job_module.gather(context, optimize=False)

    def _target(self, context):
        from . import preferences

        return _baseline_target(self._job, want_preview=bool(preferences.get(context).live_preview))

    def _finish(self, context, out):
        _finish_baseline(self, context, self._job, out)


# ============================================================================================ optimize


class RADIOPT_OT_optimize(_JobOperator, bpy.types.Operator):
    """Find the free variables that best meet the goals (Esc cancels and keeps the best design so far)"""

    bl_idname = "radiopt.optimize"
    bl_label = "Optimize"
    bl_options = {"REGISTER", "UNDO"}
    _start_message = "Optimizing..."
    _optimizing = True

    def _make_job(self, context):
        job = job_module.gather(context, optimize=True)
        self._targets = None
        return job

    def _target(self, context):
        return _optimize_target(self._job)

    def _iteration_status(self, context, data):
        bscene = context.scene
        st = bscene.radiopt.status
        st.iteration = data["iteration"]
        st.objective = data["objective"]
        st.violation = data["violation"]
        st.total_power = data["power"]
        state = self._progress_tracker.iteration(data["iteration"], data["objective"], data["violation"],
                                                 data.get("stage", ""), data.get("search_done"))
        st.progress = state.fraction
        left = "" if state.seconds_left is None else f", about {format_seconds(state.seconds_left)} left"
        stage = f" ({data['stage']})" if data.get("stage") else ""
        st.message = f"Iteration {data['iteration']}{stage}: objective {data['objective']:.5g}{left}"
        if data.get("achieved"):
            stats.store_goal_results(bscene, self._job.active_goal_rows, data["achieved"])
        if self._timer is not None:
            context.window_manager.progress_update(state.fraction)
            self._status_bar(context, f"Radioptimization: {st.message} (Esc to cancel)")

    def _iteration_colors(self, context, data):
        corner = data.get("corner")
        if not corner:
            return
        if self._targets is None:
            targets, _, _ = color_attributes.attribute_targets(corner, {k: len(v) for k, v in corner.items()})
            self._targets = sorted(targets)
        for name in self._targets:  # by name: the user may edit the scene while the job runs
            obj = bpy.data.objects.get(name)
            if obj is not None and obj.type == "MESH" and len(obj.data.loops) == len(corner[name]):
                color_attributes.write_corner_colors(obj.data, corner[name])
        color_attributes.redraw_viewports()

    def _finish(self, context, out):
        finish_optimization(self, context, self._job, out)


def finish_optimization(op, context, job, out) -> None:
    """Store an optimization's result in the scene (the design to apply, stats, goals, colours)."""
    bscene = context.scene
    props = bscene.radiopt
    model, result = out["model"], out["result"]
    solution = result.solution
    notes = color_attributes.write_radiosity(model, solution, result_meshes=props.show_results_collection,
                                             corner=out.get("corner"), state=result.state, bake=job.problem.bake,
                                             baked=out.get("baked"))
    stats.store_stats(bscene, stats.object_stats(model, solution))
    if job.problem.active_goals:
        stats.store_goal_results(bscene, job.active_goal_rows, result.goals)
    targets.show_work_planes(bscene, model, solution, job.problem.active_goals, result.state)
    apply_module.store_design(bscene, result.variables, apply_module.plan_for(result, out["before"],
                                                                              job.raw_strengths))
    st = props.status
    st.has_result = True
    st.iteration = int(result.iterations)
    st.objective = float(result.objective)
    st.converged = bool(result.converged)
    st.total_power = float(result.terms.get("power", 0.0))
    st.violation = 0.0 if result.feasible else max((g.violation for g in result.goals), default=0.0)
    st.elements = model.elements.count
    st.seconds = out["seconds"]
    st.message = ("Cancelled: best design so far" if result.cancelled else "Optimized") + \
        f" after {result.total_iterations} iterations, objective {st.objective:.5g}, {result.kept_start} kept"
    # The cached baseline stays valid for the live preview only when nothing but powers changed.
    entry = SESSION.cached(bscene)
    if entry is not None and not out["power_only"]:
        entry.stale = True
    if props.use_attribute_colors:
        color_attributes.show_attribute_colors()
    _report_lines(op, "WARNING", [job.panel_words(w) for w in job.warnings + model.warnings
                                  + out.get("goal_warnings", []) + list(result.warnings)])
    _report_lines(op, "INFO", notes)
    if result.unmet_goals:
        _report_lines(op, "WARNING", [f"Goal not met: {job.panel_words(line)}" for line in result.unmet_goals])
    op.report({"INFO"}, st.message + ". Apply writes the design into the scene.")


class RADIOPT_OT_cancel(bpy.types.Operator):
    """Stop the running job; an optimization keeps the best design so far"""

    bl_idname = "radiopt.cancel"
    bl_label = "Cancel"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and SESSION.running(context.scene.name_full)

    def execute(self, context):
        worker = SESSION.worker(context.scene.name_full)
        if worker is not None:
            worker.cancel()
            context.scene.radiopt.status.message = "Cancelling..."
        return {"FINISHED"}


# ======================================================================================= apply / revert


class RADIOPT_OT_apply(bpy.types.Operator):
    """Write the optimized design into the scene (light powers, spot aim and beam, emission, materials).
    Revert restores the values it replaces"""

    bl_idname = "radiopt.apply"
    bl_label = "Apply"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        # poll_message_set: the greyed-out button's tooltip, and the error a script's call raises.
        if context.scene is None:
            cls.poll_message_set("No scene")
            return False
        if SESSION.running(context.scene.name_full):
            cls.poll_message_set("A job is running on this scene: wait for it or cancel it")
            return False
        if not context.scene.radiopt.result_plan:
            cls.poll_message_set("No optimized design to apply: run Optimize first")
            return False
        return True

    def execute(self, context):
        bscene = context.scene
        if not bscene.radiopt.result_plan:
            self.report({"ERROR"}, "No optimized design to apply: run Optimize first")
            return {"CANCELLED"}
        notes, count = apply_module.apply_plan(bscene, apply_module.stored_plan(bscene))
        _report_lines(self, "WARNING", notes)
        bscene.radiopt.status.message = (f"Applied the design to {count} object(s); Revert restores the previous "
                                         "values" if count else "Nothing was applied (see the warnings)")
        self.report({"INFO"}, bscene.radiopt.status.message)
        return {"FINISHED"}


class RADIOPT_OT_revert(bpy.types.Operator):
    """Restore every value Apply changed, exactly as it was"""

    bl_idname = "radiopt.revert"
    bl_label = "Revert"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            cls.poll_message_set("No scene")
            return False
        if not context.scene.radiopt.backup:  # save_backup stores "" when nothing is left
            cls.poll_message_set("Nothing to revert: Apply has not changed this scene (or it was reverted)")
            return False
        return True

    def execute(self, context):
        bscene = context.scene
        steps = apply_module.load_backup(bscene)
        if not steps:
            self.report({"ERROR"}, "Nothing to revert: Apply has not changed this scene")
            return {"CANCELLED"}
        notes = apply_module.revert(steps)
        apply_module.save_backup(bscene, [])
        _report_lines(self, "WARNING", notes)
        bscene.radiopt.status.message = "Reverted to the values before Apply"
        self.report({"INFO"}, bscene.radiopt.status.message)
        return {"FINISHED"}


# ======================================================================================== goals list


def _selected_mesh_names(context) -> list[str]:
    return [o.name for o in context.selected_objects if o.type == "MESH" and color_attributes.RESULT_TAG not in o]


class RADIOPT_OT_goal_add(bpy.types.Operator):
    """Add a design goal (for the selected mesh objects)"""

    bl_idname = "radiopt.goal_add"
    bl_label = "Add Goal"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        props = context.scene.radiopt
        goal = props.goals.add()
        goal.objects = ", ".join(_selected_mesh_names(context))
        props.goal_index = len(props.goals) - 1
        return {"FINISHED"}


class RADIOPT_OT_goal_remove(bpy.types.Operator):
    """Remove the active design goal"""

    bl_idname = "radiopt.goal_remove"
    bl_label = "Remove Goal"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(default=-1, options={"SKIP_SAVE"})

    @classmethod
    def poll(cls, context):
        return context.scene is not None and len(context.scene.radiopt.goals) > 0

    def execute(self, context):
        props = context.scene.radiopt
        i = self.index if self.index >= 0 else props.goal_index
        if not 0 <= i < len(props.goals):
            self.report({"ERROR"}, "No goal selected")
            return {"CANCELLED"}
        props.goals.remove(i)
        props.goal_index = min(props.goal_index, len(props.goals) - 1)
        return {"FINISHED"}


class RADIOPT_OT_goal_from_selection(bpy.types.Operator):
    """Set the active goal's objects to the selected mesh objects"""

    bl_idname = "radiopt.goal_from_selection"
    bl_label = "From Selection"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        props = context.scene.radiopt if context.scene else None
        return props is not None and 0 <= props.goal_index < len(props.goals)

    def execute(self, context):
        names = _selected_mesh_names(context)
        if not names:
            self.report({"ERROR"}, "Select the mesh objects the goal is about")
            return {"CANCELLED"}
        props = context.scene.radiopt
        props.goals[props.goal_index].objects = ", ".join(names)
        return {"FINISHED"}


class RADIOPT_OT_goal_use_selected_faces(bpy.types.Operator):
    """Target the faces selected in Edit Mode: store them as a boolean face attribute of the mesh and make
    the active goal target that attribute"""

    bl_idname = "radiopt.goal_use_selected_faces"
    bl_label = "Use Selected Faces"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        props = context.scene.radiopt if context.scene else None
        return (props is not None and 0 <= props.goal_index < len(props.goals) and context.mode == "EDIT_MESH"
                and context.edit_object is not None)

    def execute(self, context):
        props = context.scene.radiopt
        goal = props.goals[props.goal_index]
        name, count = targets.store_selected_faces(context.edit_object, goal)
        if count == 0:
            self.report({"WARNING"}, f"No face of '{context.edit_object.name}' is selected: the goal targets "
                                     "nothing until faces are selected and this is run again")
        goal.target_text = f"{context.edit_object.name} — {count} face{'s' if count != 1 else ''}"
        self.report({"INFO"}, f"Goal {props.goal_index + 1} targets {count} faces of "
                              f"'{context.edit_object.name}' (face attribute '{name}')")
        return {"FINISHED"}


class RADIOPT_OT_goal_add_preset(bpy.types.Operator):
    """Add the goal pair of an EN 12464-1 task (average illuminance ≥ Ē and uniformity U0 ≥ its value) on
    a work plane over the selected mesh objects (or the active goal's)"""

    bl_idname = "radiopt.goal_add_preset"
    bl_label = "Add Task Preset"
    bl_options = {"REGISTER", "UNDO"}
    bl_property = "preset"

    preset: EnumProperty(name="Task", items=[p for p in TASK_PRESET_ITEMS if p[0] != "NONE"])
    height: FloatProperty(name="Height", default=0.8, min=0.0, unit="LENGTH",
                          description="Height of the work plane above the objects' highest upward face")

    def execute(self, context):
        props = context.scene.radiopt
        names = _selected_mesh_names(context)
        if not names and 0 <= props.goal_index < len(props.goals):
            names = props.goals[props.goal_index].object_names()
        if not names:
            self.report({"ERROR"}, "Select the objects the work plane lies over (e.g. the floor or a desk)")
            return {"CANCELLED"}
        first = len(props.goals)
        for stat, value in (("avg", TASK_PRESETS[self.preset].illuminance_lx),
                            ("uniformity", TASK_PRESETS[self.preset].uniformity)):
            goal = props.goals.add()
            goal.objects = ", ".join(names)
            goal.quantity, goal.stat, goal.op, goal.value = "illuminance", stat, ">=", value
            goal.target = "WORK_PLANE"
            goal.plane_height = self.height
            goal.preset = self.preset
        props.goal_index = first
        self.report({"INFO"}, TASK_PRESETS[self.preset].requirement())
        return {"FINISHED"}


class RADIOPT_OT_show_work_planes(bpy.types.Operator):
    """Draw the work planes of the enabled goals in the viewport (helper objects that never render); their
    cells show the points' lux after Compute Baseline or Optimize"""

    bl_idname = "radiopt.show_work_planes"
    bl_label = "Show Work Planes"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        bscene = context.scene
        try:
            engine_scene, _ = extract_scene(context)
            problem, _ = problem_from_scene(bscene, engine_scene)
            check_scene(problem, engine_scene)
            shown = targets.show_plane_grids(bscene, engine_scene, problem.active_goals)
        except InputError as exc:
            self.report({"ERROR"}, panel_words(str(exc), []))
            return {"CANCELLED"}
        self.report({"INFO"}, f"{len(shown)} work plane{'s' if len(shown) != 1 else ''} shown")
        return {"FINISHED"}


# ============================================================================================ display


class RADIOPT_OT_show_colors(bpy.types.Operator):
    """Show the 'Radiosity' colours: Solid shading with attribute colours in every 3D viewport"""

    bl_idname = "radiopt.show_colors"
    bl_label = "Show Radiosity Colours"
    bl_options = {"REGISTER"}

    def execute(self, context):
        color_attributes.show_attribute_colors()
        return {"FINISHED"}


class RADIOPT_OT_clear_results(bpy.types.Operator):
    """Remove the 'Radiosity' and 'Lighting' attributes, bake copies, result meshes and the cached model"""

    bl_idname = "radiopt.clear_results"
    bl_label = "Clear Results"
    bl_options = {"REGISTER", "UNDO"}

    keep_attributes: BoolProperty(default=False, options={"SKIP_SAVE"})

    def execute(self, context):
        if not self.keep_attributes:
            color_attributes.clear_radiosity(context.scene.objects)
            bake_copy.remove_bake_copies()
        color_attributes.remove_result_meshes()
        SESSION.forget(context.scene)
        for obj in context.scene.objects:
            obj.radiopt.has_stats = False
        return {"FINISHED"}


class RADIOPT_OT_use_bake_copies(bpy.types.Operator):
    """Swap which is rendered: the bake copies ('NAME Bake') or their original objects"""

    bl_idname = "radiopt.use_bake_copies"
    bl_label = "Swap Bake Copies"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if not bake_copy.bake_copies():
            cls.poll_message_set("No bake copies: set Bake Mesh to Bake Copy and compute")
            return False
        return True

    def execute(self, context):
        use = not bake_copy.copies_in_use()
        count = bake_copy.use_bake_copies(use)
        self.report({"INFO"}, f"{count} bake cop{'y' if count == 1 else 'ies'} "
                              + ("rendered instead of the originals" if use else "hidden: the originals render"))
        return {"FINISHED"}


# ============================================================================================ spec files


class RADIOPT_OT_export_spec(bpy.types.Operator):
    """Save the panel's design problem as a spec file (JSON, version 1) for headless runs"""

    bl_idname = "radiopt.export_spec"
    bl_label = "Export Spec"
    bl_options = {"REGISTER"}

    filepath: StringProperty(subtype="FILE_PATH", default="radioptimization_spec.json")
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        try:
            scene, _ = extract_scene(context)
            problem, _ = problem_from_scene(context.scene, scene)
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        path = bpy.path.abspath(self.filepath)
        try:
            with open(path, "w", encoding="utf-8") as f:
                f.write(spec_module.dumps(problem))
        except OSError as exc:
            self.report({"ERROR"}, f"{path}: cannot write ({exc.strerror})")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Spec written to {path}")
        return {"FINISHED"}


class RADIOPT_OT_import_spec(bpy.types.Operator):
    """Fill the panel (roles, bounds, objective, goals, settings) from a spec file (JSON, version 1)"""

    bl_idname = "radiopt.import_spec"
    bl_label = "Import Spec"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(subtype="FILE_PATH")
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        path = bpy.path.abspath(self.filepath)
        try:
            problem = spec_module.load_spec(path)
            scene, _ = extract_scene(context)
            check_scene(problem, scene)
            problem_to_scene(context.scene, problem)
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Spec read from {path}")
        return {"FINISHED"}


CLASSES = (
    RADIOPT_OT_export_spec,
    RADIOPT_OT_import_spec,
    RADIOPT_OT_compute_baseline,
    RADIOPT_OT_optimize,
    RADIOPT_OT_cancel,
    RADIOPT_OT_apply,
    RADIOPT_OT_use_bake_copies,
    RADIOPT_OT_revert,
    RADIOPT_OT_goal_add,
    RADIOPT_OT_goal_remove,
    RADIOPT_OT_goal_from_selection,
    RADIOPT_OT_goal_use_selected_faces,
    RADIOPT_OT_goal_add_preset,
    RADIOPT_OT_show_work_planes,
    RADIOPT_OT_show_colors,
    RADIOPT_OT_clear_results,
)
