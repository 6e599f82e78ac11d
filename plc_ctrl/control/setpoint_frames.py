"""The setpoint frames of a tick — one per node, invariant 1 checked first — encoded once per
change of value, not once per tick (and the simulated nodes' status frames the same way).

``SetpointStream.frames`` streams every node's setpoint: each tendon group's commanded position,
mode and tension (HOLD for every one while the robot holds after a fault), each shaft's command in
HOLD unless a joint of its chain is rotating (POSITION, or TORQUE_LIMITED under a screw's cap).
A shaft commanded to turn while not exactly one single-joint group of its chain is free and
rotating is a fault (invariant 1), and every frame of that tick is HOLD.

Every tick the controller sends each node a setpoint whose rolling counter advances; most ticks
nothing else in it changes (a held tendon, a shaft in HOLD between status samples). The counter is
one whole byte of the payload (an 8-bit unsigned signal on a byte boundary: checked on import by
encoding, so a DBC where it is not turns this off), so a setpoint made from the same values as
the node's last one is that frame with the counter byte replaced — the bytes ``encode`` gives,
for a fraction of its cost.
"""

from __future__ import annotations

import functools
from typing import Any

from firmware_protocol import Frame, Mode, encode, new_frame, split_id
from plc_ctrl.config import ChainConfig, RobotConfig, TendonGroupConfig

from . import safety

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


class SetpointStream:
    """What the controller sends every tick it streams: one setpoint a node, in frame order."""

    def __init__(self, cfg: RobotConfig, robot: Any, chain_joints: dict[str, list]):
        self.cfg = cfg
        self.robot = robot
        self.chain_joints = chain_joints
        self.counter = 0
        self.cache = SetpointFrames()
        # per chain, in frame order: its tendon groups (config, node, driver) and its shaft's monitor
        self.lanes = [(c, [(g, g.node_id, robot.tendons[g.name]) for g in c.groups], robot.nodes[c.shaft.node_id])
                      for c in cfg.chains]

    def frames(self, top_state: str, now_s: float) -> list[Frame]:
        r = self.robot
        if top_state in ("CONNECTING", "CONFIGURING", "STOPPED"):
            return []
        if top_state == "ENABLING" and all(d.position_mm is None for d in r.tendons.values()):
            return []
        for d in r.tendons.values():
            if d.ramp is not None:
                d.sample(now_s)
        shaft_mode = [self.shaft_mode(c) for c in self.cfg.chains]
        for c, mode in zip(self.cfg.chains, shaft_mode):  # invariant 1 first, so every frame of the tick agrees on the mode
            shaft = r.shaft_cmd_rad.get(c.name)
            if (shaft is not None and mode in (Mode.POSITION, Mode.TORQUE_LIMITED)
                    and shaft != r.last_shaft_sent.get(c.name, shaft) and not safety.shaft_may_turn(c, r.joints)):
                r.fault(f"chain {c.name!r}: shaft commanded to turn while not exactly one single-joint "
                        f"group is free and rotating (invariant 1)")
                shaft_mode = [Mode.HOLD] * len(shaft_mode)
        out = []
        again = self.cache.again
        counter = self.counter
        self.counter = (counter + 1) & 0xFF
        holding = r.holding
        for (c, lanes, shaft_mon), mode in zip(self.lanes, shaft_mode):
            for g, node_id, drv in lanes:
                cmd = drv.position_mm
                if cmd is None:
                    continue
                tmode = Mode.HOLD if holding else drv.mode
                setpoint = (cmd, tmode, drv.tension_n if tmode == Mode.TENSION else 0.0)
                out.append(again(node_id, setpoint, counter) or self._tendon_frame(g, setpoint, counter))
            if mode == Mode.HOLD:  # the value only has to be near the motor (the node checks jumps)
                measured = shaft_mon.status.get("angle_rad")
                if measured is not None:
                    r.shaft_cmd_rad[c.name] = float(measured)
            shaft = r.shaft_cmd_rad.get(c.name)
            if shaft is None:
                continue
            r.last_shaft_sent[c.name] = shaft
            torque = float(round(r.shaft_torque_limit_nmm[c.name])) if mode == Mode.TORQUE_LIMITED else 0.0
            setpoint = (shaft, mode, torque)
            f = again(shaft_mon.node_id, setpoint, counter)
            if f is None:
                f = encode("ShaftSetpoint", shaft_mon.node_id, angle_rad=round(shaft, 5), mode=int(mode), counter=counter,
                           torque_limit_nmm=torque)
                self.cache.remember(shaft_mon.node_id, setpoint, f)
            out.append(f)
        return out

    def _tendon_frame(self, g: TendonGroupConfig, setpoint: tuple[float, Mode, float], counter: int) -> Frame:
        """A group's TendonSetpoint: (commanded position, mode, tension) within invariant 2."""
        cmd, mode, tension = setpoint
        safe = safety.clamp_tendon_position_mm(g, cmd)
        f = encode("TendonSetpoint", g.node_id, position_mm=round(safe, 3), mode=int(mode), counter=counter,
                   tension_n=round(tension, 2) if mode == Mode.TENSION else 0.0)
        if safe != cmd:  # counted and said every tick it is clamped: never sent again from memory
            self.robot.stats["clamped_setpoints"] += 1
            self.robot.event("setpoint_clamped", level="warning", group=g.name, asked_mm=cmd, sent_mm=safe)
        else:
            self.cache.remember(g.node_id, setpoint, f)
        return f

    def shaft_mode(self, chain: ChainConfig) -> Mode:
        """POSITION only while a joint of the chain is rotating; otherwise HOLD: the motor keeps
        where it is, so a relock camming its ring onto a tooth (which back-drives the motor) never
        leaves the motor fighting a stale target against locked joints."""
        r = self.robot
        if r.holding:
            return Mode.HOLD
        rotating = any(m.state == "ROTATING" for m in self.chain_joints[chain.name])  # type: ignore[attr-defined]
        if not rotating:
            return Mode.HOLD
        return Mode.TORQUE_LIMITED if chain.name in r.shaft_torque_limit_nmm else Mode.POSITION
