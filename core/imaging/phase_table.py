"""The phase table a coach reads: rows bones, columns phases, each cell the bone's error there (degrees), coloured
green -> red as ``plots.error_bgr``; a cell inside its noise band is grey (the method cannot tell it from noise),
an empty one (no value) dark. Images are (row, col) BGR uint8, drawn with OpenCV.
"""

import cv2
import numpy as np

from ..errors import ParameterError
from .plots import FONT, NOISE_BGR, error_bgr

CELL_W, CELL_H, LABEL_W, HEADER_H, MIN_W = 104, 20, 130, 52, 600


def phase_table(row_names, column_names, values_deg, within_noise=None, column_notes=None, title="",
                max_error_deg=30.0):
    """``values_deg`` (rows, columns); ``within_noise`` the same shape, bool; ``column_notes``: a second header
    line per column (e.g. the video frame)."""
    v = np.asarray(values_deg, dtype=float)
    if v.shape != (len(row_names), len(column_names)):
        raise ParameterError(f"`values_deg` must have shape ({len(row_names)}, {len(column_names)}), got {v.shape}.")
    muted = np.zeros(v.shape, bool) if within_noise is None else np.asarray(within_noise, bool)
    if muted.shape != v.shape:
        raise ParameterError(f"`within_noise` must have the shape of `values_deg` {v.shape}, got {muted.shape}.")
    w = max(LABEL_W + CELL_W * max(len(column_names), 1) + 10, MIN_W)  # the title and the key fit
    h = HEADER_H + CELL_H * len(row_names) + 30
    img = np.full((h, w, 3), 255, np.uint8)
    cv2.putText(img, title, (8, 16), FONT, 0.45, (30, 30, 30), 1, cv2.LINE_AA)
    colors = error_bgr(v, max_error_deg)
    for c, name in enumerate(column_names):
        x = LABEL_W + CELL_W * c
        cv2.putText(img, str(name)[:14], (x + 4, 34), FONT, 0.42, (30, 30, 30), 1, cv2.LINE_AA)
        if column_notes is not None:
            cv2.putText(img, str(column_notes[c])[:16], (x + 4, 48), FONT, 0.36, (90, 90, 90), 1, cv2.LINE_AA)
    for r, name in enumerate(row_names):
        y = HEADER_H + CELL_H * r
        cv2.putText(img, str(name)[:18], (6, y + 14), FONT, 0.4, (30, 30, 30), 1, cv2.LINE_AA)
        for c in range(len(column_names)):
            x = LABEL_W + CELL_W * c
            value = v[r, c]
            fill = (70, 70, 70) if not np.isfinite(value) else NOISE_BGR if muted[r, c] else colors[r, c]
            cv2.rectangle(img, (x + 1, y + 1), (x + CELL_W - 1, y + CELL_H - 1), tuple(int(k) for k in fill), -1)
            if np.isfinite(value):
                cv2.putText(img, f"{value:.1f}", (x + 34, y + 14), FONT, 0.4, (20, 20, 20), 1, cv2.LINE_AA)
    cv2.putText(img, f"degrees; green 0 -> red >= {max_error_deg:g}; grey: inside the noise band", (8, h - 10),
                FONT, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
    return img
