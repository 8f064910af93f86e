"""The coaching view in Blender: the phases as timeline markers, the joint angles and the noise band as
animated custom properties (curves in the Graph Editor), in ``result.blend`` and in the UI's scene.

Video frame i is scene frame ``FIRST_FRAME + i``. On the performer armature:

* ``angle.<joint>.<angle>_deg`` (the performer), ``expert_angle.<...>`` (the matched expert),
  ``angle_difference.<...>`` (performer minus expert), keyed per video frame;
* per pose bone, the noise band of its error next to the error itself (``<error property>`` ->
  ``<error property without _deg>_band_deg``);
* ``sportreg_phase_names`` / ``sportreg_phase_frames``: the phases that reach the video (scene frames),
  which the Inspect panel lists.
"""

import numpy as np
from bpy_extras import anim_utils

from .adapter import FIRST_FRAME, key_custom_property

PHASE_NAMES_PROP = "sportreg_phase_names"
PHASE_FRAMES_PROP = "sportreg_phase_frames"
MARKERS_PROP = "sportreg_phase_markers"  # scene property: names of the markers this module added
ANGLE_PREFIX = {"performer": "angle.", "expert": "expert_angle.", "difference": "angle_difference."}
ANGLE_GROUP = "sportreg joint angles"


def phase_frames(events):
    """[(name, scene frame)] of the events that reach the video (``video_frame`` not null), in time order."""
    reached = [(str(e["name"]), FIRST_FRAME + int(e["video_frame"])) for e in events or ()
               if e.get("video_frame") is not None]
    return sorted(reached, key=lambda nf: nf[1])


def clear_phase_markers(scene):
    """Remove the markers an earlier call of :func:`add_phase_markers` put in ``scene``."""
    ours = set(scene.get(MARKERS_PROP, ()))
    for marker in [m for m in scene.timeline_markers if m.name in ours]:
        scene.timeline_markers.remove(marker)
    scene[MARKERS_PROP] = []


def add_phase_markers(scene, ob, events):
    """A timeline marker per phase at its video frame (replacing earlier ones), the list on ``ob``."""
    clear_phase_markers(scene)
    phases = phase_frames(events)
    for name, frame in phases:
        scene.timeline_markers.new(name, frame=frame)
    scene[MARKERS_PROP] = [name for name, _ in phases]
    ob[PHASE_NAMES_PROP] = [name for name, _ in phases]
    ob[PHASE_FRAMES_PROP] = [frame for _, frame in phases]
    return phases


def phases_of(ob):
    """[(name, scene frame)] stored on ``ob`` by :func:`add_phase_markers` (empty without)."""
    if ob is None or PHASE_NAMES_PROP not in ob:
        return []
    return list(zip(ob[PHASE_NAMES_PROP], (int(f) for f in ob[PHASE_FRAMES_PROP])))


def jump_to(op, scene, targets, index, what):
    """Operator body of the jump buttons: go to ``targets[index]`` = (scene frame, message); report it."""
    if not 0 <= index < len(targets):
        op.report({"ERROR"}, f"only {len(targets)} {what} in the results")
        return {"CANCELLED"}
    frame, message = targets[index]
    scene.frame_set(frame)
    op.report({"INFO"}, message)
    return {"FINISHED"}


def key_joint_angles(ob, joint_angles_deg):
    """``{"performer"|"expert"|"difference": {key: (n_video,) deg}}`` as custom properties keyed per frame."""
    for role, prefix in ANGLE_PREFIX.items():
        for key, values in sorted((joint_angles_deg or {}).get(role, {}).items()):
            prop = prefix + key
            ob[prop] = 0.0
            ob.id_properties_ui(prop).update(description=f"{key} of the {role} per video frame, degrees")
            key_custom_property(ob, f'["{prop}"]', values, ANGLE_GROUP, FIRST_FRAME)


def key_error_band(ob, skeleton, per_bone_band_deg, error_prop):
    """The noise band of each bone's error, keyed next to ``error_prop`` on the bones that carry it."""
    band = np.asarray(per_bone_band_deg, dtype=float)
    band_prop = error_prop.removesuffix("_deg") + "_band_deg"
    ad = ob.animation_data
    channelbag = anim_utils.action_ensure_channelbag_for_slot(ad.action, ad.action_slot)
    for j, name in enumerate(skeleton.joint_names):
        pb = ob.pose.bones[name]
        if error_prop not in pb or not np.isfinite(band[:, j]).any():
            continue
        error_fc = channelbag.fcurves.find(pb.path_from_id(f'["{error_prop}"]'))
        pb[band_prop] = 0.0
        key_custom_property(ob, pb.path_from_id(f'["{band_prop}"]'), band[:, j],
                            error_fc.group.name if error_fc is not None and error_fc.group else name, FIRST_FRAME)


def show_coaching(scene, ob, skeleton, error_prop, phase_events=None, joint_angles_deg=None,
                  per_bone_band_deg=None):
    """Markers, angle curves and the band for the performer armature ``ob`` (each part only when given)."""
    add_phase_markers(scene, ob, phase_events)
    if joint_angles_deg:
        key_joint_angles(ob, joint_angles_deg)
    if per_bone_band_deg is not None:
        key_error_band(ob, skeleton, per_bone_band_deg, error_prop)
