"""Structural check of a BVH file before it reaches Blender's importer.

Blender's importer fails on broken files with tracebacks that do not say what is
wrong; this reads the header and the motion block and names the problem and the
line. It does not build any motion: the importer does that.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputFileError

# Length units a BVH may be written in, metres per unit. "cmu" is the CMU mocap database's unit.
BVH_UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.0254 / 0.45}
TYPICAL_HEIGHT_M = 1.7


@dataclass(frozen=True)
class BvhSummary:
    path: str
    joint_names: tuple
    n_channels: int
    n_frames: int
    frame_time_s: float
    rest_height_units: float  # extent of the rest skeleton along the file's Y axis

    @property
    def fps(self):
        return 1.0 / self.frame_time_s

    def guess_scale_m(self):
        """Metres per file unit among BVH_UNITS_M, the one giving a height closest to a typical human."""
        if self.rest_height_units <= 0:
            return 1.0
        best = min(BVH_UNITS_M.values(),
                   key=lambda s: abs(np.log(self.rest_height_units * s / TYPICAL_HEIGHT_M)))
        return best


def inspect_bvh(path):
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "file not found.")
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(path, f"cannot be read as a text BVH file ({exc}).") from None
    lines = text.splitlines()
    if not lines or lines[0].strip() != "HIERARCHY":
        raise InputFileError(path, "not a BVH file: the first line must be 'HIERARCHY'.")
    names, positions, stack = [], [], []
    n_channels = 0
    depth = 0
    motion_line = None
    current = np.zeros(3)
    for ln, raw in enumerate(lines[1:], start=2):
        tok = raw.split()
        if not tok:
            continue
        key = tok[0]
        if key in ("ROOT", "JOINT"):
            if len(tok) < 2:
                raise InputFileError(path, f"line {ln}: {key} without a joint name.")
            if key == "ROOT" and names:
                raise InputFileError(path, f"line {ln}: a second ROOT; sportreg reads one skeleton per file.")
            if key == "JOINT" and not stack:
                raise InputFileError(path, f"line {ln}: JOINT '{tok[1]}' outside the ROOT's braces.")
            names.append(tok[1])
        elif key == "End":
            pass  # an End Site: its OFFSET below counts for the height only
        elif key == "{":
            parent = stack[-1] if stack else np.zeros(3)
            stack.append(parent.copy())
            depth += 1
        elif key == "}":
            if not stack:
                raise InputFileError(path, f"line {ln}: unbalanced '}}' in the hierarchy.")
            stack.pop()
            depth -= 1
        elif key == "OFFSET":
            if len(tok) != 4 or not stack:
                raise InputFileError(path, f"line {ln}: OFFSET needs 3 numbers inside a joint's braces.")
            try:
                off = np.array([float(v) for v in tok[1:]])
            except ValueError:
                raise InputFileError(path, f"line {ln}: OFFSET values are not numbers.") from None
            base = stack[-2] if len(stack) > 1 else np.zeros(3)
            stack[-1] = base + off
            current = stack[-1]
            positions.append(current)
        elif key == "CHANNELS":
            try:
                count = int(tok[1])
            except (IndexError, ValueError):
                raise InputFileError(path, f"line {ln}: CHANNELS needs a count.") from None
            if count != len(tok) - 2:
                raise InputFileError(
                    path, f"line {ln}: CHANNELS says {count} channels but lists {len(tok) - 2}.")
            bad = [c for c in tok[2:] if c[1:] not in ("position", "rotation") or c[0] not in "XYZ"]
            if bad:
                raise InputFileError(path, f"line {ln}: unknown channel name(s) {bad}.")
            n_channels += count
        elif key == "MOTION":
            motion_line = ln
            break
        else:
            raise InputFileError(path, f"line {ln}: unexpected '{key}' in the hierarchy.")
    if motion_line is None:
        raise InputFileError(path, "no MOTION section.")
    if depth != 0:
        raise InputFileError(path, f"broken hierarchy: {depth} unclosed '{{' before MOTION (line {motion_line}).")
    if not names:
        raise InputFileError(path, "the hierarchy has no joints.")
    rest = lines[motion_line:]
    try:
        n_frames = int(rest[0].split(":")[1])
        frame_time_s = float(rest[1].split(":")[1])
    except (IndexError, ValueError):
        raise InputFileError(path, f"lines {motion_line + 1}-{motion_line + 2}: expected 'Frames: N' and "
                                   "'Frame Time: T'.") from None
    if n_frames < 1 or not frame_time_s > 0:
        raise InputFileError(path, f"needs at least one frame and a positive frame time, got {n_frames} "
                                   f"frames of {frame_time_s} s.")
    data = [r for r in rest[2:] if r.strip()]
    if len(data) != n_frames:
        raise InputFileError(path, f"header says {n_frames} frames but the file holds {len(data)}.")
    for k, r in enumerate(data):
        count = len(r.split())
        if count != n_channels:
            raise InputFileError(path, f"line {motion_line + 3 + k}: frame {k} has {count} values, but the "
                                       f"hierarchy declares {n_channels} channels.")
    pos = np.array(positions)
    height = float(np.ptp(pos[:, 1])) if len(pos) else 0.0
    return BvhSummary(str(path), tuple(names), n_channels, n_frames, frame_time_s, height)
