"""The frames of ``comparison.mp4``, composed with OpenCV: the performer's video frame with the recovered
skeleton coloured by per-bone error (left), the expert as rendered from the same camera (right), the current
phase and the three largest differences written on it, and a strip of the frame error curve with a cursor.

Images are (row, col) BGR uint8; projected points are (col, row) pixels (see ``camera``). Bone j is drawn
from its head to its tail, the direction ``core.body.posture_error`` scores for it.
"""

import re

import cv2
import numpy as np

from ..errors import ParameterError
from .plots import FONT, error_bgr

MAX_ERROR_DEG = 30.0  # the colour scale: green at 0, red at and above this
UNSCORED_BGR = (150, 150, 150)
TEXT_BGR = (255, 255, 255)
STRIP_BG_BGR = (32, 32, 32)
CURVE_BGR = (0, 200, 255)
CURSOR_BGR = (255, 255, 255)
PHASE_BGR = (255, 200, 0)

# CMU joint names -> what a coach says (bone j runs from joint j to its tail).
_CMU_WORDS = {"Arm": "upper arm", "ForeArm": "forearm", "UpLeg": "thigh", "Leg": "shin", "Foot": "foot",
              "ToeBase": "toes", "Shoulder": "shoulder", "Hand": "hand", "HandIndex1": "index finger",
              "FingerBase": "fingers", "Fingers": "fingers", "Thumb": "thumb", "Hips": "pelvis",
              "LowerBack": "lower back", "Spine": "spine", "Spine1": "upper spine", "Neck": "neck",
              "Neck1": "upper neck", "Head": "head"}


def bone_label(name):
    """'LeftForeArm' -> 'left forearm'; names outside the CMU set are split at capitals."""
    side, rest = "", name
    for s in ("Left", "Right"):
        if name.startswith(s):
            side, rest = s.lower() + " ", name[len(s):]
    if rest in _CMU_WORDS:
        return side + _CMU_WORDS[rest]
    return side + " ".join(w.lower() for w in re.findall(r"[A-Z]?[a-z0-9]+|[A-Z]+(?![a-z])", rest) or [rest])


def current_phase(events, frame):
    """Name of the last event whose ``video_frame`` is at or before ``frame`` (None before the first, or none)."""
    passed = [e for e in events or () if e.get("video_frame") is not None and int(e["video_frame"]) <= frame]
    return max(passed, key=lambda e: int(e["video_frame"]))["name"] if passed else None


def largest_differences(per_bone_deg, names, count=3):
    """[(bone label, error deg)] of the ``count`` largest finite per-bone errors of one frame, largest first."""
    e = np.asarray(per_bone_deg, dtype=float)
    order = [j for j in np.argsort(-np.nan_to_num(e, nan=-np.inf), kind="stable") if np.isfinite(e[j])]
    return [(bone_label(names[j]), float(e[j])) for j in order[:count]]


def draw_error_bones(image_bgr, head_colrow_px, tail_colrow_px, per_bone_deg, max_error_deg=MAX_ERROR_DEG,
                     thickness=2):
    """Each bone head -> tail on a copy of ``image_bgr``, coloured by its error (grey and thin: not scored)."""
    img = np.array(image_bgr, dtype=np.uint8, copy=True)
    heads, tails = np.asarray(head_colrow_px, float), np.asarray(tail_colrow_px, float)
    e = np.asarray(per_bone_deg, dtype=float)
    if heads.shape != tails.shape or heads.shape != (len(e), 2):
        raise ParameterError(f"`head_colrow_px` and `tail_colrow_px` must have shape ({len(e)}, 2), got "
                             f"{heads.shape} and {tails.shape}.")
    colours = error_bgr(e, max_error_deg)
    shift = 4  # sub-pixel drawing: cv2 takes fixed-point coordinates
    a, b = np.round((heads - 0.5) * (1 << shift)), np.round((tails - 0.5) * (1 << shift))
    for j in np.argsort(np.nan_to_num(e, nan=-1.0), kind="stable"):  # the worst drawn last, on top
        if not (np.isfinite(a[j]).all() and np.isfinite(b[j]).all()):
            continue
        scored = np.isfinite(e[j])
        cv2.line(img, tuple(int(v) for v in a[j]), tuple(int(v) for v in b[j]),
                 tuple(int(c) for c in colours[j]) if scored else UNSCORED_BGR, thickness if scored else 1,
                 cv2.LINE_AA, shift)
    return img


def _text(img, text, org, scale, colour=TEXT_BGR):
    """Text with a dark outline, readable on any video."""
    thick = max(1, int(round(scale * 2)))
    cv2.putText(img, text, org, FONT, scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(img, text, org, FONT, scale, colour, thick, cv2.LINE_AA)


def draw_legend(img, right_px, bottom_px, scale, max_error_deg=MAX_ERROR_DEG):
    """A colour bar 0 -> ``max_error_deg`` with its end labels above it, its lower right corner at (right, bottom)."""
    w, h = min(max(48, int(240 * scale)), right_px), min(max(4, int(12 * scale)), bottom_px)
    x0, y0 = right_px - w, bottom_px - h
    img[y0:bottom_px, x0:right_px] = error_bgr(np.linspace(0.0, max_error_deg, w), max_error_deg)[None]
    label = f"{max_error_deg:g}+ deg"
    (tw, th), _ = cv2.getTextSize(label, FONT, 0.8 * scale, 1)
    _text(img, "0", (x0, y0 - 4), 0.8 * scale)
    _text(img, label, (right_px - tw, y0 - 4), 0.8 * scale)
    _text(img, "bone error", (x0, y0 - 8 - th - 2), 0.8 * scale)
    return img


class ErrorStrip:
    """The frame error curve over the whole video as a strip (drawn once); :meth:`at` adds the cursor."""

    def __init__(self, frame_error_deg, width_px, height_px, events=(), max_error_deg=None):
        y = np.asarray(frame_error_deg, dtype=float)
        if y.ndim != 1 or len(y) == 0:
            raise ParameterError(f"`frame_error_deg` must be a non-empty 1-D array, got shape {y.shape}.")
        self.n, self.w, self.h = len(y), int(width_px), int(height_px)
        self.left, self.pad = 6, 4
        top_deg = max_error_deg or (float(np.nanmax(y)) * 1.1 if np.isfinite(y).any() else MAX_ERROR_DEG)
        img = np.full((self.h, self.w, 3), STRIP_BG_BGR, np.uint8)
        scale = self.h / 120.0
        ok = np.isfinite(y)
        pts = np.column_stack([self.x(np.arange(self.n)), self.h - self.pad - (self.h - 2 * self.pad) *
                               np.clip(np.nan_to_num(y) / max(top_deg, 1e-6), 0, 1)])
        for run in np.split(np.arange(self.n)[ok], np.nonzero(np.diff(np.arange(self.n)[ok]) > 1)[0] + 1):
            if len(run):
                cv2.polylines(img, [np.round(pts[run] * 16).astype(np.int32)], False, CURVE_BGR, 1, cv2.LINE_AA, 4)
        for e in events or ():
            if e.get("video_frame") is not None and 0 <= int(e["video_frame"]) < self.n:
                x = int(round(self.x(int(e["video_frame"]))))
                cv2.line(img, (x, 0), (x, self.h - 1), PHASE_BGR, 1)
                _text(img, e["name"], (x + 2, self.h - self.pad - 2), 0.7 * scale, PHASE_BGR)
        _text(img, f"posture error (0-{top_deg:.0f} deg)", (self.left, int(16 * scale)), 0.8 * scale)
        self.base = img

    def x(self, frame):
        return self.left + (self.w - 2 * self.left) * np.asarray(frame, float) / max(self.n - 1, 1)

    def at(self, frame):
        img = self.base.copy()
        x = int(round(self.x(frame)))
        cv2.line(img, (x, 0), (x, self.h - 1), CURSOR_BGR, 2)
        return img


def compose_frame(video_bgr, expert_bgr, strip_bgr, phase, differences, caption_left, caption_right,
                  max_error_deg=MAX_ERROR_DEG):
    """One comparison frame: the (already overlaid) video frame and the expert side by side over the strip.

    ``differences``: [(bone label, deg)] written on the left; ``phase``: the phase name or None. The result
    has an even width and height (H.264's 4:2:0 needs them): an odd size is padded by a black row/column.
    """
    if video_bgr.shape != expert_bgr.shape:
        raise ParameterError(f"`expert_bgr` {expert_bgr.shape} must match `video_bgr` {video_bgr.shape}.")
    h, w = video_bgr.shape[:2]
    if strip_bgr.shape[1] != 2 * w:
        raise ParameterError(f"`strip_bgr` must be {2 * w} px wide, got {strip_bgr.shape[1]}.")
    left, right = video_bgr.copy(), expert_bgr.copy()
    scale = max(w, 320) / 800.0
    line = int(30 * scale)
    _text(left, caption_left, (6, line), scale)
    _text(right, caption_right, (6, line), scale)
    if phase:
        _text(right, phase, (6, int(2.3 * line)), 1.4 * scale, PHASE_BGR)
    for k, (label, deg) in enumerate(differences):
        _text(left, f"{label} {deg:.0f} deg", (6, int((2.2 + k) * line)), scale,
              tuple(int(c) for c in error_bgr([deg], max_error_deg)[0]))
    draw_legend(left, w - 6, h - 6, scale, max_error_deg)
    frame = np.vstack([np.hstack([left, right]), strip_bgr])
    pad_r, pad_c = frame.shape[0] % 2, frame.shape[1] % 2
    return np.pad(frame, ((0, pad_r), (0, pad_c), (0, 0))) if pad_r or pad_c else frame
