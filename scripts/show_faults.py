"""Show the coaching faults (core/synthetic/faults.py) on the real CMU golf swing 63_01 and pitch 124_01.

Prints and writes (``--json``) the table of (fault, view) visibility in pixels at 160x120 (a fault is visible in a
view from 3 px), with each fault's window, contact drifts and limit excess; writes, for each golf fault, a PNG
contact sheet of the clean (grey) and faulty (orange) skeletons at the window's middle frame in the three
standard views, drawn at 2x the working resolution (``--out``).
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sportreg_paths import SHARED_DATA, load_sportreg  # noqa: E402

VISIBLE_PX = 3.0
SIZE = (160, 120)


def sheet(sk, clean, faulty, frame, views_big, label):
    from sportreg.core.body.skeleton import forward_kinematics
    from sportreg.core.imaging.overlay import contact_sheet, draw_skeleton
    tiles = []
    for cam in views_big.values():
        img = np.full((cam.height_px, cam.width_px, 3), 40, np.uint8)
        for motion, colour in ((clean, (170, 170, 170)), (faulty, (0, 140, 255))):
            x = forward_kinematics(sk, motion.select([frame])).joint_xyz_m[0]
            img = draw_skeleton(img, cam.project(x)[0], sk.parent_indices, color=colour)
        tiles.append(img)
    return contact_sheet(tiles, len(tiles), labels=[f"{label} {v}" for v in views_big])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, help="Where to write the table (JSON).")
    ap.add_argument("--out", default="/tmp/sportreg_faults", help="Folder for the golf faults' PNG contact sheets.")
    args = ap.parse_args(argv)
    load_sportreg()
    import cv2
    import bpy
    from sportreg.core.phases import detect_phases
    from sportreg.core.synthetic.faults import (GOLF_FAULTS, PITCH_FAULTS, apply_fault, fault_visibility_px,
                                                standard_views)
    from sportreg.sportreg_addon.adapter import load_reference
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for kind, path, faults in (("golf", SHARED_DATA / "cmu_golf" / "63_01_30fps.bvh", GOLF_FAULTS),
                               ("pitch", SHARED_DATA / "cmu_baseball" / "124_01_30fps.bvh", PITCH_FAULTS)):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        ref = load_reference(path)
        sk, clean = ref.skeleton, ref.postures
        phases = detect_phases(sk, clean, motion=kind)
        views = standard_views(sk, clean, phases.handedness, *SIZE)
        views_big = standard_views(sk, clean, phases.handedness, 2 * SIZE[0], 2 * SIZE[1])
        for fault in faults.values():
            amp = fault.amplitude_range_deg[1]
            faulty, info = apply_fault(sk, clean, fault, amp, phases)
            vis = {v: round(fault_visibility_px(sk, clean, faulty, cam), 2) for v, cam in views.items()}
            rows.append({"motion": kind, "fault": fault.name, "amplitude_deg": amp, "window": list(info.window),
                         "segments": list(info.segments), "compensating": list(info.compensating),
                         "max_hand_drift_m": round(info.max_hand_drift_m, 4),
                         "max_foot_drift_m": round(info.max_foot_drift_m, 4),
                         "limit_excess_deg": {k: round(v, 1) for k, v in info.limit_excess_deg.items()},
                         "visibility_px": vis, "visible": {v: px >= VISIBLE_PX for v, px in vis.items()}})
            print(f"{kind:5s} {fault.name:22s} {amp:4.0f} deg frames {info.window} "
                  + " ".join(f"{v} {px:5.1f}px" for v, px in vis.items())
                  + f"  hand {info.max_hand_drift_m * 100:.2f} cm foot {info.max_foot_drift_m * 100:.2f} cm"
                  + (f"  limits {rows[-1]['limit_excess_deg']}" if info.limit_excess_deg else ""))
            if kind == "golf":
                mid = (info.window[0] + info.window[1]) // 2
                png = out_dir / f"{fault.name}.png"
                cv2.imwrite(str(png), sheet(sk, clean, faulty, mid, views_big, f"{fault.name} f{mid}"))
    Path(args.json).write_text(json.dumps({"visible_from_px": VISIBLE_PX, "size_px": SIZE, "faults": rows},
                                          indent=1))
    print(f"wrote {args.json} and the contact sheets in {out_dir}")


if __name__ == "__main__":
    main()
