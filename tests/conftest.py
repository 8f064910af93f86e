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
