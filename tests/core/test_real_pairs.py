import numpy as np
import pytest

from sportreg.core.errors import ParameterError
from sportreg.core.body.joint_limits import cmu_default_limits
from sportreg.core.body.posture_error import pairwise_posture_error_deg, posture_error_deg
from sportreg.core.synthetic.real_pairs import (JointFault, expert_speed_mm_per_frame, fault_profile, oracle_correspondence,
                                      warped_motion, with_faults)
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing
from sportreg.core.body.skeleton import transform_postures, yaw_matrix


@pytest.fixture(scope="module")
def swing():
    sk = cmu_like_skeleton()
    return sk, procedural_swing(sk, 90)


def test_pairwise_error_matches_the_frame_aligned_one(swing):
    sk, ref = swing
    a, b = ref.select([5, 30, 60]), ref.select([10, 40, 61, 89])
    table = pairwise_posture_error_deg(sk, b, a)  # (performer a, expert b)
    for i in range(3):
        for j in range(4):
            expected = posture_error_deg(sk, b.select([j]), a.select([i])).mean_deg[0]
            assert table[i, j] == pytest.approx(expected, abs=1e-9)


def test_oracle_recovers_a_retimed_performance_with_a_hold_and_a_late_start(swing):
    sk, ref = swing
    # Starts at frame 12, the top (frame 55) held 6 frames, a faster downswing; turned and moved (d_B ignores it).
    perf, times = warped_motion(ref, (0, 20, 26, 36, 45), (12.0, 55.0, 55.0, 80.0, 85.0))
    perf = transform_postures(sk, perf, yaw_matrix(np.radians(40.0)), (1.0, -0.5, 0.0))
    res = oracle_correspondence(sk, ref, perf)
    speed = expert_speed_mm_per_frame(sk, ref)
    moving = speed[np.round(times).astype(int)] >= 5.0
    err = np.abs(res.correspondence - times)
    assert err[moving].max() <= 1.0, (res.correspondence, times)
    assert res.correspondence[0] >= 10  # the open begin
    assert np.all(np.diff(res.correspondence) >= 0)
    assert res.frame_cost[moving].max() < 2.0  # degrees: the same postures, up to C's rounding of fractional times


def test_warped_motion_checks_its_knots(swing):
    _, ref = swing
    with pytest.raises(ParameterError, match="knots_out"):
        warped_motion(ref, (0, 5, 5), (0, 10, 20))
    with pytest.raises(ParameterError, match="frame_times"):
        warped_motion(ref, (0, 10), (0, 95))


def test_fault_profile_ramps():
    w = fault_profile(20, 8, 11, 3)
    assert np.all(w[8:12] == 1) and w[0] == 0 and w[19] == 0
    assert 0 < w[6] < w[7] < 1 and w[5] == 0 and 0 < w[13] < 1 and w[14] == 0
    assert np.array_equal(fault_profile(6, 2, 3, 0), [0, 0, 1, 1, 0, 0])


def test_a_fault_moves_its_joint_inside_its_window_and_within_limits(swing):
    sk, ref = swing
    fault = JointFault("bent_knee", "LeftLeg", "swing_a", 25.0, 40, 50, ramp_frames=4)
    faulty = with_faults(sk, ref, [fault])
    err = posture_error_deg(sk, ref, faulty).per_bone_deg
    knee = sk.index("LeftLeg")
    assert np.nanmin(err[40:51, knee]) > 15.0  # the shin turns
    assert np.nanmax(err[:35, :]) < 1e-6 and np.nanmax(err[56:, :]) < 1e-6  # nothing outside the window and ramps
    assert np.all(cmu_default_limits(sk).within(faulty.local_rotations_wxyz)[:, knee])
    with pytest.raises(ParameterError, match="component"):
        JointFault("x", "LeftLeg", "flexion", 10.0, 0, 1)
    with pytest.raises(ParameterError, match="ends at frame"):
        with_faults(sk, ref, [JointFault("late", "LeftLeg", "swing_a", 10.0, 80, 95)])
