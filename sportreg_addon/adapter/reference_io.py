"""Import and export of reference motions with Blender's own importers/exporters.

Every failure names the file and the problem (``InputFileError``).
"""

import logging
from dataclasses import dataclass
from pathlib import Path

import bpy

from ...core.io.bvh_check import inspect_bvh
from ...core.errors import InputFileError, SkeletonMismatchError, SportregError
from ...core.body.skeleton import CMU_NAME_ALIASES, match_joint_names
from .armature import postures_from_armature, skeleton_from_armature

log = logging.getLogger(__name__)

SUPPORTED_SUFFIXES = (".bvh", ".fbx", ".glb", ".gltf", ".blend")


@dataclass(frozen=True)
class ReferenceMotion:
    """A reference motion in Blender and as core arrays."""

    armature: object  # bpy armature object
    skeleton: object  # core Skeleton
    postures: object  # core PostureSequence
    source_path: str
    scale_m_per_unit: float
    imported: tuple = ()  # every object and collection the import added (the armature among them)


def _new_objects(before):
    return [ob for ob in bpy.data.objects if ob.name not in before]


def _pick_armature(objects, path):
    arms = [ob for ob in objects if ob.type == "ARMATURE"]
    if not arms:
        kinds = sorted({ob.type for ob in objects}) or ["nothing"]
        raise InputFileError(path, f"holds no armature (found: {', '.join(kinds)}).")
    if len(arms) > 1:
        # Prefer the animated one with the most bones.
        arms.sort(key=lambda ob: (ob.animation_data is not None and ob.animation_data.action is not None,
                                  len(ob.data.bones)), reverse=True)
        log.info("%s: %d armatures, using '%s'", path, len(arms), arms[0].name)
    return arms[0]


def import_reference(path, bvh_scale_m_per_unit=None, armature_name=None):
    """Import a BVH, FBX, glTF/GLB or .blend reference; returns (armature object, metres per unit)."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "file not found.")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise InputFileError(path, f"unsupported reference format '{suffix}'; use one of "
                                   f"{', '.join(SUPPORTED_SUFFIXES)}.")
    scene = bpy.context.scene
    before = {ob.name for ob in bpy.data.objects}
    scale = 1.0
    try:
        if suffix == ".bvh":
            summary = inspect_bvh(path)
            scale = summary.guess_scale_m() if bvh_scale_m_per_unit is None else float(bvh_scale_m_per_unit)
            bpy.ops.import_anim.bvh(filepath=str(path), global_scale=scale, rotate_mode="NATIVE",
                                    update_scene_fps=True, update_scene_duration=True)
            scene.render.fps = int(round(summary.fps))
            scene.render.fps_base = 1.0
        elif suffix == ".fbx":
            bpy.ops.import_scene.fbx(filepath=str(path), anim_offset=0.0)
        elif suffix in (".glb", ".gltf"):
            bpy.ops.import_scene.gltf(filepath=str(path))
        else:
            with bpy.data.libraries.load(str(path), link=False) as (src, dst):
                dst.objects = list(src.objects)
            for ob in dst.objects:
                if ob is not None:
                    scene.collection.objects.link(ob)
    except SportregError:
        raise
    except (RuntimeError, ValueError, KeyError, IndexError, OSError) as exc:
        raise InputFileError(path, f"Blender could not import it: {str(exc).strip().splitlines()[-1]}") from exc
    new = _new_objects(before)
    if armature_name is not None:
        new = [ob for ob in new if ob.name == armature_name]
        if not new:
            raise InputFileError(path, f"no armature named '{armature_name}'.")
    return _pick_armature(new, path), scale


def load_reference(path, bvh_scale_m_per_unit=None, armature_name=None, required_joints=None,
                   joint_aliases=CMU_NAME_ALIASES):
    """Import a reference file and convert it to core arrays.

    ``required_joints``: joint names a body model needs; a skeleton lacking any of
    them is rejected with every missing name listed.
    """
    before = set(bpy.data.objects) | set(bpy.data.collections)
    ob, scale = import_reference(path, bvh_scale_m_per_unit, armature_name)
    imported = tuple(x for x in (*bpy.data.objects, *bpy.data.collections) if x not in before)
    skeleton = skeleton_from_armature(ob)
    if required_joints is not None:
        try:
            match_joint_names(skeleton, required_joints, joint_aliases)
        except SkeletonMismatchError as exc:
            raise SkeletonMismatchError(f"{path}: {exc}") from None
    postures = postures_from_armature(ob, skeleton, source=str(path))
    return ReferenceMotion(ob, skeleton, postures, str(path), scale, imported)


def export_reference(ob, path, frame_start, frame_end):
    """Export one armature (and its child meshes) with its animation to FBX or GLB."""
    return export_armatures([ob], path, frame_start, frame_end)


def export_armatures(obs, path, frame_start, frame_end):
    """Export armatures (and their child meshes), each with its active action, to FBX or GLB."""
    path = Path(path)
    suffix = path.suffix.lower()
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = int(frame_start), int(frame_end)
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    for ob in obs:
        ob.select_set(True)
        for child in ob.children:
            child.select_set(True)
    bpy.context.view_layer.objects.active = obs[0]
    path.parent.mkdir(parents=True, exist_ok=True)
    # Only the armature's active action: both exporters otherwise add every action whose
    # channel paths fit the armature (an imported source action often does), as extra takes.
    if suffix == ".fbx":
        bpy.ops.export_scene.fbx(filepath=str(path), use_selection=True, object_types={"ARMATURE", "MESH"},
                                 add_leaf_bones=False, bake_anim=True, bake_anim_simplify_factor=0.0,
                                 bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False)
    elif suffix == ".glb":
        # A skinned mesh parented to its armature becomes a child node, which the glTF validator warns about
        # (NODE_SKINNED_MESH_NON_ROOT); unparented for the export, the exporter finds the armature through the
        # Armature modifier and writes root skinned nodes. Blender's importer parents them again.
        skinned = [ch for ob in obs for ch in ob.children
                   if ch.type == "MESH" and any(m.type == "ARMATURE" and m.object == ob for m in ch.modifiers)]
        kept = [(ch, ch.parent, ch.matrix_parent_inverse.copy(), ch.matrix_basis.copy()) for ch in skinned]
        try:
            for ch, *_ in kept:
                world = ch.matrix_world.copy()
                ch.parent = None
                ch.matrix_world = world
            bpy.ops.export_scene.gltf(filepath=str(path), export_format="GLB", use_selection=True,
                                      export_animations=True, export_animation_mode="ACTIVE_ACTIONS",
                                      export_force_sampling=True)
        finally:
            for ch, parent, inverse, basis in kept:
                ch.parent = parent
                ch.matrix_parent_inverse = inverse
                ch.matrix_basis = basis
    else:
        raise InputFileError(path, f"cannot export '{suffix}'; use .fbx or .glb.")
    return path
