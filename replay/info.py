"""`litmap info`: what a recording or capture holds, and how healthy its streams are."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from calib.lidar_models import models_fitting_interval
from recorder.recording import META_LIDAR_MODEL, METADATA_NAME, RecordingReader
from recorder.velodyne import decode_position_packets, get_model
from recorder.velodyne.health import header_fields, stream_stats, velodyne_stats

from .source import LidarSource, SourceError, open_lidar


def _lidar_info(source: LidarSource) -> dict[str, Any]:
    az, us, st, modes, prods = [], [], [], [], []
    for raw, stamps in source.batches():
        first_azimuth, sensor_us, mode, product = header_fields(raw)
        az.append(first_azimuth)
        us.append(sensor_us)
        modes.append(mode)
        prods.append(product)
        st.append(stamps)
    if not st:
        return {"packets": 0}
    return velodyne_stats(*(np.concatenate(x) for x in (az, us, st, modes, prods)))


def _position_info(source: LidarSource) -> dict[str, Any]:
    raw, stamps = [], []
    for data, stamp in source.position_packets():
        raw.append(np.frombuffer(data, dtype=np.uint8))
        stamps.append(stamp)
    if not raw:
        return {"packets": 0}
    fixes = decode_position_packets(np.stack(raw))
    span = stamps[-1] - stamps[0]
    pps = {}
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


def recording_info(path: str | Path, model: str | None = None) -> dict[str, Any]:
    """Everything `litmap info` reports, as plain data (the --json output)."""
    source = open_lidar(path) if Path(path).is_file() else None
    if source is None:
        raise SourceError(f"{path}: not a file")
    info: dict[str, Any] = {"file": str(path), "format": source.kind}
    if source.kind == "mcap":
        with RecordingReader(source.path) as reader:
            summary = reader.summary()
            info["truncated"] = summary.truncated
            if summary.problem:
                info["problem"] = summary.problem
            info["metadata"] = {k: {kk: vv for kk, vv in v.items() if kk != "rig"} for k, v in summary.metadata.items()}
            if summary.start_ns is not None:
                info["start_s"] = summary.start_ns * 1e-9
                info["duration_s"] = (summary.end_ns - summary.start_ns) * 1e-9
            info["topics"] = {
                t.topic: {"type": t.schema_name, "messages": t.message_count,
                          "rate_hz": _rate(t.message_count, t.first_log_time_ns, t.last_log_time_ns)}
                for t in summary.topics.values()
            }
            cameras = {}
            for camera in reader.cameras():
                stamps = [img.stamp_ns * 1e-9 for img in reader.images(camera)]
                cameras[camera] = stream_stats(np.array(stamps))
            info["cameras"] = cameras
    lidar = _lidar_info(source)
    meta_model = model or source.metadata.get(METADATA_NAME, {}).get(META_LIDAR_MODEL)
    lidar["model"] = get_model(meta_model).name if meta_model else lidar.get("product_byte_model")
    if lidar.get("packet_interval_us"):
        fitting = [m.name for m in models_fitting_interval(lidar["packet_interval_us"], lidar["return_mode"] == "dual")]
        if fitting and lidar["model"] not in fitting:
            lidar["note"] = (f"packet interval {lidar['packet_interval_us']:.0f} µs fits {' or '.join(fitting)}, "
                             f"not {lidar['model']}: pass --model")
    info["lidar"] = lidar
    info["position"] = _position_info(source)
    if source.problems:
        info["problems"] = source.problems
    return info


def _rate(count: int, first_ns: int, last_ns: int) -> float | None:
    return (count - 1) / ((last_ns - first_ns) * 1e-9) if count > 1 and last_ns > first_ns else None


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3f}" if abs(value) < 1e5 else f"{value:.1f}"
    return str(value)


def format_info(info: dict[str, Any]) -> str:
    """The human-readable report."""
    lines = [f"{info['file']}  ({info['format']}{', TRUNCATED' if info.get('truncated') else ''})"]
    if "duration_s" in info:
        lines.append(f"  duration   {info['duration_s']:.3f} s")
    if info.get("problem"):
        lines.append(f"  problem    {info['problem']}")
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
            "lost_packets_by_azimuth", "note"]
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
