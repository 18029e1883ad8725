"""The single writer thread: everything the receivers and cameras enqueue goes into MCAP files here.

One writer keeps the files consistent without locks. Chunks are closed at least every ``CHUNK_MAX_S`` and
fsynced about once a second, so a kill -9 or a power cut loses at most about a second. Files are split by
size or duration at a message boundary: the next message goes into the next file, nothing in between.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calib.rig import CameraConfig
from recorder.recording import INVALID_TOPIC, RecordingWriter
from recorder.velodyne.health import LossCounter, header_fields
from recorder.velodyne.packet import PACKET_SIZE, valid_packets

LIDAR, POSITION, IMAGE, DIAGNOSTICS, STOP = range(5)
SCAN_SLICE_NS = 100_000_000  # one VelodyneScan per ~0.1 s of packets
CHUNK_MAX_S = 0.5
FSYNC_EVERY_S = 1.0
INVALID_KEEP_PER_S = 2000  # invalid packets stored per second at most; a flood beyond is only counted


@dataclass
class WriterCounters:
    files: list[str] = field(default_factory=list)
    bytes_done: int = 0  # bytes of files already closed
    bytes_current: int = 0
    scans: int = 0
    packets: int = 0  # valid data packets, on /velodyne_packets
    invalid: int = 0  # right-sized packets no Velodyne sends (packet.check_packets)
    invalid_stored: int = 0  # of those, kept on INVALID_TOPIC (the rest of a flood is only counted)
    position_packets: int = 0
    images: dict[str, int] = field(default_factory=dict)
    lost_by_gaps: int = 0  # valid packets missing from sensor-clock continuity (health.LossCounter)
    errors: int = 0
    last_error: str = ""

    @property
    def bytes_written(self) -> int:
        return self.bytes_done + self.bytes_current


def next_index(out_dir: Path, prefix: str) -> int:
    """First free file number, so a restarted recorder never overwrites an earlier session's files."""
    taken = [int(p.stem[len(prefix) + 1:]) for p in out_dir.glob(f"{prefix}_*.mcap")
             if p.stem[len(prefix) + 1:].isdigit()]
    return max(taken, default=-1) + 1


class Writer(threading.Thread):
    """Consumes the recorder queue and writes numbered MCAP files in ``out_dir``."""

    def __init__(
        self,
        q: queue.SimpleQueue,
        out_dir: Path,
        *,
        metadata: dict[str, str],
        cameras: list[CameraConfig],
        diagnostics: Callable[[], list],
        on_fatal: Callable[[str], None],
        prefix: str = "rec",
        split_size: int | None = None,
        split_duration_s: float | None = None,
        chunk_size: int = 2 << 20,
        frame_id: str = "velodyne",
        preview: Callable[[np.ndarray, np.ndarray], None] | None = None,
    ) -> None:
        super().__init__(name="writer", daemon=True)
        self.q, self.out_dir, self.metadata, self.cameras = q, out_dir, metadata, cameras
        self.diagnostics, self.on_fatal, self.prefix = diagnostics, on_fatal, prefix
        self.split_size, self.split_duration_s, self.chunk_size, self.frame_id = (
            split_size, split_duration_s, chunk_size, frame_id)
        self.preview = preview  # the live view's copy of each written slice (never blocks)
        self.counters = WriterCounters()
        self.loss = LossCounter()
        self._invalid_window = (0, 0)  # (second, packets stored in it)
        self.index = next_index(out_dir, prefix)
        self.image_bytes_pending = 0
        self.pending_lock = threading.Lock()
        self._batch: list[bytes] = []
        self._batch_stamps: list[int] = []
        self._behind_ns = 0  # receive stamp of the newest item written: the writer's clock while it catches up
        self._writer: RecordingWriter | None = None
        self._opened = 0.0
        self._dirty = False
        self.open_next()  # the first file opens now, so an unwritable folder fails before recording starts

    # ---------------------------------------------------------------- files
    def open_next(self) -> None:
        if self._writer is not None:
            self._writer.finish()
            self.counters.bytes_done += self.counters.bytes_current
            self.counters.bytes_current = 0
            self.index += 1
        path = self.out_dir / f"{self.prefix}_{self.index:04d}.mcap"
        meta = dict(self.metadata, file_index=str(self.index), opened_ns=str(time.time_ns()))
        self._writer = RecordingWriter(path, chunk_size=self.chunk_size, metadata=meta)
        self.counters.files.append(str(path))
        self._opened = time.monotonic()
        self._write_camera_infos(time.time_ns())

    def _write_camera_infos(self, stamp: int) -> None:
        for cam in self.cameras:
            if cam.K is not None:
                model = "equidistant" if cam.model == "fisheye" else "plumb_bob"
                d = [] if cam.D is None else cam.D
                self._writer.write_camera_info(cam.name, cam.width, cam.height, cam.K, d, model, stamp)

    def _maybe_split(self) -> None:
        w = self._writer
        self.counters.bytes_current = w.size
        if (self.split_size and self.counters.bytes_current >= self.split_size) or (
                self.split_duration_s and time.monotonic() - self._opened >= self.split_duration_s):
            self._flush_batch()
            self.open_next()

    # ---------------------------------------------------------------- messages
    def _flush_batch(self) -> None:
        """Write the slice: valid packets to /velodyne_packets, invalid ones apart (INVALID_TOPIC)."""
        if not self._batch:
            return
        packets = np.frombuffer(b"".join(self._batch), np.uint8).reshape(-1, PACKET_SIZE)
        stamps = np.array(self._batch_stamps, np.int64)
        self._batch, self._batch_stamps = [], []
        ok = valid_packets(packets)
        if not ok.all():
            self._store_invalid(packets[~ok], stamps[~ok])
            packets, stamps = packets[ok], stamps[ok]
        self._dirty = True
        if len(stamps) == 0:
            return
        self._writer.write_velodyne_scan(packets, stamps, frame_id=self.frame_id)
        self.counters.scans += 1
        self.counters.packets += len(stamps)
        try:
            az, us, modes, _products = header_fields(packets)
            self.counters.lost_by_gaps = self.loss.add(us, az, modes)
        except Exception as err:  # noqa: BLE001 - loss estimation must never stop writing
            self._error(f"loss estimate failed: {err}")
        if self.preview is not None:
            try:
                self.preview(packets, stamps)
            except Exception as err:  # noqa: BLE001 - nor may the live view
                self._error(f"live view: {type(err).__name__}: {err}")

    def _store_invalid(self, packets: np.ndarray, stamps: np.ndarray) -> None:
        """Keep invalid packets apart, up to INVALID_KEEP_PER_S, so garbage never mixes with data and a
        packet the check wrongly refused is still on disk; a flood beyond that is only counted."""
        self.counters.invalid += len(stamps)
        second = int(stamps[0]) // 1_000_000_000
        window, stored = self._invalid_window if self._invalid_window[0] == second else (second, 0)
        keep = min(len(stamps), max(INVALID_KEEP_PER_S - stored, 0))
        self._invalid_window = (window, stored + keep)
        if keep:
            self._writer.write_velodyne_scan(packets[:keep], stamps[:keep], frame_id=self.frame_id,
                                             topic=INVALID_TOPIC)
            self.counters.invalid_stored += keep

    def _handle(self, item: tuple) -> None:
        kind = item[0]
        self._behind_ns = max(self._behind_ns, item[3] if kind == IMAGE else item[1])
        if kind == LIDAR:
            if self._batch_stamps and item[1] - self._batch_stamps[0] >= SCAN_SLICE_NS:
                self._flush_batch()
            self._batch.append(item[2])
            self._batch_stamps.append(item[1])
            return
        if kind == POSITION:
            self._writer.write_position_packet(item[2], item[1])
            self.counters.position_packets += 1
        elif kind == IMAGE:
            _k, camera, jpeg, stamp, exposure = item
            with self.pending_lock:
                self.image_bytes_pending -= len(jpeg)
            self._writer.write_compressed_image(camera, jpeg, stamp)
            if exposure is not None:  # what the device reported with the frame (`cameras.FrameSource.exposure`)
                self._writer.write_camera_exposure(camera, stamp, *exposure)
            self.counters.images[camera] = self.counters.images.get(camera, 0) + 1
        elif kind == DIAGNOSTICS:
            self._writer.write_diagnostics(item[1], item[2])
        self._dirty = True

    def _stalled(self) -> bool:
        """No LiDAR packet for two slices of the stream's own time. While the writer works off a backlog the
        clock is the newest item's receive stamp, not now: otherwise every packet of the backlog would be
        written as a message of its own, which slows the writer further."""
        if not self._batch_stamps:
            return False
        clock = self._behind_ns if not self.q.empty() else max(self._behind_ns, time.time_ns())
        return clock - self._batch_stamps[0] >= 2 * SCAN_SLICE_NS

    def _error(self, message: str) -> None:
        self.counters.errors += 1
        self.counters.last_error = message

    # ---------------------------------------------------------------- loop
    def run(self) -> None:
        last_chunk = last_sync = last_diag = time.monotonic()
        stopping = False
        while True:
            try:
                item = self.q.get(timeout=0.05)
            except queue.Empty:
                item = None
            try:
                if item is not None:
                    if item[0] == STOP:
                        stopping = True
                    else:
                        self._handle(item)
                now = time.monotonic()
                if self._stalled():
                    self._flush_batch()  # a stalled sensor still gets its last packets written
                if now - last_diag >= 1.0:
                    last_diag = now
                    stamp = time.time_ns()
                    self._writer.write_diagnostics(stamp, self.diagnostics())
                    self._write_camera_infos(stamp)
                if now - last_chunk >= CHUNK_MAX_S and self._dirty:
                    sync = now - last_sync >= FSYNC_EVERY_S
                    self._writer.flush_chunk(fsync=sync)
                    last_chunk, self._dirty = now, False
                    last_sync = now if sync else last_sync
                self._maybe_split()
            except OSError as err:  # disk full or gone: nothing more can be written; stop cleanly
                self.on_fatal(f"cannot write {self._writer.path}: {err.strerror or err}")
                stopping = True
            except Exception as err:  # noqa: BLE001 - one bad message must not end the recording
                self._error(f"{type(err).__name__}: {err}")
            if stopping:
                break
        self.close()

    def close(self) -> None:
        """Write what is left and finalise the current file."""
        try:
            self._flush_batch()
            self.counters.lost_by_gaps = self.loss.finish()
            if self._writer is not None:
                self._writer.write_diagnostics(time.time_ns(), self.diagnostics())
                self._writer.finish()
                self.counters.bytes_current = self._writer.path.stat().st_size
        except OSError as err:
            self.on_fatal(f"cannot finalise {self._writer.path}: {err.strerror or err}; "
                          f"run `litmap recover` on it")
