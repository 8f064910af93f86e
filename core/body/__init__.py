"""The body: skeletons and forward kinematics, rotations, joint limits, the body model H (paper section 3),
the shipped MPFB2 body, and the posture error d_B (paper section 7).
"""

from .skeleton import Skeleton, PostureSequence, WorldPose, forward_kinematics
from .model import BodyModel, mannequin
from .asset import make_body, BODY_KINDS
from .joint_limits import JointLimits, cmu_default_limits
from .posture_error import PostureError, posture_error_deg

__all__ = ["Skeleton", "PostureSequence", "WorldPose", "forward_kinematics", "BodyModel", "mannequin", "make_body",
           "BODY_KINDS", "JointLimits", "cmu_default_limits", "PostureError", "posture_error_deg"]
