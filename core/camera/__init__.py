"""Stage 1: the camera projection P (paper section 4): a pinhole camera with OpenCV lens distortion
(``pinhole``), read from calibration files, calibrated from a checkerboard or estimated (``sources``).
"""

from .pinhole import PinholeCamera, look_at_camera
from .sources import (load_camera, load_cameras, estimate_camera, calibrate_checkerboard, CameraEstimateParams,
                      CheckerboardParams)

__all__ = ["PinholeCamera", "look_at_camera", "load_camera", "load_cameras", "estimate_camera",
           "calibrate_checkerboard", "CameraEstimateParams", "CheckerboardParams"]
