"""A clean plate brought to the video's own pixels.

A plate shot apart from the video differs from the video's background by more than sensor noise: exposure, the
codec's blur and blocks (the benchmarks' 160x120 mp4 clips against their plate: 90th percentile 10, 99th 23 levels
away from the person, against 5 and 8 for the video's own temporal median), so the weak threshold marks a halo of
background as person, and textured regions a second "person". Where the person leaves a pixel uncovered the video
itself shows its background: each sampled frame's person region (its difference to the current background above
``strong_diff_u8`` in the first round, ``weak_diff_u8`` after, closed and dilated as in ``background``) is
excluded, the median of the remaining samples replaces the plate, and pixels never uncovered keep the plate's
value. ``plate_refine_iterations`` rounds (0: the plate as given).
"""

from dataclasses import replace

import numpy as np

from .background import _masked_median, _person_regions, sample_indices
from .params import SegmentationParams


def refined_plate(frames_bgr, plate_bgr, params=SegmentationParams(), seen=None):
    """(H, W, 3) uint8: ``plate_bgr`` replaced by the video's own background where some sampled frame of
    ``frames_bgr`` (N, H, W, 3) leaves it uncovered; ``seen`` (N, H, W) bool: the pixels each frame saw (a
    compensated moving camera), or None (all)."""
    frames = np.asarray(frames_bgr)
    plate = np.asarray(plate_bgr)
    idx = sample_indices(len(frames), params.background_max_frames)
    samples = frames[idx]
    vis = np.ones(samples.shape[:3], bool) if seen is None else np.asarray(seen, bool)[idx]
    background = plate
    for k in range(params.plate_refine_iterations):
        # The first round against the plate itself: its mismatch reaches the weak threshold almost everywhere.
        round_params = replace(params, weak_diff_u8=params.strong_diff_u8) if k == 0 else params
        keep = vis & ~_person_regions(samples, background, round_params)
        background = _masked_median(samples, keep, plate)
    return background
