"""The system a log carries: recorded by every writer, read back bit for bit."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dualarm.distance.system import DualArmSystem
from dualarm.geometry.presets import DEFAULT_PRESET, SAFETY_PRESET, preset
from dualarm.logs import (
    SYSTEM_KEY,
    LogFileWriter,
    LogFormatError,
    LogWriter,
    log_system,
    open_log,
    parse_log_system,
    read_log,
    write_log,
)
from tests.logs.test_logs import random_log


def _urdf_system() -> DualArmSystem:
    pybullet_data = pytest.importorskip("pybullet_data")
    from pathlib import Path

    from dualarm.model.arm import Arm

    path = Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf"
    arms = [Arm.from_urdf(path, "lbr_iiwa_link_0", "lbr_iiwa_link_7", name=n)
            for n in ("left", "right")]
    return DualArmSystem.paper(left=arms[0], right=arms[1], radius=0.06, pairs="all")


def _distances(system: DualArmSystem, seed: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    lo, hi = system.left.lower, system.left.upper
    ql = rng.uniform(np.maximum(lo, -2.5), np.minimum(hi, 2.5), (300, 7))
    qr = rng.uniform(np.maximum(lo, -2.5), np.minimum(hi, 2.5), (300, 7))
    r = system.min_distance(ql, qr)
    return np.asarray(r.distance), np.asarray(r.clearance)


def test_the_default_preset_is_the_covered_iiwa7():
    assert DEFAULT_PRESET == SAFETY_PRESET == "iiwa7-covered"


@pytest.mark.parametrize("which", ["paper", "iiwa7-covered", "urdf", "custom", "iiwa7-links",
                                   "waived"])
def test_the_record_gives_the_same_distances_bit_for_bit(which):
    if which == "urdf":
        system = _urdf_system()
    elif which == "waived":  # beyond a plausibility bound, waived: read back as recorded
        system = preset("paper").system.replace(radius=0.6, allow_out_of_range=["radius"])
    elif which == "custom":
        system = preset("paper").system.replace(
            radius=np.array([[0.11, 0.1, 0.09, 0.081], [0.12, 0.1, 0.1, 0.0799]]),
            threshold=0.123456789, pairs=[[2, 2], [3, 1], [1, 3]])
    else:
        system = preset(which).system
    rec = log_system(system)
    back = parse_log_system(rec.text(), where="x")
    assert back.digest == rec.digest and back.name == rec.name
    assert back.name == ("" if which in ("urdf", "custom", "waived") else which)
    for a, b in zip(_distances(system), _distances(back.system), strict=True):
        assert np.array_equal(a, b)
    assert back.differences(rec) == []


def test_what_differs_is_named():
    a = log_system(preset("paper").system)
    b = log_system(preset(DEFAULT_PRESET).system)
    assert a.name == "paper" and b.name == DEFAULT_PRESET
    assert a.differences(b) == ["radii", "pairs"]
    c = log_system(preset("paper").system.replace(threshold=0.3))
    assert c.differences(a) == ["df"] and c.name == ""
    assert c.label.startswith("a system that is no preset (sha256 ")
    assert b.label == f"preset {DEFAULT_PRESET} (sha256 {b.digest[:12]})"


@pytest.mark.parametrize("suffix", ["csv", "parquet"])
def test_every_writer_records_the_system(tmp_path, suffix):
    system = preset(DEFAULT_PRESET).system
    log = random_log(np.random.default_rng(1), 20)
    write_log(tmp_path / f"a.{suffix}", log, system=system)
    with LogFileWriter(tmp_path / f"b.{suffix}", system=system) as w:
        w.write(log)
    paths = [tmp_path / f"a.{suffix}", tmp_path / f"b.{suffix}"]
    if suffix == "csv":
        with LogWriter(tmp_path / "c.csv", system=system) as w:
            w.append(t=0.0, q_left=np.zeros(7), q_right=np.zeros(7))
        paths.append(tmp_path / "c.csv")
    want = log_system(system)
    for p in paths:
        back = read_log(p)
        assert back.system is not None and back.system.digest == want.digest, p
        assert back.system.name == DEFAULT_PRESET
        assert open_log(p).system.digest == want.digest
        assert back.take(slice(0, 1)).system is back.system
    # a log read back and written again keeps its system
    write_log(tmp_path / f"d.{suffix}", read_log(paths[0]))
    assert read_log(tmp_path / f"d.{suffix}").system.digest == want.digest


def test_a_log_without_a_system_records_none(tmp_path):
    write_log(tmp_path / "a.csv", random_log(np.random.default_rng(2), 5))
    assert read_log(tmp_path / "a.csv").system is None
    assert not (tmp_path / "a.csv").read_text().startswith("#")


def test_the_csv_system_line_is_skipped_by_other_readers(tmp_path):
    import pyarrow.csv as pc
    import pyarrow.parquet as pq

    log = random_log(np.random.default_rng(3), 30)
    write_log(tmp_path / "a.csv", log, system=preset("paper").system)
    lines = (tmp_path / "a.csv").read_text().splitlines()
    assert lines[0].startswith(f"# {SYSTEM_KEY} {{") and not lines[1].startswith("#")
    table = pc.read_csv(tmp_path / "a.csv", read_options=pc.ReadOptions(skip_rows=1))
    assert table.num_rows == 30 and table.column_names[0] == "t"
    np.testing.assert_allclose(table.column("t").to_numpy(), log.t, atol=5e-7)
    write_log(tmp_path / "a.parquet", log, system=preset("paper").system)
    meta = pq.ParquetFile(tmp_path / "a.parquet").metadata.metadata
    doc = json.loads(meta[SYSTEM_KEY.encode()])
    assert doc["format"] == "dualarm.system/1" and doc["name"] == "paper"


def test_errors_after_the_system_line_count_it(tmp_path):
    write_log(tmp_path / "a.csv", random_log(np.random.default_rng(4), 5),
              system=preset("paper").system)
    text = (tmp_path / "a.csv").read_text().splitlines()
    text[4] = text[4].replace(",", ",x", 1)   # line 5 of the file: the 3rd row
    (tmp_path / "b.csv").write_text("\n".join(text) + "\n")
    with pytest.raises(LogFormatError, match=r"b\.csv:5: column 2 \(q_left_1\): not a number"):
        read_log(tmp_path / "b.csv")


def test_a_damaged_system_description_is_refused(tmp_path):
    write_log(tmp_path / "a.csv", random_log(np.random.default_rng(5), 5),
              system=preset("paper").system)
    text = (tmp_path / "a.csv").read_text()
    (tmp_path / "b.csv").write_text(text.replace('"threshold":0.2,', '"threshold":0.25,', 1))
    with pytest.raises(LogFormatError, match=r"b\.csv:1: the recorded system does not match "
                       r"its sha256"):
        read_log(tmp_path / "b.csv")
    (tmp_path / "c.csv").write_text(text.replace("# dualarm.system {", "# dualarm.system [", 1))
    with pytest.raises(LogFormatError, match=r"c\.csv:1: the recorded system is not JSON"):
        open_log(tmp_path / "c.csv")
    with pytest.raises(LogFormatError, match="format 'x'"):
        parse_log_system('{"format": "x"}', where="w")


@pytest.mark.parametrize("damage", [("# dualarm.system ", "# dualarm.sysXem "),
                                    ("# dualarm.system ", "#dualarm.system "),
                                    ("# dualarm.system ", "# Dualarm.System "),
                                    ("# dualarm.system ", "# note "),
                                    ("# dualarm.system ", "dualarm.system "),
                                    ("# dualarm.system ", "")])
def test_a_damaged_system_line_is_refused_not_read_as_no_system(tmp_path, damage):
    """A system line whose word is damaged (or whose document stands on another comment
    line, or on the header's line without its "# ") is refused: read as "no system", the
    log would be judged with the default."""
    write_log(tmp_path / "a.csv", random_log(np.random.default_rng(5), 5),
              system=preset("paper").system)
    text = (tmp_path / "a.csv").read_text()
    (tmp_path / "b.csv").write_text(text.replace(*damage, 1))
    with pytest.raises(LogFormatError, match=r"b\.csv:1: a damaged dualarm\.system line"):
        read_log(tmp_path / "b.csv")
    # an ordinary comment line is not a system line
    (tmp_path / "c.csv").write_text("# recorded in the lab\n" + text)
    assert read_log(tmp_path / "c.csv").system.name == "paper"


def test_a_damaged_parquet_system_entry_is_refused(tmp_path):
    import pyarrow.parquet as pq

    write_log(tmp_path / "a.parquet", random_log(np.random.default_rng(6), 5),
              system=preset("paper").system)
    table = pq.read_table(tmp_path / "a.parquet")
    meta = dict(table.schema.metadata)
    meta[b"dualarm.sysXem"] = meta.pop(SYSTEM_KEY.encode())
    pq.write_table(table.replace_schema_metadata(meta), tmp_path / "b.parquet")
    with pytest.raises(LogFormatError, match=r"a damaged dualarm\.system metadata entry"):
        read_log(tmp_path / "b.parquet")


def test_the_recorded_name_is_found_from_the_digest_not_taken_from_the_file(tmp_path):
    # the name is outside the sha256: a file that calls the default system "paper" is read
    # as what its digest says
    path = tmp_path / "a.csv"
    write_log(path, random_log(np.random.default_rng(2), 5),
              system=preset(DEFAULT_PRESET).system)
    text = path.read_text(encoding="utf-8")
    assert f'"name":"{DEFAULT_PRESET}"' in text or f'"name": "{DEFAULT_PRESET}"' in text
    path.write_text(text.replace(f'"{DEFAULT_PRESET}"', '"paper"', 1), encoding="utf-8")
    assert read_log(path).system.name == DEFAULT_PRESET


@pytest.mark.parametrize("suffix", ["csv", "parquet"])
def test_the_monitor_settings_travel_with_the_system(tmp_path, suffix):
    from dualarm.monitor import StiffnessPolicy, settings_from_record, settings_record

    pol = StiffnessPolicy("hysteresis", band=0.03, k_stiff=2500.0)
    rec = log_system(preset("paper").system, monitor=settings_record(pol, 0.25))
    write_log(tmp_path / f"a.{suffix}", random_log(np.random.default_rng(6), 5), system=rec)
    back = read_log(tmp_path / f"a.{suffix}").system
    assert back.digest == rec.digest and back.monitor == rec.monitor
    assert settings_from_record(back.monitor) == (pol, 0.25)
    # written again (a copy of a log), the settings stay
    write_log(tmp_path / f"b.{suffix}", read_log(tmp_path / f"a.{suffix}"))
    assert read_log(tmp_path / f"b.{suffix}").system.monitor == rec.monitor
    # a log without them records none; a record that is not a table of numbers is refused
    assert log_system(preset("paper").system).monitor is None
    text = rec.text()
    for bad in ('"monitor":[1]', '"monitor":{"policy":"paper","band":"wide"}',
                '"monitor":{"policy":"paper","band":true}'):
        doc = text[:text.index('"monitor":')] + bad + "}"
        with pytest.raises(LogFormatError, match="the monitor settings are not a table"):
            parse_log_system(doc, where="w")
    for bad in ({"policy": "gentle"}, {"policy": "paper", "spring": 1.0},
                {"policy": "paper", "fault_hold": -1.0}, {"policy": "paper", "band": -0.1}):
        with pytest.raises(ValueError):
            settings_from_record(bad)


@pytest.mark.parametrize("suffix", ["csv", "parquet"])
def test_a_log_that_exists_is_never_overwritten_unless_asked(tmp_path, suffix):
    path = tmp_path / f"a.{suffix}"
    log = random_log(np.random.default_rng(7), 10)
    write_log(path, log)
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="never overwritten unless `overwrite=True`"):
        write_log(path, log.take(slice(0, 1)))
    with pytest.raises(FileExistsError):
        LogFileWriter(path)
    assert path.read_bytes() == before                  # nothing lost
    write_log(path, log.take(slice(0, 1)), overwrite=True)
    assert len(read_log(path)) == 1


def test_recorded_monitor_settings_are_never_completed_with_defaults():
    import json as _json

    from dualarm.monitor import settings_from_record, settings_record

    full = settings_record("hysteresis", 0.1)
    for bad, match in (({}, "lack band"), ({k: v for k, v in full.items() if k != "band"},
                                           "lack band "),
                       ({k: v for k, v in full.items() if k != "policy"}, "lack policy"),
                       ({k: v for k, v in full.items() if k != "fault_hold"}, "lack fault_hold"),
                       ({**full, "kind": "paper"}, r"unknown key\(s\) \['kind'\]"),
                       ({**full, "fault_hold": 1e300}, "above the largest 10 s"),
                       ({**full, "policy": "bogus"}, "`policy` to be one of")):
        with pytest.raises(ValueError, match=match):
            settings_from_record(bad)
    # a key given twice in the stored document is refused, not read as its last value
    text = log_system(preset("paper").system, monitor=full).text()
    doubled = text.replace('"band":0.02', '"band":0.05,"band":0.02', 1)
    assert _json.loads(doubled)["monitor"]["band"] == 0.02   # what json alone would do
    with pytest.raises(LogFormatError, match="the key 'band' is given twice"):
        parse_log_system(doubled, where="w")


def test_comments_that_only_mention_the_system_word_are_read(tmp_path):
    write_log(tmp_path / "a.csv", random_log(np.random.default_rng(5), 5),
              system=preset("paper").system)
    text = (tmp_path / "a.csv").read_text()
    for note in ("# dualarm.systems lab notes", "# dualarm.stream", "# dualarm.systemd unit",
                 "# see the dualarm.system line above"):
        (tmp_path / "b.csv").write_text(note + "\n" + text)
        assert read_log(tmp_path / "b.csv").system.name == "paper", note
    # the document with its keyword and its format both damaged is still a record
    (tmp_path / "d.csv").write_text(text.replace("# dualarm.system ", "# dualarm.sysXem ", 1)
                                    .replace("dualarm.system/1", "dualarm.sysXem/1", 1))
    with pytest.raises(LogFormatError, match=r"a damaged dualarm\.system line"):
        read_log(tmp_path / "d.csv")
    # a damaged word before the document is refused, with or without a space
    (tmp_path / "c.csv").write_text(text.replace("# dualarm.system ", "# dualarm.systen{", 1)
                                    .replace("{{", "{", 1))
    with pytest.raises(LogFormatError, match=r"a damaged dualarm\.system line"):
        read_log(tmp_path / "c.csv")
