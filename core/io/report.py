"""The user's tables: per-frame and per-bone CSV text, and the software versions for ``report.json``.

Frames are video frames t' (0-based); C(t') is a reference frame index (0-based, as in the arrays);
errors are degrees (d_B, ``posture_error``); empty cells where a frame or bone has no result.
"""

import platform
import sys
import tomllib
from pathlib import Path

import cv2
import numpy as np
import scipy

MANIFEST = Path(__file__).resolve().parents[2] / "blender_manifest.toml"


def versions(extra=None):
    """Versions of sportreg (from the extension manifest) and of the libraries the results depend on."""
    try:
        sportreg = tomllib.loads(MANIFEST.read_text()).get("version")
    except (OSError, tomllib.TOMLDecodeError):
        sportreg = None
    out = {"sportreg": sportreg, "python": sys.version.split()[0], "platform": platform.platform(),
           "numpy": np.__version__, "scipy": scipy.__version__, "opencv": cv2.__version__}
    out.update(extra or {})
    return out


def _cell(v, fmt="{:.3f}"):
    if v is None:
        return ""
    if isinstance(v, (float, np.floating)):
        return fmt.format(v) if np.isfinite(v) else ""
    return str(v)


def _table(header, rows):
    return "\n".join([",".join(header)] + [",".join(_cell(v) for v in row) for row in rows]) + "\n"


def table_csv(header, rows):
    """A CSV table of ``rows`` (sequences of cells) under ``header``; empty cells for None and NaN."""
    return _table(list(header), rows)


def per_frame_csv(columns):
    """``columns``: ordered {name: sequence of length n_video}; one row per video frame."""
    names = list(columns)
    n = len(next(iter(columns.values())))
    return _table(["video_frame"] + names, [[i] + [columns[c][i] for c in names] for i in range(n)])


def per_frame_per_bone_csv(correspondence, frame_error_deg, per_bone_error_deg, bone_names, scored, band_deg=None):
    """Per video frame: the matched reference frame, d_B, and every scored bone's error; with ``band_deg``
    (n_frames, J) then every scored bone's noise band ``<bone>_band_deg`` and ``<bone>_within_noise`` (1: the
    error is below its band, 0: above it, empty: no error)."""
    cols = [j for j in range(len(bone_names)) if scored[j]]
    header = ["video_frame", "reference_frame", "mean_deg"] + [bone_names[j] + "_deg" for j in cols]
    if band_deg is not None:
        header += [bone_names[j] + "_band_deg" for j in cols] + [bone_names[j] + "_within_noise" for j in cols]
    rows = []
    for i in range(len(frame_error_deg)):
        row = [i, int(correspondence[i]), frame_error_deg[i]] + [per_bone_error_deg[i, j] for j in cols]
        if band_deg is not None:
            flags = [int(per_bone_error_deg[i, j] < band_deg[i, j]) if np.isfinite(per_bone_error_deg[i, j])
                     and np.isfinite(band_deg[i, j]) else None for j in cols]
            row += [band_deg[i, j] for j in cols] + flags
        rows.append(row)
    return _table(header, rows)


def per_bone_summary(per_bone_error_deg, bone_names):
    """{bone: {mean_deg, median_deg, max_deg, worst_video_frame}} for bones with a result, worst first."""
    out = {}
    for j, name in enumerate(bone_names):
        col = per_bone_error_deg[:, j]
        ok = np.isfinite(col)
        if not ok.any():
            continue
        worst = int(np.nanargmax(np.where(ok, col, -np.inf)))
        out[name] = {"mean_deg": float(col[ok].mean()), "median_deg": float(np.median(col[ok])),
                     "max_deg": float(col[ok].max()), "worst_video_frame": worst}
    return dict(sorted(out.items(), key=lambda kv: -kv[1]["mean_deg"]))


def per_bone_csv(summary):
    return _table(["bone", "mean_deg", "median_deg", "max_deg", "worst_video_frame"],
                  [[name, s["mean_deg"], s["median_deg"], s["max_deg"], s["worst_video_frame"]]
                   for name, s in summary.items()])
