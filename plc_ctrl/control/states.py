"""The two state machines the controller runs (transitions), defined once for the core and for
``plc diagram``.

Robot level — a ``HierarchicalMachine``: CONNECTING (heartbeats, Identify) → CONFIGURING
(limits written and read back) → ENABLING → PREPARING (every tendon locked) → IDLE ⇄ EXECUTING →
STOPPING → STOPPED; any state → FAULT (latched); FAULT → CONNECTING only by an explicit clear.
EXECUTING holds the running goal as a child state, one per goal kind, and a joint move's phases
as grandchildren: ``EXECUTING_RECONFIGURE_RELEASE``, ``…_ROTATE``, ``…_LOCK``, ``…_VERIFY``
(transitions' default separator ``_``). The controller fires one only when the robot changes
phase, never on a quiet tick.

Joint level — one synchronous ``Machine`` over every joint model: LOCKED → LOOSENING → FREE →
ROTATING → LOCKING → LOCKED. A tendon group frees and locks all its joints together, so the
controller triggers every joint of the group (``fire_group``).

transitions defines both machines (and draws them); the models' trigger methods look the
transition up in a table built from the same definitions (``use_trigger_table``): a
HierarchicalMachine trigger costs ~100 µs, a table lookup about one.
"""

from __future__ import annotations

import functools
from typing import Any

from transitions import Machine
from transitions.extensions import HierarchicalMachine

from .goals.registry import goal_states
from .recent import Recent

JOINT_STATES = ["LOCKED", "LOOSENING", "FREE", "ROTATING", "LOCKING"]
UNLOCKED = ("LOOSENING", "FREE", "ROTATING")  # the states a lock starts from

# The state histories keep a recent window: a daemon runs for weeks (the soak enters ~14 000 robot
# states per 10^6 ticks). A joint move is 5 joint states, a goal ~5 robot states: these hold ~200
# moves of one joint and ~2000 goals, where a shipped task enters at most 75 robot states and 51
# of one joint, and a test 185 and 115 — a one-shot run still reports its whole history.
ROBOT_HISTORY_KEPT = 10_000
JOINT_HISTORY_KEPT = 1_000

JOINT_TRANSITIONS = [
    {"trigger": "release", "source": "LOCKED", "dest": "LOOSENING"},
    {"trigger": "freed", "source": "LOOSENING", "dest": "FREE"},
    {"trigger": "rotate", "source": "FREE", "dest": "ROTATING"},
    {"trigger": "lock", "source": list(UNLOCKED), "dest": "LOCKING"},
    {"trigger": "locked", "source": "LOCKING", "dest": "LOCKED"},
    # a ring relocked tooth on tooth is pressed, not meshed: the shaft turns it into a gap
    {"trigger": "seat", "source": "LOCKING", "dest": "ROTATING"},
    # start-up: a joint found slack (or left half-way by a fault) is FREE until it is locked
    {"trigger": "found_free", "source": ["LOCKED", "LOOSENING", "LOCKING"], "dest": "FREE"},
]

# the phases of one joint move, as children of the goal kinds that move joints
MOVE_PHASES = ["RELEASE", "ROTATE", "LOCK", "VERIFY"]
SCREW_PHASES = ["RELEASE", "DRIVE", "LOCK", "VERIFY"]  # a screw: the turn is a torque-limited drive
# EXECUTING's children, one per goal kind, with their phases (a kind without phases is a leaf),
# come from the goal registry (goals/registry.py: each kind's executor names its state). A state
# name cannot hold the separator, so each is one word: reconfigure and move_joint → RECONFIGURE
# (absolute targets), reach → REACH (a tool-tip target, by IK), rotate_joint → TURN (a relative
# turn, allowed on an uncertain joint), screw → SCREW, stiffness → STIFFNESS, wait → WAIT,
# set_estimate → ESTIMATE, locate → LOCATE.
TOP_STATES = ["CONNECTING", "CONFIGURING", "ENABLING", "PREPARING", "IDLE", "EXECUTING", "STOPPING", "STOPPED",
              "FAULT"]


def robot_states() -> list[Any]:
    states: list[Any] = []
    for s in TOP_STATES:
        if s != "EXECUTING":
            states.append(s)
            continue
        children = [{"name": k, "children": list(p)} if p else k for k, p in goal_states().items()]
        states.append({"name": "EXECUTING", "children": children})
    return states


def begin_trigger(kind: str) -> str:
    """The trigger that starts a goal of ``kind`` (a child of EXECUTING)."""
    return f"begin_{kind.lower()}"


def phase_trigger(kind: str, phase: str) -> str:
    """The trigger that moves a joint-moving goal of ``kind`` into ``phase``."""
    return f"{kind.lower()}_{phase.lower()}"


def robot_transitions() -> list[dict[str, Any]]:
    t: list[dict[str, Any]] = [
        {"trigger": "connected", "source": "CONNECTING", "dest": "CONFIGURING"},
        {"trigger": "configured", "source": "CONFIGURING", "dest": "ENABLING"},
        {"trigger": "enabled", "source": "ENABLING", "dest": "PREPARING"},
        {"trigger": "prepared", "source": "PREPARING", "dest": "IDLE"},
    ]
    for kind, phases in goal_states().items():
        # a goal starts from IDLE, or straight after the previous one (EXECUTING: any child)
        t.append({"trigger": begin_trigger(kind), "source": ["IDLE", "EXECUTING"], "dest": f"EXECUTING_{kind}"})
        for phase in phases:
            t.append({"trigger": phase_trigger(kind, phase), "source": f"EXECUTING_{kind}",
                      "dest": f"EXECUTING_{kind}_{phase}"})
    t += [
        {"trigger": "finish", "source": "EXECUTING", "dest": "IDLE"},
        {"trigger": "stop", "source": ["IDLE", "PREPARING", "CONNECTING", "CONFIGURING", "ENABLING"],
         "dest": "STOPPING"},
        {"trigger": "stopped", "source": "STOPPING", "dest": "STOPPED"},
        {"trigger": "fault", "source": [s for s in TOP_STATES if s != "FAULT"], "dest": "FAULT"},
        {"trigger": "clear", "source": "FAULT", "dest": "CONNECTING"},  # the full handshake again
    ]
    return t


class JointModel:
    """One joint's state, with the states it went through (the newest ``JOINT_HISTORY_KEPT``)."""

    def __init__(self, chain: str, joint: int):
        self.chain = chain
        self.joint = joint
        self.history: Recent[str] = Recent(JOINT_HISTORY_KEPT, ["LOCKED"])

    def record_state(self) -> None:
        self.history.append(self.state)  # type: ignore[attr-defined]


class RobotModel:
    """The robot's state (a leaf name such as ``EXECUTING_RECONFIGURE_ROTATE``), with every state
    entered, in order (the newest ``ROBOT_HISTORY_KEPT``)."""

    def __init__(self) -> None:
        self.history: Recent[str] = Recent(ROBOT_HISTORY_KEPT, ["CONNECTING"])

    def record_state(self) -> None:
        self.history.append(self.state)  # type: ignore[attr-defined]

    @property
    def top(self) -> str:
        """The top-level state: EXECUTING for any of its children."""
        return self.state.split("_", 1)[0]  # type: ignore[attr-defined]


def make_joint_machine(joints: list[JointModel], machine_class: type = Machine, fast: bool = True,
                       **kw: Any) -> Machine:
    m = machine_class(model=joints, states=JOINT_STATES, transitions=JOINT_TRANSITIONS, initial="LOCKED",
                      after_state_change="record_state", auto_transitions=False, **kw)
    if fast:
        table = trigger_table(JOINT_TRANSITIONS, JOINT_STATES)
        for joint in joints:
            use_trigger_table(joint, table)
    return m


def make_robot_machine(robot: RobotModel, machine_class: type = HierarchicalMachine, fast: bool = True,
                       **kw: Any) -> Machine:
    m = machine_class(model=robot, states=robot_states(), transitions=robot_transitions(), initial="CONNECTING",
                      after_state_change="record_state", auto_transitions=False, **kw)
    if fast:
        use_trigger_table(robot, trigger_table(robot_transitions(), state_names(robot_states())))
    return m


# -- triggers without the machine's search --------------------------------------------------------
# transitions resolves every trigger anew (a HierarchicalMachine walks the state's ancestry): ~100 µs
# for the robot, ~8 µs a joint. These machines have no conditions and one callback (record_state
# after every change), so a trigger is a function of (state, trigger): the table below, which
# tests/control/test_state_machine.py holds to the machine on every pair. A pair not in it goes to the
# machine, which raises its MachineError.


def state_names(states: list[Any], prefix: str = "") -> list[str]:
    """Every state's full name (``EXECUTING_RECONFIGURE_ROTATE``), parents before children."""
    out = []
    for st in states:
        name = prefix + (st if isinstance(st, str) else st["name"])
        out.append(name)
        if not isinstance(st, str):
            out += state_names(st.get("children", []), name + "_")
    return out


def trigger_table(transitions: list[dict[str, Any]], states: list[str]) -> dict[tuple[str, str], str]:
    """(state, trigger) → the state it goes to. A transition from a state is one from each of its
    descendants too; where several match, the one from the nearest ancestor (the state itself
    first) wins, and of those the first defined — as a HierarchicalMachine resolves it."""
    best: dict[tuple[str, str], tuple[int, str]] = {}
    for t in transitions:
        sources = [t["source"]] if isinstance(t["source"], str) else t["source"]
        for src in sources:
            depth = src.count("_")
            for st in states:
                if st != src and not st.startswith(src + "_"):
                    continue
                key = (st, t["trigger"])
                if key not in best or depth > best[key][0]:
                    best[key] = (depth, t["dest"])
    return {k: dest for k, (_, dest) in best.items()}


def use_trigger_table(model: Any, table: dict[tuple[str, str], str]) -> None:
    """Replace the trigger methods the machine bound on ``model`` (``model.release()``,
    ``model.trigger("release")``) with lookups in ``table``."""
    slow = {trig: getattr(model, trig) for _, trig in table}
    slow_trigger = model.trigger

    def fire(trigger: str) -> bool:
        dest = table.get((model.state, trigger))
        if dest is None:  # not a transition from here: the machine says so
            return slow[trigger]() if trigger in slow else slow_trigger(trigger)
        model.state = dest
        model.record_state()
        return True

    for trig in slow:
        setattr(model, trig, functools.partial(fire, trig))
    model.trigger = fire


def fire_group(joints: list[JointModel], trigger: str, only_from: tuple[str, ...] | None = None) -> None:
    """Fire ``trigger`` on every joint of a tendon group (those in ``only_from``, if given), in order."""
    for jm in joints:
        if only_from is None or jm.state in only_from:  # type: ignore[attr-defined]
            jm.trigger(trigger)  # type: ignore[attr-defined]
