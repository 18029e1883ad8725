"""`litmap export`: one file per rotation, as VeloView's "save frames" does, for other tools."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recorder.recording.output import OutputError, is_input
from recorder.velodyne import Scan, load_calibration

from .source import SourceError, open_lidar

FORMATS = ("npz", "ply", "csv")

_PLY_FIELDS = [
    ("x", "<f4", "float"), ("y", "<f4", "float"), ("z", "<f4", "float"),
    ("intensity", "u1", "uchar"), ("ring", "<u2", "ushort"), ("azimuth", "<u2", "ushort"),
    ("time", "<f8", "double"), ("return_type", "u1", "uchar"),
]


@dataclass
class ExportReport:
    files: list[Path] = field(default_factory=list)
    points: int = 0
    model: str = ""
    model_source: str = ""
    problems: list[str] = field(default_factory=list)


def _records(scan: Scan) -> np.ndarray:
    rec = np.empty(len(scan), dtype=[(n, t) for n, t, _ in _PLY_FIELDS])
    rec["x"], rec["y"], rec["z"] = scan.xyz[:, 0], scan.xyz[:, 1], scan.xyz[:, 2]
    for name in ("intensity", "ring", "azimuth", "time", "return_type"):
        rec[name] = getattr(scan, name)
    return rec


def write_npz(scan: Scan, path: Path) -> None:
    np.savez(path, xyz=scan.xyz, intensity=scan.intensity, ring=scan.ring, time=scan.time,
             return_type=scan.return_type, azimuth=scan.azimuth, laser=scan.laser, stamp=np.float64(scan.stamp))


def write_ply(scan: Scan, path: Path) -> None:
    """Binary little-endian PLY with every per-point field as a vertex property."""
    header = ["ply", "format binary_little_endian 1.0", f"comment litmap scan {scan.index} stamp {scan.stamp:.6f}",
              f"element vertex {len(scan)}"]
    header += [f"property {ply} {name}" for name, _, ply in _PLY_FIELDS]
    header.append("end_header")
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(_records(scan).tobytes())


def write_csv(scan: Scan, path: Path) -> None:
    rec = _records(scan)
    names = [n for n, _, _ in _PLY_FIELDS]
    fmt = ["%.4f", "%.4f", "%.4f", "%d", "%d", "%d", "%.6f", "%d"]
    np.savetxt(path, np.column_stack([rec[n].astype(np.float64) for n in names]), fmt=fmt,
               delimiter=",", header=",".join(names), comments="")


WRITERS: dict[str, Callable[[Scan, Path], None]] = {"npz": write_npz, "ply": write_ply, "csv": write_csv}


def read_ply(path: Path) -> np.ndarray:
    """The structured vertex array of a PLY written by `write_ply` (for tests and round trips)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    return np.frombuffer(data[end:], dtype=[(n, t) for n, t, _ in _PLY_FIELDS])


def export_scans(
    recording: str | Path, out_dir: str | Path, *, fmt: str = "npz", model: str | None = None,
    calibration: str | Path | None = None, cut_angle: float | None = None, time_source: str = "host",
    progress: Callable[[int], None] | None = None, salvage_suspect: bool = False, replace: Sequence[Path] = (),
) -> ExportReport:
    """Decode every rotation of `recording` and write it to `out_dir/frame_00000.<fmt>` …; `replace`
    lists an earlier export's files, removed once the input has been opened and its model resolved."""
    if fmt not in WRITERS:
        raise ValueError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    out = Path(out_dir)
    if is_input(out, [Path(recording)]) is not None:
        raise OutputError(f"{out}: is the input {recording}; refusing to write over it")
    source = open_lidar(recording, salvage_suspect=salvage_suspect)
    sensor, origin = source.resolve_model(model)
    if calibration:
        sensor = load_calibration(calibration, sensor)
    out.mkdir(parents=True, exist_ok=True)
    for old in replace:
        old.unlink(missing_ok=True)
    report = ExportReport(model=sensor.name, model_source=origin)
    write = WRITERS[fmt]
    for scan in source.scans(sensor, cut_angle, time_source):
        path = out / f"frame_{scan.index:05d}.{fmt}"
        write(scan, path)
        report.files.append(path)
        report.points += len(scan)
        if progress:
            progress(1)
    report.problems.extend(source.problems)
    if not report.files:  # an empty folder and exit 0 would read as "exported"
        found = f"; found {source.found}" if source.found else ""
        why = f" ({source.problems[0]})" if source.problems else ""
        raise SourceError(f"{recording}: no valid Velodyne data packets to export{found}{why}")
    return report
