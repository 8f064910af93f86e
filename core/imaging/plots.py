"""Figures a user looks at, drawn with OpenCV (no plotting stack): the posture-error curve over the video
(the paper's Fig. 4) and, for chosen frames, the recovered posture on the video with the reference and the
performer side by side from the front and from the side (Fig. 5).

Images are (row, col) BGR uint8; projected points are (col, row) pixels (see ``camera``).
"""

import cv2
import numpy as np

from ..errors import ParameterError
from ..body.posture_error import heading_yaw_rad

FONT = cv2.FONT_HERSHEY_SIMPLEX
REFERENCE_BGR = (230, 230, 230)
SERIES_BGR = ((0, 165, 255), (255, 200, 0), (200, 90, 255), (90, 220, 90))
NOISE_BGR = (205, 205, 205)  # a value inside its noise band: the method cannot tell it from noise


def error_bgr(error_deg, max_error_deg=30.0):
    """Green (0) -> yellow -> red (>= ``max_error_deg``); grey for NaN (unscored)."""
    e = np.asarray(error_deg, dtype=float)
    u = np.clip(np.nan_to_num(e, nan=0.0) / max_error_deg, 0.0, 1.0)
    g = np.where(u < 0.5, 220, 220 * (1 - u) * 2)
    r = np.where(u < 0.5, 440 * u, 230)
    out = np.stack([np.full_like(u, 40), g, r], axis=-1).astype(np.uint8)
    out[~np.isfinite(e)] = (150, 150, 150)
    return out


def draw_bones(image_bgr, joint_colrow_px, parent_indices, colors_bgr, thickness=2):
    """Bones (parent -> child) each in its own colour (``colors_bgr`` (J, 3), the child's)."""
    img = np.array(image_bgr, dtype=np.uint8, copy=True)
    uv = np.asarray(joint_colrow_px, dtype=float)
    if uv.shape != (len(parent_indices), 2):
        raise ParameterError(f"`joint_colrow_px` must have shape ({len(parent_indices)}, 2), got {uv.shape}.")
    shift = 4
    pts = np.round((uv - 0.5) * (1 << shift))
    for j, p in enumerate(parent_indices):
        if p < 0 or not (np.isfinite(pts[j]).all() and np.isfinite(pts[p]).all()):
            continue
        cv2.line(img, tuple(int(v) for v in pts[p]), tuple(int(v) for v in pts[j]),
                 tuple(int(c) for c in colors_bgr[j]), thickness, cv2.LINE_AA, shift)
    return img


def _nice_step(span, n=5):
    raw = span / n
    mag = 10 ** np.floor(np.log10(raw))
    return float(next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw))


def error_curve(frame_error_deg, series=(), skipped=(), fps=None, size_px=(900, 420), title="posture error"):
    """Line plot of d_B over video frames; ``series``: (label, values) or (label, values, within_noise) drawn
    thinner (e.g. the worst bones), light grey on the frames where ``within_noise`` (bool) says the value is
    inside its noise band; ``skipped``: frames without a result, shaded."""
    w, h = size_px
    left, right, top, bottom = 60, 20, 34, 46
    img = np.full((h, w, 3), 255, np.uint8)
    y = np.asarray(frame_error_deg, dtype=float)
    n = len(y)
    if n == 0:
        raise ParameterError("`frame_error_deg` is empty.")
    finite = np.concatenate([y[np.isfinite(y)]] + [np.asarray(s[1], float)[np.isfinite(s[1])] for s in series])
    y_max = max(float(finite.max()) if finite.size else 1.0, 1.0) * 1.1
    step = _nice_step(y_max)
    y_max = step * np.ceil(y_max / step)
    x_span = max(n - 1, 1)

    def px(i, v):
        return (int(round(left + (w - left - right) * i / x_span)),
                int(round(h - bottom - (h - top - bottom) * v / y_max)))
    for i in skipped:
        x0, _ = px(max(i - 0.5, 0), 0)
        x1, _ = px(min(i + 0.5, x_span), 0)
        cv2.rectangle(img, (x0, top), (x1, h - bottom), (225, 225, 225), -1)
    for k in range(int(round(y_max / step)) + 1):
        v = k * step
        _, yy = px(0, v)
        cv2.line(img, (left, yy), (w - right, yy), (230, 230, 230), 1)
        cv2.putText(img, f"{v:g}", (6, yy + 4), FONT, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
    xstep = max(1, int(_nice_step(x_span, 8)))
    for i in range(0, n, xstep):
        xx, _ = px(i, 0)
        cv2.line(img, (xx, h - bottom), (xx, h - bottom + 4), (60, 60, 60), 1)
        cv2.putText(img, str(i), (xx - 6, h - bottom + 16), FONT, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (w - right, h - bottom), (60, 60, 60), 1)
    xlabel = "video frame" + (f"  ({fps:.3g} fps, {n / fps:.2f} s)" if fps else "")
    cv2.putText(img, xlabel, (left, h - 10), FONT, 0.45, (30, 30, 30), 1, cv2.LINE_AA)
    cv2.putText(img, f"{title} (deg)", (left, 22), FONT, 0.5, (30, 30, 30), 1, cv2.LINE_AA)

    def polyline(values, color, thickness):
        v = np.asarray(values, dtype=float)
        run = []
        for i in range(n + 1):
            if i < n and np.isfinite(v[i]):
                run.append(px(i, v[i]))
                continue
            if len(run) > 1:
                cv2.polylines(img, [np.array(run, np.int32)], False, color, thickness, cv2.LINE_AA)
            elif len(run) == 1:
                cv2.circle(img, run[0], thickness + 1, color, -1, cv2.LINE_AA)
            run = []
    legend = [("d_B (mean over bones)", (40, 40, 40), 2)]
    muted_any = False
    for k, (label, values, *muted) in enumerate(series):
        color = SERIES_BGR[k % len(SERIES_BGR)]
        polyline(values, color, 1)
        if muted:
            within = np.asarray(muted[0], bool)
            polyline(np.where(within, values, np.nan), NOISE_BGR, 2)
            muted_any = muted_any or bool(within.any())
        legend.append((label, color, 1))
    if muted_any:
        legend.append(("within the noise band", NOISE_BGR, 2))
    polyline(y, (40, 40, 40), 2)
    for k, (label, color, t) in enumerate(legend):
        yy = top + 16 + 16 * k
        cv2.line(img, (w - right - 200, yy - 4), (w - right - 180, yy - 4), color, t + 1, cv2.LINE_AA)
        cv2.putText(img, label, (w - right - 174, yy), FONT, 0.4, (30, 30, 30), 1, cv2.LINE_AA)
    return img


def heading_views(world_pose, frame, left_index, right_index):
    """(J, 2) front and side view coordinates (horizontal, up; metres, root at 0) of one posture, in its
    heading frame (facing and placement removed, as d_B does)."""
    xyz = world_pose.joint_xyz_m[frame] - world_pose.joint_xyz_m[frame, 0]
    yaw = heading_yaw_rad(world_pose, left_index, right_index)[frame]
    c, s = np.cos(-yaw), np.sin(-yaw)
    x = c * xyz[:, 0] - s * xyz[:, 1]  # forward
    y = s * xyz[:, 0] + c * xyz[:, 1]  # the body's left
    # Front: seen from ahead, the body's left on the image right; side: seen from the body's left.
    return np.stack([y, xyz[:, 2]], -1), np.stack([-x, xyz[:, 2]], -1)


def skeleton_tile(ref_2d, perf_2d, parent_indices, bone_colors_bgr, size_px, label, metres_span=2.4):
    """Reference (light grey, thick) and performer (coloured by error) in one orthographic panel."""
    w, h = size_px
    img = np.full((h, w, 3), 45, np.uint8)
    scale = (h - 20) / metres_span
    both = np.concatenate([ref_2d, perf_2d])
    mid_z = 0.5 * (both[:, 1].min() + both[:, 1].max())

    def to_px(p):
        return np.stack([w / 2 + p[:, 0] * scale, h / 2 - (p[:, 1] - mid_z) * scale], -1) + 0.5
    ref_colors = np.tile(np.array(REFERENCE_BGR, np.uint8), (len(parent_indices), 1))
    img = draw_bones(img, to_px(ref_2d), parent_indices, ref_colors, thickness=4)
    img = draw_bones(img, to_px(perf_2d), parent_indices, bone_colors_bgr, thickness=2)
    cv2.putText(img, label, (4, 14), FONT, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return img
