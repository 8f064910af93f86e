"""The Blender extension as users get it: the linux zip built by scripts/build_extension.py, installed
into bpy's (temporary) user extension repository, enabled, used, disabled and uninstalled.

What this proves and what it cannot: Blender's own installer accepts the zip, extracts the bundled
scipy and OpenCV wheels into the extensions' site-packages and puts that folder on sys.path, and the
add-on imports as ``bl_ext.user_default.sportreg`` (relative imports only) and runs an operator. In the
bpy module, scipy and cv2 are already importable from the virtualenv (and loaded first), so the
operator itself runs on the virtualenv's copies; a separate interpreter therefore imports scipy and cv2
from the extracted wheels alone to show that those work.
"""

import importlib
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

import build_extension  # noqa: E402  (scripts/ is on sys.path via conftest)
from sportreg_paths import REPO  # noqa: E402

SAMPLE = REPO / "sample_scenes" / "sample_swing.bvh"
MODULE = "bl_ext.user_default.sportreg"


@pytest.fixture(scope="module")
def linux_zip(tmp_path_factory):
    zips = build_extension.build(["linux-x64"], tmp_path_factory.mktemp("dist"), build_extension.default_cache_dir())
    return zips["linux-x64"]


def test_linux_zip_holds_the_extension_and_its_wheels(linux_zip):
    names = zipfile.ZipFile(linux_zip).namelist()
    assert {n.split("/", 1)[0] for n in names} == {"blender_manifest.toml", "__init__.py", "sportreg_addon", "core",
                                                   "wheels"}
    wheels = sorted(Path(n).name for n in names if n.startswith("wheels/"))
    assert len(wheels) == 2
    assert wheels[0].startswith("opencv_python_headless-4.11.0.86-cp37-abi3-manylinux")
    assert wheels[1].startswith("scipy-1.15.3-cp311-cp311-manylinux") and wheels[1].endswith("x86_64.whl")
    assert "sportreg_addon/operators.py" in names and "core/refinement/registration.py" in names
    assert "core/assets/mpfb2_body.npz" in names and "core/assets/MPFB2_LICENSE.md" in names  # the body, CC0


def _rewrite_zip(src, dst, drop=(), add=()):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if item.filename not in drop:
                zout.writestr(item, zin.read(item.filename))
        for name in add:
            zout.writestr(name, "x = 1\n")


def test_the_check_fails_loudly_on_a_missing_wheel_or_a_stray_file(linux_zip, tmp_path):
    wheels = build_extension.download_wheels(["linux-x64"], build_extension.default_cache_dir(),
                                             build_extension.pinned_versions())
    build_extension.check_zip(linux_zip, "linux-x64", wheels)  # the real one passes
    scipy = next(f"wheels/{w.path.name}" for w in wheels if w.project == "scipy")
    broken = tmp_path / "no_scipy.zip"
    _rewrite_zip(linux_zip, broken, drop=(scipy,))
    with pytest.raises(build_extension.BuildError, match=r"linux-x64\): missing wheel wheels/scipy-1\.15\.3"):
        build_extension.check_zip(broken, "linux-x64", wheels)
    stray = tmp_path / "stray.zip"
    _rewrite_zip(linux_zip, stray, add=("tests/test_x.py",))
    with pytest.raises(build_extension.BuildError, match=r"not part of the extension: \['tests'\]"):
        build_extension.check_zip(stray, "linux-x64", wheels)


def _repo_index(name):
    repos = bpy.context.preferences.extensions.repos
    return next(i for i, r in enumerate(repos) if r.module == name)


@pytest.mark.slow
def test_install_enable_run_disable_uninstall(linux_zip, clean_scene, tmp_path):
    user_ext = Path(bpy.utils.user_resource("EXTENSIONS"))
    site = Path(bpy.utils.user_resource("EXTENSIONS", path=".local/lib/python3.11/site-packages"))
    assert "sportreg" not in bpy.context.preferences.addons and MODULE not in bpy.context.preferences.addons
    installed = False
    try:
        assert bpy.ops.extensions.package_install_files(filepath=str(linux_zip), repo="user_default",
                                                        enable_on_install=True) == {"FINISHED"}
        installed = True
        assert MODULE in bpy.context.preferences.addons
        module = sys.modules[MODULE]
        assert Path(module.__file__).resolve().is_relative_to((user_ext / "user_default" / "sportreg").resolve())
        assert sys.modules[f"{MODULE}.core.refinement.registration"].__name__.startswith(MODULE)
        # The pipeline's body: the MPFB2 asset inside the installed extension (no ../shared at run time).
        body_asset = importlib.import_module(f"{MODULE}.core.body.asset")
        asset = body_asset.default_body_asset_path()
        assert asset.is_file() and asset.resolve().is_relative_to((user_ext / "user_default" / "sportreg").resolve())
        sample_skeleton = importlib.import_module(f"{MODULE}.core.synthetic.sample_motion").cmu_like_skeleton()
        assert body_asset.make_body(sample_skeleton, "mpfb2_solver").name == "mpfb2_solver"
        # The wheels, extracted by Blender and on sys.path.
        assert (site / "scipy-1.15.3.dist-info").is_dir() and (site / "opencv_python_headless-4.11.0.86.dist-info").is_dir()
        assert str(site) in sys.path
        # The installed add-on's operator on the sample scene.
        assert bpy.types.SPORTREG_OT_import_reference.__module__.startswith(MODULE)
        clean_scene.sportreg.reference_path = str(SAMPLE)
        assert bpy.ops.sportreg.import_reference() == {"FINISHED"}
        assert clean_scene.sportreg.reference_armature is not None
        assert clean_scene.sportreg.reference_summary.startswith("120 frames, 31 joints, 30 fps")
        # A background run (stage 1) from the installed add-on: the child runs the zip's own job runner.
        runner = sys.modules[f"{MODULE}.sportreg_addon.background_job"]
        assert runner.PACKAGE_ROOT.resolve() == (user_ext / "user_default" / "sportreg").resolve()
        clean_scene.sportreg.output_dir = str(tmp_path / "run")
        assert bpy.ops.sportreg.run_reference() == {"FINISHED"}
        assert (tmp_path / "run" / "reference.npz").is_file()
        assert f"--package {MODULE} --root {runner.PACKAGE_ROOT}" in " ".join(
            runner.BackgroundJob(json.loads((tmp_path / "run" / "job.json").read_text()), MODULE).command())
        # scipy and OpenCV from the extracted wheels alone (numpy from this interpreter, as Blender's own).
        code = ("import sys; site = sys.argv[1]; sys.path.insert(0, site); import numpy, scipy, cv2; "
                "from scipy.spatial.transform import Rotation; "
                "assert scipy.__file__.startswith(site) and cv2.__file__.startswith(site), (scipy.__file__, cv2.__file__); "
                "m = numpy.zeros((9, 9), numpy.uint8); m[4, 4] = 1; "
                "d = cv2.distanceTransform(1 - m, cv2.DIST_L2, 5); "
                "print(scipy.__version__, cv2.__version__, round(float(d[0, 0]), 2), "
                "round(float(Rotation.from_rotvec([0, 0, 1.0]).magnitude()), 3))")
        out = subprocess.run([sys.executable, "-c", code, str(site)], capture_output=True, text=True, timeout=120,
                             cwd=tmp_path)
        assert out.returncode == 0, out.stderr
        version_scipy, version_cv2, corner_px, angle_rad = out.stdout.split()
        assert (version_scipy, version_cv2) == ("1.15.3", "4.11.0")
        assert float(corner_px) == pytest.approx(5.6, abs=0.1)  # ~4 sqrt(2) by the 5x5 mask's metric
        assert float(angle_rad) == 1.0
        # Disable: the add-on's classes and scene properties are gone.
        bpy.ops.preferences.addon_disable(module=MODULE)
        assert MODULE not in bpy.context.preferences.addons
        assert not hasattr(bpy.types.Scene, "sportreg")
        with pytest.raises(AttributeError):
            bpy.ops.sportreg.import_reference()
    finally:
        if installed:
            bpy.ops.extensions.package_uninstall(repo_index=_repo_index("user_default"), pkg_id="sportreg")
    assert not (user_ext / "user_default" / "sportreg").exists()
    assert MODULE not in bpy.context.preferences.addons


def test_build_script_refuses_an_unknown_platform(tmp_path):
    out = subprocess.run([sys.executable, str(REPO / "scripts" / "build_extension.py"), "--platforms", "linux-arm64",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "linux-arm64" in out.stderr
    assert not list(tmp_path.iterdir())

