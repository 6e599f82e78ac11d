"""A setpoint (or a simulated status) sent again from memory is the frame encode makes; a clamped
setpoint is never reused; a remembered decode is the decode."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_protocol import DecodeMemo, Frame, Mode, ProtocolError, decode, encode
from plc_ctrl.config import load_config
from plc_ctrl.control import safety
from plc_ctrl.control.setpoint_frames import SetpointFrames, counter_byte
from plc_ctrl.shell.session import Session, SessionOptions

from tests.conftest import config_path


def test_the_counter_is_one_whole_byte_of_both_setpoints():
    assert counter_byte("TendonSetpoint") is not None and counter_byte("ShaftSetpoint") is not None


@settings(max_examples=200, deadline=None)
@given(position=st.floats(-5, 50), mode=st.sampled_from(list(Mode)), tension=st.floats(0, 600),
       angle=st.floats(-1000, 1000), cap=st.integers(0, 2047), first=st.integers(0, 255), later=st.integers(0, 255))
def test_a_frame_from_memory_is_the_encoded_frame(position, mode, tension, angle, cap, first, later):
    frames = SetpointFrames()
    tendon = dict(position_mm=round(position, 3), mode=int(mode), tension_n=round(tension, 2))
    shaft = dict(angle_rad=round(angle, 5), mode=int(mode), torque_limit_nmm=cap)
    frames.remember(3, ("t",), encode("TendonSetpoint", 3, counter=first, **tendon))
    frames.remember(9, ("s",), encode("ShaftSetpoint", 9, counter=first, **shaft))
    assert frames.again(3, ("t",), later) == encode("TendonSetpoint", 3, counter=later, **tendon)
    assert frames.again(9, ("s",), later) == encode("ShaftSetpoint", 9, counter=later, **shaft)
    assert frames.again(3, ("other",), later) is None and frames.again(4, ("t",), later) is None


def test_a_clamped_setpoint_is_counted_and_said_every_tick_it_is_sent():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    session = Session(cfg, SessionOptions())
    c, k = session.controller, 0
    while c.state != "IDLE":
        session.tick(k * cfg.period_s)
        k += 1
    g = cfg.chain("arm").groups[2]
    c.robot.tendons[g.name].hold(safety.max_tendon_position_mm(g) + 0.02)  # (within the tracking tolerance)
    sent, events = [], []
    session._handle_events = lambda evs: events.extend(e for e in evs if e["event"] == "setpoint_clamped")
    for _ in range(5):
        out = session.tick(k * cfg.period_s)
        k += 1
        sent += [f for f in out if f.can_id == encode("TendonSetpoint", g.node_id, position_mm=0.0, mode=0, counter=0,
                                                      tension_n=0.0).can_id]
    session.close()
    assert c.state == "IDLE"
    assert c.stats["clamped_setpoints"] == 5 and len(events) == 5
    want = round(safety.max_tendon_position_mm(g), 3)
    counters = [f.data[5] for f in sent]
    assert sent == [encode("TendonSetpoint", g.node_id, position_mm=want, mode=int(Mode.POSITION), counter=n,
                           tension_n=0.0) for n in counters]
    assert counters == [(counters[0] + i) & 0xFF for i in range(5)]


@settings(max_examples=200, deadline=None)
@given(position=st.floats(-8000, 8000), velocity=st.floats(-300, 300), tension=st.floats(0, 600),
       angle=st.floats(-1000, 1000), torque=st.integers(-2048, 2047), first=st.integers(0, 255),
       later=st.integers(0, 255))
def test_a_status_frame_from_memory_is_the_encoded_frame(position, velocity, tension, angle, torque, first, later):
    frames = SetpointFrames()
    tendon = dict(position_mm=round(position, 3), velocity_mm_s=round(velocity, 2), tension_n=round(tension, 2))
    shaft = dict(angle_rad=round(angle, 5), velocity_rad_s=round(velocity / 20, 2), torque_nmm=torque)
    frames.remember(3, ("t",), encode("TendonStatus", 3, counter=first, **tendon))
    frames.remember(9, ("s",), encode("ShaftStatus", 9, counter=first, **shaft))
    assert frames.again(3, ("t",), later) == encode("TendonStatus", 3, counter=later, **tendon)
    assert frames.again(9, ("s",), later) == encode("ShaftStatus", 9, counter=later, **shaft)


def test_a_remembered_decode_is_the_decode_and_a_bad_frame_is_refused_every_time():
    memo = DecodeMemo(kept=3)
    frames = [encode("TendonStatus", 3, position_mm=1.5, velocity_mm_s=0.0, tension_n=20.0, counter=c) for c in range(5)]
    for f in frames + frames:
        assert memo(f) == decode(f)
    assert memo(frames[4]) is memo(frames[4])  # shared, not decoded again
    assert len(memo._seen) <= 3  # bounded
    bad = Frame(frames[0].can_id, frames[0].data[:3])
    for _ in range(2):
        with pytest.raises(ProtocolError):
            memo(bad)
    assert (bad.can_id, bad.data) not in memo._seen
