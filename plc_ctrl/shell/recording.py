"""The recorder's tap (``plcd --record DIR``; the files and their writer: plc_ctrl/io/record.py).

``RecordTap`` is one of the Session's taps (``Session.taps``: every input the shell gives the
controller, every tick's frames in and out) and listens to its event log; it makes small tuples
and hands them to a sink. ``Recorder`` joins a tap to a ``RecordWriter`` in one process; in the
real-time daemon the tap runs in the control process and its items cross the channel to the
writer in the service process.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable

from firmware_protocol import Frame
from plc_ctrl.io.record import TELEMETRY_HZ, RecordWriter, encode_estimate, encode_value
from plc_ctrl.shell.live import telemetry


def record_sample(session: Any, now_s: float) -> dict[str, Any]:
    """What a recording keeps of the robot at one instant (the writer makes its topics of it)."""
    c = session.controller
    t = telemetry(session)
    uncertain, reasons = c.estimate.uncertain_report()
    return {"t": now_s, "state": c.state, "fault": c.fault_reason, "all_locked": c.all_locked(),
            "q_rad": {k: list(v) for k, v in c.estimate.q_rad.items()}, "uncertain": uncertain, "reasons": reasons,
            "tension_n": t["tension_n"], "tendon_mm": t["tendon_mm"],
            "shaft_rad": {ch.name: round(c.robot.shaft_angle(ch), 6) for ch in session.cfg.chains}}


def session_body(session: Any, wall0: float, config_text: str | None = None) -> dict[str, Any]:
    """``/plc/session``: what ``plc replay`` starts a fresh controller from."""
    from plc_ctrl import __version__

    s, c = session, session.controller
    if config_text is None:
        config_text = Path(s.cfg.path).read_text(encoding="utf-8")
    return {"version": __version__, "robot": s.cfg.name, "config_path": str(s.cfg.path), "config_yaml": config_text,
            "estimate": encode_estimate(c.estimate), "wall0": wall0, "period_s": s.cfg.period_s,
            "clear_node_faults_at_start": s.opts.clear_node_faults_at_start,
            "journal_required": c.journal_required, "ticks_before": c.stats["ticks"],
            "plan_in_tick": c.plan_in_tick}


def _frame_pairs(frames: list[Frame]) -> list[tuple[int, bytes]]:
    return [(f.can_id, f.data) for f in frames]


class RecordTap:
    """A Session tap: every input and tick of ``session`` as items for ``sink`` — ``("session",
    t, body)``, ``("input", t, body)``, ``("tick", t, k, rx, tx)`` (frames as (id, data) pairs),
    ``("sample", t, sample)`` at ``telemetry_hz``, and, with ``events=True``, ``("event", t, e)``
    from the session's log (in the daemon the events reach the writer their own way)."""

    def __init__(self, session: Any, sink: Callable[[tuple], None], telemetry_hz: float = TELEMETRY_HZ,
                 config_text: str | None = None, events: bool = True):
        self.session = session
        self.sink = sink
        self.period_s = 1.0 / telemetry_hz
        self.wall0 = time.time() - session.now_s
        self._next_sample_s = -math.inf
        self.attached = False
        sink(("session", session.now_s, session_body(session, self.wall0, config_text)))
        session.taps.append(self)
        self._events = events and session.log is not None
        if self._events:
            session.log.listeners.append(self._on_event)
        self.attached = True

    def on_input(self, call: str, args: tuple) -> None:
        s = self.session
        self.sink(("input", s.now_s, {"before_tick": s.controller.stats["ticks"], "call": call,
                                      "args": encode_value(list(args))}))

    def on_tick(self, now_s: float, frames_in: list[Frame], frames_out: list[Frame]) -> None:
        c = self.session.controller
        self.sink(("tick", now_s, c.stats["ticks"], _frame_pairs(frames_in), _frame_pairs(frames_out)))
        if now_s >= self._next_sample_s:
            self._next_sample_s = now_s + self.period_s
            self.sink(("sample", now_s, record_sample(self.session, now_s)))

    def _on_event(self, e: dict[str, Any]) -> None:
        self.sink(("event", e.get("t") or self.session.now_s, e))

    def detach(self) -> None:
        if not self.attached:
            return
        self.attached = False
        s = self.session
        if self in s.taps:
            s.taps.remove(self)
        if self._events and self._on_event in s.log.listeners:
            s.log.listeners.remove(self._on_event)


def recording_channel(session: Any) -> str:
    return session.opts.channel or ("vcan0" if session.opts.sim else "can0")


class Recorder:
    """Records ``session`` into ``directory`` from now on (before its first tick, for replay), in
    this process: a tap and a writer thread."""

    def __init__(self, session: Any, directory: Path, telemetry_hz: float = TELEMETRY_HZ,
                 config_text: str | None = None):
        self.writer = RecordWriter(directory, session.cfg, recording_channel(session))
        self.tap = RecordTap(session, self.writer.put, telemetry_hz, config_text)

    def close(self) -> list[str]:
        self.tap.detach()
        return self.writer.close()
