"""Session logs: the schema, CSV and Parquet files, readers and writers
(docs/reference/logs.md).

Modules: :mod:`~dualarm.logs.schema` (columns, units, pair codes, errors),
:mod:`~dualarm.logs.table` (the :class:`Log` in memory), :mod:`~dualarm.logs.system` (the
system a log carries), :mod:`~dualarm.logs.csv`, :mod:`~dualarm.logs.parquet`, and
:mod:`~dualarm.logs.io` (read and write by the file name).
"""

from dualarm.logs.csv import CSV_BLOCK_BYTES, LogWriter
from dualarm.logs.io import (
    BAG_SUFFIXES,
    LogFileWriter,
    LogReader,
    open_log,
    read_log,
    write_log,
)
from dualarm.logs.parquet import parquet_schema
from dualarm.logs.schema import (
    COMMAND_COLUMNS,
    KEY_COLUMNS,
    LINK_PAIR,
    LOG_COLUMNS,
    Q_LEFT,
    Q_RIGHT,
    REPLAY_COLUMNS,
    ROW_GROUP_ROWS,
    UNITS,
    LogFormatError,
    LogWarning,
    link_pair_code,
    log_format,
    pair_code,
    parse_pair_code,
)
from dualarm.logs.system import (
    SYSTEM_KEY,
    LogSystem,
    as_log_system,
    link_columns,
    log_system,
    parse_log_system,
)
from dualarm.logs.table import Log, concat_logs, link_pair_names

__all__ = [
    "BAG_SUFFIXES",
    "COMMAND_COLUMNS",
    "CSV_BLOCK_BYTES",
    "KEY_COLUMNS",
    "LINK_PAIR",
    "LOG_COLUMNS",
    "Q_LEFT",
    "Q_RIGHT",
    "REPLAY_COLUMNS",
    "ROW_GROUP_ROWS",
    "SYSTEM_KEY",
    "UNITS",
    "Log",
    "LogFileWriter",
    "LogFormatError",
    "LogReader",
    "LogSystem",
    "LogWarning",
    "LogWriter",
    "as_log_system",
    "concat_logs",
    "link_columns",
    "link_pair_code",
    "link_pair_names",
    "log_format",
    "log_system",
    "open_log",
    "pair_code",
    "parquet_schema",
    "parse_log_system",
    "parse_pair_code",
    "read_log",
    "write_log",
]
