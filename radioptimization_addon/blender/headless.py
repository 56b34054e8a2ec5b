"""The headless job behind ``scripts/radioptimize.py`` (design.md §3): open a .blend safely, read the
design problem from the add-on's properties merged with a spec file, run the study, write the results
into the scene, and save the output .blend, the report and pictures through temporary files.

Exit codes: 0 finished (constraints may be unmet: the report says so), 2 bad input (one line on stderr
naming the file, object or field), 1 internal error or interruption.

File safety (design.md §3) is :mod:`.output_files`: every output path is checked before the scene is
opened, outputs are written to temporary names and renamed into place together at the end, and an
interruption or failure removes them all; the final message says which happened. Messages go through
``one_line`` so a name read from the file can never split them.

Test hook: with ``RADIOPTIMIZE_TEST_PAUSE=STAGE`` in the environment (STAGE one of ``PAUSE_STAGES``) the
run prints ``radioptimize: test pause at STAGE`` on stderr when it reaches that stage and sleeps (up to
``PAUSE_SECONDS``, or until the file named by ``RADIOPTIMIZE_TEST_RESUME`` exists) so a test can send a
signal, or change the files, at a known moment. Unset, it costs one dict lookup.
"""

from __future__ import annotations

import os
import signal
import sys
import time
import traceback
from pathlib import Path

import bpy
import numpy as np

from ..engine import report as report_module
from ..engine.blas_threads import one_blas_thread
from ..engine.errors import InputError, one_line
from ..engine.perception import Perception
from ..engine.photometry import illuminance_lx
from ..engine.problem import DesignProblem, check_scene
from ..engine.progress import StudyProgress, format_seconds
from ..engine.sensors import corner_light
from ..engine.study import StudyDriver, object_table
from . import apply as apply_module
from . import color_attributes, output_files
from . import job as job_module
from .extract import extract_scene
from .invocation import EXIT_INTERNAL, EXIT_OK, ArgumentError, checked_files, input_path, parser, refuse
from .problem_properties import check_applicable, object_settings_to_scene, problem_from_scene

PAUSE_ENV, RESUME_ENV = "RADIOPTIMIZE_TEST_PAUSE", "RADIOPTIMIZE_TEST_RESUME"
PAUSE_STAGES, PAUSE_SECONDS = ("form_factors", "optimize", "writing"), 120


class Interrupted(Exception):
    pass


_paused: set[str] = set()


def test_pause(stage: str) -> None:
    """The test hook of the module docstring: pause once at ``stage`` if the environment asks for it."""
    if os.environ.get(PAUSE_ENV) != stage or stage in _paused:
        return
    _paused.add(stage)
    print(f"radioptimize: test pause at {stage}", file=sys.stderr, flush=True)
    deadline, resume = time.monotonic() + PAUSE_SECONDS, os.environ.get(RESUME_ENV)
    while time.monotonic() < deadline and not (resume and os.path.exists(resume)):
        time.sleep(0.05)


class Progress:
    """Progress lines on stderr: a percentage while form factors are computed, one line per iteration
    with the time left estimated from the convergence (engine/progress.py)."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.t0 = time.perf_counter()
        self._last = None  # (stage, percent) of the last line
        self.tracker = StudyProgress()

    def start(self, problem: DesignProblem, optimizing: bool) -> None:
        options = problem.optimizer
        self.tracker = StudyProgress(options.max_iterations * options.multi_start, optimizing=optimizing)

    def line(self, text: str) -> None:
        if not self.quiet:
            print(one_line(text, limit=10_000), file=sys.stderr, flush=True)

    def stage(self, stage: str, fraction: float) -> None:
        test_pause(stage)
        self.tracker.build(stage, fraction)
        pct = int(fraction * 100)
        if self.quiet or (stage, pct) == self._last or (pct % 10 and pct != 100):
            return
        self._last = (stage, pct)  # per stage: each stage's 100% is its own line
        self.line(f"{stage.replace('_', ' ')}: {pct:3d}%")

    def iteration(self, info) -> None:
        test_pause("optimize")
        state = self.tracker.iteration(info.iteration, info.objective, info.worst_violation, info.stage,
                                       info.search_done)
        left = "" if state.seconds_left is None else f"  about {format_seconds(state.seconds_left)} left"
        if info.stage:
            left = f"  search: {info.stage}{left}"
        self.line(f"iteration {info.iteration:4d}  objective {info.objective: .6g}  "
                  f"violation {info.worst_violation:.3g}  elapsed {time.perf_counter() - self.t0:.1f} s{left}")


def _open_input(path: Path) -> None:
    # Never run scripts embedded in the file.
    bpy.context.preferences.filepaths.use_scripts_auto_execute = False
    try:
        bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False, use_scripts=False)
    except RuntimeError as exc:
        raise InputError(f"{output_files.quoted_path(path)}: cannot be opened as a .blend file "
                         f"({str(exc).strip().splitlines()[-1]})") from None


def ensure_registered() -> None:
    """Register the add-on's properties and operators when it is not installed as an extension."""
    if not hasattr(bpy.types.Scene, "radiopt"):
        from .. import register

        register()


def _spec_over_objects(bscene, override: DesignProblem | None, spec_path: str | None) -> None:
    """The spec's objects' Include and Surface Class written into the opened scene before extraction
    (the input file itself is never saved)."""
    if override is None:
        return
    try:
        object_settings_to_scene(bscene, override.objects)
    except InputError as exc:
        raise InputError(f"{output_files.quoted_path(Path(spec_path).name)}: {exc}") from None


def _problem_for(bscene, engine_scene, spec_path: str | None, override: DesignProblem | None) -> DesignProblem:
    try:
        base, _ = problem_from_scene(bscene, engine_scene)
    except InputError as exc:
        raise InputError(f"the .blend's Radioptimization settings: {exc}") from None
    if override is None:
        return base
    try:  # paths in messages refer to the spec file's own lists
        check_scene(override, engine_scene)
        check_applicable(override)
    except InputError as exc:
        raise InputError(f"{Path(spec_path).name}: {exc}") from None
    return override.merged_over(base)


def run(argv: list[str]) -> int:
    """Run the CLI with ``argv`` (the options; inside Blender, what follows ``--``)."""
    try:
        args = parser().parse_args(argv)
    except ArgumentError as exc:
        return refuse(exc)
    progress = Progress(args.quiet)
    _Interruption.seen = False
    old_handlers = ({sig: signal.signal(sig, _raise_interrupted) for sig in (signal.SIGINT, signal.SIGTERM)}
                    if _main_thread() else {})
    outputs = None
    try:
        path = input_path(args, bpy.data.filepath)
        override, outputs = checked_files(args, path)
        with one_blas_thread():  # the job's results do not depend on the core count (blas_threads.py)
            return _run(args, progress, path, outputs, override)
    except InputError as exc:
        return refuse(exc)
    except (KeyboardInterrupt, Interrupted):
        print(f"radioptimize: interrupted; {_outcome(outputs)}", file=sys.stderr)
        return EXIT_INTERNAL
    except Exception:  # noqa: BLE001 - the contract: internal errors exit 1 with the traceback
        traceback.print_exc()
        print(f"radioptimize: internal error (traceback above); {_outcome(outputs)}", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        if outputs is not None:
            outputs.discard()
        for sig, handler in old_handlers.items():
            # After an interruption the process is ending: more signals must not interrupt its exit
            # (Blender's own atexit clean-up would print a KeyboardInterrupt traceback).
            signal.signal(sig, signal.SIG_IGN if _Interruption.seen else handler)


def _outcome(outputs) -> str:
    """What an interrupted or failed run leaves: all of its outputs, or none."""
    if outputs is not None and outputs.committed:
        return f"all {len(outputs.files)} outputs had been written completely" if outputs.files else "nothing to write"
    return "no output was written"


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


class _Interruption:
    seen = False


def _raise_interrupted(signum, frame):
    # The first SIGINT/SIGTERM stops the run; more of them (Ctrl-C pressed again) while it cleans up and
    # prints its message are ignored, so the cleanup finishes.
    if _Interruption.seen:
        return
    _Interruption.seen = True
    raise Interrupted()


def _run(args, progress: Progress, input_path: Path, outputs: output_files.OutputPlan,
         override: DesignProblem | None) -> int:
    t_start = time.perf_counter()
    if args.input:
        _open_input(input_path)
    out_path = Path(os.path.abspath(args.out)) if args.out else None

    ensure_registered()
    bscene = bpy.context.scene
    _spec_over_objects(bscene, override, args.spec)
    t0 = time.perf_counter()
    engine_scene, warnings = extract_scene(bpy.context)
    t_extract = time.perf_counter() - t0
    for w in warnings:
        progress.line(f"warning: {w}")
    if not engine_scene.meshes:
        raise InputError(f"{output_files.quoted_path(input_path.name)}: the scene has no renderable mesh objects")
    problem = _problem_for(bscene, engine_scene, args.spec, override)
    if args.images:  # a picture per work plane of the active goals, planned before any computation
        planes = len({g.work_plane for g in problem.active_goals if g.work_plane is not None})
        image_dir = Path(os.path.abspath(args.images))
        outputs.add_files("the --images picture", [image_dir / f"work_plane_{k}.png" for k in range(1, planes + 1)])
    before_raw = job_module.raw_strengths(bscene, engine_scene)
    progress.start(problem, optimizing=not args.solve_only)

    driver = StudyDriver(problem, scene=engine_scene, progress=progress.stage)
    driver.solve_baseline()
    for w in driver.warnings:  # about the goals, before the optimization starts
        progress.line(f"warning: {w}")
    study = driver.study(None if args.solve_only else driver.optimize(progress.iteration))
    model = study.model
    progress.line(f"{model.elements.count:,} elements, {model.rays_cast:,} rays; baseline objective "
                  f"{study.baseline.objective:.6g}, power {study.baseline.power_W:.4g} W")
    if study.result is not None:
        r = study.result
        progress.line(f"{r.method}: {r.iterations} iterations, objective {r.objective:.6g}, power "
                      f"{study.final.power_W:.4g} W, {r.reason}")
        for line in r.unmet_goals:
            progress.line(f"goal not met: {line}")

    # Results into the scene: the design (as the panel's Apply does), then the Radiosity colours.
    notes = []
    if study.result is not None:
        before = {src.name: float(s) for src, s in zip(model.sources, model.strengths(), strict=True)}
        plan = apply_module.plan_for(study.result, before, before_raw)
        apply_module.store_design(bscene, study.result.variables, plan)
        apply_notes, _ = apply_module.apply_plan(bscene, plan)
        notes += apply_notes
    t0 = time.perf_counter()
    state = study.result.state if study.result is not None else None
    corner = corner_light(model, study.final_solution, state=state,
                          progress=lambda f: progress.stage("corner_colours", f))
    t_corners = time.perf_counter() - t0
    t0 = time.perf_counter()
    bake_sizes: dict = {}
    notes += color_attributes.write_radiosity(model, study.final_solution, result_meshes=False, corner=corner,
                                              state=state, bake=study.design.bake, stats=bake_sizes,
                                              progress=lambda f: progress.stage("colour_attributes", f))
    t_bake = time.perf_counter() - t0
    progress.line(f"corner colours: {corner.sensors:,} sensors in {t_corners:.1f} s"
                  + (f"; bake copies of {len(bake_sizes)} objects in {t_bake:.1f} s" if bake_sizes else ""))
    for n in notes:
        progress.line(f"note: {n}")

    # Every output goes to its temporary name first; all are renamed into place together at the end.
    if out_path is not None:
        # A temporary name that does not exist yet: Blender's "save versions" has nothing to back up.
        bpy.ops.wm.save_as_mainfile(filepath=str(outputs.temp_for(out_path)), copy=True, compress=True)
        test_pause("writing")

    perception = Perception(model, problem.optimizer.adaptation)
    pictures = {}
    if args.images:
        pictures = _pictures(bscene, study, Path(os.path.abspath(args.images)), outputs)
        _backend_line(progress)
        test_pause("writing")
    report_path = None
    if args.report:
        report_path = Path(os.path.abspath(args.report))
        seconds = {"extract": t_extract, "form_factors": model.seconds.get("form_factors", 0.0)
                   + model.seconds.get("direct", 0.0) + model.seconds.get("meshing", 0.0),
                   "solve": study.seconds.get("solve", 0.0), "optimize": study.seconds.get("optimize", 0.0),
                   "corners": t_corners, "bake_copies": t_bake,
                   "total": time.perf_counter() - t_start}
        res = None
        if study.result is not None:
            r = study.result
            res = dict(study.final.as_dict(), iterations=int(r.iterations), converged=bool(r.converged),
                       method=r.method, history=[float(h) for h in r.history], reason=r.reason,
                       start=int(r.best_start), start_method=r.best_method, starts=int(r.starts),
                       feasible=bool(r.feasible), unmet_goals=list(r.unmet_goals),
                       # the model the result is reported on: sides recast (optimize/recast.py), 0 if none
                       recast_sides=int(len(model.recast_sides)), recast_rays=int(model.recast_rays))
        rep = report_module.build_report(
            input_name=input_path.name, blender_version=bpy.app.version_string, elements=model.elements.count,
            seconds=seconds, baseline=study.baseline.as_dict(), result=res,
            objects=object_table(model, study.final_solution, perception),
            variables=report_module.variable_rows(study.variables),
            constraints=report_module.goal_rows(study.final.goals, study.uniformity),
            lights=report_module.light_rows(study.luminaires),
            warnings=list(warnings) + study.warnings,
            work_planes=study.work_plane_rows(),
            extra={"bake": report_module.bake_section(study.design.bake, corner.sensors, bake_sizes),
                   "baseline_constraints": report_module.goal_rows(
                study.baseline.goals, lambda g: study.uniformity(g, baseline=True)), "seed": problem.seed,
                "baseline_work_planes": study.work_plane_rows(baseline=True)},
        )
        outputs.temp_for(report_path).write_text(report_module.dumps(rep), encoding="utf-8")
        html_path = report_path.with_suffix(".html")
        rel = {k: os.path.relpath(v, html_path.parent) for k, v in pictures.items()}
        outputs.temp_for(html_path).write_text(report_module.report_html(rep, rel), encoding="utf-8")
        test_pause("writing")

    written = outputs.commit()
    if out_path is not None:
        progress.line(f"wrote {out_path}")
    if pictures:
        progress.line(f"wrote {len(pictures)} pictures to {Path(os.path.abspath(args.images))}")
    if report_path is not None:
        progress.line(f"wrote {report_path} and {report_path.with_suffix('.html').name}")
    if not written and not args.quiet:
        progress.line("no output asked for (--out, --report, --images): nothing was written")
    return EXIT_OK


def _pictures(bscene, study, out_dir: Path, outputs: output_files.OutputPlan) -> dict[str, Path]:
    """The pictures of ``picture_names``, rendered to their temporary names; returns the final paths."""
    from . import pictures as pics

    model = study.model
    lum = pics.luminance_of_elements(model, study.baseline_solution)
    # One lux scale for before and after, so the two maps compare.
    lux_all = np.concatenate([illuminance_lx(model.element_values(s.irradiance))
                              for s in (study.baseline_solution, study.final_solution)])
    exposure, lux_range = pics.exposure_for(lum), pics.lux_scale(lux_all)
    out: dict[str, Path] = {}
    states = [("before", study.baseline_solution)]
    if study.result is not None:
        states.append(("after", study.final_solution))
    for label, solution in states:
        for name in pics.render_state_pictures(bscene, model, solution, label, exposure, lux_range,
                                               lambda name: outputs.temp_for(out_dir / name)):
            out[name.removesuffix(".png")] = out_dir / name
    if study.result is not None:
        pics.convergence_chart(study.result.history, outputs.temp_for(out_dir / "convergence.png"))
        out["convergence"] = out_dir / "convergence.png"
    for k, row in enumerate(study.work_plane_rows(), start=1):  # report.html links them as work_plane_K
        out[f"work_plane_{k}"] = out_dir / f"work_plane_{k}.png"
        pics.work_plane_picture(row, outputs.temp_for(out[f"work_plane_{k}"]))
    out.update(_own_mesh_pictures(bscene, study, out_dir, outputs))
    return out


def _own_mesh_pictures(bscene, study, out_dir: Path, outputs: output_files.OutputPlan) -> dict[str, Path]:
    """The user's own meshes with the Radiosity colours the run wrote (after Apply when optimized), and a
    Cycles render of the result when the spec asks for one (``images.cycles_samples``), each rendered to
    its temporary name; returns the final paths."""
    from . import pictures as pics

    label = "before" if study.result is None else "after"
    out = {f"{label}_colors": out_dir / f"{label}_colors.png"}
    pics.render_own_meshes(bscene, study.model, outputs.temp_for(out[f"{label}_colors"]))
    samples = study.design.images.cycles_samples
    if samples is not None:
        out["cycles"] = out_dir / "cycles.png"
        pics.render_cycles(bscene, study.model, outputs.temp_for(out["cycles"]), samples)
    return out


def _backend_line(progress: Progress) -> None:
    """The one line (not with --quiet) saying which GPU backend the pictures used."""
    from .gpu_output import backend_description

    backend = backend_description()
    if backend:
        progress.line(f"pictures: GPU backend {backend}")
