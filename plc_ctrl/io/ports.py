"""The port contract: what the shell's loop needs of a bus, written once.

A port moves the core's ``Frame``s — never ``can.Message``s — and never blocks: ``recv_all``
drains what has arrived (at most ``limit`` frames), ``send`` hands a tick's frames on and counts
what it could not (a setpoint is stale by the next tick, so nothing is queued for later),
``close`` lets go of the bus. It keeps the counters the session's summary reads. Two ports ship:
``bus.BusPort`` (any python-can bus: socketcan, virtual, plc_unix, a fault-injecting wrapper)
and ``exchange.ExchangePort`` (the in-process lockstep exchange). As python-can's ``BusABC``
asks three methods of a backend, a new port implements these three and the counters.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from firmware_protocol import Frame


@runtime_checkable
class Port(Protocol):
    tx_frames: int  # frames sent
    tx_failures: int  # sends that failed (a full queue, a bus gone)
    tx_dropped: int  # frames not sent because a send before them in the same tick failed
    rx_frames: int  # frames read
    rx_ignored: int  # error and remote frames read and dropped

    def send(self, frames: list[Frame]) -> None: ...

    def recv_all(self, limit: int = 10_000) -> list[Frame]: ...

    def close(self) -> None: ...


class PortCounters:
    """The counters of ``Port``, at zero."""

    def __init__(self) -> None:
        self.tx_frames = 0
        self.tx_failures = 0
        self.tx_dropped = 0
        self.rx_frames = 0
        self.rx_ignored = 0
