"""Parquet logs (docs/reference/logs.md): the schema, the chunk writer, the reader.

The same columns, units and meaning as CSV: float64 numbers with their unit in the field
metadata (null where a CSV field is empty), string text columns, row groups of
``ROW_GROUP_ROWS`` rows, snappy pages with CRC-32 page checksums (verified when read, so a
damaged page is refused instead of read as other numbers), dictionary encoding for the
text columns only. The file metadata holds
``dualarm_log = 2`` and, when the writer knows it, ``dualarm.system`` (the system that
judged the rows, :mod:`dualarm.logs.system`).

Every error of pyarrow while reading (a damaged footer, page, dictionary or compressed
block) becomes one :class:`dualarm.logs.LogFormatError` naming the file and the row group.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dualarm.logs import _arrow
from dualarm.logs.schema import (
    COMMAND_COLUMNS,
    LINK_PAIR,
    NUMERIC,
    TEXT_COLUMNS,
    UNITS,
    LogFormatError,
)
from dualarm.logs.system import (
    DAMAGED_SYSTEM,
    SYSTEM_KEY,
    LogSystem,
    looks_like_system,
    parse_log_system,
)
from dualarm.logs.table import (
    Log,
    check_words,
    coded_text,
    column_values,
    is_text_type,
    log_from_arrow,
    schema_columns,
)

__all__ = ["ParquetFileWriter", "ParquetReader", "parquet_schema"]


def parquet_schema(columns: tuple[str, ...] | None = None,
                   extra_columns: tuple[str, ...] = (), *, system: LogSystem | None = None):
    """The pyarrow schema of a Parquet log: float64 numbers (unit in the field metadata,
    null where a CSV field is empty), string text columns; extra columns as strings; the
    file metadata ``dualarm_log``, ``docs`` and (with ``system``) ``dualarm.system``."""
    pa = _arrow.need_pyarrow("a Parquet log")
    fields_ = []
    for c in schema_columns(columns) + tuple(extra_columns):
        if c in NUMERIC:
            fields_.append(pa.field(c, pa.float64(), metadata={"unit": UNITS[c]}))
        else:
            fields_.append(pa.field(c, pa.string()))
    meta = {"dualarm_log": "2", "docs": "docs/reference/logs.md"}
    if system is not None:
        meta[SYSTEM_KEY] = system.text()
    return pa.schema(fields_, metadata=meta)


def _one_line(exc: BaseException) -> str:
    lines = [s.strip() for s in str(exc).splitlines() if s.strip()]
    return lines[0] if lines else type(exc).__name__


class ParquetFileWriter:
    """The Parquet side of :class:`dualarm.logs.LogFileWriter`: rows gathered into row
    groups of ``row_group_rows``."""

    def __init__(self, path: Path, columns: tuple[str, ...] | None,
                 extra_columns: tuple[str, ...], system: LogSystem | None,
                 row_group_rows: int) -> None:
        import pyarrow.parquet as pq

        self._schema = parquet_schema(schema_columns(columns), extra_columns, system=system)
        self.columns = tuple(self._schema.names)
        self._row_group = row_group_rows
        # dictionary pages for the text columns only: a float column of a log has few
        # repeated values, and trying a dictionary first takes most of the writing time
        text = [c for c in self.columns if c not in NUMERIC]
        self._pq = pq.ParquetWriter(path, self._schema, compression="snappy",
                                    write_page_checksum=True, use_dictionary=text)
        self._pending: list = []
        self._pending_rows = 0

    def write(self, log: Log) -> None:
        """Append the rows of ``log`` (validated by the caller)."""
        import pyarrow as pa

        arrays = []
        for c in self.columns:
            if c in NUMERIC:
                v = np.asarray(column_values(log, c), dtype=np.float64)
                arrays.append(pa.array(v, mask=~np.isfinite(v), type=pa.float64()))
            elif c in log.coded:  # the producer's codes (checked): no coding of the names
                codes, words = coded_text(log, c)
                arrays.append(pa.array(words, type=pa.string()).take(pa.array(codes)))
                continue
            else:
                v = log.extra[c] if c in log.extra else column_values(log, c)
                arr = pa.array(np.asarray(v, dtype=object), type=pa.string())
                # the CSV rule: no commas, quotes, newlines
                check_words(arr.unique().to_pylist(), c)
                arrays.append(arr)
        self._pending.append(pa.Table.from_arrays(arrays, schema=self._schema))
        self._pending_rows += len(log)
        if self._pending_rows >= self._row_group:
            self._flush_groups(final=False)

    def _flush_groups(self, *, final: bool) -> None:
        import pyarrow as pa

        if not self._pending:
            return
        table = pa.concat_tables(self._pending)
        k = self._row_group
        full = (table.num_rows // k) * k if not final else table.num_rows
        for s in range(0, full, k):
            self._pq.write_table(table.slice(s, min(k, full - s)), row_group_size=k)
        rest = table.slice(full)
        self._pending = [rest] if rest.num_rows else []
        self._pending_rows = rest.num_rows

    def close(self) -> None:
        """Write what is pending and close the file (idempotent)."""
        if self._pq is not None:
            self._flush_groups(final=True)
            self._pq.close()
            self._pq = None


class ParquetReader:
    """The Parquet side of :class:`dualarm.logs.LogReader`.

    Attributes
    ----------
    columns : the schema's column names
    num_rows : int, from the footer
    system : LogSystem or None, from the file metadata
    warnings : list of str (always empty: a damaged Parquet file is refused)
    """

    def __init__(self, path: Path, required: tuple[str, ...]) -> None:
        _arrow.need_pyarrow(f"reading the Parquet log {path}")
        self.path = path
        self.warnings: list[str] = []
        self._pf = self._open()
        try:
            schema = self._pf.schema_arrow
            meta = self._pf.metadata
            self.num_rows = int(meta.num_rows)
            kv = meta.metadata or {}
        except Exception as exc:  # any pyarrow failure on a damaged footer
            raise LogFormatError(f"cannot read log {path}: damaged footer "
                                 f"({_one_line(exc)})") from None
        self.columns = tuple(schema.names)
        dup = sorted({c for c in self.columns if self.columns.count(c) > 1})
        if dup:   # as a CSV header: else the first of them would be read, the others not
            raise LogFormatError(f"{path}: duplicate column(s) {dup}")
        missing = [c for c in required if c not in self.columns]
        if missing:
            raise LogFormatError(f"{path}: missing required column(s) {missing}")
        _check_types(path, schema)
        raw = kv.get(SYSTEM_KEY.encode())
        for k, v in kv.items():
            if k == SYSTEM_KEY.encode():
                continue
            name = k.decode("utf-8", "replace")
            if looks_like_system(name, v[:4096].decode("utf-8", "replace")):
                raise LogFormatError(f"{path}: a damaged {SYSTEM_KEY} metadata entry "
                                     f"({name!r}): {DAMAGED_SYSTEM}")
        self.system = None
        if raw is not None:
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                raise LogFormatError(f"{path}: the recorded system is not UTF-8 text"
                                     ) from None
            self.system = parse_log_system(text, where=f"{path}: metadata {SYSTEM_KEY}")

    def _open(self):
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = self.path
        try:
            return pq.ParquetFile(path, page_checksum_verification=True)
        except OSError as exc:
            if exc.strerror:   # the operating system's: missing file, permissions
                raise LogFormatError(f"cannot read log {path}: {exc.strerror}") from exc
            raise LogFormatError(f"cannot read log {path}: not a Parquet file or a damaged "
                                 f"one ({_one_line(exc)})") from None
        except (pa.ArrowException, ValueError, IndexError, MemoryError) as exc:
            raise LogFormatError(f"cannot read log {path}: not a Parquet file "
                                 f"({_one_line(exc)})") from None

    def chunks(self, chunk_rows: int):
        """Log chunks of at most ``chunk_rows`` rows, row group by row group."""
        done = 0
        for g in range(self._pf.num_row_groups):
            batches = self._pf.iter_batches(batch_size=chunk_rows, row_groups=[g])
            while True:
                try:
                    batch = next(batches, None)
                    if batch is None:
                        break
                    log = log_from_arrow(batch, self.columns, trim=False,
                                         where=(self.path, done))
                except LogFormatError:
                    raise
                except Exception as exc:  # pyarrow on a damaged page
                    raise LogFormatError(f"cannot read log {self.path}: row group {g + 1} of "
                                         f"{self._pf.num_row_groups} is damaged "
                                         f"({_one_line(exc)})") from None
                done += len(log)
                yield log
        if done != self.num_rows:
            raise LogFormatError(f"cannot read log {self.path}: {done} rows read, the footer "
                                 f"says {self.num_rows} (damaged file)")


def _check_types(path: Path, schema) -> None:
    """LogFormatError for a schema column of the wrong type."""
    import pyarrow as pa

    for f in schema:
        t = f.type
        if f.name in NUMERIC:
            ok = pa.types.is_floating(t) or pa.types.is_integer(t)
            if f.name in COMMAND_COLUMNS:  # the simulation wrote them as text before
                ok = ok or is_text_type(pa, t)
            want = "a float64 number"
        elif f.name in TEXT_COLUMNS or f.name == LINK_PAIR:
            ok = is_text_type(pa, t)
            want = "a string"
        else:   # an extra column: kept as text, as a CSV's; any type that has a text form
            ok = not (pa.types.is_nested(t) or pa.types.is_binary(t)
                      or pa.types.is_large_binary(t) or pa.types.is_fixed_size_binary(t))
            want = "a type with a text form (number, string, boolean, time)"
        if not ok:
            raise LogFormatError(f"{path}: column {f.name!r} has type {t}, expected "
                                 f"{want} (docs/reference/logs.md)")
