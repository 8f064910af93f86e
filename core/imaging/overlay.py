"""Drawings a user looks at: projected skeletons on images, contact sheets.

Pixel coordinates are (col, row) with pixel centres at i + 0.5 (see ``camera``).
"""

import cv2
import numpy as np

from ..errors import ParameterError


def draw_skeleton(image_bgr, joint_colrow_px, parent_indices, color=(0, 200, 255), thickness=1):
    """Draw bones (parent -> child segments) and joints on a copy of ``image_bgr``."""
    img = np.array(image_bgr, dtype=np.uint8, copy=True)
    uv = np.asarray(joint_colrow_px, dtype=float)
    if uv.shape != (len(parent_indices), 2):
        raise ParameterError(f"`joint_colrow_px` must have shape ({len(parent_indices)}, 2), got {uv.shape}.")
    shift = 4  # sub-pixel drawing: cv2 takes fixed-point coordinates
    pts = np.round((uv - 0.5) * (1 << shift))
    for j, p in enumerate(parent_indices):
        if p < 0 or not (np.isfinite(pts[j]).all() and np.isfinite(pts[p]).all()):
            continue
        cv2.line(img, tuple(int(v) for v in pts[p]), tuple(int(v) for v in pts[j]), color, thickness,
                 cv2.LINE_AA, shift)
    for j in range(len(uv)):
        if np.isfinite(pts[j]).all():
            cv2.circle(img, tuple(int(v) for v in pts[j]), 2 << shift, color, -1, cv2.LINE_AA, shift)
    return img


def contact_sheet(images, columns, labels=None):
    """Tile equally sized images into one, row by row, with optional text labels."""
    if not images:
        raise ParameterError("`images` is empty.")
    h, w = images[0].shape[:2]
    rows = (len(images) + columns - 1) // columns
    sheet = np.zeros((rows * h, columns * w, 3), dtype=np.uint8)
    for k, im in enumerate(images):
        r, c = divmod(k, columns)
        tile = np.array(im, dtype=np.uint8, copy=True)
        if labels is not None:
            cv2.putText(tile, str(labels[k]), (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1,
                        cv2.LINE_AA)
        sheet[r * h:(r + 1) * h, c * w:(c + 1) * w] = tile
    return sheet
