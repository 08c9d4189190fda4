"""pyarrow, the ``logs`` extra, when it is installed (private to dualarm.logs)."""

from __future__ import annotations


def pyarrow():
    """pyarrow (with its csv and parquet modules loaded), or None without the extra."""
    try:
        import pyarrow
        import pyarrow.csv
        import pyarrow.parquet
    except ImportError:
        return None
    return pyarrow


def need_pyarrow(what: str):
    """pyarrow, or ImportError naming ``what`` and the extra to install."""
    pa = pyarrow()
    if pa is None:
        raise ImportError(f'{what} needs pyarrow: pip install "dualarm[logs]"')
    return pa
