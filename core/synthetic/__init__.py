"""Cases with known truth: synthetic performers, the paper's protocol (section 8), the embedded sample's
motion, and real expert-vs-performer pairs.
"""

from .performer_case import PerformerCaseParams, PerformerCase, make_performer_case, load_truth
from .protocol import ProtocolParams, make_protocol_set
from .sample_motion import cmu_like_skeleton, procedural_swing
from .real_pairs import oracle_correspondence, JointFault

__all__ = ["PerformerCaseParams", "PerformerCase", "make_performer_case", "load_truth", "ProtocolParams",
           "make_protocol_set", "cmu_like_skeleton", "procedural_swing", "oracle_correspondence", "JointFault"]
