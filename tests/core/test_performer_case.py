import numpy as np
import pytest

from sportreg.core.body.model import mannequin
from sportreg.core.errors import ParameterError
from sportreg.core.body.joint_limits import cmu_default_limits
from sportreg.core.synthetic.performer_case import PerformerCaseParams, load_truth, make_performer_case, time_warp
from sportreg.core.body.posture_error import posture_error_deg
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing
from sportreg.core.imaging.silhouette import silhouette_distance


@pytest.fixture(scope="module")
def case():
    sk = cmu_like_skeleton()
    ref = procedural_swing(sk, 120)
    params = PerformerCaseParams(n_video_frames=40, yaw_deg=20.0, translation_m=(0.4, -0.2, 0.0),
                                 camera_azimuth_deg=30.0, width_px=160, height_px=120, seed=3)
    return make_performer_case(sk, ref, params, body=mannequin(sk))


def test_warp_is_strictly_monotone_and_non_linear():
    rng = np.random.default_rng(0)
    for strength in (0.0, 0.4, 0.9):
        c = time_warp(120, 40, strength, rng)
        assert c[0] == 0 and c[-1] == 119 and np.all(np.diff(c) > 0)
        linear = np.round(np.linspace(0, 119, 40))
        if strength > 0.3:
            assert np.abs(c - linear).max() > 3
    with pytest.raises(ParameterError, match="exceeds"):
        time_warp(10, 20, 0.5, rng)


def test_case_is_deterministic(case):
    again = make_performer_case(case.skeleton, case.reference, case.params, body=None)
    np.testing.assert_array_equal(again.correspondence, case.correspondence)
    np.testing.assert_allclose(again.performer.local_rotations_wxyz, case.performer.local_rotations_wxyz)
    other = make_performer_case(case.skeleton, case.reference,
                                PerformerCaseParams(**{**case.params.__dict__, "seed": 4}))
    assert not np.array_equal(other.correspondence, case.correspondence)


def test_articulation_is_smooth_bounded_and_within_limits(case):
    limits = cmu_default_limits(case.skeleton)
    assert limits.within(case.performer.local_rotations_wxyz, tolerance_deg=1e-6).all()
    assert np.abs(case.deviation_deg).max() <= case.params.max_deviation_deg + 1e-9
    assert np.abs(np.diff(case.deviation_deg, axis=0)).max() < 10.0  # slowly changing
    err = case.true_error
    sk = case.skeleton
    deviating = {sk.index(n) for n in case.deviation_joints}

    def ancestors(j):
        out = set()
        while sk.parent_indices[j] >= 0:
            j = sk.parent_indices[j]
            out.add(j)
        return out
    for k, name in enumerate(case.deviation_joints):
        j = sk.index(name)
        if not ancestors(j) & deviating and err.scored[j]:
            # One extra local rotation of angle a turns the bone by at most a.
            assert np.all(err.per_bone_deg[:, j] <= np.abs(case.deviation_deg[:, k]) + 1e-6)
    unaffected = [j for j in range(sk.n_joints) if err.scored[j] and not (ancestors(j) | {j}) & deviating]
    np.testing.assert_allclose(err.per_bone_deg[:, unaffected], 0.0, atol=1e-6)
    assert np.nanmax(err.per_bone_deg) > 5.0


def test_true_error_ignores_placement(case):
    np.testing.assert_allclose(case.true_error.facing_diff_deg, 20.0, atol=2.0)
    recomputed = posture_error_deg(case.skeleton, case.reference.select(case.correspondence), case.performer)
    np.testing.assert_allclose(recomputed.mean_deg, case.true_error.mean_deg)


def test_silhouettes_frame_the_performer(case):
    sil = case.silhouettes
    assert sil.shape == (40, 120, 160) and sil.reshape(40, -1).any(axis=1).all()
    # The body stays inside the image (no silhouette pixel on the border).
    assert not (sil[:, 0].any() or sil[:, -1].any() or sil[:, :, 0].any() or sil[:, :, -1].any())
    # The deviations are visible: the performer differs from the plain reference.
    assert max(silhouette_distance(a, b) for a, b in zip(sil[1:], sil[:-1])) > 0.05


def test_save_and_load(case, tmp_path):
    case.save(tmp_path / "c")
    truth, meta = load_truth(tmp_path / "c")
    np.testing.assert_array_equal(truth["correspondence"], case.correspondence)
    assert meta["n_video_frames"] == 40 and meta["camera"]["width_px"] == 160
    assert truth["silhouettes"].shape == (40, 120, 160)


def test_holds_repeat_the_reference_frame_and_keep_the_video_length():
    sk = cmu_like_skeleton()
    ref = procedural_swing(sk, 120)
    params = PerformerCaseParams(n_video_frames=40, holds=((0.6, 5), (1.0, 4)), width_px=80, height_px=60, seed=2)
    c = make_performer_case(sk, ref, params).correspondence
    assert len(c) == 40 and c[0] == 0 and c[-1] == 119 and np.all(np.diff(c) >= 0)
    runs = np.split(c, np.flatnonzero(np.diff(c)) + 1)
    held = sorted(((len(r), int(r[0])) for r in runs if len(r) > 1), reverse=True)
    assert held[0] == (6, held[0][1]) and abs(held[0][1] - 71) <= 3  # 5 extra frames near 0.6 of 119
    assert (5, 119) in held  # the longer finish
    with pytest.raises(ParameterError, match="holds"):
        PerformerCaseParams(n_video_frames=10, holds=((0.5, 9),))
