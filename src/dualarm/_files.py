"""Writing a whole output file so that a failure (a full disk) leaves none behind."""

from __future__ import annotations

import os
from pathlib import Path


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path``: under a temporary name beside it, renamed when
    complete, so a full disk leaves no empty or partial file for a rerun to refuse. The
    OSError of a failed write is raised after the temporary file is removed."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
