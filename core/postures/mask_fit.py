"""Postures fitted to a clip's masks by the contour fit alone: the person prior of the segmentation's later passes.

Without a clean plate, the segmentation's second pass takes a render of the registered body as the person prior
(``core.segmentation.background``). Stage 2's matched reference (the expert at C and T) overlaps the performer's
true masks by IoU 0.64-0.72 on the phone benchmark's clips; fitted to the masks of the pass before, it comes closer
(0.75-0.84), and the pass it seeds gains with it (docs/experiments.md). Stage 3's contour fit
(``core.postures.contour_fit``) moves all nodes at once at sub-pixel precision on the mask's outline, at a tenth of
BP's time; BP's search gained no more for a prior.
"""

import numpy as np

from ..body.joint_limits import cmu_default_limits
from ..body.skeleton import PostureSequence
from ..errors import ParameterError
from ..imaging.working import working_view
from .body_tree import BodyTree
from .bp import BPParams
from .contour_fit import ContourFitParams, contour_fit


def fit_to_masks(skeleton, body, postures, masks, valid, camera, working_person_height_px, bp_params=BPParams(),
                 progress=None):
    """``postures`` (one per frame of ``masks`` (N, H, W) bool, seen through ``camera``) each fitted to its frame's
    mask at the working view (``core.imaging.working``, the person ``working_person_height_px`` tall); frames not
    ``valid`` keep their posture. ``progress(i, n)`` after each frame."""
    masks = np.asarray(masks, dtype=bool)
    valid = np.asarray(valid, dtype=bool)
    if postures.n_frames != len(masks) or len(valid) != len(masks):
        raise ParameterError(f"fit_to_masks: {postures.n_frames} postures and {len(valid)} flags for "
                             f"{len(masks)} masks.")
    if masks.shape[1:] != (camera.height_px, camera.width_px):
        raise ParameterError(f"fit_to_masks: the masks are {masks.shape[1:]}, the camera's image is "
                             f"{(camera.height_px, camera.width_px)} (rows, cols).")
    view = working_view(masks, valid, working_person_height_px)
    view_camera, view_masks = view.camera(camera), view.masks(masks)
    limits = cmu_default_limits(skeleton)
    fit_params = bp_params.contour_fit or ContourFitParams()
    root = np.array(postures.root_translation_m)
    local = np.array(postures.local_rotations_wxyz)
    for t in range(len(masks)):
        if valid[t]:
            start = postures.select([t])
            tree = BodyTree(skeleton, body, start, bp_params.joints)
            fitted = contour_fit(tree, start, view_masks[t], view_camera, bp_params, limits,
                                 fit_params).posture
            root[t], local[t] = fitted.root_translation_m[0], fitted.local_rotations_wxyz[0]
        if progress is not None:
            progress(t + 1, len(masks))
    return PostureSequence(root, local, postures.fps, postures.start_frame)
