"""What the pipeline gives back, on the first sample frames with a small BP: report, tables, plots,
result.blend (opened again in Blender), comparison.fbx / .glb (re-imported; GLB through the Khronos
validator)."""

import csv
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

from pipeline_jobs import N_FRAMES, small_job

VALIDATOR_VERSION = "2.0.0-dev.3.10"


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """One job run in this process; the scene it built stays for the export checks."""
    import bpy
    from sportreg.sportreg_addon.adapter import joint_heads_world
    from sportreg.sportreg_addon.pipeline import run_job
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = tmp_path_factory.mktemp("job")
    calls = []
    result = run_job(small_job(out), lambda stage, i, n, eta_s=None: calls.append((stage, i, n, eta_s)))
    heads = {}
    for name in ("sportreg_reference", "sportreg_performer"):
        ob = bpy.data.objects[name]
        bones = [b.name for b in ob.data.bones]
        heads[name] = (bones, joint_heads_world(ob, range(1, N_FRAMES + 1), bones))
    yield out, result, calls, heads
    bpy.ops.wm.read_factory_settings(use_empty=True)


def test_report_tables_and_progress(finished):
    out, result, calls, _ = finished
    assert result.status == "ok", result.message
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "ok" and report["failed_stage"] is None
    assert set(report["inputs"]) == {"reference", "camera", "video", "masks"}
    assert len(report["inputs"]["masks"]["sha256"]) == 64
    assert report["versions"]["bpy"].startswith("5.") and report["versions"]["numpy"] == np.__version__
    assert report["versions"]["sportreg"]
    assert report["parameters"]["registration"]["bp"]["n_particles"] == 10
    # The sample video runs at 9.83 fps against a 30 fps reference: handled, and said so.
    assert report["video"]["fps"] == pytest.approx(9.83, abs=0.01) and report["video"]["reference_fps"] == 30.0
    assert "9.832 fps" in report["video"]["fps_note"] and "30.000 fps" in report["video"]["fps_note"]
    eps = report["epsilon_deg"]
    assert len(eps) == N_FRAMES and all(0 <= e < 45 for e in eps)
    assert len(report["frames"]["correspondence"]) == N_FRAMES
    assert set(report["per_bone_error_deg"]) == set(report["per_bone_summary"])
    assert "LeftArm" in report["per_bone_error_deg"] and "LeftHandIndex1" not in report["per_bone_error_deg"]
    assert report["timings_s"]["stages 3-4"] > 0 and report["cache"]["stage3"] == f"0 of {N_FRAMES} frames reused"
    # Stages 2-4 ran on the MPFB2 solver body from the asset in the package (the default body model).
    from sportreg.core.body.asset import default_body_asset_path
    body = report["body_model"]
    assert (body["name"], body["requested"], body["body"]) == ("mpfb2_solver", "mpfb2_solver", "mpfb2_solver")
    assert abs(body["n_triangles"] - 3500) < 70 and body["n_parts"] == 31
    assert body["source"] == str(default_body_asset_path()) and report["parameters"]["body_model"] == "mpfb2_solver"
    assert not report["warnings"] and report["timings_s"]["body model"] < 5
    rows = list(csv.DictReader((out / "posture_error_per_frame.csv").open()))
    assert len(rows) == N_FRAMES
    np.testing.assert_allclose([float(r["posture_error_deg"]) for r in rows], eps, atol=1e-3)
    assert [int(r["reference_frame"]) for r in rows] == report["frames"]["correspondence"]
    bones = list(csv.DictReader((out / "bone_error_summary.csv").open()))
    means = [float(b["mean_deg"]) for b in bones]
    assert means == sorted(means, reverse=True) and {b["bone"] for b in bones} == set(report["per_bone_summary"])
    # Progress: every stage reported, stage 3 per frame with an ETA once a frame is done.
    stage3 = [c for c in calls if c[0] == "stage 3: posture candidates"]
    assert [c[1] for c in stage3] == list(range(N_FRAMES + 1)) and stage3[0][3] is None and stage3[1][3] >= 0
    assert calls[-1][:3] == ("done", 1, 1)


def test_plots_are_drawn(finished):
    import cv2
    out = finished[0]
    curve = cv2.imread(str(out / "error_curve.png"))
    assert curve is not None and curve.shape == (420, 900, 3)
    assert (np.abs(curve.astype(int) - (40, 40, 40)).sum(axis=-1) < 30).sum() > 200  # the d_B line is there
    frames = cv2.imread(str(out / "registration_frames.png"))
    assert frames.shape == (3 * 240, N_FRAMES * 320, 3)  # overlay, front, side rows
    front = frames[240:480]
    assert (front.astype(int).sum(axis=-1) > 500).sum() > 300  # the reference skeleton, light grey, drawn


def test_result_blend_holds_the_registration(finished):
    import bpy
    out = finished[0]
    report = json.loads((out / "report.json").read_text())
    bpy.ops.wm.open_mainfile(filepath=str(out / "result.blend"))
    try:
        scene = bpy.context.scene
        assert scene.frame_start == 1 and scene.frame_end == N_FRAMES
        assert scene.render.fps / scene.render.fps_base == pytest.approx(9.832, abs=1e-3)
        cam = bpy.data.objects["sportreg_camera"]
        assert scene.camera == cam and cam.data.background_images[0].source == "MOVIE_CLIP"
        clip = cam.data.background_images[0].clip
        assert clip.frame_duration == 40 and clip.frame_start == 1
        perf = bpy.data.objects["sportreg_performer"]
        bodies = [ch for ch in bpy.data.objects if ch.type == "MESH" and ch.parent == perf]
        assert bodies and bodies[0].data.materials[0].name == "sportreg_performer_body"
        ref = bpy.data.objects["sportreg_reference"]
        assert ref.animation_data.action.name == "sportreg_reference_action"
        assert "sportreg_reference_motion" in bpy.data.actions
        alts = [ob for ob in bpy.data.objects if ob.name.startswith("sportreg_candidate_")]
        assert len(alts) == 2 and all(ob.animation_data.action for ob in alts)
        # Errors as animated custom properties: the curve gives back report.json's values on each frame.
        for f in range(N_FRAMES):
            scene.frame_set(f + 1)
            assert perf["posture_error_deg"] == pytest.approx(report["epsilon_deg"][f], abs=1e-4)
            assert perf.pose.bones["LeftArm"]["error_deg"] == pytest.approx(
                report["per_bone_error_deg"]["LeftArm"][f], abs=1e-4)
        # Bone colours by mean error: the worst bone is the reddest.
        worst = next(iter(report["per_bone_summary"]))
        best = list(report["per_bone_summary"])[-1]
        red = {b.name: b.color.custom.normal[0] - b.color.custom.normal[1] for b in perf.data.bones}
        assert perf.data.bones[worst].color.palette == "CUSTOM" and red[worst] >= red[best]
        assert perf.data.show_bone_colors
    finally:
        bpy.ops.wm.read_factory_settings(use_empty=True)


@pytest.mark.parametrize("suffix", ["fbx", "glb"])
def test_comparison_exports_reimport_within_a_millimetre(finished, suffix):
    import bpy
    from sportreg.sportreg_addon.adapter import joint_heads_world
    out, _, _, heads = finished
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    # glTF stores seconds: import at the video's rate, as the file was written.
    scene.render.fps, scene.render.fps_base = 10, 10 / 9.831932773109244
    if suffix == "fbx":
        bpy.ops.import_scene.fbx(filepath=str(out / "comparison.fbx"), anim_offset=0.0)
    else:
        bpy.ops.import_scene.gltf(filepath=str(out / "comparison.glb"))
    frames = np.arange(1, N_FRAMES + 1, dtype=float)
    if suffix == "fbx":
        # The file holds seconds (frame / 9.83 fps); Blender's FBX importer converts them with the integer
        # fps and ignores fps_base, so frame f comes back at f * 10 / 9.83.
        frames = frames * scene.render.fps_base
    try:
        arms = {ob.name: ob for ob in bpy.data.objects if ob.type == "ARMATURE"}
        assert set(heads) <= set(arms), sorted(arms)
        for name, (bones, want) in heads.items():
            got = joint_heads_world(arms[name], frames, bones)
            assert np.abs(got - want).max() < 1e-3, name
        meshes = [ob for ob in bpy.data.objects if ob.type == "MESH" and ob.name != "Icosphere"]
        assert len(meshes) > 20  # both bodies came along
    finally:
        bpy.ops.wm.read_factory_settings(use_empty=True)


def _validator_dir():
    """gltf-validator (npm) in a cache folder outside the repository, installed when missing."""
    root = Path(os.environ.get("SPORTREG_NPM_CACHE", Path(tempfile.gettempdir()) / "sportreg-gltf-validator"))
    if not (root / "node_modules" / "gltf-validator" / "package.json").is_file():
        if shutil.which("npm") is None:
            pytest.fail("npm is needed to install the Khronos glTF validator (gltf-validator)")
        root.mkdir(parents=True, exist_ok=True)
        subprocess.run(["npm", "install", "--no-audit", "--no-fund", "--prefix", str(root),
                        f"gltf-validator@{VALIDATOR_VERSION}"], check=True, capture_output=True, timeout=300)
    return root


def test_comparison_glb_passes_the_khronos_validator(finished):
    root = _validator_dir()
    script = ("const v = require('gltf-validator'); const fs = require('fs');"
              "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[1])))"
              ".then(r => console.log(JSON.stringify(r.issues)))"
              ".catch(e => { console.error(e); process.exit(1); });")
    res = subprocess.run(["node", "-e", script, str(finished[0] / "comparison.glb")], capture_output=True, text=True,
                         timeout=120, env=dict(os.environ, NODE_PATH=str(root / "node_modules")))
    assert res.returncode == 0, res.stderr
    issues = json.loads(res.stdout)
    assert issues["numErrors"] == 0, issues["messages"]
    assert issues["numWarnings"] == 0, issues["messages"]
