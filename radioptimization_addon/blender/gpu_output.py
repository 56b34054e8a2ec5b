"""Blender's GPU start-up noise in headless renders, filtered at the file-descriptor level.

Workbench (and Cycles' display) renders start Blender's GPU module in the process. Headless, with Mesa's
EGL, Blender probes context configurations and the failing probes print ``EGL Error (0x3009):
EGL_BAD_MATCH ...`` straight to the C-level stderr (fd 2, not Python's ``sys.stderr``) before one
succeeds; the render also logs ``render | Saved: '<temporary file>'`` on stdout. ``filtered_output``
captures fds 1 and 2 for the duration of a render and drops exactly those lines; everything else (real
errors, warnings, Python output) passes through unchanged, in order, when the render ends.
``backend_description`` names the GPU backend the pictures used, for the one line a non-quiet run prints.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile

NOISE = (
    re.compile(rb"^EGL Error \(0x3009\): EGL_BAD_MATCH"),  # failed context probes before one succeeds
    re.compile(rb"^[\d:.]+\s+render\s+\| Saved: "),  # the render's own log of its (temporary) output file
)


def is_noise(line: bytes) -> bool:
    return any(p.search(line) for p in NOISE)


@contextlib.contextmanager
def _filtered_fd(fd: int, stream, drop):
    """Within the block, lines written to ``fd`` for which ``drop(line)`` holds are discarded; the others
    reach the real file when the block ends. Falls back to no filtering when the descriptor cannot be
    redirected.

    The block's output goes to an unnamed temporary file, filtered afterwards, not through a pipe read by
    a thread: no Python thread may run while the block's ``bpy.ops`` call runs. Blender releases the GIL
    around an operator, and on Python 3.11 its C code then takes "another thread holds the GIL" for "this
    thread holds it" and touches Python objects unlocked: a Cycles render crashed (SIGSEGV) in about one
    run in three while a pump thread woke on the render's log lines."""
    try:
        stream.flush()
        saved = os.dup(fd)
    except (OSError, ValueError):
        yield
        return
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), fd)
        try:
            yield
        finally:
            stream.flush()
            os.dup2(saved, fd)
            os.close(saved)
            captured.seek(0)
            *lines, last = captured.read().split(b"\n")
            kept = b"".join(line + b"\n" for line in lines if not drop(line))
            if last and not drop(last):
                kept += last
            if kept:
                stream.flush()
                os.write(fd, kept)


@contextlib.contextmanager
def filtered_output(drop=is_noise):
    """Blender's GPU start-up and render log lines (``NOISE``) dropped from stdout and stderr (fds 1
    and 2) within the block; every other line passes."""
    with _filtered_fd(1, sys.stdout, drop), _filtered_fd(2, sys.stderr, drop):
        yield


def backend_description() -> str | None:
    """E.g. 'OpenGL, llvmpipe (LLVM 15.0.6, 256 bits), software': the GPU backend of this process, once
    a render has started it (None before, or when Blender cannot say)."""
    try:
        import gpu

        platform = gpu.platform
        backend = platform.backend_type_get()
        parts = [{"OPENGL": "OpenGL", "VULKAN": "Vulkan", "METAL": "Metal"}.get(backend, str(backend).title()),
                 platform.renderer_get()]
        device = platform.device_type_get()
        if device:
            parts.append(str(device).lower())
        return ", ".join(p for p in parts if p)
    except Exception:  # noqa: BLE001 - only a description; background mode may refuse it
        return None
