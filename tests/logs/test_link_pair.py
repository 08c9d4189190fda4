"""The ``link_pair`` column: the log of a per-link system names its closest links, the log
of a key-segment system is LOG_COLUMNS alone, byte for byte as before."""

from __future__ import annotations

import numpy as np
import pytest

from dualarm.distance.system import DualArmSystem
from dualarm.geometry.presets import preset
from dualarm.logs import (
    LINK_PAIR,
    LOG_COLUMNS,
    Log,
    LogFileWriter,
    LogWriter,
    link_columns,
    link_pair_code,
    link_pair_names,
    read_log,
    write_log,
)

LINKS = preset("iiwa7-links").system
PAPER = DualArmSystem.paper()
Q = np.linspace(-0.3, 0.3, 7)


def _write_rows(path, system, extra=("seq",)):
    with LogWriter(path, system=system, extra_columns=extra) as w:
        w.append(t=0.001, q_left=Q, q_right=-Q, d=0.31, dc=0.17, pair=(2, 2),
                 elements=(5, 6), state="detected", stiffness_left=3000,
                 stiffness_right=3000, threshold=0.2, seq=1)
        w.append(t=0.002, q_left=Q, q_right=-Q, state="fault", fault="time", seq=2)


def _lines(path):
    return path.read_text(encoding="utf-8").splitlines()


def test_link_pair_code_and_names():
    names = LINKS.element_names
    assert link_pair_code(names, 5, 6) == "lbr_link_5-lbr_link_6'"
    assert link_pair_code(names, -1, 6) == link_pair_code(names, 5, -1) == ""
    got = link_pair_names(LINKS, np.array([[5, 6], [-1, -1], [0, 7]]))
    assert list(got) == ["lbr_link_5-lbr_link_6'", "", "lbr_link_0-lbr_link_7'"]
    assert link_columns(LINKS) == (LINK_PAIR,) and link_columns(PAPER) == ()
    assert link_columns(None) == ()


def test_per_link_log_names_the_links_after_the_schema(tmp_path):
    p = tmp_path / "links.csv"
    _write_rows(p, LINKS)
    header = _lines(p)[1].split(",")
    assert header == [*LOG_COLUMNS, LINK_PAIR, "seq"]
    rows = [line.split(",") for line in _lines(p)[2:]]
    assert rows[0][len(LOG_COLUMNS)] == "lbr_link_5-lbr_link_6'"
    assert rows[0][LOG_COLUMNS.index("pair")] == "CD-C'D'"
    assert rows[1][len(LOG_COLUMNS)] == ""
    log = read_log(p)
    assert log.present == (*LOG_COLUMNS, LINK_PAIR, "seq")
    assert list(log.link_pair) == ["lbr_link_5-lbr_link_6'", ""]
    assert "link_pair" not in log.extra and log.system.system.model == "per-link"


@pytest.mark.parametrize("name", ["copy.csv", "copy.parquet"])
def test_per_link_log_round_trips_csv_and_parquet(tmp_path, name):
    p = tmp_path / "links.csv"
    _write_rows(p, LINKS)
    log = read_log(p)
    write_log(tmp_path / name, log)
    back = read_log(tmp_path / name)
    assert back.present == log.present and list(back.link_pair) == list(log.link_pair)
    if name.endswith(".parquet"):
        import pyarrow.parquet as pq

        schema = pq.ParquetFile(tmp_path / name).schema_arrow
        assert str(schema.field(LINK_PAIR).type) == "string"
        write_log(tmp_path / "again.csv", back)
        assert (tmp_path / "again.csv").read_bytes() == p.read_bytes()
    else:
        assert (tmp_path / name).read_bytes() == p.read_bytes()


def test_streaming_writer_of_a_per_link_system_writes_the_column(tmp_path):
    log = Log.empty(3)
    log.t = np.array([0.0, 0.1, 0.2])
    log.q_left = log.q_right = np.zeros((3, 7))
    log.link_pair = np.array(["lbr_link_1-lbr_link_2'", "", "lbr_link_7-lbr_link_7'"],
                             dtype=object)
    with LogFileWriter(tmp_path / "a.parquet", system=LINKS) as w:
        w.write(log)
    back = read_log(tmp_path / "a.parquet")
    assert list(back.link_pair) == list(log.link_pair)
    # a subset of columns has it only when asked for
    with LogFileWriter(tmp_path / "b.csv", columns=("t", LINK_PAIR), system=LINKS) as w:
        w.write(log)
    assert _lines(tmp_path / "b.csv")[1] == "t,link_pair"


def test_a_log_with_the_column_keeps_it_without_a_system(tmp_path):
    log = Log.empty(2)
    log.t = np.array([0.0, 0.1])
    log.q_left = log.q_right = np.zeros((2, 7))
    log.link_pair = np.array(["a-b'", ""], dtype=object)
    log.present = (*LOG_COLUMNS, LINK_PAIR)
    write_log(tmp_path / "a.csv", log)
    assert list(read_log(tmp_path / "a.csv").link_pair) == ["a-b'", ""]
    log.present = LOG_COLUMNS  # without the column and without a per-link system: none
    write_log(tmp_path / "b.csv", log)
    assert LINK_PAIR not in _lines(tmp_path / "b.csv")[0]


def test_link_pair_as_an_extra_column_becomes_the_field():
    n = 2
    kw = {name: getattr(Log.empty(n), name) for name in ("t", "q_left", "q_right",
          "key_left", "key_right", "force_left", "force_right", "d", "dc", "pair", "state",
          "stiffness_left", "stiffness_right", "fault")}
    log = Log(**kw, extra={LINK_PAIR: np.array(["x-y'", ""], dtype=object)})
    assert list(log.link_pair) == ["x-y'", ""] and LINK_PAIR not in log.extra
    with pytest.raises(ValueError, match="`link_pair` given both"):
        Log(**kw, link_pair=np.array(["", ""], dtype=object),
            extra={LINK_PAIR: np.array(["", ""], dtype=object)})
    with pytest.raises(ValueError, match="clash with the log schema"):
        LogWriter("never.csv", extra_columns=(LINK_PAIR,))


def test_link_pair_text_follows_the_csv_rule(tmp_path):
    log = Log.empty(1)
    log.t = np.array([0.0])
    log.q_left = log.q_right = np.zeros((1, 7))
    log.link_pair = np.array(["a,b"], dtype=object)
    log.present = (*LOG_COLUMNS, LINK_PAIR)
    with pytest.raises(ValueError, match=r"`link_pair`.*commas"):
        write_log(tmp_path / "bad.csv", log)
    assert not (tmp_path / "bad.csv").exists()


def test_key_segment_log_is_the_schema_alone_byte_for_byte(tmp_path):
    p = tmp_path / "paper.csv"
    _write_rows(p, PAPER)
    lines = _lines(p)
    assert lines[0].startswith("# dualarm.system ")
    assert lines[1] == ",".join((*LOG_COLUMNS, "seq"))
    q = ",".join(f"{v:.9f}" for v in Q)
    mq = ",".join(f"{-v + 0.0:.9f}" for v in Q)
    empty = "," * 23  # 24 key point fields
    assert lines[2] == (f"0.001,{q},{mq},{empty},,,0.310000,0.170000,CD-C'D',detected,3000,"
                        "3000,,0.200000,,,,,,,1")
    assert lines[3] == f"0.002,{q},{mq},{empty},,,,,,fault,,,time,,,,,,,,2"
    log = read_log(p)
    assert log.present == (*LOG_COLUMNS, "seq") and set(log.link_pair) == {""}
    write_log(tmp_path / "copy.csv", log)
    assert (tmp_path / "copy.csv").read_bytes() == p.read_bytes()


def test_the_handle_is_named_in_the_log_and_kept_in_its_system(tmp_path):
    names = LINKS.element_names
    assert names[0][8] == names[1][8] == "handle"
    assert link_pair_code(names, 8, 8) == "handle-handle'"
    assert link_pair_code(names, 8, 3) == "handle-lbr_link_3'"
    p = tmp_path / "handle.csv"
    with LogWriter(p, system=LINKS) as w:
        w.append(t=0.001, q_left=Q, q_right=-Q, d=0.01, dc=-0.19, pair=(3, 3),
                 elements=(8, 8), state="detected", stiffness_left=3000,
                 stiffness_right=3000, threshold=0.2)
    log = read_log(p)
    assert list(log.link_pair) == ["handle-handle'"]
    back = log.system.system
    assert back.element_names == names and back.links[0][8].hull is None
    assert back.links[0][8].to_dict() == LINKS.links[0][8].to_dict()
