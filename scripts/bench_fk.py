"""Benchmark: forward kinematics on 112 frames x 31 joints (the golf clip's size).

Prints medians over repeats, for the vectorised FK and for a per-frame Python
loop baseline (the same maths frame by frame) measured in the same run.
``--json PATH`` writes the figures.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_util import median_time_s  # noqa: E402
from sportreg_paths import load_sportreg  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=112)
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--json", default=None, help="write figures to this JSON file")
    args = p.parse_args(argv)
    load_sportreg()
    from scipy.spatial.transform import Rotation

    from sportreg.core.synthetic.sample_motion import cmu_like_skeleton
    from sportreg.core.body.skeleton import PostureSequence, forward_kinematics

    sk = cmu_like_skeleton()
    rng = np.random.default_rng(0)
    q = Rotation.random(args.frames * sk.n_joints, random_state=1).as_quat(scalar_first=True)
    postures = PostureSequence(rng.normal(size=(args.frames, 3)), q.reshape(args.frames, sk.n_joints, 4))

    def per_frame_loop():
        return [forward_kinematics(sk, postures.select([f])) for f in range(postures.n_frames)]

    forward_kinematics(sk, postures)  # warm-up
    fk_s = median_time_s(lambda: forward_kinematics(sk, postures), args.repeats)
    loop_s = median_time_s(per_frame_loop, max(3, args.repeats // 10))
    figures = {
        "frames": args.frames,
        "joints": sk.n_joints,
        "fk_all_frames_ms": fk_s * 1e3,
        "fk_per_frame_us": fk_s / args.frames * 1e6,
        "baseline_frame_loop_ms": loop_s * 1e3,
        "speedup_vs_frame_loop": loop_s / fk_s,
    }
    print(f"FK {args.frames} frames x {sk.n_joints} joints: median {figures['fk_all_frames_ms']:.3f} ms "
          f"({figures['fk_per_frame_us']:.1f} us/frame); per-frame loop baseline "
          f"{figures['baseline_frame_loop_ms']:.2f} ms; speed-up x{figures['speedup_vs_frame_loop']:.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return figures


if __name__ == "__main__":
    main()
