"""Segmentation step 4: the blobs of each frame's coarse mask, linked across frames into tracks, and
which tracks are people (see ``segmentation``'s module docstring).

``segmentation`` calls these (and shares ``mask_iou`` and ``disk``); they work on blobs, not images, so they
stand apart. A blob is a dict:
``crop`` ((h, w) bool, cut to its bounding box), ``area`` (px) and ``bbox`` (x0, y0, x1, y1); a track
is a list of (frame, blob index). ``params`` is a ``segmentation.SegmentationParams``.
"""

import cv2
import numpy as np


def mask_iou(a, b):
    """IoU of two bool masks; 1.0 when both are empty."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


def disk(radius):
    """Elliptical structuring element of ``radius`` px."""
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def frame_blobs(mask, params):
    """Blobs of one frame: components above the noise size, grouped across gaps below ``group_gap_fraction``."""
    h, w = mask.shape
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    min_area = params.min_component_area_fraction * h * w
    big = np.zeros(n, bool)
    big[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area
    clean = big[labels]
    if not clean.any():
        return []
    radius = int(round(params.group_gap_fraction * h / 2))  # both sides grow: gaps up to 2 radius close
    grouped = cv2.dilate(clean.astype(np.uint8), disk(radius)) if radius else clean.astype(np.uint8)
    g, glabels, gstats, _ = cv2.connectedComponentsWithStats(grouped, connectivity=8)
    out = []
    for k in range(1, g):
        x, y, bw, bh, _ = gstats[k]
        m = clean & (glabels == k)
        area = int(np.count_nonzero(m))
        if area:
            # Cropped to the bounding box: a long video holds many blobs.
            out.append({"crop": m[y:y + bh, x:x + bw], "area": area, "bbox": (x, y, x + bw, y + bh)})
    return out


def blob_mask(blob, size):
    """A blob's (H, W) bool mask in a frame of ``size`` (W, H)."""
    m = np.zeros((size[1], size[0]), bool)
    x0, y0, x1, y1 = blob["bbox"]
    m[y0:y1, x0:x1] = blob["crop"]
    return m


def _blob_iou(a, b):
    """IoU of two blobs' masks, on the union of their bounding boxes."""
    x0, y0 = min(a["bbox"][0], b["bbox"][0]), min(a["bbox"][1], b["bbox"][1])
    x1, y1 = max(a["bbox"][2], b["bbox"][2]), max(a["bbox"][3], b["bbox"][3])
    ma = np.zeros((y1 - y0, x1 - x0), bool)
    mb = np.zeros_like(ma)
    ma[a["bbox"][1] - y0:a["bbox"][3] - y0, a["bbox"][0] - x0:a["bbox"][2] - x0] = a["crop"]
    mb[b["bbox"][1] - y0:b["bbox"][3] - y0, b["bbox"][0] - x0:b["bbox"][2] - x0] = b["crop"]
    return mask_iou(ma, mb)


def _bbox_iou(a, b):
    iw = min(a[2], b[2]) - max(a[0], b[0])
    ih = min(a[3], b[3]) - max(a[1], b[1])
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def link_tracks(blobs, params, left_out=None):
    """Tracks: space-time components of blobs whose bounding boxes overlap in consecutive frames
    (a body that splits and joins again stays one track). Each track is a list of (frame, blob
    index), one blob per frame (merged pieces are appended to ``blobs``). ``left_out`` (a list, optional) receives
    per track a {frame: [blob indices]} of the component's pieces that were not kept."""
    index = [(f, j) for f, fb in enumerate(blobs) for j in range(len(fb))]
    ids = {fj: k for k, fj in enumerate(index)}
    parent = list(range(len(index)))

    def root(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for f in range(1, len(blobs)):
        for i, a in enumerate(blobs[f - 1]):
            for j, b in enumerate(blobs[f]):
                if _bbox_iou(a["bbox"], b["bbox"]) >= params.link_min_iou:
                    parent[root(ids[(f - 1, i)])] = root(ids[(f, j)])
    comps = {}
    for k, (f, j) in enumerate(index):
        comps.setdefault(root(k), {}).setdefault(f, []).append(j)
    tracks = []
    for per_frame in comps.values():
        track, prev, dropped = [], None, {}
        for f, js in sorted(per_frame.items()):
            js = sorted(js, key=lambda j: -blobs[f][j]["area"])
            # The largest blob, plus pieces that were body in the previous frame (a body the coarse
            # mask split here) and lie near it; other pieces of the component (ghosts, flicker, a second person who
            # crossed the performer and walks on) stay out.
            main = blobs[f][js[0]]
            reach = params.split_max_gap_fraction * (main["bbox"][3] - main["bbox"][1])
            keep = [js[0]] + [j for j in js[1:] if prev is not None and _covered_share(blobs[f][j], prev) >= 0.3
                              and _gap_px(blobs[f][j], main, reach) <= reach]
            if len(js) > len(keep):
                dropped[f] = [j for j in js if j not in keep]
            if len(keep) > 1:
                blobs[f].append(_merge_blobs([blobs[f][j] for j in keep]))
                keep = [len(blobs[f]) - 1]
            track.append((f, keep[0]))
            prev = blobs[f][keep[0]]
        tracks.append(track)
        if left_out is not None:
            left_out.append(dropped)
    return tracks


def _covered_share(blob, other):
    """Share of ``blob``'s pixels inside ``other``'s mask."""
    x0, y0 = max(blob["bbox"][0], other["bbox"][0]), max(blob["bbox"][1], other["bbox"][1])
    x1, y1 = min(blob["bbox"][2], other["bbox"][2]), min(blob["bbox"][3], other["bbox"][3])
    if x1 <= x0 or y1 <= y0:
        return 0.0
    a = blob["crop"][y0 - blob["bbox"][1]:y1 - blob["bbox"][1], x0 - blob["bbox"][0]:x1 - blob["bbox"][0]]
    b = other["crop"][y0 - other["bbox"][1]:y1 - other["bbox"][1], x0 - other["bbox"][0]:x1 - other["bbox"][0]]
    return np.count_nonzero(a & b) / max(blob["area"], 1)


def _gap_px(blob, other, limit):
    """The smallest distance from ``blob``'s pixels to ``other``'s (px); > ``limit`` as soon as their bounding boxes
    are farther apart than it."""
    (ax0, ay0, ax1, ay1), (bx0, by0, bx1, by1) = blob["bbox"], other["bbox"]
    if max(ax0 - bx1, bx0 - ax1, ay0 - by1, by0 - ay1) > limit:
        return np.inf
    x0, y0 = min(ax0, bx0), min(ay0, by0)
    canvas = np.ones((max(ay1, by1) - y0, max(ax1, bx1) - x0), np.uint8)
    canvas[by0 - y0:by1 - y0, bx0 - x0:bx1 - x0][other["crop"]] = 0
    dist = cv2.distanceTransform(canvas, cv2.DIST_L2, 3)
    return float(dist[ay0 - y0:ay1 - y0, ax0 - x0:ax1 - x0][blob["crop"]].min())


def _merge_blobs(parts):
    x0, y0 = min(b["bbox"][0] for b in parts), min(b["bbox"][1] for b in parts)
    x1, y1 = max(b["bbox"][2] for b in parts), max(b["bbox"][3] for b in parts)
    crop = np.zeros((y1 - y0, x1 - x0), bool)
    for b in parts:
        bx0, by0, bx1, by1 = b["bbox"]
        crop[by0 - y0:by1 - y0, bx0 - x0:bx1 - x0] |= b["crop"]
    return {"crop": crop, "area": int(sum(b["area"] for b in parts)), "bbox": (x0, y0, x1, y1)}


def track_motion(track, blobs):
    """75th percentile of 1 - IoU of the blob masks of consecutive frames in a track (0 for a static blob); not the
    median: a performer who holds a pose for most of the clip (a golf address) moves in the rest of it."""
    changes = [1.0 - _blob_iou(blobs[f0][b0], blobs[f1][b1])
               for (f0, b0), (f1, b1) in zip(track[:-1], track[1:])]
    return float(np.percentile(changes, 75)) if changes else 0.0


def is_person(track, blobs, n_frames, size, params):
    if len(track) < max(2, params.min_track_fraction * n_frames):
        return False
    area = np.median([blobs[f][b]["area"] for f, b in track])
    if area < params.min_person_area_fraction * size[0] * size[1]:
        return False
    return track_motion(track, blobs) >= params.min_motion
