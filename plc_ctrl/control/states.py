"""State machines (transitions, synchronous core Machine).

Joint level: one Machine drives every joint model (~7 µs a trigger), each joint
LOCKED → LOOSENING → FREE → ROTATING → LOCKING → LOCKED. A tendon group moves all its joints
together, so the controller triggers every joint of the group at once.

Robot level: CONNECTING → CONFIGURING (limits written to the nodes and read back) → ENABLING →
PREPARING → IDLE ⇄ EXECUTING, STOPPING → STOPPED; any state
→ FAULT (latched), FAULT → CONNECTING only by an explicit clear (the handshake again).
"""

from __future__ import annotations

from transitions import Machine

JOINT_STATES = ["LOCKED", "LOOSENING", "FREE", "ROTATING", "LOCKING"]
JOINT_TRANSITIONS = [
    {"trigger": "release", "source": "LOCKED", "dest": "LOOSENING"},
    {"trigger": "freed", "source": "LOOSENING", "dest": "FREE"},
    {"trigger": "rotate", "source": "FREE", "dest": "ROTATING"},
    {"trigger": "lock", "source": ["LOOSENING", "FREE", "ROTATING"], "dest": "LOCKING"},
    {"trigger": "locked", "source": "LOCKING", "dest": "LOCKED"},
    # start-up: a joint found slack is FREE until the controller has locked it
    {"trigger": "found_free", "source": "LOCKED", "dest": "FREE"},
]

ROBOT_STATES = ["CONNECTING", "CONFIGURING", "ENABLING", "PREPARING", "IDLE", "EXECUTING", "STOPPING", "STOPPED", "FAULT"]
ROBOT_TRANSITIONS = [
    {"trigger": "connected", "source": "CONNECTING", "dest": "CONFIGURING"},
    {"trigger": "configured", "source": "CONFIGURING", "dest": "ENABLING"},
    {"trigger": "enabled", "source": "ENABLING", "dest": "PREPARING"},
    {"trigger": "prepared", "source": "PREPARING", "dest": "IDLE"},
    {"trigger": "start", "source": "IDLE", "dest": "EXECUTING"},
    {"trigger": "finish", "source": "EXECUTING", "dest": "IDLE"},
    {"trigger": "stop", "source": ["IDLE", "EXECUTING", "PREPARING", "CONNECTING", "CONFIGURING", "ENABLING"],
     "dest": "STOPPING"},
    {"trigger": "stopped", "source": "STOPPING", "dest": "STOPPED"},
    {"trigger": "fault", "source": "*", "dest": "FAULT"},
    {"trigger": "clear", "source": "FAULT", "dest": "CONNECTING"},  # the full handshake again
]


class JointModel:
    """One joint's state, with the list of states it went through."""

    def __init__(self, chain: str, joint: int):
        self.chain = chain
        self.joint = joint
        self.history: list[str] = ["LOCKED"]

    def record_state(self) -> None:
        self.history.append(self.state)  # type: ignore[attr-defined]


class RobotModel:
    def __init__(self) -> None:
        self.history: list[str] = ["CONNECTING"]

    def record_state(self) -> None:
        self.history.append(self.state)  # type: ignore[attr-defined]


def make_joint_machine(joints: list[JointModel]) -> Machine:
    return Machine(model=joints, states=JOINT_STATES, transitions=JOINT_TRANSITIONS, initial="LOCKED",
                   after_state_change="record_state", auto_transitions=False)


def make_robot_machine(robot: RobotModel) -> Machine:
    return Machine(model=robot, states=ROBOT_STATES, transitions=ROBOT_TRANSITIONS, initial="CONNECTING",
                   after_state_change="record_state", auto_transitions=False)
