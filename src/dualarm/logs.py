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

Extra columns after these are allowed and kept (e.g. sequence numbers from the service).
A log of a real robot may hold only ``t`` and the joint angles (``REPLAY_COLUMNS``);
missing numeric columns read as NaN, missing text columns as "".

Errors in a file name the file, the line (1-based, the header is line 1) and the column.
"""

from __future__ import annotations

import io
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

# printf formats per column: rad and s to 1e-9, m to 1 um, N to 0.1 mN
_FMT = {"t": "%.6f", "force_left": "%.4f", "force_right": "%.4f", "d": "%.6f", "dc": "%.6f",
        "stiffness_left": "%.6g", "stiffness_right": "%.6g"}
for _c in Q_LEFT + Q_RIGHT:
    _FMT[_c] = "%.9f"
for _c in KEY_COLUMNS:
    _FMT[_c] = "%.6f"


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
def _num(v: float, fmt: str) -> str:
    return "" if not math.isfinite(v) else fmt % v


class LogWriter:
    """Append rows to a CSV log as they happen (simulation, service).

    Use as a context manager. Each :meth:`append` writes one row; the file is flushed on
    :meth:`flush` and :meth:`close`. Non-finite numbers are written as empty fields.
    """

    def __init__(self, path: str | os.PathLike, *, extra_columns: tuple[str, ...] = ()) -> None:
        self.path = Path(path)
        self.extra_columns = tuple(extra_columns)
        clash = set(self.extra_columns) & set(LOG_COLUMNS)
        if clash:
            raise ValueError(f"extra columns {sorted(clash)} clash with the log schema")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w", encoding="utf-8", newline="\n")
        self._f.write(",".join(LOG_COLUMNS + self.extra_columns) + "\n")
        self.rows = 0

    def append(self, *, t: float, q_left, q_right, key_left=None, key_right=None,
               force_left: float = math.nan, force_right: float = math.nan,
               d: float = math.nan, dc: float = math.nan, pair=(-1, -1), state: str = "",
               stiffness_left: float = math.nan, stiffness_right: float = math.nan,
               fault: str = "", **extra) -> None:
        """Write one row. Arrays: q (7,) rad; key points (4, 3) m (B..E) or None."""
        vals = [_num(float(t), "%.6f")]
        vals += [_num(float(v), "%.9f") for v in np.broadcast_to(
            np.asarray(q_left if q_left is not None else np.nan, dtype=float), (7,))]
        vals += [_num(float(v), "%.9f") for v in np.broadcast_to(
            np.asarray(q_right if q_right is not None else np.nan, dtype=float), (7,))]
        for kp in (key_left, key_right):
            arr = np.full(12, np.nan) if kp is None else np.asarray(kp, dtype=float).reshape(12)
            vals += [_num(float(v), "%.6f") for v in arr]
        vals += [_num(float(force_left), "%.4f"), _num(float(force_right), "%.4f"),
                 _num(float(d), "%.6f"), _num(float(dc), "%.6f"),
                 pair_code(int(pair[0]), int(pair[1])), str(state),
                 _num(float(stiffness_left), "%.6g"), _num(float(stiffness_right), "%.6g"),
                 str(fault)]
        unknown = set(extra) - set(self.extra_columns)
        if unknown:
            raise ValueError(f"unknown extra column(s) {sorted(unknown)}")
        vals += [_text(extra.get(c, "")) for c in self.extra_columns]
        self._f.write(",".join(vals) + "\n")
        self.rows += 1

    def flush(self) -> None:
        """Push written rows to the operating system."""
        self._f.flush()

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if not self._f.closed:
            self._f.flush()
            os.fsync(self._f.fileno())
            self._f.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _text(v) -> str:
    s = str(v)
    if any(ch in s for ch in ",\n\r\""):
        raise ValueError(f"text field {s!r} may not contain commas, quotes or newlines")
    return s


def write_log(path: str | os.PathLike, log: Log, *, chunk: int = 100_000) -> None:
    """Write a whole :class:`Log` (fast: formatted in chunks of rows)."""
    log.validate()
    n = len(log)
    extra_cols = tuple(log.extra)
    num = log.numeric_matrix()
    num_cols = LOG_COLUMNS[:num.shape[1]]
    fmt_num = [_FMT[c] for c in num_cols]
    stiff = np.stack([log.stiffness_left, log.stiffness_right], axis=1)
    pair_txt = np.array([pair_code(i, j) for i in range(-1, 4) for j in range(-1, 4)],
                        dtype=object).reshape(5, 5)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(",".join(LOG_COLUMNS + extra_cols) + "\n")
        for start in range(0, n, chunk):
            stop = min(n, start + chunk)
            cols = [_format_column(num[start:stop, k], fmt_num[k]) for k in range(num.shape[1])]
            pc = log.pair[start:stop]
            cols.append(pair_txt[np.clip(pc[:, 0] + 1, 0, 4), np.clip(pc[:, 1] + 1, 0, 4)])
            cols.append(log.state[start:stop].astype(str).astype(object))
            cols.append(_format_column(stiff[start:stop, 0], _FMT["stiffness_left"]))
            cols.append(_format_column(stiff[start:stop, 1], _FMT["stiffness_right"]))
            cols.append(log.fault[start:stop].astype(str).astype(object))
            for c in extra_cols:
                cols.append(np.asarray(log.extra[c][start:stop]).astype(str).astype(object))
            buf = io.StringIO()
            for row in zip(*cols, strict=True):
                buf.write(",".join(row))
                buf.write("\n")
            f.write(buf.getvalue())


def _format_column(x: np.ndarray, fmt: str) -> np.ndarray:
    """Format a float column (NaN -> "") as an object array of str."""
    out = np.char.mod(fmt, np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)).astype(object)
    bad = ~np.isfinite(x)
    if bad.any():
        out[bad] = ""
    return out


# ---------------------------------------------------------------------------- reading
def _locate_error(path: Path, header: list[str], usecols: list[int]) -> LogFormatError:
    """Slow scan for the first bad field, only on the error path."""
    ncol = len(header)
    with open(path, encoding="utf-8", newline="") as f:
        next(f)
        for lineno, line in enumerate(f, start=2):
            raw = line.rstrip("\r\n")
            if not line.endswith("\n") and raw == "":
                break
            parts = raw.split(",")
            if len(parts) != ncol:
                trunc = " (truncated last line?)" if not line.endswith("\n") else ""
                return LogFormatError(f"{path}:{lineno}: expected {ncol} fields, got "
                                      f"{len(parts)}{trunc}")
            for k in usecols:
                v = parts[k]
                if v == "":
                    continue
                try:
                    float(v)
                except ValueError:
                    return LogFormatError(f"{path}:{lineno}: column {k + 1} ({header[k]}): "
                                          f"not a number: {v!r}")
    return LogFormatError(f"{path}: could not parse the file")


def read_log(path: str | os.PathLike, *, required: tuple[str, ...] = REPLAY_COLUMNS) -> Log:
    """Read a CSV log.

    Parameters
    ----------
    path : the CSV file
    required : columns that must be present (default: t and the 14 joint angles)

    Raises
    ------
    LogFormatError
        Missing or duplicate columns, a wrong number of fields, or a non-number in a
        numeric column; the message names the line and the column.
    """
    path = Path(path)
    try:
        f = open(path, encoding="utf-8", newline="")
    except OSError as exc:
        raise LogFormatError(f"cannot read log {path}: {exc.strerror}") from exc
    with f:
        first = f.readline()
        if not first:
            raise LogFormatError(f"{path}:1: empty file, expected a header line")
        header = first.rstrip("\r\n").split(",")
        body = f.read()
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise LogFormatError(f"{path}:1: duplicate column(s) {dup}")
    missing = [c for c in required if c not in header]
    if missing:
        raise LogFormatError(f"{path}:1: missing required column(s) {missing}")
    idx = {c: k for k, c in enumerate(header)}
    numeric = [c for c in header if c in idx and c not in TEXT_COLUMNS
               and c in LOG_COLUMNS]
    usecols = [idx[c] for c in numeric]
    lines = body.count("\n") + (0 if body.endswith("\n") or body == "" else 1)
    if body and not body.endswith("\n"):
        # a last line without newline is accepted only if it is complete
        last = body[body.rfind("\n") + 1:]
        if len(last.split(",")) != len(header):
            raise LogFormatError(f"{path}:{lines + 1}: expected {len(header)} fields, got "
                                 f"{len(last.split(','))} (truncated last line?)")
    n = lines
    log = Log.empty(n)
    if n == 0:
        log.present = tuple(header)
        return log
    try:
        with np.errstate(all="ignore"):
            num = np.loadtxt(io.StringIO(body), delimiter=",", usecols=usecols, ndmin=2,
                             dtype=np.float64, comments=None,
                             converters=lambda s: float(s) if s else math.nan)
    except ValueError:
        raise _locate_error(path, header, usecols) from None
    if num.shape != (n, len(usecols)):
        raise _locate_error(path, header, usecols)
    col = {c: num[:, k] for k, c in enumerate(numeric)}
    log.t = col["t"].copy() if "t" in col else log.t
    for name, cols, target in (("q_left", Q_LEFT, log.q_left), ("q_right", Q_RIGHT, log.q_right),
                               ("key_left", KEY_LEFT, None), ("key_right", KEY_RIGHT, None)):
        arr = target if target is not None else np.full((n, 12), np.nan)
        for k, c in enumerate(cols):
            if c in col:
                arr[:, k] = col[c]
        if target is None:
            setattr(log, name, arr.reshape(n, 4, 3))
    for c in ("force_left", "force_right", "d", "dc", "stiffness_left", "stiffness_right"):
        if c in col:
            setattr(log, c, col[c].copy())
    text = [c for c in header if c in TEXT_COLUMNS or c not in LOG_COLUMNS]
    if text:
        rows = body.splitlines()
        tidx = [idx[c] for c in text]
        values = {c: np.empty(n, dtype=object) for c in text}
        for r, line in enumerate(rows):
            parts = line.split(",")
            if len(parts) != len(header):
                raise LogFormatError(f"{path}:{r + 2}: expected {len(header)} fields, got "
                                     f"{len(parts)}")
            for c, k in zip(text, tidx, strict=True):
                values[c][r] = parts[k]
        if "pair" in values:
            pcs = {}
            pair = np.empty((n, 2), dtype=np.int64)
            for r, v in enumerate(values["pair"]):
                if v not in pcs:
                    try:
                        pcs[v] = parse_pair_code(v)
                    except ValueError as exc:
                        raise LogFormatError(f"{path}:{r + 2}: column {idx['pair'] + 1} "
                                             f"(pair): {exc}") from None
                pair[r] = pcs[v]
            log.pair = pair
        if "state" in values:
            ok = {"", "safe", "detected", "fault"}
            for r, v in enumerate(values["state"]):
                if v not in ok:
                    raise LogFormatError(f"{path}:{r + 2}: column {idx['state'] + 1} (state): "
                                         f"expected safe, detected or fault, got {v!r}")
            log.state = values["state"]
        if "fault" in values:
            log.fault = values["fault"]
        log.extra = {c: values[c] for c in text if c not in TEXT_COLUMNS}
    log.present = tuple(header)
    return log
