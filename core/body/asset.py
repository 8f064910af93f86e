"""The body the product ships: the MPFB2 mesh as a compact derived asset, and the solver body made from it.

The MPFB2 data (``base.obj``, its vertex groups, the CMU rig and its skin weights: 4.9 MB of OBJ and JSON)
are read once by ``scripts/make_body_asset.py`` into ``core/assets/mpfb2_body.npz``, the arrays of
:class:`~.mpfb2_body.Mpfb2Mesh` (helper geometry already dropped, rig joints already located):

=================== ======== ====================================================================
array               dtype    meaning
=================== ======== ====================================================================
format_version      int32 () :data:`FORMAT_VERSION`
vertices_m          float64  (V, 3) world metres at MPFB's rest (Z up, facing -Y, left at +X)
triangles           int32    (T, 3) outward, counter-clockwise
source_vertex_index int32    (V,) vertex index in ``base.obj``
bone_names          str      (B,) the rig's spelling
heads_m, tails_m    float64  (B, 3) rig joints, world metres
weight_indptr       int32    (V + 1,) skin weights, CSR rows: vertex v's entries are
weight_bone         uint8    [indptr[v], indptr[v + 1]), bone index and weight (rows sum to 1);
weight_value        float64  only the nonzero weights are stored
triangle_bone       int16    (T,) bone with the largest weight sum over the triangle's vertices
source_files        str      the MPFB2 files read, and
source_sha256       str      their SHA-256 (provenance)
=================== ======== ====================================================================

Floats are stored as float64 (439 kB in all): the asset then gives the very mesh the data directory gives, bit
for bit, so the solver body (whose decimation snaps vertices to a grid) is exactly the one the benchmarks
measured. float32 vertices would save 30 kB and move the golf solver body by up to 1e-6 m (same triangles there,
but a vertex on a grid-cell boundary could change the decimation for another skeleton).
The zip is written with fixed timestamps: the same data make the same file. The mesh is CC0 1.0
(``core/assets/MPFB2_LICENSE.md``).
"""

import hashlib
import io
import logging
import zipfile
from pathlib import Path

import numpy as np

from .model import mannequin
from ..errors import InputFileError, ParameterError
from .mpfb2 import (GROUPS_FILE, MESH_FILE, RIG_FILE, WEIGHTS_FILE, Mpfb2Mesh, check_rig_bones,
                         load_mpfb2_mesh, mpfb2_body)

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1
ASSET_DIR = Path(__file__).resolve().parents[1] / "assets"
ASSET_FILE = "mpfb2_body.npz"
LICENSE_FILE = "MPFB2_LICENSE.md"
SOURCE_FILES = (MESH_FILE, GROUPS_FILE, RIG_FILE, WEIGHTS_FILE)
BODY_KINDS = ("mpfb2_solver", "mannequin")
SOLVER_TRIANGLES = 3500  # the solver body the benchmarks measure (bench_registration, bench_candidates)
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # the earliest a zip can hold: no build time in the file
_KEYS = ("format_version", "vertices_m", "triangles", "source_vertex_index", "bone_names", "heads_m", "tails_m",
         "weight_indptr", "weight_bone", "weight_value", "triangle_bone", "source_files", "source_sha256")


def default_body_asset_path():
    """The body asset inside the package (``core/assets/mpfb2_body.npz``, also in the installed add-on)."""
    return ASSET_DIR / ASSET_FILE


def mesh_arrays(mesh, source_sha256=None):
    """The asset's arrays for an :class:`Mpfb2Mesh`; ``source_sha256``: {file name: digest} (provenance)."""
    w = mesh.weights
    if w.shape[1] > 255:
        raise ParameterError(f"the rig has {w.shape[1]} bones; the asset stores bone indices as uint8 (<= 255).")
    rows, cols = np.nonzero(w)  # row-major: CSR order
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=len(w)))])
    digests = dict(sorted((source_sha256 or {}).items()))
    return {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int32),
        "vertices_m": np.asarray(mesh.vertices_m, dtype=np.float64),
        "triangles": np.asarray(mesh.triangles, dtype=np.int32),
        "source_vertex_index": np.asarray(mesh.source_vertex_index, dtype=np.int32),
        "bone_names": np.array(mesh.bone_names, dtype=str),
        "heads_m": np.asarray(mesh.heads_m, dtype=np.float64),
        "tails_m": np.asarray(mesh.tails_m, dtype=np.float64),
        "weight_indptr": indptr.astype(np.int32),
        "weight_bone": cols.astype(np.uint8),
        "weight_value": w[rows, cols].astype(np.float64),
        "triangle_bone": np.asarray(mesh.triangle_bone, dtype=np.int16),
        "source_files": np.array(list(digests), dtype=str),
        "source_sha256": np.array(list(digests.values()), dtype=str),
    }


def source_digests(data_dir):
    """{file name: SHA-256} of the MPFB2 files the asset is made from."""
    data_dir = Path(data_dir)
    out = {}
    for name in SOURCE_FILES:
        try:
            out[name] = hashlib.sha256((data_dir / name).read_bytes()).hexdigest()
        except OSError as exc:
            raise InputFileError(data_dir / name, f"cannot be read ({exc.strerror or exc}).") from None
    return out


def build_asset_arrays(data_dir):
    """The asset's arrays from the MPFB2 data directory (what ``scripts/make_body_asset.py`` writes)."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise InputFileError(data_dir, "is not a directory (the MPFB2 data directory).")
    return mesh_arrays(load_mpfb2_mesh(data_dir), source_digests(data_dir))


def asset_bytes(arrays):
    """An ``.npz`` (deflated, as ``np.savez_compressed``) of ``arrays`` in the order of :data:`_KEYS`, with fixed
    timestamps, so that the same arrays give the same bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key in _KEYS:
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asanyarray(arrays[key]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def read_asset_arrays(path):
    """The asset's arrays, checked for completeness and version; InputFileError naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "body asset not found (make it with scripts/make_body_asset.py).")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputFileError(path, f"cannot be read as a body asset (.npz): {exc}") from None
    missing = [k for k in _KEYS if k not in arrays]
    if missing:
        raise InputFileError(path, f"is not a body asset: it lacks {', '.join(missing)}.")
    version = int(arrays["format_version"])
    if version != FORMAT_VERSION:
        raise InputFileError(path, f"body asset format {version}, this version of sportreg reads format "
                                   f"{FORMAT_VERSION}: regenerate it with scripts/make_body_asset.py.")
    return arrays


def load_body_asset(path):
    """The :class:`Mpfb2Mesh` stored in a body asset (the same arrays as ``load_mpfb2_mesh`` of the data)."""
    path = Path(path)
    a = read_asset_arrays(path)
    verts, tris = a["vertices_m"].astype(np.float64), a["triangles"].astype(np.int64)
    names = tuple(str(n) for n in a["bone_names"])
    indptr, bone, value = a["weight_indptr"].astype(np.int64), a["weight_bone"].astype(np.int64), a["weight_value"]
    n_v, n_b = len(verts), len(names)
    problems = []
    if verts.ndim != 2 or verts.shape[1:] != (3,):
        problems.append(f"vertices_m has shape {verts.shape}, not (V, 3)")
    if tris.ndim != 2 or tris.shape[1:] != (3,) or len(tris) == 0 or tris.min() < 0 or tris.max() >= n_v:
        problems.append("triangles are not (T, 3) indices of existing vertices")
    if a["source_vertex_index"].shape != (n_v,) or a["triangle_bone"].shape != (len(tris),):
        problems.append("source_vertex_index / triangle_bone do not have one entry per vertex / triangle")
    if a["heads_m"].shape != (n_b, 3) or a["tails_m"].shape != (n_b, 3):
        problems.append("heads_m / tails_m do not have one row per bone")
    if (indptr.shape != (n_v + 1,) or indptr[0] != 0 or np.any(np.diff(indptr) < 0) or indptr[-1] != len(bone)
            or value.shape != bone.shape or (len(bone) and bone.max() >= n_b)):
        problems.append("the skin weights (weight_indptr, weight_bone, weight_value) are not a CSR table of "
                        "(vertex, bone) entries")
    if problems:
        raise InputFileError(path, "inconsistent body asset: " + "; ".join(problems) + ".")
    weights = np.zeros((n_v, n_b))
    weights[np.repeat(np.arange(n_v), np.diff(indptr)), bone] = value
    if not np.allclose(weights.sum(axis=1), 1.0, atol=1e-9):
        raise InputFileError(path, "inconsistent body asset: skin weight rows do not sum to 1.")
    check_rig_bones(names, path)
    logger.info("MPFB2 mesh from %s: %d vertices, %d triangles", path, n_v, len(tris))
    return Mpfb2Mesh(verts, tris, a["source_vertex_index"].astype(np.int64), names,
                     a["heads_m"].astype(np.float64), a["tails_m"].astype(np.float64), weights,
                     a["triangle_bone"].astype(np.int64))


def make_body(skeleton, kind="mpfb2_solver", source=None):
    """The solver's body model H for ``skeleton``.

    ``kind``: "mpfb2_solver", the MPFB2 body fitted to the skeleton and decimated to
    :data:`SOLVER_TRIANGLES` triangles (the body the benchmarks measure), or "mannequin" (capsules,
    ``body_model.mannequin``). ``source``: the MPFB2 data directory or a body asset (.npz); default
    :func:`default_body_asset_path`. The MPFB2 body needs a CMU-named skeleton: SkeletonMismatchError
    names every joint it lacks. Building the solver body from the asset takes 0.3-0.5 s (reading 0.01 s, fit
    0.05 s, the rest decimation) when the decimation's bisection hits the triangle count, up to 1.6 s when it
    runs all its steps (the procedural skeleton, on a busy machine); once per run, so it is not cached.
    """
    if kind not in BODY_KINDS:
        raise ParameterError(f"`kind` must be one of {', '.join(BODY_KINDS)}, got {kind!r}.")
    if kind == "mannequin":
        return mannequin(skeleton)
    source = default_body_asset_path() if source is None else source
    return mpfb2_body(skeleton, source, decimate_to_triangles=SOLVER_TRIANGLES)
