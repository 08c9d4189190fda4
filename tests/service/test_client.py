"""The Python client's reading of answers: receive (the next) and latest (the newest)."""

from __future__ import annotations

import socket

import pytest

from dualarm.service import Client, generate_keys
from dualarm.service import protocol as P


def _answer(keys, seq: int, *, arm: str = "left", state: str = "safe") -> bytes:
    return P.encode_state_command(
        arm=arm, seq=seq, epoch=5, t=seq * 1e-3, distance=0.5, clearance=0.3,
        threshold=0.2, stiffness_left=100.0, stiffness_right=100.0, t_echo=0.0,
        seq_left=seq, seq_right=seq, tick=seq, state=state, trigger="left",
        key=keys.get(arm))


@pytest.fixture
def link():
    keys = generate_keys()
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    client = Client("left", server.getsockname(), key=keys)
    client.send_joint_state([0.0] * 7, t=0.0)   # the joint state the answers echo
    try:
        yield keys, server, client
    finally:
        client.close()
        server.close()


def _send(server, client, datagrams) -> None:
    for d in datagrams:
        server.sendto(d, client.address)


def _newest(client, seq: int) -> list[int]:
    """The seqs ``latest`` returns until it gives ``seq`` (the last one sent): on a loaded
    machine loopback delivery may lag behind the sends, so a call may see only part of
    them, never an older answer than the one before."""
    got = []
    while not got or got[-1] != seq:
        cmd = client.latest(timeout=5.0)
        assert cmd is not None, got
        got.append(cmd.seq)
        assert len(got) <= seq
    return got


def test_latest_returns_the_newest_answer_and_empties_the_queue(link):
    keys, server, client = link
    _send(server, client, [_answer(keys, s) for s in (1, 2, 3, 4, 5)])
    got = _newest(client, 5)
    assert got == sorted(set(got))                  # each newer than the one before
    assert client.received == 5 and client.latest(0.0) is None
    # the older answers were checked: one that is not this arm's or forged is dropped
    _send(server, client, [_answer(keys, 6), _answer(keys, 7, arm="right"),
                           _answer(keys, 8)[:-1] + b"\0", _answer(keys, 9)])
    assert _newest(client, 9)[-1] == 9
    assert client.drops.get("arm") == 1 and client.drops.get("tag") == 1
    assert client.received == 7


def test_receive_returns_the_answers_oldest_first(link):
    keys, server, client = link
    _send(server, client, [_answer(keys, s) for s in (1, 2, 3)])
    assert [client.receive(5.0).seq for _ in range(3)] == [1, 2, 3]
    assert client.receive(0.0) is None


def test_a_loop_on_latest_does_not_fall_behind_two_answers_a_cycle(link):
    # the monitor answers each arm on every tick, a tick per arm's joint state: two a cycle
    keys, server, client = link
    seq, used = 0, 0
    for _cycle in range(50):
        _send(server, client, [_answer(keys, seq + 1), _answer(keys, seq + 2)])
        seq += 2
        cmd = client.latest(timeout=5.0)
        assert cmd is not None and used < cmd.seq <= seq   # newer each cycle
        used = cmd.seq
    # a loop on receive would now use answer 50 of 100; on latest only answers still in
    # flight (none on an idle machine) are ahead of the one used
    assert seq - used < 50
    if used != seq:
        assert _newest(client, seq)[-1] == seq
    assert client.latest(0.0) is None


def test_latest_with_no_answer_is_none(link):
    _keys, _server, client = link
    assert client.latest(timeout=0.01) is None


def test_a_flood_of_forged_answers_cannot_hold_the_loop(link):
    keys, server, client = link
    forged = _answer(keys, 1)[:-1] + b"\0"
    _send(server, client, [forged] * 40)
    # a budget of 10 reads: None (as on a timeout), the rest of the flood left queued
    assert client.receive(5.0, budget=10) is None
    assert client.drops["tag"] == 10
    assert client.latest(5.0, budget=10) is None and client.drops["tag"] == 20
    _send(server, client, [_answer(keys, 2)])
    # the valid answer behind the flood comes once the flood is read
    assert _newest(client, 2) == [2]
    assert client.drops["tag"] == 40


def _echo(keys, seq: int, t_echo: float) -> bytes:
    return P.encode_state_command(
        arm="left", seq=seq, epoch=5, t=seq * 1e-3, distance=0.5, clearance=0.3,
        threshold=0.2, stiffness_left=100.0, stiffness_right=100.0, t_echo=t_echo,
        seq_left=seq, seq_right=seq, tick=seq, state="safe", trigger="left",
        key=keys.left)


def test_an_answer_to_a_joint_state_this_client_never_sent_is_dropped(link):
    """A replayed answer (a recording of an earlier session, valid tag) echoes a t this
    client never sent: dropped as "echo", so it cannot make a new controller read "safe"."""
    keys, server, client = link
    _send(server, client, [_echo(keys, 1, 1234.5), _echo(keys, 2, 0.0)])
    assert client.receive(5.0).seq == 2
    assert client.drops == {"echo": 1}


def test_late_answers_are_a_link_fault_though_they_keep_coming():
    """The link watchdog measures the age of the joint state the newest answer judged:
    answers that arrive but judged a state older than the timeout (a delayed network, or
    this arm's joint states no longer reaching the server) are "stale_answer"."""
    import time

    keys = generate_keys()
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    with Client("left", server.getsockname(), key=keys, timeout=0.1) as client:
        client.send_joint_state([0.0] * 7, t=1.0)
        time.sleep(0.12)                       # the answer comes 0.12 s after the state
        client.send_joint_state([0.0] * 7, t=2.0)   # this one never reaches the server
        _send(server, client, [_echo(keys, 1, 1.0)])
        assert client.receive(5.0).t_echo == 1.0
        assert client.link_fault(now=client.last_answer) == "stale_answer"
        assert "judge joint states older than the watchdog" in client.no_answer_reason(
            now=client.last_answer)
        _send(server, client, [_echo(keys, 2, 2.0)])
        assert client.receive(5.0).t_echo == 2.0
        assert client.link_fault(now=client.last_judged) == ""
        assert client.link_fault(now=client.last_answer + 0.2) == "no_answer"
    server.close()


@pytest.mark.parametrize("timeout", [100, 1.5, 0, -1, float("nan"), True])
def test_a_link_watchdog_in_milliseconds_is_refused(timeout):
    with pytest.raises(ValueError, match=r"Expected `timeout` to be a number in \(0, 1\] s"):
        Client("left", ("127.0.0.1", 9), timeout=timeout)


def test_a_joint_state_time_that_does_not_increase_is_refused(link):
    """The answers echo t: a repeated t (a constant, 0 each cycle, a coarse clock) would let
    an old or replayed answer pass for the newest, so it is refused before it is sent."""
    _keys, _server, client = link          # the fixture sent t = 0.0
    for t in (0.0, -1.0):
        with pytest.raises(ValueError, match=r"Expected `t` to increase .* got "):
            client.send_joint_state([0.0] * 7, t=t)
    assert client.seq == 1
    client.send_joint_state([0.0] * 7, t=0.001)
    assert client.seq == 2
    client.send_joint_state([0.0] * 7, t=float("nan"))   # for the server to drop
    client.send_joint_state([0.0] * 7, t=0.002)          # the order of the others holds
    assert client.seq == 4


def test_an_answer_to_a_joint_state_sent_over_a_second_ago_is_dropped(link, monkeypatch):
    """The echo window holds however few joint states a slow loop sends."""
    import time as _time

    keys, server, client = link
    real = _time.monotonic
    monkeypatch.setattr(_time, "monotonic", lambda: real() + 2.5)   # 2.5 s later
    _send(server, client, [_echo(keys, 1, 0.0)])   # t = 0.0 was sent by the fixture
    assert client.receive(5.0) is None and client.drops == {"echo": 1}
