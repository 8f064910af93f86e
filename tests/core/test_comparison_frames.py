"""The comparison video's frame composition (core.imaging.comparison): labels, phase, largest differences,
bones coloured where they project, the strip's cursor, an even frame size."""

import numpy as np
import pytest

from sportreg.core.errors import ParameterError
from sportreg.core.imaging.comparison import (ErrorStrip, bone_label, compose_frame, current_phase,
                                              draw_error_bones, largest_differences)
from sportreg.core.imaging.plots import error_bgr

EVENTS = [{"name": "address", "video_frame": 0}, {"name": "top", "video_frame": 10},
          {"name": "finish", "video_frame": None}, {"name": "impact", "video_frame": 15}]


@pytest.mark.parametrize("name, label", [("LeftForeArm", "left forearm"), ("RightUpLeg", "right thigh"),
                                         ("Spine1", "upper spine"), ("LeftArm", "left upper arm"),
                                         ("mixamorig_LeftWrist", "mixamorig left wrist")])
def test_bone_labels_a_coach_reads(name, label):
    assert bone_label(name) == label


def test_the_current_phase_is_the_last_event_passed():
    assert [current_phase(EVENTS, f) for f in (0, 9, 10, 14, 15, 40)] == \
        ["address", "address", "top", "top", "impact", "impact"]
    assert current_phase(EVENTS[1:], 3) is None  # before the first event
    assert current_phase(None, 3) is None


def test_three_largest_differences_skip_unscored_bones():
    names = ("Hips", "LeftForeArm", "RightLeg", "Head", "LeftHandIndex1")
    got = largest_differences([2.0, 24.4, np.nan, 7.0, np.nan], names)
    assert got == [("left forearm", 24.4), ("head", 7.0), ("pelvis", 2.0)]
    assert largest_differences([np.nan] * 5, names) == []


def test_bones_are_drawn_in_their_error_colour_from_head_to_tail():
    img = np.zeros((60, 80, 3), np.uint8)
    heads = np.array([[10.5, 10.5], [10.5, 40.5], [60.5, 5.5]])
    tails = np.array([[70.5, 10.5], [70.5, 40.5], [60.5, 55.5]])
    out = draw_error_bones(img, heads, tails, [0.0, 40.0, np.nan], 30.0, thickness=3)
    assert tuple(out[10, 40]) == tuple(error_bgr([0.0])[0])  # green
    assert tuple(out[40, 40]) == tuple(error_bgr([40.0])[0])  # red: at and above the scale
    grey = out[30, 60]
    assert grey[0] == grey[1] == grey[2] > 100  # an unscored bone in grey (thin: anti-aliased)
    assert out[25, 30].sum() == 0 and img.sum() == 0  # nothing between the bones; the input untouched
    with pytest.raises(ParameterError, match="tail_colrow_px"):
        draw_error_bones(img, heads, tails[:2], [0.0, 1.0, 2.0])


def test_the_strip_moves_its_cursor_and_marks_the_phases():
    strip = ErrorStrip(np.r_[np.linspace(0, 20, 20), [np.nan] * 5], 200, 40, EVENTS)
    a, b = strip.at(0), strip.at(24)
    assert a.shape == (40, 200, 3)
    col = lambda img: np.nonzero((img == 255).all(axis=2).sum(axis=0) > 30)[0]  # white cursor columns
    assert col(a).max() < 10 and col(b).min() > 190
    x_top = int(round(strip.x(10)))
    assert tuple(strip.base[20, x_top]) == (255, 200, 0)  # the phase line
    with pytest.raises(ParameterError, match="frame_error_deg"):
        ErrorStrip([], 200, 40)


def test_a_composed_frame_is_side_by_side_over_the_strip_with_an_even_size():
    video = np.full((51, 64, 3), 100, np.uint8)
    expert = np.full((51, 64, 3), 30, np.uint8)
    strip = np.full((20, 128, 3), 7, np.uint8)
    frame = compose_frame(video, expert, strip, "top", [("left forearm", 24.0)], "performer", "expert")
    assert frame.shape == (72, 128, 3)  # 51 + 20 = 71 rows, padded to 72 for H.264
    assert (frame[50, 70:] == 30).mean() > 0.5 and (frame[50, :60] == 100).mean() > 0.3
    assert (frame[60:71] == 7).all()
    with pytest.raises(ParameterError, match="strip_bgr"):
        compose_frame(video, expert, strip[:, :100], None, [], "", "")
