"""The log schema (docs/reference/logs.md): column names, units, precision, pair codes, errors.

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
    link_pair                         only in the log of a per-link system: the closest
                                      pair in its links, e.g. lbr_link_5-lbr_link_6'

Extra columns after these are allowed and kept as text (e.g. sequence numbers from the
service). A log of a real robot may hold only ``t`` and the joint angles
(``REPLAY_COLUMNS``), in any order; missing numeric columns read as NaN, missing text
columns as "". NaN/inf are written as empty fields.

Precision (decimals written to CSV): t 6 (1 us), angles 9, key points, d, dc, threshold 6
(1 um), forces and repulsion 4, stiffness 3; trailing zeros of t and the stiffness are
dropped. Numbers too large for fixed point (|x| * 10**decimals >= 2**53) are written with
15 significant digits. Reading is exact (every field reads as ``float(text)``).

Two file formats with the same columns, units and meaning, chosen by the file name
(:func:`log_format`): CSV (:mod:`dualarm.logs.csv`) and Parquet
(:mod:`dualarm.logs.parquet`). Both carry the system that judged the rows
(:mod:`dualarm.logs.system`).
"""

from __future__ import annotations

import os
from pathlib import Path

from dualarm.model.arm import SEGMENTS

__all__ = [
    "COMMAND_COLUMNS", "KEY_COLUMNS", "KEY_LEFT", "KEY_RIGHT", "LINK_PAIR", "LOG_COLUMNS",
    "NUMERIC", "Q_LEFT", "Q_RIGHT", "REPLAY_COLUMNS", "REP_LEFT", "REP_RIGHT",
    "ROW_GROUP_ROWS", "TEXT_COLUMNS", "UNITS", "LogFormatError", "LogWarning",
    "check_column_name", "check_text", "decimals", "link_pair_code", "log_format", "pair_code",
    "parse_pair_code",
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
#: The numeric schema columns (every schema column but TEXT_COLUMNS).
NUMERIC = frozenset(c for c in LOG_COLUMNS if c not in TEXT_COLUMNS)
#: The column of the closest pair in the links of a per-link system (text, e.g.
#: ``lbr_link_5-lbr_link_6'``; "" when unknown). A schema column that only the log of a
#: per-link system has, after ``LOG_COLUMNS`` and before the extra columns: the log of a
#: key-segment system is LOG_COLUMNS alone, as it always was.
LINK_PAIR = "link_pair"

#: Row group size of Parquet logs (and the default chunk of streaming reads/writes): about
#: 25 MB of a full log in memory, so reading or writing one at a time stays bounded.
ROW_GROUP_ROWS = 65_536

UNITS: dict[str, str] = {"t": "s", "force_left": "N", "force_right": "N", "d": "m",
                         "dc": "m", "stiffness_left": "N/m", "stiffness_right": "N/m",
                         "pair": "", "state": "", "fault": "", "threshold": "m",
                         LINK_PAIR: "",
                         **dict.fromkeys(REP_LEFT + REP_RIGHT, "N"),
                         **dict.fromkeys(Q_LEFT + Q_RIGHT, "rad"),
                         **dict.fromkeys(KEY_COLUMNS, "m")}

# decimals per numeric column: t to 1 us, rad to 1e-9, m to 1 um, N to 0.1 mN,
# N/m to 1e-3 (trailing zeros trimmed for t and the stiffness)
_DECIMALS = {"t": 6, "force_left": 4, "force_right": 4, "d": 6, "dc": 6,
             "stiffness_left": 3, "stiffness_right": 3, "threshold": 6,
             **dict.fromkeys(REP_LEFT + REP_RIGHT, 4), **dict.fromkeys(Q_LEFT + Q_RIGHT, 9),
             **dict.fromkeys(KEY_COLUMNS, 6)}
_TRIM = frozenset({"t", "stiffness_left", "stiffness_right"})


def decimals(column: str) -> tuple[int, bool]:
    """(decimals written to CSV, trailing zeros dropped) of a column (extra: (0, False))."""
    return _DECIMALS.get(column, 0), column in _TRIM


class LogFormatError(ValueError):
    """A log file that cannot be read: the one-line message names the file and, where it
    can, the line (CSV), the row group or row (Parquet) and the column."""


class LogWarning(UserWarning):
    """A log that was read with something left out (e.g. a cut last line); the one-line
    message names the file and the line."""


def log_format(path: str | os.PathLike) -> str:
    """"parquet" for a ``.parquet`` / ``.pq`` file name, else "csv"."""
    return "parquet" if Path(path).suffix.lower() in (".parquet", ".pq") else "csv"


def pair_code(left_segment: int, right_segment: int) -> str:
    """ASCII name of a pair for logs, e.g. ``pair_code(2, 2) == "CD-C'D'"``; "" if < 0."""
    if left_segment < 0 or right_segment < 0:
        return ""
    r = SEGMENTS[right_segment]
    return f"{SEGMENTS[left_segment]}-{r[0]}'{r[1]}'"


def link_pair_code(names: tuple, left: int, right: int) -> str:
    """ASCII name of a pair of elements of a per-link system for logs and live outputs:
    ``names`` = ``system.element_names`` (left, right), ``left``/``right`` indices into
    them; e.g. ``"lbr_link_5-lbr_link_6'"`` (the right arm's element primed); "" if < 0."""
    if left < 0 or right < 0:
        return ""
    return f"{names[0][left]}-{names[1][right]}'"


_PAIR_CODES = {pair_code(i, j): (i, j) for i in range(4) for j in range(4)}


def parse_pair_code(text: str) -> tuple[int, int]:
    """Inverse of :func:`pair_code`; "" gives (-1, -1). Raises ValueError if unknown."""
    if text == "":
        return (-1, -1)
    try:
        return _PAIR_CODES[text]
    except KeyError:
        raise ValueError(f"unknown pair {text!r}; expected e.g. \"CD-C'D'\"") from None


def check_column_name(name: str) -> str:
    """``name`` as a column name; ValueError if it breaks the text rule of
    :func:`check_text` (a CSV header has no quoting)."""
    try:
        return check_text(name)
    except ValueError:
        raise ValueError(f"extra column name {name!r} may not contain commas, quotes or "
                         "newlines") from None


def check_text(v) -> str:
    """``v`` as a text field; ValueError if it holds a comma, quote or line break (the
    CSV has no quoting, and Parquet follows the same rule)."""
    s = str(v)
    if any(ch in s for ch in ",\n\r\""):
        raise ValueError(f"text field {s!r} may not contain commas, quotes or newlines")
    return s
