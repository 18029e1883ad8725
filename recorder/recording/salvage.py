"""Salvage: every complete message of a cut recording into a finalised file (`litmap recover`)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from .reader import RawMessage, RecordingReader
from .schemas import MSGDEFS, RecordingError
from .writer import RecordingWriter


@dataclass
class SalvageResult:
    messages: int
    topics: dict[str, int]
    truncated: bool
    problem: str | None


def salvage_messages(path: str | os.PathLike[str]) -> tuple[RecordingReader, Iterator[RawMessage]]:
    """Open a possibly cut recording and iterate every complete message in it (for ``litmap recover``)."""
    reader = RecordingReader(path)
    return reader, reader.messages()


def recover_recording(
    src: str | os.PathLike[str], dst: str | os.PathLike[str], *, chunk_size: int = 1 << 20
) -> SalvageResult:
    """Rewrite every complete message and metadata record of ``src`` into a finalised recording ``dst``."""
    if Path(src).resolve() == Path(dst).resolve():
        raise RecordingError(f"{dst}: recovery output must differ from the input file")
    reader, msgs = salvage_messages(src)
    counts: dict[str, int] = {}
    with reader, RecordingWriter(dst, chunk_size=chunk_size) as out:
        for name, data in reader.metadata().items():
            out.add_metadata(name, data)
        schemas = {s.name: s.data.decode() for s in reader._index.schemas.values()}
        for msg in msgs:
            out.write_raw(
                msg.topic,
                msg.schema_name,
                bytes(msg.data),
                msg.log_time_ns,
                msg.publish_time_ns,
                msgdef=MSGDEFS.get(msg.schema_name) or schemas.get(msg.schema_name, ""),
            )
            counts[msg.topic] = counts.get(msg.topic, 0) + 1
    return SalvageResult(sum(counts.values()), counts, reader.truncated, reader.problem)
