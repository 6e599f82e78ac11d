"""``plc dbc --config C``: the protocol's DBC with every node's frames expanded for one robot.

``firmware_protocol/plc.dbc`` lists each message once, at its base id (``TendonStatus`` at
0x200); on the bus a node's frame is ``base | node_id``. Stock tools (``python -m cantools decode
robot.dbc < can.log``) need one message per id: this writes ``TendonStatus_j2`` at 0x202, sent by
node ``j2``, its comment naming the node — the layouts stay the protocol's.
"""

from __future__ import annotations

import copy
import re
from typing import Any

import cantools

from firmware_protocol import BROADCAST_IDS, DBC_PATH
from plc_ctrl.config import RobotConfig

def dbc_name(name: str) -> str:
    """A name as DBC allows it (C identifiers): ``arm.shaft`` → ``arm_shaft``."""
    out = re.sub(r"\W", "_", name)
    return out if re.match(r"[A-Za-z_]", out) else f"n_{out}"


def robot_nodes(cfg: RobotConfig) -> list[tuple[int, str, str, str]]:
    """(node id, DBC name, kind, what it is) for every node of the robot."""
    out = []
    for c in cfg.chains:
        for g in c.groups:
            out.append((g.node_id, dbc_name(g.name), "TENDON",
                        f"tendon group {g.name} of chain {c.name} (joints {', '.join(map(str, g.joints))})"))
        out.append((c.shaft.node_id, dbc_name(f"{c.name}.shaft"), "SHAFT", f"the shaft of chain {c.name}"))
    return sorted(out)


def robot_database(cfg: RobotConfig) -> Any:
    base = cantools.database.load_file(str(DBC_PATH), strict=True)
    nodes = robot_nodes(cfg)
    db = cantools.database.can.Database(version=base.version, dbc_specifics=base.dbc, strict=True)
    db.nodes.append(cantools.database.can.Node("HOST", "the plcd host"))
    for node_id, name, kind, what in nodes:
        db.nodes.append(cantools.database.can.Node(name, f"node {node_id}: {what}"))
    for m in base.messages:
        if m.frame_id in BROADCAST_IDS:
            db.messages.append(copy.deepcopy(m))
            continue
        involved = set(m.senders) | {r for s in m.signals for r in s.receivers}
        for node_id, name, kind, what in nodes:
            if kind in involved:
                db.messages.append(_for_node(m, node_id, name, kind, what))
    db.refresh()
    return db


def _for_node(m: Any, node_id: int, name: str, kind: str, what: str) -> Any:
    """Message ``m`` as node ``name`` (a ``kind`` node) sends or receives it."""
    out = copy.deepcopy(m)
    out.frame_id = m.frame_id | node_id
    out.name = f"{m.name}_{name}"
    out.comment = f"{m.name} of node {node_id} ({what}). {m.comment or ''}".strip()
    out._senders = [name if s == kind else s for s in m.senders if s in ("HOST", kind)]  # (no setter)
    for sig in out.signals:
        sig.receivers = [name if r == kind else r for r in sig.receivers if r in ("HOST", kind)]
    return out


def robot_dbc(cfg: RobotConfig) -> str:
    """The DBC text for ``cfg``'s robot."""
    return robot_database(cfg).as_dbc_string()
