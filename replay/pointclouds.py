"""One LiDAR scan from a file, for users with a scan and photos but no recording (`litmap colourise`).

PCD (ascii, binary, binary_compressed, through Open3D), PLY (litmap's own export or any PLY Open3D reads),
litmap's npz export, and KITTI `.bin` (float32 x, y, z, intensity). A file without a ring field gets its
rings from the points' elevation angles (a spinning LiDAR fires each laser at one fixed elevation). Points
are ordered ring by ring in firing order (the file's own order when it sweeps round, as a decoded rotation
does; else by azimuth), the order the colouring stage's neighbourhoods assume.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib.types import Scan

SCAN_SUFFIXES = (".pcd", ".ply", ".npz", ".bin")


class ScanFileError(ValueError):
    """A scan file that cannot be read; the message names the file."""


def _azimuth_cdeg(xyz: np.ndarray) -> np.ndarray:
    """The sensor's azimuth (clockwise seen from above, 0.01°) of each point."""
    az = np.degrees(np.arctan2(-xyz[:, 1].astype(np.float64), xyz[:, 0])) % 360.0
    return np.minimum(np.rint(az * 100), 35999).astype(np.uint16)


def estimate_rings(xyz: np.ndarray, bin_deg: float = 0.05) -> np.ndarray:
    """Ring index (0 = lowest beam) from elevation angles: beams show as peaks of the elevation histogram;
    each point joins the nearest peak."""
    elev = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1]))).astype(np.float64)
    if len(elev) == 0:
        return np.zeros(0, np.uint16)
    lo, hi = float(elev.min()), float(elev.max())
    edges = np.arange(lo, hi + 2 * bin_deg, bin_deg)
    hist, _ = np.histogram(elev, edges)
    smooth = np.convolve(hist, np.ones(3) / 3, mode="same")
    peaks = np.flatnonzero((smooth[1:-1] > smooth[:-2]) & (smooth[1:-1] >= smooth[2:])
                           & (smooth[1:-1] >= max(3.0, 0.02 * smooth.max()))) + 1
    if len(peaks) == 0:
        return np.zeros(len(elev), np.uint16)
    centres = 0.5 * (edges[peaks] + edges[peaks + 1])
    return np.abs(elev[:, None] - centres[None, :]).argmin(1).astype(np.uint16)


def _in_firing_order(azimuth: np.ndarray, ring: np.ndarray) -> bool:
    """True when, ring by ring, the points sweep round once (as a decoded rotation does: at most one wrap
    through 0° per ring, a few backward steps from dual returns aside)."""
    same = ring[1:] == ring[:-1]
    step = np.diff(azimuth.astype(np.int64))[same]
    backwards = ((step < 0) & (step > -18000)).sum()
    return backwards <= max(4, 0.002 * len(azimuth))


def _scan(xyz: np.ndarray, intensity: np.ndarray | None, ring: np.ndarray | None, time: np.ndarray | None,
          stamp: float = 0.0) -> Scan:
    xyz = np.asarray(xyz, np.float32).reshape(-1, 3)
    keep = np.isfinite(xyz).all(1) & (np.abs(xyz).sum(1) > 0)  # drop NaN and (0, 0, 0): points without a return
    xyz = xyz[keep]
    n = len(xyz)
    ring = estimate_rings(xyz) if ring is None else np.asarray(ring).reshape(-1)[keep].astype(np.uint16)
    if intensity is None:
        intensity = np.zeros(n, np.uint8)
    else:
        i = np.asarray(intensity, np.float64).reshape(-1)[keep]
        intensity = np.clip(np.rint(i * (255.0 if i.max(initial=0) <= 1.0 else 1.0)), 0, 255).astype(np.uint8)
    time = np.zeros(n) if time is None else np.asarray(time, np.float64).reshape(-1)[keep]
    azimuth = _azimuth_cdeg(xyz)
    order = np.argsort(ring, kind="stable")
    if not _in_firing_order(azimuth[order], ring[order]):
        order = np.lexsort((azimuth, ring))
    return Scan(index=0, stamp=stamp, xyz=xyz[order], intensity=intensity[order], ring=ring[order],
                laser=ring[order].astype(np.uint8), azimuth=azimuth[order], time=time[order],
                return_type=np.ones(n, np.uint8), packet_count=0)


def read_scan(path: str | Path) -> Scan:
    """The scan in `path` (see the module docstring for the formats)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise ScanFileError(f"{path}: no such file")
    if suffix not in SCAN_SUFFIXES:
        raise ScanFileError(f"{path}: unknown scan format {suffix!r}; use {', '.join(SCAN_SUFFIXES)}")
    try:
        scan = _read(path, suffix)
    except ScanFileError:
        raise
    except (OSError, ValueError, KeyError, RuntimeError) as err:  # RuntimeError: Open3D's reader
        raise ScanFileError(f"{path}: cannot read scan: {_plain(err)}") from None
    if len(scan) == 0:
        raise ScanFileError(f"{path}: no point with a return in the file (all empty, NaN or at the origin)")
    return scan


def _plain(err: BaseException) -> str:
    """An error's message on one line, without Open3D's colour codes and source location."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(err))
    text = re.sub(r"^\s*\[Open3D Error\].*?\S+\.(?:cpp|h):\d+:\s*", "", text)
    return " ".join(text.split())


def _read(path: Path, suffix: str) -> Scan:
    if suffix == ".bin":
        size = path.stat().st_size
        if size % 16:
            raise ScanFileError(f"{path}: a KITTI .bin holds float32 x, y, z, intensity (16 bytes a point); "
                                f"{size} bytes is not a multiple of 16 (cut short?)")
        data = np.fromfile(path, np.float32).reshape(-1, 4)
        return _scan(data[:, :3], data[:, 3], None, None)
    if suffix == ".npz":
        with np.load(path) as z:
            if "xyz" not in z:
                raise ScanFileError(f"{path}: no 'xyz' array (litmap export npz expected)")
            return _scan(z["xyz"], z.get("intensity"), z.get("ring"), z.get("time"),
                         float(z["stamp"]) if "stamp" in z else 0.0)
    return _open3d_scan(path)


_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


HEADER_BYTES = 65536  # a PCD or PLY header, and the first bytes of its data, lie within this


def _check_layout(path: Path) -> None:
    """Refuse a PCD or PLY whose body does not hold what its header declares (Open3D reads such a file
    without complaint, as garbage or as zeros after the cut): the count, the DATA kind, the body's size.
    Reads the header only, and the body only where it is text (its rows are counted)."""
    with open(path, "rb") as f:
        head = f.read(HEADER_BYTES)
    lines, at = [], 0
    end_word = b"DATA" if path.suffix.lower() == ".pcd" else b"end_header"
    while at < len(head) and len(lines) < 200:
        nl = head.find(b"\n", at)
        nl = len(head) if nl < 0 else nl
        words = head[at:nl].decode("ascii", "replace").split()
        at = nl + 1
        if words:
            lines.append(words)
            if words[0].encode() == end_word:
                break
    body = _Body(path, at, path.stat().st_size - at, head[at:at + 8])
    try:
        (_pcd_layout if path.suffix.lower() == ".pcd" else _ply_layout)(path, {w[0]: w[1:] for w in lines}, lines,
                                                                         body)
    except ScanFileError:
        raise
    except (IndexError, KeyError, ValueError):
        raise ScanFileError(f"{path}: the header cannot be read") from None


@dataclass(frozen=True)
class _Body:
    """What follows a header: where it starts, how long it is, its first 8 bytes."""

    path: Path
    offset: int
    size: int
    first: bytes

    def rows(self) -> int:
        """Its non-empty text lines, read in pieces."""
        with open(self.path, "rb") as f:
            f.seek(self.offset)
            return sum(1 for line in f if line.strip())


def _pcd_layout(path: Path, header: dict[str, list[str]], lines: list[list[str]], body: _Body) -> None:
    kind = (header.get("DATA") or ["?"])[0]
    if kind not in ("ascii", "binary", "binary_compressed"):
        raise ScanFileError(f"{path}: PCD header says DATA {kind!r}; expected ascii, binary or binary_compressed")
    width = int(header["WIDTH"][0]) if "WIDTH" in header else None
    height = int(header.get("HEIGHT", ["1"])[0])
    points = int(header["POINTS"][0]) if "POINTS" in header else None
    if points is None and width is not None:
        points = width * height  # (PCL derives it)
    if points is None or points < 0 or (width is not None and (width < 0 or height < 0 or width * height != points)):
        raise ScanFileError(f"{path}: PCD header's WIDTH × HEIGHT ({width} × {height}) is not its POINTS "
                            f"({points})")
    size = sum(int(a) * int(b) for a, b in zip(header["SIZE"], header.get("COUNT", ["1"] * len(header["SIZE"]))))
    if kind == "ascii":
        held = body.rows()
    elif kind == "binary":
        held = min(body.size // size, points) if size else 0  # (bytes after the data, a newline, are ignored)
    else:
        compressed, raw = np.frombuffer(body.first, "<u4") if len(body.first) == 8 else (0, -1)
        held = int(raw) // size if size and raw == points * size and body.size >= 8 + compressed else -1
    if held != points:
        raise ScanFileError(f"{path}: the PCD header declares {points} points, its {kind} data does not hold "
                            "them (cut short or damaged)")


def _ply_layout(path: Path, header: dict[str, list[str]], lines: list[list[str]], body: _Body) -> None:
    elements = [w for w in lines if w[0] == "element"]
    vertex = next((int(w[2]) for w in elements if w[1] == "vertex"), None)
    if vertex is None:
        return
    kind = header.get("format", ["?"])[0]
    if kind == "ascii":
        if body.rows() < vertex:
            raise ScanFileError(f"{path}: the PLY header declares {vertex} points, fewer rows follow (cut short?)")
        return
    props = [w for w in lines if w[0] == "property"]
    if len(elements) == 1 and props and all(w[1] in _PLY_SIZES for w in props):
        size = sum(_PLY_SIZES[w[1]] for w in props)
        if body.size < vertex * size:
            raise ScanFileError(f"{path}: the PLY header declares {vertex} points, the file holds "
                                f"{body.size // size} (cut short?)")


def _open3d_scan(path: Path) -> Scan:
    import open3d as o3d

    _check_layout(path)
    level = o3d.utility.get_verbosity_level()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # its warnings become our one line
    try:
        cloud = o3d.t.io.read_point_cloud(str(path))
    finally:
        o3d.utility.set_verbosity_level(level)
    if "positions" not in cloud.point or len(cloud.point["positions"]) == 0:
        raise ScanFileError(f"{path}: no points in the file")
    fields = {k: cloud.point[k].numpy() for k in cloud.point}
    return _scan(fields["positions"], fields.get("intensity"), fields.get("ring"),
                 fields.get("timestamp", fields.get("time")))
