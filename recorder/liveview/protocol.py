"""The recorder → live-view pipe: length-prefixed frames of a small JSON header and a binary body.

The recorder writes the buffers it already holds (packet slices, JPEG bytes) straight to the pipe,
without copying or pickling them; the view reads whole frames. Also the few numbers both ends share.
"""

from __future__ import annotations

import json
import os
import struct
from typing import BinaryIO

MAGIC = b"LMLV"
_HEADER = struct.Struct("<4sBII")  # magic, kind, meta length, body length
PACKETS, IMAGE, STATS, DIAGNOSTICS = range(1, 5)
KINDS = (PACKETS, IMAGE, STATS, DIAGNOSTICS)
READY = "litmap-live: ready"  # the view's first stdout line once its servers listen
MAX_META = 1 << 20
MAX_BODY = 64 << 20

SCAN_EVERY_S = 1.0  # one rotation a second is shown
SCAN_WINDOW_S = 0.35  # packets sent per shown rotation: a full turn at 5 Hz (0.2 s) plus a writer slice
THUMBNAIL_EVERY_S = 1.0  # one frame a second per camera
MAX_SCAN_POINTS = 20_000  # a rotation is decimated to at most this many points

# keys of a STATS frame (also the plots' entity paths below `plots/`); per-camera ones map camera → value
STATS_TIME = "time"  # wall clock, s
PLOT_PACKETS = "lidar/packets_per_s"
PLOT_LOST = "lidar/lost"  # packets lost so far: kernel drops + sequence gaps
PLOT_FPS = "cameras/fps"
PLOT_DROPPED = "cameras/dropped_frames"  # frames the recorder could not queue, so far
PLOT_DISK_FREE = "disk/free_gb"
PLOT_WRITE = "disk/write_mb_per_s"


class ProtocolError(Exception):
    """The pipe carried something that is not a frame (never expected: both ends are litmap)."""


def write_frame(fd: int, kind: int, meta: dict | list, parts: tuple = ()) -> int:
    """Write one frame to the file descriptor; blocks until it is all written. Returns its size."""
    head = json.dumps(meta, separators=(",", ":")).encode()
    views = [memoryview(p).cast("B") for p in parts]
    body = sum(v.nbytes for v in views)
    _write_all(fd, _HEADER.pack(MAGIC, kind, len(head), body) + head)
    for v in views:
        _write_all(fd, v)
    return _HEADER.size + len(head) + body


def _write_all(fd: int, data: bytes | memoryview) -> None:
    view = memoryview(data)
    while view.nbytes:
        view = view[os.write(fd, view):]


def read_frame(stream: BinaryIO) -> tuple[int, dict | list, bytes] | None:
    """The next frame (kind, meta, body), or None at the end of the stream."""
    head = _read_exact(stream, _HEADER.size)
    if head is None:
        return None
    magic, kind, meta_len, body_len = _HEADER.unpack(head)
    if magic != MAGIC or kind not in KINDS or meta_len > MAX_META or body_len > MAX_BODY:
        raise ProtocolError(f"not a live-view frame header: {head!r}")
    meta = _read_exact(stream, meta_len)
    body = _read_exact(stream, body_len)
    if meta is None or body is None:
        return None
    return kind, json.loads(meta), body


def _read_exact(stream: BinaryIO, n: int) -> bytes | None:
    data = stream.read(n)
    if data is None or len(data) < n:
        return None
    return data
