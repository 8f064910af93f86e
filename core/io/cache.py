"""Per-stage results cached in the output folder, keyed by their inputs and parameters.

A key is a SHA-256 over what a stage depends on: input file contents, parameter dataclasses,
the keys of the stages before it, and the source of ``core`` (changed code never reuses old
results). Entries are ``.npz`` files written atomically (``atomic_io``), so an interrupted run
leaves complete entries only, and the next run reuses them. Stage 3 keeps one entry per video
frame (frames are independent): a killed run resumes at the next frame.

Results (dataclasses holding arrays, tuples, lists, dicts, numbers) are stored exactly: arrays
as arrays, the structure as JSON; loading rebuilds the objects without re-validating them, so a
cached result is bit-identical to the computed one.
"""

import dataclasses
import hashlib
import json
import logging
import zipfile
from pathlib import Path

import numpy as np

from .atomic import atomic_savez

log = logging.getLogger(__name__)

CACHE_DIRNAME = "cache"
_CORE_DIR = Path(__file__).resolve().parents[1]
_code_digest = None


def code_digest():
    """Hash of the ``core`` sources (the science every stage runs)."""
    global _code_digest
    if _code_digest is None:
        h = hashlib.sha256()
        for f in sorted(_CORE_DIR.rglob("*.py")):
            h.update(f.relative_to(_CORE_DIR).as_posix().encode())
            h.update(f.read_bytes())
        _code_digest = h.hexdigest()
    return _code_digest


def file_digest(path):
    """Content hash of a file, or of a folder's files (names and contents), or None for no path."""
    if path is None:
        return None
    path = Path(path)
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        h.update(str(f.relative_to(path) if path.is_dir() else f.name).encode())
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def _plain(value):
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return {"dtype": str(value.dtype), "shape": value.shape,
                "sha256": hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()}
    if isinstance(value, np.generic):
        return value.item()
    return value


def stage_key(*parts):
    """Key of a stage from its dependencies (parameter dataclasses, digests, keys of earlier stages)."""
    text = json.dumps([code_digest(), *(_plain(p) for p in parts)], sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def _encode(value, arrays):
    if isinstance(value, np.ndarray):
        name = f"a{len(arrays)}"
        arrays[name] = value
        return {"__array__": name}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {"__dataclass__": type(value).__name__,
                "fields": {f.name: _encode(getattr(value, f.name), arrays) for f in dataclasses.fields(value)}}
    if isinstance(value, tuple):
        return {"__tuple__": [_encode(v, arrays) for v in value]}
    if isinstance(value, list):
        return [_encode(v, arrays) for v in value]
    if isinstance(value, dict):
        return {"__dict__": [[k, _encode(v, arrays)] for k, v in value.items()]}
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"cannot cache a {type(value).__name__}")


def _decode(value, arrays, classes):
    if isinstance(value, list):
        return [_decode(v, arrays, classes) for v in value]
    if not isinstance(value, dict):
        return value
    if "__array__" in value:
        return arrays[value["__array__"]]
    if "__tuple__" in value:
        return tuple(_decode(v, arrays, classes) for v in value["__tuple__"])
    if "__dict__" in value:
        return {k: _decode(v, arrays, classes) for k, v in value["__dict__"]}
    cls = classes[value["__dataclass__"]]
    obj = cls.__new__(cls)  # no __post_init__: the stored values are the computed ones, bit for bit
    for name, v in value["fields"].items():
        object.__setattr__(obj, name, _decode(v, arrays, classes))
    return obj


def save_result(path, value):
    arrays = {}
    meta = json.dumps(_encode(value, arrays))
    atomic_savez(path, __meta__=np.array(meta), **arrays)


def load_result(path, classes):
    """The stored object, or None when the entry is missing or unreadable (then it is recomputed)."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files if k != "__meta__"}
            meta = json.loads(str(data["__meta__"]))
        return _decode(meta, arrays, {c.__name__: c for c in classes})
    except (OSError, EOFError, ValueError, KeyError, TypeError, AttributeError, zipfile.BadZipFile) as exc:
        log.warning("%s: unreadable cache entry, recomputing (%s)", path, exc)
        return None


class StageCache:
    """Entries under ``<output>/cache/``: ``<stage>-<key>.npz``, or a folder of per-frame entries."""

    def __init__(self, output_dir, enabled=True):
        self.root = Path(output_dir) / CACHE_DIRNAME
        self.enabled = enabled

    def path(self, stage, key):
        return self.root / f"{stage}-{key}.npz"

    def load(self, stage, key, classes):
        return load_result(self.path(stage, key), classes) if self.enabled else None

    def save(self, stage, key, value):
        if self.enabled:
            self.root.mkdir(parents=True, exist_ok=True)
            save_result(self.path(stage, key), value)

    def frames(self, stage, key, classes):
        return FrameStore(self.root / f"{stage}-{key}", classes, self.enabled)


class FrameStore:
    """One entry per video frame (``frame_00012.npz``); ``load(i)`` is None for frames not done yet."""

    def __init__(self, folder, classes, enabled=True):
        self.folder = Path(folder)
        self.classes = classes
        self.enabled = enabled

    def _path(self, i):
        return self.folder / f"frame_{i:05d}.npz"

    def has(self, i):
        return self.enabled and self._path(i).is_file()

    def load(self, i):
        return load_result(self._path(i), self.classes) if self.enabled else None

    def save(self, i, value):
        if self.enabled:
            self.folder.mkdir(parents=True, exist_ok=True)
            save_result(self._path(i), value)
