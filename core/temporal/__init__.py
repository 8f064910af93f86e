"""Stage 2: the approximate temporal correspondence C and rigid transform T (paper section 5, eq. 5-6).

``dp``: the dynamic programme over a cost matrix d(t', t); ``alignment``: the costs over sampled rigid
transforms, the DP, and T.
"""

from .dp import DEFAULT_WINDOW_FACTOR, TemporalResult, correspondence_dp, window_size
from .alignment import AlignmentParams, AlignmentResult, align_time, motion_contrast, silhouette_motion

__all__ = ["DEFAULT_WINDOW_FACTOR", "TemporalResult", "correspondence_dp", "window_size", "AlignmentParams",
           "AlignmentResult", "align_time", "motion_contrast", "silhouette_motion"]
