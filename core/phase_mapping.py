"""Phase events of the reference mapped onto the video through the refined correspondence C, and what differs there.

C(t') (``correspondence``) is, per video frame t', the matched reference frame (integer, non-decreasing with
holds). An event at fractional reference frame f is mapped to the first video frame whose C(t') reaches f
(C(t') >= f). It is None (the clip does not show it) when no frame reaches f (the clip ends before the event),
or when already the first video frame is past it by a whole reference frame or more (C(0) - 1 >= f: the clip
starts after the event).

Per mapped event, ``phase_differences`` gives per bone the reported error at the event's video frame and its
mean over the frames within ``window_frames`` of it (NaN frames ignored), and the same for any per-frame
quantity (joint-angle differences). The report's section follows the interface of docs/outputs.md ("phases").
"""

import numpy as np

from .errors import ParameterError
from .status import PhaseStatus

DEFAULT_WINDOW_FRAMES = 2  # +-2 video frames: a phase lasts a few frames, one frame's estimate is noisy


def video_frame_of(correspondence, reference_frame):
    """The first video frame t' with C(t') >= ``reference_frame``, or None (module docstring)."""
    c = np.asarray(correspondence, dtype=float)
    if c.ndim != 1 or len(c) == 0:
        raise ParameterError("`correspondence` must be a non-empty 1-D array of reference frames.")
    f = float(reference_frame)
    if not np.isfinite(f):
        raise ParameterError(f"`reference_frame` must be finite, got {reference_frame}.")
    reached = np.nonzero(c >= f)[0]
    if len(reached) == 0:
        return None
    first = int(reached[0])
    if first == 0 and c[0] - 1.0 >= f:
        return None
    return first


def map_events(phase_result, correspondence):
    """The interface's event list: [{"name", "reference_frame", "video_frame", "source"}] in time order."""
    return [{"name": e.name, "reference_frame": float(e.frame),
             "video_frame": video_frame_of(correspondence, e.frame), "source": e.source}
            for e in phase_result.events]


def phases_section(phase_result, events):
    """report.json's "phases" section (docs/outputs.md)."""
    status = "ok" if phase_result.status == PhaseStatus.OK else "no_phase"
    return {"status": status, "motion": phase_result.motion, "handedness": phase_result.handedness,
            "message": phase_result.message, "events": list(events)}


def _window_mean(values, v, window_frames):
    lo, hi = max(v - window_frames, 0), min(v + window_frames, len(values) - 1)
    part = np.asarray(values[lo:hi + 1], dtype=float)
    part = part[np.isfinite(part)]
    return float(part.mean()) if len(part) else float("nan")


def phase_differences(events, series, window_frames=DEFAULT_WINDOW_FRAMES):
    """{event name: {"video_frame": t', "values": {name: {"at_event_deg", "window_mean_deg"}}}} for the events
    with a video frame; ``series``: {name: (n_video_frames,) degrees}."""
    if window_frames < 0:
        raise ParameterError(f"`window_frames` must be >= 0, got {window_frames}.")
    out = {}
    for e in events:
        v = e["video_frame"]
        if v is None:
            continue
        values = {}
        for name, y in series.items():
            y = np.asarray(y, dtype=float)
            if not 0 <= v < len(y):
                raise ParameterError(f"series {name!r} has {len(y)} frames; the event {e['name']!r} is at video "
                                     f"frame {v}.")
            values[name] = {"at_event_deg": float(y[v]), "window_mean_deg": _window_mean(y, v, window_frames)}
        out[e["name"]] = {"video_frame": int(v), "reference_frame": e["reference_frame"], "values": values}
    return out


def phase_timing_errors(true_phases, events):
    """{event name: |video frame - the truth's frame|} (video frames) for the mapped events that the truth's
    phases (a ``PhaseResult`` detected on the performer's true motion, in video frames) also have; an event the
    product could not place in the clip (video frame None) while the truth has it counts as None."""
    truth = true_phases.frames()
    return {e["name"]: None if e["video_frame"] is None else float(abs(e["video_frame"] - truth[e["name"]]))
            for e in events if e["name"] in truth}
