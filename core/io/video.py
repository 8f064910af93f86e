"""Reading videos and silhouette masks from disk (OpenCV). Images are (row, col), BGR uint8."""

from pathlib import Path

import cv2
import numpy as np

from ..errors import InputFileError


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def read_image_sequence(path, max_frames=None):
    """Frames (N, H, W, 3) uint8 BGR of a folder of images, in file name order."""
    path = Path(path)
    files = sorted(f for f in path.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InputFileError(path, f"no image ({', '.join(IMAGE_SUFFIXES)}) in the folder.")
    frames = []
    for f in files[:max_frames]:
        img = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if img is None:
            raise InputFileError(f, "not a readable image.")
        if frames and img.shape != frames[0].shape:
            raise InputFileError(f, f"is {img.shape[1]}x{img.shape[0]} px, the sequence's first image "
                                    f"{frames[0].shape[1]}x{frames[0].shape[0]} px.")
        frames.append(img)
    return np.stack(frames)


def read_video(path, max_frames=None):
    """All frames (N, H, W, 3) uint8 BGR and the frame rate (frames per second) of a video file, or of a
    folder of images (an image sequence; its frame rate is unknown: 0)."""
    path = Path(path)
    if path.is_dir():
        return read_image_sequence(path, max_frames), 0.0
    if not path.is_file():
        raise InputFileError(path, "video file not found.")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise InputFileError(path, "OpenCV cannot open it as a video.")
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or 0.0
        frames = []
        while max_frames is None or len(frames) < max_frames:
            ok, frame = cap.read()
            if not ok:
                break
            frames.append(frame)
    finally:
        cap.release()
    if not frames:
        raise InputFileError(path, "the video holds no readable frame.")
    return np.stack(frames), fps


def read_masks(path):
    """Silhouettes (N, H, W) bool from an .npz (key ``silhouettes`` or ``masks``) or a folder of PNGs."""
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.png"))
        if not files:
            raise InputFileError(path, "no .png mask in the folder.")
        masks = []
        for f in files:
            img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise InputFileError(f, "not a readable image.")
            masks.append(img > 127)
        shapes = {m.shape for m in masks}
        if len(shapes) != 1:
            raise InputFileError(path, f"masks have different sizes: {sorted(shapes)}.")
        return np.stack(masks)
    if not path.is_file():
        raise InputFileError(path, "mask file not found.")
    try:
        data = np.load(path)
    except (OSError, ValueError) as exc:
        raise InputFileError(path, f"not a readable .npz ({exc}).") from None
    for key in ("silhouettes", "masks"):
        if key in data:
            masks = np.asarray(data[key]).astype(bool)
            if masks.ndim != 3:
                raise InputFileError(path, f"`{key}` must be (N, H, W), got {masks.shape}.")
            return masks
    raise InputFileError(path, f"no `silhouettes` or `masks` array (found: {', '.join(data.files)}).")


def read_clean_plate(path):
    """(H, W, 3) uint8 BGR image of the scene without people: an image file, or the per-pixel median of a
    video (or image sequence) of the empty scene."""
    path = Path(path)
    if path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise InputFileError(path, "not a readable image.")
        return img
    frames, _ = read_video(path, max_frames=60)
    return np.median(frames, axis=0).astype(np.uint8)
