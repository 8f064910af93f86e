import numpy as np

from sportreg.core.alignment import AlignmentParams, align_time
from sportreg.core.body_model import mannequin
from sportreg.core.bp import BPParams
from sportreg.core.performer_case import PerformerCaseParams, make_performer_case
from sportreg.core.registration import RegistrationParams, register
from sportreg.core.sample_motion import cmu_like_skeleton, procedural_swing


def test_register_runs_stages_3_and_4_consistently():
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    ref = procedural_swing(sk, 30)
    case = make_performer_case(sk, ref, PerformerCaseParams(n_video_frames=6, width_px=160, height_px=120,
                                                            max_deviation_deg=10.0, seed=2), body=body)
    stage2 = align_time(sk, body, ref, case.silhouettes, case.camera, AlignmentParams(yaw_offsets_deg=(0.0,)))
    params = RegistrationParams(bp=BPParams(n_particles=8, n_iterations=2), n_candidates=4)
    res = register(sk, body, ref, case.silhouettes, case.camera, stage2, params)
    assert res.status == "ok"
    assert res.correspondence[0] == 0 and res.correspondence[-1] == 29 and np.all(np.diff(res.correspondence) > 0)
    assert all(0 <= l < len(cs.postures) for l, cs in zip(res.chosen, res.candidates))
    assert res.performer.n_frames == 6 and np.all(np.isfinite(res.frame_error_deg))
    # eps_t' is the chosen candidate's error against the matched reference frame.
    again = register(sk, body, ref, case.silhouettes, case.camera, stage2, params)
    np.testing.assert_array_equal(again.chosen, res.chosen)
    np.testing.assert_allclose(again.frame_error_deg, res.frame_error_deg)
