"""The extension zips: scripts/build_extension.py builds one per Blender line with Blender's own builder; the
Blender of this line installs its zip, enables it, solves through the operators and disables it, and
refuses the other line's zip.

Both lines' zips are built for linux-x64 (the platform these tests run on) once per module; the wheels come
from the package registry with `pip download` (the pip cache makes repeats fast). Only when the registry
cannot be reached is the module skipped, and never when CI is set.

Blender runs in subprocesses of this venv's interpreter started with `-S` (no site-packages on sys.path) and
a sys.path of a folder that links only the bpy module and the packages it declares (numpy, requests, ...:
what a Blender install has in its own Python), with an isolated user folder (BLENDER_USER_RESOURCES). So
scipy, embreex, colour-science and Pillow can come only from the wheels Blender installed from the zip; a
missing or broken wheel fails the test. Every module the add-on loads is checked to come from the standard
library, that folder, or Blender's extension folders.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
SCRIPT = REPO_ROOT / "scripts" / "build_extension.py"
ADDON_DIR = REPO_ROOT / "radioptimization_addon"
MODULE = "bl_ext.user_default.radioptimization_addon"
THIS_PYTHON = "{}.{}".format(*sys.version_info[:2])
BUILD_TIMEOUT = 300  # seconds; a cold pip cache downloads about 120 MB of wheels
BLENDER_TIMEOUT = 180


def _load_script():
    spec = importlib.util.spec_from_file_location("build_extension", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("build_extension", module)
    spec.loader.exec_module(module)
    return module


build_extension = _load_script()
LINES, DEPENDENCIES = build_extension.load_lines()
THIS_LINE = next(ln for ln in LINES if ln.python == THIS_PYTHON)


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, Path]:
    """Python version -> the linux-x64 zip of that line."""
    out = tmp_path_factory.mktemp("extension-dist")
    cmd = [sys.executable, str(SCRIPT), "--lines", ",".join(ln.python for ln in LINES), "--platforms", "linux-x64",
           "--out", str(out)]
    env = dict(os.environ, PIP_DEFAULT_TIMEOUT="20", PIP_RETRIES="2")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=BUILD_TIMEOUT, env=env, cwd=REPO_ROOT)
    if proc.returncode == build_extension.EXIT_DOWNLOAD_ERROR and not os.environ.get("CI"):
        pytest.skip(f"{build_extension.DOWNLOAD_FAILED}: {proc.stderr.strip().splitlines()[-1]}")
    assert proc.returncode == 0, f"build failed:\n{proc.stdout}\n{proc.stderr}"
    zips = {ln.python: out / f"radioptimization_addon-0.1.0-{ln.suffix}.zip" for ln in LINES}
    assert sorted(out.glob("*.zip")) == sorted(zips.values())
    return zips


def _manifest(zip_path: Path) -> tuple[dict, list[str]]:
    with zipfile.ZipFile(zip_path) as zf:
        return tomllib.loads(zf.read("blender_manifest.toml").decode("utf-8")), zf.namelist()


def test_repo_manifest_has_no_wheel_list():
    # The list is generated into the packaged copy only; the repo copy stays as it is for development.
    with open(ADDON_DIR / "blender_manifest.toml", "rb") as f:
        manifest = tomllib.load(f)
    assert "wheels" not in manifest and "blender_version_max" not in manifest
    assert manifest["blender_version_min"] == "4.2.0"


def test_packaged_manifest_sets_the_lines_range_and_keeps_everything_else():
    with open(ADDON_DIR / "blender_manifest.toml", "rb") as f:
        source = tomllib.load(f)
    wheels = ["./wheels/a-1.0-py3-none-any.whl", "./wheels/b-2.0-cp311-cp311-win_amd64.whl"]
    for line in LINES:
        after = tomllib.loads(build_extension.packaged_manifest(source, line, ["windows-x64"], wheels))
        expected = dict(source, wheels=wheels, platforms=["windows-x64"], blender_version_min=line.blender_version_min)
        if line.blender_version_max:
            expected["blender_version_max"] = line.blender_version_max
        assert after == expected


def test_lines_cover_the_supported_blenders_without_gap_or_overlap():
    assert [ln.python for ln in LINES] == ["3.11", "3.13"]
    old, new = LINES
    assert old.blender_version_min == "4.2.0" and new.blender_version_min == old.blender_version_max == "5.1.0"
    assert new.blender_version_max is None


def test_bundled_requirements_leave_out_what_blender_ships():
    for line in LINES:
        reqs = {build_extension.Requirement(r).name: str(build_extension.Requirement(r).specifier)
                for r in build_extension.bundled_requirements(line, DEPENDENCIES)}
        assert set(reqs) == {"scipy", "embreex", "colour-science", "pillow", "threadpoolctl"}, line
        # Blender 4.2 ships numpy 1.24.3, too old for scipy 1.17; the 3.13 line bundles what it tests.
        assert reqs["scipy"] == {"3.11": "==1.15.3", "3.13": "==1.18.1"}[line.python]
    for name in ("numpy", "bpy", "requests", "certifi", "idna", "urllib3", "charset-normalizer", "cython",
                 "zstandard", "cattrs", "attrs"):
        assert name in build_extension.BLENDER_SHIPPED


def test_a_wheel_that_needs_a_newer_numpy_than_blenders_fails_the_build(tmp_path):
    # scipy 1.17.1 (the 3.11 venv's) needs numpy>=1.26.4; Blender 4.2 ships 1.24.3.
    line = next(ln for ln in LINES if ln.python == "3.11")
    reqs = [r for r in build_extension.bundled_requirements(line, DEPENDENCIES) if not r.startswith("scipy")]
    with pytest.raises(build_extension.BuildError) as err:
        build_extension.download_wheels(line, "linux-x64", [*reqs, "scipy==1.17.1"], tmp_path)
    if err.value.code == build_extension.EXIT_DOWNLOAD_ERROR and not os.environ.get("CI"):
        pytest.skip(str(err.value))
    assert err.value.code == build_extension.EXIT_BUILD_FAILED
    assert "numpy 1.24.3" in str(err.value) and "scipy==1.17.1" in str(err.value)


@pytest.mark.parametrize("python", [ln.python for ln in LINES])
def test_zip_holds_the_add_on_and_only_its_lines_wheels(built, python):
    line = next(ln for ln in LINES if ln.python == python)
    m, names = _manifest(built[python])
    assert (m["id"], m["type"], m["schema_version"]) == ("radioptimization_addon", "add-on", "1.0.0")
    assert m["license"] == ["SPDX:GPL-3.0-or-later"] and m["platforms"] == ["linux-x64"]
    assert (m["blender_version_min"], m.get("blender_version_max")) == (line.blender_version_min,
                                                                       line.blender_version_max)
    assert names[0] == "blender_manifest.toml"  # at the zip root, as Blender's builder writes it
    listed = m["wheels"]
    assert {w.removeprefix("./") for w in listed} == {n for n in names if n.endswith(".whl")}
    dists = {}
    for w in listed:
        name, _version, _build, tags = build_extension.parse_wheel_filename(Path(w).name)
        assert name not in dists, f"two wheels of {name}"
        dists[name] = {t.interpreter for t in tags}
    assert {"scipy", "embreex", "colour-science", "pillow"} <= set(dists)
    assert not set(dists) & build_extension.BLENDER_SHIPPED
    for name, interpreters in dists.items():
        assert interpreters <= {"py3", line.tag}, f"{name}: {interpreters} in the Python {python} zip"
    sources = {p.relative_to(ADDON_DIR).as_posix() for p in ADDON_DIR.rglob("*.py") if "__pycache__" not in p.parts}
    assert {"__init__.py", "engine/solver.py", "blender/operators.py"} <= sources <= set(names)
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc") or n.startswith(("/", ".."))]


def _requirement_closure(name: str) -> list[importlib.metadata.Distribution]:
    """The distribution `name` and everything it requires (markers evaluated here), as installed."""
    seen, todo, dists = set(), [name], []
    while todo:
        req = build_extension.Requirement(todo.pop())
        key = build_extension.canonicalize_name(req.name)
        if key in seen or (req.marker and not req.marker.evaluate({"extra": ""})):
            continue
        seen.add(key)
        dist = importlib.metadata.distribution(key)
        dists.append(dist)
        todo += dist.requires or []
    return dists


@pytest.fixture(scope="module")
def bpy_only(tmp_path_factory) -> Path:
    """A folder of links to bpy and the packages the bpy module declares: a Blender's own Python packages."""
    folder = tmp_path_factory.mktemp("bpy-only")
    for dist in _requirement_closure("bpy"):
        for top in {Path(str(f)).parts[0] for f in dist.files or ()}:
            source = Path(dist.locate_file(top))
            if top not in ("..", "__pycache__") and source.exists() and not (folder / top).exists():
                (folder / top).symlink_to(source)
    assert (folder / "bpy").is_dir() and (folder / "numpy").is_dir() and not (folder / "scipy").exists()
    return folder


_PRELUDE = """
import json, sys
sys.path[:] = [{folder!r}] + [p for p in sys.path if "-packages" not in p]
import bpy
"""

_INSTALL = """
result = bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default", enable_on_install=True)
bpy.ops.wm.save_userpref()
print("STATE=" + json.dumps({"result": sorted(result), "enabled": sorted(bpy.context.preferences.addons.keys())}))
"""

_USE = """
import importlib, pkgutil, sysconfig
from pathlib import Path
bpy.ops.wm.read_userpref()
module = "bl_ext.user_default.radioptimization_addon"
state = {"enabled": module in bpy.context.preferences.addons, "ops": sorted(dir(bpy.ops.radiopt))}
engine = importlib.import_module(module + ".engine")
for info in pkgutil.iter_modules(engine.__path__):
    importlib.import_module(module + ".engine." + info.name)
import colour, embreex, PIL, scipy
state["files"] = {m.__name__: m.__file__ for m in (embreex, scipy, colour, PIL)}

# One solve through the operators: a closed 3 x 3 x 2.5 m room (faces inward) around a 100 W point light.
for obj in list(bpy.data.objects):
    bpy.data.objects.remove(obj)
sx, sy, sz = 3.0, 3.0, 2.5
verts = [(x, y, z) for z in (0, sz) for y in (0, sy) for x in (0, sx)]
faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
mesh = bpy.data.meshes.new("Room")
mesh.from_pydata(verts, [], faces)
room = bpy.data.objects.new("Room", mesh)
bpy.context.scene.collection.objects.link(room)
light = bpy.data.lights.new("Lamp", "POINT")
light.energy = 100.0
lamp = bpy.data.objects.new("Lamp", light)
lamp.location = (1.5, 1.5, 1.5)
bpy.context.scene.collection.objects.link(lamp)
bpy.context.scene.radiopt.max_element_size = 0.5
state["solve"] = sorted(bpy.ops.radiopt.compute_baseline())
attr = room.data.color_attributes.get("Radiosity")
values = [c for d in attr.data for c in d.color[:3]] if attr else []
status = bpy.context.scene.radiopt.status
state["radiance"] = [min(values), max(values)] if values else None
state["elements"], state["total_power"] = status.elements, status.total_power

# (bl_ext's namespace modules have placeholder names such as "[bl_ext]" instead of a file.)
state["loaded"] = sorted({f for m in list(sys.modules.values()) if isinstance(f := getattr(m, "__file__", None), str)
                          and Path(f).is_absolute()})
bpy.ops.preferences.addon_disable(module=module)
state["enabled_after_disable"] = module in bpy.context.preferences.addons
state["operator_after_disable"] = hasattr(bpy.types, "RADIOPT_OT_compute_baseline")
print("STATE=" + json.dumps(state))
"""


def _run_blender(code: str, *args: str, folder: Path, user_dir: Path) -> tuple[dict, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("BLENDER_USER_", "PYTHON"))}
    env["BLENDER_USER_RESOURCES"] = str(user_dir)
    proc = subprocess.run([sys.executable, "-S", "-c", _PRELUDE.format(folder=str(folder)) + code, *args],
                          capture_output=True, text=True, env=env, timeout=BLENDER_TIMEOUT, cwd=user_dir)
    output = proc.stdout + proc.stderr
    states = [line[len("STATE="):] for line in proc.stdout.splitlines() if line.startswith("STATE=")]
    assert proc.returncode == 0 and states, f"Blender subprocess failed:\n{output}"
    return json.loads(states[-1]), output


def test_this_blender_installs_enables_solves_and_disables(built, bpy_only, tmp_path):
    user = tmp_path / "blender-user"
    user.mkdir()
    installed, _ = _run_blender(_INSTALL, str(built[THIS_PYTHON]), folder=bpy_only, user_dir=user)
    assert installed["result"] == ["FINISHED"] and MODULE in installed["enabled"]
    site = user / "extensions" / ".local" / "lib" / f"python{THIS_PYTHON}" / "site-packages"
    assert (site / "embreex").is_dir() and (site / "scipy").is_dir() and not (site / "numpy").exists()

    # A fresh start, as after restarting Blender.
    state, output = _run_blender(_USE, folder=bpy_only, user_dir=user)
    assert state["enabled"], output
    assert {"compute_baseline", "optimize", "apply", "revert", "cancel"} <= set(state["ops"])
    for name, file in state["files"].items():
        assert Path(file).resolve().is_relative_to(site.resolve()), f"{name} imported from {file}, not the wheels"
    assert state["solve"] == ["FINISHED"], output
    assert state["elements"] > 0 and state["total_power"] == pytest.approx(100.0)
    low, high = state["radiance"]
    assert 0.0 < low < high, state["radiance"]  # every corner of the closed room receives light
    assert not state["enabled_after_disable"] and not state["operator_after_disable"]

    # Nothing may come from this venv's site-packages but bpy and what it declares (through the folder).
    allowed = [Path(sysconfig.get_paths()[k]).resolve() for k in ("stdlib", "platstdlib")]
    allowed += [p.resolve() for p in bpy_only.iterdir()] + [user.resolve()]
    strays = [f for f in state["loaded"] if not any(Path(f).resolve().is_relative_to(a) for a in allowed)]
    assert not strays, f"loaded from outside Blender's Python and the extension: {strays[:10]}"


def test_this_blender_refuses_the_other_lines_zip(built, bpy_only, tmp_path):
    user = tmp_path / "blender-user"
    user.mkdir()
    other = next(ln for ln in LINES if ln.python != THIS_PYTHON)
    state, output = _run_blender(_INSTALL, str(built[other.python]), folder=bpy_only, user_dir=user)
    assert MODULE not in state["enabled"]
    assert not (user / "extensions" / "user_default" / "radioptimization_addon").exists()
    # The message names the Blender range the zip is for.
    range_message = ("must be less than the maximum version (5.1.0)" if THIS_LINE.python == "3.13"
                     else "doesn't meet the minimum supported version (5.1.0)")
    assert range_message in output, output
