"""The Python client's reading of answers: receive (the next) and latest (the newest)."""

from __future__ import annotations

import socket
import time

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
    try:
        yield keys, server, client
    finally:
        client.close()
        server.close()


def _send(server, client, datagrams) -> None:
    for d in datagrams:
        server.sendto(d, client.address)
    # loopback delivery is immediate, but wait until the last one is readable
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        import select

        if select.select((client.fileno(),), (), (), 0.01)[0]:
            break


def test_latest_returns_the_newest_answer_and_empties_the_queue(link):
    keys, server, client = link
    _send(server, client, [_answer(keys, s) for s in (1, 2, 3, 4, 5)])
    time.sleep(0.05)
    cmd = client.latest(timeout=1.0)
    assert cmd is not None and cmd.seq == 5
    assert client.received == 5 and client.latest(0.0) is None
    # the older answers were checked: one that is not this arm's or forged is dropped
    _send(server, client, [_answer(keys, 6), _answer(keys, 7, arm="right"),
                           _answer(keys, 8)[:-1] + b"\0"])
    time.sleep(0.05)
    assert client.latest(timeout=1.0).seq == 6
    assert client.drops.get("arm") == 1 and client.drops.get("tag") == 1


def test_receive_returns_the_answers_oldest_first(link):
    keys, server, client = link
    _send(server, client, [_answer(keys, s) for s in (1, 2, 3)])
    time.sleep(0.05)
    assert [client.receive(1.0).seq for _ in range(3)] == [1, 2, 3]
    assert client.receive(0.0) is None


def test_a_loop_on_latest_does_not_fall_behind_two_answers_a_cycle(link):
    # the monitor answers each arm on every tick, a tick per arm's joint state: two a cycle
    keys, server, client = link
    seq = 0
    for _cycle in range(50):
        _send(server, client, [_answer(keys, seq + 1), _answer(keys, seq + 2)])
        seq += 2
        time.sleep(0.002)
        cmd = client.latest(timeout=1.0)
        assert cmd.seq == seq   # this cycle's newest, never an older one
    # a stopped monitor: nothing older is left to read as if it were current
    assert client.latest(0.0) is None


def test_latest_with_no_answer_is_none(link):
    _keys, _server, client = link
    assert client.latest(timeout=0.01) is None
