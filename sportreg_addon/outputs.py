"""What the user opens in Blender: ``result.blend`` and the ``comparison.fbx`` / ``.glb`` exports.

Everything is keyed on the video's timeline (video frame t' at scene frame t' + 1), at the video's
frame rate: the reference matched to each video frame (B_C(t') moved by T_t'), the performer's chosen
candidate, the other candidates (hidden), the video behind the camera, the posture error as animated
custom properties (Graph Editor) and bone colours by mean error; the phases as timeline markers, the joint
angles and the error's noise band as animated custom properties (``coaching``). Each character is one armature
(``reference_armature``, ``performer_armature``) and one skinned body mesh (``reference_body``,
``performer_body``, ``core.body.skinned``); what the reference's import added goes into the excluded collection
``sportreg_import``.
"""

import logging
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..core.io.atomic import atomic_output, commit_output
from ..core.imaging.plots import error_bgr
from .adapter import (FIRST_FRAME, armature_from_skeleton, camera_to_blender, export_armatures, key_custom_property,
                      set_scene_fps, set_video_background, skinned_body_object, write_postures)
from .coaching import show_coaching

log = logging.getLogger(__name__)


@dataclass
class ResultScene:
    """Inputs of the result scene; postures on video frames unless said otherwise."""

    skeleton: object
    body: object  # core.body.skinned.SkinnedBody for the reference and performer meshes (or None)
    reference_motion: object  # the reference as imported (its own frames and fps)
    matched_reference: object  # T_t'(B_C(t')) per video frame
    performer: object = None  # chosen candidate per video frame
    alternatives: list = None  # PostureSequence per extra candidate rank
    frame_error_deg: np.ndarray = None  # (n_video,) NaN where no result
    per_bone_error_deg: np.ndarray = None  # (n_video, J)
    camera: object = None
    video_path: str | None = None
    video_fps: float | None = None
    imported: tuple = ()  # objects and collections the reference's import added (ReferenceMotion.imported)
    phase_events: list | None = None  # report.json "phases" events: name, reference_frame, video_frame, source
    joint_angles_deg: dict | None = None  # {"performer"|"expert"|"difference": {key: (n_video,) deg}}
    per_bone_band_deg: np.ndarray | None = None  # (n_video, J) noise band of the per-bone error
    # Stage 2's performer size relative to the expert's: the postures on video frames stand where the expert's body
    # looks that size (along the camera ray); their armatures are scaled about the camera to stand where filmed.
    size_factor: float = 1.0


def _collection(name, parent):
    coll = bpy.data.collections.new(name)
    parent.children.link(coll)
    return coll


BODY_RGBA = {"reference": (0.55, 0.65, 0.8, 1.0), "performer": (0.9, 0.5, 0.15, 1.0)}
IMPORT_COLLECTION = "sportreg_import"
ERRORS_GROUP = "sportreg errors"


def _material(name, rgba):
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = rgba  # the viewport's Solid shading shows this colour
    bsdf = mat.node_tree.nodes.get("Principled BSDF") if mat.node_tree is not None else None
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = rgba  # what the FBX and glTF exporters read
    return mat


def _armature(rs, role, postures, collection, with_body):
    """``{role}_armature`` animated with ``postures``, with the skinned ``{role}_body`` when ``with_body``."""
    ob = armature_from_skeleton(rs.skeleton, name=f"{role}_armature", collection=collection)
    if with_body and rs.body is not None:
        body = skinned_body_object(rs.body, ob, f"{role}_body", collection=collection)
        body.data.materials.append(_material(f"{role}_body", BODY_RGBA.get(role, (0.7, 0.7, 0.7, 1.0))))
    write_postures(ob, rs.skeleton, postures, action_name=f"{role}_action", frame_start=FIRST_FRAME)
    return ob


def _tidy_import(imported, scene):
    """The reference's import leftovers (its armature, an importer's extra objects) out of sight, kept for reference:
    moved from wherever the importer put them into ``sportreg_import``, excluded from the view layer."""
    coll = bpy.data.collections.new(IMPORT_COLLECTION)
    scene.collection.children.link(coll)
    new_collections = {c for c in imported if isinstance(c, bpy.types.Collection)}
    for item in imported:
        if item in new_collections:
            parents = [c for c in (scene.collection, *bpy.data.collections) if item.name in c.children]
            if not any(p in new_collections for p in parents):  # nested ones come along with their parent
                for parent in parents:
                    parent.children.unlink(item)
                coll.children.link(item)
        elif not any(c in new_collections for c in item.users_collection):
            for owner in list(item.users_collection):
                owner.objects.unlink(item)
            coll.objects.link(item)
    for layer in scene.view_layers:
        layer.layer_collection.children[coll.name].exclude = True
    return coll


def _error_properties(ob, rs):
    ob["posture_error_deg"] = 0.0
    ob.id_properties_ui("posture_error_deg").update(description="d_B of this frame against the matched reference "
                                                                "frame, degrees")
    key_custom_property(ob, '["posture_error_deg"]', rs.frame_error_deg, ERRORS_GROUP, FIRST_FRAME)
    ok = np.isfinite(rs.per_bone_error_deg)
    counts = ok.sum(axis=0)
    mean = np.where(counts > 0, np.where(ok, rs.per_bone_error_deg, 0.0).sum(axis=0) / np.maximum(counts, 1), np.nan)
    colors = error_bgr(mean)[:, ::-1] / 255.0  # BGR -> RGB
    ob.data.show_bone_colors = True
    for j, name in enumerate(rs.skeleton.joint_names):
        column = rs.per_bone_error_deg[:, j]
        bone = ob.data.bones[name]
        bone.color.palette = "CUSTOM"
        bone.color.custom.normal = colors[j]
        bone.color.custom.select = np.minimum(colors[j] + 0.3, 1.0)
        bone.color.custom.active = np.minimum(colors[j] + 0.5, 1.0)
        if not np.isfinite(column).any():
            continue  # an unscored bone (too short, a finger)
        pb = ob.pose.bones[name]
        pb["error_deg"] = 0.0
        pb["mean_error_deg"] = float(mean[j])
        key_custom_property(ob, pb.path_from_id('["error_deg"]'), column, ERRORS_GROUP, FIRST_FRAME)


def build_result_scene(rs, scene=None):
    """Objects of the result in ``scene``; returns {role: object}."""
    scene = scene or bpy.context.scene
    n_video = rs.matched_reference.n_frames
    root = _collection("sportreg", scene.collection)
    objects = {}
    objects["reference"] = _armature(rs, "reference", rs.matched_reference, root, True)
    # The reference as recorded (its own frames), kept as an action to switch to in the Action editor.
    source = write_postures(objects["reference"], rs.skeleton, rs.reference_motion,
                            action_name="reference_recorded_motion")
    source.use_fake_user = True
    ad = objects["reference"].animation_data
    ad.action = bpy.data.actions["reference_action"]
    ad.action_slot = ad.action.slots[0]
    if rs.performer is not None:
        objects["performer"] = _armature(rs, "performer", rs.performer, root, True)
        _error_properties(objects["performer"], rs)
        show_coaching(scene, objects["performer"], rs.skeleton, "error_deg", rs.phase_events, rs.joint_angles_deg,
                      rs.per_bone_band_deg)
        alt = _collection("sportreg_candidates", root)
        for k, postures in enumerate(rs.alternatives or []):
            objects[f"candidate_{k + 2}"] = _armature(rs, f"candidate_{k + 2}", postures, alt, False)
        alt.hide_viewport = True
        alt.hide_render = True
    if rs.camera is not None and rs.size_factor != 1.0:
        centre = np.asarray(rs.camera.center_world_m)
        for ob in objects.values():
            ob.scale = (rs.size_factor,) * 3
            ob.location = tuple(centre * (1.0 - rs.size_factor))  # the camera's view of it unchanged
    if rs.camera is not None:
        cam_ob = bpy.data.objects.new("sportreg_camera", bpy.data.cameras.new("sportreg_camera"))
        root.objects.link(cam_ob)
        camera_to_blender(rs.camera, cam_ob, scene)
        scene.camera = cam_ob
        objects["camera"] = cam_ob
        if rs.video_path:
            set_video_background(cam_ob, bpy.data.movieclips.load(str(Path(rs.video_path).resolve())))
    if rs.imported:
        _tidy_import(rs.imported, scene)
    set_scene_fps(scene, rs.video_fps or rs.reference_motion.fps)
    scene.frame_start = FIRST_FRAME
    scene.frame_end = FIRST_FRAME + n_video - 1
    scene.frame_set(FIRST_FRAME)
    return objects


def save_blend(path):
    """Save the current file as a copy at ``path``, atomically."""
    tmp = atomic_output(path)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True)
    return commit_output(tmp, path)


def export_comparison(objects, path, n_video_frames):
    """Reference and performer armatures with their meshes, animated on the video timeline (FBX or GLB)."""
    obs = [objects[k] for k in ("reference", "performer") if k in objects]
    tmp = atomic_output(path)
    export_armatures(obs, tmp, FIRST_FRAME, FIRST_FRAME + n_video_frames - 1)
    return commit_output(tmp, path)
