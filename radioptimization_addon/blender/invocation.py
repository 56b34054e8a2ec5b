"""The headless CLI's invocation (design.md §3), without bpy: its options, and every check of them that
needs no scene (the input .blend's path, the spec file and its content, the output paths). The CLI runs
these checks before Blender's Python module is loaded, so bad input answers in ~0.5 s instead of ~2 s
(``precheck``); the run itself (headless.py) makes the same checks with the same functions again, so the
messages are the same whichever makes them."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ..engine import spec as spec_module
from ..engine.errors import InputError, one_line
from ..engine.problem import DesignProblem
from . import output_files

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT = 0, 1, 2


class ArgumentError(Exception):
    """A bad option (argparse's message)."""


class _Parser(argparse.ArgumentParser):
    """Bad options are bad input (exit 2 with one line), not argparse's own exit."""

    def error(self, message):
        raise ArgumentError(message)


def parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="radioptimize.py",
        description="Goal-based lighting design of a .blend scene: radiosity baseline and optimization.",
    )
    p.add_argument("input", nargs="?", help="input .blend (inside Blender: the file Blender opened)")
    p.add_argument("--spec", help="design problem (JSON, version 1), merged over the .blend's properties")
    p.add_argument("--solve-only", action="store_true", help="baseline radiosity only, no optimization")
    p.add_argument("--out", help="output .blend (never the input, unless --overwrite-input is given)")
    p.add_argument("--overwrite-input", action="store_true",
                   help="allow --out to be the input .blend (it is replaced only when the run completes)")
    p.add_argument("--report", help="machine-readable report (JSON); an HTML page is written beside it")
    p.add_argument("--images", help="directory for before/after pictures (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def picture_names(solve_only: bool, cycles: bool = False) -> list[str]:
    """The PNGs ``--images`` receives (headless.py's ``_pictures``): the element-mesh pictures of each
    state, the convergence chart, the user's own meshes with the colours written, and the Cycles render
    if asked."""
    labels = ("before",) if solve_only else ("before", "after")
    names = [f"{label}_{kind}.png" for label in labels for kind in ("radiosity", "illuminance")]
    if not solve_only:
        names.append("convergence.png")
    names.append(f"{labels[-1]}_colors.png")
    return [*names, "cycles.png"] if cycles else names


def input_path(args, opened_file: str) -> Path:
    """The input .blend (checked to exist, not yet opened); without INPUT, ``opened_file`` (inside
    Blender: the file it opened; "" if none)."""
    if args.input:
        path = Path(os.path.abspath(args.input))
        if not path.is_file():
            what = "is a folder, not a .blend file" if path.is_dir() else "no such .blend file"
            raise InputError(f"{output_files.quoted_path(path)}: {what}")
        if path.suffix.lower() != ".blend":
            raise InputError(f"{output_files.quoted_path(path)}: not a .blend file")
        return path
    if opened_file:
        return Path(os.path.abspath(opened_file))
    raise InputError("no input: give INPUT.blend (or run inside Blender with a saved file)")


def checked_files(args, path: Path) -> tuple[DesignProblem | None, output_files.OutputPlan]:
    """The spec (read first: bad JSON is refused before anything else; it says whether a Cycles render is
    among the pictures) and the output plan (its folders probed; ``discard`` it unless the run commits)."""
    if args.spec is not None and not Path(args.spec).is_file():
        what = "is not a regular file" if os.path.exists(args.spec) else "no such file"
        raise InputError(f"--spec {output_files.quoted_path(args.spec)}: {what}")
    override = spec_module.load_spec(args.spec) if args.spec is not None else None
    cycles = override is not None and override.images.cycles_samples is not None
    outputs = output_files.plan_outputs(
        input_path=path, spec_path=args.spec, out=args.out, report=args.report, images=args.images,
        picture_names=picture_names(args.solve_only, cycles), overwrite_input=args.overwrite_input)
    return override, outputs


def refuse(exc: Exception) -> int:
    """Bad input: its one line on stderr, and the exit code."""
    print(f"radioptimize: {one_line(exc)}", file=sys.stderr)
    return EXIT_BAD_INPUT


def precheck(options: list[str]) -> int | None:
    """The checks above, before bpy is loaded: EXIT_BAD_INPUT with the run's own one-line message, or None
    (nothing wrong found, or no INPUT given: inside Blender only bpy knows the file; the run checks
    again). Nothing is left behind: the output plan is discarded, also when interrupted."""
    outputs = None
    try:
        args = parser().parse_args(options)
        if args.input:
            _, outputs = checked_files(args, input_path(args, ""))
        return None
    except (ArgumentError, InputError) as exc:
        return refuse(exc)
    except KeyboardInterrupt:
        print("radioptimize: interrupted; no output was written", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        if outputs is not None:
            outputs.discard()
