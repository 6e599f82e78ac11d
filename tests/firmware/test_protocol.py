"""The codec on plc.dbc: garbage never crashes it, values round-trip within one LSB, ids are
ordered by priority, and the Identify/Param additions hold their contract."""

from __future__ import annotations

import math

import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import firmware_protocol as fp

DB = cantools.database.load_file(str(fp.DBC_PATH), strict=True)
MESSAGES = {m.name: m for m in DB.messages}
BASE_IDS = sorted(m.frame_id for m in DB.messages)
NODE_ADDRESSED = [n for n in fp.message_names() if not fp.is_broadcast(n)]


def _known_ids() -> set[int]:
    known = set(fp.BROADCAST_IDS)
    for name in NODE_ADDRESSED:
        known |= {fp.base_id(name) | n for n in range(1, fp.NODE_ID_MASK + 1)}
    return known


KNOWN_IDS = _known_ids()


# ---------------------------------------------------------------------------------------------
# garbage in: a Decoded or a ProtocolError, never anything else


@pytest.mark.slow
@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(base=st.sampled_from(BASE_IDS), node=st.integers(0, fp.NODE_ID_MASK),
       data=st.binary(min_size=0, max_size=64))
def test_random_bytes_on_every_base_and_node_decode_or_fail_cleanly(base, node, data):
    frame = fp.Frame(base | node, data)
    try:
        d = fp.decode(frame)
    except fp.ProtocolError:
        return
    assert isinstance(d, fp.Decoded)
    msg = DB.get_message_by_frame_id(base)
    assert d.name == msg.name
    assert len(data) == msg.length
    assert d.node_id == (0 if fp.is_broadcast(msg.name) else node)
    assert set(d.signals) == {s.name for s in msg.signals}
    for s in msg.signals:
        v = d.signals[s.name]
        assert isinstance(v, (int, float)) and math.isfinite(v)


@pytest.mark.slow
@settings(max_examples=1500, deadline=None)
@given(can_id=st.integers(-(2**31), 2**31), data=st.binary(min_size=0, max_size=16))
def test_any_id_decodes_or_fails_cleanly(can_id, data):
    try:
        d = fp.decode(fp.Frame(can_id, data))
    except fp.ProtocolError:
        assert can_id not in KNOWN_IDS or len(data) != MESSAGES[fp.split_id(can_id)[0]].length
        return
    assert can_id in KNOWN_IDS
    assert isinstance(d, fp.Decoded)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(fp.message_names()), node=st.integers(1, fp.NODE_ID_MASK), data=st.data())
def test_right_length_always_decodes(name, node, data):
    msg = MESSAGES[name]
    payload = data.draw(st.binary(min_size=msg.length, max_size=msg.length))
    d = fp.decode(fp.Frame(fp.frame_id(name, 0 if fp.is_broadcast(name) else node), payload))
    assert d.name == name


def test_unknown_ids_raise_protocol_error():
    unknown = [i for i in range(0x800) if i not in KNOWN_IDS]
    # the reserved blocks, node id 0 of every node-addressed message, and EStop's block but 0x000
    assert set(range(0x300, 0x600)) <= set(unknown)
    assert {fp.base_id(n) for n in NODE_ADDRESSED} <= set(unknown)
    assert set(range(0x001, 0x080)) <= set(unknown)
    for can_id in unknown:
        with pytest.raises(fp.ProtocolError, match="unknown frame id"):
            fp.decode(fp.Frame(can_id, bytes(8)))
    for can_id in (0x800, 0x7FFFFFFF, -1, 1 << 29 | 0x101):
        with pytest.raises(fp.ProtocolError, match="not an 11-bit identifier"):
            fp.decode(fp.Frame(can_id, bytes(8)))
    assert len(KNOWN_IDS) == 1 + 127 * len(NODE_ADDRESSED)


# ---------------------------------------------------------------------------------------------
# encode → decode within one LSB


def _signal_value(s) -> st.SearchStrategy:
    lo, hi = float(s.minimum), float(s.maximum)
    if s.scale == 1 and s.offset == 0:
        return st.integers(int(lo), int(hi))
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def _values_for(msg) -> st.SearchStrategy:
    return st.fixed_dictionaries({s.name: _signal_value(s) for s in msg.signals})


@pytest.mark.slow
@pytest.mark.parametrize("name", fp.message_names())
def test_round_trip_within_one_lsb(name):
    msg = MESSAGES[name]

    @settings(max_examples=200, deadline=None)
    @given(values=_values_for(msg), node=st.integers(1, fp.NODE_ID_MASK))
    def check(values, node):
        node_id = 0 if fp.is_broadcast(name) else node
        frame = fp.encode(name, node_id, **values)
        assert frame.can_id == fp.base_id(name) | node_id
        assert len(frame.data) == msg.length
        d = fp.decode(frame)
        assert (d.name, d.node_id) == (name, node_id)
        for s in msg.signals:
            assert abs(d.signals[s.name] - values[s.name]) <= s.scale, (s.name, values[s.name], d.signals[s.name])

    check()


@pytest.mark.parametrize("name", fp.message_names())
def test_round_trip_at_the_range_ends(name):
    msg = MESSAGES[name]
    for pick in (lambda s: s.minimum, lambda s: s.maximum):
        values = {s.name: pick(s) for s in msg.signals}
        d = fp.decode(fp.encode(name, 0 if fp.is_broadcast(name) else 127, **values))
        for s in msg.signals:
            assert abs(d.signals[s.name] - values[s.name]) <= s.scale


@pytest.mark.parametrize("name", fp.message_names())
def test_out_of_range_values_are_refused(name):
    msg = MESSAGES[name]
    s = msg.signals[0]
    values = {x.name: max(x.minimum, 0) for x in msg.signals}
    values[s.name] = s.maximum + 10 * s.scale
    with pytest.raises(fp.ProtocolError, match=f"cannot encode {name}"):
        fp.encode(name, 0 if fp.is_broadcast(name) else 1, **values)


def test_encode_refuses_bad_names_and_node_ids():
    with pytest.raises(fp.ProtocolError, match="unknown message"):
        fp.encode("Nope", 1)
    with pytest.raises(fp.ProtocolError, match="node id must be in"):
        fp.encode("Heartbeat", 128, state=0, fault_bits=0, protocol_major=1, protocol_minor=0, node_kind=1, counter=0)
    with pytest.raises(fp.ProtocolError, match="broadcast"):
        fp.encode("EStop", 3, reason=0)
    with pytest.raises(fp.ProtocolError):
        fp.encode("ParamRequest", 3, param_id=1, op=0)  # missing signals


# ---------------------------------------------------------------------------------------------
# id plan and the additions


def test_ids_are_ordered_by_priority():
    order = ["EStop", "NodeCommand", "TendonSetpoint", "ShaftSetpoint", "TendonStatus", "ShaftStatus",
             "ParamRequest", "ParamResponse", "Heartbeat", "Identify"]
    assert sorted(fp.message_names(), key=fp.base_id) == order
    assert [fp.base_id(n) for n in order] == [0x000, 0x080, 0x100, 0x180, 0x200, 0x280, 0x600, 0x680, 0x700, 0x780]
    assert fp.ESTOP_ID == 0 and fp.BROADCAST_IDS == frozenset({0})
    for n in order:
        assert fp.base_id(n) & fp.NODE_ID_MASK == 0
        assert fp.base_id(n) | fp.NODE_ID_MASK <= 0x7FF
    for prio, n in enumerate(order, start=1):
        assert f"Priority {prio} of 10" in MESSAGES[n].comment, n


def test_every_identifier_has_one_kind_of_transmitter():
    for m in DB.messages:
        host = "HOST" in m.senders
        assert host == (set(m.senders) == {"HOST"}), m.name  # never host and node on one id


# signals appended since 1.0, by message: (new DLC, [(name, start, length, signed, scale)])
APPENDED_SINCE_1_0 = {
    "TendonSetpoint": (8, [("tension_n", 48, 16, False, 0.01)]),  # 1.1: TENSION mode's target
    "ShaftSetpoint": (8, [("torque_limit_nmm", 48, 16, False, 1)]),  # 1.2: TORQUE_LIMITED mode's cap
}


def test_existing_layouts_are_unchanged():
    """The controller and simulator depend on these: frame ids, DLCs, signal bit layouts, scales
    as of protocol 1.0. A minor version may only append signals (and grow the DLC for them)."""
    want = {
        "EStop": (0x000, 1, [("reason", 0, 8, False, 1)]),
        "NodeCommand": (0x080, 1, [("command", 0, 8, False, 1)]),
        "TendonSetpoint": (0x100, 6, [("position_mm", 0, 32, True, 0.001), ("mode", 32, 8, False, 1),
                                      ("counter", 40, 8, False, 1)]),
        "ShaftSetpoint": (0x180, 6, [("angle_rad", 0, 32, True, 1e-5), ("mode", 32, 8, False, 1),
                                     ("counter", 40, 8, False, 1)]),
        "TendonStatus": (0x200, 8, [("position_mm", 0, 24, True, 0.001), ("velocity_mm_s", 24, 16, True, 0.01),
                                    ("tension_n", 40, 16, False, 0.01), ("counter", 56, 8, False, 1)]),
        "ShaftStatus": (0x280, 8, [("angle_rad", 0, 32, True, 1e-5), ("velocity_rad_s", 32, 12, True, 0.01),
                                   ("torque_nmm", 44, 12, True, 1), ("counter", 56, 8, False, 1)]),
        "Heartbeat": (0x700, 7, [("state", 0, 8, False, 1), ("fault_bits", 8, 16, False, 1),
                                 ("protocol_major", 24, 8, False, 1), ("protocol_minor", 32, 8, False, 1),
                                 ("node_kind", 40, 8, False, 1), ("counter", 48, 8, False, 1)]),
    }
    assert set(APPENDED_SINCE_1_0) <= set(want)
    for name, (fid, dlc, sigs) in want.items():
        m = MESSAGES[name]
        new_dlc, appended = APPENDED_SINCE_1_0.get(name, (dlc, []))
        assert (m.frame_id, m.length) == (fid, new_dlc), name
        layout = [(s.name, s.start, s.length, s.is_signed, s.scale) for s in m.signals]
        assert layout[:len(sigs)] == sigs, name  # the 1.0 signals did not move
        assert layout[len(sigs):] == appended, name
        old_bits = max(start + length for _, start, length, _, _ in sigs)
        assert all(start >= old_bits for _, start, _, _, _ in appended), name  # appended behind them
        assert old_bits <= 8 * dlc


def test_tendon_setpoint_tension_keeps_the_1_0_bytes_in_place():
    f = fp.encode("TendonSetpoint", 2, position_mm=-4.5, mode=fp.Mode.TENSION, counter=7, tension_n=42.42)
    assert f.can_id == 0x102 and len(f.data) == 8
    assert f.data[:4] == (-4500).to_bytes(4, "little", signed=True)
    assert f.data[4:6] == bytes([2, 7])
    assert f.data[6:8] == (4242).to_bytes(2, "little")
    d = fp.decode(f)
    assert d.signals["mode"] == fp.Mode.TENSION and d.signals["counter"] == 7
    assert d.signals["position_mm"] == pytest.approx(-4.5, abs=1e-9)
    assert d.signals["tension_n"] == pytest.approx(42.42, abs=1e-9)
    at_max = fp.decode(fp.encode("TendonSetpoint", 2, position_mm=0.0, mode=2, counter=0, tension_n=655.35))
    assert at_max.signals["tension_n"] == pytest.approx(655.35)
    for bad in (-0.01, 655.36):
        with pytest.raises(fp.ProtocolError, match="cannot encode TendonSetpoint for node 2"):
            fp.encode("TendonSetpoint", 2, position_mm=0.0, mode=2, counter=0, tension_n=bad)
    with pytest.raises(fp.ProtocolError, match="cannot encode TendonSetpoint"):
        fp.encode("TendonSetpoint", 2, position_mm=0.0, mode=1, counter=0)  # tension_n is not optional


def test_modes_and_version():
    assert fp.PROTOCOL_VERSION == (1, 2)
    assert DB.version == f"plc-ctrl {fp.PROTOCOL_VERSION[0]}.{fp.PROTOCOL_VERSION[1]}"
    assert {e.name: e.value for e in fp.Mode} == {"HOLD": 0, "POSITION": 1, "TENSION": 2, "TORQUE_LIMITED": 3}

    def choices(msg, sig):
        return {int(k): str(v) for k, v in MESSAGES[msg].get_signal_by_name(sig).choices.items()}

    assert choices("TendonSetpoint", "mode") == {0: "HOLD", 1: "POSITION", 2: "TENSION"}
    assert choices("ShaftSetpoint", "mode") == {0: "HOLD", 1: "POSITION", 3: "TORQUE_LIMITED"}  # TENSION: tendons


def test_identify_carries_version_kind_and_hash():
    h = fp.dbc_hash_u32()
    assert h == int(fp.dbc_hash(), 16) and 0 <= h < 2**32 and len(fp.dbc_hash()) == 8
    f = fp.encode("Identify", 9, protocol_major=fp.PROTOCOL_VERSION[0], protocol_minor=fp.PROTOCOL_VERSION[1],
                  node_kind=fp.NodeKind.SHAFT, dbc_hash=h, reason=fp.IdentifyReason.REQUEST)
    assert f.can_id == 0x789 and len(f.data) == 8
    assert f.data[3:7] == h.to_bytes(4, "little")
    d = fp.decode(f)
    assert d.signals == {"protocol_major": 1, "protocol_minor": 2, "node_kind": 2, "dbc_hash": h, "reason": 1}


def test_param_request_and_response():
    f = fp.encode("ParamRequest", 3, param_id=fp.ParamId.MAX_TENSION, op=fp.ParamOp.WRITE, seq=200, value=55.5)
    assert f.can_id == 0x603
    assert fp.decode(f).signals == {"param_id": 1, "op": 1, "seq": 200, "value": 55.5}
    r = fp.encode("ParamResponse", 3, param_id=fp.ParamId.WATCHDOG_TIMEOUT, status=fp.ParamStatus.DENIED, seq=200,
                  value=0.1)
    assert r.can_id == 0x683
    d = fp.decode(r)
    assert d.signals["status"] == fp.ParamStatus.DENIED and d.signals["value"] == pytest.approx(0.1, abs=1e-3)
    # the DBC's value tables and the Python enums agree
    for msg_name, sig, enum in [("ParamRequest", "param_id", fp.ParamId), ("ParamResponse", "param_id", fp.ParamId),
                                ("ParamRequest", "op", fp.ParamOp), ("ParamResponse", "status", fp.ParamStatus),
                                ("Identify", "reason", fp.IdentifyReason), ("Identify", "node_kind", fp.NodeKind),
                                ("NodeCommand", "command", fp.Command), ("Heartbeat", "state", fp.NodeState)]:
        choices = {int(k): str(v) for k, v in MESSAGES[msg_name].get_signal_by_name(sig).choices.items()}
        assert choices == {e.value: e.name for e in enum}, (msg_name, sig)
    assert {p for _, p in fp.PARAM_UNITS} == set(fp.ParamId)


def test_check_protocol_version():
    fp.check_protocol_version(4, fp.PROTOCOL_VERSION[0], fp.PROTOCOL_VERSION[1] + 3)  # another minor is fine
    with pytest.raises(fp.ProtocolError, match=r"node 4 speaks protocol 2\.0, the host speaks 1\.2: major versions differ"):
        fp.check_protocol_version(4, 2, 0)


def test_dbc_hash_ignores_line_endings(tmp_path):
    text = fp.DBC_PATH.read_bytes()
    assert b"\r" not in text
    crlf = tmp_path / "plc.dbc"
    crlf.write_bytes(text.replace(b"\n", b"\r\n"))
    assert fp._dbc_text_normalised(crlf) == text
    changed = tmp_path / "changed.dbc"
    changed.write_bytes(text.replace(b"Heartbeat", b"Heartbeet", 1))
    assert fp._dbc_text_normalised(changed) != text
