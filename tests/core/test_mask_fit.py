"""Postures fitted to a clip's masks (the segmentation's person prior, ``core.postures.mask_fit``)."""

import numpy as np
import pytest

from sportreg.core.body.skeleton import forward_kinematics
from sportreg.core.errors import ParameterError
from sportreg.core.imaging.raster import rasterize_mask
from sportreg.core.postures.mask_fit import fit_to_masks
from sportreg.core.synthetic.sample_motion import procedural_swing


def _render(sk, body, postures, cam):
    fk = forward_kinematics(sk, postures)
    return np.stack([rasterize_mask(body.posed_vertices(fk, t), body.triangles, cam) for t in range(postures.n_frames)])


def _iou(a, b):
    return (a & b).sum(axis=(1, 2)) / (a | b).sum(axis=(1, 2))


def test_the_fit_brings_a_lagging_posture_onto_the_masks(swing_frame):
    sk, body, _, cam, _ = swing_frame
    motion = procedural_swing(sk, 40)
    truth = motion.select([28, 25, 31])
    start = motion.select([25, 22, 28])  # the reference three frames behind the performer
    masks = _render(sk, body, truth, cam)
    valid = np.array([True, False, True])
    fitted = fit_to_masks(sk, body, start, masks, valid, cam, 0)
    before, after = _iou(_render(sk, body, start, cam), masks), _iou(_render(sk, body, fitted, cam), masks)
    assert after[0] > before[0] + 0.05 and after[2] > before[2] + 0.05, (before, after)
    # A frame not flagged valid keeps its posture.
    np.testing.assert_array_equal(fitted.local_rotations_wxyz[1], start.local_rotations_wxyz[1])
    assert fitted.n_frames == 3 and fitted.fps == start.fps


def test_the_fit_names_mismatched_inputs(swing_frame):
    sk, body, truth, cam, obs = swing_frame
    with pytest.raises(ParameterError, match="2 postures"):
        fit_to_masks(sk, body, truth.select([0, 0]), obs[None], np.ones(1, bool), cam, 0)
    with pytest.raises(ParameterError, match="camera's image"):
        fit_to_masks(sk, body, truth, obs[None, :60], np.ones(1, bool), cam, 0)
