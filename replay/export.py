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


# ------------------------------------------------------------------------------------- map exports

MAP_SUFFIXES = (".ply", ".las", ".laz")


def write_map(points, path: Path) -> Path:
    """The coloured map (`mapping.colour_map.MapPoints`) as PLY (Open3D: x y z, red green blue) or LAS/LAZ
    (laspy: point format 2, 16-bit RGB, millimetre scale), metres in the map frame; CloudCompare reads all."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MAP_SUFFIXES:
        raise ValueError(f"{path}: write the map as {', '.join(MAP_SUFFIXES)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".ply":
        import open3d as o3d

        cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor(points.xyz.astype(np.float32)))
        cloud.point["colors"] = o3d.core.Tensor(points.rgb.astype(np.uint8))
        if not o3d.t.io.write_point_cloud(str(path), cloud, write_ascii=False):
            raise OSError(f"{path}: Open3D could not write the map")
        return path
    import laspy

    header = laspy.LasHeader(point_format=2, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.floor(points.xyz.min(0)) if len(points.xyz) else np.zeros(3)
    las = laspy.LasData(header)
    las.x, las.y, las.z = points.xyz[:, 0], points.xyz[:, 1], points.xyz[:, 2]
    rgb16 = points.rgb.astype(np.uint16) * 257  # 8 → 16 bit, 255 → 65535
    las.red, las.green, las.blue = rgb16[:, 0], rgb16[:, 1], rgb16[:, 2]
    las.write(str(path))  # .laz compresses through the lazrs backend
    return path


TRAJECTORY_SUFFIXES = (".csv", ".txt", ".tum")


def write_tum(times: list[float], poses: list[np.ndarray], path: Path) -> Path:
    """The trajectory as TUM rows (time x y z qx qy qz qw: what evo and other trajectory tools read):
    space-separated for .txt/.tum, comma-separated with a header line for .csv (spreadsheets)."""
    from scipy.spatial.transform import Rotation

    path = Path(path)
    p = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    quat = Rotation.from_matrix(p[:, :3, :3]).as_quat() if len(p) else np.zeros((0, 4))  # x, y, z, w
    rows = np.column_stack([np.asarray(times, np.float64), p[:, :3, 3], quat])
    comma = path.suffix.lower() == ".csv"
    np.savetxt(path, rows, fmt="%.9f" if comma else "%.6f", delimiter="," if comma else " ",
               header="timestamp,tx,ty,tz,qx,qy,qz,qw" if comma else "timestamp tx ty tz qx qy qz qw",
               comments="" if comma else "# ")
    return path


def read_tum(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A trajectory written by `write_tum` (or any TUM file) → times (N,), poses (N, 4, 4)."""
    from scipy.spatial.transform import Rotation

    path = Path(path)
    comma = path.suffix.lower() == ".csv"
    rows = np.loadtxt(path, comments="#", delimiter="," if comma else None, skiprows=1 if comma else 0, ndmin=2)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(rows[:, 4:8]).as_matrix()
    poses[:, :3, 3] = rows[:, 1:4]
    return rows[:, 0], poses
