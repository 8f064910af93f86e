"""The add-on's UI in real bpy on the embedded sample scene: set up, run (a background process running the
same pipeline as the batch), inspect, export, and a Workbench render of the result frame."""

import json
import os
import shutil
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import sportreg  # noqa: E402
from sportreg.core.camera.pinhole import load_camera_json  # noqa: E402
from sportreg.core.body.posture_error import posture_error_deg  # noqa: E402
from sportreg.core.io.video import read_masks, read_video  # noqa: E402
from sportreg.sportreg_addon import background_job, run_driver, ui_results  # noqa: E402
from sportreg.sportreg_addon.adapter import camera_from_blender  # noqa: E402
from sportreg_paths import REPO  # noqa: E402

SAMPLE = REPO / "sample_scenes" / "sample_swing.bvh"
CASE = REPO / "sample_scenes" / "performer"
N_FRAMES = 3  # stage 3 costs seconds per video frame
REPORT_PNG = REPO / "output" / "test_ui" / "result_frame.png"  # kept for a person to look at (git-ignored)


def _set_up(scene, out_dir):
    props = scene.sportreg
    props.reference_path = str(SAMPLE)
    props.video_path = str(CASE / "video.mp4")
    props.camera_path = str(CASE / "case.json")
    props.masks_path = str(CASE / "truth.npz")
    props.truth_dir = str(CASE)
    props.max_video_frames = N_FRAMES
    props.output_dir = str(out_dir)
    return props


def _figures(summary):
    """The report's figures without timings (which differ between any two runs)."""
    def strip(d):
        return {k: strip(v) if isinstance(v, dict) else v for k, v in d.items() if k != "timings_s"}
    return strip(summary["figures"])


@pytest.fixture(scope="module")
def batch_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("batch")
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(out / "blender_user"))
    res = subprocess.run([sys.executable, str(REPO / "scripts" / "sportreg_batch.py"), "--reference", str(SAMPLE),
                          "--out", str(out), "--masks", str(CASE / "truth.npz"), "--camera", str(CASE / "case.json"),
                          "--video", str(CASE / "video.mp4"), "--truth", str(CASE), "--max-video-frames",
                          str(N_FRAMES)], capture_output=True, text=True, timeout=300, env=env, cwd=REPO)
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture(scope="module")
def ui_run(tmp_path_factory):
    """"Run All" from the UI on the sample, once for the module: (output dir, operator result, status text)."""
    out = tmp_path_factory.mktemp("ui_run")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sportreg.register()
    try:
        props = _set_up(bpy.context.scene, out)
        assert bpy.ops.sportreg.import_reference() == {"FINISHED"}
        assert bpy.ops.sportreg.load_video() == {"FINISHED"}
        assert bpy.ops.sportreg.load_camera() == {"FINISHED"}
        result = bpy.ops.sportreg.run_all()
        status, loaded = props.job_status, props.performer_armature is not None
    finally:
        sportreg.unregister()
        bpy.ops.wm.read_factory_settings(use_empty=True)
    return out, result, status, loaded


@pytest.fixture
def registered(clean_scene):
    sportreg.register()
    yield clean_scene
    sportreg.unregister()


@pytest.mark.slow
def test_run_all_from_the_ui_gives_the_batch_figures(ui_run, batch_dir):
    out, result, status, loaded = ui_run
    assert result == {"FINISHED"} and status.startswith("Done: ") and loaded
    ui, batch = (json.loads((d / "report.json").read_text()) for d in (out, batch_dir))
    assert ui["status"] == batch["status"] == "ok"
    assert ui["figures"]["stage2"]["n_video_frames"] == N_FRAMES
    assert _figures(ui) == _figures(batch)
    for name in ("registration.npz", "alignment.npz"):
        a, b = np.load(out / name), np.load(batch_dir / name)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name}:{key}")
    # The child reported its progress, stage by stage, up to "done".
    lines = [json.loads(ln) for ln in (out / background_job.PROGRESS_FILE).read_text().splitlines()]
    assert lines[0]["stage"] == "import reference" and lines[-1]["stage"] == "done"
    assert any(ln["stage"].startswith("stage 3") and ln["i"] == ln["n"] == 3 for ln in lines)
    # The add-on's run wrote comparison.mp4 as the batch did (the same pipeline, on by default).
    for folder in (out, batch_dir):
        cap = cv2.VideoCapture(str(folder / "comparison.mp4"))
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == N_FRAMES and cap.read()[0]
        cap.release()
    assert ui["figures"]["comparison_video"]["codec"] == "h264"  # and its figures equal the batch's (above)


def test_register_and_unregister_twice_leave_nothing_behind(clean_scene):
    before_handlers = len(bpy.app.handlers.frame_change_post)
    for _ in range(2):
        sportreg.register()
        assert hasattr(bpy.types.Scene, "sportreg")
        assert bpy.types.SPORTREG_PT_inspect.bl_category == "SportReg"
        assert len(bpy.app.handlers.frame_change_post) == before_handlers + 1
        bpy.ops.wm.read_homefile(use_empty=True)  # opening a file keeps the (persistent) colouring handler
        assert len(bpy.app.handlers.frame_change_post) == before_handlers + 1
        sportreg.unregister()
        assert not hasattr(bpy.types.Scene, "sportreg")
        assert not [n for n in dir(bpy.types) if n.startswith("SPORTREG_")]
        assert len(bpy.app.handlers.frame_change_post) == before_handlers
        with pytest.raises(AttributeError):
            bpy.ops.sportreg.run_all()


def test_every_property_has_a_sentence_description_with_units(registered):
    props = registered.sportreg
    for prop in props.bl_rna.properties:
        if prop.identifier in ("rna_type", "name"):
            continue
        assert len(prop.description.split()) >= 5, prop.identifier
    for name in ("window_factor_k", "initial_yaw_deg", "smoothness_per_deg", "comparison_offset_m", "error_scale_deg",
                 "max_video_frames", "n_candidates"):
        desc = props.bl_rna.properties[name].description
        assert any(u in desc for u in ("degree", "metre", "count", "no unit", "frames")), (name, desc)


def test_set_up_operators_on_the_sample(registered, tmp_path):
    scene = registered
    props = _set_up(scene, tmp_path)
    assert bpy.ops.sportreg.import_reference() == {"FINISHED"}
    assert props.reference_armature.type == "ARMATURE"
    assert bpy.ops.sportreg.load_video() == {"FINISHED"}
    fps = scene.render.fps / scene.render.fps_base
    assert fps == pytest.approx(json.loads((CASE / "case.json").read_text())["video_fps"], abs=1e-3)
    assert (scene.frame_start, scene.frame_end) == (1, 40)
    cam = props.camera_object
    bg = cam.data.background_images[0]
    assert bg.source == "MOVIE_CLIP" and bg.clip.frame_duration == 40 and cam.data.show_background_images
    assert bpy.ops.sportreg.load_camera() == {"FINISHED"}
    assert props.camera_object == cam and scene.camera == cam
    case_cam = load_camera_json(CASE / "case.json")
    ours = camera_from_blender(cam, scene)
    pts = np.array([[0.0, 0.0, 1.0], [0.5, 0.3, 1.7], [-0.4, -0.2, 0.1]])
    np.testing.assert_allclose(ours.project(pts)[0], case_cam.project(pts)[0], atol=0.01)
    # The mask preview is the masks file's frame at the current scene frame.
    scene.frame_set(5)
    assert bpy.ops.sportreg.preview_mask() == {"FINISHED"}
    img = bpy.data.images["sportreg_mask_preview"]
    shown = np.array(img.pixels[:]).reshape(240, 320, 4)[::-1, :, 3] > 0
    assert np.array_equal(shown, read_masks(CASE / "truth.npz")[4])
    # Segmentation of the scene's frame range (the sample's flat backdrop as the clean plate) becomes the masks.
    frames, _ = read_video(CASE / "video.mp4")
    border = np.concatenate([frames[0][:, :4].reshape(-1, 3), frames[0][:, -4:].reshape(-1, 3)])
    cv2.imwrite(str(tmp_path / "plate.png"), np.tile(np.median(border, axis=0).astype(np.uint8), (240, 320, 1)))
    props.clean_plate_path = str(tmp_path / "plate.png")
    scene.frame_start, scene.frame_end = 3, 12
    assert bpy.ops.sportreg.segment_video() == {"FINISHED"}
    assert props.masks_path == str(tmp_path / "segmented_masks.npz") and props.mask_source == "MASKS"
    segmented, truth = read_masks(props.masks_path), read_masks(CASE / "truth.npz")
    assert segmented.shape == truth.shape and not segmented[:2].any() and not segmented[12:].any()
    iou = (segmented[4] & truth[4]).sum() / (segmented[4] | truth[4]).sum()
    assert iou > 0.85
    shown = np.array(img.pixels[:]).reshape(240, 320, 4)[::-1, :, 3] > 0
    assert np.array_equal(shown, segmented[4])
    # Run with "Segment the Video": the background job gets the video and no masks.
    props.mask_source = "SEGMENT"
    settings = run_driver.job_settings(bpy.context, 2)
    assert settings["masks_path"] is None and settings["video_path"] == str(CASE / "video.mp4")
    job = background_job.job_from_settings(settings)
    assert job.masks_path is None and job.clean_plate_path == str(tmp_path / "plate.png")
    props.mask_source = "MASKS"
    assert bpy.ops.sportreg.create_camera() == {"FINISHED"}
    new_cam = props.camera_object
    assert new_cam != cam and props.camera_source == "OBJECT"
    # The created camera sees the reference: its joints project inside the image.
    heads = np.array([props.reference_armature.matrix_world @ pb.head for pb in props.reference_armature.pose.bones])
    uv, depth = camera_from_blender(new_cam, scene).project(heads)
    assert (depth > 0).all() and camera_from_blender(new_cam, scene).in_image(uv).all()


def test_greyed_out_operators_say_why(registered):
    messages = {
        "run_all": "Choose the reference motion",
        "load_video": "Choose the performer's video file first",
        "load_results": "No registration.npz",
        "jump_worst_frame": "Load the results first",
        "export_comparison": "Load the results first",
        "cancel_run": "No registration job is running",
        "create_camera": "Import or pick the reference armature first",
    }
    registered.sportreg.output_dir = "/nonexistent/sportreg"
    for op, message in messages.items():
        with pytest.raises(RuntimeError, match=message):
            getattr(bpy.ops.sportreg, op)()
    registered.sportreg.reference_path = str(SAMPLE)
    with pytest.raises(RuntimeError, match="Stages 2-4 need the performer's masks"):
        bpy.ops.sportreg.run_alignment()


def test_errors_reach_the_user_as_reports(registered, tmp_path):
    props = _set_up(registered, tmp_path)
    props.masks_path = str(tmp_path / "missing.npz")
    with pytest.raises(RuntimeError, match=r"missing\.npz: mask file not found"):
        bpy.ops.sportreg.run_alignment()
    assert props.job_status.startswith("Failed: ") and not props.job_running
    props.video_path = str(tmp_path / "no_video.mp4")
    with pytest.raises(RuntimeError, match=r"no_video\.mp4: video file not found"):
        bpy.ops.sportreg.load_video()


def _drive(driver, until=None, timeout_s=120):
    """Tick the run driver as the modal operator's timer does, until it ends or ``until()`` holds."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        result = driver.step()
        if result != {"RUNNING_MODAL"} or (until is not None and until()):
            return result
        time.sleep(0.1)
    raise AssertionError("the background job did not end in time")


def test_stage_1_through_the_modal_driver(registered, tmp_path):
    """The modal operator's path (start, then one step per timer tick) on stage 1, with the picked Blender
    camera (written to camera.json) and the picked armature instead of a reference file."""
    props = _set_up(registered, tmp_path)
    assert bpy.ops.sportreg.import_reference() == {"FINISHED"}
    assert bpy.ops.sportreg.load_camera() == {"FINISHED"}
    props.camera_source, props.reference_path = "OBJECT", ""
    reports = []
    driver = run_driver.RunDriver(bpy.context, 1, lambda level, msg: reports.append((level, msg))).start()
    assert props.job_running and props.job_status.startswith("Running reference")
    assert _drive(driver) == {"FINISHED"}, reports
    assert not props.job_running and props.job_progress == 1.0 and props.job_status.startswith("Done: ")
    assert reports == [({"INFO"}, reports[0][1])] and "reference_armature.blend" in reports[0][1]
    summary = json.loads((tmp_path / "report.json").read_text())
    assert summary["status"] == "ok" and "stage2" not in summary["figures"]
    assert summary["figures"]["reference"]["n_frames"] == 120
    assert summary["figures"]["reference"]["joints_visible_fraction"] == 1.0
    ref = np.load(tmp_path / "reference.npz")
    np.testing.assert_allclose(ref["camera_K"], load_camera_json(CASE / "case.json").K, atol=1e-6)


def test_a_poor_match_reaches_the_user_as_a_warning(registered, tmp_path, address_only_reference):
    """Stage 2 of the sample's video against a reference that does not swing: the run ends, with a warning."""
    props = _set_up(registered, tmp_path)
    props.reference_path = str(address_only_reference)
    props.max_video_frames = 40  # the whole clip: a few frames show too little motion to judge the match by
    reports = []
    driver = run_driver.RunDriver(bpy.context, 2, lambda level, msg: reports.append((level, msg))).start()
    assert _drive(driver) == {"FINISHED"}, reports
    warnings = [msg for level, msg in reports if level == {"WARNING"}]
    assert any("does not match the reference" in msg for msg in warnings), reports


def test_cancel_stops_the_background_job(registered, tmp_path):
    props = _set_up(registered, tmp_path)
    props.max_video_frames, props.save_blend = 20, False
    reports = []
    driver = run_driver.RunDriver(bpy.context, 4, lambda level, msg: reports.append((level, msg))).start()
    try:
        result = _drive(driver, until=lambda: props.job_status.split(" ", 1)[-1].startswith("stage 2"))
        assert result == {"RUNNING_MODAL"}, reports  # stages 2-4 on 20 frames take far longer than this
        assert bpy.ops.sportreg.cancel_run() == {"FINISHED"}
        assert _drive(driver) == {"CANCELLED"}
    finally:
        driver.job.cancel()
    assert props.job_status == "Cancelled" and not props.job_running and reports[0][0] == {"WARNING"}
    assert driver.job.process.returncode != 0 and not (tmp_path / "registration.npz").exists()
    with pytest.raises(RuntimeError, match="No registration job is running"):
        bpy.ops.sportreg.cancel_run()
    lines = [json.loads(ln) for ln in (tmp_path / background_job.PROGRESS_FILE).read_text().splitlines()]
    assert [ln["stage"] for ln in lines[:4]] == ["import reference", "read video", "camera", "reference outputs"]
    assert all(a["i"] <= b["i"] for a, b in zip(lines, lines[1:]))


def test_bad_solver_settings_are_refused_before_the_child_starts(registered, tmp_path):
    _set_up(registered, tmp_path)
    settings = run_driver.job_settings(bpy.context, 2) | {"k": -1.0}
    with pytest.raises(sportreg.core.errors.ParameterError, match="`k` must be positive"):
        background_job.BackgroundJob(settings, run_driver.PACKAGE)
    assert not (tmp_path / background_job.JOB_FILE).exists()
    # The panel's body model reaches the job; an unknown one is refused by the job, naming the setting.
    settings = run_driver.job_settings(bpy.context, 2)
    assert settings["body_model"] == "mpfb2_solver"
    registered.sportreg.body_model = "mannequin"
    assert background_job.job_from_settings(run_driver.job_settings(bpy.context, 2)).body_model == "mannequin"
    with pytest.raises(sportreg.core.errors.ParameterError, match="`body_model` must be one of mpfb2_solver, "):
        background_job.BackgroundJob(settings | {"body_model": "capsules"}, run_driver.PACKAGE)
    # The phase settings and the working height reach the job; a mistyped event frame is refused, naming the field.
    props = registered.sportreg
    props.phase_motion, props.handedness, props.phase_frames = "golf", "left", "top=64, impact = 80.5"
    props.working_person_height_px = 120
    job = background_job.job_from_settings(run_driver.job_settings(bpy.context, 2))
    assert job.phases.motion == "golf" and job.phases.handedness == "left"
    assert job.phases.event_frames == {"top": 64.0, "impact": 80.5} and job.working_person_height_px == 120
    props.handedness, props.phase_frames = "auto", ""
    job = background_job.job_from_settings(run_driver.job_settings(bpy.context, 2))
    assert job.phases.handedness is None and job.phases.event_frames == {}
    # The camera solve's settings: on with no prior by default; a field of view the user knows is its prior.
    assert job.camera_solve.enabled and job.camera_fov_deg is None
    props.camera_solve, props.camera_fov_deg = False, 42.0
    job = background_job.job_from_settings(run_driver.job_settings(bpy.context, 2))
    assert not job.camera_solve.enabled and job.camera_fov_deg == 42.0
    props.camera_solve, props.camera_fov_deg = True, 0.0
    props.phase_frames = "top 64"
    with pytest.raises(sportreg.core.errors.ParameterError, match="Phase Frames 'top 64': expected NAME=FRAME"):
        run_driver.job_settings(bpy.context, 2)


def _load(scene, ui_run):
    out = ui_run[0]
    scene.sportreg.results_dir = str(out)
    assert bpy.ops.sportreg.load_results() == {"FINISHED"}
    return out, scene.sportreg.performer_armature, scene.sportreg.matched_reference_armature


def test_inspect_errors_colours_and_worst_frames(registered, ui_run):
    scene = registered
    out, perf, ref = _load(scene, ui_run)
    reg = np.load(out / "registration.npz")
    names = list(reg["joint_names"])
    for i in range(N_FRAMES):
        scene.frame_set(1 + i)
        mean, bones = ui_results.frame_errors(perf, scene.frame_current)
        assert mean == pytest.approx(reg["frame_error_deg"][i], abs=1e-4)
        scored = {n: e for n, e in zip(names, reg["per_bone_error_deg"][i]) if np.isfinite(e)}
        assert bones == pytest.approx(scored, abs=1e-6)
        # Animated custom properties (the Graph Editor's curves) follow the frame.
        assert perf[ui_results.FRAME_ERROR_PROP] == pytest.approx(reg["frame_error_deg"][i], abs=1e-4)
        worst = max(scored, key=scored.get)
        assert perf.pose.bones[worst][ui_results.BONE_ERROR_PROP] == pytest.approx(scored[worst], abs=1e-4)
        # Bone and body-part colours are the error colours of this frame.
        expect = ui_results.error_colour(scored[worst], scene.sportreg.error_scale_deg)
        assert tuple(perf.pose.bones[worst].color.custom.normal) == pytest.approx(expect[:3], abs=1 / 255)  # bytes
        part = next(c for c in perf.children if c.parent_bone == worst)
        assert tuple(part.color) == pytest.approx(expect, abs=1e-6)
    order = np.argsort(-reg["frame_error_deg"], kind="stable")
    for rank in range(N_FRAMES):
        assert bpy.ops.sportreg.jump_worst_frame(rank=rank) == {"FINISHED"}
        assert scene.frame_current == 1 + order[rank]
    # The matched reference is B_C(t') (d_B 0 to the reference frame C(t')) and moves with the offset.
    from sportreg.sportreg_addon.adapter import postures_from_armature
    res = ui_results.LoadedResults(out)
    shown = postures_from_armature(ref, res.skeleton, 1, N_FRAMES)
    assert posture_error_deg(res.skeleton, res.reference.select(reg["correspondence"]), shown).mean_deg.max() < 0.01
    scene.sportreg.comparison_offset_m = 1.0
    assert ref.location.x == pytest.approx(1.0)
    # registration.npz holds every frame's candidates: the chosen one is there, one past the last is not.
    f = scene.frame_current
    chosen = int(reg["chosen_candidate"][f - 1])
    assert bpy.ops.sportreg.set_candidate(candidate=chosen) == {"FINISHED"}
    assert ui_results.frame_errors(perf, f)[0] == pytest.approx(reg["frame_error_deg"][f - 1], abs=1e-4)
    with pytest.raises(RuntimeError, match=f"has no candidate {ui_results.n_candidates(perf, f)}"):
        bpy.ops.sportreg.set_candidate(candidate=ui_results.n_candidates(perf, f))


def test_switching_to_another_candidate(registered, ui_run, tmp_path):
    """With candidate postures in registration.npz (made here: candidate 1 of every frame is the matched
    reference posture itself), switching a frame to it shows that posture and its error (~0 deg)."""
    out = tmp_path / "with_candidates"
    shutil.copytree(ui_run[0], out, ignore=shutil.ignore_patterns("*.blend"))
    res = ui_results.LoadedResults(out)
    reg = dict(np.load(out / "registration.npz"))
    n, j = res.n_video_frames, res.skeleton.n_joints
    roots, rots = np.full((n, 3, 3), np.nan), np.full((n, 3, j, 4), np.nan)
    roots[:, 0], rots[:, 0] = res.performer.root_translation_m, res.performer.local_rotations_wxyz
    roots[:, 1], rots[:, 1] = res.matched_reference.root_translation_m, res.matched_reference.local_rotations_wxyz
    reg.update(candidate_root_translation_m=roots, candidate_local_rotations_wxyz=rots)  # replaces the run's own
    np.savez(out / "registration.npz", **reg)
    scene = registered
    _load(scene, (out,))
    perf = scene.sportreg.performer_armature
    scene.frame_set(2)
    assert ui_results.n_candidates(perf, 2) == 2
    assert bpy.ops.sportreg.set_candidate(candidate=1) == {"FINISHED"}
    mean, bones = ui_results.frame_errors(perf, 2)
    assert mean < 0.01 and max(bones.values()) < 0.05
    from sportreg.sportreg_addon.adapter import postures_from_armature
    shown = postures_from_armature(perf, res.skeleton, 2, 2)
    np.testing.assert_allclose(shown.root_translation_m[0], res.matched_reference.root_translation_m[1], atol=1e-4)
    # Other frames keep the refinement's choice.
    mean1, _ = ui_results.frame_errors(perf, 1)
    assert mean1 == pytest.approx(reg["frame_error_deg"][0], abs=1e-4)
    with pytest.raises(RuntimeError, match="video frame 1 has no candidate 2"):
        bpy.ops.sportreg.set_candidate(candidate=2)


def test_export_comparison_fbx_and_glb(registered, ui_run, tmp_path):
    _load(registered, ui_run)
    for suffix in (".fbx", ".glb"):
        assert bpy.ops.sportreg.export_comparison(filepath=str(tmp_path / f"cmp{suffix}")) == {"FINISHED"}
        for tag in ("performer", "reference"):
            assert (tmp_path / f"cmp_{tag}{suffix}").stat().st_size > 10_000
    before = {ob.name for ob in bpy.data.objects}
    bpy.ops.import_scene.fbx(filepath=str(tmp_path / "cmp_performer.fbx"), anim_offset=0.0)
    arm = next(ob for ob in bpy.data.objects if ob.name not in before and ob.type == "ARMATURE")
    start, end = arm.animation_data.action.frame_range
    assert (round(start), round(end)) == (1, N_FRAMES)
    with pytest.raises(RuntimeError, match=r"\.obj: choose a \.fbx or \.glb"):
        bpy.ops.sportreg.export_comparison(filepath=str(tmp_path / "cmp.obj"))


def _render(scene, png):
    scene.render.engine = "BLENDER_WORKBENCH"
    shading = scene.display.shading
    shading.light, shading.color_type = "STUDIO", "OBJECT"
    scene.render.film_transparent = True
    scene.render.resolution_percentage = 200
    scene.view_settings.view_transform = "Standard"
    scene.render.filepath = str(png)
    bpy.ops.render.render(write_still=True)
    return cv2.imread(str(png), cv2.IMREAD_UNCHANGED)


def _colours(bgra):
    body = bgra[..., 3] > 0
    b, g, r = (bgra[..., c].astype(int) for c in range(3))
    return body, body & (b > r + 40) & (b > g), body & (np.maximum(r, g) > b + 40)


def test_workbench_render_of_the_result_frame(registered, ui_run, tmp_path):
    """The camera view of frame 2: the performer's body coloured by error over the matched reference (blue),
    composited over the video frame as the viewport shows it with the camera background; then beside it."""
    scene = registered
    _load(scene, ui_run)
    scene.sportreg.camera_path = str(CASE / "case.json")
    assert bpy.ops.sportreg.load_camera() == {"FINISHED"}
    scene.sportreg.error_scale_deg = 5.0  # the sample's errors are a few degrees: spread the colours
    scene.frame_set(2)
    bgra = _render(scene, tmp_path / "result_frame.png")
    assert bgra.shape == (480, 640, 4)
    video, _ = read_video(CASE / "video.mp4", max_frames=2)
    plate = cv2.resize(video[1], (640, 480), interpolation=cv2.INTER_LINEAR).astype(float)
    alpha = bgra[..., 3:4] / 255.0
    composite = (bgra[..., :3] * alpha + plate * (1 - alpha)).astype(np.uint8)
    # Both bodies are drawn: the performer's error colours (green-yellow-red) over the reference's blue, which shows
    # where the two differ (at the address they nearly coincide; beside each other below, both show whole).
    body, blue, warm = _colours(bgra)
    assert blue.sum() > 0 and warm.sum() > 200, (blue.sum(), warm.sum())
    # The bodies lie over the performer's silhouette in the video (the case's mask, scaled).
    mask = cv2.resize(read_masks(CASE / "truth.npz")[1].astype(np.uint8), (640, 480), interpolation=cv2.INTER_NEAREST)
    assert (body & (mask > 0)).sum() / body.sum() > 0.8
    # Beside: the matched reference 0.8 m along world X, apart from the performer.
    scene.sportreg.comparison_offset_m = 0.8
    beside = _render(scene, tmp_path / "result_frame_beside.png")
    _, blue2, warm2 = _colours(beside)
    assert blue2.sum() > 200 and warm2.sum() > 200, (blue2.sum(), warm2.sum())
    cols = np.nonzero(blue2.any(axis=0))[0], np.nonzero(warm2.any(axis=0))[0]
    assert abs(np.median(cols[0]) - np.median(cols[1])) > 60  # px at 640 wide
    REPORT_PNG.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(tmp_path / "result_frame.png", REPORT_PNG)
    shutil.copy(tmp_path / "result_frame_beside.png", REPORT_PNG.with_name("result_frame_beside.png"))
    cv2.imwrite(str(REPORT_PNG.with_name("result_over_video.png")), composite)


class _Layout:
    """Stands in for bpy.types.UILayout, which exists only while Blender draws a region (never headless):
    records what a panel draws and checks that every property and operator it names exists."""

    def __init__(self, log):
        self.log = log

    def _child(self, *args, **kwargs):
        return _Layout(self.log)

    row = column = box = _child

    def label(self, text="", icon="NONE"):
        self.log.append(("label", text))

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, name
        self.log.append(("prop", name))

    def operator(self, idname, text="", icon="NONE", depress=False):
        module, name = idname.split(".")
        rna = getattr(getattr(bpy.ops, module), name).get_rna_type()  # KeyError if not registered
        self.log.append(("operator", idname, text))
        return _OperatorProperties(rna)


class _OperatorProperties:
    def __init__(self, rna):
        object.__setattr__(self, "rna", rna)

    def __setattr__(self, name, value):
        assert name in self.rna.properties, name


def _draw_all(context):
    from types import SimpleNamespace

    from sportreg.sportreg_addon import panels
    log = []
    for panel in panels.classes:
        assert panel.bl_category == "SportReg" and panel.bl_space_type == "VIEW_3D"
        panel.draw(SimpleNamespace(layout=_Layout(log)), context)
    return log


def test_panels_draw_the_setup_run_and_results(registered, ui_run):
    before = _draw_all(bpy.context)
    drawn_ops = {e[1] for e in before if e[0] == "operator"}
    assert {"sportreg.import_reference", "sportreg.load_video", "sportreg.load_camera", "sportreg.run_all",
            "sportreg.load_results", "sportreg.segment_video", "sportreg.preview_mask"} <= drawn_ops
    assert "sportreg.jump_worst_frame" not in drawn_ops  # nothing to inspect yet
    out, perf, _ = _load(registered, ui_run)
    registered.frame_set(3)
    after = _draw_all(bpy.context)
    reg = np.load(out / "registration.npz")
    labels = [e[1] for e in after if e[0] == "label"]
    assert f"Frame 3: posture error {reg['frame_error_deg'][2]:.1f} deg" in labels
    errors = reg["per_bone_error_deg"][2]
    worst = int(np.nanargmax(errors))
    assert labels[labels.index(str(reg["joint_names"][worst])) + 1] == f"{errors[worst]:.1f} deg"
    jumps = [e[2] for e in after if e[0] == "operator" and e[1] == "sportreg.jump_worst_frame"]
    i = int(np.argmax(reg["frame_error_deg"]))
    assert len(jumps) == N_FRAMES and jumps[0] == f"Frame {i + 1}: {reg['frame_error_deg'][i]:.1f} deg"
