"""The control process's loop: the tick, and nothing that could make it late.

Every control period, at an absolute ``time.monotonic()`` deadline (``pacing.py``): act on the
signals counted since the last tick, read the reserved socket (at most a few datagrams), take the
service process's commands (at most a few), ``Session.tick`` (read → Controller.step → write,
the journal's records handed to its writer), then queue the tick's packet for the service
process, feed systemd's watchdog, and collect garbage only if the time left covers it
(``gc_policy.py``). Nothing here waits on a client, a dry run, a disk or the service process:
they are in the other process, behind a channel that never blocks (``channel.py``).

In lockstep (``runtime.run_lockstep``) none of this runs: one process, a virtual clock.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plc_ctrl.io import sdnotify
from plc_ctrl.shell.realtime import RealtimeGrant, RealtimeRequest, apply_realtime
from plc_ctrl.shell.signals import Signals

from .channel import REOPEN_MARK
from .controlsock import ControlSocket
from .endpoint import ControlEndpoint, ForwardLog
from .gc_policy import GcPolicy
from .pacing import LoopTiming, Pacer, paced_loop
from .service_link import ServiceLink

FAULT_HOLD_S = 0.5  # a --run task that faults: hold this long (the HOLD setpoints reach the nodes), then end
SWITCH_INTERVAL_S = 0.0005  # a woken loop waits at most this for the GIL held by another thread
PATH_CHECK_EVERY_S = 1.0


@dataclass
class RealtimeOptions:
    duration_s: float | None = None  # stop by itself after this long
    exit_when_idle: bool = False  # a --run task: stop once its goals are done
    rt: RealtimeRequest = field(default_factory=RealtimeRequest)
    margin_s: float | None = None  # the pacer's spin margin (default: pacing.TIMERFD_MARGIN_S)
    service: dict[str, Any] | None = None  # what the service process serves (None: no service process)
    control_socket: Path | None = None  # the reserved socket (estop, stop, status)
    record_hz: float = 50.0
    goals: list[Any] = field(default_factory=list)  # a --run task's: queued once a recording would see them
    on_second: Any = None  # called once a second with the loop's log function (plcd --sim-process: its watch)


class ControlLoop:
    def __init__(self, session: Any, opts: RealtimeOptions, signals: Signals | None = None):
        self.session = session
        self.c = session.controller
        self.opts = opts
        self.signals = signals or Signals()
        self.timing = LoopTiming(session.cfg.period_s)
        self.gc = GcPolicy()
        self.timing.gc = self.gc
        self.endpoint = ControlEndpoint(session, self.timing)
        self.service: ServiceLink | None = None
        self.control_socket: ControlSocket | None = None
        self._seen = (0, 0, 0)
        self._stop_asked = False
        self._fault_since: float | None = None
        self._t0_mono = 0.0
        self._next_path_check = 0.0
        self._watchdog_period = sdnotify.watchdog_period_s()
        self._watchdog_due = 0.0
        self.shell_errors: dict[str, int] = {}
        self._said_stopping = -1.0
        self._hup_said = -1.0

    # -- start and end ---------------------------------------------------------------------------
    def _log(self, event: dict[str, Any]) -> None:
        self.session.log_event({"t": round(self.session.now_s, 6), **event})

    def _start(self) -> RealtimeGrant:
        if self.session.log is not None:
            self.session.log.listeners.append(self._on_event)
        if self.opts.service is not None:  # before the kernel requests: the child inherits none of them
            affinity = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
            spare = [c for c in affinity or [] if c != self.opts.rt.cpu] or affinity
            self.service = ServiceLink({**self.opts.service, "cpus": spare}, self._log)
            if self.opts.service.get("record_dir"):
                self.endpoint.record_with(self.opts.record_hz, self.opts.service.get("config_text"))
            self.service.start()
        grant = apply_realtime(self.opts.rt)
        grant.gc = self.gc
        self.timing.grant = grant
        for line in grant.refused:
            _say(f"plcd: {line}")
            self._log({"event": "realtime_refused", "level": "warning", "message": line})
        if self.opts.control_socket is not None:
            self.control_socket = ControlSocket(self.opts.control_socket, self._control_request,
                                                lambda event, **kw: self._log({"event": event, **kw}))
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
        return grant

    def run(self) -> LoopTiming:
        if self.signals.stops:  # one came during start-up
            self.session.request_stop()
        if self.signals.clears:
            self.session.request_clear_faults()
        self._seen = (self.signals.stops, self.signals.clears, self.signals.hups)
        grant = self._start()
        if self.opts.goals:
            self.session.submit(list(self.opts.goals))
            self.endpoint.book.adopt_queued()
        pacer = Pacer(self.opts.margin_s)
        self.gc.start()  # everything start-up made is frozen: never scanned in a tick
        self._t0_mono = time.monotonic()
        try:
            paced_loop(self.session.cfg.period_s, pacer, self.timing, self._tick)
        finally:
            self.gc.stop()
            pacer.close()
            grant.restore()
            self.signals.undefer()
            sdnotify.notify("STOPPING=1")
            if self.session.log is not None and self._on_event in self.session.log.listeners:
                self.session.log.listeners.remove(self._on_event)
            if self.endpoint.record_tap is not None:
                self.endpoint.record_tap.detach()
            if self.control_socket is not None:
                self.control_socket.close()
            if self.service is not None:
                self.service.stop(self._packet())
        return self.timing

    def report(self) -> dict[str, Any]:
        return self.timing.report()

    def service_report(self) -> dict[str, Any] | None:
        if self.service is None:
            return None
        ch = self.service.channel
        out = {"starts": self.service.starts, "ended": list(self.service.deaths),
               "channel": {"sent": ch.sent if ch else 0, "dropped": dict(ch.dropped) if ch else {}}}
        if self.control_socket is not None:
            out["control_socket"] = {"served": self.control_socket.served, "refused": self.control_socket.refused,
                                     "recreated": self.control_socket.recreated}
        return out

    # -- one tick --------------------------------------------------------------------------------
    def _tick(self, now_s: float, next_wake_mono: float) -> bool:
        s, c = self.session, self.c
        guarded = self._guarded
        guarded("signals", self._signals)
        if self.control_socket is not None:
            guarded("control socket", self.control_socket.serve)
        if self.service is not None:
            guarded("commands", self.service.serve, self.endpoint)
        guarded("tick", s.tick, now_s)
        if not self.timing.marked and c.top_state in ("IDLE", "EXECUTING"):
            self.timing.mark()  # the handshake is done: what follows is the loop at work
        go_on = self._go_on(now_s)
        mono = time.monotonic()
        if self.service is not None:
            guarded("publish", lambda: self.service.publish(self._packet(), mono))
        if mono >= self._next_path_check:
            self._next_path_check = mono + PATH_CHECK_EVERY_S
            if self.control_socket is not None:
                guarded("control socket", self.control_socket.check_path)
            if self.service is not None:
                guarded("service process", self.service.tend, mono)
            if self.opts.on_second is not None:
                guarded("watch", self.opts.on_second, self._log)
        guarded("systemd", self._feed_watchdog, mono)
        self.gc.in_slack(next_wake_mono - time.monotonic())
        return go_on

    def _guarded(self, part: str, fn: Any, *args: Any) -> None:
        """A part of the shell that raises is said (its first few times) and the loop goes on: the
        tick is the robot's lifeline, and a bug beside it must not end it. One in the tick itself
        holds the robot."""
        try:
            fn(*args)
        except Exception as e:
            n = self.shell_errors.get(part, 0) + 1
            self.shell_errors[part] = n
            if n <= 3:
                why = f"{type(e).__name__}: {e}"
                _say(f"plcd: internal error in the control process's {part}: {why}" + (
                    " (said 3 times; counted from now on)" if n == 3 else ""))
                self._log({"event": "shell_error", "level": "error", "part": part, "error": why, "count": n})
            if part == "tick" and self.c.top_state != "FAULT":
                self.c.fault(f"internal error in the control process's tick: {type(e).__name__}: {e}")

    def _packet(self) -> dict[str, Any] | None:
        log = self.session.log
        events = log.take() if isinstance(log, ForwardLog) else []
        return self.endpoint.packet(events)

    def _go_on(self, now_s: float) -> bool:
        c, opts = self.c, self.opts
        if c.state == "STOPPED":
            return False
        past_duration = opts.duration_s is not None and now_s >= opts.duration_s
        if c.state == "FAULT":
            if self.signals.stops or c.stop_requested or past_duration:
                return False  # a held robot stops where it is (plc stop, a signal, the duration)
            if opts.exit_when_idle:
                self._fault_since = now_s if self._fault_since is None else self._fault_since
                if now_s - self._fault_since > FAULT_HOLD_S:
                    return False
        else:
            self._fault_since = None
        if not self._stop_asked and (past_duration or (
                opts.exit_when_idle and c.state == "IDLE" and not c.busy)):
            self._stop_asked = True
            self.session.request_stop()
        return True

    def _signals(self) -> None:
        sig = self.signals
        sig.poll()
        stops, clears, hups = sig.stops, sig.clears, sig.hups
        if (stops, clears, hups) == self._seen:
            return
        seen_stops, seen_clears, seen_hups = self._seen
        self._seen = (stops, clears, hups)
        if stops > seen_stops:
            self.session.request_stop()
            self._log({"event": "signal", "level": "info", "count": stops})
            if stops > 1 and time.monotonic() >= self._said_stopping + 1.0:  # (once a second, in a storm)
                self._said_stopping = time.monotonic()
                self._say_still_stopping()
        if clears > seen_clears:
            self.session.request_clear_faults()
            self._log({"event": "signal", "level": "info", "signal": "SIGUSR1", "action": "clear faults"})
        if hups > seen_hups and time.monotonic() >= self._hup_said + 1.0:  # a storm: one reopen a second
            self._hup_said = time.monotonic()
            # the service process reopens the log just before it writes this event: what came before
            # the signal is in the old file, this and what follows in the new one
            self._log({"event": "signal", "level": "info", "signal": "SIGHUP", "count": hups, REOPEN_MARK: True,
                       "action": "the event log reopened; plcd carries on (SIGTERM, SIGINT or plc stop stop it)"})
        elif hups > seen_hups:
            self._seen = (stops, clears, seen_hups)  # taken up in a second

    def _say_still_stopping(self) -> None:
        from plc_ctrl.shell.live import waiting_for

        what = waiting_for(self.c)
        _say(f"plcd: stopping: waiting for {what}")
        self._log({"event": "still_stopping", "level": "warning", "waiting_for": what})

    def _control_request(self, op: str) -> str:
        """The reserved socket: estop and stop act now; status is the newest snapshot."""
        if op == "status":
            return '{"ok":true,"result":' + self.endpoint.status_json() + "}"
        import json

        from plc_ctrl.jsonout import dumps_compact

        reply = self.endpoint.handle(op, {"via": "control socket"})
        return dumps_compact(reply) if reply.get("ok") else json.dumps(reply)

    # -- systemd ---------------------------------------------------------------------------------
    def _on_event(self, e: dict[str, Any]) -> None:
        if e.get("event") == "ready":  # the handshake is done: nodes identified, limits set, enabled
            sdnotify.notify(f"READY=1\nSTATUS=ready: {self.c.state}")
        elif e.get("event") == "fault":
            sdnotify.notify(f"STATUS=FAULT: {self.c.fault_reason}")

    def _feed_watchdog(self, mono: float) -> None:
        """WATCHDOG=1 only while ticks advance: a stuck loop is killed and restarted by systemd."""
        if self._watchdog_period is None or mono < self._watchdog_due:
            return
        self._watchdog_due = mono + self._watchdog_period
        sdnotify.notify("WATCHDOG=1")


def run_realtime(session: Any, opts: RealtimeOptions | None = None, signals: Signals | None = None) -> ControlLoop:
    """Run ``session`` in real time until it stops (see ControlLoop); the loop, ended (its
    ``report()``: the timing; ``service_report()``: the service process's life)."""
    loop = ControlLoop(session, opts or RealtimeOptions(), signals)
    loop.run()
    return loop


def _say(line: str) -> None:
    try:
        print(line, file=sys.stderr, flush=True)
    except OSError:
        pass  # a terminal that hung up: plcd goes on


def default_service_spec(cfg: Any, *, config_text: str, socket: Path | None, log_path: Path | None, log_level: str,
                         record_dir: Path | None, record_channel: str, dry_run_limit_s: float,
                         api: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"config_path": str(cfg.path), "config_text": config_text, "robot": cfg.name,
            "control_rate_hz": cfg.control_rate_hz, "socket": str(socket) if socket else None,
            "log_path": str(log_path) if log_path else None, "log_level": log_level,
            "record_dir": str(record_dir) if record_dir else None, "record_channel": record_channel,
            "dry_run_limit_s": dry_run_limit_s, "api": dict(api or {}), "uid": os.getuid()}
