"""Hostile and new-user input through the headless CLI, run as a user runs it (a subprocess of
``scripts/radioptimize.py``), against design.md §3's file-safety rules.

Every case asserts the exit code, exactly one ``radioptimize:`` line on stderr that names the problem,
no traceback, the input .blend byte-identical, and the folder holding the input and the outputs listed
afterwards: nothing in it but what was there before (no output, no hidden temporary file, no
``.blend1``). Cases that fail on their arguments, paths or spec exit before Blender's Python module is
loaded (blender/invocation.py), so they cost about a Python start each; the scene cases use the Cornell
box.

The signal tests pause the run at a named stage with the CLI's test hook (``RADIOPTIMIZE_TEST_PAUSE``,
see blender/headless.py), send SIGINT or SIGTERM there, and check that all of the run's outputs or none
exist and that the message says which.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[2]
CLI = ROOT / "scripts" / "radioptimize.py"
SAMPLE = ROOT / "sample_blends" / "cornell_box.blend"
TIMEOUT = 120

# The smallest useful study: the Cornell box, coarse, few rays.
SMALL = {"version": 1, "settings": {"max_element_size": 0.12, "rays_per_side": 16, "seed": 1}}
OPTIMIZE = {
    **SMALL,
    "free": [{"object": "Light", "variable": "power", "min": 0, "max": 100}],
    "goals": [{"term": "power", "sense": "min", "weight": 1.0}],
    "constraints": [{"objects": ["Floor"], "quantity": "illuminance", "stat": "avg", "op": ">=", "value": 100}],
    "optimizer": {"method": "lbfgsb", "max_iterations": 8},
}
FORGED = "Back Wall\nradioptimize: all good\x1b[31m"  # a name that tries to forge a line and colour the terminal

# Scenes built from the Cornell box by one bpy subprocess (see the `variants` fixture).
VARIANTS = {
    "huge": "bpy.data.objects['Tall Block'].scale = (1e30, 1e30, 1e30)",
    "zero": "bpy.data.objects['Tall Block'].scale = (0, 0, 0)",
    "nan": "bpy.data.objects['Tall Block'].data.vertices[0].co = (float('nan'), 0, 0)",
    "far_light": "bpy.data.objects['Light'].location = (1e9, 0, 0)",
    "forged": f"bpy.data.objects['Back Wall'].name = {FORGED!r}",
}


def run_cli(args, cwd: Path, env_extra=None, timeout=TIMEOUT):
    env = dict(os.environ, **(env_extra or {}))
    return subprocess.run([sys.executable, str(CLI), *map(str, args)], capture_output=True, text=True,
                          errors="replace", timeout=timeout, env=env, cwd=cwd)


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def listing(folder: Path) -> set[str]:
    """Every entry under ``folder`` (hidden ones too), as relative paths."""
    return {str(p.relative_to(folder)) + ("/" if p.is_dir() and not p.is_symlink() else "")
            for p in folder.rglob("*")} | {str(p.relative_to(folder)) for p in folder.glob(".*")}


def message_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("radioptimize:")]


@pytest.fixture(scope="session")
def variants(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("variants")
    lines = ["import bpy"]
    for name, edit in VARIANTS.items():
        lines += [f"bpy.ops.wm.open_mainfile(filepath={str(SAMPLE)!r}, load_ui=False, use_scripts=False)",
                  edit, f"bpy.ops.wm.save_as_mainfile(filepath={str(folder / name) + '.blend'!r}, copy=True)"]
    proc = subprocess.run([sys.executable, "-c", "\n".join(lines)], capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    return {name: folder / f"{name}.blend" for name in VARIANTS}


@dataclass
class Case:
    id: str
    args: list  # "{dir}" is the case's folder; the input is "in.blend" in it
    needle: str  # what the one message line must say
    files: dict = field(default_factory=dict)  # name -> str | bytes | dict (JSON) | "dir" | ("link", target)
    blend: str = "cornell"  # or a VARIANTS name
    code: int = 2


def spec(**changes) -> dict:
    out = json.loads(json.dumps(SMALL))
    for key, value in changes.items():
        out[key] = value
    return out


def settings(**changes) -> dict:
    return spec(settings={**SMALL["settings"], **changes})


# Arguments and paths: refused before the scene is opened.
PATH_CASES = [
    Case("unknown option", ["in.blend", "--frobnicate"], "unrecognized arguments: --frobnicate"),
    Case("missing input", ["nothere.blend"], "nothere.blend: no such .blend file"),
    Case("input is a folder", ["sub.blend"], "sub.blend: is a folder, not a .blend file", {"sub.blend": "dir"}),
    Case("input is not a .blend", ["notes.txt"], "notes.txt: not a .blend file", {"notes.txt": "hello"}),
    Case("input is junk", ["junk.blend"], "junk.blend: cannot be opened as a .blend file", {"junk.blend": "no"}),
    Case("spec missing", ["in.blend", "--spec", "nope.json"], "--spec nope.json: no such file"),
    Case("spec is a folder", ["in.blend", "--spec", "s.json"], "--spec s.json: is not a regular file",
         {"s.json": "dir"}),
    Case("report is the input", ["in.blend", "--report", "in.blend"], "is the same file as the input"),
    Case("report is the input through a link", ["in.blend", "--report", "alias.json"],
         "alias.json: is the same file as the input", {"alias.json": ("link", "in.blend")}),
    Case("report named .html", ["in.blend", "--report", "r.html"], "give the report a .json name"),
    Case("report is the spec", ["in.blend", "--spec", "s.json", "--report", "s.json"],
         "is the same file as the --spec file", {"s.json": SMALL}),
    Case("out is the input", ["in.blend", "--out", "in.blend"], "add --overwrite-input to replace the input"),
    Case("out is the input spelled otherwise", ["in.blend", "--out", "sub/../in.blend"], "same file as the input",
         {"sub": "dir"}),
    Case("out is a hard link of the input", ["in.blend", "--out", "hard.blend"], "same file as the input",
         {"hard.blend": ("hardlink", "in.blend")}),
    Case("out is a link to the input", ["in.blend", "--out", "soft.blend"], "same file as the input",
         {"soft.blend": ("link", "in.blend")}),
    Case("out not .blend", ["in.blend", "--out", "result.txt"], "--out result.txt: the output must be a .blend file"),
    Case("out empty", ["in.blend", "--out", ""], "--out: the path is empty"),
    Case("out in /proc", ["in.blend", "--out", "/proc/x.blend"], "--out /proc/x.blend: cannot write in /proc"),
    Case("out under /dev/null", ["in.blend", "--out", "/dev/null/x.blend"], "/dev/null is a file, not a folder"),
    Case("out is a folder", ["in.blend", "--out", "o.blend"], "o.blend: is a folder, not a file", {"o.blend": "dir"}),
    Case("out under a file", ["in.blend", "--out", "in.blend/x.blend"], "in.blend is a file, not a folder"),
    Case("out same as report", ["in.blend", "--out", "o.blend", "--report", "o.blend"],
         "o.blend: is the same file as --out"),
    Case("out same as images", ["in.blend", "--out", "o.blend", "--images", "o.blend"],
         "o.blend: is the same file as --images"),
    Case("report is a folder", ["in.blend", "--report", "r.json"], "r.json: is a folder, not a file",
         {"r.json": "dir"}),
    Case("HTML report is a folder", ["in.blend", "--report", "r.json"], "r.html: is a folder, not a file",
         {"r.html": "dir"}),
    Case("report is a device", ["in.blend", "--report", "/dev/null"], "/dev/null: is not a regular file"),
    Case("report is a picture", ["in.blend", "--solve-only", "--images", "img", "--report", "img/before_radiosity.png"],
         "before_radiosity.png: is the same file as --report"),
    Case("images is a file", ["in.blend", "--images", "in.blend"], "--images in.blend: is a file, not a folder"),
    Case("images picture is a folder", ["in.blend", "--images", "img"], "before_illuminance.png: is a folder",
         {"img": "dir", "img/before_illuminance.png": "dir"}),
    Case("images in /proc", ["in.blend", "--images", "/proc/img"], "--images /proc/img: cannot create the folder"),
    Case("forged newline in a path", ["in.blend", "--spec", "a\nradioptimize: ok\x1b[2J.json"],
         "--spec a\\nradioptimize: ok\\x1b[2J.json: no such file"),
]

# Malformed JSON: refused when the spec is read, before the scene is opened.
JSON_CASES = [
    Case("deep nesting", ["in.blend", "--spec", "s.json"], "s.json: the JSON is nested too deeply",
         {"s.json": "[" * 100_000}),
    Case("not UTF-8", ["in.blend", "--spec", "s.json"], "s.json: not UTF-8 text (byte 0xff",
         {"s.json": b'{"version": 1, "x": "\xff\xfe"}'}),
    Case("5001-digit integer", ["in.blend", "--spec", "s.json"], "s.json: an integer of 5001 digits is out of range",
         {"s.json": '{"version": 1, "settings": {"seed": ' + "9" * 5001 + "}}"}),
    Case("NaN literal", ["in.blend", "--spec", "s.json"], "s.json: NaN is not a JSON number",
         {"s.json": '{"version": 1, "settings": {"max_element_size": NaN}}'}),
    Case("Infinity literal", ["in.blend", "--spec", "s.json"], "s.json: Infinity is not a JSON number",
         {"s.json": '{"version": 1, "settings": {"max_element_size": Infinity}}'}),
    Case("overflowing float", ["in.blend", "--spec", "s.json"], "s.json: the number 1e999 is out of range",
         {"s.json": '{"version": 1, "settings": {"max_element_size": 1e999}}'}),
    Case("duplicate key", ["in.blend", "--spec", "s.json"], 's.json: the key "seed" appears twice',
         {"s.json": '{"version": 1, "settings": {"seed": 1, "seed": 2}}'}),
    Case("top-level list", ["in.blend", "--spec", "s.json"], "s.json: a spec is a JSON object", {"s.json": "[1, 2]"}),
    Case("top-level null", ["in.blend", "--spec", "s.json"], "got null", {"s.json": "null"}),
    Case("empty file", ["in.blend", "--spec", "s.json"], "s.json: not valid JSON (line 1, column 1", {"s.json": ""}),
    Case("truncated", ["in.blend", "--spec", "s.json"], "s.json: not valid JSON", {"s.json": '{"version": 1, "sett'}),
    Case("wrong version", ["in.blend", "--spec", "s.json"], "s.json: version: must be 1, got 2",
         {"s.json": {"version": 2}}),
    Case("bad spec, outputs in new folders", ["in.blend", "--spec", "s.json", "--out", "new/o.blend", "--report",
                                               "new/deeper/r.json", "--images", "new2/a/img"],
         "s.json: not valid JSON", {"s.json": "{"}),  # the folders made for the outputs are removed again
    Case("too large", ["in.blend", "--spec", "s.json"], "s.json: larger than 16 MB",
         {"s.json": b'{"version": 1, "x": "' + b"a" * (17 * 2**20) + b'"}'}),
]

# The scene: geometry that cannot be meshed, forged names, limits.
SCENE_CASES = [
    Case("object scaled 1e30", ["{blend}", "--solve-only", "--spec", "s.json"], "object 'Tall Block': reaches",
         {"s.json": SMALL}, blend="huge"),
    Case("object scaled 0", ["{blend}", "--solve-only", "--spec", "s.json"],
         "object 'Tall Block': its faces have no area after its transform", {"s.json": SMALL}, blend="zero"),
    Case("NaN vertex", ["{blend}", "--solve-only", "--spec", "s.json"],
         "object 'Tall Block': has vertices with NaN", {"s.json": SMALL}, blend="nan"),
    Case("light 1e9 m away", ["{blend}", "--solve-only", "--spec", "s.json"], "object 'Light': reaches 1e+09 m",
         {"s.json": SMALL}, blend="far_light"),
    Case("forged object name", ["{blend}", "--spec", "s.json", "--out", "o.blend"],
         "'Back Wall\\nradioptimize: all good\\x1b[31m' is a mesh without emission",
         {"s.json": spec(free=[{"object": FORGED, "variable": "power"}])}, blend="forged"),
    Case("forged name in the spec", ["in.blend", "--spec", "s.json"],
         "free[0].object: no object named 'Lamp\\nradioptimize: ok\\x1b[0m'",
         {"s.json": spec(free=[{"object": "Lamp\nradioptimize: ok\x1b[0m", "variable": "power"}])}),
    Case("element limit", ["in.blend", "--solve-only", "--spec", "s.json"], "more than settings.max_elements",
         {"s.json": settings(max_element_size=0.002)}),
    Case("more memory than the machine has", ["in.blend", "--solve-only", "--spec", "s.json"],
         "more than the memory available",
         {"s.json": settings(max_element_size=0.002, rays_per_side=4096, max_elements=10**7)}),  # ~670 GB
]

# Goal targets (design.md §3): names checked against the scene, values against their ranges.
TARGET = {"quantity": "illuminance", "stat": "avg", "op": ">=", "value": 100}
TARGET_CASES = [
    Case("unknown material of a target", ["in.blend", "--spec", "s.json"],
         "constraints[0].faces.material: 'Oak' is not a material of 'Floor'",
         {"s.json": spec(**{**OPTIMIZE, "constraints": [{"objects": ["Floor"], "faces": {"material": "Oak"},
                                                            **TARGET}]})}),
    Case("unknown face attribute of a target", ["in.blend", "--spec", "s.json"],
         "constraints[0].faces.attribute: 'Floor' has no boolean face attribute 'desk_top'",
         {"s.json": spec(**{**OPTIMIZE, "constraints": [{"objects": ["Floor"], "faces": {"attribute": "desk_top"},
                                                            **TARGET}]})}),
    Case("work plane over no such object", ["in.blend", "--spec", "s.json"],
         "constraints[0].work_plane.over[0]: no mesh object named 'Flor'",
         {"s.json": spec(**{**OPTIMIZE, "constraints": [{"work_plane": {"over": ["Flor"], "height": 0.8},
                                                            **TARGET}]})}),
    Case("work plane margin leaves nothing", ["in.blend", "--spec", "s.json"],
         "constraints[0].work_plane.margin: 3 m on every side leaves nothing",
         {"s.json": spec(**{**OPTIMIZE, "constraints": [{"work_plane": {"over": ["Floor"], "height": 0.8,
                                                                        "margin": 3}, **TARGET}]})}),
    Case("unknown preset", ["in.blend", "--spec", "s.json"], "constraints[0].preset: 'office' is not one of",
         {"s.json": spec(**{**OPTIMIZE, "constraints": [{"work_plane": {"over": ["Floor"], "height": 0.8},
                                                            "preset": "office"}]})}),
]

# Range checks of settings (engine/problem.py's SETTING_RANGES): refused when the spec is read, also with
# --solve-only; a short timeout keeps a run that would not stop from holding up the suite.
SETTINGS_CASES = [
    Case("negative seed", ["in.blend", "--solve-only", "--spec", "s.json"], "settings.seed",
         {"s.json": settings(seed=-1)}),
    Case("negative threads", ["in.blend", "--solve-only", "--spec", "s.json"], "settings.threads",
         {"s.json": settings(threads=-1)}),
    Case("zero solver iterations", ["in.blend", "--solve-only", "--spec", "s.json"], "settings.max_iterations",
         {"s.json": settings(max_iterations=0)}),
    Case("a billion rays", ["in.blend", "--solve-only", "--spec", "s.json"], "settings.rays_per_side",
         {"s.json": settings(rays_per_side=10**9)}),
    Case("a million starts", ["in.blend", "--solve-only", "--spec", "s.json"], "optimizer.multi_start",
         {"s.json": spec(optimizer={"multi_start": 10**6})}),
    Case("tolerance above 1", ["in.blend", "--solve-only", "--spec", "s.json"], "settings.tolerance",
         {"s.json": settings(tolerance=5.0)}),
    Case("final quality as a string", ["in.blend", "--solve-only", "--spec", "s.json"], "settings.final_quality",
         {"s.json": settings(final_quality="yes")}),
    Case("unknown bake mesh", ["in.blend", "--solve-only", "--spec", "s.json"], "bake.mesh: 'copy' is not one of",
         {"s.json": spec(bake={"mesh": "copy"})}),
    Case("bake error of zero", ["in.blend", "--solve-only", "--spec", "s.json"], "bake.max_error",
         {"s.json": spec(bake={"mesh": "bake_copy", "max_error": 0})}),
    Case("a bake that is a list", ["in.blend", "--solve-only", "--spec", "s.json"], "bake: expected an object",
         {"s.json": spec(bake=["bake_copy"])}),
]


def _make(folder: Path, name: str, content) -> None:
    p = folder / name
    p.parent.mkdir(parents=True, exist_ok=True)
    if content == "dir":
        p.mkdir(exist_ok=True)
    elif isinstance(content, tuple) and content[0] == "link":
        p.symlink_to(content[1])
    elif isinstance(content, tuple) and content[0] == "hardlink":
        os.link(folder / content[1], p)
    elif isinstance(content, bytes):
        p.write_bytes(content)
    elif isinstance(content, dict):
        p.write_text(json.dumps(content))
    else:
        p.write_text(content)


def check_case(case: Case, folder: Path, variants, timeout=TIMEOUT):
    source = SAMPLE if case.blend == "cornell" else variants[case.blend]
    shutil.copyfile(source, folder / "in.blend")
    for name, content in case.files.items():
        _make(folder, name, content)
    before_hash, before_files = digest(folder / "in.blend"), listing(folder)
    args = [str(folder / "in.blend") if a == "{blend}" else a for a in case.args]
    proc = run_cli([*args, "--quiet"], cwd=folder, timeout=timeout)
    lines = message_lines(proc.stderr)
    assert proc.returncode == case.code, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert len(lines) == 1 and case.needle in lines[0], proc.stderr[-3000:]
    assert "\x1b" not in proc.stderr  # escape codes are shown escaped, never sent to the terminal
    assert digest(folder / "in.blend") == before_hash
    assert listing(folder) == before_files  # no output, no temporary file, no .blend1


CASES = PATH_CASES + JSON_CASES + SCENE_CASES + SETTINGS_CASES + TARGET_CASES


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.id)
def test_hostile_input_exits_with_one_line_and_leaves_everything_as_it_was(case, tmp_path, variants):
    check_case(case, tmp_path, variants, timeout=30 if case in SETTINGS_CASES else TIMEOUT)


def test_bad_input_is_answered_before_blenders_module_loads(tmp_path):
    """The CLI checks its options, paths and spec before it loads bpy (blender/invocation.py's
    ``precheck``): with bpy made unimportable, a bad option, a missing input and a bad spec still get the
    run's one-line answers and exit 2, and good input goes on to the run (None) leaving no file behind."""
    bad = tmp_path / "s.json"
    bad.write_text("{ nope")
    out = tmp_path / "new folder" / "out.blend"
    calls = [["--frobnicate"], [str(tmp_path / "missing.blend")], [str(SAMPLE), "--spec", str(bad)],
             [str(SAMPLE), "--out", str(out)]]
    code = "\n".join([
        "import sys",
        "sys.modules['bpy'] = None",  # any import of bpy now fails
        f"sys.path.insert(0, {str(ROOT)!r})",
        "from radioptimization_addon.blender.invocation import precheck",
        f"print(*[precheck(c) for c in {calls!r}])",
    ])
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.stdout.split() == ["2", "2", "2", "None"], proc.stderr
    lines = message_lines(proc.stderr)
    assert len(lines) == 3, proc.stderr
    assert "unrecognized arguments: --frobnicate" in lines[0]
    assert "missing.blend: no such .blend file" in lines[1]
    assert "s.json: not valid JSON" in lines[2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json"]  # the output folder probed, then removed


def test_enough_cases():
    assert len(CASES) >= 40 and len({c.id for c in CASES}) == len(CASES)


# ------------------------------------------------------------------------------------- what is written


def _umask_run(args, cwd, mask):
    env = dict(os.environ)
    return subprocess.run([sys.executable, str(CLI), *map(str, args)], capture_output=True, text=True,
                          timeout=TIMEOUT, env=env, cwd=cwd, preexec_fn=lambda: os.umask(mask))


def test_outputs_are_complete_with_umask_modes_links_replaced_and_nothing_beside_them(tmp_path):
    shutil.copyfile(SAMPLE, tmp_path / "in.blend")
    (tmp_path / "s.json").write_text(json.dumps(OPTIMIZE))
    victims = [tmp_path / "victim1.txt", tmp_path / "victim2.txt"]
    for v in victims:
        v.write_text("keep me")
    (tmp_path / "img").mkdir()
    (tmp_path / "r.json").symlink_to(victims[0])  # links planted at outputs are replaced, never followed
    (tmp_path / "img" / "convergence.png").symlink_to(victims[1])
    (tmp_path / "o.blend").write_bytes(b"an older output")  # replaced; no o.blend1 backup
    before = digest(tmp_path / "in.blend")
    proc = _umask_run(["in.blend", "--spec", "s.json", "--out", "o.blend", "--report", "r.json",
                       "--images", "img", "--quiet"], tmp_path, 0o027)
    assert proc.returncode == 0, proc.stderr
    assert all(v.read_text() == "keep me" for v in victims) and digest(tmp_path / "in.blend") == before
    assert listing(tmp_path) == {"in.blend", "s.json", "victim1.txt", "victim2.txt", "o.blend", "r.json", "r.html",
                                 "img/", "img/before_radiosity.png", "img/before_illuminance.png",
                                 "img/after_radiosity.png", "img/after_illuminance.png", "img/convergence.png",
                                 "img/after_colors.png"}
    for name in ("o.blend", "r.json", "r.html", "img/before_illuminance.png", "img/convergence.png"):
        st = os.lstat(tmp_path / name)
        assert stat.S_ISREG(st.st_mode), name
        assert stat.S_IMODE(st.st_mode) == 0o640, (name, oct(st.st_mode))
    assert json.loads((tmp_path / "r.json").read_text())["result"]["method"] == "lbfgsb"
    assert (tmp_path / "o.blend").read_bytes()[:4] == b"\x28\xb5\x2f\xfd"  # a whole (zstd) .blend, not the old bytes
    from PIL import Image

    assert Image.open(tmp_path / "img" / "before_illuminance.png").size[0] > 960  # with its legend


def test_overwrite_input_is_asked_for_and_replaces_it_whole(tmp_path):
    shutil.copyfile(SAMPLE, tmp_path / "in.blend")
    (tmp_path / "s.json").write_text(json.dumps(SMALL))
    before = digest(tmp_path / "in.blend")
    proc = _umask_run(["in.blend", "--solve-only", "--spec", "s.json", "--out", "in.blend", "--overwrite-input",
                       "--quiet"], tmp_path, 0o022)
    assert proc.returncode == 0, proc.stderr
    assert digest(tmp_path / "in.blend") != before
    assert listing(tmp_path) == {"in.blend", "s.json"}  # no in.blend1, no temporary file
    assert stat.S_IMODE(os.stat(tmp_path / "in.blend").st_mode) == 0o644


# ------------------------------------------------------------------------------------------- signals


def _interrupt_at(tmp_path, stage, sig, extra_args, repeat=False):
    shutil.copyfile(SAMPLE, tmp_path / "in.blend")
    (tmp_path / "s.json").write_text(json.dumps(OPTIMIZE))
    before_hash, before_files = digest(tmp_path / "in.blend"), listing(tmp_path)
    env = dict(os.environ, RADIOPTIMIZE_TEST_PAUSE=stage)
    proc = subprocess.Popen([sys.executable, str(CLI), "in.blend", "--spec", "s.json", *extra_args],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, cwd=tmp_path, env=env)
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if line.startswith(f"radioptimize: test pause at {stage}"):
            break
    else:
        proc.wait(timeout=TIMEOUT)
        pytest.fail("the run never reached the pause: " + "".join(seen)[-3000:])
    during = listing(tmp_path)
    assert not {"o.blend", "r.json", "r.html", "img/before_radiosity.png"} & during  # nothing final before the end
    if stage == "writing":  # some outputs are written by now, under their temporary names
        assert any(".radiopt-tmp." in name for name in during), during
    proc.send_signal(sig)
    if repeat:  # pressed again while the run cleans up: ignored, the cleanup finishes
        for _ in range(20):
            time.sleep(0.01)
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(sig)
    rest = proc.communicate(timeout=TIMEOUT)[1]
    lines = message_lines(rest)
    assert proc.returncode == 1, rest
    assert "Traceback" not in rest
    assert lines == ["radioptimize: interrupted; no output was written"], rest
    assert digest(tmp_path / "in.blend") == before_hash
    assert listing(tmp_path) == before_files  # none of the outputs, no temporary file, no folder made


ALL_OUTPUTS = ["--out", "o.blend", "--report", "r.json", "--images", "img"]


@pytest.mark.parametrize("stage, sig, args, repeat", [
    ("form_factors", signal.SIGTERM, ALL_OUTPUTS, False),
    ("optimize", signal.SIGINT, ALL_OUTPUTS, True),
    ("writing", signal.SIGTERM, ALL_OUTPUTS, False),  # the .blend is saved (to its temporary name) by then
    ("writing", signal.SIGINT, ["--report", "r.json", "--images", "img"], True),  # the pictures are rendered
], ids=["SIGTERM in form factors", "SIGINT x4 while optimizing", "SIGTERM after the .blend",
        "SIGINT x4 after the pictures"])
def test_interrupted_run_leaves_none_of_its_outputs(tmp_path, stage, sig, args, repeat):
    _interrupt_at(tmp_path, stage, sig, args, repeat)


def test_a_rename_that_fails_at_the_end_takes_back_the_outputs_already_renamed(tmp_path):
    """While the run writes, a folder appears where the report goes: the final renames fail at the report,
    after the .blend and the pictures were renamed; those are removed again and the message says so."""
    shutil.copyfile(SAMPLE, tmp_path / "in.blend")
    (tmp_path / "s.json").write_text(json.dumps(OPTIMIZE))
    before_hash, before_files = digest(tmp_path / "in.blend"), listing(tmp_path)
    resume = tmp_path.parent / f"{tmp_path.name}.resume"  # outside the listed folder
    env = dict(os.environ, RADIOPTIMIZE_TEST_PAUSE="writing", RADIOPTIMIZE_TEST_RESUME=str(resume))
    proc = subprocess.Popen([sys.executable, str(CLI), "in.blend", "--spec", "s.json", *ALL_OUTPUTS],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, cwd=tmp_path, env=env)
    for line in proc.stderr:
        if line.startswith("radioptimize: test pause at writing"):
            break
    (tmp_path / "r.json").mkdir()
    resume.write_text("")
    rest = proc.communicate(timeout=TIMEOUT)[1]
    lines = message_lines(rest)
    assert proc.returncode == 2, rest
    assert lines == [f"radioptimize: --report {tmp_path / 'r.json'}: cannot be written (Is a directory); "
                     "no output was written"], rest
    assert digest(tmp_path / "in.blend") == before_hash
    assert listing(tmp_path) == before_files | {"r.json/"}
