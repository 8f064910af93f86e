"""Stage 3 in worker processes and from a frame store gives exactly the serial, uncached result."""

import dataclasses
import os

import numpy as np
import pytest

from sportreg.core.temporal.alignment import AlignmentParams, align_time
from sportreg.core.body.model import mannequin
from sportreg.core.postures.bp import BPParams
from sportreg.core.postures.candidates import CandidateSet
from sportreg.core.synthetic.performer_case import PerformerCaseParams, make_performer_case
from sportreg.core.refinement.registration import RegistrationParams, register
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing
from sportreg.core.body.skeleton import PostureSequence
from sportreg.core.io.cache import FrameStore


def _case():
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    ref = procedural_swing(sk, 30)
    case = make_performer_case(sk, ref, PerformerCaseParams(n_video_frames=4, width_px=160, height_px=120,
                                                            max_deviation_deg=10.0, seed=3), body=body)
    stage2 = align_time(sk, body, ref, case.silhouettes, case.camera, AlignmentParams(yaw_offsets_deg=(0.0,)))
    return sk, body, ref, case, stage2


def _assert_same_candidates(a, b):
    assert len(a) == len(b)
    for ca, cb in zip(a, b):
        assert len(ca.postures) == len(cb.postures) and ca.flipped == cb.flipped
        np.testing.assert_array_equal(ca.distances, cb.distances)
        for pa, pb in zip(ca.postures, cb.postures):
            np.testing.assert_array_equal(pa.local_rotations_wxyz, pb.local_rotations_wxyz)
            np.testing.assert_array_equal(pa.root_translation_m, pb.root_translation_m)


def test_two_workers_and_a_resumed_store_match_the_serial_run(tmp_path):
    sk, body, ref, case, stage2 = _case()
    params = RegistrationParams(bp=BPParams(n_particles=8, n_iterations=2), n_candidates=4)
    serial = register(sk, body, ref, case.silhouettes, case.camera, stage2, params)
    seen = []
    parallel = register(sk, body, ref, case.silhouettes, case.camera, stage2,
                        dataclasses.replace(params, n_workers=2), lambda s, i, n: seen.append((i, n)))
    assert seen[-1] == (4, 4) and sorted(i for i, _ in seen) == [1, 2, 3, 4]
    _assert_same_candidates(serial.candidates, parallel.candidates)
    np.testing.assert_array_equal(serial.chosen, parallel.chosen)
    np.testing.assert_array_equal(serial.frame_error_deg, parallel.frame_error_deg)
    # A store holding frames 0 and 2 (as a killed run leaves it): only frames 1 and 3 are computed.
    store = FrameStore(tmp_path / "stage3", [CandidateSet, PostureSequence])
    store.save(0, serial.candidates[0])
    store.save(2, serial.candidates[2])
    computed = []

    class Spy(FrameStore):
        def save(self, i, value):
            computed.append(i)
            super().save(i, value)
    resumed = register(sk, body, ref, case.silhouettes, case.camera, stage2, params,
                       frame_store=Spy(store.folder, store.classes))
    assert computed == [1, 3]
    _assert_same_candidates(serial.candidates, resumed.candidates)
    np.testing.assert_array_equal(serial.correspondence, resumed.correspondence)
    np.testing.assert_array_equal(serial.per_bone_error_deg, resumed.per_bone_error_deg)


@dataclasses.dataclass
class Entry:
    postures: list
    flipped: list
    nodes: tuple
    distances: np.ndarray
    timings: dict


def test_cache_entries_come_back_exactly_and_damaged_ones_are_recomputed(tmp_path):
    store = FrameStore(tmp_path / "stage3", [Entry, PostureSequence])
    sk = cmu_like_skeleton()
    rng = np.random.default_rng(0)
    poses = PostureSequence(rng.normal(size=(1, 3)), rng.normal(size=(1, sk.n_joints, 4)), 9.83)
    good = Entry([poses, sk.rest_posture(1)], [(), (3, 5)], (1, 2), rng.normal(size=4), {"stage3": 1.5})
    store.save(0, good)
    back = store.load(0)
    assert back.flipped == [(), (3, 5)] and back.nodes == (1, 2) and back.timings == {"stage3": 1.5}
    np.testing.assert_array_equal(back.distances, good.distances)
    np.testing.assert_array_equal(back.postures[0].local_rotations_wxyz, poses.local_rotations_wxyz)
    assert back.postures[0].fps == 9.83
    data = store._path(0).read_bytes()
    for damaged in (data[:len(data) // 2], b"", b"PK\x03\x04 not a zip"):
        store._path(0).write_bytes(damaged)
        assert store.load(0) is None and not store.has(1)


def _exit_as_on_ctrl_c():
    os._exit(130)


def test_a_worker_ended_by_ctrl_c_is_told_from_a_crash():
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool
    from sportreg.core.refinement.registration import _worker_interrupted
    for code_fn, expected in ((_exit_as_on_ctrl_c, True), (_crash, False)):
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork")) as pool:
            fut = pool.submit(code_fn)
            with pytest.raises(BrokenProcessPool):
                fut.result()
            assert _worker_interrupted(pool, wait_s=2.0) is expected


def _crash():
    os._exit(1)
