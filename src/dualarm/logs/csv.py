"""CSV logs (docs/reference/logs.md): the formatter, the row writer, the chunk writer, the reader.

A CSV log is UTF-8 text: optional leading comment lines (``#`` first), the header line,
then one row per tick. The comment line ``# dualarm.system {...}`` holds the system that
judged the rows (:mod:`dualarm.logs.system`); every log dualarm writes with a system has
exactly that one comment line, so ``pyarrow.csv.read_csv(path,
read_options=pyarrow.csv.ReadOptions(skip_rows=1))`` or ``pandas.read_csv(path,
comment="#")`` read it as plain CSV.

Numbers are written by one compiled formatter (:mod:`dualarm.logs._format`, ahead of time
when built: :mod:`dualarm._aot`), for whole
logs and for :class:`LogWriter`'s rows. Reading goes through pyarrow's CSV reader (the
``logs`` extra) in blocks of whole lines; without pyarrow, and from the first block
pyarrow rejects, a line-by-line reader gives the same values and names the first bad
line and column. A last line that the file cut (no line break at the end, too few fields
or a field that is not a number) is dropped with a warning naming it; every complete row
before it is kept.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from dualarm import _aot
from dualarm.logs import _arrow
from dualarm.logs.schema import (
    LINK_PAIR,
    LOG_COLUMNS,
    NUMERIC,
    LogFormatError,
    check_text,
    decimals,
    link_pair_code,
    log_format,
    pair_code,
)
from dualarm.logs.system import (
    DAMAGED_SYSTEM,
    SYSTEM_KEY,
    LogSystem,
    as_log_system,
    link_columns,
    looks_like_system,
    parse_log_system,
)
from dualarm.logs.table import (
    Log,
    Relocate,
    coded_text,
    column_values,
    log_from_arrow,
    log_from_columns,
    pair_index,
)
from dualarm.names import STATES

__all__ = ["CSV_BLOCK_BYTES", "CsvFileWriter", "CsvFormat", "CsvReader", "CsvVocabulary",
           "LogWriter", "system_comment"]

#: Bytes per block of the streaming CSV reader (about 45 000 rows of the replay minimum).
CSV_BLOCK_BYTES = 8 << 20
#: Rows per block of :class:`CsvFileWriter` (a full log's block, numbers and text, is about
#: 3 MB; of 256 .. 4096, 2048 gave the writer thread of a 10^6-row replay the least CPU
#: time, 2 runs each on the 2-core host).
_WRITE_ROWS = 2048
_COMMENT = "# " + SYSTEM_KEY + " "


def system_comment(system: LogSystem | None) -> str:
    """The leading comment line of a CSV log recording ``system`` ("" for None)."""
    return "" if system is None else _COMMENT + system.text() + "\n"


# ---------------------------------------------------------------------------- writing
class CsvFormat:
    """The one CSV formatter (compiled, :func:`dualarm.logs._format.format_rows`) for a
    column list: numbers with the schema's decimals, text columns from codes."""

    def __init__(self, columns: tuple[str, ...]) -> None:
        self.columns = tuple(columns)
        self.num_names = [c for c in self.columns if c in NUMERIC]
        self.text_names = [c for c in self.columns if c not in NUMERIC]
        self.kind = np.array([0 if c in NUMERIC else 1 for c in self.columns], np.int64)
        num_at = {c: k for k, c in enumerate(self.num_names)}
        text_at = {c: k for k, c in enumerate(self.text_names)}
        self.index = np.array([num_at[c] if c in NUMERIC else text_at[c]
                               for c in self.columns], np.int64)
        self.dec = np.array([decimals(c)[0] for c in self.columns], dtype=np.int64)
        self.trim = np.array([decimals(c)[1] for c in self.columns], dtype=np.int64)
        self.num_width = sum(max(19 + int(d), 23) for c, d in zip(self.columns, self.dec,
                                                                  strict=True)
                             if c in NUMERIC) + len(self.columns)

    def format(self, num: np.ndarray, codes: np.ndarray, words: list[list[bytes]]) -> bytes:
        """Rows as CSV text: num (n, len(num_names)) float, codes (n, len(text_names)) int
        indexing ``words[j]`` for text column j."""
        num = np.ascontiguousarray(num, dtype=np.float64)
        if num.ndim != 2 or num.shape[1] != len(self.num_names):
            raise ValueError(f"Expected `num` to have shape (n, {len(self.num_names)}), got "
                             f"{num.shape}")
        n = num.shape[0]
        codes = np.ascontiguousarray(codes, dtype=np.int64).reshape(n, -1)
        vocab = self.vocabulary(words)
        out = np.empty(max(n, 1) * vocab.row_bytes, dtype=np.uint8)
        return out[:self.format_into(num, codes, vocab, out)].tobytes()

    def vocabulary(self, words: list[list[bytes]]) -> CsvVocabulary:
        """``words`` (one list of encoded words per text column) as :meth:`format_into`
        reads them, with the most bytes a row can take."""
        if len(words) != len(self.text_names):
            raise ValueError(f"Expected words of {len(self.text_names)} text columns, got "
                             f"{len(words)}")
        data, spans, offs = _vocabulary(words)
        return CsvVocabulary(data, spans, offs,
                             np.array([len(ws) for ws in words], dtype=np.int64),
                             self.num_width + sum(max((len(w) for w in ws), default=0)
                                                  for ws in words))

    def format_into(self, num: np.ndarray, codes: np.ndarray, vocab: CsvVocabulary,
                    out: np.ndarray) -> int:
        """The fast path of :meth:`format`: rows into ``out`` (uint8, C-contiguous, at
        least ``n * vocab.row_bytes``); returns the bytes written. num (n, len(num_names))
        float64 C-contiguous, codes (n, len(text_names)) int64 C-contiguous, each indexing
        its column's words in ``vocab`` (:meth:`vocabulary`); both are checked."""
        n = num.shape[0]
        if (num.dtype != np.float64 or num.ndim != 2 or num.shape[1] != len(self.num_names)
                or not num.flags.c_contiguous):
            raise ValueError(f"Expected `num` to be C-contiguous float64 (n, "
                             f"{len(self.num_names)}), got {num.dtype} {num.shape}")
        if (codes.dtype != np.int64 or codes.shape != (n, vocab.sizes.shape[0])
                or not codes.flags.c_contiguous):
            raise ValueError(f"Expected `codes` of {vocab.sizes.shape[0]} text columns, "
                             f"C-contiguous int64 ({n}, {vocab.sizes.shape[0]}), got "
                             f"{codes.dtype} {codes.shape}")
        if out.dtype != np.uint8 or out.ndim != 1 or out.shape[0] < n * vocab.row_bytes:
            raise ValueError(f"Expected `out` to be uint8 of at least {n * vocab.row_bytes} "
                             f"bytes, got {out.dtype} {out.shape}")
        # the compiled loop reads words[j][codes[r, j]] unchecked
        if n and vocab.sizes.shape[0] and (codes.min() < 0 or (codes >= vocab.sizes).any()):
            raise ValueError("Expected every text code to index its column's words")
        return _aot.log_kernels().format_rows(
            num, self.kind, self.index, self.dec, self.trim, codes, vocab.data, vocab.spans,
            vocab.offs, out)

    def row(self, num: list[float], texts: list[str]) -> str:
        """One row (ending in a newline) from its numbers and texts in column order."""
        codes = np.zeros((1, len(texts)), dtype=np.int64)
        return self.format(np.array([num], dtype=np.float64), codes,
                           [[t.encode("utf-8")] for t in texts]).decode("utf-8")


class CsvVocabulary(NamedTuple):
    """The text columns' words as the compiled formatter reads them
    (:meth:`CsvFormat.vocabulary`): every word's bytes ``data`` (uint8), ``spans``
    (n_words, 2) int64 (start, end) into them, ``offs`` (n_columns,) int64 the first span of
    each column, ``sizes`` (n_columns,) int64 the words per column, and ``row_bytes`` the
    most bytes one row can take."""

    data: np.ndarray
    spans: np.ndarray
    offs: np.ndarray
    sizes: np.ndarray
    row_bytes: int


def _vocabulary(words: list[list[bytes]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The text columns' words as the compiled formatter reads them: every word's bytes
    (uint8, writable, at least one byte), spans (n_words, 2) int64 (start, end) into them,
    and offs (n_columns,) int64, the first span of each column."""
    vocab = np.frombuffer(bytearray(b"".join(w for ws in words for w in ws) or b"\0"),
                          dtype=np.uint8)
    spans, offs, pos = [], [], 0
    for ws in words:
        offs.append(len(spans))
        for w in ws:
            spans.append((pos, pos + len(w)))
            pos += len(w)
    return (vocab, np.array(spans, dtype=np.int64).reshape(-1, 2),
            np.array(offs, dtype=np.int64))


def _vector(v, n: int, name: str) -> list[float]:
    """(n,) floats of an array-like (n values, or one for all), NaN for None; ValueError
    naming the field ``name`` for another number of values."""
    if v is None:
        return [math.nan] * n
    flat = np.asarray(v, dtype=float).reshape(-1)
    if flat.size not in (1, n):
        raise ValueError(f"Expected `{name}` to have {n} values, got shape {np.shape(v)}")
    return np.broadcast_to(flat, (n,)).tolist()


class LogWriter:
    """Append rows to a new CSV log as they happen (simulation, service).

    Use as a context manager. Each :meth:`append` formats one row into a buffer; the rows
    reach the file on :meth:`flush` (also by itself every 256 KiB) and :meth:`close`.
    Non-finite numbers are written as empty fields. ``system`` (a DualArmSystem or
    LogSystem, None: none) is recorded on the comment line before the header; a per-link
    system's log has the ``link_pair`` column after the schema's (named from the
    ``elements`` of each row), any other log has exactly LOG_COLUMNS and the extras.

    Nothing is overwritten and nothing is half written: the file must not exist
    (FileExistsError), and when a write fails (a full disk) the file is cut back to the
    end of the last complete row, the rows of that write are counted in :attr:`lost`, and
    the OSError is raised. ``written + lost + pending == rows`` at any time.
    """

    _AUTO_FLUSH = 1 << 18

    def __init__(self, path: str | os.PathLike, *, extra_columns: tuple[str, ...] = (),
                 system=None) -> None:
        self.path = Path(path)
        self.extra_columns = tuple(extra_columns)
        clash = set(self.extra_columns) & {*LOG_COLUMNS, LINK_PAIR}
        if clash:
            raise ValueError(f"extra columns {sorted(clash)} clash with the log schema")
        if log_format(self.path) != "csv":  # row by row is CSV; Parquet: LogFileWriter
            raise ValueError(f"LogWriter writes CSV, got {self.path.name!r}; write Parquet "
                             "with LogFileWriter or convert with write_log(read_log(...))")
        self.system = as_log_system(system)
        #: The schema columns written: LOG_COLUMNS, and ``link_pair`` for a per-link system.
        self.columns = LOG_COLUMNS + link_columns(self.system)
        self._names = self.system.system.element_names if len(self.columns) > len(
            LOG_COLUMNS) else None
        self._fmt = CsvFormat(self.columns + self.extra_columns)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise FileExistsError(f"the log {self.path} exists; a log is never overwritten"
                                  ) from None
        self._closed = False
        self._good = 0           # file size after the last complete write
        # the system line and the header: written with the first rows, and again with the
        # next ones for as long as no write has succeeded (a log started on a full disk
        # must not get rows without its header)
        self._head = system_comment(self.system) + ",".join(self.columns
                                                             + self.extra_columns) + "\n"
        self._buf: list[str] = [self._head]
        self._size = len(self._head)
        self._pending_rows = 0
        self.rows = 0
        self.written = 0
        self.lost = 0

    @property
    def pending(self) -> int:
        """Rows formatted but not yet written to the file."""
        return self._pending_rows

    def append(self, *, t: float, q_left, q_right, key_left=None, key_right=None,
               force_left: float = math.nan, force_right: float = math.nan,
               d: float = math.nan, dc: float = math.nan, pair=(-1, -1), state: str = "",
               stiffness_left: float = math.nan, stiffness_right: float = math.nan,
               fault: str = "", threshold: float = math.nan, repulsion_left=None,
               repulsion_right=None, elements=(-1, -1), **extra) -> None:
        """Buffer one row. Arrays: q (7,) rad; key points (4, 3) m (B..E) or None;
        threshold m (df in effect); repulsion (3,) N in O_base or None (unknown: empty);
        elements (left, right): the closest pair in the system's own elements
        (``TickResult.elements``; (-1, -1) unknown), written as ``link_pair`` in the log
        of a per-link system (the key-segment model's are ``pair`` itself).

        May raise OSError from an automatic :meth:`flush` (rows counted in ``lost``).
        """
        if state and state not in STATES:
            raise ValueError(f"Expected `state` to be one of {STATES} or \"\", got "
                             f"{state!r}")
        unknown = set(extra) - set(self.extra_columns)
        if unknown:
            raise ValueError(f"unknown extra column(s) {sorted(unknown)}")
        num = [float(t), *_vector(q_left, 7, "q_left"), *_vector(q_right, 7, "q_right"),
               *_vector(key_left, 12, "key_left"), *_vector(key_right, 12, "key_right"),
               float(force_left), float(force_right), float(d),
               float(dc), float(stiffness_left), float(stiffness_right), float(threshold),
               *_vector(repulsion_left, 3, "repulsion_left"),
               *_vector(repulsion_right, 3, "repulsion_right")]
        texts = [pair_code(int(pair[0]), int(pair[1])), str(state), check_text(fault)]
        if self._names is not None:
            texts.append(check_text(link_pair_code(self._names, int(elements[0]),
                                                   int(elements[1]))))
        texts += [check_text(extra.get(c, "")) for c in self.extra_columns]
        line = self._fmt.row(num, texts)
        self._buf.append(line)
        self._size += len(line)
        self._pending_rows += 1
        self.rows += 1
        if self._size >= self._AUTO_FLUSH:
            self.flush()

    def flush(self) -> None:
        """Write the buffered rows to the operating system, all of them or none.

        Raises OSError (e.g. ENOSPC) after cutting the file back to its last complete row;
        the rows of this write are then counted in :attr:`lost`.
        """
        if not self._buf or self._closed:
            return
        data = "".join(self._buf).encode("utf-8")
        n_rows = self._pending_rows
        self._buf = []
        self._size = 0
        self._pending_rows = 0
        view = memoryview(data)
        done = 0
        try:
            while done < len(data):
                done += os.write(self._fd, view[done:])
        except OSError:
            self.lost += n_rows
            try:
                os.ftruncate(self._fd, self._good)
                os.lseek(self._fd, self._good, os.SEEK_SET)
            except OSError:  # pragma: no cover - cannot even truncate
                pass
            if self._good == 0:
                self._buf = [self._head]
                self._size = len(self._head)
            raise
        self._good += len(data)
        self.written += n_rows

    def close(self) -> None:
        """Flush, fsync and close (idempotent); the file is closed even if the flush fails."""
        if self._closed:
            return
        try:
            self.flush()
            os.fsync(self._fd)
        finally:
            self._closed = True
            os.close(self._fd)

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class CsvFileWriter:
    """The CSV side of :class:`dualarm.logs.LogFileWriter`: the system comment line, the
    header of ``columns``, then the rows of each :meth:`write`."""

    def __init__(self, path: Path, columns: tuple[str, ...], system: LogSystem | None
                 ) -> None:
        self.columns = tuple(columns)
        self._fmt = CsvFormat(self.columns)
        self._scratch = _Scratch()
        self._f = open(path, "wb")
        self._f.write((system_comment(system) + ",".join(self.columns) + "\n")
                      .encode("utf-8"))

    def write(self, log: Log) -> None:
        """Append the rows of ``log`` (validated by the caller)."""
        fmt = self._fmt
        n = len(log)
        cols = [column_values(log, c) for c in fmt.num_names]
        codes, words = [], []
        for c in fmt.text_names:
            if c == "pair":
                codes.append(pair_index(log.pair))
                words.append([pair_code(i, j).encode() for i in range(-1, 4)
                              for j in range(-1, 4)])
            else:
                cc, ww = coded_text(log, c)
                codes.append(cc)
                words.append([w.encode("utf-8") for w in ww])
        code_arr = (np.stack(codes, axis=1) if codes else np.zeros((n, 0), dtype=np.int64))
        _format_range(fmt, cols, code_arr, fmt.vocabulary(words), n, self._scratch,
                      self._f.write)

    def close(self) -> None:
        """Close the file (idempotent)."""
        if not self._f.closed:
            self._f.close()


class _Scratch:
    """The buffers of a CsvFileWriter's blocks, grown as needed."""

    __slots__ = ("rows", "text")

    def __init__(self) -> None:
        self.rows = np.empty((0, 0))
        self.text = np.empty(0, dtype=np.uint8)

    def get(self, nrows: int, ncols: int, nbytes: int) -> tuple[np.ndarray, np.ndarray]:
        """rows (nrows, ncols) float64, text (nbytes,) uint8: views of the buffers."""
        if self.rows.shape[0] < nrows or self.rows.shape[1] != ncols:
            self.rows = np.empty((nrows, ncols))
        if self.text.shape[0] < nbytes:
            self.text = np.empty(nbytes, dtype=np.uint8)
        return self.rows[:nrows], self.text[:nbytes]


def _format_range(fmt: CsvFormat, cols: list[np.ndarray], codes: np.ndarray,
                  vocab: CsvVocabulary, n: int, scratch: _Scratch, write) -> None:
    """Rows ``0 .. n - 1`` of a chunk as CSV text to ``write``, block by block: a block's
    numbers (columns ``cols``, each (n,)) are copied once into the formatter's rows, so
    they and the block's text stay in the cache of one core between the copy, the
    formatter and the write."""
    step = _WRITE_ROWS
    m = min(step, n)
    rows, out = scratch.get(m, len(cols), max(1, m) * vocab.row_bytes)
    view = memoryview(out)
    for s in range(0, n, step):
        e = min(s + step, n)
        block = rows[:e - s]
        for k, col in enumerate(cols):
            block[:, k] = col[s:e]
        write(view[:fmt.format_into(block, codes[s:e], vocab, out)])


# ---------------------------------------------------------------------------- reading
class CsvReader:
    """The CSV side of :class:`dualarm.logs.LogReader`.

    Attributes
    ----------
    columns : the header's column names
    system : LogSystem or None, from the ``# dualarm.system`` comment line
    header_line : int, the header's line number (1-based)
    warnings : list of str, what was left out (filled while reading)
    """

    def __init__(self, path: Path, required: tuple[str, ...]) -> None:
        self.path = path
        self.system: LogSystem | None = None
        self.warnings: list[str] = []
        try:
            with open(path, "rb") as f:
                head, comments = _head(f)
        except OSError as exc:
            raise LogFormatError(f"cannot read log {path}: {exc.strerror or exc}") from exc
        except LogFormatError as exc:
            raise LogFormatError(f"{path}: {exc}") from None
        self.header_line = len(comments) + 1
        self._header_bytes = sum(len(c) for c in comments) + len(head)
        for k, raw in enumerate(comments):
            self._comment(raw, k + 1)
        self.columns = _header(path, head, self.header_line, required)

    def _comment(self, raw: bytes, lineno: int) -> None:
        where = f"{self.path}:{lineno}"
        try:
            text = raw.decode("utf-8").removeprefix("\ufeff").rstrip("\r\n")
        except UnicodeDecodeError:
            raise LogFormatError(f"{where}: the comment line is not UTF-8 text") from None
        if text.startswith(_COMMENT):
            if self.system is not None:
                raise LogFormatError(f"{where}: a second {SYSTEM_KEY} line")
            self.system = parse_log_system(text[len(_COMMENT):], where=where)
        elif looks_like_system(text):
            raise LogFormatError(f"{where}: a damaged {SYSTEM_KEY} line (expected it to "
                                 f"start with {_COMMENT.strip()!r} and one space): "
                                 f"{DAMAGED_SYSTEM}")

    def chunks(self, chunk_rows: int):
        """Log chunks of at most about ``chunk_rows`` rows; errors as LogFormatError."""
        pa = _arrow.pyarrow()
        done = 0
        if pa is not None:
            done = yield from self._arrow_chunks(pa, chunk_rows)
            if done is None:
                return
        # Without pyarrow, and from the first block that pyarrow could not take: the
        # line-by-line reader, which names the first bad line and column (or reads numbers
        # such as "nan" or "Infinity" as Python's float does).
        yield from _python_chunks(self, done, chunk_rows)

    def _arrow_chunks(self, pa, chunk_rows: int):
        """pyarrow's blocks; returns None when done, else the rows yielded before the block
        it rejected (the line reader goes on from there)."""
        import pyarrow.csv as pc

        types = {c: (pa.float64() if c in NUMERIC else pa.string()) for c in self.columns}
        opts = (pc.ReadOptions(column_names=list(self.columns), block_size=CSV_BLOCK_BYTES),
                pc.ParseOptions(quote_char=False, ignore_empty_lines=True),
                pc.ConvertOptions(column_types=types, null_values=[""],
                                  strings_can_be_null=False))
        done = 0
        try:
            # blocks of whole lines read here and parsed by pyarrow one at a time
            # (its own streaming reader reads the whole file ahead: memory ~ file size)
            for data in _line_blocks(self.path, self._header_bytes, CSV_BLOCK_BYTES):
                block = pc.read_csv(pa.py_buffer(data), read_options=opts[0],
                                    parse_options=opts[1], convert_options=opts[2])
                del data
                for s in range(0, block.num_rows, chunk_rows):
                    try:
                        log = log_from_arrow(block.slice(s, chunk_rows), self.columns,
                                             trim=True, where=None)
                    except (Relocate, UnicodeDecodeError):
                        return done
                    done += len(log)
                    yield log
        except pa.ArrowInvalid:
            return done  # a malformed line or a number pyarrow does not take
        except OSError as exc:
            raise LogFormatError(f"cannot read log {self.path}: {exc.strerror or exc}"
                                 ) from exc
        return None


#: The longest comment or header line read (bytes): a file without line ends is no log.
MAX_HEAD_LINE = 1 << 20


def _head(f) -> tuple[bytes, list[bytes]]:
    """(header line, the comment lines before it) of an open binary file; a line longer
    than :data:`MAX_HEAD_LINE` is refused (LogFormatError) before it fills the memory."""
    comments = []
    while True:
        line = f.readline(MAX_HEAD_LINE + 1)
        if len(line) > MAX_HEAD_LINE:
            raise LogFormatError(f"line {len(comments) + 1} is longer than "
                                 f"{MAX_HEAD_LINE >> 20} MiB: not a log's comment or header "
                                 "line (a file without line ends?)")
        if b"\r" in line.rstrip(b"\r\n"):
            raise LogFormatError(f"line {len(comments) + 1} holds a carriage return (CR) "
                                 "inside it: lines that end in CR alone are not read; "
                                 "convert the file to LF or CR LF line ends")
        if not line.lstrip(b"\xef\xbb\xbf").startswith(b"#"):
            return line, comments
        comments.append(line)


def _header(path: Path, head: bytes, lineno: int, required: tuple[str, ...]
            ) -> tuple[str, ...]:
    """The checked column names of a header line."""
    where = f"{path}:{lineno}"
    try:
        header_line = head.decode("utf-8")
    except UnicodeDecodeError:
        raise LogFormatError(f"{where}: the header is not UTF-8 text") from None
    header_line = header_line.removeprefix("\ufeff").rstrip("\n").rstrip("\r")
    if header_line.strip() == "":
        raise LogFormatError(f"{where}: empty file, expected a header line")
    if looks_like_system(header_line):
        raise LogFormatError(f"{where}: a damaged {SYSTEM_KEY} line in place of the header "
                             f"(expected it to start with {_COMMENT.strip()!r} and one "
                             f"space): {DAMAGED_SYSTEM}")
    header = [c.strip() for c in header_line.split(",")]
    seen: set[str] = set()
    dup = sorted({c for c in header if c in seen or seen.add(c)})
    if dup:
        more = f" and {len(dup) - 10} more" if len(dup) > 10 else ""
        raise LogFormatError(f"{where}: duplicate column(s) {dup[:10]}{more}")
    if "" in header:
        raise LogFormatError(f"{where}: column {header.index('') + 1} has an empty name")
    missing = [c for c in required if c not in header]
    if missing:
        raise LogFormatError(f"{where}: missing required column(s) {missing}")
    return tuple(header)


_NOT_BLANK = re.compile(rb"\S")


def _line_blocks(path: Path, start: int, size: int):
    """The bytes of ``path`` from ``start`` in blocks of about ``size`` that end at a line
    end (the last one may not), as memoryviews (no copy of a block); blocks of blank lines
    only are skipped."""
    with open(path, "rb") as f:
        f.seek(start)
        rest = b""
        while True:
            data = f.read(size)
            if not data:
                if rest.strip():
                    yield memoryview(rest)
                return
            buf = rest + data if rest else data
            cut = buf.rfind(b"\n") + 1
            if cut == 0:
                rest = buf
                continue
            rest = buf[cut:]
            if _NOT_BLANK.search(buf, 0, cut):
                yield memoryview(buf)[:cut]


class _Lines:
    """The data lines of a CSV log after its header: (line number, fields, complete)."""

    def __init__(self, reader: CsvReader) -> None:
        self.path = reader.path
        self.ncol = len(reader.columns)
        self.start = reader._header_bytes
        self.lineno = reader.header_line

    def __iter__(self):
        try:
            f = open(self.path, "rb")
        except OSError as exc:
            raise LogFormatError(f"cannot read log {self.path}: {exc.strerror}") from exc
        with f:
            f.seek(self.start)
            for raw in f:
                self.lineno += 1
                try:
                    body = raw.decode("utf-8").rstrip("\n").rstrip("\r")
                except UnicodeDecodeError:
                    if not raw.endswith(b"\n"):
                        yield self.lineno, None, False
                        return
                    raise LogFormatError(f"{self.path}:{self.lineno}: not UTF-8 text"
                                         ) from None
                if body == "":
                    continue
                yield self.lineno, body.split(","), raw.endswith(b"\n")


def _cut_reason(fields: list[str] | None, ncol: int, numeric: list[int]) -> str:
    """Why an unterminated last line cannot be a complete row ("" if it can)."""
    if fields is None:
        return "it is not UTF-8 text"
    if len(fields) != ncol:
        return f"{len(fields)} of {ncol} fields"
    for k in numeric:
        s = fields[k].strip()
        if s:
            try:
                float(s)
            except ValueError:
                return f"field {k + 1} is not a number: {fields[k]!r}"
    return ""


def _python_chunks(reader: CsvReader, skip: int, chunk_rows: int):
    """Line-by-line CSV reader (the core install's, and pyarrow's fallback): yields Log
    chunks after the first ``skip`` data rows; errors name line and column."""
    path, header = reader.path, reader.columns
    numeric = [k for k, c in enumerate(header) if c in NUMERIC]
    rows: list[list[str]] = []
    lines: list[int] = []
    seen = 0
    source = _Lines(reader)
    for lineno, parts, complete in source:
        if not complete:
            why = _cut_reason(parts, source.ncol, numeric)
            if why:
                reader.warnings.append(f"{path}:{lineno}: dropped the last line: the file "
                                       f"ends inside it ({why})")
                break
        if seen < skip:
            seen += 1
            continue
        if len(parts) != source.ncol:
            raise LogFormatError(f"{path}:{lineno}: expected {source.ncol} fields, got "
                                 f"{len(parts)}")
        rows.append(parts)
        lines.append(lineno)
        if len(rows) >= chunk_rows:
            yield _python_chunk(path, header, rows, lines)
            rows, lines = [], []
    if rows:
        yield _python_chunk(path, header, rows, lines)


def _python_chunk(path: Path, header: tuple[str, ...], rows: list[list[str]],
                  lines: list[int]) -> Log:
    """One Log of text rows (fields per row, their line numbers)."""
    n = len(rows)
    num = {}
    for k, c in enumerate(header):
        if c not in NUMERIC:
            continue
        vals = np.empty(n)
        for r, fields_ in enumerate(rows):
            s = fields_[k].strip()
            try:
                vals[r] = np.nan if s == "" else float(s)
            except ValueError:
                raise LogFormatError(f"{path}:{lines[r]}: column {k + 1} ({c}): "
                                     f"not a number: {fields_[k]!r}") from None
        num[c] = vals
    text = {}
    for k, c in enumerate(header):
        if c in NUMERIC:
            continue
        vocab: dict[str, int] = {}
        codes = np.array([vocab.setdefault(f[k].strip(" \t"), len(vocab)) for f in rows],
                         dtype=np.int64)
        text[c] = (codes, list(vocab))

    def bad(r: int, c: str, msg: str):
        raise LogFormatError(f"{path}:{lines[r]}: column {header.index(c) + 1} ({c}): {msg}")
    return log_from_columns(n, header, num, text, bad)
