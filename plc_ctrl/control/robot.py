"""The narrow handle the controller's parts get: the robot's command state and the operations
they share — never the Controller itself.

A goal's executor, a joint move (``moves.JointMover``), the lock's progress (``locking.py``) and
the tendons' watch (``tendon_watch.py``) each hold a ``Robot``. Through it they read what the
nodes measure (tension, tendon position, shaft angle and torque), what is known (the estimate,
the declared loads, the programmed tensions), and act on what the robot is commanded (the tendon
drivers, the shaft's command and torque cap) in the few ways the parts share: release or lock a
group, advance and commit a lock, adopt or doubt joints, journal the estimate, say an event,
enter a goal's phase, and latch a fault (the controller's machine does that: ``Robot`` only asks).

Writable by the parts: ``shaft_cmd_rad`` and ``shaft_torque_limit_nmm`` (per chain), the tendon
drivers (through their methods), the estimate (through ``doubt``, ``adopt``, ``commit_lock`` and
a move's dead reckoning). Everything else here the controller keeps current.
"""

from __future__ import annotations

import math
from typing import Any, Callable

from plc_ctrl.config import ChainConfig, RobotConfig, TendonGroupConfig

from .estimate import Estimate
from .goals.common import KEEP_LOAD, DeclaredLoad, apply_load, not_locked
from .planner import moves_hold_problem, programmed_hold_problem
from .states import UNLOCKED, JointModel, fire_group
from .tendons import TendonDriver, tension_tolerance_n


class Robot:
    def __init__(self, cfg: RobotConfig, nodes: dict[int, Any], estimate: Estimate, joints: dict[tuple[str, int], JointModel],
                 *, fault: Callable[[str], None], enter_phase: Callable[[str, str], None],
                 movers: Callable[[], list], top_state: Callable[[], str], plan_in_tick: bool = True,
                 journal_required: bool = False):
        self.cfg = cfg
        self.nodes = nodes  # node id → the supervisor's NodeMonitor (its last status, heartbeat)
        self.estimate = estimate
        self.joints = joints
        self._group_joints = {g.name: [joints[(c.name, j)] for j in g.joints] for c in cfg.chains for g in c.groups}
        self.tendons: dict[str, TendonDriver] = {
            g.name: TendonDriver(g, target_tension_n=g.locked_tension_n) for g in cfg.groups}
        self.shaft_cmd_rad: dict[str, float] = {}
        self.shaft_torque_limit_nmm: dict[str, float] = {}  # a screw drives the chain's shaft torque-limited
        self.last_shaft_sent: dict[str, float] = {}
        self.declared_load: dict[str, DeclaredLoad] = {}
        self.plan_in_tick = plan_in_tick  # False: a goal's IK or search comes from the dry run, never a tick
        self.holding = False  # after a fault every setpoint is HOLD at the measured state
        self.stop_requested = False
        self.stats: dict[str, int] = {}
        self.watch: Any = None  # tendon_watch.TendonWatch, set by the controller
        self.locking: Any = None  # locking.Locking, set by the controller
        self.fault = fault
        self._enter_phase = enter_phase
        self._movers = movers
        self._top_state = top_state
        self.now_s = 0.0
        self.events: list[dict[str, Any]] = []
        self.journal_required = journal_required
        self._journal_seq = 0
        self.journal_acked = 0
        self._journal_problem: str | None = None
        self.journal_out: list[tuple[int, dict[str, Any]]] = []

    # -- what is measured -------------------------------------------------------------------------
    @property
    def top_state(self) -> str:
        return self._top_state()

    def tension(self, g: TendonGroupConfig) -> float:
        return float(self.nodes[g.node_id].status.get("tension_n", 0.0))

    def tendon_position(self, g: TendonGroupConfig) -> float | None:
        pos = self.nodes[g.node_id].status.get("position_mm")
        return None if pos is None else float(pos)

    def shaft_angle(self, chain: ChainConfig) -> float:
        return float(self.nodes[chain.shaft.node_id].status.get("angle_rad", 0.0))

    def shaft_torque(self, chain: ChainConfig) -> float:
        """The torque the shaft node measures (N·mm, signed along +q)."""
        return float(self.nodes[chain.shaft.node_id].status.get("torque_nmm", 0.0))

    def geometry(self, chain: ChainConfig):
        from .lever import chain_geometry

        return chain_geometry(chain)

    # -- what is programmed -----------------------------------------------------------------------
    def programmed_tensions(self) -> dict[str, float]:
        """Group → the tension it is programmed to hold (0 for a slack group)."""
        return {n: (0.0 if d.slack else d.target_tension_n) for n, d in self.tendons.items()}

    def programmed_tensions_or_slack(self) -> dict[str, float | str]:
        return {n: ("slack" if d.slack else d.target_tension_n) for n, d in self.tendons.items()}

    def holding_groups(self, chain: ChainConfig) -> set[str]:
        """The chain's groups whose rings are meshed (any programmed tension; not slack)."""
        return {g.name for g in chain.groups if not self.tendons[g.name].slack}

    def apply_load(self, goal: Any) -> None:
        """A goal's declared load takes effect (the dry run applies the same rule)."""
        if getattr(goal, "load", KEEP_LOAD) is not KEEP_LOAD:
            apply_load(self.declared_load, goal)

    def movers(self) -> list:
        """The joint moves in progress (``moves.JointMover``; one per chain at most)."""
        return self._movers()

    def mover_on(self, chain: str):
        """The joint move in progress on this chain, if any."""
        return next((m for m in self.movers() if m.move.chain == chain), None)

    # -- what may not be done now -----------------------------------------------------------------
    def why_load_unchecked(self, chain: ChainConfig) -> str | None:
        """Why a declared load on the chain cannot be checked now (it needs every joint's angle)."""
        if chain.name not in self.declared_load:
            return None
        why = self.estimate.why_uncertain(chain.name, range(1, chain.n_joints + 1))
        return None if why is None else f"chain {chain.name!r}: the declared load cannot be checked: {why}"

    def why_not_locked(self, chain: ChainConfig, joints: list[int], what: str) -> str | None:
        """Why one of the chain's joints a step says something about is not locked, or None."""
        for j in joints:
            drv = self.tendons[chain.group_of_joint(j).name]
            why = not_locked(chain.name, j, drv.name, slack=drv.slack, what=what,
                             moving=self.joints[(chain.name, j)].state != "LOCKED")
            if why:
                return why
        return None

    def why_moves_refused(self, chain: ChainConfig, moves: list) -> str | None:
        """Why a plan may not run as programmed: every group but the moving one must hold."""
        return moves_hold_problem(chain, moves, self.programmed_tensions_or_slack())

    def why_group_not_holding(self, chain: ChainConfig, g: TendonGroupConfig) -> str | None:
        """Why a group does not count as locked while another joint of its chain moves (None: it holds)."""
        why = programmed_hold_problem(g, self.programmed_tensions_or_slack()[g.name])
        if why:
            return why
        t = self.tension(g)
        if t < g.lock_tension_min_n - 2.0 * tension_tolerance_n(self.tendons[g.name]):  # (a lock settles within 1 %)
            return f"group {g.name!r} is not locked (tension {t:.1f} N < {g.lock_tension_min_n:g} N)"
        if self.watch.overloaded(g):
            # a tipping ring may be lifted clear of its teeth: releasing another joint would
            # leave two free and the shaft would turn the wrong one
            return f"group {g.name!r} has a ring tipping under a load (tension {t:.1f} N)"
        return None

    # -- acts ---------------------------------------------------------------------------------------
    def release_group(self, chain: ChainConfig, g: TendonGroupConfig, now_s: float) -> None:
        self.watch.restart(g)
        self.tendons[g.name].start_release(now_s, self.tendon_position(g))
        # (a slack group's joints are free already)
        fire_group(self._group_joints[g.name], "release", only_from=("LOCKED",))

    def lock_group(self, chain: ChainConfig, g: TendonGroupConfig, now_s: float) -> None:
        self.watch.restart(g)
        self.tendons[g.name].start_lock(now_s, self.tension(g))
        fire_group(self._group_joints[g.name], "lock", only_from=UNLOCKED)

    def advance_lock(self, chain: ChainConfig, g: TendonGroupConfig, now_s: float, since_s: float) -> str:
        """One tick of a lock begun at ``since_s`` (``locking.Locking``): one of ``locking.PENDING``,
        "locked", or a reason to fault."""
        return self.locking.advance(chain, g, now_s, since_s)

    def commit_lock(self, chain: ChainConfig, g: TendonGroupConfig, now_s: float) -> dict[int, int]:
        """The group's joints are locked: their estimates snap to a tooth, and the step is committed."""
        self.watch.verified.add(g.name)
        teeth: dict[int, int] = {}
        for j in g.joints:
            teeth[j] = self.estimate.snap(chain.name, j)
            self.estimate.in_motion.discard((chain.name, j))
        joints = self._group_joints[g.name]
        fire_group(joints, "lock", only_from=UNLOCKED)
        fire_group(joints, "locked", only_from=("LOCKING",))
        self.event("joint_locked", chain=chain.name, joints=list(g.joints), group=g.name, state="LOCKED",
                   teeth=teeth, tension_n=round(self.tension(g), 2))
        self.journal("committed")
        self.event("committed", q_deg=self.estimate.q_deg())
        return teeth

    def adopt(self, chain: str, q_rad: dict[int, float], by: str, now_s: float) -> None:
        """Joints are known again, at these angles (someone looked, or a measured tip located them)."""
        for j, q in sorted(q_rad.items()):
            self.estimate.trust(chain, j, q)
            self.estimate.in_motion.discard((chain, j))
        self.event("joint_known", chain=chain, joints=sorted(q_rad), by=by,
                   q_deg=[round(math.degrees(q_rad[j]) % 360.0, 6) for j in sorted(q_rad)])
        self.journal(by)

    def doubt(self, chain: str, joints, reason: str, now_s: float) -> list[int]:
        """Make joints uncertain, say so, and journal it."""
        newly = self.estimate.doubt(chain, joints, reason, now_s)
        if newly:
            self.event("joint_uncertain", level="warning", chain=chain, joints=newly, reason=reason)
            self.journal("uncertain")
        return newly

    def enter_phase(self, kind: str, phase: str) -> None:
        self._enter_phase(kind, phase)

    def event(self, event: str, level: str = "info", **fields: Any) -> None:
        self.events.append({"t": round(self.now_s, 6), "event": event, "level": level, **fields})

    # -- the journal ----------------------------------------------------------------------------------
    def journal(self, why: str) -> int:
        """Queue a journal record of the estimate now; its sequence number."""
        self._journal_seq += 1
        body = self.estimate.journal_body(round(self.now_s, 6))
        body["why"] = why
        self.journal_out.append((self._journal_seq, body))
        return self._journal_seq

    def ack_journal(self, durable_seq: int, problem: str | None) -> None:
        self.journal_acked = max(self.journal_acked, durable_seq)
        self._journal_problem = problem

    def journal_durable(self, seq: int) -> bool:
        return not self.journal_required or self.journal_acked >= seq

    def journal_problem(self) -> str | None:
        return self._journal_problem
