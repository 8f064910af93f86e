import subprocess
import sys
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

import sportreg  # noqa: E402
from conftest import GOLF_BVH  # noqa: E402
from sportreg_paths import REPO  # noqa: E402


@pytest.fixture
def registered(clean_scene):
    sportreg.register()
    yield clean_scene
    sportreg.unregister()


def test_import_operator_loads_reference(registered):
    props = registered.sportreg
    props.reference_path = str(GOLF_BVH)
    assert bpy.ops.sportreg.import_reference() == {"FINISHED"}
    assert props.reference_armature is not None and props.reference_armature.type == "ARMATURE"
    assert "112 frames, 31 joints, 30 fps" in props.reference_summary


def test_import_operator_reports_bad_file(registered, tmp_path):
    registered.sportreg.reference_path = str(tmp_path / "missing.bvh")
    with pytest.raises(RuntimeError, match=r"missing\.bvh: file not found"):
        bpy.ops.sportreg.import_reference()
    assert registered.sportreg.reference_armature is None


def test_import_operator_is_greyed_out_without_a_path(registered):
    with pytest.raises(RuntimeError, match="Choose a reference motion file first"):
        bpy.ops.sportreg.import_reference()


def test_manifest_passes_blenders_validation():
    cli = Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
    assert cli.is_file(), cli
    out = subprocess.run([sys.executable, str(cli), "validate", str(REPO)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
