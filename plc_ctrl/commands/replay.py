"""``plc replay DIR``: rerun a recording through a fresh Controller and compare every tick.

The controller is deterministic (it reads no clock and does no I/O): given the recorded start
(config, estimate, flags), the shell's recorded calls between ticks, and each tick's recorded
inbound frames at its recorded time, it must send the recorded outbound frames. The first tick
whose frames differ is reported; for our own recordings there is none.
"""

from __future__ import annotations

from collections import defaultdict, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from firmware_protocol import Frame
from plc_ctrl.config import ConfigError, parse_config
from plc_ctrl.io.record import CAN_LOG, TELEMETRY, decode_estimate, decode_value
from plc_ctrl.reader import parse_yaml


class ReplayError(ConfigError):
    """A recording that cannot be replayed (missing, truncated, not ours): one line."""


@dataclass
class Recording:
    session: dict[str, Any]
    ticks: list[dict[str, Any]]
    inputs: dict[int, list[dict[str, Any]]] = field(default_factory=dict)
    rx: deque = field(default_factory=deque)
    tx: deque = field(default_factory=deque)


def _frames(path: Path) -> Iterator[tuple[bool, Frame]]:
    import can

    with can.io.CanutilsLogReader(str(path)) as reader:
        for m in reader:
            can_id = m.arbitration_id | (1 << 29 if m.is_extended_id else 0)
            yield m.is_rx, Frame(can_id, bytes(m.data))


def read_recording(directory: Path) -> Recording:
    from mcap.reader import make_reader
    import json

    mcap_path, log_path = directory / TELEMETRY, directory / CAN_LOG
    for p in (mcap_path, log_path):
        if not p.is_file():
            raise ReplayError(f"{directory}: no {p.name}: not a plcd --record directory")
    session: dict[str, Any] | None = None
    ticks: list[dict[str, Any]] = []
    inputs: dict[int, list[dict[str, Any]]] = defaultdict(list)
    try:
        with open(mcap_path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(
                    topics=["/plc/session", "/plc/tick", "/plc/input"], log_time_order=False):
                body = json.loads(message.data)
                if channel.topic == "/plc/tick":
                    ticks.append(body)
                elif channel.topic == "/plc/input":
                    inputs[body["before_tick"]].append(body)
                elif session is None:
                    session = body
    except Exception as e:  # mcap's errors have no common base
        raise ReplayError(f"{mcap_path}: cannot read: {type(e).__name__}: {e}") from None
    if session is None:
        raise ReplayError(f"{mcap_path}: no /plc/session message: not a plcd recording")
    rec = Recording(session, ticks, dict(inputs))
    for is_rx, frame in _frames(log_path):
        (rec.rx if is_rx else rec.tx).append(frame)
    return rec


def replay(directory: Path) -> dict[str, Any]:
    """Rerun ``directory``'s recording; the report (``differs`` is None when every tick agreed)."""
    from plc_ctrl.control.controller import Controller

    rec = read_recording(directory)
    s = rec.session
    cfg = parse_config(parse_yaml(s["config_yaml"], s["config_path"]), s["config_path"])
    c = Controller(cfg, estimate=decode_estimate(cfg, s["estimate"]),
                   clear_node_faults_at_start=s["clear_node_faults_at_start"], journal_required=s["journal_required"],
                   plan_in_tick=s.get("plan_in_tick", True))
    if s["journal_required"]:
        c.robot.journal("session start")  # as Session does, before its first tick
    report: dict[str, Any] = {"recording": str(directory), "robot": cfg.name, "ticks": len(rec.ticks),
                              "frames_in": len(rec.rx), "frames_out": len(rec.tx), "differs": None}
    for k, tick in enumerate(rec.ticks):
        for call in rec.inputs.get(k, []):
            getattr(c, call["call"])(*decode_value(call["args"]))
        if len(rec.rx) < tick["rx"] or len(rec.tx) < tick["tx"]:
            raise ReplayError(f"{directory / CAN_LOG}: ends before tick {k + 1} (t={tick['t']:.6f} s): truncated?")
        frames_in = [rec.rx.popleft() for _ in range(tick["rx"])]
        want = [rec.tx.popleft() for _ in range(tick["tx"])]
        got = c.step(tick["t"], frames_in)
        c.drain_events()
        c.drain_journal()
        if got != want:
            report["differs"] = _difference(k + 1, tick["t"], want, got)
            break
    report["state"] = c.state
    return report


def _difference(tick: int, t: float, want: list[Frame], got: list[Frame]) -> dict[str, Any]:
    first = next((i for i, (a, b) in enumerate(zip(want, got)) if a != b), min(len(want), len(got)))

    def text(fs: list[Frame]) -> list[str]:
        return [f"{f.can_id:03X}#{f.data.hex().upper()}" for f in fs]

    return {"tick": tick, "t": t, "first_frame": first, "recorded": text(want), "replayed": text(got)}
