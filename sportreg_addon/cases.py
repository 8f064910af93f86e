"""Performer cases on disk: truth from ``core.synthetic.performer_case`` plus the video rendered in Blender."""

import json
import logging
from pathlib import Path

import numpy as np

from ..core.errors import SportregError
from ..core.status import VideoStatus
from .video import VideoParams, render_performer_video

log = logging.getLogger(__name__)


def write_performer_case(case, body, folder, video_params=None, progress=None, seed=0, background=None):
    """Save ``case`` in ``folder``: truth.npz, case.json and video.mp4 (Workbench, ``case.video_fps``).

    The video's own silhouettes must reproduce the case's (numpy) true silhouettes: the minimum
    per-frame IoU is recorded in case.json and a case below 0.99 is refused.
    """
    folder = Path(folder)
    case.save(folder)
    params = video_params or VideoParams(fps=case.video_fps)
    video = render_performer_video(case.skeleton, body, case.performer, case.camera, folder / "video.mp4", params,
                                   progress, background=background, rng=seed)
    if video.status != VideoStatus.OK:
        raise SportregError(f"{folder / 'video.mp4'}: {video.message}")
    inter = (video.silhouettes & case.silhouettes).reshape(len(video.silhouettes), -1).sum(axis=1)
    union = (video.silhouettes | case.silhouettes).reshape(len(video.silhouettes), -1).sum(axis=1)
    iou = np.where(union > 0, inter / np.maximum(union, 1), 1.0)
    meta_path = folder / "case.json"
    meta = json.loads(meta_path.read_text())
    meta["video"] = {"file": "video.mp4", "fps": params.fps, "silhouette_iou_min": float(iou.min()),
                     "silhouette_iou_median": float(np.median(iou)), **video.figures}
    meta_path.write_text(json.dumps(meta, indent=2))
    if iou.min() < 0.99:
        raise SportregError(f"{folder}: the Blender video's silhouettes differ from the truth (min IoU "
                            f"{iou.min():.4f} < 0.99); the case is not consistent.")
    log.info("wrote performer case %s (video IoU min %.4f)", folder, iou.min())
    return meta
