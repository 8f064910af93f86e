"""Real expert motion must lie within the default human joint limits, and a posture outside must not."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from conftest import BASEBALL_BVH, GOLF_BVH  # noqa: E402
from sportreg.core.body.joint_limits import cmu_default_limits  # noqa: E402
from sportreg.sportreg_addon.adapter import load_reference  # noqa: E402


@pytest.mark.parametrize("path", [GOLF_BVH, BASEBALL_BVH], ids=["golf", "baseball"])
def test_real_cmu_motion_within_default_limits(clean_scene, path):
    ref = load_reference(path)
    limits = cmu_default_limits(ref.skeleton)
    assert limits.within(ref.postures.local_rotations_wxyz).all()
    # A knee bent 40 deg the wrong way is outside, and projection brings it back.
    comps = limits.components_deg(ref.postures.local_rotations_wxyz[:1])
    knee = ref.skeleton.index("LeftLeg")
    comps[0, knee, 0] = -40.0
    bad = limits.from_components_deg(comps)
    assert limits.violation_deg(bad)[0, knee] == pytest.approx(35.0, abs=1e-6)
    fixed = limits.project(bad)
    assert limits.violation_deg(fixed)[0, knee] < 1e-6
    np.testing.assert_allclose(limits.components_deg(fixed)[0, knee, 0], -5.0, atol=1e-6)
