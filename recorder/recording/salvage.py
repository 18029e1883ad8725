"""Salvage: every readable message of a cut or damaged recording into a finalised file (`litmap recover`).

Chunks that fail their CRC are left out by default, so altered packets never come back with fresh, valid
CRCs; with `salvage_suspect` they are read message by message and the new file says so in its
`litmap_recover` metadata record.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from .output import OutputError, is_input
from .reader import ChunkDamage, RawMessage, RecordingReader
from .schemas import METADATA_NAME, MSGDEFS
from .writer import RecordingWriter


@dataclass
class SalvageResult:
    messages: int
    topics: dict[str, int]
    truncated: bool
    problem: str | None
    damaged: bool = False
    problems: list[str] = field(default_factory=list)
    chunk_damage: list[ChunkDamage] = field(default_factory=list)
    suspect_messages: int = 0  # messages copied from chunks that failed their CRC (salvage_suspect)


def salvage_messages(path: str | os.PathLike[str], *, salvage_suspect: bool = False
                     ) -> tuple[RecordingReader, Iterator[RawMessage]]:
    """Open a possibly cut recording and iterate every complete message in it (for ``litmap recover``)."""
    reader = RecordingReader(path, salvage_suspect=salvage_suspect)
    return reader, reader.messages()


def recover_recording(
    src: str | os.PathLike[str], dst: str | os.PathLike[str], *, chunk_size: int = 1 << 20,
    salvage_suspect: bool = False,
) -> SalvageResult:
    """Rewrite every readable message and metadata record of ``src`` into a finalised recording ``dst``."""
    if is_input(Path(dst), [Path(src)]) is not None:
        raise OutputError(f"{dst}: recovery output must differ from the input file")
    reader, msgs = salvage_messages(src, salvage_suspect=salvage_suspect)
    counts: dict[str, int] = {}
    with reader, RecordingWriter(dst, chunk_size=chunk_size) as out:
        for name, data in reader.metadata().items():
            out.add_metadata(name, data)
        for msg in msgs:
            out.write_raw(
                msg.topic,
                msg.schema_name,
                bytes(msg.data),
                msg.log_time_ns,
                msg.publish_time_ns,
                msgdef=MSGDEFS.get(msg.schema_name) or reader.schema_text(msg.schema_name),
            )
            counts[msg.topic] = counts.get(msg.topic, 0) + 1
        out.add_metadata(f"{METADATA_NAME}_recover", {
            "source": Path(src).name, "truncated": str(reader.truncated).lower(),
            "damaged": str(reader.damaged).lower(), "suspect_messages": str(reader.suspect_messages),
            "problems": "\n".join(reader.problems)})
    return SalvageResult(sum(counts.values()), counts, reader.truncated, reader.problem, reader.damaged,
                         list(reader.problems), list(reader.chunk_damage.values()), reader.suspect_messages)
