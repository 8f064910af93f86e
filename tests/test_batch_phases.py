"""The phase settings of a job: batch flags (--motion, --handedness, --phase) and the [phases] table of a
settings file, mapped onto RegistrationJob.phases."""

import pytest

import sportreg_batch
from sportreg.core.errors import ParameterError
from sportreg.core.job import PhaseSettings


def _job(*extra):
    return sportreg_batch.build_job(sportreg_batch.parse_args(["--reference", "r.bvh", "--out", "o", *extra]))


def test_defaults_and_flags():
    assert _job().phases == PhaseSettings()
    job = _job("--motion", "golf", "--handedness", "left", "--phase", "top=64", "--phase", "impact=82.5")
    assert (job.phases.motion, job.phases.handedness) == ("golf", "left")
    assert job.phases.event_frames == {"top": 64.0, "impact": 82.5}
    assert _job("--handedness", "auto").phases.handedness is None


def test_settings_file_and_flags_together(tmp_path):
    config = tmp_path / "job.toml"
    config.write_text('[phases]\nmotion = "pitch"\nhandedness = "right"\n[phases.event_frames]\nrelease = 111\n')
    job = _job("--config", str(config), "--phase", "set=30")
    assert job.phases.motion == "pitch" and job.phases.handedness == "right"
    assert job.phases.event_frames == {"release": 111, "set": 30.0}  # the flag adds to the file's events


@pytest.mark.parametrize("bad, message", [
    (dict(motion="tennis"), "phases.motion"), (dict(handedness="both"), "phases.handedness"),
    (dict(event_frames={"top": -3}), "phases.event_frames.top"), (dict(event_frames=[1, 2]), "phases.event_frames"),
])
def test_bad_settings_name_the_setting(bad, message):
    with pytest.raises(ParameterError, match=message):
        PhaseSettings(**bad)


def test_a_bad_phase_flag_is_named(tmp_path):
    with pytest.raises(ParameterError, match="--phase 'top': expected NAME=FRAME"):
        _job("--phase", "top")
    config = tmp_path / "job.toml"
    config.write_text('[phases]\nmotoin = "golf"\n')
    with pytest.raises(ParameterError, match="phases.motoin"):
        _job("--config", str(config))
