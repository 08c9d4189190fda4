"""Writing a whole output file so that a failure (a full disk) leaves none behind."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


def write_whole(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """``write(tmp)`` writes the file under a temporary name beside ``path``, which is then
    renamed to ``path``: a full disk leaves no empty or partial file for a rerun to refuse.
    The OSError of a failed write is raised after the temporary file is removed."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` whole or not at all (:func:`write_whole`)."""
    return write_whole(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def special_kind(path: str | os.PathLike) -> str:
    """"" when ``path`` is a regular file or does not exist, else what it is: "a folder",
    "a device", "a FIFO" or "a socket" (symbolic links followed). The one check of readers
    and writers that take only regular files: a FIFO blocks a reader, a device never ends
    (``/dev/zero``) or is destroyed by a replacement (``/dev/full``)."""
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError:
        return ""
    if stat.S_ISREG(mode):
        return ""
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "a device"
