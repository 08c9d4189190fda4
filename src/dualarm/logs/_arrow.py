"""pyarrow, the ``logs`` extra, when it is installed (private to dualarm.logs)."""

from __future__ import annotations

from dualarm._optional import install_hint, optional


def pyarrow():
    """pyarrow (with its csv and parquet modules loaded), or None without the extra."""
    if optional("pyarrow.csv") is None or optional("pyarrow.parquet") is None:
        return None
    return optional("pyarrow")


def need_pyarrow(what: str):
    """pyarrow, or ImportError naming ``what`` and the extra to install."""
    pa = pyarrow()
    if pa is None:
        raise ImportError(f"{what} needs pyarrow: {install_hint('logs')}")
    return pa
