"""python-can at the edge: Frame ↔ can.Message, non-blocking drain, counted TX failures.

The core sees only ``Frame``s. A full TX queue (``No buffer space available``) is counted and
the rest of that tick's frames are dropped — a setpoint is stale by the next tick, so it is
never queued for later.
"""

from __future__ import annotations

import itertools
import os

import can

from firmware_protocol import Frame

from .ports import PortCounters

_virtual_ids = itertools.count()


def new_virtual_channel(prefix: str = "plc") -> str:
    """A virtual-bus channel name unique to this process, so parallel runs never cross-talk."""
    return f"{prefix}-{os.getpid()}-{next(_virtual_ids)}"


def open_bus(interface: str, channel: str, bitrate: int | None = None) -> can.BusABC:
    if interface == "virtual":
        # rx_queue_size 0 = unbounded: a full virtual queue would block send()
        return can.Bus(interface="virtual", channel=channel, receive_own_messages=False, rx_queue_size=0)
    kwargs = {"bitrate": bitrate} if bitrate and interface != "socketcan" else {}
    return can.Bus(interface=interface, channel=channel, **kwargs)


def to_message(f: Frame) -> can.Message:
    return can.Message(arbitration_id=f.can_id, data=f.data, is_extended_id=False)


def from_message(m: can.Message) -> Frame | None:
    if m.is_error_frame or m.is_remote_frame:
        return None
    # an extended id passes through as is: the codec refuses it as not 11-bit, and it is counted
    return Frame(int(m.arbitration_id) | (1 << 29 if m.is_extended_id else 0), bytes(m.data))


class BusPort(PortCounters):
    """A ``ports.Port`` over any python-can bus."""

    def __init__(self, bus: can.BusABC):
        super().__init__()
        self.bus = bus

    def send(self, frames: list[Frame]) -> None:
        for i, f in enumerate(frames):
            try:
                self.bus.send(to_message(f), timeout=0.0)
                self.tx_frames += 1
            except (can.CanOperationError, OSError):
                self.tx_failures += 1
                self.tx_dropped += len(frames) - i
                return

    def recv_all(self, limit: int = 10_000) -> list[Frame]:
        out = []
        for _ in range(limit):
            m = self.bus.recv(timeout=0.0)
            if m is None:
                break
            f = from_message(m)
            if f is None:
                self.rx_ignored += 1
                continue
            out.append(f)
        self.rx_frames += len(out)
        return out

    def close(self) -> None:
        self.bus.shutdown()
