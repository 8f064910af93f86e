"""A phone video's own word on its lens: the QuickTime metadata of an .mp4/.mov, read from its atoms (no ffprobe).

iPhones write ``com.apple.quicktime.camera.focal_length.35mm_equivalent`` (millimetres, of the 36 x 24 mm frame's
diagonal) in the ``moov/meta`` atom: a ``keys`` atom names the entries, an ``ilst`` atom holds their values, item
``i`` for key ``i`` (1-based), each value in a ``data`` atom with a type code (1 UTF-8, 21/22 big-endian
signed/unsigned integer, 23/24 big-endian float32/64). ``meta`` under ``udta`` or a ``trak`` is read the same way.
"""

import logging
import struct
from pathlib import Path

log = logging.getLogger(__name__)

FOCAL_35MM_KEYS = ("com.apple.quicktime.camera.focal_length.35mm_equivalent",)
_CONTAINERS = {b"moov", b"trak", b"udta", b"mdia", b"minf"}
_MAX_MOOV_BYTES = 64 << 20  # a moov atom larger than this is not read (metadata sits in small ones)


def _atoms(buf, start=0, end=None):
    """(type, payload start, payload end) of the atoms in ``buf[start:end]``."""
    end = len(buf) if end is None else end
    pos = start
    while pos + 8 <= end:
        size, kind = struct.unpack(">I4s", buf[pos:pos + 8])
        head = 8
        if size == 1:
            if pos + 16 > end:
                return
            size, head = struct.unpack(">Q", buf[pos + 8:pos + 16])[0], 16
        elif size == 0:
            size = end - pos
        if size < head or pos + size > end:
            return
        yield kind, pos + head, pos + size
        pos += size


def _value(buf, start, end):
    """The value of an ``ilst`` item's ``data`` atom, or None for types we do not read."""
    for kind, a, b in _atoms(buf, start, end):
        if kind != b"data" or b - a < 8:
            continue
        code = int.from_bytes(buf[a + 1:a + 4], "big")
        raw = bytes(buf[a + 8:b])
        if code == 1:
            return raw.decode("utf-8", "replace")
        if code in (21, 22, 65, 66, 67, 74, 75, 76, 77, 78) and len(raw) in (1, 2, 4, 8):
            return int.from_bytes(raw, "big", signed=code in (21, 65, 66, 67, 74))
        if code == 23 and len(raw) == 4:
            return struct.unpack(">f", raw)[0]
        if code == 24 and len(raw) == 8:
            return struct.unpack(">d", raw)[0]
    return None


def _meta_entries(buf, start, end, out):
    children = list(_atoms(buf, start, end))
    if not any(k in (b"hdlr", b"keys", b"ilst") for k, _, _ in children):
        children = list(_atoms(buf, start + 4, end))  # an ISO "full box": version and flags come first
    keys = []
    for kind, a, b in children:
        if kind == b"keys" and b - a >= 8:
            count = struct.unpack(">I", buf[a + 4:a + 8])[0]
            pos = a + 8
            for _ in range(count):
                if pos + 8 > b:
                    break
                size = struct.unpack(">I", buf[pos:pos + 4])[0]
                if size < 8:
                    break
                keys.append(bytes(buf[pos + 8:pos + size]).decode("utf-8", "replace"))
                pos += size
    for kind, a, b in children:
        if kind == b"ilst":
            for item, ia, ib in _atoms(buf, a, b):
                index = int.from_bytes(item, "big")
                if 1 <= index <= len(keys):
                    out[keys[index - 1]] = _value(buf, ia, ib)


def _walk(buf, start, end, out):
    for kind, a, b in _atoms(buf, start, end):
        if kind == b"meta":
            _meta_entries(buf, a, b, out)
        elif kind in _CONTAINERS:
            _walk(buf, a, b, out)


def quicktime_metadata(path):
    """{key: value} of a QuickTime/MP4 file's ``meta`` atoms ({} for other files, or when there are none)."""
    path = Path(path)
    out = {}
    if not path.is_file():
        return out
    with open(path, "rb") as fh:
        size_total = path.stat().st_size
        pos = 0
        while pos + 8 <= size_total:
            fh.seek(pos)
            head = fh.read(16)
            if len(head) < 8:
                break
            size, kind = struct.unpack(">I4s", head[:8])
            hdr = 8
            if size == 1 and len(head) == 16:
                size, hdr = struct.unpack(">Q", head[8:16])[0], 16
            elif size == 0:
                size = size_total - pos
            if size < hdr:
                break
            if kind == b"moov":
                if size > _MAX_MOOV_BYTES:
                    log.info("%s: moov atom of %d bytes not read for metadata", path, size)
                    break
                fh.seek(pos + hdr)
                buf = fh.read(size - hdr)
                _walk(buf, 0, len(buf), out)
            pos += size
    return out


def focal_length_35mm(path):
    """The 35 mm equivalent focal length (mm) a phone wrote in the video file, or None."""
    meta = quicktime_metadata(path)
    for key in FOCAL_35MM_KEYS:
        value = meta.get(key)
        try:
            value = float(value)
        except (TypeError, ValueError):
            continue
        if value > 0:
            return value
    return None
