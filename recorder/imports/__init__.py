"""Importers that turn foreign captures (pcap/pcapng, ROS 1/2 bags) into litmap MCAP recordings."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..recording.schemas import MAGIC as MCAP_MAGIC

PCAP_MAGICS = {b"\xd4\xc3\xb2\xa1", b"\xa1\xb2\xc3\xd4", b"\x4d\x3c\xb2\xa1", b"\xa1\xb2\x3c\x4d"}
PCAPNG_MAGIC = b"\x0a\x0d\x0d\x0a"
ROSBAG1_MAGIC = b"#ROSBAG V2.0"


class ImportFormatError(Exception):
    """The input is not a format litmap can import; the message is one line naming the file."""


class NothingImportedError(ImportFormatError):
    """The input is readable but holds nothing litmap imports; the message says what it holds instead."""


@dataclass
class ImportReport:
    """What an import wrote and what it skipped; ``problems`` are one-line, file-naming warnings."""

    source: str
    output: str
    data_packets: int = 0
    position_packets: int = 0
    scans: int = 0
    images: int = 0
    camera_infos: int = 0
    ignored: dict[str, int] = field(default_factory=dict)
    truncated: bool = False  # the input ends inside a record: everything before the cut was kept
    damaged: bool = False  # bytes inside the input were unreadable and skipped (see `corrupt`, `problems`)
    corrupt: list[tuple[int, int]] = field(default_factory=list)  # skipped byte ranges [start, end)
    problems: list[str] = field(default_factory=list)
    ports: dict[int, int] = field(default_factory=dict)  # UDP packets per other destination port (a few)

    def ignore(self, reason: str, n: int = 1) -> None:
        self.ignored[reason] = self.ignored.get(reason, 0) + n

    def corrupt_range(self, start: int, end: int) -> None:
        """Bytes [start, end) of the input skipped as unreadable (adjacent ranges merge)."""
        self.damaged = True
        if self.corrupt and self.corrupt[-1][1] == start:
            self.corrupt[-1] = (self.corrupt[-1][0], end)
        else:
            self.corrupt.append((start, end))

    def corruption_message(self) -> str:
        """One line: how many bytes were skipped where, or '' when none were."""
        if not self.corrupt:
            return ""
        skipped = sum(b - a for a, b in self.corrupt)
        where = ", ".join(f"{a}–{b}" for a, b in self.corrupt[:5]) + (", …" if len(self.corrupt) > 5 else "")
        return (f"{self.source}: damaged: skipped {skipped} unreadable byte(s) in {len(self.corrupt)} range(s) "
                f"(bytes {where}); read on from the next intact record")

    def found(self) -> str:
        """What the input held instead of importable data, for 'nothing imported' errors."""
        labels = {"not_ipv4": "frames that are not IPv4", "not_udp": "IP packets that are not UDP",
                  "ip_fragment": "IP fragments", "short_udp": "truncated UDP packets",
                  "wrong_size": "packets of the wrong size on the Velodyne ports",
                  "unknown_interface": "packets of an undeclared interface"}
        parts = []
        for reason, n in sorted(self.ignored.items(), key=lambda kv: -kv[1]):
            if reason == "other_port":
                ports = ", ".join(str(p) for p in sorted(self.ports, key=lambda p: -self.ports[p])[:3])
                parts.append(f"{n} UDP packets on other ports ({ports}; see --data-port/--position-port)")
            elif reason.startswith("link_type_"):
                parts.append(f"{n} frames of link type {reason[10:]}, which litmap cannot read "
                             "(it reads Ethernet, Linux cooked, raw IP and BSD loopback)")
            else:
                parts.append(f"{n} {labels.get(reason, reason)}")
        if self.corrupt:
            parts.append(f"{sum(b - a for a, b in self.corrupt)} unreadable bytes")
        return "; ".join(parts) or "no packets at all"

    def as_metadata(self) -> dict[str, str]:
        meta = {
            "data_packets": self.data_packets,
            "position_packets": self.position_packets,
            "scans": self.scans,
            "images": self.images,
            "camera_infos": self.camera_infos,
            "truncated": str(self.truncated).lower(),
            "damaged": str(self.damaged).lower(),
        }
        if self.corrupt:
            meta["corrupt_bytes"] = " ".join(f"{a}-{b}" for a, b in self.corrupt)
        meta.update({f"ignored_{k}": v for k, v in self.ignored.items()})
        if self.problems:
            meta["problems"] = "\n".join(self.problems)
        return {k: str(v) for k, v in meta.items()}


def detect_format(path: str | os.PathLike[str]) -> str:
    """'pcap', 'pcapng', 'rosbag1' or 'rosbag2', decided by content first and suffix second."""
    p = Path(path)
    if p.is_dir():
        if (p / "metadata.yaml").exists() or any(p.glob("*.db3")) or any(p.glob("*.mcap")):
            return "rosbag2"
        raise ImportFormatError(f"{p}: folder is not a ROS 2 bag (no metadata.yaml, .db3 or .mcap inside)")
    try:
        with open(p, "rb") as f:
            head = f.read(16)
    except OSError as err:
        raise ImportFormatError(f"{p}: cannot open: {err.strerror}") from None
    if head[:4] in PCAP_MAGICS:
        return "pcap"
    if head[:4] == PCAPNG_MAGIC:
        return "pcapng"
    if head.startswith(ROSBAG1_MAGIC):
        return "rosbag1"
    if head.startswith(MCAP_MAGIC) or head.startswith(b"SQLite format 3"):
        return "rosbag2"
    if not head:
        raise ImportFormatError(f"{p}: the file is empty")
    raise ImportFormatError(
        f"{p}: unknown format (not pcap, pcapng, ROS 1 bag or ROS 2 bag); first bytes {head[:8].hex()}"
    )


def import_recording(path: str | os.PathLike[str], out: str | os.PathLike[str], **kw: Any) -> ImportReport:
    """Import any supported capture into the MCAP recording ``out`` (never over the input itself)."""
    from ..recording.output import OutputError, is_input

    if is_input(Path(out), [Path(path)]) is not None:
        raise OutputError(f"{out}: is the input {path}; refusing to write over it")
    fmt = detect_format(path)
    if fmt in ("pcap", "pcapng"):
        from .pcap import import_capture

        return import_capture(path, out, **kw)
    from .rosbag import import_bag

    return import_bag(path, out, **kw)
