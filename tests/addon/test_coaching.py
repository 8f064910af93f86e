"""The comparison video and the coaching view in real bpy, on the first sample frames: comparison.mp4 written by
the pipeline (decoded: frames, size, fps, the skeleton's colours where it projects, the expert's body on the
right), the phases as timeline markers, the joint angles and the noise band as F-curves in result.blend and in
the UI's scene, the phase list's jump, and "Export Comparison Video" from a finished run's folder."""

import json
import shutil

import cv2
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import sportreg  # noqa: E402
from sportreg.core.body.skeleton import forward_kinematics  # noqa: E402
from sportreg.core.camera.pinhole import PinholeCamera  # noqa: E402
from sportreg.core.imaging.plots import error_bgr  # noqa: E402
from sportreg.core.io.video import read_video  # noqa: E402
from sportreg.sportreg_addon import coaching, ui_results  # noqa: E402
from sportreg.sportreg_addon.adapter import FIRST_FRAME  # noqa: E402
from sportreg.sportreg_addon.comparison_video import EXPERT_VIDEO  # noqa: E402
from sportreg.sportreg_addon.outputs import ResultScene, build_result_scene, save_blend  # noqa: E402
from pipeline_jobs import CASE, N_FRAMES, small_job  # noqa: E402
from test_ui import _draw_all  # noqa: E402  (the panels drawn into a recording layout)

EVENTS = [{"name": "address", "reference_frame": 0.0, "video_frame": 0, "source": "detected"},
          {"name": "takeaway", "reference_frame": 20.0, "video_frame": 2, "source": "detected"},
          {"name": "impact", "reference_frame": 90.0, "video_frame": None, "source": "detected"}]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """The pipeline on the first sample frames (result.blend off: the scene tests build their own)."""
    from sportreg.sportreg_addon.pipeline import run_job
    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = tmp_path_factory.mktemp("job")
    result = run_job(small_job(out, save_blend=False, export_comparison=False))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert result.status == "ok", result.message
    return out, result


def _camera(folder):
    ref = np.load(folder / "reference.npz")
    w, h = (int(v) for v in ref["camera_size_px"])
    return PinholeCamera.from_opencv(ref["camera_K"], ref["camera_R"], ref["camera_t_m"], w, h)


def _decode(path):
    cap = cv2.VideoCapture(str(path))
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode()
    cap.release()
    frames, fps = read_video(path)
    return frames, fps, fourcc


def _check_mp4(path, folder):
    """Frames, size and fps of the video; the longest scored bone coloured by its error on the left half; the
    expert's body, not the background, on the right half where the matched pelvis projects."""
    frames, fps, fourcc = _decode(path)
    res = ui_results.LoadedResults(folder)
    cam = _camera(folder)
    assert fourcc == "h264"
    assert frames.shape == (N_FRAMES, cam.height_px + 2 * (max(32, cam.height_px // 4) // 2), 2 * cam.width_px, 3)
    assert fps == pytest.approx(9.832, abs=1e-3)
    video, _ = read_video(CASE / "video.mp4", max_frames=N_FRAMES)
    fk = forward_kinematics(res.skeleton, res.performer)
    heads, _ = cam.project(fk.joint_xyz_m)
    tails, _ = cam.project(fk.tail_xyz_m)
    k = N_FRAMES - 1
    e = res.per_bone_error_deg[k]
    scored = np.nonzero(np.isfinite(e))[0]
    j = scored[np.argmax(np.linalg.norm(tails[k, scored] - heads[k, scored], axis=1))]
    col, row = ((heads[k, j] + tails[k, j]) / 2).astype(int)
    patch = frames[k, row - 1:row + 2, col - 1:col + 2].reshape(-1, 3).astype(int)
    want = error_bgr([e[j]])[0].astype(int)
    assert np.abs(patch - want).max(axis=1).min() < 45, (res.skeleton.joint_names[j], patch, want)
    assert np.abs(patch - video[k, row, col].astype(int)).max() > 40  # not the video's own pixel
    pelvis, _ = cam.project(forward_kinematics(res.skeleton, res.matched_reference).joint_xyz_m[k, :1])
    col, row = pelvis[0].astype(int)
    right = frames[k, row, cam.width_px + col].astype(int)
    assert np.abs(right - np.array(EXPERT_VIDEO.background_rgb_u8[::-1])).max() > 25
    corner = frames[k, cam.height_px - 50, cam.width_px + 5].astype(int)  # away from the body and the text
    assert np.abs(corner - np.array(EXPERT_VIDEO.background_rgb_u8[::-1])).max() < 12
    return frames


def test_the_pipeline_writes_the_comparison_video(run_dir, tmp_path):
    out, result = run_dir
    assert result.outputs["comparison_video"] == str(out / "comparison.mp4")
    fig = result.figures["comparison_video"]
    assert fig["codec"] == "h264" and fig["n_frames"] == N_FRAMES and fig["bytes"] == (out / "comparison.mp4").stat().st_size
    frames = _check_mp4(out / "comparison.mp4", out)
    cv2.imwrite(str(tmp_path / "frame.png"), frames[-1])
    assert not list(out.glob(".comparison_*"))  # the temporary frames are gone


def test_bad_inputs_name_the_parameter(run_dir, tmp_path):
    from sportreg.core.errors import ParameterError
    from sportreg.sportreg_addon.comparison_video import inputs_from_results, write_comparison_video
    out, _ = run_dir
    inputs = inputs_from_results(out)
    with pytest.raises(ParameterError, match="`path`.*mp4"):
        write_comparison_video(tmp_path / "video.avi", inputs)
    inputs.video_bgr = inputs.video_bgr[:, :100]
    with pytest.raises(ParameterError, match="`video_bgr`"):
        write_comparison_video(tmp_path / "video.mp4", inputs)
    assert not list(tmp_path.iterdir())


def test_no_video_flag_turns_it_off(tmp_path):
    from sportreg_batch import build_job, parse_args
    args = ["--reference", "r.bvh", "--out", str(tmp_path)]
    assert build_job(parse_args(args)).comparison_video is True
    assert build_job(parse_args(args + ["--no-video"])).comparison_video is False


def test_result_blend_has_phase_markers_angle_curves_and_the_band(run_dir, clean_scene, tmp_path):
    out, _ = run_dir
    res = ui_results.LoadedResults(out)
    n = res.n_video_frames
    angles = {"performer": {"left_elbow.flexion_deg": np.array([10.0, 20.0, 30.0])},
              "expert": {"left_elbow.flexion_deg": np.array([12.0, 12.0, 12.0])},
              "difference": {"left_elbow.flexion_deg": np.array([-2.0, 8.0, 18.0])}}
    band = np.full((n, res.skeleton.n_joints), 1.5)
    band[:, 0] = [0.5, 1.0, 2.0]
    rs = ResultScene(res.skeleton, None, res.reference, res.matched_reference, performer=res.performer,
                     frame_error_deg=res.frame_error_deg, per_bone_error_deg=res.per_bone_error_deg,
                     phase_events=EVENTS, joint_angles_deg=angles, per_bone_band_deg=band)
    build_result_scene(rs, clean_scene)
    save_blend(tmp_path / "result.blend")
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "result.blend"))
    scene = bpy.context.scene
    assert [(m.name, m.frame) for m in sorted(scene.timeline_markers, key=lambda m: m.frame)] == \
        [("address", FIRST_FRAME), ("takeaway", FIRST_FRAME + 2)]  # impact does not reach the clip
    ob = bpy.data.objects["performer_armature"]
    assert coaching.phases_of(ob) == [("address", FIRST_FRAME), ("takeaway", FIRST_FRAME + 2)]
    for prop, values in (("angle.", [10, 20, 30]), ("expert_angle.", [12, 12, 12]),
                         ("angle_difference.", [-2, 8, 18])):
        fc = ui_results._fcurve(ob, f'["{prop}left_elbow.flexion_deg"]')
        assert fc is not None and fc.group.name == coaching.ANGLE_GROUP
        assert [fc.evaluate(FIRST_FRAME + i) for i in range(3)] == pytest.approx(values)
        scene.frame_set(FIRST_FRAME + 1)
        assert ob[f"{prop}left_elbow.flexion_deg"] == pytest.approx(values[1])
    root = res.skeleton.joint_names[0]
    band_fc = ui_results._fcurve(ob, f'pose.bones["{root}"]["error_band_deg"]')
    error_fc = ui_results._fcurve(ob, f'pose.bones["{root}"]["error_deg"]')
    assert band_fc.group.name == error_fc.group.name  # next to the error in the Graph Editor
    assert band_fc.evaluate(FIRST_FRAME + 2) == pytest.approx(2.0)
    unscored = [j for j in range(res.skeleton.n_joints) if not np.isfinite(res.per_bone_error_deg[:, j]).any()]
    assert unscored and "error_band_deg" not in ob.pose.bones[res.skeleton.joint_names[unscored[0]]]


@pytest.fixture
def registered():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sportreg.register()
    yield bpy.context.scene
    sportreg.unregister()
    bpy.ops.wm.read_factory_settings(use_empty=True)


def test_a_smaller_performer_stands_where_filmed_in_result_blend(run_dir, clean_scene):
    """Postures on video frames stand where the expert's body looks the performer's size; scaled about the camera,
    the performer's armature keeps its image and stands where the performer stood."""
    folder, _ = run_dir
    res = ui_results.LoadedResults(folder)
    cam = _camera(folder)
    rs = ResultScene(res.skeleton, None, res.reference, res.matched_reference, performer=res.performer,
                     frame_error_deg=res.frame_error_deg, per_bone_error_deg=res.per_bone_error_deg, camera=cam,
                     size_factor=0.9)
    objects = build_result_scene(rs, clean_scene)
    clean_scene.frame_set(FIRST_FRAME)
    bpy.context.view_layer.update()
    centre = np.asarray(cam.center_world_m)
    root = forward_kinematics(res.skeleton, res.performer).joint_xyz_m[0, 0]
    ob = objects["performer"]
    world = np.array(ob.matrix_world @ ob.pose.bones[res.skeleton.joint_names[0]].head)
    np.testing.assert_allclose(world, centre + 0.9 * (root - centre), atol=1e-4)
    uv, _ = cam.project(np.stack([world, root]))
    np.testing.assert_allclose(uv[0], uv[1], atol=1e-3)  # the same image
    assert tuple(objects["reference"].scale) == pytest.approx((0.9, 0.9, 0.9))


def test_ui_phase_list_jump_band_and_export_video(run_dir, registered, tmp_path):
    out, _ = run_dir
    folder = tmp_path / "results"
    shutil.copytree(out, folder, ignore=shutil.ignore_patterns("cache", "comparison.mp4"))
    props = registered.sportreg
    props.results_dir = str(folder)
    assert bpy.ops.sportreg.load_results() == {"FINISHED"}
    assert not registered.timeline_markers  # a run without phases: no marker, the jump greyed out
    assert not bpy.ops.sportreg.jump_phase.poll()
    # What branch `coach` adds to a run's outputs: report.json "phases", registration.npz per_bone_band_deg.
    report = json.loads((folder / "report.json").read_text())
    report["phases"] = {"status": "ok", "motion": "golf", "handedness": "right", "message": "", "events": EVENTS}
    (folder / "report.json").write_text(json.dumps(report))
    reg = dict(np.load(folder / "registration.npz"))
    reg["per_bone_band_deg"] = np.full_like(reg["per_bone_error_deg"], 3.0)
    np.savez(folder / "registration.npz", **reg)
    assert bpy.ops.sportreg.load_results() == {"FINISHED"}
    assert sorted((m.name, m.frame) for m in registered.timeline_markers) == \
        [("address", FIRST_FRAME), ("takeaway", FIRST_FRAME + 2)]
    perf = props.performer_armature
    registered.frame_set(FIRST_FRAME)
    assert bpy.ops.sportreg.jump_phase(index=1) == {"FINISHED"}
    assert registered.frame_current == FIRST_FRAME + 2
    name = next(pb.name for pb in perf.pose.bones if ui_results.BONE_ERROR_PROP in pb)
    fc = ui_results._fcurve(perf, f'pose.bones["{name}"]["sportreg_error_band_deg"]')
    assert fc is not None and fc.evaluate(FIRST_FRAME + 1) == pytest.approx(3.0)
    drawn = [e for e in _draw_all(bpy.context) if e[0] == "operator"]
    assert [e[2] for e in drawn if e[1] == "sportreg.jump_phase"] == [f"address: frame {FIRST_FRAME}",
                                                                      f"takeaway: frame {FIRST_FRAME + 2}"]
    assert any(e[1] == "sportreg.export_comparison_video" for e in drawn)
    assert bpy.ops.sportreg.load_results() == {"FINISHED"}  # loading again replaces the markers
    assert len(registered.timeline_markers) == 2
    path = tmp_path / "exported.mp4"
    assert bpy.ops.sportreg.export_comparison_video(filepath=str(path)) == {"FINISHED"}
    _check_mp4(path, folder)
