"""Key events found from the motion (core/phases.py), on real CMU captures and a hand-computed synthetic case.

How the truth was marked: the frames of ../shared/data/README.md where it names one (64_04: top ~f54, impact
~f67; 63_01: top ~f65, impact f81-85; 124_01: set f1-37, leg lift f79-91 with the knee highest at its end,
stride to f109, release ~f111-112), and, where it is vague, from curves plotted from forward kinematics and
looked at (lead-hand height and speed, knee and ankle heights and speeds, mean joint speed):
63_01's lead hand leaves its address noise (< 0.05 m/s) at f33 and passes 0.15 m/s at f36 (takeaway ~f35), it
comes back lowest and nearest its address place at f82 and comes to rest (0.12 m/s) at f102 (finish); 64_04's
lead hand starts at f27, comes to rest at f83 (the README's f90 is the hands' highest; they are at rest from
f83); 124_01's left knee is highest at f89, the left ankle is down and slows under 0.5 m/s at f109, the right
hand is fastest between f110 and f111 (9.5-10 m/s), the body's mean speed is lowest after release at f122.
Each detected event must be within 2 frames of that truth.
"""

import numpy as np
import pytest

from conftest import SHARED_DATA
from sportreg.core.body.skeleton import PostureSequence, Skeleton
from sportreg.core.errors import ParameterError
from sportreg.core.phases import PhaseParams, detect_phases
from sportreg.core.status import PhaseStatus

TRUTH = {
    "63_01": ("golf", {"address": 35, "takeaway": 35, "top": 65, "impact": 82, "finish": 102}),
    "64_04": ("golf", {"address": 26, "takeaway": 27, "top": 54, "impact": 67, "finish": 83}),
    "124_01": ("pitch", {"set": 37, "leg_lift": 89, "foot_plant": 109, "release": 111, "follow_through": 122}),
}
FILES = {"63_01": "cmu_golf/63_01_30fps.bvh", "64_04": "cmu_golf/64_04_30fps.bvh",
         "124_01": "cmu_baseball/124_01_30fps.bvh", "63_15": "cmu_golf/63_15_30fps.bvh"}


@pytest.fixture(scope="module")
def captures():
    bpy = pytest.importorskip("bpy", reason="bpy is needed to read the BVH")
    from sportreg.sportreg_addon.adapter import load_reference
    out = {}
    for name, rel in FILES.items():
        bpy.ops.wm.read_factory_settings(use_empty=True)
        ref = load_reference(SHARED_DATA / rel)
        out[name] = (ref.skeleton, ref.postures)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return out


@pytest.mark.parametrize("name", sorted(TRUTH))
def test_events_of_real_captures_are_within_two_frames_of_the_truth(captures, name):
    motion, truth = TRUTH[name]
    res = detect_phases(*captures[name])
    assert res.status == PhaseStatus.OK and res.motion == motion, res.message
    assert res.handedness == "right"
    for event, frame in truth.items():
        assert abs(res.frame(event) - frame) <= 2.0, (event, res.frame(event), frame)
    frames = [e.frame for e in res.events]
    assert frames == sorted(frames)
    if motion == "golf":
        assert res.frame("top") < res.frame("downswing_start") < res.frame("impact")


def test_a_still_motion_has_no_phase(captures):
    for motion in ("auto", "golf", "generic"):
        res = detect_phases(*captures["63_15"], motion=motion)
        assert res.status == PhaseStatus.NO_PHASE and res.events == ()
        assert "still" in res.message


def test_asking_for_the_wrong_motion_gives_no_phase_and_says_why(captures):
    res = detect_phases(*captures["124_01"], motion="golf")
    assert res.status == PhaseStatus.NO_PHASE and "hands are apart" in res.message
    res = detect_phases(*captures["63_01"], motion="pitch")
    assert res.status == PhaseStatus.NO_PHASE and "leg lift" in res.message


def test_user_frames_win_over_detection(captures):
    res = detect_phases(*captures["64_04"], user_frames={"top": 50, "p3": 40.5})
    assert res.frame("top") == 50 and res.frame("p3") == 40.5
    assert [e.source for e in res.events if e.name in ("top", "p3")] == ["user", "user"]
    assert next(e for e in res.events if e.name == "impact").source == "detected"
    still = detect_phases(*captures["63_15"], user_frames={"address": 10})
    assert still.status == PhaseStatus.OK and still.names() == ("address",)
    with pytest.raises(ParameterError, match="user_frames"):
        detect_phases(*captures["64_04"], user_frames={"top": 500})


def _point_mass(x_m, fps=30.0):
    """A one-joint skeleton whose root moves along X by ``x_m``."""
    sk = Skeleton(("Root",), [-1], np.zeros((1, 3)), [[1.0, 0, 0, 0]], [[0, 0.1, 0]])
    root = np.stack([x_m, np.zeros_like(x_m), np.zeros_like(x_m)], axis=1)
    return sk, PostureSequence(root, np.tile([1.0, 0, 0, 0], (len(x_m), 1, 1)), fps)


def test_generic_events_are_the_speed_minima_of_a_hand_computed_motion():
    # x = 0.5 sin(2 pi t / 40): speed 0.5 (2 pi / 40) 30 |cos| m/s, zero at t = 10, 30, 50, 70 (and symmetric
    # about them, so central differences and a symmetric smoothing keep the minima there exactly).
    t = np.arange(81)
    sk, ps = _point_mass(0.5 * np.sin(2 * np.pi * t / 40))
    res = detect_phases(sk, ps)
    assert res.status == PhaseStatus.OK and res.motion == "generic"
    np.testing.assert_allclose([e.frame for e in res.events], [10, 30, 50, 70], atol=1e-9)
    # Minima closer than the separation merge: at 1.0 s only every 30 frames is kept.
    res = detect_phases(sk, ps, motion="generic", params=PhaseParams(min_separation_s=1.0))
    assert len(res.events) < 4


def test_parameters_are_checked():
    with pytest.raises(ParameterError, match="still_m_per_s"):
        PhaseParams(still_m_per_s=0)
    sk, ps = _point_mass(np.zeros(10))
    with pytest.raises(ParameterError, match="motion"):
        detect_phases(sk, ps, motion="tennis")
    assert detect_phases(sk, ps).status == PhaseStatus.NO_PHASE
