"""Bad reference input: every case raises a SportregError naming the file and the problem."""

import json

import pytest

bpy = pytest.importorskip("bpy")

from conftest import GOLF_BVH, MPFB2_DIR  # noqa: E402
from sportreg.core.io.bvh_check import inspect_bvh  # noqa: E402
from sportreg.core.errors import InputFileError, SkeletonMismatchError  # noqa: E402
from sportreg.sportreg_addon.adapter import (armature_from_skeleton, export_reference,  # noqa: E402
                                             load_reference)


def golf_text():
    return GOLF_BVH.read_text()


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_missing_file(clean_scene, tmp_path):
    missing = tmp_path / "nope.bvh"
    with pytest.raises(InputFileError, match=r"nope\.bvh: file not found"):
        load_reference(missing)


def test_unsupported_format(clean_scene, tmp_path):
    p = write(tmp_path, "motion.c3d", "x")
    with pytest.raises(InputFileError, match=r"motion\.c3d: unsupported reference format"):
        load_reference(p)


def test_not_a_bvh(clean_scene, tmp_path):
    p = write(tmp_path, "junk.bvh", "hello\nworld\n")
    with pytest.raises(InputFileError, match=r"junk\.bvh: not a BVH file"):
        load_reference(p)


def test_broken_hierarchy(clean_scene, tmp_path):
    lines = golf_text().splitlines()
    # Drop the closing brace of the first End Site: one '{' stays open.
    end_site = next(i for i, ln in enumerate(lines) if ln.strip() == "End Site")
    close = next(i for i in range(end_site + 2, len(lines)) if lines[i].strip() == "}")
    del lines[close]
    p = write(tmp_path, "broken.bvh", "\n".join(lines) + "\n")
    with pytest.raises(InputFileError, match=r"broken\.bvh: broken hierarchy: 1 unclosed"):
        load_reference(p)


def test_wrong_channel_count_in_header(clean_scene, tmp_path):
    text = golf_text().replace("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 4 Zrotation Yrotation Xrotation",
                               1)
    p = write(tmp_path, "channels.bvh", text)
    with pytest.raises(InputFileError, match=r"channels\.bvh: line 9: CHANNELS says 4 channels but lists 3"):
        load_reference(p)


def test_frame_with_too_few_values(clean_scene, tmp_path):
    lines = golf_text().splitlines()
    last = len(lines) - 1
    lines[last] = " ".join(lines[last].split()[:-3])
    p = write(tmp_path, "short.bvh", "\n".join(lines) + "\n")
    with pytest.raises(InputFileError, match=r"short\.bvh: line \d+: frame 111 has 93 values.*96 channels"):
        load_reference(p)


def test_frame_count_mismatch(clean_scene, tmp_path):
    text = golf_text().replace("Frames: 112", "Frames: 120")
    p = write(tmp_path, "count.bvh", text)
    with pytest.raises(InputFileError, match=r"count\.bvh: header says 120 frames but the file holds 112"):
        load_reference(p)


def test_good_bvh_summary():
    s = inspect_bvh(GOLF_BVH)
    assert (len(s.joint_names), s.n_channels, s.n_frames) == (31, 96, 112)
    assert s.fps == pytest.approx(30.0, abs=1e-3)


def test_armature_without_animation(clean_scene, tmp_path):
    ref = load_reference(GOLF_BVH)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    armature_from_skeleton(ref.skeleton, name="static")
    p = tmp_path / "static.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(p), copy=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with pytest.raises(InputFileError, match=r"static\.blend: armature 'static' has no animation"):
        load_reference(p)


@pytest.mark.parametrize("suffix", [".fbx", ".glb"])
def test_file_without_armature(clean_scene, tmp_path, suffix):
    mesh = bpy.data.meshes.new("cube")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    ob = bpy.data.objects.new("tri", mesh)
    clean_scene.collection.objects.link(ob)
    p = export_reference(ob, tmp_path / f"mesh_only{suffix}", 1, 2)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with pytest.raises(InputFileError, match=rf"mesh_only\{suffix}: holds no armature \(found: MESH\)"):
        load_reference(p)


def mpfb2_rig_joints():
    return sorted(json.loads((MPFB2_DIR / "rig.cmu_mb.json").read_text()))


def test_cmu_reference_matches_the_mpfb2_rig(clean_scene):
    ref = load_reference(GOLF_BVH, required_joints=mpfb2_rig_joints())
    assert ref.skeleton.n_joints == 31


def test_skeleton_names_not_matching_body_model(clean_scene, tmp_path):
    text = golf_text().replace("LeftForeArm", "LeftElbow").replace("RightForeArm", "RightElbow")
    p = write(tmp_path, "renamed.bvh", text)
    with pytest.raises(SkeletonMismatchError, match=r"renamed\.bvh: .*lacks 2 joint.*LeftForeArm, RightForeArm"):
        load_reference(p, required_joints=mpfb2_rig_joints())
