"""A working resolution for stages 2-3: the video cropped to the person's box (one box over the clip, with a
margin) and scaled so that the person is ``target_person_height_px`` tall.

Silhouette matching costs grow with the person's pixels, not the video's: a 1080x1920 phone clip runs at the
size the benchmarks measured (their 160x120 clips show the performer 43-73 px tall, ``docs/benchmarks.md``).
Never upscaled; a person already within ``tolerance`` times the target keeps the clip as it is (no crop either),
so a clip the benchmarks measured runs unchanged. The person's height is the 90th percentile of the per-frame
mask heights (the tallest the person stands, a stray frame aside).

Pixels are (col, row), corner origin (``camera.pinhole``): a video pixel position u is (u - x0) * scale in the
working view, and ``to_video_px`` maps back.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ParameterError


@dataclass(frozen=True)
class WorkingView:
    x0_px: int  # crop corner in the video's pixels
    y0_px: int
    crop_width_px: int
    crop_height_px: int
    width_px: int  # the working size
    height_px: int
    video_size_px: tuple  # (W, H) of the video
    person_height_px: float  # in the video's pixels

    @property
    def scale_x(self):
        return self.width_px / self.crop_width_px

    @property
    def scale_y(self):
        return self.height_px / self.crop_height_px

    @property
    def identity(self):
        return (self.x0_px, self.y0_px, self.width_px, self.height_px) == (0, 0, *self.video_size_px)

    def camera(self, camera):
        """The video's camera as the working view sees it."""
        return camera.cropped_scaled(self.x0_px, self.y0_px, self.scale_x, self.scale_y, self.width_px,
                                     self.height_px)

    def masks(self, masks):
        """(N, H, W) bool video masks -> (N, height_px, width_px) bool (area-weighted, kept where >= half)."""
        if self.identity:
            return masks
        crop = np.ascontiguousarray(masks[:, self.y0_px:self.y0_px + self.crop_height_px,
                                          self.x0_px:self.x0_px + self.crop_width_px]).astype(np.uint8) * 255
        return np.array([cv2.resize(m, (self.width_px, self.height_px), interpolation=cv2.INTER_AREA) >= 128
                         for m in crop]).reshape(len(masks), self.height_px, self.width_px)

    def to_video_px(self, uv_px):
        """(..., 2) (col, row) working px -> video px."""
        uv = np.asarray(uv_px, dtype=float)
        return np.stack([uv[..., 0] / self.scale_x + self.x0_px, uv[..., 1] / self.scale_y + self.y0_px], -1)

    def to_report(self):
        return {"crop_px": [self.x0_px, self.y0_px, self.crop_width_px, self.crop_height_px],
                "size_px": [self.width_px, self.height_px], "scale": round(self.scale_x, 6),
                "person_height_px": round(self.person_height_px, 2), "video_size_px": list(self.video_size_px),
                "identity": self.identity}


def working_view(masks, valid, target_person_height_px, margin_fraction=0.15, tolerance=1.25):
    """The WorkingView of a clip's masks ((N, H, W) bool, ``valid`` (N,) the frames holding the person);
    ``target_person_height_px`` None or 0: the video as it is."""
    n, h, w = masks.shape
    valid = np.asarray(valid, bool)
    rows = masks[valid].any(axis=2)
    cols = masks[valid].any(axis=1)
    if not rows.any():
        return WorkingView(0, 0, w, h, w, h, (w, h), 0.0)
    tops = np.array([np.argmax(r) if r.any() else h for r in rows])
    bottoms = np.array([h - np.argmax(r[::-1]) if r.any() else 0 for r in rows])
    person = float(np.percentile((bottoms - tops)[rows.any(axis=1)], 90))
    if target_person_height_px is not None and target_person_height_px < 0:
        raise ParameterError(f"`working_person_height_px` must be >= 0 (0: off), got {target_person_height_px}.")
    if not target_person_height_px or person <= tolerance * target_person_height_px:
        return WorkingView(0, 0, w, h, w, h, (w, h), person)
    any_col = cols.any(axis=0)
    margin = max(4, int(np.ceil(margin_fraction * person)))
    x0 = max(0, int(np.argmax(any_col)) - margin)
    x1 = min(w, int(w - np.argmax(any_col[::-1])) + margin)
    y0 = max(0, int(tops.min()) - margin)
    y1 = min(h, int(bottoms.max()) + margin)
    scale = target_person_height_px / person
    ww, hh = max(8, int(round((x1 - x0) * scale))), max(8, int(round((y1 - y0) * scale)))
    return WorkingView(x0, y0, x1 - x0, y1 - y0, ww, hh, (w, h), person)
