"""Damaged log files: only LogFormatError leaves the readers (a seeded mutation fuzz), and a
CSV whose last line was cut keeps every complete row."""

from __future__ import annotations

import warnings
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from dualarm.logs import LogFormatError, LogWarning, open_log, read_log, write_log
from tests.logs.test_logs import random_log

#: Mutated files per format in the test (the measurement in docs/reference/logs.md uses more).
MUTANTS = 120
MUTATIONS = ("truncate", "flip", "zero_page", "cut_footer")


def _originals(tmp: Path, rng: np.random.Generator, *, checksums: bool = True
               ) -> dict[str, bytes]:
    """One full log as CSV and as Parquet with snappy and with zstd pages (small row
    groups and pages, so that a mutation lands in a page more often than in the footer;
    page checksums as dualarm's writer writes them, unless ``checksums`` is False)."""
    import pyarrow.parquet as pq

    log = random_log(rng, 600)
    out = {}
    write_log(tmp / "base.csv", log)
    out["csv"] = (tmp / "base.csv").read_bytes()
    write_log(tmp / "base.parquet", log)
    table = pq.read_table(tmp / "base.parquet")
    for codec in ("snappy", "zstd"):
        p = tmp / f"base_{codec}.parquet"
        pq.write_table(table, p, compression=codec, row_group_size=200,
                       data_page_size=2048, write_page_checksum=checksums)
        out[codec] = p.read_bytes()
    return out


def mutate(data: bytes, kind: str, rng: np.random.Generator) -> bytes:
    """One damaged copy of ``data``: cut at a random byte, random bytes flipped, a 4 KiB
    page zeroed, or the end (a Parquet footer) cut off."""
    b = bytearray(data)
    n = len(b)
    if kind == "truncate":
        return bytes(b[:int(rng.integers(1, n))])
    if kind == "flip":
        for i in rng.integers(0, n, int(rng.integers(1, 9))):
            b[i] ^= int(rng.integers(1, 256))
        return bytes(b)
    if kind == "zero_page":
        start = int(rng.integers(0, max(1, n - 4096)))
        b[start:start + 4096] = bytes(min(4096, n - start))
        return bytes(b)
    if kind == "cut_footer":
        return bytes(b[:n - int(rng.integers(1, min(n, 2048)))])
    raise ValueError(kind)


def fuzz(tmp: Path, n: int, seed: int, *, checksums: bool = True) -> dict[str, Counter]:
    """Read ``n`` mutants of each original with read_log and with open_log streaming;
    counts per format of "ok" (read), "LogFormatError" and every other exception type
    (an escape); "misread" counts the read_log results whose t .. dc differ from the
    original's rows (a damage that no check catches)."""
    rng = np.random.default_rng(seed)
    counts: dict[str, Counter] = {}
    want = None
    for fmt, data in _originals(tmp, rng, checksums=checksums).items():
        if want is None:
            want = read_log(tmp / "base.csv").numeric_matrix()
        c = counts.setdefault(fmt, Counter())
        suffix = ".csv" if fmt == "csv" else ".parquet"
        for k in range(n):
            path = tmp / f"m_{fmt}_{k}{suffix}"
            path.write_bytes(mutate(data, MUTATIONS[k % len(MUTATIONS)], rng))
            for how in ("read_log", "open_log"):
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        if how == "read_log":
                            got = read_log(path).numeric_matrix()
                            k_ = min(len(got), len(want))
                            if not np.array_equal(got[:k_], want[:k_], equal_nan=True):
                                c["misread"] += 1
                        else:
                            for _ in open_log(path, chunk_rows=64):
                                pass
                    c["ok"] += 1
                except LogFormatError as exc:
                    one_line = str(path) in str(exc) and "\n" not in str(exc).strip()
                    c["LogFormatError" if one_line else "LogFormatError (not one line "
                      "naming the file)"] += 1
                except Exception as exc:  # what the test counts
                    c[f"{type(exc).__name__}: {str(exc)[:60]}"] += 1
            path.unlink()
    return counts


def test_only_log_format_errors_escape_from_damaged_files(tmp_path):
    counts = fuzz(tmp_path, MUTANTS, seed=15)
    escapes = {fmt: {k: v for k, v in c.items()
                     if k not in ("ok", "LogFormatError", "misread")}
               for fmt, c in counts.items()}
    assert escapes == {fmt: {} for fmt in counts}
    # the fuzz does damage: most Parquet mutants are refused
    for fmt in ("snappy", "zstd"):
        assert counts[fmt]["LogFormatError"] > MUTANTS


def test_a_cut_last_line_keeps_every_complete_row(tmp_path):
    log = random_log(np.random.default_rng(3), 3000)
    write_log(tmp_path / "a.csv", log)
    data = (tmp_path / "a.csv").read_bytes()
    cut = tmp_path / "cut.csv"
    cut.write_bytes(data[:-40])  # line 3001 (the last row) loses its end
    with pytest.warns(LogWarning, match=r"cut\.csv:3001: dropped the last line"):
        back = read_log(cut)
    assert len(back) == 2999
    np.testing.assert_array_equal(back.t, read_log(tmp_path / "a.csv").t[:2999])
    assert len(back.warnings) == 1
    assert back.warnings[0].startswith(f"{cut}:3001: dropped the last line: the file ends "
                                       "inside it (")
    reader = open_log(cut)
    assert sum(len(c) for c in reader) == 2999
    assert len(reader.warnings) == 1 and ":3001: dropped the last line" in reader.warnings[0]


def test_a_complete_last_line_without_newline_is_kept(tmp_path):
    log = random_log(np.random.default_rng(4), 50)
    write_log(tmp_path / "a.csv", log)
    p = tmp_path / "b.csv"
    p.write_bytes((tmp_path / "a.csv").read_bytes().rstrip(b"\n"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = read_log(p)
    assert len(back) == 50 and back.warnings == ()


def test_a_parquet_file_with_a_column_twice_is_refused_as_a_csv_is(tmp_path):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    from dualarm.logs import REPLAY_COLUMNS

    n = 5
    cols = [pa.array(np.linspace(0, 0.004, n))] + [pa.array(np.zeros(n))] * 14
    names = list(REPLAY_COLUMNS)
    table = pa.Table.from_arrays([*cols, pa.array(np.full(n, 9.0))], names=[*names, "q_left_1"])
    path = tmp_path / "dup.parquet"
    pq.write_table(table, path)
    with pytest.raises(LogFormatError, match=r"duplicate column\(s\) \['q_left_1'\]"):
        read_log(path)


def test_a_fifo_or_a_device_is_refused_not_read_forever(tmp_path):
    import os

    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    zero = tmp_path / "zero.csv"
    zero.symlink_to("/dev/zero")
    for p in (fifo, zero):
        with pytest.raises(LogFormatError, match="not a regular file"):
            open_log(p)


def test_a_file_without_line_ends_is_refused_at_its_first_mib(tmp_path):
    from dualarm.logs.csv import MAX_HEAD_LINE

    p = tmp_path / "cr.csv"
    row = "0.0," * 14 + "0.0\r"
    p.write_bytes(("t," + ",".join(f"c{k}" for k in range(14)) + "\r").encode()
                  + row.encode() * (MAX_HEAD_LINE // len(row) + 10))
    with pytest.raises(LogFormatError, match=r"line 1 is longer than 1 MiB"):
        open_log(p)


def test_a_file_whose_lines_end_in_cr_alone_is_refused_by_its_line_ends(tmp_path):
    write_log(tmp_path / "a.csv", random_log(np.random.default_rng(3), 20))
    p = tmp_path / "cr.csv"
    p.write_bytes((tmp_path / "a.csv").read_bytes().replace(b"\n", b"\r"))
    for read in (read_log, open_log):
        with pytest.raises(LogFormatError, match=r"cr\.csv: line 1 holds a carriage return"
                           r" .*convert the file to LF or CR LF"):
            read(p)
    # CR LF line ends are read, the same rows
    p.write_bytes((tmp_path / "a.csv").read_bytes().replace(b"\n", b"\r\n"))
    np.testing.assert_array_equal(read_log(p).numeric_matrix(),
                                  read_log(tmp_path / "a.csv").numeric_matrix())


def test_a_wide_header_with_repeated_names_is_refused_naming_ten(tmp_path):
    p = tmp_path / "wide.csv"
    p.write_text("t," + ",".join(f"c{k % 5000}" for k in range(100_000)) + "\n")
    with pytest.raises(LogFormatError, match=r"duplicate column\(s\) \['c0', .*and 4990 more"):
        open_log(p)
