"""Fault injection bus: each fault's effect on the frames that pass, determinism, scenario files.

Every test runs over python-can's in-process ``virtual`` interface: the FaultBus wraps one end,
a plain virtual bus on the same channel is the other end ("peer").
"""

from __future__ import annotations

import itertools
import math
import os
import textwrap

import can
import pytest
import yaml

import firmware_protocol as fp
from plc_ctrl.config import ConfigError
from plc_ctrl.sim.faultbus import (BusOff, Corrupt, Delay, Drop, Duplicate, FaultBus, Reorder, Silence,
                                  by_message, by_node, load_scenario, parse_scenario)

_chan = itertools.count()


class Clock:
    """A virtual clock the test moves by hand."""

    def __init__(self, t: float = 0.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def _virtual(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, receive_own_messages=False, rx_queue_size=0)


@pytest.fixture
def make():
    """make(faults, seed=0, clock=None) -> (fault bus, peer); everything is shut down after."""
    opened = []

    def _make(faults=(), seed=0, clock=None):
        ch = f"faultbus-test-{os.getpid()}-{next(_chan)}"
        fb = FaultBus(_virtual(ch), faults, seed=seed, clock=clock)
        peer = _virtual(ch)
        opened.extend([fb, peer])
        return fb, peer

    yield _make
    for b in opened:
        b.shutdown()


def msg(can_id: int, data: bytes = b"\x01\x02\x03\x04") -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


def drain(bus: can.BusABC) -> list[tuple[int, bytes]]:
    out = []
    while (m := bus.recv(timeout=0)) is not None:
        out.append((m.arbitration_id, bytes(m.data)))
    return out


def ids(frames) -> list[int]:
    return [f[0] for f in frames]


def send_all(bus: can.BusABC, can_ids, data=b"\x01\x02\x03\x04") -> None:
    for i in can_ids:
        bus.send(msg(i, data), timeout=0)


# ---------------------------------------------------------------------------------------------
# pass-through


def test_without_faults_frames_pass_unchanged_both_ways(make):
    fb, peer = make()
    send_all(fb, [0x101, 0x201, 0x701])
    assert drain(peer) == [(0x101, b"\x01\x02\x03\x04"), (0x201, b"\x01\x02\x03\x04"), (0x701, b"\x01\x02\x03\x04")]
    peer.send(msg(0x203, b"\xaa"))
    got = fb.recv(timeout=0)
    assert (got.arbitration_id, bytes(got.data)) == (0x203, b"\xaa")
    assert fb.recv(timeout=0) is None
    assert fb.events == type(fb.events)() and sum(fb.stats.values()) == 0


# ---------------------------------------------------------------------------------------------
# drop


def test_drop_exact_id(make):
    fb, peer = make([Drop(match=0x102)])
    send_all(fb, [0x101, 0x102, 0x103, 0x102])
    assert ids(drain(peer)) == [0x101, 0x103]
    assert fb.stats["dropped"] == 2


def test_drop_by_predicate_on_rx_only(make):
    fb, peer = make([Drop(match=by_message("TendonStatus"), direction="rx")])
    send_all(peer, [0x201, 0x202, 0x701, 0x281, 0x27F])
    assert ids(drain(fb)) == [0x701, 0x281]
    send_all(fb, [0x201, 0x202])  # tx untouched
    assert ids(drain(peer)) == [0x201, 0x202]


def test_drop_id_list_and_one_node_of_a_message(make):
    fb, peer = make([Drop(match={0x101, 0x181}), Drop(match=by_message("Heartbeat", 2))])
    send_all(fb, [0x101, 0x102, 0x181, 0x182, 0x701, 0x702, 0x703])
    assert ids(drain(peer)) == [0x102, 0x182, 0x701, 0x703]


def test_drop_at_a_rate(make):
    fb, peer = make([Drop(match=0x201, rate=0.25)], seed=3)
    send_all(fb, [0x201] * 400)
    passed = len(drain(peer))
    assert 250 <= passed <= 350  # 300 expected; the seed fixes the exact count
    assert fb.stats["dropped"] == 400 - passed


def test_rate_zero_never_hits(make):
    fb, peer = make([Drop(rate=0.0), Duplicate(rate=0.0), Corrupt(rate=0.0)])
    send_all(fb, [0x101] * 50)
    assert drain(peer) == [(0x101, b"\x01\x02\x03\x04")] * 50


# ---------------------------------------------------------------------------------------------
# delay


def test_delay_by_send_calls(make):
    fb, peer = make([Delay(match=0x101, steps=2)])
    fb.send(msg(0x101))  # call 1: held until call 3
    fb.send(msg(0x102))  # call 2
    assert ids(drain(peer)) == [0x102]
    assert fb.held("tx") == 1
    fb.send(msg(0x103))  # call 3: 0x101 goes first
    fb.send(msg(0x104))
    assert ids(drain(peer)) == [0x101, 0x103, 0x104]
    assert fb.held("tx") == 0
    assert [e.kind for e in fb.events] == ["delayed", "released"]
    assert [e.call for e in fb.events] == [1, 3]


def test_delay_by_recv_calls(make):
    fb, peer = make([Delay(match=0x201, steps=2)])
    send_all(peer, [0x201, 0x202, 0x203])
    assert fb.recv(timeout=0).arbitration_id == 0x202  # call 1: 0x201 held until call 3
    assert fb.recv(timeout=0).arbitration_id == 0x203  # call 2
    assert fb.recv(timeout=0).arbitration_id == 0x201  # call 3
    assert fb.recv(timeout=0) is None


def test_delay_by_virtual_time(make):
    clock = Clock(0.0)
    fb, peer = make([Delay(match=0x101, seconds=0.5)], clock=clock)
    fb.send(msg(0x101))
    clock.t = 0.2
    fb.send(msg(0x102))
    assert ids(drain(peer)) == [0x102]
    clock.t = 0.49
    fb.pump()
    assert drain(peer) == []
    clock.t = 0.5
    fb.pump()
    assert ids(drain(peer)) == [0x101]
    # rx: a frame received at t=1.0 comes out of the first recv at or after t=1.5
    clock.t = 1.0
    fb2, peer2 = make([Delay(match=0x201, seconds=0.5, direction="rx")], clock=clock)
    peer2.send(msg(0x201))
    assert fb2.recv(timeout=0) is None
    clock.t = 1.4
    assert fb2.recv(timeout=0) is None
    clock.t = 1.5
    assert fb2.recv(timeout=0).arbitration_id == 0x201


def test_flush_releases_everything_held(make):
    fb, peer = make([Delay(match=0x101, steps=100), Reorder(match=0x102, after=5)])
    send_all(fb, [0x101, 0x102])
    assert drain(peer) == []
    fb.flush()
    assert ids(drain(peer)) == [0x101, 0x102]


# ---------------------------------------------------------------------------------------------
# duplicate, reorder, corrupt


def test_duplicate(make):
    fb, peer = make([Duplicate(match=0x101, copies=2)])
    send_all(fb, [0x101, 0x102])
    assert ids(drain(peer)) == [0x101, 0x101, 0x101, 0x102]
    send_all(peer, [0x101, 0x102])
    assert ids(drain(fb)) == [0x101, 0x101, 0x101, 0x102]


def test_reorder_swaps_with_the_next_frame(make):
    fb, peer = make([Reorder(match=0x101)])
    send_all(fb, [0x101, 0x102, 0x103])
    assert ids(drain(peer)) == [0x102, 0x101, 0x103]


def test_reorder_after_two_frames_on_rx(make):
    fb, peer = make([Reorder(match=0x201, after=2, direction="rx")])
    send_all(peer, [0x201, 0x202, 0x203, 0x204])
    assert ids(drain(fb)) == [0x202, 0x203, 0x201, 0x204]


def test_corrupt_flips_bits_and_leaves_the_original_alone(make):
    fb, peer = make([Corrupt(match=0x101, bits=3)], seed=11)
    original = msg(0x101, bytes(8))
    fb.send(original)
    fb.send(msg(0x102, bytes(8)))
    (cid, data), (cid2, data2) = drain(peer)
    assert cid == 0x101 and len(data) == 8
    assert sum(bin(b).count("1") for b in data) == 3  # three distinct bits flipped
    assert (cid2, data2) == (0x102, bytes(8))
    assert bytes(original.data) == bytes(8)


def test_corrupt_length_truncates_or_pads(make):
    fb, peer = make([Corrupt(match=0x101, bits=0, length=2), Corrupt(match=0x102, bits=0, length=6)])
    send_all(fb, [0x101, 0x102], data=b"\x11\x22\x33\x44")
    assert drain(peer) == [(0x101, b"\x11\x22"), (0x102, b"\x11\x22\x33\x44\x00\x00")]


def test_a_corrupted_frame_is_a_protocol_error_not_a_crash(make):
    fb, peer = make([Corrupt(match=by_message("TendonStatus"), bits=0, length=5, direction="rx")])
    f = fp.encode("TendonStatus", 4, position_mm=1.0, velocity_mm_s=0.0, tension_n=3.0, counter=1)
    peer.send(msg(f.can_id, f.data))
    m = fb.recv(timeout=0)
    with pytest.raises(fp.ProtocolError, match="payload is 5 bytes, expected 8"):
        fp.decode(fp.Frame(m.arbitration_id, bytes(m.data)))


# ---------------------------------------------------------------------------------------------
# silence and bus-off


def test_silence_a_node_in_a_window(make):
    clock = Clock(0.5)
    fb, peer = make([Silence(node_id=3, start_s=1.0, end_s=2.0)], clock=clock)
    node3 = [0x083, 0x103, 0x203, 0x703, 0x783]
    others = [0x000, 0x104, 0x202]  # EStop is broadcast: never silenced
    for t, silenced in [(0.5, False), (1.0, True), (1.999, True), (2.0, False)]:
        clock.t = t
        send_all(fb, node3 + others)
        send_all(peer, node3 + others)
        want = others if silenced else node3 + others
        assert ids(drain(peer)) == want, t
        assert ids(drain(fb)) == want, t
    assert fb.stats["silenced"] == 2 * 2 * len(node3)


def test_bus_off_window(make):
    clock = Clock(0.0)
    fb, peer = make([BusOff(start_s=1.0, end_s=1.5)], clock=clock)
    fb.send(msg(0x101))
    assert ids(drain(peer)) == [0x101]
    assert fb.state == can.BusState.ACTIVE
    clock.t = 1.0
    assert fb.bus_off() and fb.state == can.BusState.ERROR
    with pytest.raises(can.CanOperationError, match="bus-off"):
        fb.send(msg(0x102))
    assert drain(peer) == []
    send_all(peer, [0x201, 0x202])
    assert fb.recv(timeout=0) is None  # the frames on the bus meanwhile are lost
    clock.t = 1.5
    assert not fb.bus_off()
    assert fb.recv(timeout=0) is None
    fb.send(msg(0x103))
    assert ids(drain(peer)) == [0x103]
    peer.send(msg(0x203))
    assert fb.recv(timeout=0).arbitration_id == 0x203
    assert fb.stats["bus_off"] == 3


def test_held_frames_falling_due_during_bus_off_are_lost(make):
    clock = Clock(0.0)
    fb, peer = make([Delay(match=0x101, seconds=0.2), BusOff(start_s=0.1, end_s=0.3)], clock=clock)
    fb.send(msg(0x101))
    clock.t = 0.25
    fb.pump()
    clock.t = 0.3
    fb.pump()
    assert drain(peer) == []
    assert fb.stats["lost_bus_off"] == 1


def test_filters_apply_after_the_faults(make):
    fb, peer = make([Duplicate(match=0x201)])
    fb.set_filters([{"can_id": 0x200, "can_mask": 0x780}])
    send_all(peer, [0x201, 0x701, 0x202])
    assert ids(drain(fb)) == [0x201, 0x201, 0x202]


# ---------------------------------------------------------------------------------------------
# determinism


def _mixed_run(make, seed):
    faults = [Drop(match=by_message("TendonStatus"), rate=0.3), Duplicate(rate=0.2, copies=1),
              Reorder(match=by_node(2), rate=0.2), Corrupt(match=0x102, rate=0.3, bits=2),
              Delay(match=0x701, rate=0.5, steps=3)]
    fb, peer = make(faults, seed=seed)
    stream = [0x101, 0x102, 0x201, 0x202, 0x701, 0x702] * 50
    out = []
    for i, cid in enumerate(stream):
        fb.send(msg(cid, bytes([i % 256, 0, 0, 0, 0, 0, 0, 0])))
        peer.send(msg(cid ^ 0x1, bytes([i % 256] * 8)))
        out.extend(("rx", *f) for f in drain(fb))
    out.extend(("tx", *f) for f in drain(peer))
    return out, [(e.direction, e.call, e.kind, e.can_id, e.fault) for e in fb.events]


def test_same_seed_same_frames_and_events(make):
    a = _mixed_run(make, seed=42)
    b = _mixed_run(make, seed=42)
    assert a == b
    kinds = {e[2] for e in a[1]}
    assert {"dropped", "duplicated", "reordered", "corrupted", "delayed", "released"} <= kinds


def test_other_seed_other_frames(make):
    assert _mixed_run(make, seed=1) != _mixed_run(make, seed=2)


# ---------------------------------------------------------------------------------------------
# fault descriptions


@pytest.mark.parametrize("build, msg_re", [
    (lambda: Drop(rate=1.5), "rate"),
    (lambda: Drop(start_s=2.0, end_s=1.0), "end_s"),
    (lambda: Drop(direction="up"), "direction"),
    (lambda: Delay(), "exactly one"),
    (lambda: Delay(steps=1, seconds=1.0), "exactly one"),
    (lambda: Delay(steps=0), "steps"),
    (lambda: Duplicate(copies=0), "copies"),
    (lambda: Reorder(after=0), "after"),
    (lambda: Corrupt(length=9), "length"),
    (lambda: Silence(node_id=0), "node_id"),
    (lambda: BusOff(direction="tx"), "direction"),
])
def test_bad_fault_descriptions(build, msg_re):
    with pytest.raises(ValueError, match=msg_re):
        build()


def test_a_time_window_needs_a_clock():
    inner = _virtual(f"faultbus-test-{os.getpid()}-{next(_chan)}")
    try:
        with pytest.raises(ValueError, match=r"faults\[1\] \(Silence\) uses time; FaultBus needs a clock"):
            FaultBus(inner, [Drop(), Silence(node_id=1, start_s=1.0)])
        with pytest.raises(ValueError, match="needs a clock"):
            FaultBus(inner, [Delay(seconds=0.1)])
    finally:
        inner.shutdown()


# ---------------------------------------------------------------------------------------------
# scenario files


SCENARIO = """\
description: node 1 drops out for 100 ms, node 3's status is flaky
seed: 7
faults:
  - {kind: silence, node: 1, start_s: 0.1, end_s: 0.2}
  - {kind: drop, message: TendonStatus, node: 3, rate: 0.5, direction: rx}
  - {kind: delay, id: 0x102, steps: 2}
  - {kind: delay, id: [0x182, 0x183], seconds: 0.01, start_s: 1.0}
  - {kind: duplicate, message: Heartbeat, copies: 2}
  - {kind: reorder, node: 2, after: 3}
  - {kind: corrupt, message: EStop, bits: 1, length: 2}
  - {kind: bus_off, start_s: 5.0, end_s: 5.5}
"""


def test_scenario_file_loads(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text(SCENARIO)
    sc = load_scenario(p)
    assert sc.seed == 7 and sc.path == str(p) and sc.description.startswith("node 1 drops out")
    kinds = [type(f).__name__ for f in sc.faults]
    assert kinds == ["Silence", "Drop", "Delay", "Delay", "Duplicate", "Reorder", "Corrupt", "BusOff"]
    sil, drop, d1, d2, dup, reo, cor, off = sc.faults
    assert (sil.node_id, sil.start_s, sil.end_s, sil.direction) == (1, 0.1, 0.2, "both")
    assert drop.rate == 0.5 and drop.direction == "rx"
    assert drop.match(0x203) and not drop.match(0x204) and not drop.match(0x703)
    assert d1.match == 0x102 and d1.steps == 2 and d1.seconds is None
    assert d2.match == frozenset({0x182, 0x183}) and d2.seconds == 0.01 and d2.end_s == math.inf
    assert dup.match(0x701) and dup.match(0x77F) and not dup.match(0x700) and dup.copies == 2
    assert reo.match(0x102) and reo.match(0x702) and not reo.match(0x103) and not reo.match(0x000)
    assert cor.match(0x000) and not cor.match(0x001) and cor.length == 2
    assert (off.start_s, off.end_s) == (5.0, 5.5)


def test_scenario_drives_a_bus_at_the_named_times(make, tmp_path):
    """silence node 1 in [0.1, 0.2) → its status frames are missing exactly then."""
    p = tmp_path / "dropout.yaml"
    p.write_text("seed: 1\nfaults:\n  - {kind: silence, node: 1, start_s: 0.1, end_s: 0.2, direction: rx}\n")
    sc = load_scenario(p)
    clock = Clock()
    ch = f"faultbus-test-{os.getpid()}-{next(_chan)}"
    fb = FaultBus.from_scenario(_virtual(ch), sc, clock=clock)
    peer = _virtual(ch)
    try:
        seen = []
        for tick in range(30):  # 10 ms ticks
            clock.t = tick * 0.01
            for node in (1, 2):
                f = fp.encode("TendonStatus", node, position_mm=0.0, velocity_mm_s=0.0, tension_n=1.0,
                              counter=tick)
                peer.send(msg(f.can_id, f.data))
            for m in drain(fb):
                d = fp.decode(fp.Frame(*m))
                seen.append((tick, d.node_id))
        node1_ticks = [t for t, n in seen if n == 1]
        assert node1_ticks == list(range(0, 10)) + list(range(20, 30))
        assert [t for t, n in seen if n == 2] == list(range(30))
    finally:
        fb.shutdown()
        peer.shutdown()


@pytest.mark.parametrize("text, error", [
    ("faults: []\nsede: 1\n", "s.yaml: (top level): unknown key 'sede'"),
    ("seed: -1\nfaults: []\n", "s.yaml: seed: must be in [0, "),
    ("seed: 1\n", "s.yaml: faults: missing required key"),
    ("faults: {kind: drop}\n", "s.yaml: faults: must be a list, got a mapping"),
    ("faults: [drop]\n", "s.yaml: faults[0]: must be a mapping, got string 'drop'"),
    ("faults: [{kind: dorp}]\n", "s.yaml: faults[0].kind: unknown fault kind 'dorp' (known: drop, delay"),
    ("faults: [{rate: 0.5}]\n", "s.yaml: faults[0].kind: missing required key"),
    ("faults: [{kind: drop}, {kind: drop, rate: 1.5}]\n", "s.yaml: faults[1].rate: must be in [0, 1], got 1.5"),
    ("faults: [{kind: drop, rate: yes}]\n", "s.yaml: faults[0].rate: must be a number, got boolean True"),
    ("faults: [{kind: drop, start_s: 2, end_s: 1}]\n", "s.yaml: faults[0].end_s: must be after start_s (2), got 1"),
    ("faults: [{kind: drop, direction: up}]\n", "s.yaml: faults[0].direction: must be one of tx, rx, both, got 'up'"),
    ("faults: [{kind: drop, message: TendonStatos}]\n",
     "s.yaml: faults[0].message: unknown DBC message 'TendonStatos' (known: EStop, "),
    ("faults: [{kind: drop, message: EStop, node: 3}]\n", "s.yaml: faults[0].node: EStop is a broadcast frame"),
    ("faults: [{kind: drop, id: 0x800}]\n", "s.yaml: faults[0].id: must be an 11-bit identifier in [0, 0x7FF], got 2048"),
    ("faults: [{kind: drop, id: [0x101, x]}]\n", "s.yaml: faults[0].id[1]: must be an 11-bit identifier"),
    ("faults: [{kind: drop, id: 0x101, message: Heartbeat}]\n", "s.yaml: faults[0].id: give either id or message/node"),
    ("faults: [{kind: drop, node: 128}]\n", "s.yaml: faults[0].node: must be in [1, 127], got 128"),
    ("faults: [{kind: delay}]\n", "s.yaml: faults[0].steps: give exactly one of steps and seconds"),
    ("faults: [{kind: delay, steps: 1, seconds: 0.1}]\n", "s.yaml: faults[0].steps: give exactly one"),
    ("faults: [{kind: delay, steps: 1.5}]\n", "s.yaml: faults[0].steps: must be an integer, got number 1.5"),
    ("faults: [{kind: delay, seconds: 0}]\n", "s.yaml: faults[0].seconds: must be in (0, 3600], got 0"),
    ("faults: [{kind: duplicate, copies: 0}]\n", "s.yaml: faults[0].copies: must be in [1, 100], got 0"),
    ("faults: [{kind: corrupt, length: 9}]\n", "s.yaml: faults[0].length: must be in [0, 8], got 9"),
    ("faults: [{kind: silence}]\n", "s.yaml: faults[0].node: missing required key"),
    ("faults: [{kind: silence, node: 2, rate: 0.5}]\n", "s.yaml: faults[0]: unknown key 'rate'"),
    ("faults: [{kind: bus_off, direction: tx}]\n", "s.yaml: faults[0]: unknown key 'direction'"),
    ("faults: [{kind: drop, steps: 2}]\n", "s.yaml: faults[0]: unknown key 'steps'"),
    ("faults: [\n", "s.yaml: line 2, column 1: not valid YAML"),
])
def test_bad_scenario_files(tmp_path, text, error):
    p = tmp_path / "s.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_scenario(p)
    assert str(e.value).startswith(str(p)) and error.split("s.yaml", 1)[1] in str(e.value), str(e.value)


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml: cannot read"):
        load_scenario(tmp_path / "nope.yaml")


def test_parse_scenario_from_data():
    sc = parse_scenario({"faults": [{"kind": "drop", "id": 0x101}]}, "inline")
    assert sc.seed == 0 and sc.faults == (Drop(match=0x101),)
    with pytest.raises(ConfigError, match="inline: faults: missing required key"):
        parse_scenario({}, "inline")


def test_the_documented_example_parses():
    import plc_ctrl.sim.faultbus as fb_mod

    block = fb_mod.__doc__.split('this effect"::', 1)[1].split("\n\n")[1]
    sc = parse_scenario(yaml.safe_load(textwrap.dedent(block)), "docstring")
    assert [type(f).__name__ for f in sc.faults] == ["Silence", "Drop", "Delay", "Corrupt", "BusOff"]
    assert sc.seed == 7 and sc.faults[0].end_s == 1.2
