"""Armature <-> core Skeleton / PostureSequence, and keyframes from arrays.

Reading samples the *evaluated* pose (so constraints, drivers and any rotation
mode are honoured) and bakes the armature object's transform into the root.
Writing uses the 5.0 layered-action API (slot + channelbag) and ``foreach_set``.
"""

import bpy
import numpy as np
from bpy_extras import anim_utils
from mathutils import Matrix

from ...core.errors import InputFileError, ParameterError, SportregError
from ...core.body.rotations import quat_angle_rad, quat_make_continuous
from ...core.body.skeleton import (PostureSequence, forward_kinematics, local_rotations_from_world,
                              skeleton_from_rest_frames)


def _topological_bones(arm_data):
    """Bones of an armature ordered parents-first (stable within a depth)."""
    bones = list(arm_data.bones)
    depth = {}
    for b in bones:
        d, p = 0, b.parent
        while p is not None:
            d, p = d + 1, p.parent
        depth[b.name] = d
    roots = [b for b in bones if b.parent is None]
    if len(roots) != 1:
        raise SportregError(
            f"armature '{arm_data.name}' has {len(roots)} root bones ({', '.join(b.name for b in roots)}); "
            "sportreg needs exactly one root.")
    order = []
    stack = [roots[0]]
    while stack:
        b = stack.pop()
        order.append(b)
        stack.extend(reversed(list(b.children)))
    return order


def _object_rigid_and_scale(ob):
    mw = np.array(ob.matrix_world)
    lin = mw[:3, :3]
    scale = np.linalg.norm(lin, axis=0)
    if np.ptp(scale) > 1e-5 * scale.max():
        raise SportregError(f"armature '{ob.name}' has a non-uniform object scale {tuple(scale)}; apply it first.")
    return mw, float(scale[0])


def skeleton_from_armature(ob):
    """Core skeleton (world frame, metres) from an armature object's rest pose."""
    if ob is None or ob.type != "ARMATURE":
        raise ParameterError(f"`ob` must be an armature object, got {getattr(ob, 'type', None)!r}.")
    bones = _topological_bones(ob.data)
    index = {b.name: i for i, b in enumerate(bones)}
    mw, scale = _object_rigid_and_scale(ob)
    rot_obj = mw[:3, :3] / scale
    n = len(bones)
    rest_world_r = np.empty((n, 3, 3))
    rest_world_x = np.empty((n, 3))
    parents = np.full(n, -1)
    tails = np.zeros((n, 3))
    for i, b in enumerate(bones):
        ml = np.array(b.matrix_local)
        rest_world_r[i] = rot_obj @ ml[:3, :3]
        rest_world_x[i] = mw[:3, :3] @ ml[:3, 3] + mw[:3, 3]
        tails[i] = (0.0, b.length * scale, 0.0)
        if b.parent is not None:
            parents[i] = index[b.parent.name]
    return skeleton_from_rest_frames([b.name for b in bones], parents, rest_world_x, rest_world_r, tails)


def _action_frame_range(ob):
    ad = ob.animation_data
    if ad is None or ad.action is None:
        return None
    start, end = ad.action.frame_range
    return int(round(start)), int(round(end))


def postures_from_armature(ob, skeleton=None, frame_start=None, frame_end=None, source="armature"):
    """Sample the evaluated pose on every frame of the armature's action.

    ``source`` names the file or object in error messages.
    """
    if skeleton is None:
        skeleton = skeleton_from_armature(ob)
    rng = _action_frame_range(ob)
    if rng is None and (frame_start is None or frame_end is None):
        raise InputFileError(source, f"armature '{ob.name}' has no animation (no action assigned).")
    start = rng[0] if frame_start is None else int(frame_start)
    end = rng[1] if frame_end is None else int(frame_end)
    if end < start:
        raise ParameterError(f"`frame_end` ({end}) is before `frame_start` ({start}).")
    scene = bpy.context.scene
    names = skeleton.joint_names
    pbs = ob.pose.bones
    order = np.array([pbs.find(n) for n in names])
    if np.any(order < 0):
        raise ParameterError(f"armature '{ob.name}' does not match `skeleton` (bones differ).")
    mw, scale = _object_rigid_and_scale(ob)
    n_frames = end - start + 1
    buf = np.empty(len(pbs) * 16)
    world_r = np.empty((n_frames, len(names), 3, 3))
    root_x = np.empty((n_frames, 3))
    frame_before = scene.frame_current
    try:
        for k, f in enumerate(range(start, end + 1)):
            scene.frame_set(f)
            pbs.foreach_get("matrix", buf)
            mats = buf.reshape(-1, 4, 4).transpose(0, 2, 1)[order]  # foreach_get is column-major
            world_r[k] = np.einsum("ab,jbc->jac", mw[:3, :3] / scale, mats[:, :3, :3])
            root_x[k] = mw[:3, :3] @ mats[0, :3, 3] + mw[:3, 3]
    finally:
        scene.frame_set(frame_before)
    # Remove any residual scale (bones scaled in pose are not part of the model).
    u, _, vt = np.linalg.svd(world_r)
    world_r = u @ vt
    local = local_rotations_from_world(skeleton, world_r)
    fps = scene.render.fps / scene.render.fps_base
    return PostureSequence(root_x, quat_make_continuous(local, axis=0), fps=fps, start_frame=start)


def joint_heads_world(ob, frames, names):
    """(F, J, 3) world head positions of the bones ``names`` as Blender evaluates them (fractional frames
    are evaluated as subframes)."""
    scene = bpy.context.scene
    pbs = ob.pose.bones
    order = np.array([pbs.find(n) for n in names])
    if np.any(order < 0):
        missing = [n for n, i in zip(names, order) if i < 0]
        raise ParameterError(f"armature '{ob.name}' lacks bones {missing}.")
    mw = np.array(ob.matrix_world)
    out = np.empty((len(frames), len(pbs), 3))
    buf = np.empty(len(pbs) * 16)
    frame_before = scene.frame_current
    try:
        for k, f in enumerate(frames):
            whole = int(np.floor(f))
            scene.frame_set(whole, subframe=float(f) - whole)
            pbs.foreach_get("head", buf[: len(pbs) * 3])
            heads = buf[: len(pbs) * 3].reshape(-1, 3)
            out[k] = heads[order] @ mw[:3, :3].T + mw[:3, 3]
    finally:
        scene.frame_set(frame_before)
    return out


def armature_from_skeleton(skeleton, name="sportreg_armature", collection=None):
    """A new armature object (at the world origin) whose rest pose is ``skeleton``."""
    tails_local = skeleton.rest_tail_offsets_m
    lengths = np.linalg.norm(tails_local, axis=1)
    off_axis = np.linalg.norm(tails_local[:, [0, 2]], axis=1)
    if np.any(off_axis > 1e-6 * np.maximum(lengths, 1.0)) or np.any(tails_local[:, 1] <= 0):
        raise ParameterError("`skeleton`: Blender bones need their tail on the +Y axis of the joint frame.")
    rest = forward_kinematics(skeleton, skeleton.rest_posture(1))
    arm = bpy.data.armatures.new(name)
    ob = bpy.data.objects.new(name, arm)
    (collection or bpy.context.scene.collection).objects.link(ob)
    view_layer = bpy.context.view_layer
    prev_active = view_layer.objects.active
    view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        ebs = []
        for j, jn in enumerate(skeleton.joint_names):
            eb = arm.edit_bones.new(jn)
            eb.head = (0.0, 0.0, 0.0)
            eb.tail = (0.0, float(lengths[j]), 0.0)
            m = np.eye(4)
            m[:3, :3] = rest.rotation_matrices[0, j]
            m[:3, 3] = rest.joint_xyz_m[0, j]
            eb.matrix = Matrix(m.tolist())
            p = skeleton.parent_indices[j]
            if p >= 0:
                eb.parent = ebs[p]
                eb.use_connect = False
            ebs.append(eb)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        view_layer.objects.active = prev_active
    for pb in ob.pose.bones:
        pb.rotation_mode = "QUATERNION"
    return ob


def _check_same_rest(armature_skeleton, skeleton, name, tol_m=1e-4, tol_rad=1e-4):
    """Writing local rotations only reproduces ``skeleton`` if the armature's world rest pose is the same."""
    order = [armature_skeleton.index(n) for n in skeleton.joint_names]
    off = np.abs(armature_skeleton.rest_offsets_m[order][1:] - skeleton.rest_offsets_m[1:]).max(initial=0)
    root = np.abs(armature_skeleton.rest_offsets_m[order[0]] - skeleton.rest_offsets_m[0]).max()
    ang = quat_angle_rad(armature_skeleton.rest_rotations_wxyz[order], skeleton.rest_rotations_wxyz).max()
    if max(off, root) > tol_m or ang > tol_rad:
        raise ParameterError(
            f"armature '{name}' does not have the rest pose of `skeleton` in world space (offsets differ by "
            f"{max(off, root):.4g} m, rest frames by {np.degrees(ang):.3g} deg); build it with "
            "armature_from_skeleton or place it at the skeleton's frame.")


def write_postures(ob, skeleton, postures, action_name=None, frame_start=None):
    """Keyframe ``postures`` on ``ob`` (made by :func:`armature_from_skeleton` or matching it).

    One key per frame on every channel, linear interpolation between keys, so
    that the armature reproduces the arrays on integer frames.
    """
    if postures.n_joints != skeleton.n_joints:
        raise ParameterError("`postures` and `skeleton` have different joint counts.")
    bones = ob.data.bones
    missing = [n for n in skeleton.joint_names if n not in bones]
    if missing:
        raise ParameterError(f"armature '{ob.name}' lacks bones {missing}.")
    _check_same_rest(skeleton_from_armature(ob), skeleton, ob.name)
    start = postures.start_frame if frame_start is None else int(frame_start)
    frames = np.arange(start, start + postures.n_frames, dtype=float)
    mw, scale = _object_rigid_and_scale(ob)
    rest_root = np.array(bones[skeleton.joint_names[0]].matrix_local)
    # World root position -> armature space -> pose-bone location in the root's rest frame.
    root_arm = (postures.root_translation_m - mw[:3, 3]) @ mw[:3, :3] / scale ** 2
    location = (root_arm - rest_root[:3, 3]) @ rest_root[:3, :3]
    quats = quat_make_continuous(postures.local_rotations_wxyz, axis=0)

    ad = ob.animation_data or ob.animation_data_create()
    action = bpy.data.actions.new(action_name or f"{ob.name}_action")
    ad.action = action
    slot = action.slots.new(id_type="OBJECT", name=ob.name)
    ad.action_slot = slot
    channelbag = anim_utils.action_ensure_channelbag_for_slot(action, slot)

    def put(data_path, index, group, values):
        fc = channelbag.fcurves.new(data_path, index=index, group_name=group)
        fc.keyframe_points.add(len(frames))
        fc.keyframe_points.foreach_set("co", np.column_stack([frames, values]).ravel())
        fc.keyframe_points.foreach_set("interpolation", np.full(len(frames), 1, dtype=np.int32))  # LINEAR
        fc.update()

    for j, jn in enumerate(skeleton.joint_names):
        pb = ob.pose.bones[jn]
        pb.rotation_mode = "QUATERNION"
        path = pb.path_from_id("rotation_quaternion")
        for c in range(4):
            put(path, c, jn, quats[:, j, c])
    root_path = ob.pose.bones[skeleton.joint_names[0]].path_from_id("location")
    for c in range(3):
        put(root_path, c, skeleton.joint_names[0], location[:, c])
    return action


def key_custom_property(ob, data_path, values, group, frame_start):
    """Linear keys of ``values`` (one per frame from ``frame_start``; NaN frames get no key) on the animated
    custom property ``data_path`` of ``ob``'s active action (its slot's channelbag)."""
    ad = ob.animation_data
    channelbag = anim_utils.action_ensure_channelbag_for_slot(ad.action, ad.action_slot)
    values = np.asarray(values, dtype=float)
    frames = np.arange(frame_start, frame_start + len(values), dtype=float)
    ok = np.isfinite(values)
    fc = channelbag.fcurves.new(data_path, index=0, group_name=group)
    fc.keyframe_points.add(int(ok.sum()))
    fc.keyframe_points.foreach_set("co", np.column_stack([frames[ok], values[ok]]).ravel())
    fc.keyframe_points.foreach_set("interpolation", np.full(int(ok.sum()), 1, dtype=np.int32))  # LINEAR
    fc.update()
    return fc
