"""Parts the performer never moves, without a clean plate: carried on from the frames where the mask holds them.

A golfer's legs and feet hold still through the swing: no frame shows the floor behind them, so the background
estimated from the video holds them and the difference to it misses them in most frames. In the frames where they
differ from it (the clip's first frames, before the performer settled) the mask has them. ``carry_held_parts``
carries each frame's mask on to the next frame: a pixel the performer covered in the previous frame whose colour has
not changed since (by at most ``held_max_change_u8``, max over B, G, R) and that joins the next frame's own mask is
the performer there too. The floor a moving part leaves changes colour and is dropped. Not carried: where the frame
shows a held pose's background (``held_background``: the performer has left it), thin strips (a background edge the mask
once touched). Forwards only: carried backwards too, the held pose's region was carried into the frames before the
performer arrived (docs/experiments.md). What it cannot tell: a part coloured like the background it leaves is
carried as a ghost; ``quality.mask_quality`` flags such frames.
"""

import cv2
import numpy as np

from .masks import components_touching
from .tracks import disk


def carry_held_parts(frames_bgr, masks, max_change_u8, seen=None, held_background=None):
    """(N, H, W) bool: ``masks`` (of ``frames_bgr`` (N, H, W, 3) uint8, the performer's, empty where not found) with
    the unchanged pixels of the previous frame's (carried) mask joined. ``seen``: (N, H, W) bool pixels each frame saw
    (a compensated moving camera), or None. ``held_background``: (background (H, W, 3) uint8, switched (H, W) bool,
    match_u8): where a held pose's background was found (``switched``) and the frame shows it (within ``match_u8``)
    nothing is carried; or None."""
    masks = np.asarray(masks, bool)
    out = masks.copy()
    if max_change_u8 <= 0:
        return out
    for t in range(1, len(masks)):
        if not masks[t].any() or not masks[t - 1].any():
            continue  # the performer lost: nothing is carried over the gap
        same = np.abs(frames_bgr[t].astype(np.int16) - frames_bgr[t - 1]).max(axis=2) <= max_change_u8
        extra = out[t - 1] & same & ~masks[t]
        if seen is not None:
            extra &= seen[t]
        if held_background is not None:
            background, switched, match_u8 = held_background
            extra &= ~(switched & (np.abs(frames_bgr[t].astype(np.int16) - background).max(axis=2) <= match_u8))
        out[t] = components_touching(masks[t] | extra, masks[t])
    for t in range(len(out)):
        extra = cv2.morphologyEx((out[t] & ~masks[t]).astype(np.uint8), cv2.MORPH_OPEN, disk(1)) > 0
        out[t] = components_touching(masks[t] | extra, masks[t]) if masks[t].any() else masks[t]
    return out
