"""A setpoint sent again from memory is the frame encode makes; a clamped one is never reused."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_protocol import Mode, encode
from plc_ctrl.config import load_config
from plc_ctrl.control import safety
from plc_ctrl.control.setpoint_frames import SetpointFrames, counter_byte
from plc_ctrl.runtime import Session, SessionOptions

from .conftest import config_path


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
    c.tendons[g.name].hold(safety.max_tendon_position_mm(g) + 0.02)  # (within the tracking tolerance)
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
