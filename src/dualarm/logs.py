"""The CSV log schema (docs/logs.md): read, write, validate.

One row per tick. Columns, in this order (units in brackets)::

    t [s]
    q_left_1 .. q_left_7, q_right_1 .. q_right_7 [rad]
    left_B_x left_B_y left_B_z .. left_E_z, right_B_x .. right_E_z [m, O_base]
    force_left, force_right [N]       resultant end-effector force
    d, dc [m]                         centre-line distance, clearance d - r_i - r_j
    pair                              closest pair, e.g. CD-C'D' (empty when unknown)
    state                             safe | detected | fault
    stiffness_left, stiffness_right [N/m]
    fault                             fault reason (empty when none)

Extra columns after these are allowed and kept as text (e.g. sequence numbers from the
service). A log of a real robot may hold only ``t`` and the joint angles
(``REPLAY_COLUMNS``), in any order; missing numeric columns read as NaN, missing text
columns as "". NaN/inf are written as empty fields.

Precision (decimals written): t 6 (1 us), angles 9, key points, d, dc 6 (1 um), forces 4,
stiffness 3; trailing zeros of t and the stiffness are dropped. Numbers too large for
fixed point (|x| * 10**decimals >= 2**53) are written with 15 significant digits.
Reading is exact (every field reads as ``float(text)``).

Reading and writing whole logs run in compiled loops (:mod:`dualarm._logio`), about a
second per 10^6 rows per direction for the replay minimum; :class:`LogWriter` formats in
Python, one row at a time, to the same text.

Errors in a file name the file, the line (1-based, the header is line 1) and the column.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from dualarm.kinematics import SEGMENTS

__all__ = [
    "KEY_COLUMNS",
    "LOG_COLUMNS",
    "REPLAY_COLUMNS",
    "Log",
    "LogFormatError",
    "LogWriter",
    "pair_code",
    "parse_pair_code",
    "read_log",
    "write_log",
]

Q_LEFT = tuple(f"q_left_{i}" for i in range(1, 8))
Q_RIGHT = tuple(f"q_right_{i}" for i in range(1, 8))
KEY_LEFT = tuple(f"left_{p}_{c}" for p in "BCDE" for c in "xyz")
KEY_RIGHT = tuple(f"right_{p}_{c}" for p in "BCDE" for c in "xyz")
KEY_COLUMNS = KEY_LEFT + KEY_RIGHT
REPLAY_COLUMNS: tuple[str, ...] = ("t", *Q_LEFT, *Q_RIGHT)
TEXT_COLUMNS = ("pair", "state", "fault")
LOG_COLUMNS: tuple[str, ...] = (
    *REPLAY_COLUMNS, *KEY_LEFT, *KEY_RIGHT, "force_left", "force_right", "d", "dc", "pair",
    "state", "stiffness_left", "stiffness_right", "fault")

# decimals per numeric column: t to 1 us, rad to 1e-9, m to 1 um, N to 0.1 mN,
# N/m to 1e-3 (trailing zeros trimmed for t and the stiffness)
_DECIMALS = {"t": 6, "force_left": 4, "force_right": 4, "d": 6, "dc": 6,
             "stiffness_left": 3, "stiffness_right": 3}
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
    extra : dict of str -> (n,) str arrays, columns beyond the schema
    present : the columns that the file (or the producer) actually had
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
    extra: dict = field(default_factory=dict)
    present: tuple = LOG_COLUMNS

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
                   present=())

    def numeric_matrix(self) -> np.ndarray:
        """The numeric schema columns as an (n, k) array, in LOG_COLUMNS order."""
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
                "stiffness_right": (n,), "fault": (n,)}
        for f in fields(self):
            if f.name in want:
                got = np.shape(getattr(self, f.name))
                if got != want[f.name]:
                    raise ValueError(f"Expected log field `{f.name}` to have shape "
                                     f"{want[f.name]}, got {got}")


# ---------------------------------------------------------------------------- writing
def _num(v: float, col: str) -> str:
    """One number as write_log writes it ("" for NaN/inf)."""
    if not math.isfinite(v):
        return ""
    dec = _DECIMALS[col]
    if abs(v) * 10.0 ** dec >= 2.0 ** 53:
        return f"{v:.14e}"
    s = f"{v:.{dec}f}"
    if col in _TRIM and "." in s:
        s = s.rstrip("0").rstrip(".")
    if s.startswith("-") and s.strip("-0.") == "":
        s = s[1:]
    return s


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
               fault: str = "", **extra) -> None:
        """Buffer one row. Arrays: q (7,) rad; key points (4, 3) m (B..E) or None.

        May raise OSError from an automatic :meth:`flush` (rows counted in ``lost``).
        """
        vals = [_num(float(t), "t")]
        for qq, cols in ((q_left, Q_LEFT), (q_right, Q_RIGHT)):
            arr = np.broadcast_to(np.asarray(qq if qq is not None else np.nan, dtype=float),
                                  (7,))
            vals += [_num(float(v), c) for v, c in zip(arr, cols, strict=True)]
        for kp, cols in ((key_left, KEY_LEFT), (key_right, KEY_RIGHT)):
            arr = np.full(12, np.nan) if kp is None else np.asarray(kp, dtype=float).reshape(12)
            vals += [_num(float(v), c) for v, c in zip(arr, cols, strict=True)]
        if state not in ("", *_STATES):
            raise ValueError(f"Expected `state` to be one of {_STATES} or \"\", got {state!r}")
        vals += [_num(float(force_left), "force_left"), _num(float(force_right), "force_right"),
                 _num(float(d), "d"), _num(float(dc), "dc"),
                 pair_code(int(pair[0]), int(pair[1])), str(state),
                 _num(float(stiffness_left), "stiffness_left"),
                 _num(float(stiffness_right), "stiffness_right"), _text(fault)]
        unknown = set(extra) - set(self.extra_columns)
        if unknown:
            raise ValueError(f"unknown extra column(s) {sorted(unknown)}")
        vals += [_text(extra.get(c, "")) for c in self.extra_columns]
        line = ",".join(vals) + "\n"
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


def _text_codes(values, name: str) -> tuple[np.ndarray, list[bytes]]:
    """Code a text column: (n,) int64 codes and the list of distinct values as bytes."""
    vocab: dict = {}
    codes = np.array([vocab.setdefault(v, len(vocab)) for v in np.asarray(values).tolist()],
                     dtype=np.int64)
    words = [w if isinstance(w, str) else str(w) for w in vocab]
    for w in words:
        try:
            _text(w)
        except ValueError as exc:
            raise ValueError(f"log column `{name}`: {exc}") from None
    return codes, [w.encode("utf-8") for w in words]


def write_log(path: str | os.PathLike, log: Log, *, chunk: int = 50_000,
              progress=None, columns: tuple[str, ...] | None = None) -> None:
    """Write a whole :class:`Log` in the schema's column order, then its extra columns.

    ``columns``, if given, writes only those schema columns (in schema order), e.g.
    ``REPLAY_COLUMNS`` for a joint log like a real robot's; extra columns are always kept.

    Numbers are formatted by a compiled kernel with the precision of docs/logs.md (the
    same as :class:`LogWriter`, up to the rounding of exact ties); NaN/inf are written as
    empty fields. ``progress``, if given, is called as ``progress(rows_done, rows)`` after
    each chunk of ``chunk`` rows.

    Raises
    ------
    ValueError
        A field of the wrong shape, or text containing a comma, quote or newline.
    """
    from dualarm import _logio

    log.validate()
    n = len(log)
    extra_cols = tuple(log.extra)
    clash = set(extra_cols) & set(LOG_COLUMNS)
    if clash:
        raise ValueError(f"extra columns {sorted(clash)} clash with the log schema")
    for c in extra_cols:
        if np.shape(log.extra[c]) != (n,):
            raise ValueError(f"Expected extra column `{c}` to have shape ({n},), got "
                             f"{np.shape(log.extra[c])}")
    num = np.concatenate([log.numeric_matrix(), log.stiffness_left[:, None],
                          log.stiffness_right[:, None]], axis=1).astype(np.float64)
    num_names = [c for c in LOG_COLUMNS if c not in TEXT_COLUMNS]
    # text columns: pair (from the int codes), state, fault, extras
    pc = np.asarray(log.pair, dtype=np.int64)
    pair_codes = (np.clip(pc[:, 0], -1, 3) + 1) * 5 + (np.clip(pc[:, 1], -1, 3) + 1)
    pair_words = [pair_code(i, j).encode() for i in range(-1, 4) for j in range(-1, 4)]
    text_names = ["pair", "state", "fault", *extra_cols]
    codes_list = [pair_codes]
    words_list = [pair_words]
    for c in text_names[1:]:
        arr = getattr(log, c) if c in ("state", "fault") else log.extra[c]
        codes, words = _text_codes(arr, c)
        codes_list.append(codes)
        words_list.append(words)
    codes = np.stack(codes_list, axis=1) if n else np.zeros((0, len(text_names)), np.int64)
    vocab_bytes = np.frombuffer(b"".join(w for ws in words_list for w in ws) or b"\0",
                                dtype=np.uint8)
    spans, offs, pos = [], [], 0
    for ws in words_list:
        offs.append(len(spans))
        for w in ws:
            spans.append((pos, pos + len(w)))
            pos += len(w)
    vocab_span = np.array(spans, dtype=np.int64).reshape(-1, 2)
    vocab_off = np.array(offs, dtype=np.int64)
    if columns is None:
        columns = LOG_COLUMNS
    else:
        unknown = sorted(set(columns) - set(LOG_COLUMNS))
        if unknown:
            raise ValueError(f"Expected `columns` to be log schema columns, got {unknown}")
        columns = tuple(c for c in LOG_COLUMNS if c in set(columns))
    columns = columns + extra_cols
    plan_kind = np.array([1 if c in text_names else 0 for c in columns], dtype=np.int64)
    plan_index = np.array([text_names.index(c) if c in text_names else num_names.index(c)
                           for c in columns], dtype=np.int64)
    dec = np.array([_DECIMALS.get(c, 0) for c in columns], dtype=np.int64)
    trim = np.array([c in _TRIM for c in columns], dtype=np.int64)
    width = sum(max(19 + int(d), 23) if k == 0 else 0 for k, d in zip(plan_kind, dec,
                                                                       strict=True))
    width += len(columns) + sum(max((len(w) for w in ws), default=0) for ws in words_list)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    chunk = max(1, int(chunk))
    out = np.empty(min(chunk, max(n, 1)) * width, dtype=np.uint8)
    with open(path, "wb") as f:
        f.write((",".join(columns) + "\n").encode("utf-8"))
        for start in range(0, n, chunk):
            stop = min(n, start + chunk)
            m = _logio.format_rows(np.ascontiguousarray(num[start:stop]), plan_kind,
                                   plan_index, dec, trim,
                                   np.ascontiguousarray(codes[start:stop]), vocab_bytes,
                                   vocab_span, vocab_off, out)
            f.write(out[:m].data)
            if progress is not None:
                progress(stop, n)


# ---------------------------------------------------------------------------- reading
def _field_error(path: Path, line: int, header: list[str], col: int, text: str,
                 what: str) -> LogFormatError:
    return LogFormatError(f"{path}:{line}: column {col + 1} ({header[col]}): {what}: "
                          f"{text!r}")


def read_log(path: str | os.PathLike, *, required: tuple[str, ...] = REPLAY_COLUMNS) -> Log:
    """Read a CSV log (any subset of the schema's columns, in any order, plus extras).

    Parameters
    ----------
    path : the CSV file (UTF-8, comma-separated, header line first)
    required : columns that must be present (default: t and the 14 joint angles)

    Returns
    -------
    Log
        Missing numeric columns are NaN, missing text columns "", missing pairs -1;
        ``present`` holds the file's header.

    Raises
    ------
    LogFormatError
        An unreadable or empty file, missing or duplicate columns, a wrong number of
        fields, a non-number in a numeric column, an unknown pair or state; the message
        names the file, the line (1-based, the header is line 1) and the column.
    """
    from dualarm import _logio

    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LogFormatError(f"cannot read log {path}: {exc.strerror}") from exc
    nl = data.find(b"\n")
    head = data if nl < 0 else data[:nl]
    try:
        header_line = head.decode("utf-8")
    except UnicodeDecodeError:
        raise LogFormatError(f"{path}:1: the header is not UTF-8 text") from None
    header_line = header_line.removeprefix("\ufeff").rstrip("\r")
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
    numeric = [c for c in header if c in LOG_COLUMNS and c not in TEXT_COLUMNS]
    text = [c for c in header if c not in numeric]
    ncol = len(header)
    kind = np.array([1 if c in numeric else 2 for c in header], dtype=np.int8)
    num_index = np.array([numeric.index(c) if c in numeric else -1 for c in header],
                         dtype=np.int64)
    text_index = np.array([text.index(c) if c in text else -1 for c in header],
                          dtype=np.int64)
    buf = np.frombuffer(data, dtype=np.uint8)
    body_start = len(data) if nl < 0 else nl + 1
    cap = int(np.count_nonzero(buf[body_start:] == 10)) + 1
    num = np.full((cap, len(numeric)), np.nan)
    tspan = np.zeros((cap, len(text), 2), dtype=np.int64)
    tcodes = np.zeros((cap, len(text)), dtype=np.int64)
    vocab = np.zeros((len(text), _logio.MAX_VOCAB, 2), dtype=np.int64)
    nvocab = np.zeros(len(text), dtype=np.int64)
    fallback = np.zeros((cap, len(numeric)), dtype=np.uint8)
    rowline = np.zeros(cap, dtype=np.int64)
    n, err, line, col, nf, has_nl = _logio.parse_body(
        buf, body_start, ncol, kind, num_index, text_index, num, tspan, tcodes, vocab,
        nvocab, fallback, rowline)
    if err == _logio.ERR_FIELDS:
        trunc = " (truncated last line?)" if not has_nl else ""
        raise LogFormatError(f"{path}:{line}: expected {ncol} fields, got {nf}{trunc}")

    def cell(r_line: int, c: int) -> str:
        """The text of line r_line (1-based), column c, for messages and fallbacks."""
        lines = data.split(b"\n", r_line)  # only on the error / fallback path
        raw = lines[r_line - 1].rstrip(b"\r").split(b",")
        return raw[c].decode("utf-8", "replace") if c < len(raw) else ""

    if err == _logio.ERR_NUMBER:
        raise _field_error(path, line, header, col, cell(line, col), "not a number")
    num = num[:n]
    rowline = rowline[:n]
    rows_fb, cols_fb = np.nonzero(fallback[:n])
    if rows_fb.size:
        hcol = {k: header.index(c) for k, c in enumerate(numeric)}
        lines = data.split(b"\n")
        for r, k in zip(rows_fb.tolist(), cols_fb.tolist(), strict=True):
            li = int(rowline[r])
            raw = lines[li - 1].rstrip(b"\r").split(b",")[hcol[k]].decode("utf-8", "replace")
            try:
                num[r, k] = float(raw)
            except ValueError:
                raise _field_error(path, li, header, hcol[k], raw, "not a number") from None
    log = Log.empty(n)
    log.present = tuple(header)
    if n == 0:
        return log
    col = {c: num[:, k] for k, c in enumerate(numeric)}
    if "t" in col:
        log.t = col["t"].copy()
    for name, cols in (("q_left", Q_LEFT), ("q_right", Q_RIGHT), ("key_left", KEY_LEFT),
                       ("key_right", KEY_RIGHT)):
        if any(c in col for c in cols):
            arr = np.full((n, len(cols)), np.nan)
            for k, c in enumerate(cols):
                if c in col:
                    arr[:, k] = col[c]
            setattr(log, name, arr if name.startswith("q_") else arr.reshape(n, 4, 3))
    for c in ("force_left", "force_right", "d", "dc", "stiffness_left", "stiffness_right"):
        if c in col:
            setattr(log, c, col[c].copy())
    if text:
        values = {}
        for k, c in enumerate(text):
            codes = tcodes[:n, k]
            other = np.flatnonzero(codes < 0)
            try:
                words = [data[s:e].decode("utf-8") for s, e in vocab[k, :nvocab[k]].tolist()]
                others = [data[s:e].decode("utf-8") for s, e in tspan[other, k].tolist()]
            except UnicodeDecodeError:
                raise LogFormatError(f"{path}: column {header.index(c) + 1} ({c}): not "
                                     "UTF-8 text") from None
            values[c] = (codes, words, other, others)
        if "pair" in values:
            log.pair = _decode_pairs(*values["pair"], path, rowline, header.index("pair"))
        if "state" in values:
            codes, words, other, others = values["state"]
            bad = [r for r, w in zip(_first_rows(codes, len(words)), words, strict=True)
                   if w not in ("", *_STATES)]
            bad += [int(r) for r, w in zip(other, others, strict=True)
                    if w not in ("", *_STATES)]
            if bad:
                r = min(bad)
                raise LogFormatError(f"{path}:{rowline[r]}: column {header.index('state') + 1}"
                                     f" (state): expected safe, detected or fault, got "
                                     f"{_text_at(values['state'], r)!r}")
        objs = {c: _as_objects(*v) for c, v in values.items() if c != "pair"}
        if "state" in objs:
            log.state = objs["state"]
        if "fault" in objs:
            log.fault = objs["fault"]
        log.extra = {c: objs[c] for c in text if c not in TEXT_COLUMNS}
    return log


def _first_rows(codes: np.ndarray, nwords: int) -> list[int]:
    """Row of the first occurrence of each code 0..nwords-1."""
    first = np.full(nwords, len(codes), dtype=np.int64)
    ok = codes >= 0
    np.minimum.at(first, codes[ok], np.flatnonzero(ok))
    return first.tolist()


def _text_at(value, r: int) -> str:
    codes, words, other, others = value
    if codes[r] >= 0:
        return words[codes[r]]
    return others[int(np.searchsorted(other, r))]


def _as_objects(codes, words, other, others) -> np.ndarray:
    table = np.empty(len(words) + 1, dtype=object)
    table[:-1] = words
    table[-1] = ""
    out = table[codes]  # code -1 picks the last entry; filled below
    if len(other):
        out[other] = others
    return out


_STATES = ("safe", "detected", "fault")


def _decode_pairs(codes, words, other, others, path: Path, rowline: np.ndarray,
                  col: int) -> np.ndarray:
    """(n, 2) segment indices from the interned pair column; errors name line and column."""
    def parse(w: str, r: int) -> tuple[int, int]:
        try:
            return parse_pair_code(w)
        except ValueError as exc:
            raise LogFormatError(f"{path}:{rowline[r]}: column {col + 1} (pair): "
                                 f"{exc}") from None
    firsts = _first_rows(codes, len(words))
    order = sorted(range(len(words)), key=lambda k: firsts[k])
    table = np.full((len(words) + 1, 2), -1, dtype=np.int64)
    for k in order:  # report the earliest bad line first
        table[k] = parse(words[k], firsts[k])
    pair = table[codes]
    for r, w in zip(other.tolist(), others, strict=True):
        pair[r] = parse(w, r)
    return pair
