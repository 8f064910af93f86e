"""Parts the performer never moves, without a clean plate: carried from the frames where the mask holds them.

A golfer's legs and feet hold still through the swing: no frame shows the floor behind them, so the background
estimated from the video holds them and the difference to it misses them in most frames. In the frames where they
differ from it (the clip's first frames, before the median settled on them) the mask has them. ``carry_held_parts``
carries each frame's mask to its neighbour, forwards and backwards through the clip: a pixel the performer covered in
the previous frame whose colour has not changed since (by at most ``held_max_change_u8``, max over B, G, R) and that
joins the neighbour's own mask is the performer there too. A part that never changes colour is never uncovered;
the floor a moving part leaves changes colour and is dropped. What it cannot tell: a wrong pixel (a ghost) that stays
unchanged is carried too; ``quality.mask_quality`` flags such frames.
"""

import numpy as np

from .masks import components_touching


def carry_held_parts(frames_bgr, masks, max_change_u8, seen=None):
    """(N, H, W) bool: ``masks`` (of ``frames_bgr`` (N, H, W, 3) uint8, the performer's, empty where not found) with
    the unchanged pixels of the neighbouring frames' masks joined, forwards and backwards. ``seen``: (N, H, W) bool
    pixels each frame saw (a compensated moving camera), or None."""
    masks = np.asarray(masks, bool)
    if max_change_u8 <= 0 or len(masks) < 2:
        return masks
    out = masks.copy()
    for order in (range(len(masks)), range(len(masks) - 1, -1, -1)):
        carried, prev = masks.copy(), None
        for t in order:
            if not masks[t].any():
                prev = None  # the performer lost: nothing to carry over the gap
                continue
            if prev is not None:
                same = np.abs(frames_bgr[t].astype(np.int16) - frames_bgr[prev]).max(axis=2) <= max_change_u8
                grown = masks[t] | (carried[prev] & same)
                if seen is not None:
                    grown &= seen[t]
                carried[t] = components_touching(grown, masks[t])
            prev = t
        out |= carried
    return out

