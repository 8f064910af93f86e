"""What a coach gets from a run (pipeline helpers): the phases mapped onto the video, joint angles in anatomical
terms, the per-phase differences, and the noise band's calibration against a truth.

Files: ``joint_angles.csv`` (per video frame: performer, matched expert, difference), ``phase_differences.csv``
and ``phase_table.png``; report.json sections "phases" and "phase_differences" (docs/outputs.md). ``run`` is the
pipeline's run state (``out``, ``wrote``, ``report``, ``warn``, ``job``, ``result``); per-frame arrays cover all
video frames (``valid``: the registered ones).
"""

import numpy as np

from ..core.body.joint_angles import compare_joint_angles
from ..core.errors import ParameterError
from ..core.imaging.phase_table import phase_table
from ..core.io.atomic import atomic_write_image, atomic_write_text
from ..core.io.report import per_frame_csv, table_csv
from ..core.phase_mapping import map_events, phase_differences, phases_section
from ..core.phases import detect_phases
from ..core.refinement.noise_band import band_coverage, within_noise
from ..core.status import PhaseStatus

CSV_FIELDS = ("phase", "reference_frame", "video_frame", "kind", "name", "value_deg", "window_mean_deg",
              "band_deg", "within_noise", "performer_deg", "expert_deg")


def check_phase_settings(settings, reference_path, n_ref_frames):
    """The user's event frames lie on the reference: checked when it is read, not after stage 3."""
    for name, frame in settings.event_frames.items():
        if not frame <= n_ref_frames - 1:
            raise ParameterError(f"`phases.event_frames.{name}` = {frame} is beyond the reference "
                                 f"{reference_path} (frames 0..{n_ref_frames - 1}).")


def coach_outputs(run, ref, reg, matched, valid):
    """Phases, joint angles and the per-phase differences of a run with stages 3-4; returns what the result scene
    shows: {"phase_events", "joint_angles_deg", "per_bone_band_deg"}."""
    settings = run.job.phases
    found = detect_phases(ref.skeleton, ref.postures, settings.motion, settings.handedness,
                          settings.event_frames or None)
    events = map_events(found, reg["correspondence"])
    run.report["phases"] = phases_section(found, events)
    if found.status == PhaseStatus.NO_PHASE:
        run.warn(f"{run.job.reference_path}: {found.message} No phase times are given (report \"phases\").")
    elif any(e["video_frame"] is None for e in events):
        missing = ", ".join(e["name"] for e in events if e["video_frame"] is None)
        run.report["phases"]["message"] += f" Not in the video clip: {missing}."
    angles = _joint_angles(run, ref, reg, matched, valid)
    _phase_outputs(run, ref, reg, events, angles)
    return {"phase_events": events, "joint_angles_deg": angles, "per_bone_band_deg": reg["band"]}


def _joint_angles(run, ref, reg, matched, valid):
    angles = compare_joint_angles(ref.skeleton, reg["performer"], matched, valid)
    perf, expert, diff = angles["performer"], angles["expert"], angles["difference"]
    columns = {"registered": [int(v) for v in valid], "reference_frame": list(reg["correspondence"])}
    for prefix, table in (("performer", perf), ("expert", expert), ("difference", diff)):
        columns.update({f"{prefix}.{k}": table[k].tolist() for k in table})
    path = run.out / "joint_angles.csv"
    atomic_write_text(path, per_frame_csv(columns))
    run.wrote("joint_angles_csv", path)
    return angles


def _phase_outputs(run, ref, reg, events, angles):
    names = ref.skeleton.joint_names
    per_bone, band = reg["per_bone"], reg["band"]
    bones = [j for j in range(len(names)) if np.isfinite(per_bone[:, j]).any()]
    errors = phase_differences(events, {names[j]: per_bone[:, j] for j in bones})
    bands = phase_differences(events, {names[j]: band[:, j] for j in bones})
    diffs = phase_differences(events, angles["difference"])
    section, rows = {}, []
    for phase, entry in errors.items():
        v = entry["video_frame"]
        head = [phase, entry["reference_frame"], v]
        bone_part = {}
        for name, e in entry["values"].items():
            b = bands[phase]["values"][name]
            quiet = bool(within_noise(e["window_mean_deg"], b["window_mean_deg"]))
            bone_part[name] = {"error_deg": e["at_event_deg"], "window_mean_error_deg": e["window_mean_deg"],
                               "band_deg": b["at_event_deg"], "window_mean_band_deg": b["window_mean_deg"],
                               "within_noise": quiet}
            rows.append(head + ["bone_error", name, e["at_event_deg"], e["window_mean_deg"], b["at_event_deg"],
                                int(quiet), None, None])
        angle_part = {}
        for key, d in diffs[phase]["values"].items():
            p, x = float(angles["performer"][key][v]), float(angles["expert"][key][v])
            angle_part[key] = {"performer_deg": p, "expert_deg": x, "difference_deg": d["at_event_deg"],
                               "window_mean_difference_deg": d["window_mean_deg"]}
            rows.append(head + ["angle_difference", key, d["at_event_deg"], d["window_mean_deg"], None, None, p, x])
        section[phase] = {"video_frame": v, "reference_frame": entry["reference_frame"], "bones": bone_part,
                          "joint_angles": angle_part}
    run.report["phase_differences"] = section
    path = run.out / "phase_differences.csv"
    atomic_write_text(path, table_csv(CSV_FIELDS, rows))
    run.wrote("phase_differences_csv", path)
    if not section:
        return
    phases = list(section)
    values = np.array([[section[p]["bones"][names[j]]["window_mean_error_deg"] for p in phases] for j in bones])
    quiet = np.array([[section[p]["bones"][names[j]]["within_noise"] for p in phases] for j in bones])
    motion = run.report["phases"]["motion"]
    img = phase_table([names[j] for j in bones], phases, values, quiet,
                      [f"video {section[p]['video_frame']}" for p in phases],
                      title=f"per-bone error at each phase, mean over +-2 video frames ({motion})")
    path = run.out / "phase_table.png"
    atomic_write_image(path, img)
    run.wrote("phase_table_plot", path)


def band_figures(reported_deg, true_deg, band_deg):
    """The noise band's calibration against a truth: {"band_coverage", "band_pairs", "median_band_deg"}."""
    coverage, n = band_coverage(reported_deg, true_deg, band_deg)
    return {"band_coverage": coverage, "band_pairs": n, "median_band_deg": float(np.nanmedian(band_deg))}
