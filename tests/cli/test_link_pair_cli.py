"""``dualarm replay`` of a per-link system writes ``link_pair`` and names the closest
approach in links; of a key-segment system, the log and summary as always."""

from __future__ import annotations

import re

from dualarm.cli import main
from dualarm.logs import LINK_PAIR, LOG_COLUMNS, pair_code, read_log
from tests.support import DATA


def test_replay_of_a_per_link_system_names_the_links(tmp_path, capsys):
    out = tmp_path / "links"
    assert main(["replay", str(DATA / "replay_small.csv"), "--preset", "iiwa7-links",
                 "--out", str(out), "--no-figures"]) == 0
    text = capsys.readouterr().out
    m = re.search(r"min dc = \S+ m at t = \S+ s \(pair (\S+), key segments (\S+); rows "
                  r"that are not faults\)", text)
    assert m, text
    log = read_log(out / "replay.csv")
    assert log.present == (*LOG_COLUMNS, LINK_PAIR, "seq")  # the input's extra column
    k = int(log.dc.argmin())
    assert m.group(1) == log.link_pair[k] and m.group(1).startswith("lbr_link_")
    assert m.group(2) == pair_code(int(log.pair[k, 0]), int(log.pair[k, 1]))


def test_replay_of_a_key_segment_system_is_as_before(tmp_path, capsys):
    out = tmp_path / "paper"
    assert main(["replay", str(DATA / "replay_small.csv"), "--preset", "paper",
                 "--out", str(out), "--no-figures"]) == 0
    text = capsys.readouterr().out
    assert "min dc = -0.0586 m at t = 12.740 s (pair CD-C'D'; rows that are not faults)" \
        in text
    log = read_log(out / "replay.csv")
    assert log.present == (*LOG_COLUMNS, "seq")
    header = (out / "replay.csv").read_text().splitlines()[1]
    assert header == ",".join((*LOG_COLUMNS, "seq"))


def test_monitor_names_the_model_it_judges_with(capsys):
    assert main(["monitor", "--protocol", "1", "--listen", "127.0.0.1:0", "--preset",
                 "iiwa7-links", "--duration", "0.2"]) == 0
    line = capsys.readouterr().out.splitlines()[1]
    assert line.startswith("dualarm monitor: system preset iiwa7-links (sha256 ")
    assert ("per-link model, 9 + 9 links, 77 pairs, df 0.2 m, refine band 0.1 m; leaves out 3 "
            "shoulder pairs, proven over the joint limits at least lbr_link_0-lbr_link_1' "
            "0.2341 m, ") in line and line.endswith(" apart (df 0.2 m)")
    assert main(["monitor", "--protocol", "1", "--listen", "127.0.0.1:0", "--preset",
                 "paper", "--duration", "0.2"]) == 0
    line = capsys.readouterr().out.splitlines()[1]
    assert line.endswith("radii left 0.070/0.070/0.070/0.070, right 0.070/0.070/0.070/0.070 "
                         "m (AB, BC, CD, DE), df 0.2 m, 9 pairs")
