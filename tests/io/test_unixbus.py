"""plc_unix (``plc_ctrl.io.unixbus.UnixBus``): frames between buses of one machine.

Behaviour only: every wait is bounded (``WAIT_S``) but no test asserts how long anything took.
"""

from __future__ import annotations

import importlib.metadata
import os
import select
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from plc_ctrl.io.unixbus import UnixBus

ROOT = Path(__file__).resolve().parents[2]
WAIT_S = 10.0
BATCH = 100  # sent before the receiver drains: far below what a default 212 KB buffer holds


@pytest.fixture
def channel(tmp_path) -> str:
    return str(tmp_path / "bus")  # tmp_path itself is 0755: the bus makes this one 0700


@pytest.fixture
def open_bus(channel):
    opened = []

    def _open(**kwargs) -> UnixBus:
        bus = UnixBus(channel=kwargs.pop("channel", channel), **kwargs)
        opened.append(bus)
        return bus

    yield _open
    for bus in opened:
        bus.shutdown()


def recv_n(bus: can.BusABC, n: int) -> list[can.Message]:
    out = []
    deadline = time.monotonic() + WAIT_S
    while len(out) < n and time.monotonic() < deadline:
        msg = bus.recv(timeout=0.1)
        if msg is not None:
            out.append(msg)
    return out


def wait_until(predicate, *buses) -> bool:
    """Polls the buses (which is when they notice joins and departures) until predicate holds."""
    deadline = time.monotonic() + WAIT_S
    while not predicate():
        if time.monotonic() > deadline:
            return False
        for bus in buses:
            bus.recv(timeout=0.01)
    return True


def sample_frames() -> list[can.Message]:
    return [
        can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02\x03"),
        can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""),
        can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=bytes(range(8))),
        can.Message(arbitration_id=0x42, is_extended_id=False, is_remote_frame=True, dlc=6),
        can.Message(arbitration_id=0x1FFFFFFF, is_extended_id=True, is_remote_frame=True, dlc=0),
        can.Message(arbitration_id=0x20000000, is_error_frame=True, data=bytes(8)),
        can.Message(arbitration_id=0x100, is_extended_id=False, is_fd=True, bitrate_switch=True,
                    error_state_indicator=True, data=bytes(range(64))),
        can.Message(arbitration_id=0x18DAF110, is_extended_id=True, is_fd=True, data=bytes(range(12))),
    ]


def numbered(i: int) -> can.Message:
    return can.Message(arbitration_id=0x100 + i % 0x600, is_extended_id=False, data=i.to_bytes(4, "little"))


def number_of(msg: can.Message) -> int:
    return int.from_bytes(msg.data, "little")


def assert_same_frame(got: can.Message, want: can.Message, channel: str) -> None:
    assert got.equals(want, timestamp_delta=None, check_channel=False, check_direction=False), (got, want)
    assert got.is_rx and got.channel == channel
    assert isinstance(got.timestamp, float) and got.timestamp > 0


def exchange(sender: UnixBus, receiver: UnixBus, frames: list[can.Message]) -> list[can.Message]:
    got = []
    for start in range(0, len(frames), BATCH):
        batch = frames[start:start + BATCH]
        for msg in batch:
            sender.send(msg)
        got += recv_n(receiver, len(batch))
    return got


def test_two_buses_exchange_every_field_both_ways_in_order(open_bus, channel):
    a, b = open_bus(), open_bus()
    frames = (sample_frames() * 125)[:1000]
    for sender, receiver in ((a, b), (b, a), (a, b)):
        got = exchange(sender, receiver, frames)
        assert len(got) == len(frames)
        for g, w in zip(got, frames):
            assert_same_frame(g, w, os.path.abspath(channel))
    assert a.recv(timeout=0) is None and b.recv(timeout=0) is None  # nobody hears its own frames
    assert a.overflows == b.overflows == a.malformed == b.malformed == a.unacknowledged == 0


def test_receive_own_messages_comes_first_and_is_tx(open_bus):
    a, b = open_bus(receive_own_messages=True), open_bus()
    b.send(numbered(1))  # waits in a's socket, before a has sent anything
    a.send(numbered(2))
    assert a.peers == 1
    own = a.recv(timeout=WAIT_S)
    assert number_of(own) == 2 and not own.is_rx  # a's own frame comes before b's
    peer_frame = a.recv(timeout=WAIT_S)
    assert peer_frame is not None and number_of(peer_frame) == 1 and peer_frame.is_rx
    got = recv_n(b, 1)
    assert [number_of(m) for m in got] == [2]
    assert b.recv(timeout=0) is None


def test_three_buses_broadcast(open_bus):
    buses = [open_bus() for _ in range(3)]
    for k, bus in enumerate(buses):
        for i in range(50):
            bus.send(numbered(1000 * k + i))
    for k, bus in enumerate(buses):
        got = [number_of(m) for m in recv_n(bus, 100)]
        others = [j for j in range(3) if j != k]
        for j in others:  # every frame of each other bus, in its order, exactly once
            assert [n for n in got if n // 1000 == j] == [1000 * j + i for i in range(50)]
        assert len(got) == 100 and bus.recv(timeout=0) is None


def test_late_joiner_and_departure(open_bus, channel):
    a, b = open_bus(), open_bus()
    a.send(numbered(0))
    assert [number_of(m) for m in recv_n(b, 1)] == [0]
    c = open_bus()  # joins late: gets what is sent from now on
    a.send(numbered(1))
    assert [number_of(m) for m in recv_n(b, 1)] == [1]
    assert [number_of(m) for m in recv_n(c, 1)] == [1]
    c.send(numbered(2))
    assert [number_of(m) for m in recv_n(a, 1)] == [2]
    assert [number_of(m) for m in recv_n(b, 1)] == [2]
    b_file = b._path
    assert os.path.exists(b_file)
    b.shutdown()
    b.shutdown()  # idempotent
    assert not os.path.exists(b_file)
    assert wait_until(lambda: a.peers == 1 and c.peers == 1, a, c)
    a.send(numbered(3))
    c.send(numbered(4))
    assert [number_of(m) for m in recv_n(c, 1)] == [3]
    assert [number_of(m) for m in recv_n(a, 1)] == [4]


@pytest.mark.slow
def test_peer_that_never_reads_costs_it_frames_not_the_sender(open_bus):
    sender, good, lazy = open_bus(), open_bus(), open_bus()
    got = []
    for i in range(20_000):
        sender.send(numbered(i))  # returns every time: never blocks, never raises
        if i % BATCH == BATCH - 1:
            while (msg := good.recv(timeout=0)) is not None:
                got.append(number_of(msg))
    got += [number_of(m) for m in recv_n(good, 20_000 - len(got))]
    assert sender.overflows > 0
    assert got == list(range(20_000))
    assert sender.peers == 2
    # the lazy one lost only what overflowed, and what it has is in order
    kept = [number_of(m) for m in recv_n(lazy, 20_000 - sender.overflows)]
    assert len(kept) == 20_000 - sender.overflows and kept == sorted(kept)


def test_nobody_listening_counts_unacknowledged(open_bus):
    alone = open_bus()
    alone.send(numbered(0))
    assert alone.unacknowledged == 1 and alone.peers == 0


def test_stale_socket_file_is_removed(open_bus, channel):
    os.makedirs(channel, mode=0o700)
    stale = os.path.join(channel, "999999-0.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    sock.bind(stale)
    sock.close()  # never unlinked, as a killed process leaves it
    assert os.path.exists(stale)
    a = open_bus()
    assert not os.path.exists(stale) and a.peers == 0
    b = open_bus()
    b.send(numbered(7))
    assert [number_of(m) for m in recv_n(a, 1)] == [7]


def test_malformed_packets_are_counted_and_skipped(open_bus, channel):
    a = open_bus()
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        raw.connect(a._path)
        raw.send(b"\x01\x02")  # too short
        raw.send(b"\x00" * 12 + b"\x00\x05" + b"abc")  # says 5 data bytes, carries 3
        raw.send(b"\x00" * 12 + b"\x00\x41" + bytes(65))  # 65 data bytes
        b = open_bus()
        b.send(numbered(9))
        assert [number_of(m) for m in recv_n(a, 1)] == [9]
        assert wait_until(lambda: a.malformed == 3, a)
    finally:
        raw.close()


def test_buses_opening_at_once_connect_once_per_pair(open_bus):
    buses, errors = [], []
    start = threading.Barrier(6)

    def join():
        start.wait()
        try:
            buses.append(open_bus())
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)

    threads = [threading.Thread(target=join) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(WAIT_S)
    assert not errors and len(buses) == 6
    assert wait_until(lambda: all(b.peers == 5 for b in buses), *buses)
    for k, bus in enumerate(buses):
        bus.send(numbered(k))
    for k, bus in enumerate(buses):
        got = sorted(number_of(m) for m in recv_n(bus, 5))
        assert got == [j for j in range(6) if j != k]  # once each: no doubled connection
        assert bus.recv(timeout=0) is None


@pytest.mark.parametrize("problem", ["mode", "file", "long"])
def test_refusals_name_the_directory_in_one_line(tmp_path, problem):
    if problem == "mode":
        path = tmp_path / "open"
        path.mkdir()
        path.chmod(0o755)
        expect = "others can enter it (mode 0755)"
    elif problem == "file":
        path = tmp_path / "afile"
        path.write_text("")
        expect = "not a directory"
    else:
        path = tmp_path / ("x" * 100)
        expect = "shorter path"
    with pytest.raises(can.CanInitializationError) as raised:
        UnixBus(channel=str(path))
    text = str(raised.value)
    assert expect in text and str(path) in text and "\n" not in text
    if problem == "long":
        assert not path.exists()


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to give a directory away")
def test_refuses_a_directory_of_another_uid(tmp_path):
    path = tmp_path / "theirs"
    path.mkdir(mode=0o700)
    os.chown(path, 12345, 12345)
    with pytest.raises(can.CanInitializationError, match="belongs to uid 12345"):
        UnixBus(channel=str(path))


CHILD = """
import sys
sys.path.insert(0, {root!r})
import can
from plc_ctrl.io.unixbus import UnixBus
bus = UnixBus(channel={channel!r})
for i in range(500):
    bus.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=i.to_bytes(4, "little")))
msg = bus.recv(timeout=10.0)
if msg is not None:
    bus.send(can.Message(arbitration_id=msg.arbitration_id + 1, is_extended_id=False, data=msg.data))
bus.shutdown()
print("overflows", bus.overflows, "echoed", msg is not None)
"""


def test_across_processes(open_bus, channel):
    parent = open_bus()
    child = subprocess.Popen([sys.executable, "-c", CHILD.format(root=str(ROOT), channel=channel)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        got = recv_n(parent, 500)
        assert [number_of(m) for m in got] == list(range(500))
        parent.send(can.Message(arbitration_id=0x300, is_extended_id=False, data=b"ping"))
        echo = recv_n(parent, 1)
        assert [(m.arbitration_id, bytes(m.data)) for m in echo] == [(0x301, b"ping")]
        out, err = child.communicate(timeout=WAIT_S)
        assert child.returncode == 0, err
        assert "overflows 0 echoed True" in out
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert sorted(os.listdir(channel)) == sorted([".lock", os.path.basename(parent._path)])
    assert wait_until(lambda: parent.peers == 0, parent)  # the child's connection is gone


def test_fileno_is_readable_exactly_when_a_frame_waits(open_bus):
    a, b = open_bus(), open_bus()
    a.send(numbered(0))  # a accepts b here; b's socket now holds a frame
    assert recv_n(b, 1)
    assert wait_until(lambda: a.peers == 1 and b.peers == 1, a, b)
    assert select.select([b.fileno()], [], [], 0)[0] == []
    a.send(numbered(1))
    assert select.select([b.fileno()], [], [], WAIT_S)[0] == [b.fileno()]
    assert number_of(b.recv(timeout=0)) == 1
    assert select.select([b.fileno()], [], [], 0)[0] == []


def test_fileno_is_readable_while_own_messages_wait(open_bus):
    a = open_bus(receive_own_messages=True)
    assert select.select([a.fileno()], [], [], 0)[0] == []
    a.send(numbered(5))
    assert select.select([a.fileno()], [], [], 0)[0] == [a.fileno()]
    assert number_of(a.recv(timeout=0)) == 5
    assert select.select([a.fileno()], [], [], 0)[0] == []


def test_files_are_private(open_bus, channel):
    open_bus(), open_bus()
    assert stat.S_IMODE(os.stat(channel).st_mode) == 0o700
    names = os.listdir(channel)
    assert len([n for n in names if n.endswith(".sock")]) == 2
    for name in names:
        assert stat.S_IMODE(os.stat(os.path.join(channel, name)).st_mode) == 0o600, name


def test_protocol_and_kwargs(open_bus):
    assert open_bus().protocol == can.CanProtocol.CAN_20
    fd = open_bus(fd=True, bitrate=500_000, data_bitrate=2_000_000)
    assert fd.protocol == can.CanProtocol.CAN_FD
    assert UnixBus._detect_available_configs() == []


def test_can_filters_apply(open_bus):
    picky = open_bus(can_filters=[{"can_id": 0x105, "can_mask": 0x7FF, "extended": False}])
    sender = open_bus()
    for i in range(10):
        sender.send(numbered(i))
    assert [number_of(m) for m in recv_n(picky, 1)] == [5]
    assert picky.recv(timeout=0) is None


def test_entry_point_opens_a_unixbus(channel):
    """Fails until pyproject.toml has ``[project.entry-points."can.interface"]``
    ``plc_unix = "plc_ctrl.io.unixbus:UnixBus"`` and ``pip install -e`` has been rerun."""
    points = importlib.metadata.entry_points(group="can.interface")
    assert [p.value for p in points if p.name == "plc_unix"] == ["plc_ctrl.io.unixbus:UnixBus"], (
        "the plc_unix entry point is not installed")
    with can.Bus(interface="plc_unix", channel=channel) as bus:
        assert isinstance(bus, UnixBus)
