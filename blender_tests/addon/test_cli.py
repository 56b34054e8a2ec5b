"""The headless contract (design.md §3): both CLI forms, exit codes, untouched input, report fields and
their consistency, determinism, and no partial output after an interruption."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[2]
CLI = ROOT / "scripts" / "radioptimize.py"
SAMPLE = ROOT / "sample_blends" / "cornell_box.blend"

# Small and quick: the Cornell box at coarse resolution, with the sample's free variables and goals.
SPEC = {
    "version": 1,
    "settings": {"max_element_size": 0.08, "rays_per_side": 64, "seed": 3},
    "free": [{"object": "Light", "variable": "power", "min": 0, "max": 100},
             {"object": "Back Wall", "variable": "reflectance", "min": 0.2, "max": 0.9}],
    "goals": [{"term": "power", "sense": "min", "weight": 1.0}],
    "constraints": [{"objects": ["Floor"], "quantity": "illuminance", "stat": "avg", "op": ">=", "value": 150}],
    "optimizer": {"method": "lbfgsb", "max_iterations": 40, "multi_start": 1},
}


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def run_cli(*args, timeout=300):
    env = dict(os.environ)
    return subprocess.run([sys.executable, str(CLI), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=ROOT)


@pytest.fixture
def spec_file(tmp_path):
    p = tmp_path / "spec.json"
    p.write_text(json.dumps(SPEC))
    return p


def without_timings(report: dict) -> dict:
    r = dict(report)
    r.pop("seconds")
    return r


def test_python_form_optimizes_writes_everything_and_leaves_the_input_alone(tmp_path, spec_file):
    before = digest(SAMPLE)
    out, rep = tmp_path / "out.blend", tmp_path / "report.json"
    proc = run_cli(SAMPLE, "--spec", spec_file, "--out", out, "--report", rep, "--images", tmp_path / "img")
    assert proc.returncode == 0, proc.stderr
    assert digest(SAMPLE) == before
    assert out.is_file() and rep.is_file() and rep.with_suffix(".html").is_file()
    assert {p.name for p in (tmp_path / "img").iterdir()} == {
        "before_radiosity.png", "after_radiosity.png", "before_illuminance.png", "after_illuminance.png",
        "convergence.png", "after_colors.png"}
    from PIL import Image

    for png in (tmp_path / "img").iterdir():  # no metadata: Blender would stamp the .blend's path and host
        assert not {"File", "Host", "Date"} & set(Image.open(png).info), png.name
    assert "iteration" in proc.stderr and "form factors" in proc.stderr
    r = json.loads(rep.read_text())
    for key in ("version", "blender_version", "input", "elements", "seconds", "units", "baseline", "result",
                "objects", "variables", "constraints"):
        assert key in r, key
    assert set(r["seconds"]) >= {"extract", "form_factors", "solve", "optimize", "total"}
    for key in ("iterations", "converged", "method", "history", "objective", "terms", "power_W"):
        assert key in r["result"], key
    assert r["result"]["starts"] == 1 and r["result"]["start"] == 0 and r["result"]["start_method"] == "lbfgsb"
    assert r["result"]["recast_sides"] == 0 and r["result"]["recast_rays"] == 0  # lbfgsb: no recast stage
    obj = r["objects"]["Floor"]
    for key in ("area_m2", "radiosity_avg", "irradiance_avg", "illuminance_avg_lx", "illuminance_min_lx",
                "illuminance_max_lx", "luminance_avg_cd_m2", "brightness_avg_bril"):
        assert key in obj, key
    # consistency: the goal is met and reported as such; per-object areas sum to the scene's surface
    (goal,) = r["constraints"]
    assert goal["satisfied"] and goal["achieved"] >= 150 * 0.99
    assert goal["achieved"] == pytest.approx(r["objects"]["Floor"]["illuminance_avg_lx"], rel=1e-6)
    total_area = sum(o["area_m2"] for o in r["objects"].values())
    w, d, h = 0.556, 0.559, 0.549
    boxes = 2 * (0.16 * 0.16 + 2 * 0.16 * 0.165) + 2 * (0.165 * 0.165 + 2 * 0.165 * 0.33)
    assert total_area == pytest.approx(2 * w * d + w * h + 2 * d * h + 0.13 * 0.105 + boxes, rel=1e-6)
    # power_W is the emitted flux of the lamp at its optimized strength (flux per strength x strength)
    light = next(v for v in r["variables"] if v["object"] == "Light")
    assert r["result"]["power_W"] == pytest.approx(r["baseline"]["power_W"] * light["after"] / light["before"],
                                                   rel=1e-6)
    # the output has the optimized design and the Radiosity colours; the input does not
    check = subprocess.run([sys.executable, "-c", f"""
import bpy
bpy.ops.wm.open_mainfile(filepath={str(out)!r}, load_ui=False, use_scripts=False)
ob = bpy.data.objects['Floor']
assert 'Radiosity' in ob.data.color_attributes
node = [n for n in bpy.data.objects['Light'].active_material.node_tree.nodes if n.type == 'EMISSION'][0]
print(node.inputs['Strength'].default_value)
"""], capture_output=True, text=True, cwd=ROOT)
    assert check.returncode == 0, check.stderr
    assert float(check.stdout.strip().splitlines()[-1]) == pytest.approx(light["after"], rel=1e-5)


def test_blender_form_with_options_after_double_dash(tmp_path):
    """`blender -b in.blend --python scripts/radioptimize.py -- ...`: Blender has opened the file; the
    script reads its options after `--`."""
    rep = tmp_path / "r.json"
    code = f"""
import sys, bpy
bpy.ops.wm.open_mainfile(filepath={str(SAMPLE)!r}, load_ui=False, use_scripts=False)
sys.argv = ['blender', '-b', {str(SAMPLE)!r}, '--python', {str(CLI)!r}, '--', '--solve-only', '--report',
            {str(rep)!r}, '--quiet']
sys.path.insert(0, {str(CLI.parent)!r})
import radioptimize
sys.exit(radioptimize.main())
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(rep.read_text())
    assert r["result"]["method"] == "solve-only" and r["input"] == "cornell_box.blend"
    assert "iteration" not in proc.stderr  # --quiet


@pytest.mark.parametrize("mutate, needle", [
    (lambda s: s["free"][0].update(variable="brightnes"),
     "free[0].variable: 'brightnes' is not one of power, reflectance, direction, exponent"),
    (lambda s: s["free"][1].update(object="Back Wal"), "free[1].object: no object named 'Back Wal'"),
    (lambda s: s["free"].append({"object": "Floor", "variable": "exponent"}), "not a spot light"),
    (lambda s: s["free"][0].update(min=50, max=10), "impossible bounds"),
    (lambda s: s.update(colour=1), "colour: unknown key"),
    (lambda s: s["constraints"][0].update(objects=["Desk"]), "constraints[0].objects[0]: no mesh object named"),
])
def test_bad_spec_exits_2_with_one_line_and_no_output(tmp_path, mutate, needle):
    spec = json.loads(json.dumps(SPEC))
    mutate(spec)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(spec))
    out = tmp_path / "out.blend"
    proc = run_cli(SAMPLE, "--spec", p, "--out", out, "--quiet")
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("radioptimize:")]
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_bad_files_exit_2(tmp_path):
    proc = run_cli(tmp_path / "missing.blend", "--quiet")
    assert proc.returncode == 2 and "missing.blend: no such .blend file" in proc.stderr
    junk = tmp_path / "junk.blend"
    junk.write_text("not a blend")
    proc = run_cli(junk, "--quiet")
    assert proc.returncode == 2 and "junk.blend" in proc.stderr and "Traceback" not in proc.stderr
    bad_json = tmp_path / "s.json"
    bad_json.write_text("{ nope")
    proc = run_cli(SAMPLE, "--spec", bad_json, "--quiet")
    assert proc.returncode == 2 and "s.json: not valid JSON" in proc.stderr
    proc = run_cli(SAMPLE, "--frobnicate")
    assert proc.returncode == 2


def test_same_seed_gives_identical_reports(tmp_path, spec_file):
    reports = []
    for i in range(2):
        rep = tmp_path / f"r{i}.json"
        proc = run_cli(SAMPLE, "--spec", spec_file, "--report", rep, "--quiet")
        assert proc.returncode == 0, proc.stderr
        reports.append(without_timings(json.loads(rep.read_text())))
    assert reports[0] == reports[1]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_run_leaves_no_output(tmp_path, sig):
    spec = json.loads(json.dumps(SPEC))
    spec["settings"].update(max_element_size=0.015, rays_per_side=256)  # long enough to interrupt
    p = tmp_path / "slow.json"
    p.write_text(json.dumps(spec))
    out, rep = tmp_path / "out.blend", tmp_path / "r.json"
    proc = subprocess.Popen([sys.executable, str(CLI), str(SAMPLE), "--spec", str(p), "--out", str(out),
                             "--report", str(rep)], stderr=subprocess.PIPE, text=True, cwd=ROOT)
    # wait until the form factors are under way, then interrupt
    deadline = time.time() + 120
    for line in proc.stderr:
        if "form factors" in line or time.time() > deadline:
            break
    proc.send_signal(sig)
    rest = proc.communicate(timeout=120)[1]
    assert proc.returncode == 1, rest
    assert "interrupted" in rest
    assert not out.exists() and not rep.exists()
    assert list(tmp_path.iterdir()) == [p]  # no temporary files either


def test_pictures_without_gpu_noise(tmp_path):
    """Headless pictures start Blender's GPU module: its failed EGL probes and the render's own log lines
    are dropped; --quiet leaves stderr without them, and a normal run says once which backend it used."""
    quiet = run_cli(SAMPLE, "--solve-only", "--images", tmp_path / "q", "--quiet")
    assert quiet.returncode == 0, quiet.stderr
    assert "EGL" not in quiet.stderr and "Saved:" not in quiet.stdout + quiet.stderr
    assert {p.name for p in (tmp_path / "q").iterdir()} == {"before_radiosity.png", "before_illuminance.png",
                                                            "before_colors.png"}
    loud = run_cli(SAMPLE, "--solve-only", "--images", tmp_path / "l")
    assert loud.returncode == 0, loud.stderr
    assert "EGL" not in loud.stderr
    assert len([line for line in loud.stderr.splitlines() if "GPU backend" in line]) == 1


def test_the_output_filter_drops_only_the_noise(capfd):
    from radioptimization_addon.blender.gpu_output import filtered_output

    with filtered_output():
        os.write(2, b"EGL Error (0x3009): EGL_BAD_MATCH: Arguments are inconsistent\n")
        os.write(2, b"Error: a real problem\n")
        os.write(1, b"00:03.722  render           | Saved: '/x/.radiopt-abc.png'\n")
        os.write(1, b"a line of output\n")
        os.write(2, b"partial line without newline")
    out, err = capfd.readouterr()
    assert err == "Error: a real problem\npartial line without newline"
    assert out == "a line of output\n"


def test_the_output_filter_runs_no_python_thread_during_the_render(capfd):
    """Blender releases the GIL around a ``bpy.ops`` call; on Python 3.11 another Python thread that runs
    meanwhile (a pipe reader woken by the render's log) made a Cycles render crash with SIGSEGV in about
    one run in three. The filter must leave only the calling thread running inside its block."""
    import threading

    from radioptimization_addon.blender.gpu_output import filtered_output

    before = {t.ident for t in threading.enumerate()}
    with filtered_output():
        os.write(1, b"kept\n")
        inside = {t.ident for t in threading.enumerate()}
    assert inside <= before
    assert capfd.readouterr().out == "kept\n"


def test_cycles_render_and_the_users_own_mesh_in_the_report(tmp_path):
    """``images.cycles_samples`` in the spec adds a Cycles render of the result; the pictures also show the
    scene's own meshes with the Radiosity colours the run wrote; report.html shows both."""
    from PIL import Image

    spec = tmp_path / "s.json"
    spec.write_text(json.dumps({"version": 1, "images": {"cycles_samples": 2}}))
    rep = tmp_path / "r.json"
    proc = run_cli(SAMPLE, "--solve-only", "--spec", spec, "--images", tmp_path / "img", "--report", rep, "--quiet")
    assert proc.returncode == 0, proc.stderr
    for name in ("cycles.png", "before_colors.png"):
        pixels = np.asarray(Image.open(tmp_path / "img" / name).convert("RGB"), dtype=np.float64)
        assert pixels.shape == (600, 960, 3) and pixels.mean() > 10, name  # a lit room, not a black frame
    page = rep.with_suffix(".html").read_text()
    assert "img/cycles.png" in page and "img/before_colors.png" in page
    assert "Luminaire schedule" in page and " lm" in page
    r = json.loads(rep.read_text())
    assert r["lights"] and {"object", "type", "blender_power_W", "flux_lm", "beam_angle_deg"} <= set(r["lights"][0])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"version": 1, "images": {"cycles_samples": 0}}))
    proc = run_cli(SAMPLE, "--solve-only", "--spec", bad, "--quiet")
    assert proc.returncode == 2 and "images.cycles_samples: must lie in [1, 65536], got 0" in proc.stderr


def test_goal_targets_in_the_report_and_pictures(tmp_path):
    """Faces and work-plane targets (design.md §3): report rows say what they target and its extent,
    work_planes[] holds the grid, --images gets a picture per plane, report.html shows them."""
    plane = {"over": ["Floor"], "height": 0.1, "margin": 0.05, "spacing": 0.05}
    spec = {**SPEC, "free": SPEC["free"][:1], "constraints": [
        {"objects": ["Tall Block"], "faces": {"facing": "up"}, "quantity": "illuminance", "stat": "avg",
         "op": ">=", "value": 100},
        {"objects": ["Floor"], "faces": {"material": "White"}, "quantity": "illuminance", "stat": "avg",
         "op": ">=", "value": 50},
        {"work_plane": plane, "preset": "corridor"},
    ]}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    rep, img = tmp_path / "report.json", tmp_path / "img"
    proc = run_cli(SAMPLE, "--spec", tmp_path / "spec.json", "--report", rep, "--images", img)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(rep.read_text())
    rows = r["constraints"]
    assert [c["target"] for c in rows] == ["Tall Block (faces facing up)", "Floor (faces material 'White')",
                                           "work plane 0.1 m over Floor", "work plane 0.1 m over Floor"]
    assert rows[0]["area_m2"] == pytest.approx(0.165 * 0.165, rel=0.01)
    assert rows[1]["area_m2"] == pytest.approx(0.556 * 0.559, rel=0.01)
    (wp,) = r["work_planes"]
    assert (wp["nx"], wp["ny"]) == (round(0.456 / 0.05), round(0.459 / 0.05)) == (9, 9)
    assert rows[2]["points"] == rows[3]["points"] == 81 and [c["stat"] for c in rows[2:]] == ["avg", "uniformity"]
    lux = np.asarray(wp["values_lx"])
    assert lux.shape == (9, 9) and wp["min"] == pytest.approx(lux.min()) and wp["avg"] == pytest.approx(lux.mean())
    assert wp["uniformity"] == pytest.approx(lux.min() / lux.mean()) == pytest.approx(rows[3]["achieved"])
    assert wp["preset"]["reference"] == "EN 12464-1 Table 5.1 ref. 5.1.1" and wp["preset"]["illuminance_lx"] == 100
    assert (img / "work_plane_1.png").is_file()
    html_text = rep.with_suffix(".html").read_text()
    assert "Work planes" in html_text and "work_plane_1.png" in html_text and "Table 5.1 ref. 5.1.1" in html_text
