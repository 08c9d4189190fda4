"""The log schema (docs/reference/logs.md), CSV and Parquet: read, write, validate.

One row per tick. Columns, in this order (units in brackets)::

    t [s]
    q_left_1 .. q_left_7, q_right_1 .. q_right_7 [rad]
    left_B_x left_B_y left_B_z .. left_E_z, right_B_x .. right_E_z [m, O_base]
    force_left, force_right [N]       resultant end-effector force
    d, dc [m]                         centre-line distance, clearance d - r_i - r_j
    pair                              closest pair, e.g. CD-C'D' (empty when unknown)
    state                             safe | detected | fault | stop (monitor.STATES)
    stiffness_left, stiffness_right [N/m]
    fault                             fault reason (empty when none)
    threshold [m]                     df in effect (the speed-aware policies raise it)
    repulsion_left_x .. _z, repulsion_right_x .. _z [N, O_base]
                                      commanded repulsion force on each arm

Extra columns after these are allowed and kept as text (e.g. sequence numbers from the
service). A log of a real robot may hold only ``t`` and the joint angles
(``REPLAY_COLUMNS``), in any order; missing numeric columns read as NaN, missing text
columns as "". NaN/inf are written as empty fields.

Precision (decimals written): t 6 (1 us), angles 9, key points, d, dc, threshold 6
(1 um), forces and repulsion 4, stiffness 3; trailing zeros of t and the stiffness are
dropped. Numbers too large for fixed point (|x| * 10**decimals >= 2**53) are written with
15 significant digits.
Reading is exact (every field reads as ``float(text)``).

Two file formats with the same columns, units and meaning, chosen by the file name:
CSV (the text above) and Parquet (``.parquet`` / ``.pq``: float64 numbers with their unit
in the field metadata, null where a CSV field is empty; string text columns; row groups
of ``ROW_GROUP_ROWS`` rows). Both are read and written in chunks (:func:`open_log`,
:class:`LogFileWriter`), so memory does not grow with the length of a log.

CSV is read by pyarrow's CSV reader (the ``logs`` extra; measured 0.43 s for 10^6 rows of
the replay minimum against 1.19 s for ``np.loadtxt``, which also cannot read empty fields);
without pyarrow, and for the rare line pyarrow rejects, a line-by-line reader gives the
same values and names the first bad line and column. Numbers are written by one compiled
formatter (:mod:`dualarm.logs._format`), for whole logs and for :class:`LogWriter`'s rows.

Errors in a file name the file, the line (1-based, the header is line 1) and the column.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from dualarm._optional import install_hint, optional
from dualarm.model.arm import SEGMENTS
from dualarm.names import STATES

__all__ = [
    "COMMAND_COLUMNS",
    "KEY_COLUMNS",
    "LOG_COLUMNS",
    "Q_LEFT",
    "Q_RIGHT",
    "REPLAY_COLUMNS",
    "ROW_GROUP_ROWS",
    "UNITS",
    "Log",
    "LogFileWriter",
    "LogFormatError",
    "LogReader",
    "LogWriter",
    "concat_logs",
    "log_format",
    "open_log",
    "pair_code",
    "parquet_schema",
    "parse_pair_code",
    "read_log",
    "write_log",
]

Q_LEFT = tuple(f"q_left_{i}" for i in range(1, 8))
Q_RIGHT = tuple(f"q_right_{i}" for i in range(1, 8))
KEY_LEFT = tuple(f"left_{p}_{c}" for p in "BCDE" for c in "xyz")
KEY_RIGHT = tuple(f"right_{p}_{c}" for p in "BCDE" for c in "xyz")
KEY_COLUMNS = KEY_LEFT + KEY_RIGHT
REP_LEFT = tuple(f"repulsion_left_{c}" for c in "xyz")
REP_RIGHT = tuple(f"repulsion_right_{c}" for c in "xyz")
#: The monitor's commands beyond the stiffness (schema 2, at the end of the schema): the
#: threshold in effect, m, and the repulsion force on each arm, N, O_base.
COMMAND_COLUMNS: tuple[str, ...] = ("threshold", *REP_LEFT, *REP_RIGHT)
REPLAY_COLUMNS: tuple[str, ...] = ("t", *Q_LEFT, *Q_RIGHT)
TEXT_COLUMNS = ("pair", "state", "fault")
LOG_COLUMNS: tuple[str, ...] = (
    *REPLAY_COLUMNS, *KEY_LEFT, *KEY_RIGHT, "force_left", "force_right", "d", "dc", "pair",
    "state", "stiffness_left", "stiffness_right", "fault", *COMMAND_COLUMNS)

# decimals per numeric column: t to 1 us, rad to 1e-9, m to 1 um, N to 0.1 mN,
# N/m to 1e-3 (trailing zeros trimmed for t and the stiffness)
_DECIMALS = {"t": 6, "force_left": 4, "force_right": 4, "d": 6, "dc": 6,
             "stiffness_left": 3, "stiffness_right": 3, "threshold": 6}
for _c in REP_LEFT + REP_RIGHT:
    _DECIMALS[_c] = 4
for _c in Q_LEFT + Q_RIGHT:
    _DECIMALS[_c] = 9
for _c in KEY_COLUMNS:
    _DECIMALS[_c] = 6
_TRIM = frozenset({"t", "stiffness_left", "stiffness_right"})


class LogFormatError(ValueError):
    """A log file that cannot be read: the message names file, line and column."""


def pair_code(left_segment: int, right_segment: int) -> str:
    """ASCII name of a pair for logs, e.g. ``pair_code(2, 2) == "CD-C'D'"``; "" if < 0."""
    if left_segment < 0 or right_segment < 0:
        return ""
    r = SEGMENTS[right_segment]
    return f"{SEGMENTS[left_segment]}-{r[0]}'{r[1]}'"


_PAIR_CODES = {pair_code(i, j): (i, j) for i in range(4) for j in range(4)}


def parse_pair_code(text: str) -> tuple[int, int]:
    """Inverse of :func:`pair_code`; "" gives (-1, -1). Raises ValueError if unknown."""
    if text == "":
        return (-1, -1)
    try:
        return _PAIR_CODES[text]
    except KeyError:
        raise ValueError(f"unknown pair {text!r}; expected e.g. \"CD-C'D'\"") from None


@dataclass
class Log:
    """A log in memory; n rows. Missing numeric values are NaN, missing text is "".

    Attributes
    ----------
    t : (n,) s
    q_left, q_right : (n, 7) rad
    key_left, key_right : (n, 4, 3) m, key points B, C, D, E in O_base
    force_left, force_right : (n,) N
    d, dc : (n,) m
    pair : (n, 2) int, -1 where unknown
    state, fault : (n,) str (object arrays)
    stiffness_left, stiffness_right : (n,) N/m
    threshold : (n,) m, df in effect (None when constructing: NaN, unknown)
    repulsion_left, repulsion_right : (n, 3) N, O_base, commanded repulsion force on each
        arm (None when constructing: NaN, unknown)
    extra : dict of str -> (n,) str arrays, columns beyond the schema
    present : the columns that the file (or the producer) actually had

    A producer that still passes the threshold or repulsion columns as text in ``extra``
    (the simulation's columns before they joined the schema) gets them converted to
    numbers here ("" -> NaN), when the field itself is not given.
    """

    t: np.ndarray
    q_left: np.ndarray
    q_right: np.ndarray
    key_left: np.ndarray
    key_right: np.ndarray
    force_left: np.ndarray
    force_right: np.ndarray
    d: np.ndarray
    dc: np.ndarray
    pair: np.ndarray
    state: np.ndarray
    stiffness_left: np.ndarray
    stiffness_right: np.ndarray
    fault: np.ndarray
    threshold: np.ndarray | None = None
    repulsion_left: np.ndarray | None = None
    repulsion_right: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    present: tuple = LOG_COLUMNS

    def __post_init__(self) -> None:
        n = int(np.shape(self.t)[0])
        moved = [c for c in COMMAND_COLUMNS if c in self.extra]
        for name, cols in (("threshold", ("threshold",)), ("repulsion_left", REP_LEFT),
                           ("repulsion_right", REP_RIGHT)):
            given = getattr(self, name) is not None
            clash = [c for c in cols if c in self.extra]
            if given and clash:
                raise ValueError(f"log column(s) {clash} given both as `{name}` and in "
                                 "`extra`")
            if given:
                continue
            arr = np.full((n, len(cols)), np.nan)
            for k, c in enumerate(cols):
                if c in self.extra:
                    arr[:, k] = _numbers_from_text(self.extra[c], c)
            setattr(self, name, arr[:, 0] if name == "threshold" else arr)
        if moved:
            self.extra = {c: v for c, v in self.extra.items() if c not in moved}

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def empty(cls, n: int) -> Log:
        """n rows of NaN / "" / -1."""
        nan = np.full(n, np.nan)
        return cls(t=nan.copy(), q_left=np.full((n, 7), np.nan), q_right=np.full((n, 7), np.nan),
                   key_left=np.full((n, 4, 3), np.nan), key_right=np.full((n, 4, 3), np.nan),
                   force_left=nan.copy(), force_right=nan.copy(), d=nan.copy(), dc=nan.copy(),
                   pair=np.full((n, 2), -1, dtype=np.int64),
                   state=np.full(n, "", dtype=object), stiffness_left=nan.copy(),
                   stiffness_right=nan.copy(), fault=np.full(n, "", dtype=object),
                   threshold=nan.copy(), repulsion_left=np.full((n, 3), np.nan),
                   repulsion_right=np.full((n, 3), np.nan), present=())

    def take(self, rows) -> Log:
        """The rows ``rows`` (a slice, index array or boolean mask) as a new Log."""
        kw = {f.name: getattr(self, f.name)[rows] for f in fields(self)
              if f.name not in ("extra", "present")}
        return Log(**kw, extra={c: v[rows] for c, v in self.extra.items()},
                   present=self.present)

    def numeric_matrix(self) -> np.ndarray:
        """The numeric schema columns t .. dc (not the stiffness, threshold and
        repulsion) as an (n, 39) array, in LOG_COLUMNS order."""
        n = len(self)
        parts = [self.t[:, None], self.q_left, self.q_right, self.key_left.reshape(n, 12),
                 self.key_right.reshape(n, 12), self.force_left[:, None],
                 self.force_right[:, None], self.d[:, None], self.dc[:, None]]
        return np.concatenate(parts, axis=1)

    def validate(self) -> None:
        """Raise ValueError if an array has the wrong shape."""
        n = len(self)
        want = {"t": (n,), "q_left": (n, 7), "q_right": (n, 7), "key_left": (n, 4, 3),
                "key_right": (n, 4, 3), "force_left": (n,), "force_right": (n,), "d": (n,),
                "dc": (n,), "pair": (n, 2), "state": (n,), "stiffness_left": (n,),
                "stiffness_right": (n,), "fault": (n,), "threshold": (n,),
                "repulsion_left": (n, 3), "repulsion_right": (n, 3)}
        for f in fields(self):
            if f.name in want:
                got = np.shape(getattr(self, f.name))
                if got != want[f.name]:
                    raise ValueError(f"Expected log field `{f.name}` to have shape "
                                     f"{want[f.name]}, got {got}")


# ---------------------------------------------------------------------------- formats
#: Row group size of Parquet logs (and the default chunk of streaming reads/writes): about
#: 25 MB of a full log in memory, so reading or writing one at a time stays bounded.
ROW_GROUP_ROWS = 65_536
#: Bytes per block of the streaming CSV reader (about 45 000 rows of the replay minimum).
CSV_BLOCK_BYTES = 8 << 20

_NUMERIC = frozenset(c for c in LOG_COLUMNS if c not in TEXT_COLUMNS)
_NUM_ORDER = [c for c in LOG_COLUMNS if c in _NUMERIC]  # Log.numeric_matrix + stiffness
UNITS: dict[str, str] = {"t": "s", "force_left": "N", "force_right": "N", "d": "m",
                         "dc": "m", "stiffness_left": "N/m", "stiffness_right": "N/m",
                         "pair": "", "state": "", "fault": "", "threshold": "m"}
for _c in REP_LEFT + REP_RIGHT:
    UNITS[_c] = "N"
for _c in Q_LEFT + Q_RIGHT:
    UNITS[_c] = "rad"
for _c in KEY_COLUMNS:
    UNITS[_c] = "m"


def log_format(path: str | os.PathLike) -> str:
    """"parquet" for a ``.parquet`` / ``.pq`` file name, else "csv"."""
    return "parquet" if Path(path).suffix.lower() in (".parquet", ".pq") else "csv"


def _pyarrow():
    """pyarrow, or None when the ``logs`` extra is not installed."""
    if optional("pyarrow.csv") is None or optional("pyarrow.parquet") is None:
        return None
    return optional("pyarrow")


def _need_pyarrow(what: str):
    pa = _pyarrow()
    if pa is None:
        raise ImportError(f"{what} needs pyarrow: {install_hint('logs')}")
    return pa


# ---------------------------------------------------------------------------- writing
class _CsvFormat:
    """The one CSV formatter (compiled, :func:`dualarm.logs._format.format_rows`) for a column
    list: numbers with the decimals of ``_DECIMALS``, text columns from codes."""

    def __init__(self, columns: tuple[str, ...]) -> None:
        self.columns = tuple(columns)
        self.num_names = [c for c in self.columns if c in _NUMERIC]
        self.text_names = [c for c in self.columns if c not in _NUMERIC]
        self.kind = np.array([0 if c in _NUMERIC else 1 for c in self.columns], np.int64)
        self.index = np.array([self.num_names.index(c) if c in _NUMERIC
                               else self.text_names.index(c) for c in self.columns], np.int64)
        self.dec = np.array([_DECIMALS.get(c, 0) for c in self.columns], dtype=np.int64)
        self.trim = np.array([c in _TRIM for c in self.columns], dtype=np.int64)
        self.num_width = sum(max(19 + int(d), 23) for c, d in zip(self.columns, self.dec,
                                                                  strict=True)
                             if c in _NUMERIC) + len(self.columns)

    def format(self, num: np.ndarray, codes: np.ndarray, words: list[list[bytes]]) -> bytes:
        """Rows as CSV text: num (n, len(num_names)) float, codes (n, len(text_names)) int
        indexing ``words[j]`` for text column j."""
        from dualarm.logs import _format as _logio

        n = num.shape[0]
        vocab_bytes = np.frombuffer(b"".join(w for ws in words for w in ws) or b"\0",
                                    dtype=np.uint8)
        spans, offs, pos = [], [], 0
        for ws in words:
            offs.append(len(spans))
            for w in ws:
                spans.append((pos, pos + len(w)))
                pos += len(w)
        width = self.num_width + sum(max((len(w) for w in ws), default=0) for ws in words)
        out = np.empty(max(n, 1) * width, dtype=np.uint8)
        m = _logio.format_rows(np.ascontiguousarray(num, dtype=np.float64), self.kind,
                               self.index, self.dec, self.trim,
                               np.ascontiguousarray(codes, dtype=np.int64).reshape(n, -1),
                               vocab_bytes, np.array(spans, dtype=np.int64).reshape(-1, 2),
                               np.array(offs, dtype=np.int64), out)
        return out[:m].tobytes()

    def row(self, num: list[float], texts: list[str]) -> str:
        """One row (ending in a newline) from its numbers and texts in column order."""
        codes = np.zeros((1, len(texts)), dtype=np.int64)
        return self.format(np.array([num], dtype=np.float64), codes,
                           [[t.encode("utf-8")] for t in texts]).decode("utf-8")


class LogWriter:
    """Append rows to a new CSV log as they happen (simulation, service).

    Use as a context manager. Each :meth:`append` formats one row into a buffer; the rows
    reach the file on :meth:`flush` (also by itself every 256 KiB) and :meth:`close`.
    Non-finite numbers are written as empty fields.

    Nothing is overwritten and nothing is half written: the file must not exist
    (FileExistsError), and when a write fails (a full disk) the file is cut back to the
    end of the last complete row, the rows of that write are counted in :attr:`lost`, and
    the OSError is raised. ``written + lost + pending == rows`` at any time.
    """

    _AUTO_FLUSH = 1 << 18

    def __init__(self, path: str | os.PathLike, *, extra_columns: tuple[str, ...] = ()) -> None:
        self.path = Path(path)
        self.extra_columns = tuple(extra_columns)
        clash = set(self.extra_columns) & set(LOG_COLUMNS)
        if clash:
            raise ValueError(f"extra columns {sorted(clash)} clash with the log schema")
        self._fmt = _CsvFormat(LOG_COLUMNS + self.extra_columns)
        if log_format(self.path) != "csv":  # row by row is CSV; Parquet: LogFileWriter
            raise ValueError(f"LogWriter writes CSV, got {self.path.name!r}; write Parquet "
                             "with LogFileWriter or convert with write_log(read_log(...))")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise FileExistsError(f"the log {self.path} exists; a log is never overwritten"
                                  ) from None
        self._closed = False
        self._good = 0           # file size after the last complete write
        self._buf: list[str] = [",".join(LOG_COLUMNS + self.extra_columns) + "\n"]
        self._size = len(self._buf[0])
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
               repulsion_right=None, **extra) -> None:
        """Buffer one row. Arrays: q (7,) rad; key points (4, 3) m (B..E) or None;
        threshold m (df in effect); repulsion (3,) N in O_base or None (unknown: empty).

        May raise OSError from an automatic :meth:`flush` (rows counted in ``lost``).
        """
        num = [float(t)]
        for qq in (q_left, q_right):
            num += np.broadcast_to(np.asarray(qq if qq is not None else np.nan, dtype=float),
                                   (7,)).tolist()
        for kp in (key_left, key_right):
            num += (np.full(12, np.nan) if kp is None
                    else np.asarray(kp, dtype=float).reshape(12)).tolist()
        if state and state not in STATES:
            raise ValueError(f"Expected `state` to be one of {STATES} or \"\", got "
                             f"{state!r}")
        num += [float(force_left), float(force_right), float(d), float(dc),
                float(stiffness_left), float(stiffness_right), float(threshold)]
        for f in (repulsion_left, repulsion_right):
            num += (np.full(3, np.nan) if f is None
                    else np.asarray(f, dtype=float).reshape(3)).tolist()
        unknown = set(extra) - set(self.extra_columns)
        if unknown:
            raise ValueError(f"unknown extra column(s) {sorted(unknown)}")
        texts = [pair_code(int(pair[0]), int(pair[1])), str(state), _text(fault),
                 *(_text(extra.get(c, "")) for c in self.extra_columns)]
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


def _text(v) -> str:
    s = str(v)
    if any(ch in s for ch in ",\n\r\""):
        raise ValueError(f"text field {s!r} may not contain commas, quotes or newlines")
    return s


def _text_codes(values, name: str) -> tuple[np.ndarray, list[str]]:
    """Code a text column: (n,) int64 codes and the list of distinct values."""
    words = None
    pa = _pyarrow()
    if pa is not None:  # dictionary encoding in C++ (a Python loop is ~5 s per 10^6 x 2)
        try:
            enc = pa.array(np.asarray(values, dtype=object), type=pa.string()
                           ).dictionary_encode()
        except (pa.ArrowException, TypeError):
            enc = None  # not all str: the loop below turns them into text
        if enc is not None and enc.null_count == 0:
            codes = np.asarray(enc.indices, dtype=np.int64)
            words = enc.dictionary.to_pylist()
    if words is None:
        vocab: dict = {}
        codes = np.array([vocab.setdefault(v, len(vocab))
                          for v in np.asarray(values).tolist()], dtype=np.int64)
        words = [w if isinstance(w, str) else str(w) for w in vocab]
    for w in words:
        try:
            _text(w)
        except ValueError as exc:
            raise ValueError(f"log column `{name}`: {exc}") from None
    return codes, words


def _schema_columns(columns: tuple[str, ...] | None) -> tuple[str, ...]:
    if columns is None:
        return LOG_COLUMNS
    unknown = sorted(set(columns) - set(LOG_COLUMNS))
    if unknown:
        raise ValueError(f"Expected `columns` to be log schema columns, got {unknown}")
    return tuple(c for c in LOG_COLUMNS if c in set(columns))


def _column_values(log: Log, c: str) -> np.ndarray:
    """One schema column of a Log as an (n,) array (float, or object for text)."""
    if c == "t":
        return log.t
    if c in _Q_INDEX:
        side, k = _Q_INDEX[c]
        return (log.q_left if side == "left" else log.q_right)[:, k]
    if c in _KEY_INDEX:
        side, p, k = _KEY_INDEX[c]
        return (log.key_left if side == "left" else log.key_right)[:, p, k]
    if c in _REP_INDEX:
        side, k = _REP_INDEX[c]
        return (log.repulsion_left if side == "left" else log.repulsion_right)[:, k]
    if c == "pair":
        return np.array([pair_code(i, j) for i in range(-1, 4) for j in range(-1, 4)],
                        dtype=object)[_pair_index(log.pair)]
    return getattr(log, c)


def _pair_index(pair: np.ndarray) -> np.ndarray:
    """Codes 0..24 of (n, 2) pairs into the table of pair_code(i, j), i, j in -1..3."""
    pc = np.asarray(pair, dtype=np.int64)
    return (np.clip(pc[:, 0], -1, 3) + 1) * 5 + (np.clip(pc[:, 1], -1, 3) + 1)


_Q_INDEX = {c: (side, k) for side, cols in (("left", Q_LEFT), ("right", Q_RIGHT))
            for k, c in enumerate(cols)}
_REP_INDEX = {c: (side, k) for side, cols in (("left", REP_LEFT), ("right", REP_RIGHT))
              for k, c in enumerate(cols)}
_KEY_INDEX = {c: (side, p, k) for side, cols in (("left", KEY_LEFT), ("right", KEY_RIGHT))
              for p in range(4) for k in range(3) for c in [cols[3 * p + k]]}


def parquet_schema(columns: tuple[str, ...] | None = None,
                   extra_columns: tuple[str, ...] = ()):
    """The pyarrow schema of a Parquet log: float64 numbers (unit in the field metadata,
    null where a CSV field is empty), string text columns; extra columns as strings."""
    pa = _need_pyarrow("a Parquet log")
    fields_ = []
    for c in _schema_columns(columns) + tuple(extra_columns):
        if c in _NUMERIC:
            fields_.append(pa.field(c, pa.float64(), metadata={"unit": UNITS[c]}))
        else:
            fields_.append(pa.field(c, pa.string()))
    return pa.schema(fields_, metadata={"dualarm_log": "2", "docs": "docs/reference/logs.md"})


class LogFileWriter:
    """Write a log chunk by chunk, CSV or Parquet by the file name (:func:`log_format`).

    ``write(log)`` appends the rows of a :class:`Log` (any number); memory is that of one
    chunk. CSV: the schema's text with the precision of docs/reference/logs.md (the formatter of
    :class:`LogWriter`); Parquet: the same columns and units, float64 (null for NaN/inf),
    strings, row groups of ``row_group_rows`` rows. ``columns`` selects schema columns
    (e.g. REPLAY_COLUMNS); ``extra_columns`` come after them, as text. Use as a context
    manager; on an exception the partial file is removed.
    """

    def __init__(self, path: str | os.PathLike, *, columns: tuple[str, ...] | None = None,
                 extra_columns: tuple[str, ...] = (),
                 row_group_rows: int = ROW_GROUP_ROWS) -> None:
        self.path = Path(path)
        self.format = log_format(self.path)
        self.extra_columns = tuple(extra_columns)
        clash = set(self.extra_columns) & set(LOG_COLUMNS)
        if clash:
            raise ValueError(f"extra columns {sorted(clash)} clash with the log schema")
        self.columns = _schema_columns(columns) + self.extra_columns
        self.rows = 0
        self._row_group = max(1, int(row_group_rows))
        if self.format == "parquet":
            self._schema = parquet_schema(_schema_columns(columns), self.extra_columns)
            import pyarrow.parquet as pq

            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._pq = pq.ParquetWriter(self.path, self._schema, compression="snappy")
            self._pending: list = []
            self._pending_rows = 0
        else:
            self._fmt = _CsvFormat(self.columns)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "wb")
            self._f.write((",".join(self.columns) + "\n").encode("utf-8"))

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
        if self.format == "parquet":
            self._write_parquet(log)
        else:
            self._write_csv(log)
        self.rows += n

    def _write_csv(self, log: Log) -> None:
        fmt = self._fmt
        full = np.concatenate([log.numeric_matrix(), log.stiffness_left[:, None],
                               log.stiffness_right[:, None], log.threshold[:, None],
                               log.repulsion_left, log.repulsion_right], axis=1)
        num = full[:, [_NUM_ORDER.index(c) for c in fmt.num_names]]
        codes, words = [], []
        for c in fmt.text_names:
            if c == "pair":
                codes.append(_pair_index(log.pair))
                words.append([pair_code(i, j).encode() for i in range(-1, 4)
                              for j in range(-1, 4)])
            else:
                cc, ww = _text_codes(log.extra[c] if c in log.extra else getattr(log, c), c)
                codes.append(cc)
                words.append([w.encode("utf-8") for w in ww])
        code_arr = (np.stack(codes, axis=1) if codes
                    else np.zeros((len(log), 0), dtype=np.int64))
        step = 8192  # rows per formatting buffer (about 1.3 KB a row of a full log)
        for s in range(0, len(log), step):
            self._f.write(fmt.format(num[s:s + step], code_arr[s:s + step], words))

    def _write_parquet(self, log: Log) -> None:
        import pyarrow as pa

        arrays = []
        for c in self.columns:
            if c in _NUMERIC:
                v = np.asarray(_column_values(log, c), dtype=np.float64)
                arrays.append(pa.array(v, mask=~np.isfinite(v), type=pa.float64()))
            else:
                v = log.extra[c] if c in log.extra else _column_values(log, c)
                arr = pa.array(np.asarray(v, dtype=object), type=pa.string())
                for w in arr.unique().to_pylist():  # the CSV rule: no commas, quotes, newlines
                    try:
                        _text(w)
                    except ValueError as exc:
                        raise ValueError(f"log column `{c}`: {exc}") from None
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
        if self.format == "parquet":
            if self._pq is not None:
                self._flush_groups(final=True)
                self._pq.close()
                self._pq = None
        elif not self._f.closed:
            self._f.close()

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
              progress=None, columns: tuple[str, ...] | None = None) -> None:
    """Write a whole :class:`Log` in the schema's column order, then its extra columns.

    CSV or Parquet by the file name (``.parquet`` / ``.pq``: Parquet, else CSV; see
    :class:`LogFileWriter`). ``columns``, if given, writes only those schema columns (in
    schema order), e.g. ``REPLAY_COLUMNS`` for a joint log like a real robot's; extra
    columns are always kept. NaN/inf are written as empty fields (CSV) or null (Parquet).
    ``progress``, if given, is called as ``progress(rows_done, rows)`` after each chunk of
    ``chunk`` rows.

    Raises
    ------
    ValueError
        A field of the wrong shape, or text containing a comma, quote or newline.
    ImportError
        A Parquet file name without pyarrow installed.
    """
    log.validate()
    n = len(log)
    extra_cols = tuple(log.extra)
    for c in extra_cols:
        if np.shape(log.extra[c]) != (n,):
            raise ValueError(f"Expected extra column `{c}` to have shape ({n},), got "
                             f"{np.shape(log.extra[c])}")
    for c in ("state", "fault"):  # check the text before creating the file
        _text_codes(getattr(log, c), c)
    chunk = max(1, int(chunk))
    with LogFileWriter(path, columns=columns, extra_columns=extra_cols) as w:
        for start in range(0, n, chunk):
            stop = min(n, start + chunk)
            w.write(log.take(slice(start, stop)))
            if progress is not None:
                progress(stop, n)


def concat_logs(parts: list[Log]) -> Log:
    """One Log of the rows of ``parts`` in order (their columns as in the first)."""
    if not parts:
        return Log.empty(0)
    if len(parts) == 1:
        return parts[0]
    kw = {f.name: np.concatenate([getattr(p, f.name) for p in parts])
          for f in fields(Log) if f.name not in ("extra", "present")}
    extra = {c: np.concatenate([p.extra[c] for p in parts]) for c in parts[0].extra}
    return Log(**kw, extra=extra, present=parts[0].present)


# ---------------------------------------------------------------------------- reading
class LogReader:
    """A log file read chunk by chunk: ``for chunk in open_log(path): ...``.

    Attributes
    ----------
    path : Path
    format : "csv" or "parquet"
    columns : tuple of str, the file's columns (header / schema) in order
    num_rows : int or None, the number of rows when the file says (Parquet), else None

    Iterating yields :class:`Log` chunks of at most about ``chunk_rows`` rows (CSV: blocks
    of ``CSV_BLOCK_BYTES``), each with ``present`` = ``columns``. Errors are raised as
    :class:`LogFormatError` when the chunk that holds them is reached.
    """

    def __init__(self, path: str | os.PathLike, *, required: tuple[str, ...] = REPLAY_COLUMNS,
                 chunk_rows: int = ROW_GROUP_ROWS) -> None:
        self.path = Path(path)
        self.format = log_format(self.path)
        self.chunk_rows = max(1, int(chunk_rows))
        self.num_rows: int | None = None
        if self.format == "parquet":
            self._open_parquet(required)
        else:
            self._open_csv(required)

    # -- CSV -------------------------------------------------------------------------
    def _open_csv(self, required: tuple[str, ...]) -> None:
        path = self.path
        try:
            with open(path, "rb") as f:
                head = f.readline()
        except OSError as exc:
            raise LogFormatError(f"cannot read log {path}: {exc.strerror}") from exc
        self._header_bytes = len(head)
        try:
            header_line = head.decode("utf-8")
        except UnicodeDecodeError:
            raise LogFormatError(f"{path}:1: the header is not UTF-8 text") from None
        header_line = header_line.removeprefix("\ufeff").rstrip("\n").rstrip("\r")
        if header_line.strip() == "":
            raise LogFormatError(f"{path}:1: empty file, expected a header line")
        header = [c.strip() for c in header_line.split(",")]
        dup = sorted({c for c in header if header.count(c) > 1})
        if dup:
            raise LogFormatError(f"{path}:1: duplicate column(s) {dup}")
        if "" in header:
            raise LogFormatError(f"{path}:1: column {header.index('') + 1} has an empty name")
        missing = [c for c in required if c not in header]
        if missing:
            raise LogFormatError(f"{path}:1: missing required column(s) {missing}")
        self.columns = tuple(header)

    def _iter_csv(self):
        pa = _pyarrow()
        done = 0
        if pa is not None:
            import pyarrow.csv as pc

            types = {c: (pa.float64() if c in _NUMERIC else pa.string()) for c in self.columns}
            opts = (pc.ReadOptions(column_names=list(self.columns), block_size=CSV_BLOCK_BYTES),
                    pc.ParseOptions(quote_char=False, ignore_empty_lines=True),
                    pc.ConvertOptions(column_types=types, null_values=[""],
                                      strings_can_be_null=False))
            relocate = False
            try:
                # blocks of whole lines read here and parsed by pyarrow one at a time
                # (its own streaming reader reads the whole file ahead: memory ~ file size)
                for data in _line_blocks(self.path, self._header_bytes, CSV_BLOCK_BYTES):
                    block = pc.read_csv(pa.py_buffer(data), read_options=opts[0],
                                        parse_options=opts[1], convert_options=opts[2])
                    del data
                    for s in range(0, block.num_rows, self.chunk_rows):
                        try:
                            log = _log_from_arrow(block.slice(s, self.chunk_rows),
                                                  self.columns, trim=True, where=None)
                        except _Relocate:
                            relocate = True
                            break
                        done += len(log)
                        yield log
                    if relocate:
                        break
                if not relocate:
                    return
            except pa.ArrowInvalid:
                pass  # a malformed line or a number pyarrow does not take: see below
            except OSError as exc:
                raise LogFormatError(f"cannot read log {self.path}: {exc}") from exc
        # Without pyarrow, and from the first chunk that pyarrow could not take: the
        # line-by-line reader, which names the first bad line and column (or reads numbers
        # such as "nan" or "Infinity" as Python's float does).
        yield from _iter_csv_python(self.path, self.columns, done, self.chunk_rows)

    # -- Parquet ---------------------------------------------------------------------
    def _open_parquet(self, required: tuple[str, ...]) -> None:
        _need_pyarrow(f"reading the Parquet log {self.path}")
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = self.path
        try:
            self._pf = pq.ParquetFile(path)
        except OSError as exc:
            msg = exc.strerror or str(exc)
            raise LogFormatError(f"cannot read log {path}: {msg}") from exc
        except pa.ArrowException as exc:
            raise LogFormatError(f"cannot read log {path}: not a Parquet file "
                                 f"({str(exc).splitlines()[0]})") from exc
        schema = self._pf.schema_arrow
        self.columns = tuple(schema.names)
        missing = [c for c in required if c not in self.columns]
        if missing:
            raise LogFormatError(f"{path}: missing required column(s) {missing}")
        for f in schema:
            t = f.type
            if f.name in _NUMERIC:
                ok = pa.types.is_floating(t) or pa.types.is_integer(t)
                if f.name in COMMAND_COLUMNS:  # the simulation wrote them as text before
                    ok = ok or _is_text_type(pa, t)
                want = "a float64 number"
            else:
                ok = _is_text_type(pa, t)
                want = "a string"
            if not ok:
                raise LogFormatError(f"{path}: column {f.name!r} has type {t}, expected "
                                     f"{want} (docs/reference/logs.md)")
        self.num_rows = int(self._pf.metadata.num_rows)

    def _iter_parquet(self):
        import pyarrow as pa

        done = 0
        try:
            for batch in self._pf.iter_batches(batch_size=self.chunk_rows):
                yield _log_from_arrow(batch, self.columns, trim=False,
                                      where=(self.path, done))
                done += batch.num_rows
        except pa.ArrowException as exc:
            raise LogFormatError(f"cannot read log {self.path}: "
                                 f"{str(exc).splitlines()[0]}") from exc

    def __iter__(self):
        return self._iter_parquet() if self.format == "parquet" else self._iter_csv()


def open_log(path: str | os.PathLike, *, required: tuple[str, ...] = REPLAY_COLUMNS,
             chunk_rows: int = ROW_GROUP_ROWS) -> LogReader:
    """A :class:`LogReader` of a CSV or Parquet log (by the file name), for streaming.

    The header (CSV) or schema (Parquet) is checked here: a missing required column, a
    duplicate or empty name, a Parquet column of the wrong type raise LogFormatError.
    """
    return LogReader(path, required=required, chunk_rows=chunk_rows)


def read_log(path: str | os.PathLike, *, required: tuple[str, ...] = REPLAY_COLUMNS) -> Log:
    """Read a whole CSV or Parquet log (any subset of the schema's columns, in any order,
    plus extras).

    Parameters
    ----------
    path : the log; ``.parquet`` / ``.pq``: Parquet, else CSV (UTF-8, comma-separated,
        header line first)
    required : columns that must be present (default: t and the 14 joint angles)

    Returns
    -------
    Log
        Missing numeric columns are NaN, missing text columns "", missing pairs -1;
        ``present`` holds the file's columns.

    Raises
    ------
    LogFormatError
        An unreadable or empty file, missing or duplicate columns, a wrong number of
        fields, a non-number in a numeric column, an unknown pair or state, a Parquet
        column of the wrong type; for CSV the message names the file, the line (1-based,
        the header is line 1) and the column, for Parquet the file, the row and the column.
    """
    reader = open_log(path, required=required)
    parts = list(reader)
    if not parts:
        log = Log.empty(0)
        log.present = reader.columns
        return log
    return concat_logs(parts)


def _line_blocks(path: Path, start: int, size: int):
    """The bytes of ``path`` from ``start`` in blocks of about ``size`` that end at a line
    end (the last one may not); blocks of blank lines only are skipped."""
    with open(path, "rb") as f:
        f.seek(start)
        rest = b""
        while True:
            data = f.read(size)
            if not data:
                if rest.strip():
                    yield rest
                return
            buf = rest + data
            cut = buf.rfind(b"\n") + 1
            if cut == 0:
                rest = buf
                continue
            rest = buf[cut:]
            if buf[:cut].strip():
                yield buf[:cut]


def _is_text_type(pa, t) -> bool:
    return (pa.types.is_string(t) or pa.types.is_large_string(t)
            or (pa.types.is_dictionary(t) and pa.types.is_string(t.value_type)))


class _Relocate(Exception):
    """A value pyarrow read that the schema rejects: the line-by-line reader names it."""


def _log_from_columns(n: int, header: tuple[str, ...], num: dict, text: dict,
                      bad) -> Log:
    """Assemble a Log from numeric columns (name -> (n,) float) and text columns
    (name -> (codes (n,) int, words list[str])). ``bad(row, column, message)`` raises."""
    log = Log.empty(n)
    log.present = tuple(header)
    if "t" in num:
        log.t = num["t"]
    for name, cols in (("q_left", Q_LEFT), ("q_right", Q_RIGHT), ("key_left", KEY_LEFT),
                       ("key_right", KEY_RIGHT), ("repulsion_left", REP_LEFT),
                       ("repulsion_right", REP_RIGHT)):
        if any(c in num for c in cols):
            arr = np.full((n, len(cols)), np.nan)
            for k, c in enumerate(cols):
                if c in num:
                    arr[:, k] = num[c]
            setattr(log, name, arr.reshape(n, 4, 3) if name.startswith("key_") else arr)
    for c in ("force_left", "force_right", "d", "dc", "stiffness_left", "stiffness_right",
              "threshold"):
        if c in num:
            setattr(log, c, num[c])
    for c, (codes, words) in text.items():
        if c == "pair":
            table = np.full((len(words) + 1, 2), -1, dtype=np.int64)
            first = _first_rows(codes, len(words))
            for k in sorted(range(len(words)), key=lambda k: first[k]):
                try:
                    table[k] = parse_pair_code(words[k])
                except ValueError as exc:
                    bad(first[k], c, str(exc))
            log.pair = table[codes]
            continue
        if c == "state":
            first = _first_rows(codes, len(words))
            states = STATES
            wrong = [(first[k], w) for k, w in enumerate(words) if w not in ("", *states)]
            if wrong:
                r, w = min(wrong)
                bad(r, c, f"expected {', '.join(states[:-1])} or {states[-1]}, got {w!r}")
        table = np.empty(len(words), dtype=object)
        table[:] = words
        values = table[codes]
        if c == "state":
            log.state = values
        elif c == "fault":
            log.fault = values
        else:
            log.extra[c] = values
    return log


def _log_from_arrow(batch, header: tuple[str, ...], *, trim: bool, where) -> Log:
    """A Log from a pyarrow RecordBatch; where = (path, first row) for Parquet messages,
    None for CSV (a rejected value raises _Relocate: the line reader names its line)."""
    import pyarrow as pa
    import pyarrow.compute as pcomp

    n = batch.num_rows
    num, text = {}, {}
    for c in header:
        col = batch.column(header.index(c))
        if isinstance(col, pa.ChunkedArray):
            col = col.combine_chunks()
        if c in _NUMERIC:
            if _is_text_type(pa, col.type):  # a command column written as text (schema 1)
                try:
                    num[c] = _numbers_from_text(col.cast(pa.string()).fill_null("")
                                                .to_pylist(), c)
                except ValueError as exc:
                    if where is None:
                        raise _Relocate from None
                    raise LogFormatError(f"{where[0]}: column {c!r}: {exc}") from None
                continue
            col = col.cast(pa.float64())
            num[c] = np.array(col.to_numpy(zero_copy_only=False), dtype=np.float64)  # null: NaN
        else:
            if pa.types.is_dictionary(col.type):
                col = col.cast(pa.string())
            if trim:
                col = pcomp.utf8_trim(col, characters=" \t")
            col = col.fill_null("")
            enc = col.dictionary_encode()
            text[c] = (np.asarray(enc.indices, dtype=np.int64),
                       [str(w) for w in enc.dictionary.to_pylist()])

    def bad(r: int, c: str, msg: str):
        if where is None:
            raise _Relocate
        path, first = where
        raise LogFormatError(f"{path}: row {first + r + 1}, column {c!r}: {msg}")

    return _log_from_columns(n, header, num, text, bad)


def _iter_csv_python(path: Path, header: tuple[str, ...], skip: int, chunk_rows: int):
    """Line-by-line CSV reader (the core install's, and pyarrow's fallback): yields Log
    chunks after the first ``skip`` data rows; errors name line and column."""
    ncol = len(header)
    numeric = [k for k, c in enumerate(header) if c in _NUMERIC]
    textual = [k for k, c in enumerate(header) if c not in _NUMERIC]

    def flush(rows: list[list[str]], lines: list[int]) -> Log:
        n = len(rows)
        num = {}
        for k in numeric:
            vals = np.empty(n)
            for r, fields_ in enumerate(rows):
                s = fields_[k].strip()
                if s == "":
                    vals[r] = np.nan
                    continue
                try:
                    vals[r] = float(s)
                except ValueError:
                    raise LogFormatError(f"{path}:{lines[r]}: column {k + 1} ({header[k]}): "
                                         f"not a number: {fields_[k]!r}") from None
            num[header[k]] = vals
        text = {}
        for k in textual:
            vocab: dict[str, int] = {}
            codes = np.array([vocab.setdefault(f[k].strip(" \t"), len(vocab)) for f in rows],
                             dtype=np.int64)
            text[header[k]] = (codes, list(vocab))

        def bad(r: int, c: str, msg: str):
            raise LogFormatError(f"{path}:{lines[r]}: column {header.index(c) + 1} ({c}): "
                                 f"{msg}")
        return _log_from_columns(n, header, num, text, bad)

    rows: list[list[str]] = []
    lines: list[int] = []
    seen = 0
    try:
        f = open(path, encoding="utf-8", newline="")
    except OSError as exc:
        raise LogFormatError(f"cannot read log {path}: {exc.strerror}") from exc
    with f:
        f.readline()
        lineno = 1
        try:
            for raw in f:
                lineno += 1
                body = raw.rstrip("\n").rstrip("\r")
                if body == "":
                    continue
                if seen < skip:
                    seen += 1
                    continue
                parts = body.split(",")
                if len(parts) != ncol:
                    trunc = " (truncated last line?)" if not raw.endswith("\n") else ""
                    raise LogFormatError(f"{path}:{lineno}: expected {ncol} fields, got "
                                         f"{len(parts)}{trunc}")
                rows.append(parts)
                lines.append(lineno)
                if len(rows) >= chunk_rows:
                    yield flush(rows, lines)
                    rows, lines = [], []
        except UnicodeDecodeError:
            raise LogFormatError(f"{path}:{lineno + 1}: not UTF-8 text") from None
    if rows:
        yield flush(rows, lines)


def _first_rows(codes: np.ndarray, nwords: int) -> list[int]:
    """Row of the first occurrence of each code 0..nwords-1."""
    first = np.full(nwords, len(codes), dtype=np.int64)
    np.minimum.at(first, codes, np.arange(len(codes)))
    return first.tolist()


def _numbers_from_text(values, name: str) -> np.ndarray:
    """(n,) float from text ("" or blanks -> NaN); ValueError naming the column."""
    out = np.empty(len(values))
    for i, v in enumerate(np.asarray(values, dtype=object).tolist()):
        s = v.strip() if isinstance(v, str) else v
        try:
            out[i] = math.nan if s == "" else float(s)
        except (TypeError, ValueError):
            raise ValueError(f"log column `{name}`: not a number: {v!r}") from None
    return out
