"""The safety invariants of docs/architecture.md, asserted on every tick of a lockstep run.

``InvariantChecker(cfg)`` is a tick hook of the shell's lockstep ``Session`` (``session.hooks.append(checker)``;
it reads only ``session.cfg``, ``.controller`` and ``.sim``, so it needs no import of the shell): it reads
what the host commanded this tick, the controller's estimate and the simulator's plant, and
raises ``AssertionError`` naming the time and the joint or group when an invariant breaks. The
integration tests run it on every tick; ``tools/soak.py`` runs it for a million.
"""

from __future__ import annotations

import math
from typing import Any

from firmware_protocol import Mode, ProtocolError, decode
from plc_ctrl.config import RobotConfig


class InvariantChecker:
    """The safety invariants (docs/architecture.md), asserted on every tick of a lockstep run (a tick hook)."""

    def __init__(self, cfg: RobotConfig):
        self.cfg = cfg
        self.ticks = 0
        self.shaft_moves = 0
        self.tendon_setpoints = 0
        self.max_commanded_tension_n = 0.0
        self.known_checks = 0
        self._groups = {g.node_id: g for g in cfg.groups}
        self._last_shaft: dict[int, float] = {}
        self._last_free_s: dict[str, float] = {}
        self._free_since_s: dict[tuple[str, int], float] = {}  # when each joint the plant has free came free
        self.opened_by_load = 0  # shaft setpoints sent before the host could see a load open a held ring

    def _opened_just_now(self, chain: str, joints: list[int], now_s: float, latency_s: float) -> bool:
        """Every free joint but the longest-free one came free within the host's latency."""
        since = sorted(self._free_since_s[(chain, j)] for j in joints)
        return all(now_s - t <= latency_s + 1e-9 for t in since[1:])

    def __call__(self, session: Any, now_s: float, frames_out) -> None:
        self.ticks += 1
        sim = session.sim
        # 1. a chain's shaft turns only while exactly one of its joints is free: checked on what the
        # host commands (a load can back-drive the motor, a ring camming onto a tooth can wind the
        # shaft: that is the plant's doing). A POSITION setpoint that moves the shaft needs the
        # plant to have exactly one free joint on that chain, of a single-joint group.
        free = {st.chain: st.free_joints for st in sim.last_steps}
        for name, joints in free.items():
            if joints:
                self._last_free_s[name] = now_s
        self._free_since_s = {(name, j): self._free_since_s.get((name, j), now_s)
                              for name, joints in free.items() for j in joints}
        # how soon the host can see a ring open: two status samples of its tendon, and the ticks
        # they take to arrive and act on
        latency_s = 2.0 / self.cfg.bus.status_rate_hz + 3.0 * self.cfg.period_s
        shafts = {c.shaft.node_id: c for c in self.cfg.chains}
        c = session.controller
        for f in frames_out:
            try:
                m = decode(f)
            except ProtocolError:
                continue
            if m.name != "ShaftSetpoint" or m.node_id not in shafts:
                continue
            angle, last = m.signals["angle_rad"], self._last_shaft.get(m.node_id)
            self._last_shaft[m.node_id] = angle
            if m.signals["mode"] not in (Mode.POSITION, Mode.TORQUE_LIMITED) or last is None or abs(angle - last) < 1e-9:
                continue
            chain = shafts[m.node_id]
            self.shaft_moves += 1
            if not free[chain.name] and c.robot.locking.seating(chain.name):
                # a ring being seated drops into its gap between two status samples: the host stops
                # the (slowed) shaft once it sees it, within the detection latency
                assert now_s - self._last_free_s.get(chain.name, -1.0) <= latency_s + 1e-9, (
                    f"t={now_s}: chain {chain.name} seat turn went on long after its ring meshed")
                continue
            if len(free[chain.name]) > 1 and self._opened_just_now(chain.name, free[chain.name], now_s, latency_s):
                self.opened_by_load += 1  # a load opened a held ring: the host holds once it can see it
                continue
            assert len(free[chain.name]) == 1, f"t={now_s}: chain {chain.name} shaft commanded with free {free[chain.name]}"
            assert not chain.group_of_joint(free[chain.name][0]).is_multi_joint
        # 2. no commanded tension beyond the configured maximum
        for f in frames_out:
            try:
                m = decode(f)
            except ProtocolError:
                continue
            if m.name == "TendonSetpoint":
                g = self._groups[m.node_id]
                position = m.signals["position_mm"]
                if m.signals["mode"] == Mode.TENSION:  # a tension target, and a limit no further than max tension
                    tension = m.signals["tension_n"]
                    limit = g.slack_position_mm + g.max_tension_n / g.stiffness_n_per_mm
                    assert position <= limit + 1e-6, f"t={now_s}: {g.name} TENSION limit {position} mm > {limit} mm"
                else:
                    tension = max(0.0, g.stiffness_n_per_mm * (position - g.slack_position_mm))
                self.tendon_setpoints += 1
                self.max_commanded_tension_n = max(self.max_commanded_tension_n, tension)
                assert tension <= g.max_tension_n + 1e-6, f"t={now_s}: {g.name} commanded {tension} N"
        # 3. the estimate of a locked joint is a tooth index
        c = session.controller
        for (chain, j), jm in c.joints.items():
            if jm.state == "LOCKED":
                step = session.cfg.chain(chain).tooth_rad
                k = c.q_rad[chain][j - 1] / step
                assert abs(k - round(k)) < 1e-9, f"t={now_s}: locked {chain} joint {j} estimate off tooth"
        # 8. a joint not listed as uncertain equals the robot's angle: checked for every locked,
        # known joint whose ring the simulator has meshed (a ring lifted right now is in flux; the
        # host sees it two status samples later, and it is compared again once it reseats)
        for name, chain_sim in sim.chains.items():
            for j in range(1, chain_sim.cfg.n_joints + 1):
                jm = c.joints[(name, j)]
                if jm.state != "LOCKED" or not c.estimate.known(name, j) or not chain_sim.engaged[j - 1]:
                    continue
                if (name, j) in c.estimate.in_motion:
                    continue
                d = (c.q_rad[name][j - 1] - chain_sim.q_rad[j - 1] + math.pi) % (2 * math.pi) - math.pi
                self.known_checks += 1
                # a ring the shaft's torque holds up its flanks is off its tooth centre but on its
                # tooth (elastic: it drops back when the torque goes); its tooth is what is claimed
                half = 0.5 * session.cfg.chain(name).tooth_rad
                on_flank = chain_sim.flank_lift_mm[j - 1] > 0.0 and abs(d) < half
                assert on_flank or abs(d) < 1e-6, (f"t={now_s}: {name} joint {j} known at "
                                       f"{math.degrees(c.q_rad[name][j - 1]):.3f}°, robot at "
                                       f"{math.degrees(chain_sim.q_rad[j - 1]):.3f}°")
