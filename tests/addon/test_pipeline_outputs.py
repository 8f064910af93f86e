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

from pipeline_jobs import CASE, N_FRAMES, small_job

VALIDATOR_VERSION = "2.0.0-dev.3.10"


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """One job run in this process; the scene it built stays for the export checks."""
    import bpy
    from sportreg.sportreg_addon.adapter import joint_heads_world
    from sportreg.sportreg_addon.pipeline import run_job
    from sportreg.core.job import PhaseSettings
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = tmp_path_factory.mktemp("job")
    calls = []
    # A user's event at reference frame 4 (inside the 3-frame clip) beside the detected ones (the sample's still
    # poses, beyond the clip).
    job = small_job(out, phases=PhaseSettings(event_frames={"address": 4.0}), truth_dir=str(CASE))
    result = run_job(job, lambda stage, i, n, eta_s=None: calls.append((stage, i, n, eta_s)))
    heads = {}
    for name in ("reference_armature", "performer_armature"):
        ob = bpy.data.objects[name]
        bones = [b.name for b in ob.data.bones]
        heads[name] = (bones, joint_heads_world(ob, range(1, N_FRAMES + 1), bones))
    # The bodies as the exports left them in the scene (the GLB export unparents them for a while).
    bodies = {name: (bpy.data.objects[name].parent.name, np.array(bpy.data.objects[name].matrix_world))
              for name in ("reference_body", "performer_body")}
    yield out, result, calls, heads, bodies
    bpy.ops.wm.read_factory_settings(use_empty=True)


def test_report_tables_and_progress(finished):
    out, result, calls, *_ = finished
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


def test_phases_joint_angles_and_noise_band(finished):
    out = finished[0]
    report = json.loads((out / "report.json").read_text())
    phases = report["phases"]
    assert phases["status"] == "ok" and phases["motion"] == "generic" and phases["handedness"] is None
    c = report["frames"]["correspondence"]
    by_name = {e["name"]: e for e in phases["events"]}
    assert set(e["source"] for e in phases["events"]) == {"detected", "user"}
    first = next((i for i, ci in enumerate(c) if ci >= 4.0), None)
    assert by_name["address"] == {"name": "address", "reference_frame": 4.0, "video_frame": first, "source": "user"}
    assert by_name["still_1"]["video_frame"] is None and "Not in the video clip" in phases["message"]
    # Per phase in the clip: every scored bone's error and band, every joint angle's difference.
    diffs = report["phase_differences"]
    assert set(diffs) == {e["name"] for e in phases["events"] if e["video_frame"] is not None}
    address = diffs["address"]
    assert set(address["bones"]) == set(report["per_bone_error_deg"])
    assert address["bones"]["LeftArm"]["error_deg"] == pytest.approx(report["per_bone_error_deg"]["LeftArm"][first])
    assert 0 <= address["joint_angles"]["left_elbow.flexion_deg"]["performer_deg"] < 180
    rows = list(csv.DictReader((out / "phase_differences.csv").open()))
    assert {r["kind"] for r in rows} == {"bone_error", "angle_difference"}
    assert len([r for r in rows if r["phase"] == "address" and r["kind"] == "bone_error"]) == len(address["bones"])
    # joint_angles.csv: performer, expert and their difference per video frame.
    angles = list(csv.DictReader((out / "joint_angles.csv").open()))
    assert len(angles) == N_FRAMES
    for prefix in ("performer", "expert", "difference"):
        assert f"{prefix}.left_elbow.flexion_deg" in angles[0] and f"{prefix}.pelvis.rotation_deg" in angles[0]
    r0 = angles[first]
    assert float(r0["difference.left_knee.flexion_deg"]) == pytest.approx(
        float(r0["performer.left_knee.flexion_deg"]) - float(r0["expert.left_knee.flexion_deg"]), abs=2e-3)
    # The noise band: in registration.npz, and a flag per bone in the per-bone table.
    reg = np.load(out / "registration.npz")
    band, err = reg["per_bone_band_deg"], reg["per_bone_error_deg"]
    assert band.shape == err.shape == (N_FRAMES, len(reg["joint_names"]))
    assert np.array_equal(np.isfinite(band), np.isfinite(err)) and (band[np.isfinite(band)] > 0).all()
    table = list(csv.DictReader((out / "posture_error_per_bone.csv").open()))
    j = list(reg["joint_names"]).index("LeftArm")
    assert [int(r["LeftArm_within_noise"]) for r in table] == [int(e < b) for e, b in zip(err[:, j], band[:, j])]
    np.testing.assert_allclose([float(r["LeftArm_band_deg"]) for r in table], band[:, j], atol=1e-3)
    # With the truth (the sample case), the band's calibration is measured.
    fig = report["figures"]["stages34"]
    assert 0 <= fig["band_coverage"] <= 1 and fig["band_pairs"] > 0


def test_plots_are_drawn(finished):
    import cv2
    out = finished[0]
    curve = cv2.imread(str(out / "error_curve.png"))
    assert curve is not None and curve.shape == (420, 900, 3)
    assert (np.abs(curve.astype(int) - (40, 40, 40)).sum(axis=-1) < 30).sum() > 200  # the d_B line is there
    frames = cv2.imread(str(out / "registration_frames.png"))
    assert frames.shape == (3 * 240, N_FRAMES * 320, 3)  # overlay, front, side rows
    table = cv2.imread(str(out / "phase_table.png"))  # rows bones, one column per phase in the clip
    assert table is not None and table.shape[0] > 300 and table.shape[1] >= 130 + 104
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
        perf = bpy.data.objects["performer_armature"]
        assert bpy.data.objects["performer_body"].data.materials[0].name == "performer_body"
        ref = bpy.data.objects["reference_armature"]
        assert ref.animation_data.action.name == "reference_action"
        assert "reference_recorded_motion" in bpy.data.actions
        alts = [ob for ob in bpy.data.objects if ob.name.startswith("candidate_")]
        assert len(alts) == 2 and all(ob.animation_data.action for ob in alts)
        assert all(ob.type == "ARMATURE" and not ob.children for ob in alts)
        assert {ob.users_collection[0].name for ob in alts} == {"sportreg_candidates"}
        assert bpy.data.collections["sportreg_candidates"].hide_viewport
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


def _evaluated_world(ob):
    import bpy
    ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
    co = np.empty(len(ev.data.vertices) * 3)
    ev.data.vertices.foreach_get("co", co)
    mw = np.array(ev.matrix_world)
    return co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3]


def _vertex_weights(body):
    """(V, groups) weights read back vertex by vertex from the mesh."""
    w = np.zeros((len(body.data.vertices), len(body.vertex_groups)))
    for v in body.data.vertices:
        for g in v.groups:
            w[v.index, g.group] = g.weight
    return w


def test_result_blend_one_skinned_body_per_character(finished):
    import bpy
    from sportreg.core.body.skeleton import forward_kinematics
    from sportreg.core.body.skinned import skinned_body
    from sportreg.sportreg_addon.adapter import postures_from_armature, skeleton_from_armature
    bpy.ops.wm.open_mainfile(filepath=str(finished[0] / "result.blend"))
    try:
        scene = bpy.context.scene
        # The root holds the characters' collection (camera included) and the excluded import leftovers only.
        assert not scene.collection.objects
        assert {c.name for c in scene.collection.children} == {"sportreg", "sportreg_import"}
        assert {ob.name for ob in bpy.data.collections["sportreg"].objects} == {
            "reference_armature", "reference_body", "performer_armature", "performer_body", "sportreg_camera"}
        imported = bpy.data.collections["sportreg_import"]
        assert [(ob.name, ob.type) for ob in imported.objects] == [("sample_swing", "ARMATURE")]
        assert scene.view_layers[0].layer_collection.children["sportreg_import"].exclude
        assert sorted(ob.name for ob in bpy.data.objects if ob.type == "MESH") == ["performer_body", "reference_body"]
        for role in ("reference", "performer"):
            arm, body = bpy.data.objects[f"{role}_armature"], bpy.data.objects[f"{role}_body"]
            assert body.parent == arm and body.parent_type == "OBJECT" and len(body.data.vertices) == 13380
            assert [(m.type, m.object) for m in body.modifiers] == [("ARMATURE", arm)]
            deforming = {b.name for b in arm.data.bones if b.use_deform}
            assert deforming == set(arm.data.bones.keys())  # the MPFB2 body binds every CMU joint
            groups = [g.name for g in body.vertex_groups]
            assert set(groups) == deforming
            w = _vertex_weights(body)
            np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
            # Blender deforms the mesh as core's linear blend skinning of the same body and pose does.
            skeleton = skeleton_from_armature(arm)
            fk = forward_kinematics(skeleton, postures_from_armature(arm, skeleton, 1, N_FRAMES))
            core_body = skinned_body(skeleton)
            hand = groups.index("LeftHand")
            near = int(np.argmax(w[:, hand]))  # a vertex of the left hand
            at, in_hand = [], []
            for f in (1, N_FRAMES):
                scene.frame_set(f)
                world = _evaluated_world(body)
                np.testing.assert_allclose(world, core_body.posed_vertices(skeleton, fk, f - 1), atol=1e-4)
                m = np.array(arm.matrix_world) @ np.array(arm.pose.bones["LeftHand"].matrix)
                at.append(world[near])
                in_hand.append(np.linalg.inv(m) @ np.append(world[near], 1.0))
            assert np.linalg.norm(at[1] - at[0]) > 0.01, role  # the hand moves between the frames ...
            assert np.linalg.norm(in_hand[1] - in_hand[0]) < 0.003, role  # ... and the vertex goes with it
    finally:
        bpy.ops.wm.read_factory_settings(use_empty=True)


@pytest.mark.parametrize("suffix", ["fbx", "glb"])
def test_comparison_exports_reimport_within_a_millimetre(finished, suffix):
    import bpy
    from bpy_extras import anim_utils
    from sportreg.sportreg_addon.adapter import joint_heads_world
    out, _, _, heads, bodies = finished
    for name, (parent, world) in bodies.items():
        assert parent == name.replace("_body", "_armature") and np.allclose(world, np.eye(4)), name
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
        assert set(heads) == set(arms), sorted(arms)
        for name, (bones, want) in heads.items():
            got = joint_heads_world(arms[name], frames, bones)
            assert np.abs(got - want).max() < 1e-3, name
            ad = arms[name].animation_data
            channelbag = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
            # A key per video frame (the glTF importer keeps only the ends of a constant channel).
            assert max(len(fc.keyframe_points) for fc in channelbag.fcurves) == N_FRAMES, name
        # One skinned body per armature (the glTF importer adds "Icosphere" meshes as bone shapes).
        meshes = {ob.name: ob for ob in bpy.data.objects if ob.type == "MESH" and not ob.name.startswith("Icosphere")}
        assert set(meshes) == {"reference_body", "performer_body"}
        for name, body in meshes.items():
            arm = arms[name.replace("_body", "_armature")]
            assert body.parent == arm and [(m.type, m.object) for m in body.modifiers] == [("ARMATURE", arm)]
            assert len(body.data.vertices) == 13380 and {g.name for g in body.vertex_groups} == set(heads[arm.name][0])
            posed = []
            for f in (frames[0], frames[-1]):
                scene.frame_set(int(round(f)))
                posed.append(_evaluated_world(body))
            assert np.linalg.norm(posed[1] - posed[0], axis=1).max() > 0.01, name  # the skin follows the motion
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
