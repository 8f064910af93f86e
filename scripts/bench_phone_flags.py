"""Benchmark the masks' doubt flags on phone clips with truly bad frames (issue 21 item 3, ``flag_recall``).

Made as ``bench_phone_video.py`` makes its clips (CMU 64_04 on the full MPFB2 body, Workbench over the median of a
Pose2Sim lab video, a simulated handheld phone; the camera given is the first frame's), no plate given to the
product (``pipeline.run_job``, every default), each with one thing a segmentation without a plate gets wrong:

* ``second_person``: a second person (CMU 124_06's run-up on its own MPFB2 body, turned to run across the view)
  runs behind the athlete, 1.5 m farther from the camera, crossing the frame; the truth is the athlete's mask only;
* ``camouflage``: for ``CAMO_FRAMES`` the athlete's trousers (the silhouette below the projected hips) take the
  colour of the backdrop behind them (75 % plate, 25 % the render's own shading);
* ``shadow``: the athlete casts a soft shadow on the floor (the silhouette sheared and squashed from the feet,
  the backdrop darkened to 50 %) in every frame; it moves with the swing.

Figures per clip and in ``overall`` (every frame of every clip): ``n_bad_frames`` (true mask IoU < 0.8, in the
first frame's view), ``flag_recall`` (the share of those that the report's ``mask_quality`` flags),
``false_flag_rate`` (of the others), ``mask_iou_median``, ``posture_error_deg_no_plate`` (the product's posture
against the athlete's truth; in ``overall`` the clips' median); ``--set NAME=VALUE`` changes a ``SegmentationParams``
field of the product (``overall.segmentation_overrides``); ``<clip>_overlay.png`` in each clip's folder: frames in
the first frame's view cropped to the people, the truth's outline green, the product's mask red, a red bar over
flagged frames, the true IoU written.
"""

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import SHARED_DATA, load_sportreg  # noqa: E402

CLIPS = ("second_person", "camouflage", "shadow")
WALKER = SHARED_DATA / "cmu_misc" / "124_06_30fps.bvh"
WALKER_FRAMES = 60  # 124_06's first frame used: the run-up starts (about 3.4 m in 40 frames)
WALKER_BEHIND_M = 1.5  # the second person's path behind the athlete (farther from the camera)
CAMO_FRAMES = (12, 28)  # clip frames whose trousers match the backdrop
SIZE = (640, 360)


def walker_postures(walker_sk, walker, camera, target_m, n_frames):
    """The run-up turned so that it travels along the camera's horizontal image axis, its middle frame
    WALKER_BEHIND_M behind ``target_m``."""
    from scipy.spatial.transform import Rotation
    from sportreg.core.body.skeleton import PostureSequence
    post = walker.select(np.arange(WALKER_FRAMES, WALKER_FRAMES + n_frames))
    root = post.root_translation_m
    travel = root[-1, :2] - root[0, :2]
    view = target_m - camera.center_world_m
    view = view[:2] / np.linalg.norm(view[:2])
    across = np.array([view[1], -view[0]])  # horizontal, perpendicular to the view direction
    turn = Rotation.from_euler("z", np.arctan2(across[1], across[0]) - np.arctan2(travel[1], travel[0]))
    mid = root[n_frames // 2]
    anchor = np.array([*(target_m[:2] + WALKER_BEHIND_M * view), mid[2]])
    new_root = turn.apply(root - mid) + anchor
    rots = post.local_rotations_wxyz.copy()
    r0 = Rotation.from_quat(rots[:, 0][:, [1, 2, 3, 0]])
    rest = Rotation.from_quat(np.asarray(walker_sk.rest_rotations_wxyz[0])[[1, 2, 3, 0]])
    rots[:, 0] = (rest.inv() * turn * rest * r0).as_quat()[:, [3, 0, 1, 2]]  # world root = rest @ local
    return PostureSequence(new_root, rots, post.fps)


def shadow_mask(silhouette):
    """A floor shadow of ``silhouette``: sheared to the side and squashed below the feet, soft-edged (0..1)."""
    import cv2
    rows = np.nonzero(silhouette.any(axis=1))[0]
    if not len(rows):
        return np.zeros(silhouette.shape, np.float32)
    foot = float(rows.max())
    # row' = foot + 0.25 (foot - row), col' = col + 0.8 (foot - row): a light high in front, to one side
    a = np.array([[1.0, -0.8, 0.8 * foot], [0.0, -0.25, 1.25 * foot]])
    s = cv2.warpAffine(silhouette.astype(np.float32), a, silhouette.shape[::-1], flags=cv2.INTER_LINEAR)
    return cv2.GaussianBlur(s, (0, 0), 2.0)


def scene_frames(name, sk, body, truth, camera, plate, fps):
    """(frames (N, H, W, 3) uint8 BGR of the scene, the athlete's silhouettes (N, H, W) bool)."""
    from bench_real_pairs import body_for
    from sportreg.core.body.skeleton import forward_kinematics
    from sportreg.sportreg_addon.adapter import load_reference
    from sportreg.sportreg_addon.video import VideoParams, render_performer_video
    background = plate
    if name == "second_person":
        walker = load_reference(WALKER)
        x = forward_kinematics(sk, truth).joint_xyz_m
        target = np.array([*x[:, 0, :2].mean(axis=0), 0.5 * (x[..., 2].min() + x[..., 2].max())])
        post = walker_postures(walker.skeleton, walker.postures, camera, target, truth.n_frames)
        background = render_performer_video(walker.skeleton, body_for(walker.skeleton), post, camera, None,
                                            VideoParams(fps=fps), background=plate, keep_frames=True,
                                            rng=2).frames_bgr
    video = render_performer_video(sk, body, truth, camera, None, VideoParams(fps=fps), background=background,
                                   keep_frames=True, rng=0)
    frames, sil = video.frames_bgr.copy(), video.silhouettes
    if name == "camouflage":
        hips = forward_kinematics(sk, truth).joint_xyz_m[:, [sk.index("LeftUpLeg"), sk.index("RightUpLeg")]]
        hip_row = camera.project(hips)[0][..., 1].mean(axis=1)
        rows = np.arange(sil.shape[1])[:, None]
        for k in range(*CAMO_FRAMES):
            legs = sil[k] & (rows >= hip_row[k])
            frames[k][legs] = np.clip(0.75 * plate[legs] + 0.25 * frames[k][legs], 0, 255).astype(np.uint8)
    elif name == "shadow":
        for k in range(len(frames)):
            dark = (shadow_mask(sil[k]) * ~sil[k])[..., None]
            frames[k] = np.clip(frames[k] * (1.0 - 0.5 * dark), 0, 255).astype(np.uint8)
    return frames, sil


def make_flag_clip(name, sk, body, truth, work, fps):
    """video.mp4 and camera.json of one clip in ``work``; its truth (the athlete's masks in the first frame's view)
    and the scene seen from the first frame's view (for the overlays)."""
    import cv2
    from bench_phone_video import handheld_params, phone_camera
    from bench_real_pairs import plate_image
    from sportreg.core.synthetic.handheld import film, handheld_views, view_camera
    work.mkdir(parents=True, exist_ok=True)
    camera = phone_camera(sk, truth, SIZE)
    plate = plate_image(*SIZE)
    frames, sil = scene_frames(name, sk, body, truth, camera, plate, fps)
    views = handheld_views(truth.n_frames, SIZE, handheld_params(), rng=1)
    writer = cv2.VideoWriter(str(work / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), fps, SIZE)
    for frame, view in zip(frames, views):
        writer.write(film(frame, view))
    writer.release()
    (work / "camera.json").write_text(json.dumps(view_camera(camera, views[0]).to_dict()))
    ref_masks = np.array([film(s.astype(np.uint8), views[0], nearest=True) > 0 for s in sil])
    return ref_masks, np.array([film(f, views[0]) for f in frames])


def overlay_png(path, frames, truth, masks, flagged, iou, n=8):
    """``n`` frames (the worst IoU and evenly spread others): truth outline green, mask outline red, a red bar on
    top of flagged frames, the true IoU written."""
    import cv2
    worst = list(np.argsort(iou)[: n // 2])
    picks = sorted(set(worst) | set(np.linspace(0, len(iou) - 1, n - len(worst)).round().astype(int).tolist()))
    rows, cols = np.nonzero((truth | masks).any(axis=0))  # the people's box over the clip: the tiles' crop
    top, left = max(rows.min() - 12, 0), max(cols.min() - 12, 0)
    frames, truth, masks = (a[:, top:rows.max() + 12, left:cols.max() + 12] for a in (frames, truth, masks))
    tiles = []
    for k in picks:
        img = frames[k].copy()
        for m, colour in ((truth[k], (0, 255, 0)), (masks[k], (0, 0, 255))):
            contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(img, contours, -1, colour, 1)
        if flagged[k]:
            img[:8] = (0, 0, 255)
        cv2.putText(img, f"f{k} {iou[k]:.2f}", (4, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
        tiles.append(img)
    tiles += [np.zeros_like(tiles[0])] * (-len(tiles) % 4)  # the last row filled out
    rows = [cv2.hconcat(tiles[i:i + 4]) for i in range(0, len(tiles), 4)]
    cv2.imwrite(str(path), cv2.vconcat(rows))


def run_flag_clip(name, sk, body, truth, work, workers, segmentation=None):
    from bench_phone_video import GOLF, no_plate_figures
    ref_masks, first_view = make_flag_clip(name, sk, body, truth, work, truth.fps)
    fig = no_plate_figures(GOLF, work, ref_masks, workers, sk, truth, segmentation)
    out = work / "out_no_plate"
    if "mask_iou_no_plate_frames" in fig:
        report = json.loads((out / "report.json").read_text())
        quality = report.get("mask_quality") or {}
        iou = np.array(fig["mask_iou_no_plate_frames"])
        flagged = np.zeros(len(iou), bool)
        flagged[quality.get("flagged_frames", [])] = True
        bad = iou < 0.8
        fig.update(n_bad_frames=int(bad.sum()), mask_iou_median=float(np.median(iou)),
                   flag_recall=float((bad & flagged).sum() / bad.sum()) if bad.any() else None,
                   false_flag_rate=float((~bad & flagged).sum() / max((~bad).sum(), 1)),
                   mask_quality=quality, warnings=report.get("warnings", []))
        png = work / f"{name}_overlay.png"
        overlay_png(png, first_view, ref_masks, np.load(out / "masks.npz")["silhouettes"], flagged, iou)
        fig["overlay_png"] = str(png)
    return fig


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", default=None, help="write the figures there")
    p.add_argument("--clips", default=",".join(CLIPS), help=f"comma-separated, of {', '.join(CLIPS)}")
    p.add_argument("--work", default=None, help="folder for the clips' files (default: a temporary one)")
    p.add_argument("--workers", type=int, default=2, help="stage-3 processes")
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a SegmentationParams field for the product (value as JSON), e.g. prior_max_outside_fraction=0.1")
    args = p.parse_args(argv)
    from bench_phone_video import FRAMES, GOLF2
    work = Path(args.work or tempfile.mkdtemp(prefix="sportreg-flags-"))
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sportreg-blender-"))
    load_sportreg()
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    from bench_phone_video import GOLF
    from bench_real_pairs import body_for
    from sportreg.sportreg_addon.adapter import load_reference
    sk = load_reference(GOLF).skeleton
    truth = load_reference(GOLF2).postures.select(np.arange(FRAMES[0], FRAMES[1] + 1))
    body = body_for(sk)
    from sportreg.core.segmentation.params import SegmentationParams
    overrides = {}
    for pair in args.set or ():
        key, _, value = pair.partition("=")
        overrides[key] = json.loads(value)
    segmentation = SegmentationParams(**overrides)
    figures = {}
    for name in args.clips.split(","):
        if name not in CLIPS:
            raise SystemExit(f"--clips: unknown clip {name!r} (one of {', '.join(CLIPS)})")
        f = figures[name] = run_flag_clip(name, sk, body, truth, work / name, args.workers, segmentation)
        print(f"{name}: {f.get('no_plate_status')}; masks IoU median {f.get('mask_iou_median')}, "
              f"{f.get('n_bad_frames')} frames below 0.8, recall {f.get('flag_recall')}, false flags "
              f"{f.get('false_flag_rate')}; {f['no_plate_seconds']:.0f} s", flush=True)
    ran = [f for f in figures.values() if "n_bad_frames" in f]
    bad = sum(f["n_bad_frames"] for f in ran)
    good = sum(f["n_frames"] for f in ran) - bad
    figures["overall"] = {"size_px": list(SIZE), "n_frames": sum(f["n_frames"] for f in ran),
                              "n_bad_frames": bad,
                              "flag_recall": sum(f["n_bad_flagged"] for f in ran) / bad if bad else None,
                              "false_flag_rate": sum(f["n_good_flagged"] for f in ran) / good if good else None,
                              "mask_iou_median": (float(np.median(np.concatenate(
                                  [f["mask_iou_no_plate_frames"] for f in ran]))) if ran else None),
                          "posture_error_deg_no_plate_median": (float(np.median(
                              [f["posture_error_deg_no_plate"] for f in ran if "posture_error_deg_no_plate" in f]))
                              if any("posture_error_deg_no_plate" in f for f in ran) else None),
                          "segmentation_overrides": {k: str(v) for k, v in overrides.items()}}
    for key in ("n_bad_frames", "flag_recall", "false_flag_rate", "mask_iou_median"):  # a clip per column
        print(f"{key:>16}: " + "  ".join(f"{n} {_fmt(f.get(key))}" for n, f in figures.items()), flush=True)
    print("   posture (deg): " + "  ".join(f"{n} {_fmt(f.get('posture_error_deg_no_plate'))}" for n, f in figures.items()
                                       if n != "overall") + f"  overall (median) "
          f"{_fmt(figures['overall']['posture_error_deg_no_plate_median'])}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
        print(f"figures in {args.json}; clip files in {work}")
    return figures


def _fmt(v):
    return f"{v:.3f}" if isinstance(v, float) else str(v)


if __name__ == "__main__":
    main()
