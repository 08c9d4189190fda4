"""Writing a whole output file so that a failure (a full disk) leaves none behind."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


def _part(path: Path) -> Path:
    """The temporary name beside ``path`` a whole-file writer writes under."""
    return path.with_name(f".{path.name}.{os.getpid()}.part")


def write_whole(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """``write(tmp)`` writes the file under a temporary name beside ``path``, which is then
    renamed to ``path``: a full disk leaves no empty or partial file for a rerun to refuse.
    The OSError of a failed write is raised after the temporary file is removed."""
    path = Path(path)
    tmp = _part(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_new(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """As :func:`write_whole`, but ``path`` is never replaced: the file is linked in only
    if nothing is there (FileExistsError otherwise, the temporary file removed), so a file
    that appeared at ``path`` since a check at the start is kept. On a file system without
    hard links the file is created exclusively and written in place."""
    path = Path(path)
    tmp = _part(path)
    try:
        write(tmp)
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise
        except OSError:  # no hard links here: an exclusive create
            with open(path, "xb") as f:
                f.write(tmp.read_bytes())
    finally:
        tmp.unlink(missing_ok=True)
    return path


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether two paths name one file: the same file once symbolic links are followed
    (hard links included), or, for a path that does not exist yet, the same resolved
    path."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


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
