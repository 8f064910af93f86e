"""Atomic file writes: every result file appears complete or not at all.

Each writer writes to a temporary name in the destination's folder (same file system)
and renames it over the destination with ``os.replace``; a crash, a kill or a full disk
leaves at most a ``.tmp-*`` file, never a half-written result under the real name.
Failures raise ``InputFileError`` naming the destination.
"""

import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from ..errors import InputFileError

TMP_PREFIX = ".tmp-"
_UMASK = os.umask(0)
os.umask(_UMASK)


def _write_file(path, data):
    """The one low-level write (a seam for fault tests: a full disk raises OSError here)."""
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def atomic_write_bytes(path, data):
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX + path.name + ".", dir=path.parent)
    except OSError as exc:
        raise InputFileError(path.parent, f"cannot write in this folder ({exc.strerror or exc}).") from None
    os.close(fd)
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; results get the usual permissions
        _write_file(tmp, data)
        os.replace(tmp, path)
    except OSError as exc:
        _remove_quietly(tmp)
        raise InputFileError(path, f"could not be written ({exc.strerror or exc}); nothing was left under "
                                   "this name.") from None
    except BaseException:
        _remove_quietly(tmp)
        raise
    return path


def _remove_quietly(tmp):
    try:
        os.unlink(tmp)
    except OSError:
        pass


def atomic_write_text(path, text):
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, payload):
    """JSON with NaN and infinities written as null (strict JSON)."""
    return atomic_write_text(path, json.dumps(json_safe(payload), indent=2, allow_nan=False) + "\n")


def atomic_savez(path, **arrays):
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def atomic_write_image(path, image_bgr):
    import cv2  # local: only image writers need it
    ok, data = cv2.imencode(Path(path).suffix or ".png", image_bgr)
    if not ok:
        raise InputFileError(path, "OpenCV could not encode the image.")
    return atomic_write_bytes(path, data.tobytes())


def atomic_output(path):
    """A temporary path beside ``path`` for writers that need a file name (Blender's savers and
    exporters); call :func:`commit_output` when it is complete."""
    path = Path(path)
    return path.with_name(f"{TMP_PREFIX}{os.getpid()}-{path.name}")


def commit_output(tmp, path):
    try:
        os.replace(tmp, path)
    except OSError as exc:
        _remove_quietly(tmp)
        raise InputFileError(path, f"could not be written ({exc.strerror or exc}).") from None
    return Path(path)


def json_safe(value):
    """Plain JSON types: arrays to lists, non-finite floats to None, other objects to str."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if value is None or isinstance(value, (bool, int, str)):
        return value
    return str(value)
