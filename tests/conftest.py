import inspect
import os
import sys
import tempfile
from pathlib import Path

import pytest

# Before any test imports bpy: keep Blender's user files out of ~/.config.
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-test-blender-"))

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
from sportreg_paths import REPO, SHARED_DATA, load_sportreg  # noqa: E402

load_sportreg()

GOLF_BVH = SHARED_DATA / "cmu_golf" / "63_01_30fps.bvh"
BASEBALL_BVH = SHARED_DATA / "cmu_baseball" / "124_01_30fps.bvh"
MPFB2_DIR = SHARED_DATA / "mpfb2"


@pytest.fixture
def clean_scene():
    """A factory-empty Blender scene for one test, reset again afterwards."""
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield bpy.context.scene
    bpy.ops.wm.read_factory_settings(use_empty=True)


@pytest.fixture(scope="session")
def repo_root():
    return REPO


@pytest.fixture(scope="module")
def swing_frame():
    """One frame of the procedural swing on the mannequin and its silhouette at 160x120: (skeleton, body, posture,
    camera, mask)."""
    from sportreg.core.body.model import mannequin
    from sportreg.core.camera.pinhole import look_at_camera
    from sportreg.core.imaging.raster import rasterize_mask
    from sportreg.core.synthetic.sample_motion import cmu_like_skeleton, procedural_swing
    from sportreg.core.body.skeleton import forward_kinematics
    sk = cmu_like_skeleton()
    body = mannequin(sk)
    truth = procedural_swing(sk, 40).select([25])
    cam = look_at_camera([0.5, -4.0, 1.2], [0, 0, 0.9], fov_x_deg=40, width_px=160, height_px=120)
    obs = rasterize_mask(body.posed_vertices(forward_kinematics(sk, truth), 0), body.triangles, cam)
    return sk, body, truth, cam, obs


@pytest.fixture
def address_only_reference(tmp_path):
    """The sample reference whose motion is its first 16 frames (the address, before the swing) played back and
    forth: a reference that moves but does not swing (a poor match for the sample's video)."""
    src = REPO / "sample_scenes" / "sample_swing.bvh"
    lines = src.read_text().splitlines()
    at = next(i for i, ln in enumerate(lines) if ln.strip() == "MOTION")
    frames = lines[at + 3:]
    cycle = frames[:16] + frames[14:0:-1]
    dst = tmp_path / "address.bvh"
    dst.write_text("\n".join(lines[:at + 3] + [cycle[i % len(cycle)] for i in range(len(frames))]) + "\n")
    return dst


_DATA_NAMES = ("SHARED_DATA", "GOLF_BVH", "BASEBALL_BVH", "MPFB2_DIR")
_TESTS = Path(__file__).resolve().parent


def _source(obj):
    try:
        return inspect.getsource(obj)
    except (OSError, TypeError):
        return ""


def pytest_collection_modifyitems(config, items):
    """The markers of pyproject.toml: ``bpy`` for tests/addon and the batch tests (they run Blender), ``data``
    for tests whose module or fixtures read ../shared/data."""
    for item in items:
        path = Path(item.path)
        if _TESTS / "addon" in path.parents or path.parent == _TESTS:
            item.add_marker(pytest.mark.bpy)
        code = _source(getattr(item, "module", None))  # a module's helpers may read the data for its tests
        for name in getattr(item, "fixturenames", ()):
            defs = item._fixtureinfo.name2fixturedefs.get(name, ())
            code += "".join(_source(d.func) for d in defs)
        if any(n in code for n in _DATA_NAMES):
            item.add_marker(pytest.mark.data)
