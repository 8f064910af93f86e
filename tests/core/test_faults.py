"""Coaching faults on real motion (core/synthetic/faults.py): CMU golf 63_01 and pitch 124_01, read by Blender's BVH
importer, the windows from core/phases.py."""

import numpy as np
import pytest

from conftest import GOLF_BVH, BASEBALL_BVH
from sportreg.core.body.joint_limits import COMPONENTS, cmu_default_limits
from sportreg.core.body.skeleton import forward_kinematics
from sportreg.core.errors import ParameterError
from sportreg.core.phases import detect_phases
from sportreg.core.synthetic.faults import (GOLF_FAULTS, PITCH_FAULTS, FaultSpec, JointChange, apply_fault,
                                            fault_visibility_px, side_joint, standard_views)

CASES = [("golf", name) for name in GOLF_FAULTS] + [("pitch", name) for name in PITCH_FAULTS]


@pytest.fixture(scope="module")
def motions():
    bpy = pytest.importorskip("bpy", reason="bpy is needed to read the BVH")
    from sportreg.sportreg_addon.adapter import load_reference
    out = {}
    for kind, path in (("golf", GOLF_BVH), ("pitch", BASEBALL_BVH)):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        ref = load_reference(path)
        out[kind] = (ref.skeleton, ref.postures, detect_phases(ref.skeleton, ref.postures, motion=kind))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return out


@pytest.mark.parametrize("kind,name", CASES)
def test_a_fault_changes_its_joints_by_the_amplitude_in_its_window_only_and_keeps_contacts(motions, kind, name):
    sk, clean, phases = motions[kind]
    fault = (GOLF_FAULTS if kind == "golf" else PITCH_FAULTS)[name]
    amp = fault.amplitude_range_deg[1]
    faulty, info = apply_fault(sk, clean, fault, amp, phases)
    limits = cmu_default_limits(sk)
    first, last = info.window
    c0 = limits.components_deg(clean.local_rotations_wxyz[first:last + 1])
    c1 = limits.components_deg(faulty.local_rotations_wxyz[first:last + 1])
    for ch in fault.changes:
        j, k = sk.index(side_joint(ch.joint)), COMPONENTS.index(ch.component)
        np.testing.assert_allclose(c1[:, j, k] - c0[:, j, k], ch.weight * amp, atol=1.0, err_msg=ch.joint)
    outside = np.ones(clean.n_frames, bool)
    outside[max(first - info.ramp_frames, 0):last + info.ramp_frames + 1] = False
    np.testing.assert_allclose(faulty.local_rotations_wxyz[outside], clean.local_rotations_wxyz[outside], atol=1e-12)
    np.testing.assert_allclose(faulty.root_translation_m[outside], clean.root_translation_m[outside], atol=1e-12)
    assert info.max_foot_drift_m < 0.01 and info.max_hand_drift_m < 0.01
    if kind == "golf":  # both hands on the club: the trail hand's distance from the lead hand is kept
        x0, x1 = forward_kinematics(sk, clean).joint_xyz_m, forward_kinematics(sk, faulty).joint_xyz_m
        lh, rh = sk.index("LeftHand"), sk.index("RightHand")
        d0, d1 = (np.linalg.norm(x[:, rh] - x[:, lh], axis=-1) for x in (x0, x1))
        assert np.abs(d1 - d0).max() < 0.01
    # Within the limits, or reported: every joint that leaves them more than the clean capture is named.
    excess = limits.violation_deg(faulty.local_rotations_wxyz) - limits.violation_deg(clean.local_rotations_wxyz)
    named = {sk.index(n) for n in info.limit_excess_deg}
    assert all(j in named for j in np.nonzero(excess.max(axis=0) > 0.5)[0])
    assert set(info.segments) == {side_joint(ch.joint) for ch in fault.changes}


def test_planted_feet_stay_when_a_knee_changes(motions):
    sk, clean, phases = motions["pitch"]
    faulty, info = apply_fault(sk, clean, PITCH_FAULTS["collapsing_front_knee"], 15.0, phases)
    lf = sk.index("LeftFoot")
    x0, x1 = forward_kinematics(sk, clean).joint_xyz_m, forward_kinematics(sk, faulty).joint_xyz_m
    first, last = info.window
    assert np.linalg.norm(x1[first:last + 1, lf] - x0[first:last + 1, lf], axis=-1).max() < 0.01
    hips = np.linalg.norm(x1[first:last + 1, 0] - x0[first:last + 1, 0], axis=-1).max()
    assert hips > 0.03  # the pelvis went down and forwards instead
    assert any("shifted" in c for c in info.compensating)


def test_a_20_degree_chicken_wing_is_visible_face_on_at_160x120(motions):
    sk, clean, phases = motions["golf"]
    faulty, info = apply_fault(sk, clean, GOLF_FAULTS["chicken_wing"], 20.0, phases)
    views = standard_views(sk, clean)
    assert set(views) == {"face_on", "down_the_line", "oblique"}
    assert views["face_on"].width_px == 160 and views["face_on"].height_px == 120
    assert fault_visibility_px(sk, clean, faulty, views["face_on"]) >= 3.0
    assert fault_visibility_px(sk, clean, clean, views["face_on"]) == 0.0


def test_fault_parameters_are_checked(motions):
    with pytest.raises(ParameterError, match="component"):
        JointChange(joint="Spine", component="roll")
    with pytest.raises(ParameterError, match="amplitude_range_deg"):
        FaultSpec(name="x", description="", changes=(JointChange(joint="Spine", component="twist"),),
                  start="top", end="impact", amplitude_range_deg=(10.0, 5.0))
    sk, clean, phases = motions["golf"]
    backwards = FaultSpec(name="x", description="", changes=(JointChange(joint="Spine", component="twist"),),
                          start="impact", end="top")
    with pytest.raises(ParameterError, match="before it starts"):
        apply_fault(sk, clean, backwards, 10.0, phases)
    with pytest.raises(ParameterError, match="no phase event"):
        apply_fault(sk, clean, PITCH_FAULTS["low_elbow"], 10.0, phases)


def test_every_fault_names_a_joint_angle_it_changes():
    from sportreg.core.body.joint_angles import joint_angles_deg
    from sportreg.core.synthetic.faults import side_angle
    from sportreg.core.synthetic.sample_motion import cmu_like_skeleton
    skel = cmu_like_skeleton()
    keys = set(joint_angles_deg(skel, skel.rest_posture(1)))
    for fault in list(GOLF_FAULTS.values()) + list(PITCH_FAULTS.values()):
        assert fault.angle, fault.name
        for hand in ("right", "left"):
            assert side_angle(fault.angle, hand) in keys, (fault.name, hand)
    assert side_angle("lead_elbow.flexion_deg") == "left_elbow.flexion_deg"
    assert side_angle("trail_knee.flexion_deg", "left") == "left_knee.flexion_deg"
    assert side_angle("trunk.tilt_deg", "left") == "trunk.tilt_deg"
