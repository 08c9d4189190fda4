"""A log in memory (:class:`Log`) and what turns columns into one and back.

The readers of :mod:`dualarm.logs.csv` and :mod:`dualarm.logs.parquet` build a
:class:`Log` with :func:`log_from_arrow` / :func:`log_from_columns`; the writers take its
columns with :func:`column_values`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from dualarm.logs import _arrow
from dualarm.logs.schema import (
    COMMAND_COLUMNS,
    KEY_LEFT,
    KEY_RIGHT,
    LINK_PAIR,
    LOG_COLUMNS,
    NUMERIC,
    Q_LEFT,
    Q_RIGHT,
    REP_LEFT,
    REP_RIGHT,
    LogFormatError,
    check_column_name,
    check_text,
    link_pair_code,
    pair_code,
    parse_pair_code,
)
from dualarm.model.arm import SEGMENTS
from dualarm.names import FAULTS, STATES

if TYPE_CHECKING:
    from dualarm.logs.system import LogSystem

__all__ = ["ARRAY_FIELDS", "Log", "Relocate", "check_words", "coded_text", "column_values",
           "concat_logs", "is_text_type", "link_pair_names", "log_from_arrow",
           "log_from_columns", "numbers_from_text", "pair_index", "schema_columns",
           "text_codes"]

#: The per-row array fields of :class:`Log`, in schema order.
ARRAY_FIELDS = ("t", "q_left", "q_right", "key_left", "key_right", "force_left",
                "force_right", "d", "dc", "pair", "state", "stiffness_left",
                "stiffness_right", "fault", "threshold", "repulsion_left", "repulsion_right",
                "link_pair")


@dataclass
class Log:
    """A log in memory; n rows. Missing numeric values are NaN, missing text is "".
    Read from a file, the fields of columns the file does not have are read-only arrays
    that take no memory (copy one to write into it); the others are the log's own.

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
    link_pair : (n,) str (object array), the closest pair in the links of a per-link
        system, e.g. ``lbr_link_5-lbr_link_6'`` ("" where unknown, and in the log of a
        key-segment system; None when constructing: ""). Written as the ``link_pair``
        column when the log's system is per-link (or the column is present)
    extra : dict of str -> (n,) str arrays, columns beyond the schema
    present : the columns that the file (or the producer) actually had
    system : dualarm.logs.LogSystem or None, the system recorded in the file (None: the
        file records none, or the log was not read from a file)
    warnings : tuple of str, one line each: what the reader left out (e.g. a CSV's cut
        last line), naming the file and the line
    coded : dict of str -> (codes, words), optional: text columns also given as (n,) int
        codes into a sequence of words, by a producer that has them (the replay's state
        and fault); a writer takes them instead of coding the names when they give the
        same names (:func:`coded_text`, checked), so a stale entry costs time, never a
        wrong file. ``take`` and ``concat_logs`` do not carry it.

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
    link_pair: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    present: tuple = LOG_COLUMNS
    system: LogSystem | None = None
    warnings: tuple = ()
    coded: dict = field(default_factory=dict)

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
                    arr[:, k] = numbers_from_text(self.extra[c], c)
            setattr(self, name, arr[:, 0] if name == "threshold" else arr)
        if moved:
            self.extra = {c: v for c, v in self.extra.items() if c not in moved}
        if LINK_PAIR in self.extra:  # a producer that gives it as an extra column
            if self.link_pair is not None:
                raise ValueError("log column `link_pair` given both as `link_pair` and in "
                                 "`extra`")
            self.link_pair = np.asarray(self.extra[LINK_PAIR], dtype=object)
            self.extra = {c: v for c, v in self.extra.items() if c != LINK_PAIR}
        if self.link_pair is None:
            self.link_pair = np.full(n, "", dtype=object)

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
                   repulsion_right=np.full((n, 3), np.nan),
                   link_pair=np.full(n, "", dtype=object), present=())

    def take(self, rows) -> Log:
        """The rows ``rows`` (a slice, index array or boolean mask) as a new Log."""
        kw = {name: getattr(self, name)[rows] for name in ARRAY_FIELDS}
        return Log(**kw, extra={c: v[rows] for c, v in self.extra.items()},
                   present=self.present, system=self.system, warnings=self.warnings)

    def numeric_matrix(self) -> np.ndarray:
        """The numeric schema columns t .. dc (not the stiffness, threshold and
        repulsion) as an (n, 39) array, in LOG_COLUMNS order."""
        n = len(self)
        parts = [self.t[:, None], self.q_left, self.q_right, self.key_left.reshape(n, 12),
                 self.key_right.reshape(n, 12), self.force_left[:, None],
                 self.force_right[:, None], self.d[:, None], self.dc[:, None]]
        return np.concatenate(parts, axis=1)

    def validate(self, *, values: bool = False) -> None:
        """Raise ValueError if an array has the wrong shape; with ``values``, also if a
        value cannot be written and read back as itself: a ``pair`` index outside -1..3, a
        ``state`` outside STATES (or ""), a ``fault`` outside FAULTS, an extra column
        name with a comma, quote or line break."""
        n = len(self)
        want = {"t": (n,), "q_left": (n, 7), "q_right": (n, 7), "key_left": (n, 4, 3),
                "key_right": (n, 4, 3), "force_left": (n,), "force_right": (n,), "d": (n,),
                "dc": (n,), "pair": (n, 2), "state": (n,), "stiffness_left": (n,),
                "stiffness_right": (n,), "fault": (n,), "threshold": (n,),
                "repulsion_left": (n, 3), "repulsion_right": (n, 3), "link_pair": (n,)}
        for name in ARRAY_FIELDS:
            got = np.shape(getattr(self, name))
            if got != want[name]:
                raise ValueError(f"Expected log field `{name}` to have shape "
                                 f"{want[name]}, got {got}")
        if not values:
            return
        pair = np.asarray(self.pair)
        if pair.size and (pair.dtype.kind not in "iu" or pair.min() < -1
                          or pair.max() >= len(SEGMENTS)):
            bad = pair[(pair < -1) | (pair >= len(SEGMENTS))] if pair.dtype.kind in "iu" \
                else pair.ravel()
            raise ValueError(f"Expected log field `pair` to hold segment indices -1 (none) "
                             f"to {len(SEGMENTS) - 1}, got {bad.ravel()[0].item()!r}")
        for name, allowed in (("state", ("", *STATES)), ("fault", FAULTS)):
            words = text_codes(getattr(self, name), name)[1]   # the text rule too
            wrong = sorted(set(words) - set(allowed))
            if wrong:
                raise ValueError(f"Expected log field `{name}` to hold only {allowed[1:]} or "
                                 f"\"\", got {wrong[0]!r}")
        for c in self.extra:
            check_column_name(c)

def concat_logs(parts: list[Log]) -> Log:
    """One Log of the rows of ``parts`` in order (their columns as in the first)."""
    if not parts:
        return Log.empty(0)
    if len(parts) == 1:
        return parts[0]
    kw = {name: np.concatenate([getattr(p, name) for p in parts]) for name in ARRAY_FIELDS}
    extra = {c: np.concatenate([p.extra[c] for p in parts]) for c in parts[0].extra}
    notes = tuple(dict.fromkeys(w for p in parts for w in p.warnings))
    return Log(**kw, extra=extra, present=parts[0].present, system=parts[0].system,
               warnings=notes)

def schema_columns(columns: tuple[str, ...] | None) -> tuple[str, ...]:
    """The schema columns of ``columns`` in schema order (None: all of LOG_COLUMNS;
    ``link_pair``, of a per-link system, comes after them)."""
    if columns is None:
        return LOG_COLUMNS
    unknown = sorted(set(columns) - set(LOG_COLUMNS) - {LINK_PAIR})
    if unknown:
        raise ValueError(f"Expected `columns` to be log schema columns, got {unknown}")
    return tuple(c for c in (*LOG_COLUMNS, LINK_PAIR) if c in set(columns))

def column_values(log: Log, c: str) -> np.ndarray:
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
                        dtype=object)[pair_index(log.pair)]
    return getattr(log, c)


def pair_index(pair: np.ndarray) -> np.ndarray:
    """Codes 0..24 of (n, 2) pairs into the table of pair_code(i, j), i, j in -1..3."""
    pc = np.asarray(pair, dtype=np.int64)
    return (np.clip(pc[:, 0], -1, 3) + 1) * 5 + (np.clip(pc[:, 1], -1, 3) + 1)


def link_pair_names(system, elements) -> np.ndarray:
    """The ``link_pair`` texts, (n,) object array, of (n, 2) element indices of a per-link
    ``system`` (a DualArmSystem: ``system.element_names``), e.g. ``lbr_link_5-lbr_link_6'``
    ("" where an index is -1)."""
    names = system.element_names
    el = np.asarray(elements, dtype=np.int64).reshape(-1, 2)
    nl, nr = len(names[0]), len(names[1])
    table = np.array([link_pair_code(names, i, j) for i in range(-1, nl)
                      for j in range(-1, nr)], dtype=object)
    code = (np.clip(el[:, 0], -1, nl - 1) + 1) * (nr + 1) + np.clip(el[:, 1], -1, nr - 1) + 1
    return table[code]


_Q_INDEX = {c: (side, k) for side, cols in (("left", Q_LEFT), ("right", Q_RIGHT))
            for k, c in enumerate(cols)}
_REP_INDEX = {c: (side, k) for side, cols in (("left", REP_LEFT), ("right", REP_RIGHT))
              for k, c in enumerate(cols)}
_KEY_INDEX = {c: (side, p, k) for side, cols in (("left", KEY_LEFT), ("right", KEY_RIGHT))
              for p in range(4) for k in range(3) for c in [cols[3 * p + k]]}

def text_codes(values, name: str) -> tuple[np.ndarray, list[str]]:
    """Code a text column: (n,) int64 codes and the list of distinct values."""
    words = None
    pa = _arrow.pyarrow()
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
    check_words(words, name)
    return codes, words


def check_words(words, name: str) -> None:
    """Raise ValueError naming column ``name`` if a word breaks the CSV text rule
    (:func:`dualarm.logs.schema.check_text`)."""
    for w in words:
        try:
            check_text(w)
        except ValueError as exc:
            raise ValueError(f"log column `{name}`: {exc}") from None

def coded_text(log: Log, name: str) -> tuple[np.ndarray, list[str]]:
    """Text column ``name`` of ``log`` (a schema field or an extra column) as ``(codes,
    words)``: (n,) int64 codes into the list of words, as :func:`text_codes`. From
    ``log.coded`` when its entry gives the column's names (checked: words[codes] equal to
    the column, element by element), else coded from the names."""
    values = log.extra[name] if name in log.extra else getattr(log, name)
    given = log.coded.get(name)
    if given is not None:
        codes, words = given
        codes = np.asarray(codes)
        words = list(words)
        n = len(values)
        if (codes.shape == (n,) and codes.dtype.kind in "iu" and words
                and (n == 0 or (0 <= codes.min() and codes.max() < len(words)))):
            codes = codes.astype(np.int64, copy=False)
            if np.array_equal(np.asarray(words, dtype=object)[codes],
                              np.asarray(values, dtype=object)):
                check_words(words, name)
                return codes, words
    return text_codes(values, name)


def is_text_type(pa, t) -> bool:
    """A pyarrow string, large string or dictionary-of-string type."""
    return (pa.types.is_string(t) or pa.types.is_large_string(t)
            or (pa.types.is_dictionary(t) and pa.types.is_string(t.value_type)))

class Relocate(Exception):
    """A value pyarrow read that the schema rejects: the line-by-line reader names it."""

def log_from_columns(n: int, header: tuple[str, ...], num: dict, text: dict,
                      bad) -> Log:
    """Assemble a Log from numeric columns (name -> (n,) float) and text columns
    (name -> (codes (n,) int, words list[str])). ``bad(row, column, message)`` raises.

    The fields of columns the file does not have are read-only NaN (-1, "") arrays that
    take no memory (``np.broadcast_to``; copy one to write into it)."""
    log = Log(t=num["t"] if "t" in num else _missing(np.nan, (n,)),
              q_left=_missing(np.nan, (n, 7)), q_right=_missing(np.nan, (n, 7)),
              key_left=_missing(np.nan, (n, 4, 3)), key_right=_missing(np.nan, (n, 4, 3)),
              force_left=_missing(np.nan, (n,)), force_right=_missing(np.nan, (n,)),
              d=_missing(np.nan, (n,)), dc=_missing(np.nan, (n,)),
              pair=_missing(np.int64(-1), (n, 2)), state=_missing(_EMPTY_TEXT, (n,)),
              stiffness_left=_missing(np.nan, (n,)), stiffness_right=_missing(np.nan, (n,)),
              fault=_missing(_EMPTY_TEXT, (n,)), threshold=_missing(np.nan, (n,)),
              repulsion_left=_missing(np.nan, (n, 3)),
              repulsion_right=_missing(np.nan, (n, 3)),
              link_pair=_missing(_EMPTY_TEXT, (n,)), present=tuple(header))
    for name, cols in (("q_left", Q_LEFT), ("q_right", Q_RIGHT), ("key_left", KEY_LEFT),
                       ("key_right", KEY_RIGHT), ("repulsion_left", REP_LEFT),
                       ("repulsion_right", REP_RIGHT)):
        if any(c in num for c in cols):
            every = all(c in num for c in cols)
            arr = np.empty((n, len(cols))) if every else np.full((n, len(cols)), np.nan)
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
            first = first_rows(codes, len(words))
            for k in sorted(range(len(words)), key=lambda k: first[k]):
                try:
                    table[k] = parse_pair_code(words[k])
                except ValueError as exc:
                    bad(first[k], c, str(exc))
            log.pair = table[codes]
            continue
        if c == "state":
            first = first_rows(codes, len(words))
            states = STATES
            wrong = [(first[k], w) for k, w in enumerate(words) if w not in ("", *states)]
            if wrong:
                r, w = min(wrong)
                bad(r, c, f"expected {', '.join(states[:-1])} or {states[-1]}, got {w!r}")
        if c == "fault":
            first = first_rows(codes, len(words))
            wrong = [(first[k], w) for k, w in enumerate(words) if w not in FAULTS]
            if wrong:
                r, w = min(wrong)
                bad(r, c, f"expected a fault code of dualarm.monitor.FAULTS or \"\", got {w!r}")
        table = np.empty(len(words), dtype=object)
        table[:] = words
        values = table[codes]
        if c == "state":
            log.state = values
        elif c == "fault":
            log.fault = values
        elif c == LINK_PAIR:
            log.link_pair = values
        else:
            log.extra[c] = values
    return log


_EMPTY_TEXT = np.array("", dtype=object)


def _missing(value, shape: tuple[int, ...]) -> np.ndarray:
    """A read-only array of ``value`` of ``shape`` that takes no memory."""
    return np.broadcast_to(value, shape)


def log_from_arrow(batch, header: tuple[str, ...], *, trim: bool, where) -> Log:
    """A Log from a pyarrow RecordBatch; where = (path, first row) for Parquet messages,
    None for CSV (a rejected value raises Relocate: the line reader names its line)."""
    import pyarrow as pa

    n = batch.num_rows
    num, text = {}, {}
    for k, c in enumerate(header):
        col = batch.column(k)
        if isinstance(col, pa.ChunkedArray):
            col = col.combine_chunks()
        if c in NUMERIC:
            if is_text_type(pa, col.type):  # a command column written as text (schema 1)
                try:
                    num[c] = numbers_from_text(col.cast(pa.string()).fill_null("")
                                                .to_pylist(), c)
                except ValueError as exc:
                    if where is None:
                        raise Relocate from None
                    raise LogFormatError(f"{where[0]}: column {c!r}: {exc}") from None
                continue
            # integers convert in NumPy (nulls: NaN); any other type by pyarrow's cast,
            # which imports pyarrow.compute (40 ms on a first call, 0.3 s on a slow disk)
            if col.type != pa.float64() and not pa.types.is_integer(col.type):
                col = col.cast(pa.float64())
            num[c] = np.array(col.to_numpy(zero_copy_only=False), dtype=np.float64)  # null: NaN
        else:
            if pa.types.is_dictionary(col.type) or not is_text_type(pa, col.type):
                col = col.cast(pa.string())   # an extra column of numbers: kept as text
            enc = col.fill_null("").dictionary_encode()
            codes = np.asarray(enc.indices, dtype=np.int64)
            words = [str(w) for w in enc.dictionary.to_pylist()]
            if trim:  # trimmed word by word: " a" and "a" become one word, in the order
                # of first occurrence (pyarrow.compute's utf8_trim costs its import)
                kept: dict[str, int] = {}
                remap = np.array([kept.setdefault(w.strip(" \t"), len(kept))
                                  for w in words], dtype=np.int64)
                if list(kept) != words:
                    codes, words = remap[codes], list(kept)
            text[c] = (codes, words)

    def bad(r: int, c: str, msg: str):
        if where is None:
            raise Relocate
        path, first = where
        raise LogFormatError(f"{path}: row {first + r + 1}, column {c!r}: {msg}")

    return log_from_columns(n, header, num, text, bad)

def first_rows(codes: np.ndarray, nwords: int) -> list[int]:
    """Row of the first occurrence of each code 0..nwords-1."""
    first = np.full(nwords, len(codes), dtype=np.int64)
    np.minimum.at(first, codes, np.arange(len(codes)))
    return first.tolist()

def numbers_from_text(values, name: str) -> np.ndarray:
    """(n,) float from text ("" or blanks -> NaN); ValueError naming the column."""
    out = np.empty(len(values))
    for i, v in enumerate(np.asarray(values, dtype=object).tolist()):
        s = v.strip() if isinstance(v, str) else v
        try:
            out[i] = math.nan if s == "" else float(s)
        except (TypeError, ValueError):
            raise ValueError(f"log column `{name}`: not a number: {v!r}") from None
    return out
