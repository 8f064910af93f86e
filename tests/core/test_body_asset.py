"""The shipped body asset (core/assets/mpfb2_body.npz): what scripts/make_body_asset.py makes from the MPFB2 data
(../shared/data/mpfb2), small, and giving the very body the data directory gives; ``make_body``'s kinds and errors.

The golf and baseball skeletons are read by Blender's BVH importer (skipped without bpy); the procedural CMU-named
skeleton needs no bpy.
"""

import zipfile
from dataclasses import replace

import numpy as np
import pytest

from conftest import BASEBALL_BVH, GOLF_BVH, MPFB2_DIR
from sportreg.core.body.asset import (BODY_KINDS, FORMAT_VERSION, LICENSE_FILE, SOLVER_TRIANGLES, asset_bytes,
                                      build_asset_arrays, default_body_asset_path, make_body, mesh_arrays,
                                      read_asset_arrays)
from sportreg.core.errors import InputFileError, ParameterError, SkeletonMismatchError
from sportreg.core.body.mpfb2 import fit_to_skeleton, load_mpfb2_mesh, mpfb2_body
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton
from sportreg.core.body.skeleton import forward_kinematics, skeleton_from_rest_points

ASSET = default_body_asset_path()
MESH_FIELDS = ("vertices_m", "triangles", "source_vertex_index", "heads_m", "tails_m", "weights", "triangle_bone")
BODY_FIELDS = ("vertices_local_m", "vertex_part", "triangles", "triangle_part", "part_joint_indices")


@pytest.fixture(scope="module")
def regenerated():
    return build_asset_arrays(MPFB2_DIR)


@pytest.fixture(scope="module")
def skeletons():
    """{name: skeleton}: the procedural CMU-named one, and the CMU golf and baseball BVHs as the add-on reads them."""
    out = {"cmu_like": cmu_like_skeleton()}
    try:
        import bpy
    except ImportError:
        return out
    from sportreg.sportreg_addon.adapter import load_reference
    for name, path in (("golf", GOLF_BVH), ("baseball", BASEBALL_BVH)):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        out[name] = load_reference(path).skeleton
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return out


def test_committed_asset_is_what_the_script_makes(regenerated):
    committed = read_asset_arrays(ASSET)
    assert committed.keys() == regenerated.keys()
    for key, want in regenerated.items():
        got = committed[key]
        assert got.dtype == want.dtype and got.shape == want.shape, key
        np.testing.assert_array_equal(got, want, err_msg=f"{ASSET}: {key} differs from the MPFB2 data: run "
                                                         "scripts/make_body_asset.py")
    assert int(committed["format_version"]) == FORMAT_VERSION
    assert list(committed["source_files"]) == sorted(["base.obj", "basemesh_vertex_groups.json", "rig.cmu_mb.json",
                                                      "weights.cmu_mb.json"])
    assert asset_bytes(regenerated) == asset_bytes(build_asset_arrays(MPFB2_DIR))  # deterministic, byte for byte


def test_the_script_writes_the_asset_and_its_licence(tmp_path):
    import make_body_asset  # scripts/ is on sys.path (conftest)
    out = tmp_path / "assets" / "body.npz"
    assert make_body_asset.main(["--data", str(MPFB2_DIR), "--out", str(out)]) == 0
    a, b = read_asset_arrays(out), read_asset_arrays(ASSET)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    licence = (out.parent / LICENSE_FILE).read_text()
    assert licence == (ASSET.parent / LICENSE_FILE).read_text()
    assert "CC0 1.0" in licence and "anny` 0.6.2" in licence and "scripts/make_body_asset.py" in licence
    assert licence.endswith((MPFB2_DIR / "LICENSE.md").read_text())
    assert make_body_asset.main(["--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x.npz")]) == 2


def test_asset_is_small_sparse_and_derived():
    size_b = ASSET.stat().st_size
    assert size_b < 600_000, size_b  # 439 kB; the MPFB2 files it is made from hold 4.9 MB
    with zipfile.ZipFile(ASSET) as zf:
        assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in zf.infolist())
    a = read_asset_arrays(ASSET)
    n_v, n_b = len(a["vertices_m"]), len(a["bone_names"])
    assert n_v == 13380 and n_b == 31
    dense = load_mpfb2_mesh(MPFB2_DIR).weights
    assert len(a["weight_value"]) == np.count_nonzero(dense) < 0.1 * dense.size  # only the nonzero weights
    assert np.all(a["weight_value"] > 0)
    shared = {p.read_bytes() for p in MPFB2_DIR.iterdir() if p.is_file()}
    assert ASSET.read_bytes() not in shared


def test_mesh_from_the_asset_is_the_mesh_from_the_data():
    a, d = load_mpfb2_mesh(ASSET), load_mpfb2_mesh(MPFB2_DIR)
    assert a.bone_names == d.bone_names
    for field in MESH_FIELDS:
        got, want = getattr(a, field), getattr(d, field)
        assert got.dtype == want.dtype, field
        np.testing.assert_array_equal(got, want, err_msg=field)  # float64 in the asset: lossless


@pytest.mark.parametrize("name", ["cmu_like", "golf", "baseball"])
def test_body_from_the_asset_is_the_body_from_the_data(skeletons, name):
    if name not in skeletons:
        pytest.skip("bpy is needed to read the BVH")
    sk = skeletons[name]
    _, mapping_a, rest_a = fit_to_skeleton(sk, ASSET)
    _, mapping_d, rest_d = fit_to_skeleton(sk, MPFB2_DIR)
    assert mapping_a == mapping_d
    np.testing.assert_allclose(rest_a, rest_d, rtol=0, atol=1e-9)
    # The solver body exactly as the benchmarks build it (from the data directory), and as the pipeline does.
    bench = mpfb2_body(sk, MPFB2_DIR, decimate_to_triangles=3500)
    for body in (mpfb2_body(sk, ASSET, decimate_to_triangles=3500), make_body(sk, "mpfb2_solver")):
        assert body.name == bench.name == "mpfb2_solver" and body.part_names == bench.part_names
        for field in BODY_FIELDS:
            got, want = getattr(body, field), getattr(bench, field)
            if field == "vertices_local_m":
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-9, err_msg=field)
            else:
                np.testing.assert_array_equal(got, want, err_msg=field)
    assert SOLVER_TRIANGLES == 3500 and abs(bench.n_triangles - 3500) < 70  # the decimation aims at the count


def test_make_body_kinds_and_errors():
    sk = cmu_like_skeleton()
    assert BODY_KINDS == ("mpfb2_solver", "mannequin")
    assert make_body(sk, "mannequin").name == "mannequin"
    assert make_body(sk).name == "mpfb2_solver"
    with pytest.raises(ParameterError, match="`kind` must be one of mpfb2_solver, mannequin, got 'capsules'"):
        make_body(sk, "capsules")
    rest = forward_kinematics(sk, sk.rest_posture(1))
    names = [n.replace("LThumb", "LeftThumb") for n in sk.joint_names]
    other = skeleton_from_rest_points(names, sk.parent_indices, rest.joint_xyz_m[0], rest.tail_xyz_m[0])
    with pytest.raises(SkeletonMismatchError, match="lacks 1 joint.*LThumb"):
        make_body(other, "mpfb2_solver")
    assert make_body(other, "mannequin").n_triangles > 0


def test_bad_asset_files_are_named(tmp_path):
    sk = cmu_like_skeleton()
    missing = tmp_path / "missing.npz"
    with pytest.raises(InputFileError, match="body asset not found") as info:
        make_body(sk, "mpfb2_solver", source=missing)
    assert info.value.path == str(missing)
    with pytest.raises(InputFileError, match="neither the MPFB2 data directory nor a body asset"):
        load_mpfb2_mesh(tmp_path / "nothing_here")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip" * 10)
    with pytest.raises(InputFileError, match="cannot be read as a body asset") as info:
        load_mpfb2_mesh(garbage)
    assert info.value.path == str(garbage)
    arrays = read_asset_arrays(ASSET)
    partial = tmp_path / "partial.npz"
    np.savez(partial, **{k: v for k, v in arrays.items() if k != "weight_value"})
    with pytest.raises(InputFileError, match="lacks weight_value"):
        load_mpfb2_mesh(partial)
    old = tmp_path / "old.npz"
    np.savez(old, **(arrays | {"format_version": np.array(0, np.int32)}))
    with pytest.raises(InputFileError, match="format 0.*regenerate it with scripts/make_body_asset.py"):
        load_mpfb2_mesh(old)
    broken = tmp_path / "broken.npz"
    np.savez(broken, **(arrays | {"weight_bone": np.full_like(arrays["weight_bone"], 40)}))
    with pytest.raises(InputFileError, match="not a CSR table"):
        load_mpfb2_mesh(broken)


def test_mesh_arrays_round_trip_a_small_mesh(tmp_path):
    """A hand-made two-triangle mesh: the CSR table holds exactly its nonzero weights, row by row."""
    mesh = load_mpfb2_mesh(ASSET)
    w = np.zeros((4, len(mesh.bone_names)))
    w[0, 3], w[1, [3, 5]], w[2, 5], w[3, [0, 1, 2]] = 1.0, (0.25, 0.75), 1.0, (0.5, 0.25, 0.25)
    small = replace(mesh, vertices_m=np.eye(4, 3), triangles=np.array([[0, 1, 2], [0, 2, 3]]),
                    source_vertex_index=np.arange(4), weights=w, triangle_bone=np.array([5, 3]))
    a = mesh_arrays(small)
    np.testing.assert_array_equal(a["weight_indptr"], [0, 1, 3, 4, 7])
    np.testing.assert_array_equal(a["weight_bone"], [3, 3, 5, 5, 0, 1, 2])
    np.testing.assert_array_equal(a["weight_value"], [1.0, 0.25, 0.75, 1.0, 0.5, 0.25, 0.25])
    path = tmp_path / "small.npz"
    path.write_bytes(asset_bytes(a))
    back = load_mpfb2_mesh(path)
    np.testing.assert_array_equal(back.weights, w)
    np.testing.assert_array_equal(back.triangles, small.triangles)
