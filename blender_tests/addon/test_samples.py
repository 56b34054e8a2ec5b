"""Every sample scene opens, solves, and optimizes out of the box (roles and goals from its own .blend
properties, no spec file), meeting its goals; its spec JSON matches what the .blend says."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = sorted((ROOT / "sample_blends").glob("*.blend"))


def test_the_three_samples_are_there():
    assert {p.stem for p in SAMPLES} == {"conference_room", "open_office", "cornell_box"}


@pytest.mark.slow  # whole studies (~1 min): run on the 3.11 line only (pyproject.toml, lines)
@pytest.mark.parametrize("blend", SAMPLES, ids=lambda p: p.stem)
def test_sample_optimizes_out_of_the_box_and_meets_its_goals(blend, tmp_path):
    rep = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "radioptimize.py"), str(blend), "--report",
                           str(rep), "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(rep.read_text())
    assert r["elements"] > 1000 and r["result"]["method"] != "solve-only"
    # method auto's last stage: reported on the design's own model, its brightest sides recast (and at most
    # as many more per lower bound over faces: the sides that decide it)
    if r["result"]["method"] == "auto":
        lower = [c for c in r["constraints"] if c["stat"] in ("min", "uniformity") and c["op"] == ">="
                 and "work_plane" not in c]
        assert 0 < r["result"]["recast_sides"] <= 800 * (1 + len(lower))
        assert r["result"]["recast_rays"] == 8192
        assert r["result"]["start_method"].endswith("recast and polished")
    else:
        assert r["result"]["recast_sides"] == 0 and r["result"]["recast_rays"] == 0
    assert r["constraints"], "a sample must come with design goals"
    unmet = [c for c in r["constraints"] if not c["satisfied"]]
    assert not unmet, unmet
    # the sample's spec file describes the same problem as its properties
    spec = json.loads(blend.with_suffix(".json").read_text())
    assert {(v["object"], v["variable"]) for v in r["variables"]} == {(f["object"], f["variable"])
                                                                      for f in spec["free"]}
    assert [(c["quantity"], c["stat"], c["op"], c["value"]) for c in r["constraints"]] == [
        (c["quantity"], c["stat"], c["op"], c["value"]) for c in spec["constraints"]]
