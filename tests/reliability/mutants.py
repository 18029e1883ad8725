"""Seeded mutations of real inputs, as a careless or hostile field user would make them: cut files, flipped
bytes in headers and payload, corrupt pcapng blocks, damaged ROS 2 bag pages and metadata, damaged MCAP
index records and chunks, and rig files with values that cannot be right.

Every mutant is made from a small base file by one seeded rule, so a failure names a file that can be
made again (`Mutant.name` holds the base, the rule and the seed's draw).
"""

from __future__ import annotations

import re
import shutil
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Mutant:
    name: str
    path: Path
    kind: str  # "pcap", "pcapng", "mcap", "bag", "rig"
    base: Path
    crc_damage: bool = False  # bytes inside a complete chunk's data changed: a CRC failure must be reported
    notes: dict = field(default_factory=dict)


def _flip(blob: bytearray, offset: int, rng: np.random.Generator) -> None:
    blob[offset] ^= int(rng.integers(1, 256))


# ----------------------------------------------------------------------------------------- pcap


def pcap_records(blob: bytes) -> list[tuple[int, int]]:
    """(offset, captured length) of every record of a little-endian µs pcap."""
    out, pos = [], 24
    while pos + 16 <= len(blob):
        incl = struct.unpack_from("<I", blob, pos + 8)[0]
        out.append((pos, incl))
        pos += 16 + incl
    return out


def pcap_mutants(base: Path, out: Path, rng: np.random.Generator, n: int) -> Iterator[Mutant]:
    blob = base.read_bytes()
    records = pcap_records(blob)
    rules: list[tuple[str, Callable[[bytearray], bytearray]]] = []

    def truncate(b: bytearray) -> bytearray:
        return b[: int(rng.integers(0, len(b)))]

    def record_header(b: bytearray) -> bytearray:
        pos, _ = records[int(rng.integers(len(records)))]
        _flip(b, pos + int(rng.integers(16)), rng)
        return b

    def length_field(b: bytearray) -> bytearray:  # the case: one bad length, the rest intact
        pos, _ = records[int(rng.integers(len(records)))]
        struct.pack_into("<I", b, pos + 8, int(rng.choice([0, 7, 1300, 70_000, 0x7FFFFFFF, 2**32 - 1])))
        return b

    def global_header(b: bytearray) -> bytearray:
        _flip(b, int(rng.integers(24)), rng)
        return b

    def payload(b: bytearray) -> bytearray:
        for _ in range(int(rng.integers(1, 20))):
            pos, incl = records[int(rng.integers(len(records)))]
            _flip(b, pos + 16 + int(rng.integers(incl)), rng)
        return b

    def link_type(b: bytearray) -> bytearray:
        struct.pack_into("<I", b, 20, int(rng.choice([147, 105, 9, 0xFFFF])))
        return b

    rules = [("truncate", truncate), ("record-header", record_header), ("length-field", length_field),
             ("global-header", global_header), ("payload", payload), ("link-type", link_type)]
    yield from _apply(base, blob, out, rng, n, rules, "pcap", ".pcap")


def _apply(base: Path, blob: bytes, out: Path, rng: np.random.Generator, n: int,
           rules: list[tuple[str, Callable[[bytearray], bytearray]]], kind: str, suffix: str) -> Iterator[Mutant]:
    for i in range(n):
        name, rule = rules[i % len(rules)]
        data = rule(bytearray(blob))
        path = out / f"{base.stem}-{name}-{i:03d}{suffix}"
        path.write_bytes(bytes(data))
        yield Mutant(path.name, path, kind, base)


# ----------------------------------------------------------------------------------------- pcapng


def pcapng_blocks(blob: bytes) -> list[tuple[int, int, int]]:
    """(offset, type, length) of every block of a little-endian pcapng."""
    out, pos = [], 0
    while pos + 12 <= len(blob):
        btype, blen = struct.unpack_from("<II", blob, pos)
        out.append((pos, btype, blen))
        pos += blen
    return out


def pcapng_mutants(base: Path, out: Path, rng: np.random.Generator, n: int) -> Iterator[Mutant]:
    blob = base.read_bytes()
    blocks = pcapng_blocks(blob)
    packets = [b for b in blocks if b[1] == 6]

    def truncate(b: bytearray) -> bytearray:
        return b[: int(rng.integers(0, len(b)))]

    def byte_order(b: bytearray) -> bytearray:
        _flip(b, 8 + int(rng.integers(4)), rng)
        return b

    def block_length(b: bytearray) -> bytearray:
        pos, _t, _l = blocks[int(rng.integers(len(blocks)))]
        struct.pack_into("<I", b, pos + 4, int(rng.choice([0, 13, 16, 4096, 0x7FFFFFF0, 2**32 - 4])))
        return b

    def interface_id(b: bytearray) -> bytearray:
        pos, _t, _l = packets[int(rng.integers(len(packets)))]
        struct.pack_into("<I", b, pos + 8, int(rng.integers(1, 2**32)))
        return b

    def block_header(b: bytearray) -> bytearray:
        pos, _t, _l = blocks[int(rng.integers(len(blocks)))]
        _flip(b, pos + int(rng.integers(28)), rng)
        return b

    def payload(b: bytearray) -> bytearray:
        for _ in range(int(rng.integers(1, 20))):
            pos, _t, blen = packets[int(rng.integers(len(packets)))]
            _flip(b, pos + 28 + int(rng.integers(blen - 32)), rng)
        return b

    rules = [("truncate", truncate), ("byte-order", byte_order), ("block-length", block_length),
             ("interface-id", interface_id), ("block-header", block_header), ("payload", payload)]
    yield from _apply(base, blob, out, rng, n, rules, "pcapng", ".pcapng")


# ----------------------------------------------------------------------------------------- mcap


def mcap_records(path: Path) -> list[tuple[int, int, int]]:
    """(offset, opcode, body length) of every top-level record after the magic."""
    blob = path.read_bytes()
    out, pos = [], 8
    while pos + 9 <= len(blob) - 8:
        opcode, length = struct.unpack_from("<BQ", blob, pos)
        out.append((pos, opcode, length))
        pos += 9 + length
    return out


def mcap_mutants(base: Path, out: Path, rng: np.random.Generator, n: int) -> Iterator[Mutant]:
    blob = base.read_bytes()
    records = mcap_records(base)
    chunks = [r for r in records if r[1] == 0x06]
    indexes = [r for r in records if r[1] == 0x07]
    summary = [r for r in records if r[1] in (0x03, 0x04, 0x08, 0x0A, 0x0B, 0x0D, 0x0E)]

    def truncate(b: bytearray) -> tuple[bytearray, bool]:
        return b[: int(rng.integers(8, len(b)))], False

    def record_header(b: bytearray) -> tuple[bytearray, bool]:
        pos, _op, _l = records[int(rng.integers(len(records)))]
        _flip(b, pos + int(rng.integers(9)), rng)
        return b, False

    def chunk_data(b: bytearray) -> tuple[bytearray, bool]:  # flipped bits in the compressed records
        pos, _op, length = chunks[int(rng.integers(len(chunks)))]
        start = pos + 9 + 44  # opcode, length, 4 fixed fields, "zstd", the records' length
        _flip(b, start + int(rng.integers(length - 44)), rng)
        return b, True

    def chunk_header(b: bytearray) -> tuple[bytearray, bool]:
        pos, _op, _l = chunks[int(rng.integers(len(chunks)))]
        _flip(b, pos + 9 + int(rng.integers(44)), rng)
        return b, False

    def message_index(b: bytearray) -> tuple[bytearray, bool]:
        pos, _op, length = indexes[int(rng.integers(len(indexes)))]
        for _ in range(int(rng.integers(1, 4))):
            _flip(b, pos + 9 + int(rng.integers(length)), rng)
        return b, False

    def summary_section(b: bytearray) -> tuple[bytearray, bool]:
        pos, _op, length = summary[int(rng.integers(len(summary)))]
        _flip(b, pos + int(rng.integers(9 + length)), rng)
        return b, False

    def anywhere(b: bytearray) -> tuple[bytearray, bool]:
        for _ in range(int(rng.integers(1, 6))):
            _flip(b, int(rng.integers(len(b))), rng)
        return b, False

    rules = [("truncate", truncate), ("record-header", record_header), ("chunk-data", chunk_data),
             ("chunk-header", chunk_header), ("message-index", message_index), ("summary", summary_section),
             ("anywhere", anywhere)]
    for i in range(n):
        name, rule = rules[i % len(rules)]
        data, crc = rule(bytearray(blob))
        path = out / f"{base.stem}-{name}-{i:03d}.mcap"
        path.write_bytes(bytes(data))
        yield Mutant(path.name, path, "mcap", base, crc_damage=crc)


# ----------------------------------------------------------------------------------------- ROS 2 bags


def bag_mutants(base: Path, out: Path, rng: np.random.Generator, n: int) -> Iterator[Mutant]:
    """Damaged pages of the .db3, a cut .db3, and metadata that lies (zstd of a plain file, a wrong or
    unknown message type, a missing key)."""
    db3 = next(base.glob("*.db3"))
    data = db3.read_bytes()
    meta = (base / "metadata.yaml").read_text()
    page = 4096

    def pages(b: bytearray) -> tuple[bytearray, str]:
        for _ in range(int(rng.integers(1, 4))):
            at = int(rng.integers(1, len(b) // page)) * page + int(rng.integers(0, page - 16))
            b[at:at + 16] = rng.integers(0, 256, 16, dtype=np.uint8).tobytes()
        return b, meta

    def truncate(b: bytearray) -> tuple[bytearray, str]:
        return b[: int(rng.integers(0, len(b)))], meta

    def header_page(b: bytearray) -> tuple[bytearray, str]:
        _flip(b, int(rng.integers(16, 100)), rng)
        return b, meta

    def zstd_claim(b: bytearray) -> tuple[bytearray, str]:
        text = re.sub(r"compression_format: ''", "compression_format: zstd", meta)
        return b, re.sub(r"compression_mode: ''", "compression_mode: " + str(rng.choice(["FILE", "MESSAGE"])), text)

    def wrong_type(b: bytearray) -> tuple[bytearray, str]:
        swap = [("velodyne_msgs/msg/VelodyneScan", "sensor_msgs/msg/Image"),
                ("sensor_msgs/msg/CompressedImage", "velodyne_msgs/msg/VelodyneScan"),
                ("velodyne_msgs/msg/VelodyneScan", "foo_msgs/msg/Bar"),
                ("sensor_msgs/msg/CompressedImage", "foo_msgs/msg/Bar")]
        old, new = swap[int(rng.integers(len(swap)))]
        return b, meta.replace(old, new)

    def broken_metadata(b: bytearray) -> tuple[bytearray, str]:
        lines = meta.splitlines()
        k = int(rng.integers(len(lines)))
        choice = int(rng.integers(3))
        if choice == 0:
            del lines[k]
        elif choice == 1:
            lines[k] = lines[k][: max(1, len(lines[k]) // 2)]
        else:
            lines.insert(k, "  : {[")
        return b, "\n".join(lines) + "\n"

    rules = [("pages", pages), ("truncate", truncate), ("header-page", header_page), ("zstd-claim", zstd_claim),
             ("wrong-type", wrong_type), ("metadata", broken_metadata)]
    for i in range(n):
        name, rule = rules[i % len(rules)]
        folder = out / f"{base.name}-{name}-{i:03d}"
        shutil.copytree(base, folder)
        blob, text = rule(bytearray(data))
        (folder / db3.name).write_bytes(bytes(blob))
        (folder / "metadata.yaml").write_text(text)
        yield Mutant(folder.name, folder, "bag", base)


# ----------------------------------------------------------------------------------------- rig files

RIG_VALUES = [  # the list: each must be refused in one line naming the file and the field
    ("lidar", "rpm", ".nan"), ("lidar", "rpm", "1e400"), ("lidar", "sensor_ip", "banana"),
    ("cam", "fps", ".inf"), ("cam", "fps", "1e-9"), ("cam", "fps", ".nan"), ("cam", "name", "''"),
    ("cam", "name", "'../../evil name'"), ("fusion", "dark_threshold", "NaN"), ("fusion", "blur_threshold", ".nan"),
    ("lidar", "data_port", "-1"), ("lidar", "data_port", "70000"), ("cam", "width", "0"), ("cam", "height", ".inf"),
]


def rig_text(data_port: int, position_port: int, **edits: tuple[str, str]) -> str:
    lidar = {"model": "Puck Hi-Res", "data_port": str(data_port), "position_port": str(position_port),
             "bind_address": "127.0.0.1"}
    cam = {"name": "front", "source": "testpattern:front", "width": "64", "height": "48", "fps": "10"}
    fusion: dict[str, str] = {}
    for section, key, value in edits.values():
        {"lidar": lidar, "cam": cam, "fusion": fusion}[section][key] = value
    text = "lidar: {" + ", ".join(f"{k}: {v}" for k, v in lidar.items()) + "}\n"
    text += "cameras:\n  - {" + ", ".join(f"{k}: {v}" for k, v in cam.items()) + "}\n"
    if fusion:
        text += "fusion: {" + ", ".join(f"{k}: {v}" for k, v in fusion.items()) + "}\n"
    return text


def rig_mutants(out: Path, rng: np.random.Generator, ports: tuple[int, int], n_random: int) -> Iterator[Mutant]:
    good = rig_text(*ports)
    for i, edit in enumerate(RIG_VALUES):
        path = out / f"rig-value-{i:02d}.yaml"
        path.write_text(rig_text(*ports, e=edit))
        yield Mutant(path.name, path, "rig", path, notes={"field": edit[1], "must_fail": True})
    binary = out / "rig-binary.yaml"
    binary.write_bytes(bytes(rng.integers(0, 256, 300, dtype=np.uint8)))
    yield Mutant(binary.name, binary, "rig", binary, notes={"must_fail": True})
    printable = "0123456789abcdefxyz:-{}[], .'\"\n#"
    for i in range(n_random):  # a careless edit: characters replaced, dropped or doubled
        text = list(good)
        for _ in range(int(rng.integers(1, 4))):
            at, how = int(rng.integers(len(text))), int(rng.integers(3))
            if how == 0:
                text[at] = printable[int(rng.integers(len(printable)))]
            elif how == 1:
                del text[at]
            else:
                text.insert(at, text[at])
        path = out / f"rig-edit-{i:02d}.yaml"
        path.write_text("".join(text))
        yield Mutant(path.name, path, "rig", path)
