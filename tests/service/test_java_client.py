"""The Java robot-side client (clients/java) against docs/reference/protocol.md and a live monitor.

Compiled with ``javac --release 8`` (the LBR Sunrise controller's language level); skipped
when the JDK is absent (``.ci/run`` installs Debian's ``default-jdk-headless``).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import random
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from dualarm.geometry.presets import preset
from dualarm.service import protocol as P
from dualarm.service.loadtest import start_server, stop_server

ROOT = Path(__file__).resolve().parents[2]
JAVA_DIR = ROOT / "clients" / "java"
JAVAC = shutil.which("javac")
JAVA = shutil.which("java")

pytestmark = pytest.mark.skipif(
    JAVAC is None or JAVA is None,
    reason="javac/java absent: install a JDK (Debian: default-jdk-headless) to test the "
           "Java client")

SEGMENTS = ("AB", "BC", "CD", "DE")


@pytest.fixture(scope="module")
def classes(tmp_path_factory) -> Path:
    """The client and its tests compiled at Java 8 level into a temporary directory."""
    out = tmp_path_factory.mktemp("java-build")
    sources = sorted(str(p) for p in (JAVA_DIR / "src").rglob("*.java"))
    sources += sorted(str(p) for p in (JAVA_DIR / "test").rglob("*.java"))
    r = subprocess.run([JAVAC, "--release", "8", "-Xlint:all", "-encoding", "UTF-8",
                        "-d", str(out), *sources], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    # a newer JDK may call release 8 obsolete ("[options]"); any other warning is a defect
    warnings = [ln for ln in r.stderr.splitlines() if "warning" in ln and "[options]" not in ln]
    assert not warnings, r.stderr
    return out


def _java(classes: Path, main: str, *args: str, timeout: float = 120) -> str:
    r = subprocess.run([JAVA, "-cp", str(classes), f"dualarm.client.{main}", *args],
                       capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{main} exited {r.returncode}:\n{r.stdout}\n{r.stderr}"
    return r.stdout


def _bits(h: str) -> float:
    """A double from the Java side's raw bits (16 hex digits, Double.doubleToRawLongBits)."""
    return struct.unpack(">d", bytes.fromhex(h))[0]


def _same(a: float, b: float) -> bool:
    """Bit-identical doubles (-0.0 is not 0.0, NaN is NaN)."""
    return struct.pack("<d", a) == struct.pack("<d", b)


def _pair_name(left: int, right: int) -> str:
    if left < 0 or right < 0:
        return ""
    r = SEGMENTS[right]
    return f"{SEGMENTS[left]}-{r[0]}'{r[1]}'"


def test_the_java_encoder_and_decoder_reproduce_the_worked_examples_byte_for_byte(classes):
    out = _java(classes, "SelfTest", str(ROOT / "docs" / "reference" / "protocol.md"))
    assert out.strip().endswith("0 failed"), out
    assert "FAIL" not in out


def _key_file_cases() -> list[bytes]:
    hexa = bytes(range(32)).hex().encode()
    hexb = bytes(range(100, 132)).hex().upper().encode()
    fixed = [
        b"# dualarm key file\nleft " + hexa + b"\nright " + hexb + b"\n",
        b"left " + hexa + b"\r\n", b"left " + hexa + b"\rright " + hexb,
        b"\xef\xbb\xbfleft " + hexa + b"\n", b"left " + hexa + b" # comment\n",
        b"LEFT " + hexa + b"\n", b"left " + hexa[:-1] + b"\n", b"left\x1f" + hexa + b"\n",
        b"left " + hexa + b"\x0cright " + hexb, b"left " + hexa + b"\x00\n", b"",
        b"  # only a comment\n\n", b"left " + hexa + b"\nleft " + hexa + b"\n",
        b"left " + hexa + b"\xc2\xa0\n", b"right\t" + hexb + b"\x1c",
        # the status stream's key (keygen's third line), BOM-free and with a BOM later on
        b"left " + hexa + b"\nright " + hexb + b"\nstatus " + hexa.upper() + b"\n",
        b"status " + hexb + b"\n", b"status " + hexb + b"\nstatus " + hexb + b"\n",
        b"Status " + hexb + b"\n", b"left " + hexa + b"\n\xef\xbb\xbf# x\n",
        b"\xef\xbb\xbf", b"# comment with printable ~!@\t\n\tleft\t" + hexa + b"\t\r\n",
        b"left " + hexa + b"\x7f\n", b"left " + hexa + b"\n\x00",
    ]
    rng = random.Random(20251214)
    words = [b"left", b"right", b"status", b"Left", b"#", b"# x", hexa, hexb, hexa[:62],
             b"0x" + hexa[2:],
             b"zz" + hexa[2:], b" ", b"\t", b"\r", b"\n", b"\r\n", b"\x0b", b"\x1d", b"\x1f",
             b"\x00", b"\xef\xbb\xbf"]
    fuzz = []
    for _ in range(300):
        fuzz.append(b"".join(rng.choice(words) for _ in range(rng.randint(1, 9))))
    # a third of them shaped like real files: "ARM<blank>HEX<line break>" with variations
    for _ in range(150):
        lines = []
        for arm in rng.sample([b"left", b"right", b"status"], rng.randint(1, 3)):
            lines.append(rng.choice([b"", b" ", b"\t"]) + arm + rng.choice([b" ", b"\t", b"  "])
                         + rng.choice([hexa, hexb, hexa.upper(), hexa[:-2]])
                         + rng.choice([b"", b" ", b"\t"]) + rng.choice([b"\n", b"\r\n", b"\r"]))
        fuzz.append(b"".join(lines))
    return fixed + fuzz


def test_the_java_key_file_grammar_is_the_python_loaders(classes, tmp_path):
    cases = _key_file_cases()
    paths = []
    for i, data in enumerate(cases):
        p = tmp_path / f"k{i}"
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        os.write(fd, data)
        os.close(fd)
        paths.append(p)
    lines = _java(classes, "KeyCheck", *map(str, paths)).splitlines()
    assert len(lines) == len(cases)
    accepted = 0
    for data, p, line in zip(cases, paths, lines, strict=True):
        try:
            keys = P.load_keys(p)
        except ValueError as exc:
            assert line.startswith("ERR "), (data, line, str(exc))
            assert str(p) in line
            continue
        accepted += 1
        want = " ".join("-" if k is None else hashlib.sha256(k).hexdigest()
                        for k in (keys.left, keys.right, keys.status))
        assert line == f"OK {want}", (data, line)
    assert 50 < accepted < len(cases) - 50       # both outcomes are well represented
    # a byte-order mark gets the same one-line explanation from both
    bom = next(i for i, c in enumerate(cases) if c.startswith(b"\xef\xbb\xbfleft"))
    assert "byte-order mark" in lines[bom] and "\n" not in lines[bom]
    with pytest.raises(ValueError, match="byte-order mark"):
        P.load_keys(paths[bom])
    # a group-readable file is refused by both
    os.chmod(paths[0], 0o640)
    line = _java(classes, "KeyCheck", str(paths[0])).strip()
    assert line.startswith("ERR ") and "mode 0640" in line and "chmod 600" in line
    with pytest.raises(ValueError, match="accessible by group or others"):
        P.load_keys(paths[0])


def test_the_java_client_asks_a_per_link_monitor_for_the_closest_links(classes, tmp_path):
    """The left controller asks for the links (flag bit 2), the right does not: the left's
    answers carry the links of ``min_distance`` of the angles sent, the right's never."""
    keys_path = tmp_path / "keys"
    r = subprocess.run([sys.executable, "-m", "dualarm", "keygen", "--out",
                        str(keys_path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    system = preset("iiwa7-links").system
    proc, (host, port), stats_path = start_server(
        tmp_path, timeout=1.0, key_file=keys_path,
        extra=("--quiet", "--preset", "iiwa7-links", "--fault-hold", "0"))
    try:
        out = _java(classes, "LiveLinks", host, str(port), str(keys_path), "8")
    finally:
        stop_server(proc, stats_path)
    lines = [ln.split() for ln in out.splitlines()]
    assert len(lines) == 16
    judged = 0
    for arm, _tick, has, el, er, pl, pr, state, *bits in lines:
        q = [_bits(b.rjust(16, "0")) for b in bits]
        if arm == "right":
            assert has == "false" and (el, er) == ("-1", "-1")
            continue
        assert arm == "left" and has == "true"
        if state == "fault":   # the first tick: missing_right, nothing judged
            assert (el, er) == ("-1", "-1")
            continue
        ref = system.min_distance(q[:7], q[7:])
        assert (int(el), int(er)) == tuple(int(x) for x in ref.elements)
        assert (int(pl), int(pr)) == tuple(int(x) for x in ref.pair)
        judged += 1
    assert judged >= 6


def test_the_java_client_against_a_live_monitor(classes, tmp_path):
    keys_path = tmp_path / "keys"
    r = subprocess.run([sys.executable, "-m", "dualarm", "keygen", "--out",
                        str(keys_path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    keys = P.load_keys(keys_path)
    proc, (host, port), stats_path = start_server(
        tmp_path, timeout=1.0, key_file=keys_path, extra=("--quiet",))
    try:
        rounds = 200
        out = _java(classes, "LiveTest", host, str(port), str(keys_path), str(tmp_path),
                    str(rounds))
    finally:
        stats = stop_server(proc, stats_path)
    assert out.strip().endswith("0 failed"), out
    summary = json.loads((tmp_path / "summary.json").read_text())
    # the monitor accepted every genuine joint state and dropped every forgery, by reason
    assert summary["genuine"] == {"left": rounds, "right": rounds}
    assert stats["accepted"] == summary["genuine"]
    expected_drops = dict.fromkeys(P.DROP_REASONS, 0) | summary["server_forgeries"]
    assert stats["drops"] == expected_drops
    assert sum(summary["server_forgeries"].values()) >= 20
    assert stats["restarts"] == {"left": 0, "right": 1}
    assert stats["seq_gaps"] == {"left": 0, "right": 0}
    # every answer the monitor sent was received and accepted by the Java client
    assert stats["answers"] == summary["answers"]
    assert stats["ticks"] == summary["ticks"] == 2 * rounds + stats["ticks_by_trigger"][
        "watchdog"]
    assert sum(summary["client_forgeries"].values()) >= 12

    with open(tmp_path / "server_log.csv", newline="", encoding="utf-8") as f:
        # the monitor's log: the system comment line, then the header and the rows
        log = {int(row["tick"]): row
               for row in csv.DictReader(ln for ln in f if not ln.startswith("#"))}
    with open(tmp_path / "sent.csv", newline="", encoding="ascii") as f:
        sent = {(row["arm"], int(row["epoch"]), int(row["seq"])): row
                for row in csv.DictReader(f)}
    with open(tmp_path / "answers.csv", newline="", encoding="ascii") as f:
        answers = list(csv.DictReader(f))
    assert len(answers) == sum(summary["answers"].values())
    system = preset("iiwa7-covered").system
    offsets = []
    t_by_tick: dict[int, float] = {}
    states = set()
    judged = 0
    held = 0  # answers of the fault hold after the first ticks' missing_right (0.25 s)
    for a in answers:
        raw = bytes.fromhex(a["raw"])
        # the Python decoder reads the same datagram as the Java one did, field by field
        m = P.decode(raw, accept=(P.MSG_STATE_COMMAND,), keys=keys.only(a["arm"]))
        assert isinstance(m, P.StateCommand), m
        assert (m.arm, m.seq, m.epoch, m.seq_left, m.seq_right, m.tick, m.pair, m.state,
                m.fault, m.trigger) == (
            a["arm"], int(a["seq"]), int(a["epoch"]), int(a["seq_left"]), int(a["seq_right"]),
            int(a["tick"]), (int(a["pair_left"]), int(a["pair_right"])), a["state"],
            a["fault"], a["trigger"])
        for name, col in (("t", "t"), ("distance", "d"), ("clearance", "dc"),
                          ("threshold", "df"), ("stiffness_left", "stiffness_left"),
                          ("stiffness_right", "stiffness_right"), ("t_echo", "t_echo")):
            assert _same(getattr(m, name), _bits(a[col])), (name, a)
        for i, c in enumerate("xyz"):
            assert _same(m.force_left[i], _bits(a[f"fl_{c}"]))
            assert _same(m.force_right[i], _bits(a[f"fr_{c}"]))
        # ... and it is what the monitor logged for that tick
        row = log[m.tick]
        assert (row["state"], row["fault"], row["trigger"], row["pair"]) == (
            m.state, m.fault, m.trigger, _pair_name(*m.pair))
        assert (int(row["seq_left"]), int(row["seq_right"])) == (m.seq_left, m.seq_right)
        assert float(row["stiffness_left"]) == m.stiffness_left
        assert float(row["stiffness_right"]) == m.stiffness_right
        if math.isnan(m.distance):
            assert row["d"] == "" and row["dc"] == "" and m.state == "fault"
        else:
            assert abs(float(row["d"]) - m.distance) <= 5.1e-7
            assert abs(float(row["dc"]) - m.clearance) <= 5.1e-7
        # t: the tick's time on the server's monotonic clock; the log's t is the same instant
        # counted from the server's start (whole us), and both answers of a tick share it
        offsets.append(m.t - float(row["t"]))
        assert _same(t_by_tick.setdefault(m.tick, m.t), m.t)
        # t_echo is the addressee's own t of the joint state this tick used
        ep = int(row[f"epoch_{m.arm}"])
        js = sent[(m.arm, ep, getattr(m, f"seq_{m.arm}"))]
        assert _same(m.t_echo, _bits(js["t"]))
        states.add(m.state)
        if row["held"] == "1":  # the fault hold: the fault state, stiff, the held reason
            assert m.state == "fault" and m.fault and m.stiffness == 3000.0
            held += 1
        if m.fault:
            continue
        # the verdict, recomputed in Python from the joint angles the Java client sent
        ql = [_bits(sent[("left", int(row["epoch_left"]), m.seq_left)][f"q{j}"])
              for j in range(1, 8)]
        qr = [_bits(sent[("right", int(row["epoch_right"]), m.seq_right)][f"q{j}"])
              for j in range(1, 8)]
        ref = system.min_distance(ql, qr)
        assert abs(float(ref.distance) - m.distance) < 1e-12
        assert abs(float(ref.clearance) - m.clearance) < 1e-12
        assert tuple(int(x) for x in ref.pair) == m.pair
        detected = float(ref.clearance) < system.threshold
        assert m.state == ("detected" if detected else "safe")
        assert m.stiffness == (3000.0 if detected else 100.0)
        judged += 1
    assert states >= {"safe", "detected", "fault"}        # the first tick: missing_right
    assert judged >= len(answers) - 4 - held
    assert max(offsets) - min(offsets) <= 2e-6
