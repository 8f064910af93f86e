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


# The container's display rotation (degrees clockwise) -> the cv2.rotate code that applies it.
_ROTATIONS = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_COUNTERCLOCKWISE}


class VideoReader:
    """A video file's frames as displayed (upright), its frame rate and its rotation tag.

    Phones store a portrait clip as landscape frames with a rotation tag (the track matrix); this OpenCV build
    reads the tag (``CAP_PROP_ORIENTATION_META``) but leaves the frames sideways unless asked
    (``CAP_PROP_ORIENTATION_AUTO``). Frames are rotated by the backend, or here (``cv2.rotate``) when it declines or
    ``backend_rotation`` is False. Use as a context manager."""

    def __init__(self, path, backend_rotation=True):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputFileError(self.path, "video file not found.")
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            self._cap.release()
            raise InputFileError(self.path, "OpenCV cannot open it as a video.")
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS)) or 0.0
        tag = self._cap.get(cv2.CAP_PROP_ORIENTATION_META)
        self.rotation_deg = int(round(tag)) % 360 if np.isfinite(tag) else 0
        if self.rotation_deg not in _ROTATIONS:
            self.rotation_deg = 0
        auto = bool(self.rotation_deg) and backend_rotation and self._cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 1) and \
            self._cap.get(cv2.CAP_PROP_ORIENTATION_AUTO) == 1
        self._rotate = _ROTATIONS.get(self.rotation_deg) if self.rotation_deg and not auto else None

    def frames(self, max_frames=None):
        """Upright frames (H, W, 3) uint8 BGR, up to ``max_frames``."""
        n = 0
        while max_frames is None or n < max_frames:
            ok, frame = self._cap.read()
            if not ok:
                return
            n += 1
            yield frame if self._rotate is None else cv2.rotate(frame, self._rotate)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._cap.release()


def video_rotation_deg(path):
    """The display rotation a video file's container asks for (0, 90, 180, 270; 0 for a folder of images)."""
    if Path(path).is_dir():
        return 0
    with VideoReader(path) as reader:
        return reader.rotation_deg


def read_video(path, max_frames=None):
    """All frames (N, H, W, 3) uint8 BGR, upright (``VideoReader``), and the frame rate (frames per second) of a video
    file, or of a folder of images (an image sequence; its frame rate is unknown: 0)."""
    path = Path(path)
    if path.is_dir():
        return read_image_sequence(path, max_frames), 0.0
    with VideoReader(path) as reader:
        frames = list(reader.frames(max_frames))
        fps = reader.fps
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
