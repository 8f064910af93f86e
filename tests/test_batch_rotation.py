"""A phone's portrait clip: frames stored sideways with a rotation tag in the container (the track matrix). The
frames are read upright (real OpenCV/FFmpeg on a real mp4 whose tag is set here), the batch registers them and
reports the rotation, and sizes made for the stored frames are refused naming the tag."""

import json
import struct

import cv2
import numpy as np

from sportreg.core.io.video import VideoReader, read_video, video_rotation_deg

from test_batch import CASE, SAMPLE, run
from test_batch_video import BATCH, _write_video

N = 12


def _tag_rotation_90(path):
    """Set the first track header's matrix to a 90 deg clockwise display rotation, as phones write it."""
    buf = bytearray(path.read_bytes())
    at = buf.find(b"tkhd")
    assert at > 0 and buf[at + 4] == 0  # a version-0 track header
    matrix = at + 4 + 4 + 4 * 5 + 8 + 2 * 4  # version/flags, times, track id, reserved, duration; reserved; layer..
    height_stored = struct.unpack(">I", buf[matrix + 40:matrix + 44])[0] >> 16  # the header's height follows
    buf[matrix:matrix + 36] = struct.pack(">9i", 0, 1 << 16, 0, -(1 << 16), 0, 0, height_stored << 16, 0, 1 << 30)
    path.write_bytes(bytes(buf))
    return path


def _sideways_clip(tmp_path):
    frames, fps = read_video(CASE / "video.mp4", max_frames=N)
    stored = np.array([cv2.rotate(f, cv2.ROTATE_90_COUNTERCLOCKWISE) for f in frames])
    return _tag_rotation_90(_write_video(tmp_path / "portrait.mp4", stored, fps)), frames


def test_a_tagged_clip_is_read_upright(tmp_path):
    clip, upright = _sideways_clip(tmp_path)
    frames, _ = read_video(clip)
    assert video_rotation_deg(clip) == 90 and video_rotation_deg(CASE / "video.mp4") == 0
    assert frames.shape == upright.shape
    # Against the upright originals, only the codec's loss; turned the other way round it would not even fit.
    assert np.abs(frames.astype(int) - upright).mean() < 4
    with VideoReader(clip, backend_rotation=False) as reader:  # turned here instead of by FFmpeg: the same frames
        assert np.array_equal(np.array(list(reader.frames())), frames)


def test_the_batch_registers_a_tagged_clip_and_names_the_tag_on_sizes_that_do_not_fit(tmp_path):
    clip, _ = _sideways_clip(tmp_path)
    sil = np.load(CASE / "truth.npz")["silhouettes"][:N]
    np.savez_compressed(tmp_path / "masks.npz", silhouettes=sil)
    out = tmp_path / "out"
    args = [BATCH, "--reference", str(SAMPLE), "--video", str(clip), "--camera", str(CASE / "case.json"),
            "--stages", "2", "--no-blend"]
    res = run(args + ["--out", str(out), "--masks", str(tmp_path / "masks.npz")], tmp_path)
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["video"]["rotation_deg"] == 90 and report["video"]["n_frames_used"] == N
    # Masks made for the stored, sideways frames.
    np.savez_compressed(tmp_path / "sideways.npz", silhouettes=np.rot90(sil, k=1, axes=(1, 2)))
    res = run(args + ["--out", str(tmp_path / "o2"), "--masks", str(tmp_path / "sideways.npz")], tmp_path)
    assert res.returncode == 2 and "rotation tag" in res.stderr and "240x320" in res.stderr, res.stderr
