"""Reading and writing logs, CSV or Parquet by the file name (:func:`log_format`).

:func:`read_log` / :func:`open_log` read a whole log or stream it chunk by chunk;
:func:`write_log` / :class:`LogFileWriter` write one. Both formats are read and written in
chunks, so memory does not grow with the length of a log, and both carry the system that
judged the rows (``system=``; :mod:`dualarm.logs.system`). Errors in a file are
:class:`LogFormatError` naming the file, the line (CSV, 1-based) or row group / row
(Parquet) and the column.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from dualarm.logs.csv import CsvFileWriter, CsvReader
from dualarm.logs.parquet import ParquetFileWriter, ParquetReader
from dualarm.logs.schema import (
    LINK_PAIR,
    LOG_COLUMNS,
    REPLAY_COLUMNS,
    ROW_GROUP_ROWS,
    LogFormatError,
    LogWarning,
    check_column_name,
    log_format,
)
from dualarm.logs.system import LogSystem, as_log_system, link_columns
from dualarm.logs.table import Log, concat_logs, schema_columns, text_codes

__all__ = ["LogFileWriter", "LogReader", "open_log", "read_log", "write_log"]


class LogFileWriter:
    """Write a log chunk by chunk, CSV or Parquet by the file name (:func:`log_format`).

    ``write(log)`` appends the rows of a :class:`Log` (any number); memory is that of one
    chunk. CSV: the schema's text with the precision of docs/reference/logs.md (the formatter of
    :class:`LogWriter`); Parquet: the same columns and units, float64 (null for NaN/inf),
    strings, row groups of ``row_group_rows`` rows. ``columns`` selects schema columns
    (e.g. REPLAY_COLUMNS; None: LOG_COLUMNS, and ``link_pair`` when ``system`` is
    per-link); ``extra_columns`` come after them, as text. ``system`` (a DualArmSystem or
    LogSystem; None: none) is recorded in the file. A file that exists is refused
    (FileExistsError) unless ``overwrite=True``: a log is never replaced by accident. Use
    as a context manager; on an exception the partial file is removed.
    """

    def __init__(self, path: str | os.PathLike, *, columns: tuple[str, ...] | None = None,
                 extra_columns: tuple[str, ...] = (),
                 row_group_rows: int = ROW_GROUP_ROWS, system=None,
                 overwrite: bool = False) -> None:
        self.path = Path(path)
        self.format = log_format(self.path)
        if not overwrite and os.path.lexists(self.path):
            raise FileExistsError(f"{self.path} exists; a log is never overwritten unless "
                                  "`overwrite=True`")
        self.extra_columns = tuple(extra_columns)
        clash = set(self.extra_columns) & {*LOG_COLUMNS, LINK_PAIR}
        if clash:
            raise ValueError(f"extra columns {sorted(clash)} clash with the log schema")
        for c in self.extra_columns:
            check_column_name(c)
        self.system: LogSystem | None = as_log_system(system)
        schema = schema_columns(columns)
        if columns is None:
            schema += link_columns(self.system)
        self.columns = schema + self.extra_columns
        self.rows = 0
        if self.format == "parquet":
            from dualarm.logs import _arrow

            _arrow.need_pyarrow("a Parquet log")
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._out = ParquetFileWriter(self.path, schema, self.extra_columns,
                                          self.system, max(1, int(row_group_rows)))
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._out = CsvFileWriter(self.path, self.columns, self.system)

    def write(self, log: Log) -> None:
        """Append the rows of ``log`` (its extra columns must be this writer's)."""
        log.validate()
        n = len(log)
        for c in self.extra_columns:
            if c not in log.extra or np.shape(log.extra[c]) != (n,):
                raise ValueError(f"Expected extra column `{c}` with shape ({n},), got "
                                 f"{np.shape(log.extra.get(c))}")
        if n == 0:
            return
        self._out.write(log)
        self.rows += n

    def close(self) -> None:
        """Write what is pending and close the file (idempotent)."""
        self._out.close()

    def abort(self) -> None:
        """Close and remove the partial file."""
        try:
            self.close()
        finally:
            self.path.unlink(missing_ok=True)

    def __enter__(self) -> LogFileWriter:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_log(path: str | os.PathLike, log: Log, *, chunk: int = 50_000,
              progress=None, columns: tuple[str, ...] | None = None, system=None,
              overwrite: bool = False) -> None:
    """Write a whole :class:`Log` in the schema's column order, then its extra columns.

    CSV or Parquet by the file name (``.parquet`` / ``.pq``: Parquet, else CSV; see
    :class:`LogFileWriter`). ``columns``, if given, writes only those schema columns (in
    schema order), e.g. ``REPLAY_COLUMNS`` for a joint log like a real robot's; extra
    columns are always kept; ``link_pair`` is written (after the schema's) when the system
    is per-link or the log has the column (``log.present``). NaN/inf are written as empty
    fields (CSV) or null (Parquet). ``system`` (a DualArmSystem or LogSystem) is recorded
    in the file (None: ``log.system`` if it has one, else none). ``progress``, if given, is
    called as ``progress(rows_done, rows)`` after each chunk of ``chunk`` rows. A file
    that exists is refused unless ``overwrite=True``.

    Raises
    ------
    FileExistsError
        ``path`` exists and ``overwrite`` is False (nothing is written).
    ValueError
        A field of the wrong shape, or text containing a comma, quote or newline.
    ImportError
        A Parquet file name without pyarrow installed.
    """
    log.validate(values=True)   # before the file is created: what is written reads back
    n = len(log)
    extra_cols = tuple(log.extra)
    for c in extra_cols:
        if np.shape(log.extra[c]) != (n,):
            raise ValueError(f"Expected extra column `{c}` to have shape ({n},), got "
                             f"{np.shape(log.extra[c])}")
    text_codes(log.link_pair, "link_pair")  # the text before the file (state, fault: above)
    chunk = max(1, int(chunk))
    record = as_log_system(system if system is not None else log.system)
    if columns is None and LINK_PAIR in log.present and not link_columns(record):
        columns = (*LOG_COLUMNS, LINK_PAIR)
    with LogFileWriter(path, columns=columns, extra_columns=extra_cols,
                       system=record, overwrite=overwrite) as w:
        for start in range(0, n, chunk):
            stop = min(n, start + chunk)
            w.write(log.take(slice(start, stop)))
            if progress is not None:
                progress(stop, n)


#: File name endings of ROS 2 bag storage (a bag is read by dualarm.analysis.bags).
BAG_SUFFIXES = (".mcap", ".db3")


def _refuse_bag(path: Path) -> None:
    """LogFormatError, one line, for a ROS 2 bag given where a log is read (a bag folder
    with metadata.yaml or a storage file, or a lone .mcap / .db3 file)."""
    bag = path.suffix.lower() in BAG_SUFFIXES or (path.is_dir() and (
        (path / "metadata.yaml").exists()
        or any(q.suffix.lower() in BAG_SUFFIXES for q in path.iterdir())))
    if bag:
        raise LogFormatError(f"{path} is a ROS 2 bag, not a log: `dualarm replay {path} "
                             "--left-topic T --right-topic T --out DIR` reads it (the "
                             "JointState topics of the two arms); its replay.csv is a log")
    if path.is_dir():
        raise LogFormatError(f"cannot read log {path}: it is a folder, not a CSV or Parquet "
                             "file")


class LogReader:
    """A log file read chunk by chunk: ``for chunk in open_log(path): ...``.

    Attributes
    ----------
    path : Path
    format : "csv" or "parquet"
    columns : tuple of str, the file's columns (header / schema) in order
    num_rows : int or None, the number of rows when the file says (Parquet), else None
    system : LogSystem or None, the system recorded in the file
    warnings : list of str, one line each: what was left out so far (a CSV's cut last
        line is known when the iteration reaches it)

    Iterating yields :class:`Log` chunks of at most about ``chunk_rows`` rows (CSV: blocks
    of ``CSV_BLOCK_BYTES``), each with ``present`` = ``columns`` and ``system``. Errors
    are raised as :class:`LogFormatError` when the chunk that holds them is reached.
    """

    def __init__(self, path: str | os.PathLike, *, required: tuple[str, ...] = REPLAY_COLUMNS,
                 chunk_rows: int = ROW_GROUP_ROWS) -> None:
        self.path = Path(path)
        _refuse_bag(self.path)
        _refuse_special(self.path)
        self.format = log_format(self.path)
        self.chunk_rows = max(1, int(chunk_rows))
        self._src = (ParquetReader(self.path, required) if self.format == "parquet"
                     else CsvReader(self.path, required))
        self.columns: tuple[str, ...] = self._src.columns
        self.num_rows: int | None = getattr(self._src, "num_rows", None)
        self.system: LogSystem | None = self._src.system

    @property
    def warnings(self) -> list[str]:
        return self._src.warnings

    def __iter__(self):
        for chunk in self._src.chunks(self.chunk_rows):
            chunk.system = self.system
            yield chunk


def _refuse_special(path: Path) -> None:
    """A log is a regular file: a FIFO would block the reader, a device (``/dev/zero``)
    never end (a folder: the reader names it)."""
    from dualarm._files import special_kind

    kind = special_kind(path)
    if kind and kind != "a folder":
        raise LogFormatError(f"cannot read log {path}: {kind}, not a regular file")


def open_log(path: str | os.PathLike, *, required: tuple[str, ...] = REPLAY_COLUMNS,
             chunk_rows: int = ROW_GROUP_ROWS) -> LogReader:
    """A :class:`LogReader` of a CSV or Parquet log (by the file name), for streaming.

    ``required``: the columns the file must have; ``chunk_rows``: about how many rows each
    chunk of the iteration holds (Parquet: whole row groups; CSV: blocks of
    ``CSV_BLOCK_BYTES``), which bounds the memory of a reader. The header (CSV) or schema
    (Parquet) and the recorded system are checked here: a
    missing required column, a duplicate or empty name, a Parquet column of the wrong type,
    a damaged footer or system description raise LogFormatError.
    """
    return LogReader(path, required=required, chunk_rows=chunk_rows)


def read_log(path: str | os.PathLike, *, required: tuple[str, ...] = REPLAY_COLUMNS) -> Log:
    """Read a whole CSV or Parquet log (any subset of the schema's columns, in any order,
    plus extras).

    Parameters
    ----------
    path : the log; ``.parquet`` / ``.pq``: Parquet, else CSV (UTF-8, comma-separated,
        comment lines starting with ``#``, then the header line)
    required : columns that must be present (default: t and the 14 joint angles)

    Returns
    -------
    Log
        Missing numeric columns are NaN, missing text columns "", missing pairs -1;
        ``present`` holds the file's columns, ``system`` the recorded system (or None),
        ``warnings`` what was left out. Each warning is also issued as a
        :class:`LogWarning` (``warnings.warn``).

    Raises
    ------
    LogFormatError
        An unreadable, damaged or empty file, missing or duplicate columns, a wrong number
        of fields, a non-number in a numeric column, an unknown pair or state, a Parquet
        column of the wrong type, a damaged system description; for CSV the message names
        the file, the line (1-based, counting the comment lines) and the column, for
        Parquet the file, the row group or row and the column.
    """
    reader = open_log(path, required=required)
    parts = list(reader)
    if not parts:
        log = Log.empty(0)
        log.present = reader.columns
    else:
        log = concat_logs(parts)
    log.system = reader.system
    log.warnings = tuple(reader.warnings)
    for w in log.warnings:
        warnings.warn(w, LogWarning, stacklevel=2)
    return log
