"""The simulated robot: firmware nodes speaking the real protocol, over a plant.

``SimRobot`` is what the bus sees in place of the hardware. Feed it the host's frames with
``receive`` and advance it with ``step(now_s)``, which returns the nodes' frames.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_protocol import ESTOP_ID, PROTOCOL_VERSION, DecodeMemo, Frame, ProtocolError
from plc_ctrl.config import RobotConfig
from plc_ctrl.control.safety import NODE_SPEED_MARGIN

from .faults import PlantFault, check_against
from .nodes import ShaftNode, SimNode, TendonNode
from .plant import PlantStep, SimChain

__all__ = ["SimRobot", "SimChain", "PlantStep", "PlantFault", "SimNode", "TendonNode", "ShaftNode"]


class SimRobot:
    def __init__(self, cfg: RobotConfig, q_rad: dict[str, np.ndarray] | None = None,
                 protocol_version: tuple[int, int] = PROTOCOL_VERSION):
        self.cfg = cfg
        self.nodes: dict[int, SimNode] = {}
        self.chains: dict[str, SimChain] = {}
        self.bad_frames = 0
        self.last_steps: list[PlantStep] = []
        self._last_s: float | None = None
        self.faults: list[PlantFault] = []
        self._spiked: set[int] = set()
        self._decode = DecodeMemo()  # a held node is sent the same 256 frames over and over
        common = dict(heartbeat_rate_hz=cfg.bus.heartbeat_rate_hz, status_rate_hz=cfg.bus.status_rate_hz,
                      watchdog_s=cfg.bus.node_watchdog_s, protocol_version=protocol_version)
        for c in cfg.chains:
            tendons = {}
            for g in c.groups:
                node = TendonNode(g.node_id, position_mm=g.locked_position_mm,
                                  max_speed_mm_s=NODE_SPEED_MARGIN * g.max_speed_mm_s, max_tension_n=g.max_tension_n,
                                  **common)
                tendons[g.name] = node
                self.nodes[g.node_id] = node
            shaft = ShaftNode(c.shaft.node_id, max_speed_rad_s=NODE_SPEED_MARGIN * c.shaft.max_speed_rad_s,
                              torque_limit_nmm=c.shaft.torque_limit_nmm, stall_time_s=c.shaft.stall_time_s, **common)
            self.nodes[c.shaft.node_id] = shaft
            q0 = None if q_rad is None else q_rad.get(c.name)
            self.chains[c.name] = SimChain(c, tendons, shaft, q0)

    def receive(self, frames: list[Frame], now_s: float) -> None:
        decode = self._decode
        for f in frames:
            try:
                msg = decode(f)
            except ProtocolError:
                self.bad_frames += 1  # firmware drops what it cannot parse
                continue
            if f.can_id == ESTOP_ID:
                for node in self.nodes.values():
                    node.on_frame(msg, now_s)
            elif msg.node_id in self.nodes:
                self.nodes[msg.node_id].on_frame(msg, now_s)

    def inject(self, fault: PlantFault, where: str = "fault") -> None:
        check_against(fault, self, where)
        self.faults.append(fault)

    def _apply_faults(self, now_s: float) -> None:
        for chain in self.chains.values():
            chain.jammed[:] = False
            chain.tooth_wear[:] = 1.0
        for node in self.nodes.values():
            if isinstance(node, TendonNode):
                node.stuck = False
            node.sensor_offset = {}
        for i, f in enumerate(self.faults):
            if not f.active(now_s):
                continue
            if f.kind == "tendon_snap":
                for chain in self.chains.values():
                    for gi, g in enumerate(chain.cfg.groups):
                        if g.name == f.group:
                            chain.snapped[gi] = True  # a broken tendon stays broken
            elif f.kind == "stuck_actuator":
                self.nodes[f.node].stuck = True  # type: ignore[union-attr, index]
            elif f.kind == "jammed_joint":
                self.chains[f.chain].jammed[f.joint - 1] = True  # type: ignore[index, operator]
            elif f.kind == "worn_teeth":
                chain = self.chains[f.chain]  # type: ignore[index]
                chain.tooth_wear[f.joint - 1] = min(chain.tooth_wear[f.joint - 1], f.value)  # type: ignore[operator]
            elif f.kind == "sensor_bias":
                node = self.nodes[f.node]  # type: ignore[index]
                node.sensor_offset[f.signal] = node.sensor_offset.get(f.signal, 0.0) + f.value  # type: ignore[index]
            elif f.kind == "hand_turn" and i not in self._spiked:
                self._spiked.add(i)
                self.chains[f.chain].turn_by_hand(f.joint, math.radians(f.value), now_s)  # type: ignore[index, arg-type]
            elif f.kind == "sensor_spike" and i not in self._spiked:
                node = self.nodes[f.node]  # type: ignore[index]
                if node.status_due(now_s):
                    node.sensor_offset[f.signal] = node.sensor_offset.get(f.signal, 0.0) + f.value  # type: ignore[index]
                    self._spiked.add(i)

    def step(self, now_s: float) -> list[Frame]:
        dt_s = 0.0 if self._last_s is None else now_s - self._last_s
        self._last_s = now_s
        if self.faults:
            self._apply_faults(now_s)
        self.last_steps = [chain.step(now_s, dt_s) for chain in self.chains.values()]
        out: list[Frame] = []
        for node_id in sorted(self.nodes):
            out.extend(self.nodes[node_id].tick(now_s))
        return out

    def q_deg(self) -> dict[str, list[float]]:
        return {name: chain.q_deg() for name, chain in self.chains.items()}
