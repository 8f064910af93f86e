"""sportreg core: the science, with numpy, scipy and OpenCV only (never bpy or mathutils).

One subpackage per stage of the paper (camera: 1, temporal: 2, postures: 3, refinement: 4) and what they
share (body, imaging, segmentation, io, synthetic cases).
"""

from . import (body, camera, errors, executors, imaging, io, job, jobs, phases, postures, refinement,  # noqa: F401
               segmentation, status, synthetic, temporal)
