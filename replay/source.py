"""Velodyne packets from whatever the user points at: a litmap MCAP recording or a pcap/pcapng capture."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calib.lidar_models import models_fitting_interval
from recorder.imports import ImportFormatError, ImportReport, detect_format
from recorder.recording import MAGIC as MCAP_MAGIC
from recorder.recording import META_LIDAR_MODEL, METADATA_NAME, VELODYNE_TOPIC, RecordingReader
from recorder.recording.index import RecordIndex
from recorder.velodyne import (
    PACKET_SIZE,
    RETURN_DUAL,
    PacketFields,
    Scan,
    ScanAssembler,
    SensorModel,
    get_model,
    model_from_product_id,
)
from recorder.velodyne.packet import valid_packets

BATCH_PACKETS = 8192
FIRST_BATCH_PACKETS = 1024  # the sensor model is told from the first valid packets: 1.4 s of a Puck, not 11
NAMED_MODEL_PACKETS = 4 * BATCH_PACKETS  # a model named is checked against this many packets, no more


class SourceError(Exception):
    """An input that holds no Velodyne data litmap can read; one line naming the file."""


@dataclass
class LidarSource:
    """Packets of one input, read in batches so hours of data never sit in memory at once."""

    path: Path
    kind: str  # "mcap" or "capture"
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    found: str = ""  # what a capture held besides Velodyne data (for "no data" errors)
    data_port: int = 2368
    position_port: int = 8308
    salvage_suspect: bool = False  # read chunks that fail their CRC message by message (mcap)
    skipped: int = 0  # messages of the LiDAR topic whose payload is damaged (mcap)
    # the file's scan (mcap): every pass over the packets, and the replay's camera frames, read it from there
    index: RecordIndex | None = field(default=None, repr=False, compare=False)

    def _problem(self, line: str) -> None:
        if line and line not in self.problems:
            self.problems.append(line)

    def batches(self, size: int = BATCH_PACKETS) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """(packets (N, 1206) uint8, receive stamps (N,) float64 s), in time order, `size` packets a batch
        (the last one fewer)."""
        if self.kind == "mcap":
            yield from self._mcap_batches(size)
        else:
            yield from self._capture_batches(size)

    def scans(self, model: SensorModel, cut_angle: float | None = None, time_source: str = "host") -> Iterator[Scan]:
        """Every rotation, decoded; corrupt packets end up as one line in `problems`."""
        assembler = ScanAssembler(model, cut_angle, time_source=time_source)
        for raw, stamps in self.batches():
            yield from assembler.scans(raw, stamps)  # one scan at a time: its memory is reused once let go
        yield from assembler.finish()
        self._problem(assembler.problems.message(str(self.path)))

    def position_packets(self) -> Iterator[tuple[bytes, float]]:
        if self.kind == "mcap":
            with self.reader() as reader:
                for data, stamp_ns in reader.position_packets():
                    yield data, stamp_ns * 1e-9
        else:
            for kind, payload, stamp_ns in self._capture_packets(ImportReport(str(self.path), "")):
                if kind == "position":
                    yield bytes(payload), stamp_ns * 1e-9

    def _capture_packets(self, report: ImportReport):
        from recorder.imports.pcap import velodyne_packets

        return velodyne_packets(self.path, report, data_port=self.data_port, position_port=self.position_port)

    def reader(self) -> RecordingReader:
        """A reader of the recording (mcap) that takes the file's scan from `index` (and keeps a new one, where
        the file had changed since)."""
        reader = RecordingReader(self.path, salvage_suspect=self.salvage_suspect, index=self.index)
        self.index = reader.index
        return reader

    def _mcap_batches(self, size: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        with self.reader() as reader:
            raw, stamps, count = [], [], 0
            for packets, stamps_ns, _log in reader.velodyne_messages():
                raw.append(packets)
                stamps.append(stamps_ns)
                count += len(packets)
                if count >= size:
                    yield np.concatenate(raw), np.concatenate(stamps) * 1e-9
                    raw, stamps, count = [], [], 0
            if raw:
                yield np.concatenate(raw), np.concatenate(stamps) * 1e-9
            for line in reader.problems:
                self._problem(line)
            self.skipped = max(self.skipped, reader.undecodable)  # read once per pass, counted once

    def _capture_batches(self, size: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        report = ImportReport(str(self.path), "")
        payloads: list[bytes] = []
        stamps: list[int] = []
        for kind, payload, stamp_ns in self._capture_packets(report):
            if kind != "data":
                continue
            payloads.append(bytes(payload))
            stamps.append(stamp_ns)
            if len(payloads) >= size:
                yield _stack(payloads), np.array(stamps, dtype=np.float64) * 1e-9
                payloads, stamps = [], []
        if payloads:
            yield _stack(payloads), np.array(stamps, dtype=np.float64) * 1e-9
        for line in report.problems:
            self._problem(line)
        if report.ignored.get("wrong_size"):
            self._problem(f"{self.path}: skipped {report.ignored['wrong_size']} packet(s) of the wrong size on the "
                          "Velodyne ports")
        self.found = report.found()

    def resolve_model(self, name: str | None) -> tuple[SensorModel, str]:
        """The model to decode with and where that choice came from (flag, recording, product byte). A model
        whose packet rate the packets do not have is refused however it was chosen: the rate follows the
        firing cycle, whatever the spin rate, so a 16-laser stream is never decoded as a 32-laser one."""
        meta_model = self.metadata.get(METADATA_NAME, {}).get(META_LIDAR_MODEL)
        # a model named is checked against the first packets only (`NAMED_MODEL_PACKETS`): a file of garbage
        # is not read through once more before it is read for real
        chosen = name or meta_model
        raw = self._first_valid(NAMED_MODEL_PACKETS if chosen else None)
        fields = None if raw is None else PacketFields(raw)
        if chosen:
            model = get_model(chosen)
            source, claim = ("--model", "") if name else ("recording metadata", "the recording says")
        elif raw is None:
            found = f"; found {self.found}" if self.kind == "capture" and self.found else ""
            raise SourceError(f"{self.path}: no valid Velodyne data packets found{found}")
        else:
            product = int(fields.product_id[0])
            model = model_from_product_id(product)
            source = f"product byte 0x{product:02X}"
            claim = f"{source} says"
        fitting = _models_fitting(fields) if fields is not None and len(raw) >= 3 else []
        if fitting and model not in fitting:
            fits = " or ".join(m.name for m in fitting)
            raise SourceError(f"{self.path}: the packet rate fits {fits}, not --model {model.name}" if name else
                              f"{self.path}: {claim} {model.name}, but the packet rate fits {fits}; pass --model")
        return model, source

    def _first_valid(self, packets: int | None = None) -> np.ndarray | None:
        """The valid packets of the first small batch that has any (the product byte and packet rate of
        garbage mean nothing), looking at no more than about `packets` packets when given."""
        seen = 0
        for raw, _stamps in self.batches(FIRST_BATCH_PACKETS):
            if packets is not None and seen >= packets:
                break
            seen += len(raw)
            ok = valid_packets(raw)
            if ok.any():
                return raw[ok]
        return None


def _stack(payloads: list[bytes]) -> np.ndarray:
    return np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(-1, PACKET_SIZE)


def open_lidar(path: str | Path, *, data_port: int = 2368, position_port: int = 8308,
               salvage_suspect: bool = False) -> LidarSource:
    """Open a recording or capture for reading Velodyne packets."""
    path = Path(path)
    if not path.exists():
        raise SourceError(f"{path}: no such file")
    if path.is_file():
        with open(path, "rb") as f:
            head = f.read(8)
        if head == MCAP_MAGIC:
            with RecordingReader(path, salvage_suspect=salvage_suspect) as reader:
                meta = reader.metadata()
                summary = reader.summary()
                if VELODYNE_TOPIC not in summary.topics:
                    why = f" ({summary.problems[0]})" if summary.problems else ""
                    raise SourceError(f"{path}: recording has no readable {VELODYNE_TOPIC} messages{why}")
            return LidarSource(path, "mcap", meta, data_port=data_port, position_port=position_port,
                               salvage_suspect=salvage_suspect, index=reader.index)
    try:
        fmt = detect_format(path)
    except ImportFormatError as err:
        raise SourceError(str(err)) from None
    if fmt not in ("pcap", "pcapng"):
        raise SourceError(f"{path}: a {fmt} — run `litmap import` on it first")
    return LidarSource(path, "capture", data_port=data_port, position_port=position_port)


def _models_fitting(fields: PacketFields) -> list[SensorModel]:
    """The models whose packet interval the packets' own clock shows."""
    interval = float(np.median(np.diff(fields.timestamp.astype(np.int64))))
    return models_fitting_interval(interval, bool(fields.return_mode[0] == RETURN_DUAL))
