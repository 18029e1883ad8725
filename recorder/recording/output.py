"""Where a command's output goes: never over one of its inputs, never over an existing file unless
`--force`, and into place only once complete, so a failed or refused run leaves what was there intact.

`litmap import x.pcap -o x.pcap` once replaced the capture with an empty recording, and `litmap recover
broken.mcap -o good.mcap` a good recording with an empty one; every writing command now goes through here.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path


class OutputError(Exception):
    """An output the command refuses to write; one line naming the path and what to do instead."""


def _same(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def is_input(out: Path, inputs: Iterable[Path]) -> Path | None:
    """The input that `out` would write over or into (the same file, or a path inside an input folder)."""
    out_abs = Path(os.path.abspath(out))
    for src in inputs:
        src = Path(src)
        src_abs = Path(os.path.abspath(src))
        if out_abs == src_abs or _same(out, src):
            return src
        if src.is_dir() and (src_abs in out_abs.parents or any(_same(p, src) for p in out_abs.parents)):
            return src
    return None


def check_output(out: Path, inputs: Iterable[Path], *, force: bool, option: str = "-o") -> None:
    """Refuse an output that is an input (always) or that exists already (unless `force`)."""
    out = Path(out)
    src = is_input(out, list(inputs))
    if src is not None:
        raise OutputError(f"{out}: {option} names the input {src}; refusing to write over it (choose another path)")
    if not force and (out.is_file() or out.is_symlink()):
        raise OutputError(f"{out}: already exists; pass --force to replace it")
    if out.is_dir():
        raise OutputError(f"{out}: is a folder; {option} takes a file name")
    if not out.absolute().parent.is_dir():
        raise OutputError(f"{out}: folder {out.absolute().parent} does not exist")


def check_output_folder(out: Path, inputs: Iterable[Path], pattern: str, *, force: bool) -> list[Path]:
    """For a folder of generated files (`frame_*.npz`): refuse an input, refuse a file where the folder
    should be, and refuse earlier output in it unless `force`; returns the earlier files to remove."""
    out = Path(out)
    src = is_input(out, list(inputs))
    if src is not None:
        raise OutputError(f"{out}: -o names the input {src}; refusing to write over it (choose another folder)")
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    old = sorted(out.glob(pattern)) if out.is_dir() else []
    if old and not force:
        raise OutputError(f"{out}: already holds {len(old)} file(s) {pattern}; pass --force to replace them")
    return old


def partial_path(out: Path) -> Path:
    return Path(out).with_name(Path(out).name + ".partial")


@contextmanager
def replacing(out: Path) -> Iterator[Path]:
    """A temporary path beside `out` to write to; it replaces `out` when the block succeeds and is removed
    when it fails, so an existing `out` survives a failed run."""
    out = Path(out)
    tmp = partial_path(out)
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, out)
