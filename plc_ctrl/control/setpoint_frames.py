"""The setpoint frames of a tick, encoded once per change of value, not once per tick (and the
simulated nodes' status frames the same way).

Every tick the controller sends each node a setpoint whose rolling counter advances; most ticks
nothing else in it changes (a held tendon, a shaft in HOLD between status samples). The counter is
one whole byte of the payload (an 8-bit unsigned signal on a byte boundary: checked on import by
encoding, so a DBC where it is not turns this off), so a setpoint made from the same values as
the node's last one is that frame with the counter byte replaced — the bytes ``encode`` gives,
for a fraction of its cost.
"""

from __future__ import annotations

import functools

from firmware_protocol import Frame, encode, split_id
from firmware_protocol import _new_frame as new_frame  # Frame(can_id, data), filled slot by slot: faster

_SAMPLES = {"TendonSetpoint": ({"position_mm": 4.5, "mode": 1, "tension_n": 12.5},
                               {"position_mm": -3.25, "mode": 2, "tension_n": 0.75}),
            "ShaftSetpoint": ({"angle_rad": -1.25, "mode": 1, "torque_limit_nmm": 0},
                              {"angle_rad": 3.5, "mode": 3, "torque_limit_nmm": 157}),
            # the simulated nodes' status frames repeat the same way while nothing moves
            "TendonStatus": ({"position_mm": 4.5, "velocity_mm_s": -1.25, "tension_n": 12.5},
                             {"position_mm": -3.25, "velocity_mm_s": 7.5, "tension_n": 0.75}),
            "ShaftStatus": ({"angle_rad": -1.25, "velocity_rad_s": 0.5, "torque_nmm": -7},
                            {"angle_rad": 3.5, "velocity_rad_s": -2.25, "torque_nmm": 157})}
_BYTE = [bytes((c,)) for c in range(256)]


@functools.cache
def counter_byte(name: str) -> int | None:
    """The payload byte of a ``name`` frame that is its counter and nothing else, whatever the
    other values; None when there is none."""
    found = set()
    for values in _SAMPLES[name]:
        payloads = [encode(name, 1, counter=c, **values).data for c in range(256)]
        differ = {i for p in payloads for i in range(len(p)) if p[i] != payloads[0][i]}
        if len(differ) != 1:
            return None
        i = differ.pop()
        if any(p[i] != c for c, p in enumerate(payloads)):
            return None
        found.add(i)
    return found.pop() if len(found) == 1 else None


class SetpointFrames:
    """Per node, its last setpoint frame, the values it was made from, its payload around the
    counter byte, and the frames made from them so far, by counter (a frame is immutable: a node
    held for longer than 256 ticks is sent the same 256 objects over and over)."""

    def __init__(self) -> None:
        self._last: dict[int, tuple[tuple, int, bytes, bytes, dict[int, Frame]]] = {}

    def again(self, node_id: int, values: tuple, counter: int) -> Frame | None:
        """The node's last setpoint with this counter, if it was made from these values."""
        last = self._last.get(node_id)
        if last is None or last[0] != values:
            return None
        made = last[4]
        frame = made.get(counter)
        if frame is None:
            frame = made[counter] = new_frame(last[1], last[2] + _BYTE[counter] + last[3])
        return frame

    def remember(self, node_id: int, values: tuple, frame: Frame) -> None:
        """``frame`` (a setpoint for ``node_id``) was made from ``values``."""
        byte = counter_byte(split_id(frame.can_id)[0])
        if byte is not None:
            self._last[node_id] = (values, frame.can_id, frame.data[:byte], frame.data[byte + 1:], {frame.data[byte]: frame})
