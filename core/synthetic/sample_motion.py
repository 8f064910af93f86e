"""A procedural CMU-named skeleton and golf-like swing: the embedded sample's reference.

The sample lets the main job run on a fresh machine without any external data.
Its motion is built from joint-limit components (see ``joint_limits``), so it is
within the default human limits by construction.
"""

import numpy as np

from ..body.joint_limits import cmu_default_limits, mirror_name
from ..body.skeleton import PostureSequence, skeleton_from_rest_points

# (name, parent, head xyz m, tail xyz m) for the left side and the centre line; T-pose, Z up,
# facing -Y, the body's left at +X, 1.75 m tall.
_CENTRE_AND_LEFT = (
    ("Hips", None, (0, 0, 0.95), (0, 0, 1.0)),
    ("LHipJoint", "Hips", (0, 0, 0.95), (0.09, 0, 0.90)),
    ("LeftUpLeg", "LHipJoint", (0.09, 0, 0.90), (0.09, 0, 0.48)),
    ("LeftLeg", "LeftUpLeg", (0.09, 0, 0.48), (0.09, 0.02, 0.07)),
    ("LeftFoot", "LeftLeg", (0.09, 0.02, 0.07), (0.09, -0.12, 0.02)),
    ("LeftToeBase", "LeftFoot", (0.09, -0.12, 0.02), (0.09, -0.18, 0.02)),
    ("LowerBack", "Hips", (0, 0, 0.95), (0, 0, 1.10)),
    ("Spine", "LowerBack", (0, 0, 1.10), (0, 0, 1.25)),
    ("Spine1", "Spine", (0, 0, 1.25), (0, 0, 1.40)),
    ("Neck", "Spine1", (0, 0, 1.40), (0, 0, 1.50)),
    ("Neck1", "Neck", (0, 0, 1.50), (0, 0, 1.57)),
    ("Head", "Neck1", (0, 0, 1.57), (0, 0, 1.75)),
    ("LeftShoulder", "Spine1", (0, 0, 1.40), (0.18, 0, 1.42)),
    ("LeftArm", "LeftShoulder", (0.18, 0, 1.42), (0.46, 0, 1.42)),
    ("LeftForeArm", "LeftArm", (0.46, 0, 1.42), (0.72, 0, 1.42)),
    ("LeftHand", "LeftForeArm", (0.72, 0, 1.42), (0.80, 0, 1.42)),
    ("LeftFingerBase", "LeftHand", (0.80, 0, 1.42), (0.85, 0, 1.42)),
    ("LeftHandIndex1", "LeftFingerBase", (0.85, 0, 1.42), (0.89, 0, 1.42)),
    ("LThumb", "LeftHand", (0.80, 0, 1.42), (0.83, -0.03, 1.42)),
)


def _mirror(name):
    return None if name is None else (mirror_name(name) or name)


def cmu_like_skeleton():
    """31 joints with the CMU mocap names and hierarchy (same order as the CMU BVH files)."""
    rows = list(_CENTRE_AND_LEFT)
    by_name = {r[0]: r for r in rows}
    order = ["Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
             "RHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
             "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
             "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb",
             "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightFingerBase", "RightHandIndex1",
             "RThumb"]
    table = {}
    for name in order:
        if name in by_name:
            table[name] = by_name[name]
        else:
            src = by_name[_mirror(name)]
            flip = np.array([-1.0, 1.0, 1.0])
            table[name] = (name, _mirror(src[1]), tuple(np.array(src[2]) * flip), tuple(np.array(src[3]) * flip))
    parents = [-1 if table[n][1] is None else order.index(table[n][1]) for n in order]
    heads = [table[n][2] for n in order]
    tails = [table[n][3] for n in order]
    return skeleton_from_rest_points(order, parents, heads, tails)


def procedural_swing(skeleton, n_frames=60, fps=30.0):
    """A golf-like swing: address, backswing to ~frame 0.55 n, downswing, finish. Deterministic."""
    limits = cmu_default_limits(skeleton)
    t = np.linspace(0.0, 1.0, n_frames)
    # Backswing rises to 1, downswing passes 0 at impact (~0.75) and goes to -0.8 at the finish.
    phase = np.where(t < 0.55, np.sin(np.pi / 2 * t / 0.55) ** 2,
                     np.cos(np.pi * (t - 0.55) / 0.45 * 0.8) * 0.9 + 0.1 * np.cos(np.pi * (t - 0.55) / 0.45))
    back = np.clip(phase, 0.0, None)  # 0 at address, 1 at the top
    through = np.clip(-phase, 0.0, None)  # 0 at impact, 0.8 at the finish
    comps = np.zeros((n_frames, skeleton.n_joints, 3))

    def put(joint, comp, address, top, finish):
        comps[:, skeleton.index(joint), comp] = address + (top - address) * back + (finish - address) * through

    for leg in ("LeftUpLeg", "RightUpLeg"):
        put(leg, 0, -25.0, -25.0, -10.0)  # hips flexed at address, standing up at the finish
    for knee in ("LeftLeg", "RightLeg"):
        put(knee, 0, 20.0, 25.0, 15.0)
    for seg in ("LowerBack", "Spine", "Spine1"):
        put(seg, 0, 8.0, 8.0, 2.0)  # trunk bent forwards
        put(seg, 1, 0.0, -14.0, 14.0)  # trunk turns away, then through to face the target
    put("Neck", 1, 0.0, 12.0, -10.0)  # head stays on the ball
    # Arms hang together in front at address, go up over the right shoulder, finish over the left.
    put("LeftArm", 0, -95.0, 60.0, -20.0)
    put("LeftArm", 2, 50.0, 100.0, 10.0)
    put("RightArm", 0, 95.0, -45.0, -40.0)
    put("RightArm", 2, 50.0, 15.0, 110.0)
    put("RightForeArm", 2, 5.0, 80.0, 20.0)
    put("LeftForeArm", 2, 5.0, 5.0, 70.0)
    comps = np.clip(comps, limits.lower_deg, limits.upper_deg)
    local = limits.from_components_deg(comps)
    root = np.tile(skeleton.rest_offsets_m[0] - [0, 0, 0.06], (n_frames, 1))
    root[:, 0] += 0.03 * phase
    return PostureSequence(root, local, fps=fps, start_frame=1)
