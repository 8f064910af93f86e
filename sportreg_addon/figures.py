"""The PNG figures of a run, drawn with OpenCV on the run's arrays, and reference.npz (pipeline helpers).

``run`` is the pipeline's run state: ``out`` (the output folder), ``wrote(key, path)``, ``result``,
``report``, ``job`` and ``video``.
"""

import numpy as np

from ..core.io.atomic import atomic_savez, atomic_write_image
from ..core.imaging.overlay import contact_sheet, draw_skeleton
from ..core.imaging.plots import draw_bones, error_bgr, error_curve, heading_views, skeleton_tile
from ..core.imaging.raster import rasterize_mask
from ..core.refinement.noise_band import within_noise
from ..core.segmentation import overlay as mask_overlay
from ..core.imaging.silhouette import region_edges
from ..core.body.skeleton import forward_kinematics


def write_reference(run, ref, fk, camera):
    uv, depth = camera.project(fk.joint_xyz_m)
    npz = run.out / "reference.npz"
    atomic_savez(
        npz, joint_names=np.array(ref.skeleton.joint_names), parent_indices=ref.skeleton.parent_indices,
        rest_offsets_m=ref.skeleton.rest_offsets_m, rest_rotations_wxyz=ref.skeleton.rest_rotations_wxyz,
        rest_tail_offsets_m=ref.skeleton.rest_tail_offsets_m, root_translation_m=ref.postures.root_translation_m,
        local_rotations_wxyz=ref.postures.local_rotations_wxyz, fps=ref.postures.fps,
        frame_joint_xyz_m=fk.joint_xyz_m, frame_joint_colrow_px=uv, frame_joint_depth_m=depth,
        camera_K=camera.K, camera_R=camera.rotation, camera_t_m=camera.translation_m,
        camera_size_px=np.array([camera.width_px, camera.height_px]))
    run.wrote("reference_arrays", npz)
    picks = np.linspace(0, ref.postures.n_frames - 1, min(8, ref.postures.n_frames)).round().astype(int)
    blank = np.full((camera.height_px, camera.width_px, 3), 40, np.uint8)
    tiles = [draw_skeleton(blank, uv[f], ref.skeleton.parent_indices) for f in picks]
    png = run.out / "reference_skeleton.png"
    atomic_write_image(png, contact_sheet(tiles, 4, [f"frame {f + ref.postures.start_frame}" for f in picks]))
    run.wrote("reference_overlay", png)
    run.result.figures["reference"]["joints_visible_fraction"] = float(camera.in_image(uv).mean())


def background_frames(masks, video):
    """The video frames behind the overlays, or the masks drawn grey where there is no video."""
    if video is not None:
        return video[0][:len(masks)]
    return np.repeat((masks[..., None] * 120).astype(np.uint8), 3, axis=-1)


def alignment_overlay(run, ref, body, camera, masks, valid, res, video):
    """Aligned reference silhouette outlines (red) over the video or the masks, 8 registered frames."""
    frames = background_frames(masks, video)
    moved = forward_kinematics(ref.skeleton, res.transformed_postures(ref.skeleton, ref.postures))
    vi = np.nonzero(valid)[0]
    picks = np.unique(np.linspace(0, len(vi) - 1, min(8, len(vi))).round().astype(int))
    tiles = []
    for k in picks:
        tile = frames[vi[k]].copy()
        edge = region_edges(rasterize_mask(body.posed_vertices(moved, k), body.triangles, camera))
        tile[edge] = (0, 0, 255)
        tiles.append(tile)
    png = run.out / "alignment_overlay.png"
    atomic_write_image(png, contact_sheet(tiles, 4, [f"video {vi[k]} -> ref {res.correspondence[k]}" for k in picks]))
    run.wrote("alignment_overlay", png)


def plots(run, ref, camera, masks, valid, reg, matched):
    """error_curve.png (Fig. 4) and registration_frames.png (Fig. 5: overlay, front, side)."""
    names = ref.skeleton.joint_names
    eps, per_bone = reg["eps"], reg["per_bone"]
    worst = list(run.report["per_bone_summary"])[:3]
    quiet = within_noise(per_bone, reg["band"])
    img = error_curve(eps, [(f"{b}", per_bone[:, names.index(b)], quiet[:, names.index(b)]) for b in worst],
                      skipped=np.nonzero(~valid)[0].tolist(), fps=run.report["video"]["fps"],
                      title="posture error d_B per video frame, and the 3 worst bones")
    png = run.out / "error_curve.png"
    atomic_write_image(png, img)
    run.wrote("error_curve_plot", png)

    perf = reg["performer"]
    frames = background_frames(masks, run.video)
    vi = np.nonzero(valid)[0]
    picks = vi[np.unique(np.linspace(0, len(vi) - 1, min(run.job.plot_frames, len(vi))).round().astype(int))]
    fk_perf = forward_kinematics(ref.skeleton, perf)
    fk_ref = forward_kinematics(ref.skeleton, matched)
    uv, _ = camera.project(fk_perf.joint_xyz_m)
    li, ri = names.index("LeftUpLeg"), names.index("RightUpLeg")
    parents = ref.skeleton.parent_indices
    size = (camera.width_px, camera.height_px)
    row1, row2, row3 = [], [], []
    for f in picks:
        colors = error_bgr(per_bone[f])
        tile = frames[f].copy()
        tile[region_edges(masks[f])] = (255, 255, 0)
        row1.append(draw_bones(tile, uv[f], parents, colors))
        ref_front, ref_side = heading_views(fk_ref, f, li, ri)
        perf_front, perf_side = heading_views(fk_perf, f, li, ri)
        row2.append(skeleton_tile(ref_front, perf_front, parents, colors, size, f"front, video {f}"))
        row3.append(skeleton_tile(ref_side, perf_side, parents, colors, size, f"side, d_B {eps[f]:.1f} deg"))
    labels = [f"video {f} -> ref {reg['correspondence'][f]}" for f in picks] + [""] * (2 * len(picks))
    sheet = contact_sheet(row1 + row2 + row3, len(picks), labels)  # rows 2-3 carry their own labels
    png = run.out / "registration_frames.png"
    atomic_write_image(png, sheet)
    run.wrote("registration_frames_plot", png)


def segmentation_overlay(run, frames, res):
    """segmentation_overlay.png: 8 video frames with the segmented mask, and their frame flags."""
    picks = np.unique(np.linspace(0, len(res.masks) - 1, min(8, len(res.masks))).round().astype(int))
    tiles = [mask_overlay(frames[f], res.masks[f]) for f in picks]
    png = run.out / "segmentation_overlay.png"
    atomic_write_image(png, contact_sheet(tiles, 4, [f"video {f}" + (f" {' '.join(res.frame_flags[f])}"
                                                                     if res.frame_flags[f] else "") for f in picks]))
    run.wrote("segmentation_overlay", png)


def camera_motion_overlay(run, frames, motion):
    """camera_motion.png: 8 video frames (flagged ones among them) warped to the reference frame, each with the
    outline of what it saw (green: compensated, red: flagged) and its motion written under it."""
    import cv2
    from ..core.segmentation.stabilize import warp_to_reference
    n = len(frames)
    picks = set(np.linspace(0, n - 1, min(8, n)).round().astype(int).tolist())
    bad = [i for i, f in enumerate(motion.flags) if f not in ("reference", "ok")]
    if bad:
        picks = set(sorted(picks)[:max(0, 8 - min(4, len(bad)))]) | set(bad[:4])
    h, w = frames.shape[1:3]
    s = min(1.0, 320.0 / h)
    size = (max(1, int(round(w * s))), max(1, int(round(h * s))))
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)
    tiles, labels = [], []
    for i in sorted(picks):
        hom = motion.homographies[i]
        p = np.c_[corners, np.ones(4)] @ np.linalg.inv(hom).T
        outline = (p[:, :2] / p[:, 2:3] + 0.5) * s - 0.5
        tile = cv2.resize(warp_to_reference(frames[i], hom)[0], size, interpolation=cv2.INTER_AREA)
        colour = (60, 220, 60) if motion.flags[i] in ("reference", "ok") else (40, 40, 240)
        cv2.polylines(tile, [np.round(outline).astype(np.int32)], True, colour, 2, cv2.LINE_AA)
        tx, ty = motion.translation_px[i]
        cv2.putText(tile, f"{tx:+.1f},{ty:+.1f}px {motion.rotation_deg[i]:+.2f}deg x{motion.scale[i]:.3f}",
                    (4, size[1] - 22), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
        cv2.putText(tile, f"{motion.inliers[i]} inliers, overlap {motion.overlap[i]:.2f}", (4, size[1] - 8),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
        labels.append(f"video {i} {motion.flags[i]}")
    png = run.out / "camera_motion.png"
    atomic_write_image(png, contact_sheet(tiles, 4, labels))
    run.wrote("camera_motion", png)
