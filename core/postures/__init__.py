"""Stage 3: posture candidates per video frame (paper section 6).

``body_tree``: the body as a tree of BP nodes and the prior; ``bp``: nonparametric belief propagation
(eq. 7-8); ``contour_fit`` and ``polish``: our sub-pixel fit and local descent after BP; ``candidates``:
connected postures from the particles and their depth flips.
"""

from .bp import BPParams, BPResult, run_bp
from .candidates import CandidateSet, make_candidates
from .contour_fit import ContourFitParams, contour_fit
from .polish import PolishParams, polish

__all__ = ["BPParams", "BPResult", "run_bp", "CandidateSet", "make_candidates", "ContourFitParams", "contour_fit",
           "PolishParams", "polish"]
