"""A finished run's results in the scene, for inspection.

From the pipeline's output folder (``reference.npz``, ``alignment.npz``, ``registration.npz``):
the performer's recovered armature and the matched reference B_C(t') placed by stage 2's
T_t' (both with the mannequin body, keyed on video frames: video frame i is scene frame
``FIRST_FRAME + i``), the posture error eps_t' and each bone's error as animated custom
properties (Graph Editor curves), bones and body parts coloured by the current frame's error,
the worst frames, and switching a frame's posture between its stage-3 candidates; the phases as timeline
markers and the error's noise band (``coaching``, from report.json and registration.npz when the run wrote them).
"""

import json
import logging
from pathlib import Path

import bpy
import numpy as np
from bpy_extras import anim_utils

from ..core.temporal.alignment import transformed_postures
from ..core.body.joint_angles import compare_joint_angles
from ..core.body.model import mannequin
from ..core.errors import InputFileError
from ..core.body.posture_error import posture_error_deg
from ..core.body.skeleton import PostureSequence, Skeleton
from .adapter import FIRST_FRAME, armature_from_skeleton, body_objects, write_postures
from .coaching import clear_phase_markers, show_coaching

log = logging.getLogger(__name__)

COLLECTION = "sportreg_results"
FRAME_ERROR_PROP = "sportreg_posture_error_deg"  # object custom property, keyed per video frame
BONE_ERROR_PROP = "sportreg_error_deg"  # pose-bone custom property, keyed per video frame
ERRORS_PROP = "sportreg_per_bone_error_deg"  # flat (F * J) array on the performer object, NaN: not scored
REFERENCE_COLOUR = (0.35, 0.55, 0.9, 1.0)
UNSCORED_COLOUR = (0.6, 0.6, 0.6, 1.0)
CANDIDATE_KEYS = ("candidate_root_translation_m", "candidate_local_rotations_wxyz")


def _load(folder, name, keys):
    path = Path(folder) / name
    if not path.is_file():
        raise InputFileError(path, "not found: run the registration (all stages) into this folder first.")
    data = np.load(path)
    missing = [k for k in keys if k not in data]
    if missing:
        raise InputFileError(path, f"lacks {', '.join(missing)}.")
    return data


class LoadedResults:
    """The arrays of one output folder, as core objects."""

    def __init__(self, folder):
        self.folder = Path(folder)
        ref = _load(folder, "reference.npz", ("joint_names", "parent_indices", "rest_offsets_m",
                                              "rest_rotations_wxyz", "rest_tail_offsets_m", "root_translation_m",
                                              "local_rotations_wxyz", "fps"))
        ali = _load(folder, "alignment.npz", ("correspondence", "yaw_deg", "translation_m", "pivot_m"))
        reg = _load(folder, "registration.npz", ("correspondence", "chosen_candidate", "frame_error_deg",
                                                 "per_bone_error_deg", "performer_root_translation_m",
                                                 "performer_local_rotations_wxyz"))
        self.skeleton = Skeleton(tuple(str(n) for n in ref["joint_names"]), ref["parent_indices"],
                                 ref["rest_offsets_m"], ref["rest_rotations_wxyz"], ref["rest_tail_offsets_m"])
        fps = float(ref["fps"])
        self.reference = PostureSequence(ref["root_translation_m"], ref["local_rotations_wxyz"], fps)
        self.correspondence = np.asarray(reg["correspondence"], dtype=int)
        self.chosen = np.asarray(reg["chosen_candidate"], dtype=int)
        self.frame_error_deg = np.asarray(reg["frame_error_deg"], dtype=float)
        self.per_bone_error_deg = np.asarray(reg["per_bone_error_deg"], dtype=float)
        self.performer = PostureSequence(reg["performer_root_translation_m"], reg["performer_local_rotations_wxyz"],
                                         fps)
        # T_t' of stage 2 applied to the reference frames that stage 4 matched.
        n = len(self.correspondence)
        self.matched_reference = transformed_postures(self.skeleton, self.reference, self.correspondence,
                                                      np.asarray(ali["yaw_deg"])[:n],
                                                      np.asarray(ali["translation_m"])[:n], np.asarray(ali["pivot_m"]))
        # The coaching view's inputs, where the run wrote them (runs of older versions did not).
        self.per_bone_band_deg = np.asarray(reg["per_bone_band_deg"], float) if "per_bone_band_deg" in reg else None
        report = self.folder / "report.json"
        try:
            self.phase_events = (json.loads(report.read_text()).get("phases") or {}).get("events")
        except (OSError, ValueError):
            self.phase_events = None  # no report (results copied without it): no phase markers
        self.joint_angles_deg = None
        if "LeftUpLeg" in self.skeleton.joint_names:  # the anatomical angles need a CMU-named skeleton
            measured = np.ones(n, bool)
            if "registered_frames" in reg:
                measured[:] = False
                measured[np.asarray(reg["registered_frames"], int)] = True
            self.joint_angles_deg = compare_joint_angles(self.skeleton, self.performer, self.matched_reference,
                                                         measured)
        self.candidates = None
        if all(k in reg for k in CANDIDATE_KEYS):  # (F, L, 3) and (F, L, J, 4), NaN where a frame has fewer
            self.candidates = (np.asarray(reg[CANDIDATE_KEYS[0]]), np.asarray(reg[CANDIDATE_KEYS[1]]))

    @property
    def n_video_frames(self):
        return len(self.correspondence)


def error_colour(error_deg, scale_deg):
    """RGBA from green (0 deg) through yellow to red (``scale_deg`` and above); grey for NaN."""
    if not np.isfinite(error_deg):
        return UNSCORED_COLOUR
    u = float(np.clip(error_deg / scale_deg, 0.0, 1.0))
    return (min(1.0, 2.0 * u), min(1.0, 2.0 * (1.0 - u)), 0.0, 1.0)


def _results_collection(scene):
    coll = bpy.data.collections.get(COLLECTION)
    if coll is None:
        coll = bpy.data.collections.new(COLLECTION)
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def clear_results(scene):
    """Remove previously loaded results (the collection's objects, their data and actions)."""
    clear_phase_markers(scene)
    coll = bpy.data.collections.get(COLLECTION)
    if coll is None:
        return
    for ob in list(coll.objects):
        data, action = ob.data, ob.animation_data.action if ob.animation_data else None
        bpy.data.objects.remove(ob)
        if data is not None and data.users == 0:
            (bpy.data.armatures if isinstance(data, bpy.types.Armature) else bpy.data.meshes).remove(data)
        if action is not None and action.users == 0:
            bpy.data.actions.remove(action)
    bpy.data.collections.remove(coll)


def _key_values(ob, data_path, values, group):
    """One linear key per video frame on ``data_path`` in ``ob``'s active action (its slot's channelbag)."""
    ad = ob.animation_data
    channelbag = anim_utils.action_ensure_channelbag_for_slot(ad.action, ad.action_slot)
    frames = FIRST_FRAME + np.arange(len(values), dtype=float)
    fc = channelbag.fcurves.new(data_path, index=0, group_name=group)
    fc.keyframe_points.add(len(values))
    fc.keyframe_points.foreach_set("co", np.column_stack([frames, values]).ravel())
    fc.keyframe_points.foreach_set("interpolation", np.full(len(values), 1, dtype=np.int32))  # LINEAR
    fc.update()


def _store_errors(perf_ob, skeleton, frame_error_deg, per_bone_error_deg):
    perf_ob[FRAME_ERROR_PROP] = float(frame_error_deg[0])
    perf_ob.id_properties_ui(FRAME_ERROR_PROP).update(description="Posture error d_B of this video frame, degrees",
                                                      min=0.0)
    perf_ob[ERRORS_PROP] = np.nan_to_num(per_bone_error_deg, nan=-1.0).ravel().tolist()
    _key_values(perf_ob, f'["{FRAME_ERROR_PROP}"]', frame_error_deg, "sportreg errors")
    for j, name in enumerate(skeleton.joint_names):
        col = per_bone_error_deg[:, j]
        if not np.isfinite(col).any():
            continue
        pb = perf_ob.pose.bones[name]
        pb[BONE_ERROR_PROP] = float(np.nan_to_num(col[0]))
        _key_values(perf_ob, pb.path_from_id(f'["{BONE_ERROR_PROP}"]'), np.nan_to_num(col), name)


def load_results(scene, folder, offset_m=0.0):
    """Put the results of ``folder`` in the scene; returns (LoadedResults, performer, matched reference)."""
    res = LoadedResults(folder)
    clear_results(scene)
    coll = _results_collection(scene)
    body = mannequin(res.skeleton)
    perf_ob = armature_from_skeleton(res.skeleton, name="sportreg_performer", collection=coll)
    body_objects(body, res.skeleton, perf_ob, collection=coll, name_prefix="performer_body")
    write_postures(perf_ob, res.skeleton, res.performer, frame_start=FIRST_FRAME)
    ref_ob = armature_from_skeleton(res.skeleton, name="sportreg_matched_reference", collection=coll)
    for part in body_objects(body, res.skeleton, ref_ob, collection=coll, name_prefix="reference_body"):
        part.color = REFERENCE_COLOUR
    write_postures(ref_ob, res.skeleton, res.matched_reference, frame_start=FIRST_FRAME)
    ref_ob.location.x = offset_m
    ref_ob["sportreg_correspondence"] = res.correspondence.tolist()
    perf_ob["sportreg_results_dir"] = str(res.folder)
    perf_ob["sportreg_chosen_candidate"] = res.chosen.tolist()
    perf_ob["sportreg_n_candidates"] = ([0] * res.n_video_frames if res.candidates is None else
                                        np.isfinite(res.candidates[0][:, :, 0]).sum(axis=1).tolist())
    _store_errors(perf_ob, res.skeleton, res.frame_error_deg, res.per_bone_error_deg)
    show_coaching(scene, perf_ob, res.skeleton, BONE_ERROR_PROP, res.phase_events, res.joint_angles_deg,
                  res.per_bone_band_deg)
    scene.frame_start = FIRST_FRAME
    scene.frame_end = max(scene.frame_end, FIRST_FRAME + res.n_video_frames - 1)
    colour_by_error(scene)
    return res, perf_ob, ref_ob


def video_frame_index(perf_ob, frame):
    """Video frame index of scene frame ``frame`` (clamped to the results), or None without results."""
    if perf_ob is None or ERRORS_PROP not in perf_ob:
        return None
    n = len(perf_ob["sportreg_chosen_candidate"])
    return int(np.clip(frame - FIRST_FRAME, 0, n - 1))


def frame_errors(perf_ob, frame):
    """(posture error deg, {bone: error deg}) of the video frame at scene frame ``frame``."""
    i = video_frame_index(perf_ob, frame)
    if i is None:
        return None, {}
    names = [pb.name for pb in perf_ob.pose.bones]
    per_bone = np.asarray(perf_ob[ERRORS_PROP], dtype=float).reshape(-1, len(names))[i]
    bones = {n: float(e) for n, e in zip(names, per_bone) if e >= 0}
    fc = _fcurve(perf_ob, f'["{FRAME_ERROR_PROP}"]')
    mean = fc.keyframe_points[i].co[1] if fc is not None else float(np.mean(list(bones.values())))
    return float(mean), bones


def _fcurve(ob, data_path, index=0):
    ad = ob.animation_data
    if ad is None or ad.action is None:
        return None
    channelbag = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
    return None if channelbag is None else channelbag.fcurves.find(data_path, index=index)


def colour_by_error(scene):
    """Colour the performer's bones and body parts by the current frame's per-bone error."""
    props = scene.sportreg
    perf_ob = props.performer_armature
    if perf_ob is None or ERRORS_PROP not in perf_ob:
        return
    _, bones = frame_errors(perf_ob, scene.frame_current)
    for pb in perf_ob.pose.bones:
        rgba = error_colour(bones.get(pb.name, np.nan), props.error_scale_deg)
        pb.color.palette = "CUSTOM"
        pb.color.custom.normal = rgba[:3]
        pb.color.custom.select = tuple(min(1.0, c + 0.3) for c in rgba[:3])
        pb.color.custom.active = (1.0, 1.0, 1.0)
    for child in perf_ob.children:  # body parts, parented to their joint's bone
        if child.parent_type == "BONE":
            child.color = error_colour(bones.get(child.parent_bone, np.nan), props.error_scale_deg)


def worst_frames(perf_ob, count):
    """[(scene frame, posture error deg)] of the ``count`` worst video frames, worst first."""
    fc = _fcurve(perf_ob, f'["{FRAME_ERROR_PROP}"]') if perf_ob is not None else None
    if fc is None:
        return []
    values = np.array([kp.co[1] for kp in fc.keyframe_points])
    order = np.argsort(-values, kind="stable")[:count]
    return [(FIRST_FRAME + int(i), float(values[i])) for i in order]


def n_candidates(perf_ob, frame):
    """How many stage-3 candidates the video frame at ``frame`` has (0: the results hold none)."""
    i = video_frame_index(perf_ob, frame)
    return 0 if i is None else int(perf_ob["sportreg_n_candidates"][i])


def set_candidate(scene, perf_ob, frame, candidate):
    """Show candidate ``candidate`` of the video frame at ``frame``: its keys and its errors are replaced.

    The refinement's own choice shows the run's performer posture for the frame (after the deviation
    smoothing, when the run smoothed), any other candidate its stage-3 posture as it is. Only the display
    changes; the run's outputs on disk stay as the refinement chose.
    """
    res = LoadedResults(perf_ob["sportreg_results_dir"])
    i = video_frame_index(perf_ob, frame)
    if res.candidates is None:
        raise InputFileError(res.folder / "registration.npz", "holds no candidate postures.")
    roots, rots = res.candidates
    if not 0 <= candidate < np.isfinite(roots[i, :, 0]).sum():
        raise InputFileError(res.folder / "registration.npz",
                             f"video frame {i} has no candidate {candidate} ({np.isfinite(roots[i, :, 0]).sum()}).")
    cand = (res.performer.select([i]) if candidate == res.chosen[i] else
            PostureSequence(roots[i, candidate][None], rots[i, candidate][None], res.reference.fps))
    err = posture_error_deg(res.skeleton, res.reference.select(res.correspondence[i:i + 1]), cand)
    # Same keys as write_postures: root location in the root's rest frame, local quaternions.
    skel = res.skeleton
    touched = []
    rest_root = np.array(perf_ob.data.bones[skel.joint_names[0]].matrix_local)
    mw = np.array(perf_ob.matrix_world)
    root_arm = (cand.root_translation_m[0] - mw[:3, 3]) @ mw[:3, :3]
    location = (root_arm - rest_root[:3, 3]) @ rest_root[:3, :3]
    for j, name in enumerate(skel.joint_names):
        path = perf_ob.pose.bones[name].path_from_id("rotation_quaternion")
        q = cand.local_rotations_wxyz[0, j]
        curves = [_fcurve(perf_ob, path, c) for c in range(4)]
        touched += curves
        keys = [fc.keyframe_points[i] for fc in curves]
        if np.dot(q, [k.co[1] for k in keys]) < 0:
            q = -q  # keep the sign of the neighbouring keys (no flip in interpolation)
        for k, v in zip(keys, q):
            k.co[1] = float(v)
        pb = perf_ob.pose.bones[name]
        err_fc = _fcurve(perf_ob, pb.path_from_id(f'["{BONE_ERROR_PROP}"]')) if BONE_ERROR_PROP in pb else None
        if err_fc is not None:
            err_fc.keyframe_points[i].co[1] = float(np.nan_to_num(err.per_bone_deg[0, j]))
            touched.append(err_fc)
    root_path = perf_ob.pose.bones[skel.joint_names[0]].path_from_id("location")
    for c in range(3):
        fc = _fcurve(perf_ob, root_path, c)
        fc.keyframe_points[i].co[1] = float(location[c])
        touched.append(fc)
    fc = _fcurve(perf_ob, f'["{FRAME_ERROR_PROP}"]')
    fc.keyframe_points[i].co[1] = float(err.mean_deg[0])
    for fc in touched + [fc]:
        fc.update()
    flat = np.asarray(perf_ob[ERRORS_PROP], dtype=float).reshape(res.n_video_frames, skel.n_joints)
    flat[i] = np.where(np.isfinite(err.per_bone_deg[0]) & (flat[i] >= 0), err.per_bone_deg[0], -1.0)
    perf_ob[ERRORS_PROP] = flat.ravel().tolist()
    chosen = list(perf_ob["sportreg_chosen_candidate"])
    chosen[i] = int(candidate)
    perf_ob["sportreg_chosen_candidate"] = chosen
    scene.frame_set(frame)
    colour_by_error(scene)
    return float(err.mean_deg[0])


@bpy.app.handlers.persistent  # kept when another .blend is opened
def on_frame_change(scene, _depsgraph=None):
    """frame_change_post handler: recolour the performer for the new frame."""
    if getattr(scene, "sportreg", None) is not None:
        colour_by_error(scene)
