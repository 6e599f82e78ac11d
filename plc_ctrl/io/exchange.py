"""Lockstep's bus: the host and the simulated nodes hand each other ``Frame``s in process.

python-can's virtual bus deep-copies every message into a locked queue per receiver; in lockstep
nothing else is on the bus, so the two ports here pass the (immutable) ``Frame``s themselves, in
the order they were sent — the same frames in the same order the virtual bus delivers. The
real-time daemon, hardware and a shared virtual channel keep python-can (``plc_ctrl.io.bus``).

A wrapper that works on ``can.Message``s (``FaultBus``, a test's duck-typed bus) wraps
``ExchangeBus``, a ``can.BusABC`` over one port, and the host reads it through ``BusPort`` as it
would a real bus.
"""

from __future__ import annotations

from typing import Any, Optional

import can

from firmware_protocol import Frame

from .bus import from_message, to_message
from .ports import PortCounters


class ExchangePort(PortCounters):
    """One end of an ``Exchange``: ``send``/``recv_all``/``close`` and the counters of a
    ``BusPort``. ``send`` never fails (the virtual bus's queue is unbounded too)."""

    def __init__(self) -> None:
        super().__init__()
        self.inbox: list[Frame] = []
        self.peer: ExchangePort = self

    def send(self, frames: list[Frame]) -> None:
        self.peer.inbox.extend(frames)
        self.tx_frames += len(frames)

    def recv_all(self, limit: int = 10_000) -> list[Frame]:
        inbox = self.inbox
        if len(inbox) <= limit:
            self.inbox = []
        else:
            inbox, self.inbox = inbox[:limit], inbox[limit:]
        self.rx_frames += len(inbox)
        return inbox

    def close(self) -> None:
        self.inbox = []


class Exchange:
    """Two ports wired back to back: what ``host`` sends, ``sim`` receives, and the other way."""

    def __init__(self) -> None:
        self.host = ExchangePort()
        self.sim = ExchangePort()
        self.host.peer, self.sim.peer = self.sim, self.host


class ExchangeBus(can.BusABC):
    """A ``can.BusABC`` over one exchange port, for wrappers that need a python-can bus."""

    def __init__(self, port: ExchangePort, channel: Any = "exchange", **kwargs: Any):
        self.port = port
        self.channel_info = f"exchange({channel})"
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        f = from_message(msg)
        if f is None:  # what a receiver does with an error or remote frame
            self.port.peer.rx_ignored += 1
            return
        self.port.peer.inbox.append(f)
        self.port.tx_frames += 1

    def _recv_internal(self, timeout: Optional[float]) -> tuple[Optional[can.Message], bool]:
        inbox = self.port.inbox
        if not inbox:
            return None, False
        self.port.rx_frames += 1
        return to_message(inbox.pop(0)), False

    def shutdown(self) -> None:
        super().shutdown()
        self.port.close()
