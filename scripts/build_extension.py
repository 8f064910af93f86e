"""Build the Blender extension zips, one per platform, with unmodified scipy and OpenCV wheels.

``python scripts/build_extension.py [--platforms linux-x64 ...] [--out dist] [--wheel-cache DIR]``

Blender (4.2-5.0: Python 3.11) ships numpy, so only scipy (cp311) and opencv-python-headless
(abi3) are bundled, at the versions of requirements.txt. The wheels are fetched once with
``pip download --only-binary=:all: --platform ... --python-version 3.11 --no-deps`` into a
cache outside the repository, the extension files are copied into a staging folder whose
manifest lists the wheels and platforms, and Blender's own extension CLI builds the zips
(``build --split-platforms``). Each zip is then checked: it must hold exactly its platform's
wheels, byte-identical to the downloaded ones, a manifest naming them, nothing but the extension's
own files (among them the body asset ``core/assets/mpfb2_body.npz`` and its licence, as in the
repository), and pass Blender's ``validate``. Any failure exits with status 1 and says which zip and
what is wrong.
"""

import argparse
import hashlib
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
log = logging.getLogger("build_extension")

# Blender platform -> pip platform tags. pip expands a macOS tag to the older releases
# (13.0 is what opencv-python-headless 4.11 needs) but not a manylinux one, so glibc 2.17
# (manylinux2014, the tag of both wheels) is listed besides Blender's own glibc 2.28.
PIP_PLATFORMS = {
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"),
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_13_0_arm64",),
    "macos-x64": ("macosx_13_0_x86_64",),
}
BUNDLED = ("scipy", "opencv-python-headless")  # numpy comes with Blender
EXTENSION_ENTRIES = ("blender_manifest.toml", "__init__.py", "sportreg_addon", "core")
# Data files the add-on needs at run time (the MPFB2 body asset, core.body.asset, and its CC0 licence).
REQUIRED_FILES = ("core/assets/mpfb2_body.npz", "core/assets/MPFB2_LICENSE.md")
PYTHON_VERSION = "3.11"


class BuildError(Exception):
    """The build cannot produce a complete, clean zip; the message says which and why."""


@dataclass(frozen=True)
class Wheel:
    platform: str
    project: str
    path: Path


def pinned_versions(requirements=REPO / "requirements.txt"):
    """{project: version} for the bundled projects, from requirements.txt's ``==`` pins."""
    pins = {}
    for line in requirements.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if "==" in line:
            name, version = (s.strip() for s in line.split("==", 1))
            pins[name.lower()] = version
    missing = [p for p in BUNDLED if p not in pins]
    if missing:
        raise BuildError(f"{requirements}: no '==' pin for {', '.join(missing)}.")
    return {p: pins[p] for p in BUNDLED}


def _wheel_project(filename):
    return filename.split("-", 1)[0].lower().replace("_", "-")


def download_wheels(platforms, cache_dir, versions):
    """The bundled wheels for each platform, downloaded into ``cache_dir/<platform>`` unless already there."""
    wheels = []
    for platform in platforms:
        folder = cache_dir / platform
        folder.mkdir(parents=True, exist_ok=True)
        for project, version in versions.items():
            stem = project.replace("-", "_")
            have = sorted(folder.glob(f"{stem}-{version}-*.whl"))
            if not have:
                cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "--quiet",
                       "--only-binary=:all:", "--no-deps", "--python-version", PYTHON_VERSION,
                       *(a for tag in PIP_PLATFORMS[platform] for a in ("--platform", tag)),
                       "--dest", str(folder), f"{project}=={version}"]
                log.info("downloading %s %s for %s", project, version, platform)
                done = subprocess.run(cmd, capture_output=True, text=True)
                if done.returncode != 0:
                    raise BuildError(f"pip could not download {project}=={version} for {platform} "
                                     f"({', '.join(PIP_PLATFORMS[platform])}):\n{done.stderr.strip()}")
                have = sorted(folder.glob(f"{stem}-{version}-*.whl"))
            if len(have) != 1:
                raise BuildError(f"{folder}: expected one {project} {version} wheel, found "
                                 f"{[p.name for p in have] or 'none'}.")
            wheels.append(Wheel(platform, project, have[0]))
    return wheels


def _toml_list(items):
    return "[" + ", ".join(f'"{i}"' for i in items) + "]"


def stage_source(stage_dir, wheels, platforms):
    """Copy the extension's files into ``stage_dir``; its manifest lists the wheels and ``platforms``."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".*")
    for entry in EXTENSION_ENTRIES:
        src = REPO / entry
        if src.is_dir():
            shutil.copytree(src, stage_dir / entry, ignore=ignore)
        else:
            shutil.copy2(src, stage_dir / entry)
    (stage_dir / "wheels").mkdir()
    for w in wheels:
        shutil.copy2(w.path, stage_dir / "wheels" / w.path.name)
    manifest = (stage_dir / "blender_manifest.toml").read_text()
    lines = [ln for ln in manifest.splitlines() if not ln.startswith(("platforms", "wheels"))]
    # Top-level keys must come before the first table ([permissions], [build]).
    first_table = next(i for i, ln in enumerate(lines) if ln.startswith("["))
    extra = [f"platforms = {_toml_list(platforms)}",
             f"wheels = {_toml_list('./wheels/' + w.path.name for w in wheels)}", ""]
    text = "\n".join(lines[:first_table] + extra + lines[first_table:]) + "\n"
    staged = tomllib.loads(text)
    if staged.get("platforms") != list(platforms) or len(staged.get("wheels", [])) != len(wheels):
        raise BuildError("blender_manifest.toml: could not write `platforms` and `wheels` into the staged copy "
                         "(keep each of them on one line in the source manifest).")
    (stage_dir / "blender_manifest.toml").write_text(text)


def blender_ext_cli():
    """Blender's extension command line tool, shipped inside the bpy module (or a Blender install)."""
    import importlib.util
    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        raise BuildError("the bpy module is not importable: run with the project's .venv/bin/python.")
    found = sorted(Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise BuildError(f"no bl_pkg/cli/blender_ext.py under {Path(spec.origin).parent}.")
    return found[-1]


def _sha256(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def check_zip(zip_path, platform, wheels):
    """Raise BuildError unless ``zip_path`` holds exactly ``platform``'s wheels (unmodified) and the extension."""
    need = {f"wheels/{w.path.name}": w for w in wheels if w.platform == platform}
    problems = []
    with zipfile.ZipFile(zip_path) as zf:
        names = zf.namelist()
        for name, w in need.items():
            if name not in names:
                problems.append(f"missing wheel {name}")
            elif hashlib.sha256(zf.read(name)).hexdigest() != _sha256(w.path):
                problems.append(f"{name} differs from the downloaded wheel")
        for name in REQUIRED_FILES:
            if name not in names:
                problems.append(f"missing {name}")
            elif zf.read(name) != (REPO / name).read_bytes():
                problems.append(f"{name} differs from the repository's")
        extra = [n for n in names if n.startswith("wheels/") and n not in need]
        if extra:
            problems.append(f"wheels of other platforms or projects: {extra}")
        if any(_wheel_project(Path(n).name) == "numpy" for n in names if n.endswith(".whl")):
            problems.append("a numpy wheel (Blender ships numpy)")
        strays = sorted({n.split("/", 1)[0] for n in names} - set(EXTENSION_ENTRIES) - {"wheels"})
        if strays:
            problems.append(f"files that are not part of the extension: {strays}")
        if any("__pycache__" in n or n.endswith(".pyc") for n in names):
            problems.append("Python caches")
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode()) if "blender_manifest.toml" in names else {}
    if not manifest:
        problems.append("no blender_manifest.toml")
    else:
        generated = manifest.get("build", {}).get("generated", {})
        if generated.get("platforms") != [platform]:
            problems.append(f"manifest platforms {generated.get('platforms')} instead of ['{platform}']")
        if sorted(generated.get("wheels", [])) != sorted("./" + n for n in need):
            problems.append(f"manifest wheels {generated.get('wheels')} instead of {sorted(need)}")
    projects = {w.project for w in need.values()}
    if projects != set(BUNDLED):
        problems.append(f"downloaded wheels cover {sorted(projects)}, not {list(BUNDLED)}")
    if problems:
        raise BuildError(f"{zip_path} ({platform}): " + "; ".join(problems) + ".")


def build(platforms, out_dir, cache_dir):
    """Build and check one zip per platform; returns {platform: zip path}."""
    unknown = [p for p in platforms if p not in PIP_PLATFORMS]
    if unknown:
        raise BuildError(f"`--platforms`: unknown {unknown}; choose from {list(PIP_PLATFORMS)}.")
    manifest = tomllib.loads((REPO / "blender_manifest.toml").read_text())
    wheels = download_wheels(platforms, cache_dir, pinned_versions())
    out_dir.mkdir(parents=True, exist_ok=True)
    cli = blender_ext_cli()
    with tempfile.TemporaryDirectory(prefix="sportreg-ext-stage-") as tmp:
        stage = Path(tmp) / manifest["id"]
        stage.mkdir()
        stage_source(stage, wheels, platforms)
        done = subprocess.run([sys.executable, str(cli), "build", "--source-dir", str(stage), "--output-dir",
                               str(out_dir), "--split-platforms"], capture_output=True, text=True)
        if done.returncode != 0:
            raise BuildError(f"Blender's extension build failed:\n{done.stdout}{done.stderr}")
    zips = {}
    for platform in platforms:
        zip_path = out_dir / f"{manifest['id']}-{manifest['version']}-{platform.replace('-', '_')}.zip"
        if not zip_path.is_file():
            raise BuildError(f"Blender's extension build made no {zip_path.name}:\n{done.stdout}")
        check_zip(zip_path, platform, wheels)
        valid = subprocess.run([sys.executable, str(cli), "validate", str(zip_path)], capture_output=True, text=True)
        if valid.returncode != 0:
            raise BuildError(f"{zip_path}: Blender's validation fails:\n{valid.stdout}{valid.stderr}")
        zips[platform] = zip_path
        log.info("%s: %.1f MB, checked", zip_path, zip_path.stat().st_size / 1e6)
    return zips


def default_cache_dir():
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(os.environ.get("SPORTREG_WHEEL_CACHE", Path(base) / "sportreg" / "wheels"))


def main(argv=None):
    p = argparse.ArgumentParser(description="Build the sportreg Blender extension, one zip per platform.")
    p.add_argument("--platforms", nargs="+", default=list(PIP_PLATFORMS), choices=list(PIP_PLATFORMS),
                   help="Blender platforms to build (default: all four)")
    p.add_argument("--out", type=Path, default=REPO / "dist", help="output folder for the zips (default: dist/)")
    p.add_argument("--wheel-cache", type=Path, default=None,
                   help="where downloaded wheels are kept (default: $SPORTREG_WHEEL_CACHE or ~/.cache/sportreg/wheels)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[build_extension] %(message)s")
    try:
        zips = build(args.platforms, args.out.resolve(), (args.wheel_cache or default_cache_dir()).resolve())
    except BuildError as exc:
        print(f"build_extension: error: {exc}", file=sys.stderr)
        return 1
    for platform, path in zips.items():
        print(f"{platform}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
