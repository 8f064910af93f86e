"""The masks' doubt flags (``core.segmentation.quality.mask_quality``) on rasterised bodies: a second person beside
the performer and a hole are flagged, a clean mask is not; a good mask is judged against the alternative (a stage-3
candidate) that explains it when the registered posture is off it."""

import numpy as np
import pytest

from sportreg.core.body.skeleton import PostureSequence, forward_kinematics
from sportreg.core.errors import ParameterError
from sportreg.core.imaging.raster import rasterize_mask
from sportreg.core.segmentation.quality import mask_quality
from sportreg.core.synthetic.sample_motion import procedural_swing


def _render(sk, body, postures, cam):
    fk = forward_kinematics(sk, postures)
    return np.stack([rasterize_mask(body.posed_vertices(fk, t), body.triangles, cam) for t in range(postures.n_frames)])


def _shifted(postures, dx_m):
    return PostureSequence(postures.root_translation_m + [dx_m, 0.0, 0.0], postures.local_rotations_wxyz, postures.fps)


@pytest.fixture(scope="module")
def clip(swing_frame):
    sk, body, _, cam, _ = swing_frame
    motion = procedural_swing(sk, 40).select(np.arange(10, 30))
    return sk, body, cam, motion, _render(sk, body, motion, cam)


def test_a_second_person_and_a_hole_are_flagged_a_clean_mask_is_not(clip):
    sk, body, cam, motion, renders = clip
    masks = renders.copy()
    other = _render(sk, body, _shifted(motion, 0.9), cam)  # a second body 0.9 m to the side
    masks[4] |= other[4]
    rows = np.nonzero(renders[9].any(axis=1))[0]
    masks[9, rows[0] + int(0.55 * np.ptp(rows)):] = False  # the legs lost in the background
    q = mask_quality(masks, renders)
    assert q.flagged_frames == [4, 9], (q.flagged_frames, np.round(q.render_iou, 2))
    assert "far_parts" in q.reasons[4] and "missing_parts" in q.reasons[9]
    assert np.all(q.render_iou[q.flagged == 0] == 1.0) and np.all(q.render_index == 0)


def test_a_good_mask_is_judged_against_the_candidate_that_explains_it(clip):
    sk, body, cam, motion, renders = clip
    off = _render(sk, body, _shifted(motion, 0.25), cam)  # stage 4's posture pulled 0.25 m off the mask
    registered = renders.copy()
    registered[6] = off[6]
    alone = mask_quality(renders, registered)
    assert alone.flagged_frames == [6] and alone.render_iou[6] < 0.75  # against the registered posture only
    alternatives = np.stack([registered, np.roll(renders, 1, axis=0), renders], axis=1)  # K = 3: posture, candidates
    q = mask_quality(renders, alternatives)
    assert q.flagged_frames == [] and q.render_index[6] == 2 and q.render_iou[6] == 1.0
    # No candidate explains a second person: it stays flagged.
    masks = renders.copy()
    masks[6] |= _render(sk, body, _shifted(motion, 0.9), cam)[6]
    assert mask_quality(masks, alternatives).flagged_frames == [6]
    assert q.to_report()["render_index"][6] == 2


def test_mismatched_renders_are_refused_naming_them(clip):
    *_, renders = clip
    with pytest.raises(ParameterError, match="`renders`"):
        mask_quality(renders, renders[:, None, :, :-1])
