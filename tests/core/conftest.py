import pytest

from sportreg.core.body_model import mannequin
from sportreg.core.camera import look_at_camera
from sportreg.core.raster import rasterize_mask
from sportreg.core.sample_motion import cmu_like_skeleton, procedural_swing
from sportreg.core.skeleton import forward_kinematics


@pytest.fixture(scope="module")
def swing_frame():
    """One frame of the procedural swing on the mannequin and its silhouette at 160x120: (skeleton, body, posture,
    camera, mask)."""
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    truth = procedural_swing(sk, 40).select([25])
    cam = look_at_camera([0.5, -4.0, 1.2], [0, 0, 0.9], fov_x_deg=40, width_px=160, height_px=120)
    obs = rasterize_mask(body.posed_vertices(forward_kinematics(sk, truth), 0), body.triangles, cam)
    return sk, body, truth, cam, obs
