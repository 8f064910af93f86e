"""The status values of sportreg's results, one enum per kind of result.

They are ``StrEnum``: a status compares equal to its string, and ``report.json`` holds the string.
"""

from enum import StrEnum


class PathStatus(StrEnum):
    """The DPs of stages 2 and 4 (``temporal.dp``, ``temporal.alignment``, ``refinement``)."""

    OK = "ok"
    DEGENERATE = "degenerate"  # one video frame: no path to choose
    NO_PATH = "no_path"  # every admissible path has infinite cost
    NO_CANDIDATE = "no_candidate"  # stage 4: a frame has no candidate posture


class BPStatus(StrEnum):
    """Stage 3's belief propagation on one frame (``postures.bp``, ``postures.candidates``)."""

    OK = "ok"
    NO_IMPROVEMENT = "no_improvement"  # no iteration lowered the energy: the start is kept
    EMPTY_OBSERVATION = "empty_observation"  # the frame's mask is empty
    FAILED = "failed"  # the energy became NaN or infinite


class FitStatus(StrEnum):
    """The contour fit after BP (``postures.contour_fit``)."""

    OK = "ok"
    NOT_BETTER = "not_better"  # no iterate lowered BP's measure: the input is kept


class CalibrationStatus(StrEnum):
    """Checkerboard calibration (``camera.sources``)."""

    OK = "ok"
    TOO_FEW_VIEWS = "too_few_views"


class CameraSolveStatus(StrEnum):
    """The camera solved from the video and the reference (``camera.solve``)."""

    OK = "ok"
    NO_STILL_PHASE = "no_still_phase"  # too few still video frames: the guess is kept
    FLAT_COST = "flat_cost"  # every focal length tried explains the masks alike: the guess is kept
    INFEASIBLE = "infeasible"  # no camera tried puts the feet below the horizon at the person's size


class SegmentationStatus(StrEnum):
    """The performer's masks of a video (``segmentation``)."""

    OK = "ok"
    MULTIPLE_PEOPLE = "multiple_people"  # a warning: the masks hold the largest person
    NO_PERSON = "no_person"
    MOVING_CAMERA = "moving_camera"


class VideoStatus(StrEnum):
    """A rendered video written to disk (``sportreg_addon.video``)."""

    OK = "ok"
    FAILED = "failed"  # the written video does not read back as expected


class PhaseStatus(StrEnum):
    """Key events found on a reference motion (``phases``)."""

    OK = "ok"
    NO_PHASE = "no_phase"  # no event could be found (a still motion, or not the motion asked for)


class JobStatus(StrEnum):
    """A whole job (``job.JobResult``)."""

    OK = "ok"
    FAILED = "failed"
    INTERRUPTED = "interrupted"
