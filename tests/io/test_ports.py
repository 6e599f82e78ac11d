"""Every shipped port keeps the written port contract (plc_ctrl/io/ports.py)."""

from __future__ import annotations

import can

from firmware_protocol import Frame
from plc_ctrl.io.bus import BusPort, new_virtual_channel, open_bus
from plc_ctrl.io.exchange import ExchangePort
from plc_ctrl.io.ports import Port


def test_the_bus_port_and_the_exchange_port_are_ports_and_a_stranger_is_not():
    channel = new_virtual_channel("ports")
    port = BusPort(open_bus("virtual", channel))
    try:
        assert isinstance(port, Port) and isinstance(ExchangePort(), Port)
        assert not isinstance(object(), Port)
    finally:
        port.close()


def test_a_bus_port_moves_frames_and_counts_what_it_dropped():
    channel = new_virtual_channel("ports")
    a, b = BusPort(open_bus("virtual", channel)), BusPort(open_bus("virtual", channel))
    try:
        a.send([Frame(0x101, b"\x01\x02"), Frame(0x102, b"")])
        a.bus.send(can.Message(arbitration_id=0x7, is_error_frame=True))
        got = b.recv_all()
        assert [(f.can_id, f.data) for f in got] == [(0x101, b"\x01\x02"), (0x102, b"")]
        assert (a.tx_frames, b.rx_frames, b.rx_ignored) == (2, 2, 1)
        assert b.recv_all() == []
    finally:
        a.close()
        b.close()
