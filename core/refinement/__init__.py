"""Stage 4: one candidate per frame and the refined correspondence (paper section 7, eq. 9-13).

``dp``: the refinement DP; ``registration``: stages 3 and 4 over a video, from the stage-2 start.
"""

from .dp import RefinementResult, refinement_dp
from .registration import RegistrationParams, RegistrationResult, register

__all__ = ["RefinementResult", "refinement_dp", "RegistrationParams", "RegistrationResult", "register"]
