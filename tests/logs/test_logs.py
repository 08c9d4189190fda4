"""The CSV log schema: round trips, streaming writer, extra columns, malformed files."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dualarm.logs import (
    KEY_COLUMNS,
    LOG_COLUMNS,
    REPLAY_COLUMNS,
    Log,
    LogFormatError,
    LogWriter,
    pair_code,
    parse_pair_code,
    read_log,
    write_log,
)

# documented precision (docs/reference/logs.md): half a unit of the last written decimal
PREC = {"t": 5e-7, "q_left": 5e-10, "q_right": 5e-10, "key_left": 5e-7, "key_right": 5e-7,
        "force_left": 5e-5, "force_right": 5e-5, "d": 5e-7, "dc": 5e-7,
        "stiffness_left": 5e-4, "stiffness_right": 5e-4, "threshold": 5e-7,
        "repulsion_left": 5e-5, "repulsion_right": 5e-5}


def random_log(rng: np.random.Generator, n: int) -> Log:
    log = Log.empty(n)
    log.t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, n))
    log.q_left = rng.uniform(-3, 3, (n, 7))
    log.q_right = rng.uniform(-3, 3, (n, 7))
    log.key_left = rng.uniform(-1.5, 1.5, (n, 4, 3))
    log.key_right = rng.uniform(-1.5, 1.5, (n, 4, 3))
    log.force_left = rng.uniform(0, 50, n)
    log.force_right = rng.uniform(-50, 0, n)
    log.d = rng.uniform(0, 1, n)
    log.dc = log.d - 0.14
    log.pair = rng.integers(-1, 4, (n, 2))
    log.pair[log.pair[:, 0] < 0] = -1
    log.pair[log.pair[:, 1] < 0] = -1
    log.state = np.array(["safe", "detected", "fault", "stop", ""],
                         dtype=object)[rng.integers(0, 5, n)]
    log.stiffness_left = rng.choice([100.0, 3000.0, 1234.5678], n)
    log.stiffness_right = rng.uniform(100, 3000, n)
    log.fault = np.array(["", "nonfinite_left", "time"], dtype=object)[rng.integers(0, 3, n)]
    log.threshold = rng.uniform(0.2, 0.6, n)
    log.repulsion_left = rng.uniform(-100, 100, (n, 3))
    log.repulsion_right = -log.repulsion_left
    log.present = LOG_COLUMNS
    return log


def assert_logs_close(a: Log, b: Log) -> None:
    assert len(a) == len(b)
    for name, tol in PREC.items():
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=name)
        np.testing.assert_allclose(x, y, rtol=0, atol=tol * 1.001, err_msg=name, equal_nan=True)
    np.testing.assert_array_equal(a.pair, b.pair)
    assert list(a.state) == list(b.state)
    assert list(a.fault) == list(b.fault)


def test_round_trip_within_precision(tmp_path):
    rng = np.random.default_rng(1)
    log = random_log(rng, 500)
    log.force_left[::7] = np.nan
    log.dc[3] = np.inf
    write_log(tmp_path / "a.csv", log)
    back = read_log(tmp_path / "a.csv")
    log.dc[3] = np.nan  # non-finite numbers are written as empty fields
    assert_logs_close(log, back)
    assert back.present == LOG_COLUMNS


def test_round_trip_chunks_and_progress(tmp_path):
    rng = np.random.default_rng(2)
    log = random_log(rng, 103)
    calls = []
    write_log(tmp_path / "a.csv", log, chunk=10, progress=lambda i, n: calls.append((i, n)))
    assert calls[-1] == (103, 103) and len(calls) == 11
    write_log(tmp_path / "b.csv", log)
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


def test_a_chunk_of_several_formatter_blocks_writes_the_bytes_of_small_chunks(tmp_path):
    from dualarm.logs.csv import _WRITE_ROWS

    n = 2 * _WRITE_ROWS + 37  # three blocks, the last one short
    log = random_log(np.random.default_rng(4), n)
    log.dc[_WRITE_ROWS - 1:_WRITE_ROWS + 1] = np.nan  # empty fields at a block's edge
    write_log(tmp_path / "one.csv", log, chunk=n)
    write_log(tmp_path / "small.csv", log, chunk=97)
    assert (tmp_path / "one.csv").read_bytes() == (tmp_path / "small.csv").read_bytes()
    assert_logs_close(log, read_log(tmp_path / "one.csv"))


def test_writer_rows_equal_write_log(tmp_path):
    rng = np.random.default_rng(3)
    log = random_log(rng, 40)
    log.force_right[5] = np.nan
    log.extra = {"seq": np.arange(40).astype(str).astype(object)}
    with LogWriter(tmp_path / "w.csv", extra_columns=("seq",)) as w:
        for i in range(40):
            w.append(t=log.t[i], q_left=log.q_left[i], q_right=log.q_right[i],
                     key_left=log.key_left[i], key_right=log.key_right[i],
                     force_left=log.force_left[i], force_right=log.force_right[i],
                     d=log.d[i], dc=log.dc[i], pair=log.pair[i], state=log.state[i],
                     stiffness_left=log.stiffness_left[i],
                     stiffness_right=log.stiffness_right[i], fault=log.fault[i],
                     threshold=log.threshold[i], repulsion_left=log.repulsion_left[i],
                     repulsion_right=log.repulsion_right[i], seq=log.extra["seq"][i])
        assert w.rows == 40
    write_log(tmp_path / "b.csv", log)
    assert (tmp_path / "w.csv").read_text() == (tmp_path / "b.csv").read_text()
    back = read_log(tmp_path / "w.csv")
    assert_logs_close(log, back)
    assert list(back.extra) == ["seq"]
    assert list(back.extra["seq"]) == [str(i) for i in range(40)]


def test_writer_defaults_are_empty_fields(tmp_path):
    with LogWriter(tmp_path / "w.csv") as w:
        w.append(t=0.5, q_left=np.zeros(7), q_right=None)
    back = read_log(tmp_path / "w.csv")
    assert back.t[0] == 0.5
    assert np.isnan(back.q_right).all() and np.isnan(back.key_left).all()
    assert np.isnan(back.force_left).all() and np.isnan(back.stiffness_right).all()
    assert np.isnan(back.threshold).all() and back.repulsion_left.shape == (1, 3)
    assert np.isnan(back.repulsion_left).all() and np.isnan(back.repulsion_right).all()
    assert back.state[0] == "" and back.fault[0] == "" and tuple(back.pair[0]) == (-1, -1)


def test_writer_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="clash with the log schema"):
        LogWriter(tmp_path / "a.csv", extra_columns=("dc",))
    with LogWriter(tmp_path / "b.csv", extra_columns=("seq",)) as w:
        with pytest.raises(ValueError, match="unknown extra column"):
            w.append(t=0.0, q_left=np.zeros(7), q_right=np.zeros(7), other=1)
        with pytest.raises(ValueError, match="may not contain commas"):
            w.append(t=0.0, q_left=np.zeros(7), q_right=np.zeros(7), seq="a,b")
        with pytest.raises(ValueError, match="`state`"):
            w.append(t=0.0, q_left=np.zeros(7), q_right=np.zeros(7), state="unsafe")


def test_write_log_rejects_commas_in_text(tmp_path):
    log = random_log(np.random.default_rng(4), 3)
    log.extra = {"note": np.array(["x", "a,b", "y"], dtype=object)}
    with pytest.raises(ValueError, match=r"`note`.*commas"):
        write_log(tmp_path / "a.csv", log)
    assert not (tmp_path / "a.csv").exists()


def test_write_log_refuses_values_it_could_not_read_back(tmp_path):
    """A pair index beyond the segments, a state or fault that is none of the monitor's,
    an extra column name with a comma: refused before the file is created."""
    for field, value, match in (("pair", [5, 5], r"`pair` .* -1 \(none\) to 3, got 5"),
                                ("pair", [-2, 0], "got -2"),
                                ("state", "bogus", "`state` .* got 'bogus'"),
                                ("fault", "gremlins", "`fault` .* got 'gremlins'")):
        log = random_log(np.random.default_rng(4), 3)
        getattr(log, field)[1] = value
        with pytest.raises(ValueError, match=match):
            write_log(tmp_path / "a.csv", log)
        assert not (tmp_path / "a.csv").exists()
    log = random_log(np.random.default_rng(4), 3)
    log.extra = {"a,b": np.array(["1"] * 3, dtype=object)}
    with pytest.raises(ValueError, match="extra column name 'a,b'"):
        write_log(tmp_path / "a.csv", log)
    # and a fault code that is none of the monitor's is refused on read, naming the line
    write_log(tmp_path / "b.csv", random_log(np.random.default_rng(4), 3))
    lines = (tmp_path / "b.csv").read_text().splitlines()
    header = lines[0].split(",")
    f = lines[2].split(",")
    f[header.index("fault")] = "gremlins"
    lines[2] = ",".join(f)
    (tmp_path / "b.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(LogFormatError, match=r"b\.csv:3: .*fault.*'gremlins'"):
        read_log(tmp_path / "b.csv")


def test_extreme_values_round_trip(tmp_path):
    log = random_log(np.random.default_rng(5), 6)
    log.force_left[:] = [1e20, -3.5e17, 1e-12, -0.0, 2.0**52, 123456789.123456]
    write_log(tmp_path / "a.csv", log)
    back = read_log(tmp_path / "a.csv")
    np.testing.assert_allclose(back.force_left, log.force_left, rtol=1e-14, atol=5e-5)
    assert "-0" not in (tmp_path / "a.csv").read_text().splitlines()[4].split(",")[39]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=1, max_size=20))
def test_numbers_read_exactly_as_python_float(tmp_path_factory, values):
    """Any number text reads as float(text) (compiled fast path or Python fallback)."""
    path = tmp_path_factory.mktemp("num") / "a.csv"
    texts = [repr(v) for v in values] + ["1e-30", "12345678901234567890.5", "-.5", " 7 "]
    lines = ["t," + ",".join(REPLAY_COLUMNS[1:])]
    lines += [f"{s}," + ",".join(["0"] * 14) for s in texts]
    path.write_text("\n".join(lines) + "\n")
    back = read_log(path)
    assert back.t.tolist() == [float(s) for s in texts]


def test_replay_minimum_and_missing_optional_columns(tmp_path):
    path = tmp_path / "real.csv"
    header = ",".join(REPLAY_COLUMNS) + ",note"
    rows = [",".join(["0.001"] + ["0.1"] * 14) + ",hello",
            ",".join(["0.002"] + ["-0.2"] * 14) + ","]
    path.write_text(header + "\r\n" + "\r\n".join(rows) + "\r\n")
    log = read_log(path)
    assert len(log) == 2
    np.testing.assert_array_equal(log.q_left[1], -0.2)
    assert np.isnan(log.key_left).all() and np.isnan(log.d).all()
    assert np.isnan(log.force_left).all() and np.isnan(log.stiffness_left).all()
    assert list(log.state) == ["", ""] and list(log.fault) == ["", ""]
    assert (log.pair == -1).all()
    assert list(log.extra["note"]) == ["hello", ""]
    assert log.present == (*REPLAY_COLUMNS, "note")


def test_columns_in_any_order_blank_lines_and_no_final_newline(tmp_path):
    path = tmp_path / "a.csv"
    cols = list(REPLAY_COLUMNS)[::-1]
    path.write_text(",".join(cols) + "\n" + ",".join(str(i) for i in range(15)) + "\n\n"
                    + ",".join(str(2 * i) for i in range(15)))
    log = read_log(path)
    assert log.t.tolist() == [14.0, 28.0]
    assert log.q_right[0, 6] == 0.0


def test_text_values_are_read_without_surrounding_blanks(tmp_path):
    # " safe", "safe" and "safe\t" are one word, in the order the words first occur
    path = tmp_path / "a.csv"
    rows = [",".join([f"{i * 0.001:.3f}"] + ["0.5"] * 14) for i in range(5)]
    notes = [" b", "a", "b\t", "\t a ", ""]
    states = [" detected", "safe", "safe ", "detected", " "]
    path.write_text(HEADER + ",state,note\n" + "\n".join(
        f"{r},{s},{n}" for r, s, n in zip(rows, states, notes, strict=True)) + "\n")
    log = read_log(path)
    assert list(log.state) == ["detected", "safe", "safe", "detected", ""]
    assert list(log.extra["note"]) == ["b", "a", "b", "a", ""]


def test_header_only_gives_empty_log(tmp_path):
    path = tmp_path / "a.csv"
    path.write_text(",".join(LOG_COLUMNS) + "\n")
    log = read_log(path)
    assert len(log) == 0 and log.q_left.shape == (0, 7) and log.key_left.shape == (0, 4, 3)


def _write(tmp_path, text: str):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return path


def _good_rows(k: int) -> list[str]:
    return [",".join([f"{i * 0.001:.3f}"] + ["0.5"] * 14) for i in range(k)]


HEADER = ",".join(REPLAY_COLUMNS)


@pytest.mark.parametrize("text, match", [
    ("", r"bad\.csv:1: empty file"),
    (HEADER.replace("q_left_3", "q_left_2") + "\n", r":1: duplicate column.*q_left_2"),
    (HEADER.replace(",q_right_7", "") + "\n", r":1: missing required column.*q_right_7"),
    (HEADER + "\n" + "\n".join(_good_rows(3)) + "\n1,2,3\n" + "\n".join(_good_rows(2)) + "\n",
     r":5: expected 15 fields, got 3$"),
    (HEADER + "\n" + "\n".join(_good_rows(2)) + "\n" + "0.5," * 6 + "abc" + ",0.5" * 8 + "\n",
     r":4: column 7 \(q_left_6\): not a number: 'abc'"),
    (HEADER + "\n" + "0.5,nonsense" + ",1" * 13 + "\n", r":2: column 2 \(q_left_1\): not a "
     r"number: 'nonsense'"),
    (HEADER + "\n" + "1.2.3" + ",1" * 14 + "\n", r":2: column 1 \(t\): not a number"),
])
def test_malformed_files_name_line_and_column(tmp_path, text, match):
    with pytest.raises(LogFormatError, match=match):
        read_log(_write(tmp_path, text))


def test_a_cut_last_line_is_dropped_with_a_warning_naming_it(tmp_path):
    path = _write(tmp_path, HEADER + "\n" + "\n".join(_good_rows(3)) + "\n0.9,1,2")
    with pytest.warns(UserWarning, match=r"bad\.csv:5: dropped the last line: the file ends "
                      r"inside it \(3 of 15 fields\)"):
        log = read_log(path)
    assert len(log) == 3 and len(log.warnings) == 1


def test_unknown_pair_and_state_name_line_and_column(tmp_path):
    header = HEADER + ",pair,state"
    rows = [r + ",CD-C'D',safe" for r in _good_rows(3)]
    bad = _good_rows(1)[0] + ",XY-Z'W',safe"
    path = _write(tmp_path, header + "\n" + "\n".join([*rows, bad]) + "\n")
    with pytest.raises(LogFormatError, match=r":5: column 16 \(pair\): unknown pair \"XY-Z'W'\""):
        read_log(path)
    bad = _good_rows(1)[0] + ",,unsafe"
    path = _write(tmp_path, header + "\n" + "\n".join([*rows, bad]) + "\n")
    with pytest.raises(LogFormatError, match=r":5: column 17 \(state\): expected safe, "
                       r"detected, fault or stop, got 'unsafe'"):
        read_log(path)


def test_missing_file(tmp_path):
    with pytest.raises(LogFormatError, match="cannot read log"):
        read_log(tmp_path / "nope.csv")


def test_many_distinct_text_values(tmp_path):
    """Beyond the interned vocabulary text values are read one by one, in order."""
    rng = np.random.default_rng(6)
    log = random_log(rng, 300)
    log.extra = {"seq": np.array([f"s{i}" for i in range(300)], dtype=object),
                 "tag": np.array([f"f{i % 100}" for i in range(300)], dtype=object)}
    write_log(tmp_path / "a.csv", log)
    back = read_log(tmp_path / "a.csv")
    assert list(back.extra["seq"]) == list(log.extra["seq"])
    assert list(back.extra["tag"]) == list(log.extra["tag"])


def test_pair_codes():
    assert pair_code(2, 2) == "CD-C'D'"
    assert pair_code(-1, 0) == ""
    for i in range(4):
        for j in range(4):
            assert parse_pair_code(pair_code(i, j)) == (i, j)
    assert parse_pair_code("") == (-1, -1)
    with pytest.raises(ValueError, match="unknown pair"):
        parse_pair_code("CD-CD")


def test_schema_columns():
    assert len(set(LOG_COLUMNS)) == len(LOG_COLUMNS) == 1 + 14 + 24 + 2 + 2 + 1 + 1 + 2 + 1 + 7
    assert KEY_COLUMNS[0] == "left_B_x" and KEY_COLUMNS[-1] == "right_E_z"
    assert REPLAY_COLUMNS == LOG_COLUMNS[:15]


def test_validate_names_the_field():
    log = Log.empty(3)
    log.q_left = np.zeros((3, 6))
    with pytest.raises(ValueError, match=r"`q_left`.*\(3, 7\).*\(3, 6\)"):
        log.validate()


# ------------------------------------------------------------------ Parquet, streaming
def test_parquet_round_trip_is_exact_and_typed(tmp_path):
    import pyarrow.parquet as pq

    rng = np.random.default_rng(7)
    log = random_log(rng, 300)
    log.force_left[::5] = np.nan
    log.extra = {"seq": np.arange(300).astype(str).astype(object)}
    write_log(tmp_path / "a.parquet", log)
    back = read_log(tmp_path / "a.parquet")
    for name in PREC:  # no decimals are dropped: exact
        np.testing.assert_array_equal(getattr(back, name), getattr(log, name), err_msg=name)
    np.testing.assert_array_equal(back.pair, log.pair)
    assert list(back.state) == list(log.state) and list(back.fault) == list(log.fault)
    assert list(back.extra["seq"]) == list(log.extra["seq"])
    assert back.present == (*LOG_COLUMNS, "seq")
    schema = pq.read_schema(tmp_path / "a.parquet")
    assert str(schema.field("dc").type) == "double"
    assert schema.field("q_left_3").metadata[b"unit"] == b"rad"
    assert str(schema.field("state").type) == "string"
    # NaN is stored as null (the CSV's empty field), so pandas/DuckDB see a missing value
    assert pq.read_table(tmp_path / "a.parquet", columns=["force_left"]).column(0).null_count == 60


def test_parquet_row_groups_and_streaming_chunks(tmp_path):
    from dualarm.logs import LogFileWriter, open_log

    log = random_log(np.random.default_rng(8), 1000)
    with LogFileWriter(tmp_path / "a.parquet", row_group_rows=128) as w:
        for s in range(0, 1000, 300):
            w.write(log.take(slice(s, s + 300)))
    import pyarrow.parquet as pq

    assert pq.ParquetFile(tmp_path / "a.parquet").metadata.num_row_groups == 8  # 7x128 + 104
    reader = open_log(tmp_path / "a.parquet", chunk_rows=128)
    assert reader.num_rows == 1000
    sizes = [len(c) for c in reader]
    assert max(sizes) <= 128 and sum(sizes) == 1000


def test_csv_and_parquet_read_the_same(tmp_path):
    log = random_log(np.random.default_rng(9), 200)
    write_log(tmp_path / "a.csv", log)
    write_log(tmp_path / "b.parquet", read_log(tmp_path / "a.csv"))
    a, b = read_log(tmp_path / "a.csv"), read_log(tmp_path / "b.parquet")
    assert_logs_close(a, b)
    np.testing.assert_array_equal(a.numeric_matrix(), b.numeric_matrix())


def test_joint_only_parquet(tmp_path):
    log = random_log(np.random.default_rng(10), 20)
    write_log(tmp_path / "j.parquet", log, columns=REPLAY_COLUMNS)
    back = read_log(tmp_path / "j.parquet")
    assert back.present == REPLAY_COLUMNS
    np.testing.assert_array_equal(back.q_right, log.q_right)
    assert np.isnan(back.dc).all() and list(back.state) == [""] * 20


def test_extra_parquet_columns_of_any_plain_type_are_kept_as_text_as_in_a_csv(tmp_path):
    """A third-party Parquet log with extra numeric columns (efforts, a sequence number, a
    flag) is read as its CSV is: the extras kept as text, the schema columns checked; a
    nested extra column (a list) has no text form and is refused by name."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = {c: pa.array([0.0, 0.001, 0.002]) if c == "t" else pa.array([0.1, 0.2, 0.3])
            for c in REPLAY_COLUMNS}
    cols["effort"] = pa.array([1.5, -2.0, None])
    cols["seq"] = pa.array([7, 8, 9], type=pa.int32())
    cols["ok"] = pa.array([True, False, True])
    cols["DC"] = pa.array([0.3, 0.2, 0.1])   # a renamed dc: an extra, as in a CSV
    pq.write_table(pa.table(cols), tmp_path / "x.parquet")
    back = read_log(tmp_path / "x.parquet")
    assert back.present == (*REPLAY_COLUMNS, "effort", "seq", "ok", "DC")
    assert {k: list(v) for k, v in back.extra.items()} == {
        "effort": ["1.5", "-2", ""], "seq": ["7", "8", "9"], "ok": ["true", "false", "true"],
        "DC": ["0.3", "0.2", "0.1"]}
    np.testing.assert_array_equal(back.q_left, np.repeat([[0.1], [0.2], [0.3]], 7, axis=1))
    cols["effort"] = pa.array([[1.0], [2.0], []])
    pq.write_table(pa.table(cols), tmp_path / "nested.parquet")
    with pytest.raises(LogFormatError, match=r"nested\.parquet: column 'effort' has type "
                       r"list<.*double>, expected a type with a text form"):
        read_log(tmp_path / "nested.parquet")
    # a schema text column stays text
    del cols["effort"]
    cols["state"] = pa.array([1.0, 2.0, 3.0])
    pq.write_table(pa.table(cols), tmp_path / "state.parquet")
    with pytest.raises(LogFormatError, match=r"column 'state' has type double, expected a "
                       "string"):
        read_log(tmp_path / "state.parquet")


def test_parquet_wrong_schema_is_one_line(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = {c: pa.array([0.0, 1.0]) for c in REPLAY_COLUMNS}
    cols["t"] = pa.array(["a", "b"])
    pq.write_table(pa.table(cols), tmp_path / "bad.parquet")
    with pytest.raises(LogFormatError, match=r"bad\.parquet: column 't' has type string, "
                       r"expected a float64 number"):
        read_log(tmp_path / "bad.parquet")
    del cols["q_left_4"]
    cols["t"] = pa.array([0.0, 1.0])
    pq.write_table(pa.table(cols), tmp_path / "miss.parquet")
    with pytest.raises(LogFormatError, match=r"missing required column.*q_left_4"):
        read_log(tmp_path / "miss.parquet")
    (tmp_path / "text.parquet").write_text("t,q\n")
    with pytest.raises(LogFormatError, match=r"text\.parquet: not a Parquet file"):
        read_log(tmp_path / "text.parquet")
    cols["q_left_4"] = pa.array([0.0, 1.0])
    cols["pair"] = pa.array(["CD-C'D'", "nope"])
    pq.write_table(pa.table(cols), tmp_path / "pair.parquet")
    with pytest.raises(LogFormatError, match=r"pair\.parquet: row 2, column 'pair': unknown"):
        read_log(tmp_path / "pair.parquet")


def test_reader_without_pyarrow_gives_the_same_log_and_errors(tmp_path, monkeypatch):
    """The core install (no pyarrow) reads CSV line by line: same values, same errors."""
    import dualarm.logs._arrow as arrow

    log = random_log(np.random.default_rng(11), 150)
    log.dc[4] = np.nan
    log.extra = {"note": np.array(["x", " y "] * 75, dtype=object)}
    write_log(tmp_path / "a.csv", log)
    fast = read_log(tmp_path / "a.csv")
    monkeypatch.setattr(arrow, "pyarrow", lambda: None)
    slow = read_log(tmp_path / "a.csv")
    np.testing.assert_array_equal(fast.numeric_matrix(), slow.numeric_matrix())
    np.testing.assert_array_equal(fast.pair, slow.pair)
    assert list(fast.state) == list(slow.state) and list(fast.fault) == list(slow.fault)
    assert list(fast.extra["note"]) == list(slow.extra["note"]) == ["x", "y"] * 75
    path = _write(tmp_path, HEADER + "\n" + "\n".join(_good_rows(2)) + "\n" + "0.5," * 6
                  + "abc" + ",0.5" * 8 + "\n")
    with pytest.raises(LogFormatError, match=r":4: column 7 \(q_left_6\): not a number"):
        read_log(path)
    with pytest.raises(ImportError, match=r"dualarm\[logs\]"):
        read_log(tmp_path / "a.parquet")


def test_error_in_a_late_chunk_names_its_line(tmp_path, monkeypatch):
    import dualarm.logs.csv as csv_mod

    monkeypatch.setattr(csv_mod, "CSV_BLOCK_BYTES", 4096)
    rows = _good_rows(2000)
    rows[1500] = rows[1500].replace("0.5", "0.5x", 1)
    path = _write(tmp_path, HEADER + "\n" + "\n".join(rows) + "\n")
    with pytest.raises(LogFormatError, match=r":1502: column 2 \(q_left_1\): not a number: "
                       r"'0.5x'"):
        read_log(path)
    rows[1500] = _good_rows(1)[0] + ",,unsafe"
    path = _write(tmp_path, HEADER + ",pair,state\n"
                  + "\n".join(r + ",CD-C'D',safe" for r in rows[:1500]) + "\n"
                  + rows[1500][:-len(",,unsafe")] + ",,unsafe\n")
    with pytest.raises(LogFormatError, match=r":1502: column 17 \(state\): expected safe"):
        read_log(path)


def test_nan_and_inf_texts_read_as_python_float(tmp_path):
    lines = [HEADER, "nan," + ",".join(["0"] * 14), "Infinity," + ",".join(["0"] * 14)]
    back = read_log(_write(tmp_path, "\n".join(lines) + "\n"))
    assert np.isnan(back.t[0]) and back.t[1] == np.inf


def test_row_writer_refuses_a_parquet_name(tmp_path):
    with pytest.raises(ValueError, match="LogWriter writes CSV"):
        LogWriter(tmp_path / "a.parquet")
    assert not (tmp_path / "a.parquet").exists()


def test_parquet_without_pyarrow_is_one_line(tmp_path, monkeypatch):
    import dualarm.logs._arrow as arrow

    monkeypatch.setattr(arrow, "pyarrow", lambda: None)
    with pytest.raises(ImportError, match=r'pip install "dualarm\[logs\]"'):
        write_log(tmp_path / "a.parquet", random_log(np.random.default_rng(12), 3))


# ------------------------------------------------------------------ schema 2: commands
def test_states_are_the_monitors():
    from dualarm.logs import table
    from dualarm.monitor import STATES

    assert table.STATES is STATES and "stop" in STATES


def test_command_columns_at_the_end_with_units(tmp_path):
    import pyarrow.parquet as pq

    from dualarm.logs import COMMAND_COLUMNS, UNITS

    assert COMMAND_COLUMNS == ("threshold", "repulsion_left_x", "repulsion_left_y",
                               "repulsion_left_z", "repulsion_right_x", "repulsion_right_y",
                               "repulsion_right_z")
    assert LOG_COLUMNS[-8:] == ("fault", *COMMAND_COLUMNS)
    assert UNITS["threshold"] == "m" and UNITS["repulsion_right_y"] == "N"
    log = random_log(np.random.default_rng(21), 5)
    write_log(tmp_path / "a.parquet", log)
    schema = pq.read_schema(tmp_path / "a.parquet")
    assert schema.field("threshold").metadata[b"unit"] == b"m"
    assert schema.field("repulsion_left_z").metadata[b"unit"] == b"N"
    assert str(schema.field("repulsion_right_x").type) == "double"
    assert schema.metadata[b"dualarm_log"] == b"2"  # schema 2: with the command columns


def test_command_columns_written_with_their_precision(tmp_path):
    log = random_log(np.random.default_rng(22), 2)
    log.threshold[:] = [0.2, 0.31234567]
    log.repulsion_left[:] = [[1.0, -2.5, 0.0], [12.345678, np.nan, -0.00004]]
    log.repulsion_right = -log.repulsion_left
    write_log(tmp_path / "a.csv", log)
    lines = (tmp_path / "a.csv").read_text().splitlines()
    assert lines[0].endswith(",fault,threshold,repulsion_left_x,repulsion_left_y,"
                             "repulsion_left_z,repulsion_right_x,repulsion_right_y,"
                             "repulsion_right_z")
    assert lines[1].split(",")[-7:] == ["0.200000", "1.0000", "-2.5000", "0.0000",
                                        "-1.0000", "2.5000", "0.0000"]
    assert lines[2].split(",")[-7:] == ["0.312346", "12.3457", "", "0.0000", "-12.3457",
                                        "", "0.0000"]


def test_old_log_without_command_columns_reads_as_nan(tmp_path):
    old = tuple(c for c in LOG_COLUMNS if c not in
                ("threshold", "repulsion_left_x", "repulsion_left_y", "repulsion_left_z",
                 "repulsion_right_x", "repulsion_right_y", "repulsion_right_z"))
    assert len(old) == 48
    log = random_log(np.random.default_rng(23), 30)
    for name in ("a.csv", "a.parquet"):
        write_log(tmp_path / name, log, columns=old)
        back = read_log(tmp_path / name)
        assert back.present == old
        assert np.isnan(back.threshold).all() and back.threshold.shape == (30,)
        assert np.isnan(back.repulsion_left).all() and back.repulsion_right.shape == (30, 3)
        np.testing.assert_allclose(back.dc, log.dc, atol=5e-7)


def test_commands_as_text_extras_become_the_numeric_columns(tmp_path):
    # the simulation wrote threshold and repulsion as text extra columns before schema 2
    import pyarrow as pa
    import pyarrow.parquet as pq

    log = random_log(np.random.default_rng(24), 4)
    text = {"threshold": ["0.200000", "0.250000", "", "0.3"],
            "repulsion_left_x": ["1.500", "", "-2.000", "0.000"],
            "repulsion_right_x": ["-1.500", "", "2.000", "0.000"]}
    kw = {f: getattr(log, f) for f in ("t", "q_left", "q_right", "key_left", "key_right",
                                        "force_left", "force_right", "d", "dc", "pair",
                                        "state", "stiffness_left", "stiffness_right",
                                        "fault")}
    moved = Log(**kw, extra={**{c: np.array(v, dtype=object) for c, v in text.items()},
                             "seq": np.array(list("abcd"), dtype=object)})
    assert list(moved.extra) == ["seq"]
    np.testing.assert_array_equal(moved.threshold, [0.2, 0.25, np.nan, 0.3])
    np.testing.assert_array_equal(moved.repulsion_left[:, 0], [1.5, np.nan, -2.0, 0.0])
    assert np.isnan(moved.repulsion_left[:, 1:]).all()
    np.testing.assert_array_equal(moved.repulsion_right[:, 0], [-1.5, np.nan, 2.0, 0.0])
    write_log(tmp_path / "m.csv", moved)   # no clash with the schema
    back = read_log(tmp_path / "m.csv")
    np.testing.assert_array_equal(back.threshold, moved.threshold)
    assert back.present == (*LOG_COLUMNS, "seq")
    with pytest.raises(ValueError, match="given both"):
        Log(**kw, threshold=np.zeros(4), extra={"threshold": np.array(text["threshold"])})
    with pytest.raises(ValueError, match="`threshold`: not a number"):
        Log(**kw, extra={"threshold": np.array(["x", "", "", ""], dtype=object)})
    # an old Parquet log of the simulation: the command columns are strings
    cols = {"t": pa.array(log.t), "q_left_1": pa.array(log.q_left[:, 0])}
    cols.update({c: pa.array(v, type=pa.string()) for c, v in text.items()})
    pq.write_table(pa.table(cols), tmp_path / "old.parquet")
    old = read_log(tmp_path / "old.parquet", required=("t",))
    np.testing.assert_array_equal(old.threshold, [0.2, 0.25, np.nan, 0.3])
    np.testing.assert_array_equal(old.repulsion_right[:, 0], [-1.5, np.nan, 2.0, 0.0])
    bad = {**cols, "threshold": pa.array(["0.1", "abc", "", ""])}
    pq.write_table(pa.table(bad), tmp_path / "bad.parquet")
    with pytest.raises(LogFormatError, match=r"bad.parquet: column 'threshold'.*not a number"):
        read_log(tmp_path / "bad.parquet", required=("t",))
    # other numeric columns as strings are still refused
    pq.write_table(pa.table({**cols, "dc": pa.array(["1"] * 4)}), tmp_path / "dc.parquet")
    with pytest.raises(LogFormatError, match="column 'dc' has type string"):
        read_log(tmp_path / "dc.parquet", required=("t",))


def test_stop_state_round_trips(tmp_path):
    with LogWriter(tmp_path / "s.csv") as w:
        w.append(t=0.0, q_left=np.zeros(7), q_right=np.zeros(7), state="stop",
                 threshold=0.2, repulsion_left=(0.0, 3.0, 0.0), repulsion_right=(0, -3, 0))
    back = read_log(tmp_path / "s.csv")
    assert back.state[0] == "stop" and back.threshold[0] == 0.2
    np.testing.assert_array_equal(back.repulsion_right[0], [0.0, -3.0, 0.0])


def test_the_csv_formatter_refuses_what_its_compiled_loop_cannot_read():
    from dualarm.logs.csv import CsvFormat

    fmt = CsvFormat(("t", "d", "state"))
    words = [[b"safe", b"fault"]]
    assert fmt.format(np.array([[0.5, 0.25]]), np.array([[1]]), words) == b"0.5,0.250000,fault\n"
    with pytest.raises(ValueError, match="shape"):
        fmt.format(np.array([0.5, 0.25]), np.array([[1]]), words)
    with pytest.raises(ValueError, match="shape"):
        fmt.format(np.array([[0.5, 0.25, 1.0]]), np.array([[1]]), words)
    with pytest.raises(ValueError, match="columns"):
        fmt.format(np.array([[0.5, 0.25]]), np.array([[1, 0]]), words)
    for bad in (2, -1):
        with pytest.raises(ValueError, match="text code"):
            fmt.format(np.array([[0.5, 0.25]]), np.array([[bad]]), words)


def test_the_csv_formatters_fast_path_writes_the_same_bytes_and_checks_its_arrays():
    from dualarm.logs.csv import CsvFormat

    fmt = CsvFormat(("t", "d", "state"))
    words = [[b"safe", b"fault"]]
    vocab = fmt.vocabulary(words)
    num = np.array([[0.5, 0.25], [1.0, -0.125]])
    codes = np.array([[1], [0]])
    out = np.empty(2 * vocab.row_bytes, dtype=np.uint8)
    m = fmt.format_into(num, codes, vocab, out)
    assert out[:m].tobytes() == fmt.format(num, codes, words) == (
        b"0.5,0.250000,fault\n1,-0.125000,safe\n")
    with pytest.raises(ValueError, match="at least"):
        fmt.format_into(num, codes, vocab, out[:vocab.row_bytes])
    with pytest.raises(ValueError, match="C-contiguous float64"):
        fmt.format_into(np.asfortranarray(num), codes, vocab, out)
    with pytest.raises(ValueError, match="C-contiguous float64"):
        fmt.format_into(num.astype(np.float32), codes, vocab, out)
    with pytest.raises(ValueError, match="text columns"):
        fmt.format_into(num, codes.astype(np.int32), vocab, out)
    with pytest.raises(ValueError, match="text code"):
        fmt.format_into(num, codes + 1, vocab, out)
    with pytest.raises(ValueError, match="text columns"):
        fmt.vocabulary([])


def test_a_writer_takes_the_producers_codes_only_when_they_give_the_names(tmp_path):
    from dualarm.logs.table import coded_text

    rng = np.random.default_rng(8)
    log = random_log(rng, 300)
    words = ("safe", "detected", "fault", "stop", "")
    codes = rng.integers(0, 5, 300)
    log.state = np.asarray(words, dtype=object)[codes]
    log.coded = {"state": (codes, words)}
    got_codes, got_words = coded_text(log, "state")
    assert got_codes is not None and got_words == list(words)
    np.testing.assert_array_equal(got_codes, codes)
    write_log(tmp_path / "coded.csv", log)
    write_log(tmp_path / "coded.parquet", log)
    plain = log.take(slice(None))  # take does not carry the codes
    assert plain.coded == {}
    write_log(tmp_path / "plain.csv", plain)
    assert (tmp_path / "coded.csv").read_bytes() == (tmp_path / "plain.csv").read_bytes()
    assert list(read_log(tmp_path / "coded.parquet").state) == list(log.state)
    # a stale entry (the names changed after), codes out of range, the wrong length: the
    # names are coded instead, so the file still has the names
    for stale in ((codes, ("safe", "detected", "fault", "stop", "x")),
                  (np.full(300, 7), words), (codes[:10], words), (codes.astype(float), words)):
        log.coded = {"state": stale}
        write_log(tmp_path / "stale.csv", log)
        write_log(tmp_path / "stale.parquet", log)
        assert (tmp_path / "stale.csv").read_bytes() == (tmp_path / "plain.csv").read_bytes()
        assert list(read_log(tmp_path / "stale.parquet").state) == list(log.state)
        (tmp_path / "stale.csv").unlink()
        (tmp_path / "stale.parquet").unlink()
    log.state = log.state.copy()
    log.state[0] = "a,b"
    log.coded = {"state": (np.zeros(300, dtype=np.int64), ("a,b",))}
    log.state[:] = "a,b"
    with pytest.raises(ValueError, match="state"):
        write_log(tmp_path / "comma.csv", log)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_a_read_log_gives_absent_columns_as_read_only_nan_and_its_own_arrays(tmp_path, suffix):
    log = random_log(np.random.default_rng(9), 50)
    path = tmp_path / f"joints{suffix}"
    write_log(path, log, columns=REPLAY_COLUMNS)
    back = read_log(path)
    for name in ("key_left", "d", "dc", "force_left", "threshold", "repulsion_right"):
        arr = getattr(back, name)
        assert np.isnan(arr).all() and not arr.flags.writeable, name
    assert (back.pair == -1).all() and list(back.state) == [""] * 50
    for name in ("t", "q_left", "q_right"):  # the file's columns: writable, the log's own
        arr = getattr(back, name)
        assert arr.flags.writeable, name
        arr[0] = 0.0
    mine = back.take(np.arange(50))
    assert mine.dc.flags.writeable  # an index array copies
    mine.dc[0] = 1.0
    write_log(tmp_path / f"again{suffix}", back)  # the views are written as NaN / ""
    again = read_log(tmp_path / f"again{suffix}")
    assert np.isnan(again.dc).all() and again.q_left[0, 0] == 0.0


def test_log_writer_names_a_field_of_the_wrong_shape(tmp_path):
    with LogWriter(tmp_path / "a.csv") as w:
        with pytest.raises(ValueError, match=r"`q_left` to have 7 values, got shape \(6,\)"):
            w.append(t=0.0, q_left=np.zeros(6), q_right=np.zeros(7))
        w.append(t=0.0, q_left=np.zeros(7), q_right=np.zeros(7))
    assert len(read_log(tmp_path / "a.csv")) == 1
