"""Live views of a running Session, read between ticks: the API's status and telemetry, a
recording's samples, what a stop is waiting for. They only read the controller."""

from __future__ import annotations

import math
from typing import Any

from firmware_protocol import NodeState
from plc_ctrl.control.nodes import fault_names


def node_health(session: Any) -> dict[str, dict[str, Any]]:
    """Per node: name, state, latched faults, and how old its heartbeat and telemetry are (s)."""
    now = session.now_s

    def age(t: float) -> float | None:
        return None if not math.isfinite(t) else round(now - t, 4)

    return {str(m.node_id): {"name": m.name, "state": m.state.name, "faults": fault_names(m.faults),
                             "heartbeat_age_s": age(m.last_heartbeat_s), "status_age_s": age(m.last_status_s),
                             "status_counter_gaps": m.counter_gaps}
            for m in session.controller.nodes.values()}


def telemetry(session: Any) -> dict[str, Any]:
    """A telemetry sample: controller time, state, the estimate with its doubts, measured tensions
    (N), tendon positions (mm) and shaft angles (rad); per-chain fields as in the result."""
    c, cfg = session.controller, session.cfg
    uncertain, _ = c.estimate.uncertain_report()
    out = {
        "t": round(session.now_s, 6),
        "state": c.state,
        "q_deg_estimated": {k: [round(x, 6) for x in v] for k, v in c.q_deg().items()},
        "uncertain_joints": uncertain,
        "tension_n": c.tension_report(),
        "tendon_mm": {g.name: c.robot.tendon_position(g) for g in cfg.groups},
        "shaft_rad": {ch.name: round(c.robot.shaft_angle(ch), 6) for ch in cfg.chains},
    }
    return session.one_chain(out, ("q_deg_estimated", "uncertain_joints", "shaft_rad"))


def waiting_for(controller: Any) -> str:
    """What a stop in progress still waits for, in words."""
    c = controller
    if c.top_state == "STOPPED":
        return "nothing: stopped"
    if c.top_state == "FAULT":
        return "nothing: a held robot stops where it is"
    moving = [m for m in c.movers() if not m.done]
    if moving:
        each = " and ".join(f"the move of chain {m.move.chain!r} joint {m.move.joint} to end on a tooth "
                            f"(phase {m.phase or 'starting'})" for m in moving)
        return f"{each}: its teeth must mesh before the nodes are disabled"
    if c.top_state == "STOPPING":
        still = [m.who for m in c.nodes.values() if m.state == NodeState.OPERATIONAL]
        return f"the nodes to answer DISABLE: {', '.join(still)}" if still else "the nodes to answer DISABLE"
    return f"the controller to leave {c.state}"
