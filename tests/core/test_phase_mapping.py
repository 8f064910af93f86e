"""Phase events mapped onto the video through hand-made correspondences (core/phase_mapping.py)."""

import numpy as np
import pytest

from sportreg.core.errors import ParameterError
from sportreg.core.phase_mapping import (map_events, phase_differences, phase_timing_errors, phases_section,
                                         video_frame_of)
from sportreg.core.phases import PhaseEvent, PhaseResult, detect_phases
from sportreg.core.status import PhaseStatus
from sportreg.core.synthetic.sample_motion import cmu_like_skeleton


def test_one_to_one_and_fractional_events():
    c = np.arange(10)
    assert video_frame_of(c, 4) == 4
    assert video_frame_of(c, 4.3) == 5  # C(4) = 4 has not reached 4.3 yet
    assert video_frame_of(c, 0) == 0
    assert video_frame_of(c, 9) == 9


def test_holds_map_to_the_first_frame_of_the_hold():
    c = np.array([0, 1, 2, 2, 2, 2, 3, 5, 7, 9])  # a hold on reference frame 2, then the video is faster
    assert video_frame_of(c, 2) == 2
    assert video_frame_of(c, 2.5) == 6
    assert video_frame_of(c, 4) == 7  # reference frame 4 is skipped: the first frame past it
    assert video_frame_of(c, 8.9) == 9


def test_clip_that_starts_late_or_ends_early():
    late = np.array([20, 21, 22, 23, 24])
    assert video_frame_of(late, 10) is None  # the event was before the clip
    assert video_frame_of(late, 19.5) == 0  # within a frame of the first: the clip starts with it
    assert video_frame_of(late, 22) == 2
    early = np.array([0, 1, 2, 3, 4, 5])
    assert video_frame_of(early, 5.2) is None  # the clip ends before the event
    assert video_frame_of(early, 30) is None


def test_bad_input_is_named():
    with pytest.raises(ParameterError, match="correspondence"):
        video_frame_of([], 3)
    with pytest.raises(ParameterError, match="reference_frame"):
        video_frame_of([0, 1], float("nan"))


def _result(events):
    return PhaseResult(status=PhaseStatus.OK, message="golf: ...", motion="golf", handedness="right",
                       events=tuple(PhaseEvent(name=n, frame=f, source=s, evidence="") for n, f, s in events))


def test_events_section_and_differences():
    res = _result([("address", 2.0, "detected"), ("top", 6.4, "user"), ("finish", 40.0, "detected")])
    c = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 9])
    events = map_events(res, c)
    assert [e["video_frame"] for e in events] == [2, 7, None]
    assert events[1] == {"name": "top", "reference_frame": 6.4, "video_frame": 7, "source": "user"}
    section = phases_section(res, events)
    assert section["status"] == "ok" and section["motion"] == "golf" and section["handedness"] == "right"
    error = np.arange(10, dtype=float) * 2.0
    error[8] = np.nan
    diffs = phase_differences(events, {"LeftArm": error}, window_frames=2)
    assert set(diffs) == {"address", "top"}  # the finish is not in the clip
    assert diffs["address"]["values"]["LeftArm"] == {"at_event_deg": 4.0, "window_mean_deg": 4.0}
    top = diffs["top"]["values"]["LeftArm"]  # frames 5..9 without the NaN frame 8: 10, 12, 14, 18
    assert top["at_event_deg"] == 14.0 and top["window_mean_deg"] == pytest.approx(13.5)
    with pytest.raises(ParameterError, match="window_frames"):
        phase_differences(events, {}, window_frames=-1)


def test_a_motion_without_phases_gives_no_phase_and_no_events():
    skel = cmu_like_skeleton()
    still = detect_phases(skel, skel.rest_posture(20), motion="golf")
    section = phases_section(still, map_events(still, np.arange(20)))
    assert section["status"] == "no_phase" and section["events"] == []
    assert "no phase found" in section["message"]


def test_timing_errors_against_the_truth_s_phases():
    truth = _result([("address", 1.6, "detected"), ("top", 9.0, "detected")])
    events = [{"name": "address", "reference_frame": 2.0, "video_frame": 3, "source": "detected"},
              {"name": "top", "reference_frame": 6.4, "video_frame": None, "source": "detected"},
              {"name": "finish", "reference_frame": 9.0, "video_frame": 9, "source": "detected"}]
    assert phase_timing_errors(truth, events) == {"address": pytest.approx(1.4), "top": None}
