"""Headless Radioptimization (design.md §3).

    python scripts/radioptimize.py INPUT.blend [options]                 # with the bpy module
    blender -b INPUT.blend --python scripts/radioptimize.py -- [options]   # inside Blender

Options: --spec SPEC.json, --solve-only, --out OUT.blend, --report REPORT.json, --images DIR, --quiet.
Exit: 0 finished, 2 bad input (one line on stderr), 1 internal error. The add-on is registered from this
repository when it is not installed.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

# One BLAS thread: the engine parallelizes its own ray casting, and OpenBLAS worker threads fighting
# over the 2 cores for GMRES's small vector operations made solves and form factors ~2x slower
# (measured, scripts/bench_optimize.py). Set before numpy loads; an explicit setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    # Inside Blender (or when argv carries Blender's own arguments) the options follow "--".
    options = argv[argv.index("--") + 1:] if "--" in argv else argv[1:]
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    # Options, paths and the spec checked before Blender's module loads (~2 s): bad input answers at once.
    from radioptimization_addon.blender.invocation import precheck

    code = precheck(options)
    if code is not None:
        return code
    try:
        import bpy  # noqa: F401
    except ImportError:
        print("radioptimize: the bpy module is not available (pip install bpy==5.0.1, or run inside Blender)",
              file=sys.stderr)
        return 1
    from radioptimization_addon.blender.headless import run

    return run(options)


if __name__ == "__main__":
    sys.exit(main())
