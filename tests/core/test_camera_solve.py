"""The camera solved from rasterised clips of the MPFB2 solver body with a known camera (core.camera.solve), its
prior, its refusals, and the QuickTime focal length read from a video file's atoms (core.camera.video_meta)."""

import math
import struct

import cv2
import numpy as np
import pytest

from sportreg.core.body.asset import default_body_asset_path, make_body
from sportreg.core.body.skeleton import forward_kinematics
from sportreg.core.camera.pinhole import look_at_camera
from sportreg.core.camera.solve import (CameraSolveParams, focal_35mm_prior, fov_prior, solve_camera,
                                        still_frames)
from sportreg.core.camera.solve_score import bent_postures
from sportreg.core.camera.video_meta import focal_length_35mm, quicktime_metadata
from sportreg.core.errors import ParameterError
from sportreg.core.imaging.raster import rasterize_mask
from sportreg.core.job import RegistrationJob
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing



@pytest.fixture(scope="module")
def performer():
    """The procedural swing held at the address and at the finish for 6 frames each (the still phases), on the
    MPFB2 solver body: (skeleton, body, reference, performer's postures)."""
    sk = cmu_like_skeleton()
    body = make_body(sk, "mpfb2_solver", default_body_asset_path())
    ref = procedural_swing(sk, 60)
    corr = np.r_[[0] * 6, np.arange(0, 60, 2), [59] * 6]
    return sk, body, ref, ref.select(corr)


def clip(performer, size, fov_x_deg, eye_m):
    """(masks, valid, true camera, true height above the floor m) of the performer filmed from ``eye_m`` looking at
    the body's middle."""
    sk, body, _, perf = performer
    cam = look_at_camera(eye_m, (0.0, 0.0, 0.9), fov_x_deg=fov_x_deg, width_px=size[0], height_px=size[1])
    verts = body.posed_vertices(forward_kinematics(sk, perf))
    masks = np.stack([rasterize_mask(v, body.triangles, cam) for v in verts])
    return masks, masks.any(axis=(1, 2)), cam, eye_m[2] - verts[..., 2].min()


@pytest.mark.parametrize("size, fov_x_deg, eye_m", [
    ((640, 360), 2 * math.degrees(math.atan(18 / 35)), (0.8, -4.0, 1.4)),  # a 35 mm lens (36 mm wide frame)
    ((360, 640), 70.0, (0.8, -2.5, 1.0)),  # a phone's wide lens, portrait
], ids=["35mm_landscape", "70deg_portrait"])
def test_the_solve_recovers_focal_length_and_height(performer, size, fov_x_deg, eye_m):
    sk, body, ref, _ = performer
    masks, valid, cam, height_m = clip(performer, size, fov_x_deg, eye_m)
    res = solve_camera(sk, body, ref, masks, valid)
    assert res.status == "ok", res.message
    assert abs(res.focal_px / cam.fx_px - 1) <= 0.10, (res.focal_px, cam.fx_px)
    assert abs(res.height_m - height_m) <= 0.15, (res.height_m, height_m)
    true_tilt = math.degrees(math.atan2(eye_m[2] - 0.9, math.hypot(eye_m[0], eye_m[1])))
    assert abs(res.tilt_deg - true_tilt) <= 2.0
    # The solved camera frames the body as the true one does: its feet on the floor at the observed distance.
    assert res.distance_m == pytest.approx(math.hypot(*eye_m[:2]), rel=0.2)
    assert res.camera.width_px == size[0] and res.camera.fx_px == pytest.approx(res.focal_px)
    lo, hi = res.focal_range_px
    assert lo <= res.focal_px <= hi and 0 < res.focal_rel_uncertainty < 1
    # Still frames only, among them the address and the finish.
    assert set(res.used_frames) <= set(still_frames(masks, valid, CameraSolveParams().still_change_max).tolist())
    assert min(res.used_frames) < 6 and max(res.used_frames) >= 36
    assert "focal length" in res.message and res.to_report()["status"] == "ok"


def test_a_prior_is_used(performer):
    sk, body, ref, _ = performer
    masks, valid, cam, _ = clip(performer, (540, 960), 25.0, (0.8, -4.5, 1.3))  # a zoomed portrait clip
    fov = math.degrees(2 * math.atan(270 / cam.fx_px))
    prior = fov_prior(fov, 540)
    assert prior.focal_px == pytest.approx(cam.fx_px)
    res = solve_camera(sk, body, ref, masks, valid, prior=prior)
    assert res.status == "ok", res.message
    assert abs(res.focal_px / cam.fx_px - 1) <= 0.05
    assert res.prior["source"].startswith("a horizontal field of view of") and "prior" in res.message
    # A prior 30% off pulls the solution towards it, against the masks.
    far = fov_prior(math.degrees(2 * math.atan(270 / (1.3 * cam.fx_px))), 540)
    pulled = solve_camera(sk, body, ref, masks, valid, 0.0, CameraSolveParams(prior_weight=1.0), prior=far)
    assert pulled.focal_px > 1.15 * cam.fx_px


def test_nothing_still_falls_back(performer):
    sk, body, ref, _ = performer
    masks, valid, _, _ = clip(performer, (320, 240), 50.0, (0.5, -4.0, 1.2))
    moving = masks[8:36:3]  # every third frame of the swing: no frame like its neighbours
    assert len(still_frames(moving, np.ones(len(moving), bool), 0.06)) == 0
    res = solve_camera(sk, body, ref, moving, np.ones(len(moving), bool))
    assert res.status == "no_still_phase" and res.camera is None
    assert "still video frames" in res.message


def test_bad_input_is_refused_naming_the_parameter(performer):
    with pytest.raises(ParameterError, match="camera_fov_deg"):
        RegistrationJob("ref.bvh", "out", camera_fov_deg=175.0)
    with pytest.raises(ParameterError, match="camera_fov_deg"):
        fov_prior(0.5, 640)
    with pytest.raises(ParameterError, match="fov_long_side_range_deg"):
        CameraSolveParams(fov_long_side_range_deg=(80.0, 20.0))
    with pytest.raises(ParameterError, match="person_height_px"):
        CameraSolveParams(person_height_px=4)
    sk, body, ref, _ = performer
    with pytest.raises(ParameterError, match="masks"):
        solve_camera(sk, body, ref, np.zeros((3, 10, 10), bool), np.ones(2, bool))
    with pytest.raises(ParameterError, match="initial_yaw_deg"):
        solve_camera(sk, body, ref, np.zeros((3, 10, 10), bool), np.ones(3, bool), float("nan"))


def test_bent_postures_turn_the_upper_body_about_the_hips_line(performer):
    sk, _, ref, _ = performer
    post = ref.select([0, 30])
    bent = bent_postures(sk, post, (-10.0, 0.0, 10.0))
    assert bent.n_frames == 6
    x = forward_kinematics(sk, post).joint_xyz_m
    xb = forward_kinematics(sk, bent).joint_xyz_m.reshape(3, 2, -1, 3)
    np.testing.assert_allclose(xb[1], x, atol=1e-9)  # bend 0: the postures themselves
    names = list(sk.joint_names)
    back, head, foot = names.index("LowerBack"), names.index("Head"), names.index("LeftFoot")
    lateral = x[:, names.index("LeftUpLeg")] - x[:, names.index("RightUpLeg")]
    lateral[:, 2] = 0
    lateral /= np.linalg.norm(lateral, axis=1, keepdims=True)
    for k in (0, 2):
        np.testing.assert_allclose(xb[k][:, foot], x[:, foot], atol=1e-9)  # the legs stay
        np.testing.assert_allclose(xb[k][:, back], x[:, back], atol=1e-9)
        # The head turns 10 deg about the lateral line through the lower back, at its distance from it.
        a, b = x[:, head] - x[:, back], xb[k][:, head] - x[:, back]
        np.testing.assert_allclose(np.linalg.norm(b, axis=1), np.linalg.norm(a, axis=1), atol=1e-9)
        pa = a - (a * lateral).sum(1, keepdims=True) * lateral
        pb = b - (b * lateral).sum(1, keepdims=True) * lateral
        cos = (pa * pb).sum(1) / np.linalg.norm(pa, axis=1) / np.linalg.norm(pb, axis=1)
        np.testing.assert_allclose(np.degrees(np.arccos(np.clip(cos, -1, 1))), 10.0, atol=1e-6)
    with pytest.raises(ParameterError, match="bends_deg"):
        CameraSolveParams(bends_deg=())


def _atom(kind, payload):
    return struct.pack(">I4s", 8 + len(payload), kind) + payload


def test_quicktime_focal_length_is_read_from_the_meta_atom(tmp_path):
    # A cv2-written video has no such metadata.
    plain = tmp_path / "plain.mp4"
    writer = cv2.VideoWriter(str(plain), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (32, 32))
    for _ in range(3):
        writer.write(np.zeros((32, 32, 3), np.uint8))
    writer.release()
    assert focal_length_35mm(plain) is None
    # moov/meta as an iPhone writes it: hdlr, keys (mdta names), ilst (item i for key i: a data atom).
    names = [b"com.apple.quicktime.make", b"com.apple.quicktime.camera.focal_length.35mm_equivalent"]
    keys = _atom(b"keys", struct.pack(">II", 0, len(names))
                 + b"".join(struct.pack(">I4s", 8 + len(n), b"mdta") + n for n in names))
    items = _atom(b"ilst", _atom(struct.pack(">I", 1), _atom(b"data", struct.pack(">II", 1, 0) + b"Apple"))
                  + _atom(struct.pack(">I", 2), _atom(b"data", struct.pack(">II", 21, 0) + struct.pack(">h", 26))))
    meta = _atom(b"meta", _atom(b"hdlr", bytes(8) + b"mdta" + bytes(13)) + keys + items)
    phone = tmp_path / "phone.mov"
    phone.write_bytes(_atom(b"ftyp", b"qt  " + bytes(4)) + _atom(b"mdat", bytes(100)) + _atom(b"moov", meta))
    assert quicktime_metadata(phone)["com.apple.quicktime.make"] == "Apple"
    assert focal_length_35mm(phone) == 26.0
    prior = focal_35mm_prior(26.0, (1080, 1920))
    # 26 mm on the 43.3 mm full-frame diagonal: the image diagonal's field of view is 79.5 deg.
    assert math.degrees(2 * math.atan(math.hypot(1080, 1920) / 2 / prior.focal_px)) == pytest.approx(79.5, abs=0.1)
    assert "35 mm" in prior.source
