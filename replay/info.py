"""`litmap info`: what a recording or capture holds, and how healthy its streams are."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np

from calib.lidar_models import models_fitting_interval
from recorder.recording import (
    INVALID_TOPIC,
    META_LIDAR_MODEL,
    METADATA_NAME,
    POSITION_TOPIC,
    VELODYNE_TOPIC,
    RecordingReader,
    camera_of_topic,
    decode_position_packet,
    decode_velodyne_scan,
)
from recorder.recording import MAGIC as MCAP_MAGIC
from recorder.velodyne import POSITION_PACKET_SIZE, PacketFields, PacketProblems, decode_position_packets, get_model
from recorder.velodyne.health import header_fields, stream_stats, velodyne_stats
from recorder.velodyne.packet import check_packets

from .source import SourceError, open_lidar


class LidarTally:
    """Header fields of the valid packets of a stream, and counts of the invalid ones by reason, so
    rates, rotation and loss are computed from real packets only (random 1206-byte garbage once made
    `info` report 218,741,680 lost packets at 0.002 Hz)."""

    def __init__(self) -> None:
        self.parts: list[tuple[np.ndarray, ...]] = []
        self.problems = PacketProblems()
        self.seen = 0

    def add(self, raw: np.ndarray, stamps_s: np.ndarray) -> None:
        fields = PacketFields(raw)
        ok, problems = check_packets(fields)
        self.problems.extend(problems, offset=self.seen)
        self.seen += len(raw)
        if ok.any():
            az, us, mode, product = header_fields(raw[ok] if not ok.all() else raw)
            self.parts.append((az, us, np.asarray(stamps_s)[ok], mode, product))

    def stats(self) -> dict[str, Any]:
        if not self.parts:
            out: dict[str, Any] = {"packets": 0}
        else:
            az, us, st, modes, prods = (np.concatenate(x) for x in zip(*self.parts))
            out = velodyne_stats(az, us, st, modes, prods)
        p = self.problems
        out["invalid_packets"] = p.count
        if p.count:
            out["invalid_by_reason"] = {"bad block flag": len(p.bad_flag), "impossible azimuth": len(p.bad_azimuth),
                                        "unknown return-mode or product byte": len(p.bad_header)}
        return out


def _position_info(packets: list[tuple[bytes, float]]) -> dict[str, Any]:
    raw = [np.frombuffer(d, np.uint8) for d, _ in packets if len(d) == POSITION_PACKET_SIZE]
    stamps = [t for d, t in packets if len(d) == POSITION_PACKET_SIZE]
    if not raw:
        return {"packets": 0}
    fixes = decode_position_packets(np.stack(raw))
    span = stamps[-1] - stamps[0]
    pps: dict[str, int] = {}
    for fix in fixes:
        pps[fix.pps] = pps.get(fix.pps, 0) + 1
    valid = [f for f in fixes if f.valid]
    info: dict[str, Any] = {
        "packets": len(fixes), "rate_hz": (len(fixes) - 1) / span if span > 0 else None,
        "pps": pps, "valid_fixes": len(valid),
    }
    if valid:
        info["last_fix"] = {"latitude": valid[-1].latitude, "longitude": valid[-1].longitude, "utc": valid[-1].utc}
    return info


def _image_stamp_s(data: bytes | memoryview) -> float | None:
    """A CompressedImage's header stamp, read from its CDR bytes (no decoding of the image)."""
    if len(data) < 12:
        return None
    sec, nsec = struct.unpack_from("<iI", data, 4)
    return sec + nsec * 1e-9


def _mcap_info(path: Path, salvage_suspect: bool) -> tuple[dict[str, Any], LidarTally, list]:
    """One pass over every message: topic counts, the lidar tally, camera stamps and position packets.
    Every chunk is read (and its CRC checked), so the counts are those `recover` would find."""
    info: dict[str, Any] = {}
    tally = LidarTally()
    cameras: dict[str, list[float]] = {}
    positions: list[tuple[bytes, float]] = []
    topics: dict[str, list] = {}
    invalid_stored = 0
    with RecordingReader(path, salvage_suspect=salvage_suspect) as reader:
        for msg in reader.messages():
            t = topics.setdefault(msg.topic, [msg.schema_name, 0, msg.log_time_ns, msg.log_time_ns])
            t[1] += 1
            t[2], t[3] = min(t[2], msg.log_time_ns), max(t[3], msg.log_time_ns)
            try:
                if msg.topic == VELODYNE_TOPIC:
                    packets, stamps, _h, _f = decode_velodyne_scan(msg.data)
                    tally.add(packets, stamps * 1e-9)
                elif msg.topic == INVALID_TOPIC:
                    invalid_stored += len(decode_velodyne_scan(msg.data)[1])
                elif msg.topic == POSITION_TOPIC:
                    data, stamp_ns = decode_position_packet(msg.data)
                    positions.append((data, stamp_ns * 1e-9))
                elif (camera := camera_of_topic(msg.topic)) is not None:
                    stamp = _image_stamp_s(msg.data)
                    if stamp is not None:
                        cameras.setdefault(camera, []).append(stamp)
            except (ValueError, struct.error) as err:
                reader._bad_message(msg, err)
        info["truncated"] = reader.truncated
        info["damaged"] = reader.damaged
        if reader.suspect_messages:
            info["suspect_messages"] = reader.suspect_messages
        metadata = reader.metadata()
        problems = list(reader.problems)
    info["metadata"] = {k: {kk: vv for kk, vv in v.items() if kk != "rig"} for k, v in metadata.items()}
    if topics:
        start = min(t[2] for t in topics.values())
        info["start_s"] = start * 1e-9
        info["duration_s"] = (max(t[3] for t in topics.values()) - start) * 1e-9
    info["topics"] = {name: {"type": t[0], "messages": t[1], "rate_hz": _rate(t[1], t[2], t[3])}
                      for name, t in topics.items()}
    info["cameras"] = {cam: stream_stats(np.array(st)) for cam, st in sorted(cameras.items())}
    if invalid_stored:
        info["invalid_stored"] = invalid_stored
    imported = metadata.get(METADATA_NAME + "_import", {})
    if imported.get("truncated") == "true" or imported.get("damaged") == "true":
        problems += [f"import: {line}" for line in imported.get("problems", "").splitlines()
                     if line.strip()] or ["import: the input was truncated or damaged"]
    info["problems"] = problems
    return info, tally, positions


def recording_info(path: str | Path, model: str | None = None, *, salvage_suspect: bool = False) -> dict[str, Any]:
    """Everything `litmap info` reports, as plain data (the --json output)."""
    path = Path(path)
    if not path.is_file():
        raise SourceError(f"{path}: not a file")
    with open(path, "rb") as f:
        is_mcap = f.read(8) == MCAP_MAGIC
    if is_mcap:  # every topic, whether or not the recording has LiDAR data
        info: dict[str, Any] = {"file": str(path), "format": "mcap"}
        found, tally, positions = _mcap_info(path, salvage_suspect)
        info.update(found)
        file_meta = found["metadata"]
    else:
        source = open_lidar(path)
        info = {"file": str(path), "format": source.kind}
        file_meta = {}
        tally = LidarTally()
        for raw, stamps in source.batches():
            tally.add(raw, stamps)
        positions = list(source.position_packets())
        info["problems"] = list(dict.fromkeys(source.problems))
        if not tally.seen:
            info["problems"].append(f"{path}: no Velodyne data packets on UDP port {source.data_port}; "
                                    f"found {source.found or 'nothing else'}")
    lidar = tally.stats()
    if info.get("invalid_stored"):
        lidar["invalid_stored_apart"] = info.pop("invalid_stored")
    meta_model = model or file_meta.get(METADATA_NAME, {}).get(META_LIDAR_MODEL)
    lidar["model"] = get_model(meta_model).name if meta_model else lidar.get("product_byte_model")
    if lidar.get("packet_interval_us"):
        fitting = [m.name for m in models_fitting_interval(lidar["packet_interval_us"], lidar["return_mode"] == "dual")]
        if fitting and lidar["model"] not in fitting:
            lidar["note"] = (f"packet interval {lidar['packet_interval_us']:.0f} µs fits {' or '.join(fitting)}, "
                             f"not {lidar['model']}: pass --model")
    if lidar["invalid_packets"]:
        info["problems"].append(tally.problems.message(str(path)).replace("skipped", "not counted:", 1))
    info["lidar"] = lidar
    info["position"] = _position_info(positions)
    info["problems"] = list(dict.fromkeys(info["problems"]))
    if not info["problems"]:
        del info["problems"]
    return info


def _rate(count: int, first_ns: int, last_ns: int) -> float | None:
    return (count - 1) / ((last_ns - first_ns) * 1e-9) if count > 1 and last_ns > first_ns else None


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3f}" if abs(value) < 1e5 else f"{value:.1f}"
    return str(value)


def format_info(info: dict[str, Any]) -> str:
    """The human-readable report."""
    flags = "".join(f", {flag.upper()}" for flag in ("truncated", "damaged") if info.get(flag))
    lines = [f"{info['file']}  ({info['format']}{flags})"]
    if "duration_s" in info:
        lines.append(f"  duration   {info['duration_s']:.3f} s")
    if info.get("topics"):
        lines.append("  topics")
        width = max(len(t) for t in info["topics"])
        for topic, t in sorted(info["topics"].items()):
            rate = f"{t['rate_hz']:.2f} Hz" if t["rate_hz"] else "-"
            lines.append(f"    {topic:<{width}}  {t['messages']:>8} msgs  {rate:>11}  {t['type']}")
    lidar = info["lidar"]
    lines.append("  lidar")
    keys = ["model", "product_byte", "return_mode", "packets", "packet_rate_hz", "rotation_hz", "rpm",
            "estimated_lost_packets", "estimated_loss_percent", "lost_packets_by_timestamp",
            "lost_packets_by_azimuth", "invalid_packets", "invalid_stored_apart", "note"]
    for key in keys:
        if key in lidar and lidar[key] is not None:
            lines.append(f"    {key.replace('_', ' '):<26} {_fmt(lidar[key])}")
    for gap in lidar.get("receive_gaps", []):
        lines.append(f"    gap of {gap['length_s']:.3f} s at +{gap['after_s']:.3f} s")
    for camera, c in info.get("cameras", {}).items():
        rate = f"{c['rate_hz']:.2f} fps" if c.get("rate_hz") else "-"
        lines.append(f"  camera {camera}: {c['messages']} frames, {rate}, "
                     f"{c.get('estimated_dropped', 0)} dropped in {c.get('gaps', 0)} gap(s)")
    pos = info["position"]
    if pos.get("packets"):
        lines.append(f"  position   {pos['packets']} packets, {_fmt(pos.get('rate_hz'))} Hz, PPS {pos['pps']}, "
                     f"{pos['valid_fixes']} valid GPS fixes")
    for problem in info.get("problems", []):
        lines.append(f"  warning    {problem}")
    return "\n".join(lines)


__all__ = ["recording_info", "format_info"]
