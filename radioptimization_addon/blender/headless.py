"""The headless job behind ``scripts/radioptimize.py`` (design.md §3): open a .blend safely, read the
design problem from the add-on's properties merged with a spec file, run the study, write the results
into the scene, and save the output .blend, the report and pictures through temporary files.

Exit codes: 0 finished (constraints may be unmet: the report says so), 2 bad input (one line on stderr
naming the file, object or field), 1 internal error or interruption.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path

import bpy
import numpy as np

from ..engine import report as report_module
from ..engine import spec as spec_module
from ..engine.errors import InputError
from ..engine.perception import Perception
from ..engine.photometry import illuminance_lx
from ..engine.problem import DesignProblem, check_scene
from ..engine.progress import StudyProgress, format_seconds
from ..engine.study import object_table, run_study
from . import apply as apply_module
from . import color_attributes
from . import job as job_module
from .extract import extract_scene
from .problem_properties import check_applicable, object_settings_to_scene, problem_from_scene

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT = 0, 1, 2


class Interrupted(Exception):
    pass


class _ArgError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """Bad options are bad input (exit 2 with one line), not argparse's own exit."""

    def error(self, message):
        raise _ArgError(message)


def parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="radioptimize.py",
        description="Goal-based lighting design of a .blend scene: radiosity baseline and optimization.",
    )
    p.add_argument("input", nargs="?", help="input .blend (inside Blender: the file Blender opened)")
    p.add_argument("--spec", help="design problem (JSON, version 1), merged over the .blend's properties")
    p.add_argument("--solve-only", action="store_true", help="baseline radiosity only, no optimization")
    p.add_argument("--out", help="output .blend (never the input, unless OUT is the input path)")
    p.add_argument("--report", help="machine-readable report (JSON); an HTML page is written beside it")
    p.add_argument("--images", help="directory for before/after pictures (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


class Progress:
    """Progress lines on stderr: a percentage while form factors are computed, one line per iteration
    with the time left estimated from the convergence (engine/progress.py)."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.t0 = time.perf_counter()
        self._last = -1
        self.tracker = StudyProgress()

    def start(self, problem: DesignProblem, optimizing: bool) -> None:
        options = problem.optimizer
        self.tracker = StudyProgress(options.max_iterations * options.multi_start, optimizing=optimizing)

    def line(self, text: str) -> None:
        if not self.quiet:
            print(text, file=sys.stderr, flush=True)

    def stage(self, stage: str, fraction: float) -> None:
        if stage == "form_factors":
            self.tracker.form_factors(fraction)
        pct = int(fraction * 100)
        if self.quiet or pct == self._last or (pct % 10 and pct != 100):
            return
        self._last = pct
        self.line(f"{stage.replace('_', ' ')}: {pct:3d}%")

    def iteration(self, info) -> None:
        state = self.tracker.iteration(info.iteration, info.objective, info.worst_violation)
        left = "" if state.seconds_left is None else f"  about {format_seconds(state.seconds_left)} left"
        self.line(f"iteration {info.iteration:4d}  objective {info.objective: .6g}  "
                  f"violation {info.worst_violation:.3g}  elapsed {time.perf_counter() - self.t0:.1f} s{left}")


def _atomic_write(final: Path, write) -> None:
    """``write(tmp_path)`` then rename over ``final``; nothing is left behind on failure."""
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{final.stem}.", suffix=final.suffix + ".tmp", dir=final.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, final)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _open_input(path: Path) -> None:
    if not path.is_file():
        raise InputError(f"{path}: no such .blend file")
    if path.suffix.lower() != ".blend":
        raise InputError(f"{path}: not a .blend file")
    # Never run scripts embedded in the file.
    bpy.context.preferences.filepaths.use_scripts_auto_execute = False
    try:
        bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False, use_scripts=False)
    except RuntimeError as exc:
        raise InputError(f"{path}: cannot be opened as a .blend file ({str(exc).strip().splitlines()[-1]})") from None


def ensure_registered() -> None:
    """Register the add-on's properties and operators when it is not installed as an extension."""
    if not hasattr(bpy.types.Scene, "radiopt"):
        from .. import register

        register()


def _spec_over_objects(bscene, spec_path: str | None) -> DesignProblem | None:
    """The spec file's problem, its objects' Include and Surface Class written into the opened scene
    before extraction (the input file itself is never saved)."""
    if spec_path is None:
        return None
    override = spec_module.load_spec(spec_path)
    try:
        object_settings_to_scene(bscene, override.objects)
    except InputError as exc:
        raise InputError(f"{Path(spec_path).name}: {exc}") from None
    return override


def _problem_for(bscene, engine_scene, spec_path: str | None, override: DesignProblem | None = None) -> DesignProblem:
    try:
        base, _ = problem_from_scene(bscene, engine_scene)
    except InputError as exc:
        raise InputError(f"the .blend's Radioptimization settings: {exc}") from None
    if spec_path is None:
        return base
    override = spec_module.load_spec(spec_path) if override is None else override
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
    except _ArgError as exc:
        print(f"radioptimize: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    progress = Progress(args.quiet)
    old_term = signal.signal(signal.SIGTERM, _raise_interrupted) if _main_thread() else None
    try:
        return _run(args, progress)
    except InputError as exc:
        print(f"radioptimize: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (KeyboardInterrupt, Interrupted):
        print("radioptimize: interrupted; no output was written", file=sys.stderr)
        return EXIT_INTERNAL
    except Exception:  # noqa: BLE001 - the contract: internal errors exit 1 with the traceback
        traceback.print_exc()
        print("radioptimize: internal error (traceback above)", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _raise_interrupted(signum, frame):
    raise Interrupted()


def _run(args, progress: Progress) -> int:
    t_start = time.perf_counter()
    if args.input:
        input_path = Path(args.input).resolve()
        _open_input(input_path)
    elif bpy.data.filepath:
        input_path = Path(bpy.data.filepath).resolve()
    else:
        raise InputError("no input: give INPUT.blend (or run inside Blender with a saved file)")
    out_path = Path(args.out).resolve() if args.out else None
    if out_path is not None and out_path.suffix.lower() != ".blend":
        raise InputError(f"--out {args.out}: the output must be a .blend file")
    if args.spec and not Path(args.spec).is_file():
        raise InputError(f"--spec {args.spec}: no such file")

    ensure_registered()
    bscene = bpy.context.scene
    override = _spec_over_objects(bscene, args.spec)
    t0 = time.perf_counter()
    engine_scene, warnings = extract_scene(bpy.context)
    t_extract = time.perf_counter() - t0
    for w in warnings:
        progress.line(f"warning: {w}")
    if not engine_scene.meshes:
        raise InputError(f"{input_path.name}: the scene has no renderable mesh objects")
    problem = _problem_for(bscene, engine_scene, args.spec, override)
    before_raw = job_module.raw_strengths(bscene, engine_scene)
    progress.start(problem, optimizing=not args.solve_only)

    study = run_study(engine_scene, problem, progress=progress.stage, on_iteration=progress.iteration,
                      solve_only=args.solve_only)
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
    notes += color_attributes.write_radiosity(model, study.final_solution, result_meshes=False)
    for n in notes:
        progress.line(f"note: {n}")

    if out_path is not None:
        _atomic_write(out_path, lambda tmp: bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True,
                                                                        compress=True))
        progress.line(f"wrote {out_path}")

    perception = Perception(model, problem.optimizer.adaptation)
    pictures = {}
    if args.images:
        pictures = _pictures(bscene, study, Path(args.images), progress)
    if args.report:
        report_path = Path(args.report).resolve()
        seconds = {"extract": t_extract, "form_factors": model.seconds.get("form_factors", 0.0)
                   + model.seconds.get("direct", 0.0) + model.seconds.get("meshing", 0.0),
                   "solve": study.seconds.get("solve", 0.0), "optimize": study.seconds.get("optimize", 0.0),
                   "total": time.perf_counter() - t_start}
        res = None
        if study.result is not None:
            r = study.result
            res = dict(study.final.as_dict(), iterations=int(r.iterations), converged=bool(r.converged),
                       method=r.method, history=[float(h) for h in r.history], reason=r.reason,
                       feasible=bool(r.feasible), unmet_goals=list(r.unmet_goals))
        rep = report_module.build_report(
            input_name=input_path.name, blender_version=bpy.app.version_string, elements=model.elements.count,
            seconds=seconds, baseline=study.baseline.as_dict(), result=res,
            objects=object_table(model, study.final_solution, perception),
            variables=report_module.variable_rows(study.variables),
            constraints=report_module.goal_rows(study.final.goals, study.uniformity),
            lights=report_module.light_rows(study.luminaires),
            warnings=list(warnings) + study.warnings,
            extra={"baseline_constraints": report_module.goal_rows(
                study.baseline.goals, lambda g: study.uniformity(g, study.baseline_solution)), "seed": problem.seed},
        )
        _atomic_write(report_path, lambda tmp: tmp.write_text(report_module.dumps(rep), encoding="utf-8"))
        html_path = report_path.with_suffix(".html")
        rel = {k: os.path.relpath(v, html_path.parent) for k, v in pictures.items()}
        _atomic_write(html_path, lambda tmp: tmp.write_text(report_module.report_html(rep, rel), encoding="utf-8"))
        progress.line(f"wrote {report_path} and {html_path.name}")
    return EXIT_OK


def _pictures(bscene, study, out_dir: Path, progress: Progress) -> dict[str, Path]:
    from . import pictures as pics

    model = study.model
    out_dir = out_dir.resolve()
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
        radiosity, illum = pics.render_state_pictures(bscene, model, solution, out_dir, label, exposure, lux_range)
        out[f"{label}_radiosity"], out[f"{label}_illuminance"] = radiosity, illum
    if study.result is not None:
        out["convergence"] = pics.convergence_chart(study.result.history, out_dir / "convergence.png")
    out.update(_own_mesh_pictures(bscene, study, out_dir))
    progress.line(f"wrote {len(out)} pictures to {out_dir}")
    _backend_line(progress)
    return out


def _own_mesh_pictures(bscene, study, out_dir: Path) -> dict[str, Path]:
    """The user's own meshes with the Radiosity colours the run wrote (after Apply when optimized), and a
    Cycles render of the result when the spec asks for one (``images.cycles_samples``)."""
    from . import pictures as pics

    label = "before" if study.result is None else "after"
    out = {f"{label}_colors": pics.render_own_meshes(bscene, study.model, out_dir / f"{label}_colors.png")}
    samples = study.design.images.cycles_samples
    if samples is not None:
        out["cycles"] = pics.render_cycles(bscene, study.model, out_dir / "cycles.png", samples)
    return out


def _backend_line(progress: Progress) -> None:
    """The one line (not with --quiet) saying which GPU backend the pictures used."""
    from .gpu_output import backend_description

    backend = backend_description()
    if backend:
        progress.line(f"pictures: GPU backend {backend}")
