"""The add-on's settings and state: one PropertyGroup at ``Scene.sportreg``.

Defaults of solver settings are read from the core parameter dataclasses, so that the UI and the batch agree.
"""

import bpy

from ..core.temporal.alignment import AlignmentParams
from ..core.job import RegistrationJob
from ..core.refinement.registration import RegistrationParams

_REG = RegistrationParams()
_JOB = RegistrationJob.__dataclass_fields__  # field defaults (a job needs paths to be built)


def _is_armature(_self, ob):
    return ob.type == "ARMATURE"


def _is_camera(_self, ob):
    return ob.type == "CAMERA"


def _move_matched_reference(self, _context):
    if self.matched_reference_armature is not None:
        self.matched_reference_armature.location.x = self.comparison_offset_m


def _recolour(_self, context):
    from .ui_results import colour_by_error
    colour_by_error(context.scene)


class SportregSceneProperties(bpy.types.PropertyGroup):
    # --- Set up: reference
    reference_path: bpy.props.StringProperty(
        name="Reference", subtype="FILE_PATH",
        description="The expert's reference motion file: BVH, FBX, glTF/GLB or .blend with an animated armature")
    bvh_scale_m_per_unit: bpy.props.FloatProperty(
        name="BVH Scale", default=0.0, min=0.0, soft_max=1.0, precision=5,
        description="Metres per BVH length unit; 0 guesses the unit from the skeleton's height")
    reference_armature: bpy.props.PointerProperty(
        name="Reference Armature", type=bpy.types.Object, poll=_is_armature,
        description="The armature holding the expert's reference motion (imported or picked in the scene)")
    reference_summary: bpy.props.StringProperty(
        name="Summary", description="What the last import found (frames, joints, frame rate in frames per "
                                    "second, metres per file unit)")
    # --- Set up: video and camera
    video_path: bpy.props.StringProperty(
        name="Video", subtype="FILE_PATH",
        description="The performer's video file; it becomes the camera background and sets the scene's frame "
                    "rate (frames per second) and frame range")
    video_summary: bpy.props.StringProperty(
        name="Video Summary", description="What the loaded video holds (frames, frame rate in frames per second, "
                                          "size in pixels)")
    camera_path: bpy.props.StringProperty(
        name="Camera File", subtype="FILE_PATH",
        description="A camera file: Qualisys .qca, or JSON/TOML with OpenCV K and distortion (pixels) and R, t "
                    "(metres), or a performer case's case.json")
    camera_id: bpy.props.StringProperty(
        name="Camera Id",
        description="Which camera of a multi-camera file (Qualisys serial, JSON/TOML key or name); empty when the "
                    "file holds one")
    camera_object: bpy.props.PointerProperty(
        name="Camera", type=bpy.types.Object, poll=_is_camera,
        description="The camera that filmed the performer; its lens in millimetres and the scene resolution in "
                    "pixels define the projection")
    camera_source: bpy.props.EnumProperty(
        name="Camera Source",
        items=(("FILE", "Camera File", "Run with the JSON camera file exactly as calibrated"),
               ("OBJECT", "Camera Object", "Run with the picked Blender camera (written to camera.json in the "
                                           "output folder)")),
        default="FILE",
        description="Which camera the registration uses: the calibration file or the Blender camera object")
    # --- Set up: the performer's body regions
    mask_source: bpy.props.EnumProperty(
        name="Body Regions",
        items=(("MASKS", "Masks File", "The performer's masks from a file (.npz or a folder of PNGs)"),
               ("SEGMENT", "Segment the Video", "The run segments the video itself (stationary camera)")),
        default="MASKS",
        description="Where stages 2-4 take the performer's silhouettes from: a masks file or the video segmented")
    clean_plate_path: bpy.props.StringProperty(
        name="Clean Plate", subtype="FILE_PATH",
        description="Optional image (or video) of the scene without people, from the same camera, used as the "
                    "background when the video is segmented")
    masks_path: bpy.props.StringProperty(
        name="Masks", subtype="FILE_PATH",
        description="The performer's silhouette per video frame: an .npz with 'silhouettes' (frames, rows, "
                    "columns in pixels) or a folder of PNG masks")
    truth_dir: bpy.props.StringProperty(
        name="Truth", subtype="DIR_PATH",
        description="Optional performer case folder with truth.npz; the run then reports errors against it in "
                    "frames and degrees")
    # --- Solver settings
    window_factor_k: bpy.props.FloatProperty(
        name="Window Factor k", default=AlignmentParams().k, min=0.1, soft_max=5.0,
        description="Stage 2 window factor k (a ratio, no unit): each video frame may match reference frames "
                    "within w = ceil(k L / L') frames")
    initial_yaw_deg: bpy.props.FloatProperty(
        name="Facing", default=0.0, soft_min=-180.0, soft_max=180.0,
        description="The performer's facing relative to the reference, in degrees about the vertical; "
                    "stage 2 searches 30 degrees either side")
    last_stage: bpy.props.EnumProperty(
        name="Last Stage",
        items=(("1", "Reference", "Stage 1 only: import the reference and project it through the camera"),
               ("2", "Timing", "Up to stage 2: temporal correspondence and rigid transform (seconds)"),
               ("4", "Postures", "All stages: posture candidates and refinement (seconds per video frame)")),
        default="4",
        description="The last stage that Run computes; later stages take longer (stage 3 costs seconds per "
                    "video frame)")
    max_video_frames: bpy.props.IntProperty(
        name="Max Video Frames", default=0, min=0,
        description="Use only the first N video frames for a quick preview (a count of frames); 0 uses all")
    n_candidates: bpy.props.IntProperty(
        name="Candidates", default=_REG.n_candidates, min=1, max=64,
        description="Posture candidates per video frame that stage 3 keeps for the refinement (a count)")
    smoothness_per_deg: bpy.props.FloatProperty(
        name="Smoothness", default=_REG.smoothness_per_deg, min=0.0, soft_max=1.0, precision=3,
        description="Stage 4 penalty per degree of change in posture error between consecutive video frames "
                    "(cost units per degree)")
    deviation_smoothing_frames: bpy.props.FloatProperty(
        name="Deviation Smoothing", default=_REG.deviation_smoothing_frames, min=0.0, soft_max=5.0, precision=2,
        description="Smooth the performer's deviation from the expert over video frames (Gaussian std, in video "
                    "frames) against per-frame estimation noise; 0 keeps each frame's chosen candidate as it is")
    body_model: bpy.props.EnumProperty(
        name="Body Model",
        items=(("mpfb2_solver", "MPFB2 Body", "The MakeHuman (MPFB2) body fitted to the reference skeleton and "
                                              "decimated to 3,500 triangles, the body the benchmarks measure"),
               ("mannequin", "Mannequin", "Capsules around the bones: coarser, for comparison")),
        default="mpfb2_solver",
        description="The body whose silhouette stages 2-4 compare with the performer's; the MPFB2 body needs a "
                    "CMU-named skeleton (others fall back to the mannequin with a warning)")
    save_blend: bpy.props.BoolProperty(
        name="Save result.blend", default=True,
        description="Also write result.blend (armatures, bodies, camera) into the output folder")
    comparison_video: bpy.props.BoolProperty(
        name="Comparison Video", default=True,
        description="Also write comparison.mp4: the video with the recovered skeleton coloured by error beside the "
                    "expert rendered from the same camera (about 0.15 seconds per video frame at 320x240)")
    phase_motion: bpy.props.EnumProperty(
        name="Motion",
        items=(("auto", "Auto", "Find out from the reference: golf, then pitch, else still poses"),
               ("golf", "Golf Swing", "Address, takeaway, top, downswing start, impact, finish"),
               ("pitch", "Pitch", "Set, leg lift, foot plant, release, follow-through"),
               ("generic", "Still Poses", "The poses where the body's speed is minimal")),
        default="auto", description="Which key events (phases) to find on the reference motion and mark in the video")
    handedness: bpy.props.EnumProperty(
        name="Handedness",
        items=(("auto", "Auto", "From the motion (a right-handed golfer's hands go to their right on the backswing)"),
               ("right", "Right", "Right-handed"), ("left", "Left", "Left-handed")),
        default="auto", description="The performer's handedness, which says which side leads")
    phase_frames: bpy.props.StringProperty(
        name="Phase Frames", default="",
        description="Event times you mark yourself, replacing the detected ones: NAME=FRAME pairs separated by "
                    "commas, frames of the reference motion (e.g. top=64, impact=80)")
    working_person_height_px: bpy.props.IntProperty(
        name="Working Height", default=_JOB["working_person_height_px"].default, min=0, soft_max=400, subtype="PIXEL",
        description="Stages 2-3 work on the person's box scaled so the person is this many pixels tall (never "
                    "enlarged); 0 works on the video as it is")
    camera_solve: bpy.props.BoolProperty(
        name="Solve Camera", default=True,
        description="With no camera file, solve the focal length, height and tilt of the camera from the video's "
                    "still frames and the reference; off, guess a 60 degree horizontal field of view")
    camera_fov_deg: bpy.props.FloatProperty(
        name="Field of View", default=0.0, min=0.0, max=169.0, precision=1,
        description="The video's horizontal field of view in degrees when you know it (with no camera file): the "
                    "camera solve's prior; 0 when unknown")
    output_dir: bpy.props.StringProperty(
        name="Output", subtype="DIR_PATH", default="//sportreg_results",
        description="Folder for the run's outputs (arrays, CSV of per-bone errors in degrees, report.json)")
    # --- Run state (written by the operators)
    job_status: bpy.props.StringProperty(
        name="Status", description="The last run's state and message, as shown in the panel")
    job_progress: bpy.props.FloatProperty(
        name="Progress", min=0.0, max=1.0, subtype="FACTOR",
        description="Fraction of the running job's steps that are done (0 to 1)")
    job_running: bpy.props.BoolProperty(
        name="Running", description="True while a registration job runs in the background")
    # --- Inspect
    results_dir: bpy.props.StringProperty(
        name="Results", subtype="DIR_PATH",
        description="Folder of a finished run (registration.npz, alignment.npz, reference.npz) to load; "
                    "empty uses the output folder")
    performer_armature: bpy.props.PointerProperty(
        name="Performer", type=bpy.types.Object, poll=_is_armature,
        description="The performer's recovered armature, keyed on video frames")
    matched_reference_armature: bpy.props.PointerProperty(
        name="Matched Reference", type=bpy.types.Object, poll=_is_armature,
        description="The reference posture matched to each video frame, placed by stage 2's rigid transform "
                    "and keyed on video frames")
    comparison_offset_m: bpy.props.FloatProperty(
        name="Offset", default=0.0, soft_min=-3.0, soft_max=3.0, unit="LENGTH", update=_move_matched_reference,
        description="Sideways distance in metres of the matched reference from the performer along world X; "
                    "0 shows it over the performer")
    error_scale_deg: bpy.props.FloatProperty(
        name="Colour Scale", default=20.0, min=0.1, soft_max=90.0, update=_recolour,
        description="Posture error in degrees that is coloured full red; green is 0 degrees")
    n_worst_frames: bpy.props.IntProperty(
        name="Worst Frames", default=5, min=1, max=50,
        description="How many of the worst video frames (highest posture error in degrees) the panel lists")
    results_summary: bpy.props.StringProperty(
        name="Results Summary", description="What the loaded results hold (video frames, mean posture error in "
                                            "degrees)")
