"""What the control process answers and publishes, between its ticks.

``ControlEndpoint`` is the control process's side of every conversation: the service process's
commands (stop, clear, estop, a dry-run task's goals to queue, a wait to check, the telemetry rate
it needs) and the reserved socket's (estop, stop, status). Each is handled in a few µs and answered
in the next packet. Per tick it makes at most one packet for the service process: the tick's
events, the replies, the submissions that ended, a status snapshot (``SNAPSHOT_HZ``, and at once
after a command), a telemetry sample at the rate asked for, and the recording's items.

The snapshot is the API status less what only the service knows (its clients); it carries the
estimate (encoded) and its fingerprint, which the service's dry runs start from and a submit must
still match.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from plc_ctrl.io.record import encode_estimate
from plc_ctrl.shell.recording import RecordTap
from plc_ctrl.shell.live import node_health, telemetry

from .replies import ApiError, refusal
from .submissions import GoalBook

SNAPSHOT_HZ = 2.0  # unasked; a client's status asks for a fresh one (at most one a tick, however many ask)
LOOP_WINDOW = 1250  # ticks the status's loop timing covers (5 s at 250 Hz)
LOOP_REPORT_EVERY_S = 0.25  # its percentiles are recomputed at most this often
PRIVATE = ("estimate", "estimate_key", "refuse_submit")
MAX_STAGED = 1000  # goals of one submission (a task has at most tasks.MAX_STEPS steps)  # snapshot keys for the service, not its clients


class ForwardLog:
    """The control process's event log: each event stamped with the wall clock and kept for the
    next packet (the service process renders and writes it); listeners as ``EventLog``'s."""

    def __init__(self, min_level: str = "info"):
        import time

        self._time = time.time
        self.pending: list[dict[str, Any]] = []
        self.listeners: list[Any] = []
        self.counts: dict[str, int] = {}
        self.min_level = min_level

    def emit(self, event: dict[str, Any]) -> None:
        level = event.get("level", "info")
        self.counts[level] = self.counts.get(level, 0) + 1
        e = {"t": event.get("t"), "ts": round(self._time(), 6), **event}
        for listener in self.listeners:
            listener(e)
        self.pending.append(e)

    def take(self) -> list[dict[str, Any]]:
        out, self.pending = self.pending, []
        return out

    def close(self) -> None:
        pass


def estimate_key(est: Any) -> tuple:
    """The estimate's fingerprint: angles, doubts, moves begun (a submit's dry run must still hold)."""
    return (tuple(tuple(q) for q in est.q_rad.values()), tuple(sorted((k, d.reason) for k, d in est.doubts.items())),
            tuple(sorted(est.in_motion)))


class ControlEndpoint:
    def __init__(self, session: Any, timing: Any = None, snapshot_hz: float = SNAPSHOT_HZ):
        self.session = session
        self.c = session.controller
        self.timing = timing
        self.book = GoalBook(self.c)
        self.snapshot_period_s = 1.0 / snapshot_hz
        self.telemetry_hz = 0.0
        self._telemetry_due_s = 0.0
        self._snapshot_due_s = 0.0
        self._snapshot_now = True
        self._replies: list[tuple[Any, dict[str, Any]]] = []
        self._staged: dict[int, list[Any]] = {}
        self.record: list[tuple] = []
        self.record_tap: RecordTap | None = None
        self.latest: dict[str, Any] | None = None  # the newest snapshot
        self._latest_json: str | None = None
        self._loop_cache: tuple[float, dict[str, Any]] | None = None

    def record_with(self, telemetry_hz: float, config_text: str | None) -> None:
        """Record the session: a tap whose items go out with the packets (events go their own way)."""
        self.record_tap = RecordTap(self.session, self.record.append, telemetry_hz, config_text, events=False)

    # -- commands --------------------------------------------------------------------------------
    def handle(self, op: str, args: dict[str, Any]) -> dict[str, Any]:
        """One command → its reply (``ok`` and ``result``, or a refusal); never raises."""
        handler = getattr(self, f"_op_{op}", None)
        try:
            if handler is None:
                raise ApiError(f"request: op: unknown op {op!r}")
            result = handler(**args)
        except ApiError as e:
            return refusal(e)
        except Exception as e:  # a bug here must not take the control process down
            self.session.log_event({"t": round(self.session.now_s, 6), "event": "control_internal_error", "level": "error",
                               "op": op, "error": f"{type(e).__name__}: {e}"})
            return {"ok": False, "code": "internal", "error": f"internal error: {type(e).__name__}: {e}"}
        self._snapshot_now = True  # what a client reads next follows what it did
        return {"ok": True, "result": result}

    def reply_later(self, rid: Any, reply: dict[str, Any]) -> None:
        self._replies.append((rid, reply))

    def _log_request(self, op: str, level: str = "info", **fields: Any) -> None:
        self.session.log_event({"t": round(self.session.now_s, 6), "event": "api_request", "level": level, "op": op, **fields})

    def _op_stop(self, via: str = "api") -> dict[str, Any]:
        self.session.request_stop()
        self._log_request("stop", via=via)
        return {"state": self.c.state, "stopping": True}

    def _op_clear(self, via: str = "api") -> dict[str, Any]:
        c = self.c
        if c.top_state != "FAULT":
            raise ApiError(f"nothing to clear: the robot is {c.state}, not in FAULT "
                           "(a clear acts on a fault present now)", "state")
        self.session.request_clear_faults()
        self._log_request("clear", fault=c.fault_reason, via=via)
        return {"state": c.state, "clearing": c.fault_reason}

    def _op_estop(self, via: str = "api") -> dict[str, Any]:
        self.session.request_estop()
        self._log_request("estop", level="warning", via=via)
        return {"state": self.c.state, "estop": "sent with the next tick"}

    def _op_stage(self, stage: int, goals: list[Any]) -> dict[str, Any]:
        """A part of a submission's goals (they cross in parts: each tick unpickles at most one)."""
        if stage not in self._staged:  # submissions come one at a time: another stage was abandoned
            self._staged.clear()
        staged = self._staged.setdefault(stage, [])
        if len(staged) + len(goals) > MAX_STAGED:
            self._staged.pop(stage, None)
            raise ApiError(f"a submission may stage at most {MAX_STAGED} goals", "bad_request")
        staged.extend(goals)
        return {"staged": len(staged)}

    def _op_submit(self, task: str, estimate_key: Any, stage: int | None = None,
                   goals: list[Any] | None = None) -> dict[str, Any]:
        goals = list(goals or []) + self._staged.pop(stage, [])
        self.check_can_submit()
        if estimate_key != self.estimate_key():
            raise ApiError("the estimate changed while the task was checked: submit again", "state")
        n, named = self.book.add(goals)
        self.session.submit(named)
        self.session.log_event({"t": round(self.session.now_s, 6), "event": "api_submit", "level": "info",
                           "submission": n, "task": task, "goals": [g.where for g in named]})
        return {"submission": n, "goals": [g.where for g in named]}

    def _op_wait(self, submission: int) -> dict[str, Any]:
        """The outcome if the submission has ended, else ``{"pending": true}`` (the service is
        told when it ends)."""
        if submission not in self.book.submissions:
            raise ApiError(f"request: submission: {self.book.why_unknown(submission)}")
        out = self.book.outcome(submission)
        return {"pending": True} if out is None else out

    def _op_telemetry(self, hz: float) -> dict[str, Any]:
        self.telemetry_hz = float(hz)
        return {"telemetry_hz": self.telemetry_hz}

    def _op_status(self) -> dict[str, Any]:
        return self.public(self.snapshot())

    def _op_snapshot(self) -> dict[str, Any]:
        return {}  # (a fresh snapshot goes with the reply: handle asks for one)

    def check_can_submit(self) -> None:
        c = self.c
        if c.stop_requested or c.top_state in ("STOPPING", "STOPPED"):
            raise ApiError(f"plcd is stopping (state {c.state}): nothing more is taken", "state")
        if c.top_state == "FAULT":
            raise ApiError(f"the robot is in FAULT ({c.fault_reason}): clear it first", "state")
        if c.busy:
            goals = self.book.report()
            now = [f"goal {goals['running']} running"] if goals["running"] else []
            now += [f"{len(goals['queued'])} queued"] if goals["queued"] else []
            raise ApiError(f"busy ({', '.join(now) or 'a goal ending'}): submit when they end "
                           "(plc submit --wait, or plc wait N) or stop", "busy")

    # -- what is published ------------------------------------------------------------------------
    def estimate_key(self) -> tuple:
        return estimate_key(self.c.estimate)

    def snapshot(self) -> dict[str, Any]:
        s, c = self.session, self.c
        try:
            self.check_can_submit()
            refuse = None
        except ApiError as e:
            refuse = refusal(e)
        out = {**s.state_fields(), "nodes": node_health(s), "t": round(s.now_s, 6), "ticks": c.stats["ticks"],
               "busy": c.busy, "goals": self.book.report(), "loop": self._loop_report(),
               "estimate": encode_estimate(c.estimate), "estimate_key": self.estimate_key(), "refuse_submit": refuse}
        self.latest, self._latest_json = out, None
        return out

    @staticmethod
    def public(snapshot: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in snapshot.items() if k not in PRIVATE}

    def status_json(self) -> str:
        """The newest snapshot as a client sees it, as JSON text (made once per snapshot)."""
        if self.latest is None:
            self.snapshot()
        if self._latest_json is None:
            from plc_ctrl.jsonout import dumps_compact

            self._latest_json = dumps_compact(self.public(self.latest))  # type: ignore[arg-type]
        return self._latest_json

    def _loop_report(self) -> dict[str, Any] | None:
        t = self.timing
        if t is None:
            return None
        now = self.session.now_s
        if self._loop_cache is None or now - self._loop_cache[0] >= LOOP_REPORT_EVERY_S or not self._loop_cache[1]["lateness"]:
            def ms(part: str) -> dict[str, float]:
                a = t.recent_s(part, LOOP_WINDOW)
                if not a.size:
                    return {}
                k50, k99 = (a.size - 1) // 2, (99 * (a.size - 1)) // 100  # nearest ranks below: one partition
                p = np.partition(a, (k50, k99, a.size - 1))
                return {"p50_ms": round(float(p[k50]) * 1e3, 3), "p99_ms": round(float(p[k99]) * 1e3, 3),
                        "max_ms": round(float(p[-1]) * 1e3, 3)}

            self._loop_cache = (now, {"period_ms": round(t.period_s * 1e3, 3), "window_ticks": min(LOOP_WINDOW, t.ticks),
                                      "lateness": ms("lateness"), "compute": ms("compute")})
        return {**self._loop_cache[1], "ticks": t.ticks, "overruns": t.overruns, "skipped_ticks": t.skipped_ticks,
                "longest_gap_ms": round(t.longest_gap_s * 1e3, 3), "gc": t.gc.report() if t.gc is not None else None}

    def packet(self, events: list[dict[str, Any]]) -> dict[str, Any] | None:
        """This tick's packet for the service process, or None when there is nothing to say."""
        now = self.session.now_s
        out: dict[str, Any] = {}
        if events:
            out["events"] = events
        if self._replies:
            out["replies"], self._replies = self._replies, []
        ended = self.book.completed()
        if ended:
            out["outcomes"] = ended
        if self._snapshot_now or ended or now >= self._snapshot_due_s:  # a client that hears an end sees it
            self._snapshot_now = False
            self._snapshot_due_s = now + self.snapshot_period_s
            out["snapshot"] = self.snapshot()
        if self.telemetry_hz > 0 and now >= self._telemetry_due_s:
            self._telemetry_due_s = max(now, self._telemetry_due_s) + 1.0 / self.telemetry_hz
            out["sample"] = telemetry(self.session)
        if self.record:
            out["record"] = self.record.copy()  # (the tap holds this list's append)
            self.record.clear()
        return out or None


def encode_reply_json(rid: Any, reply: dict[str, Any]) -> str:
    from plc_ctrl.jsonout import dumps_compact

    return dumps_compact({"id": rid, **reply}) if rid is None or isinstance(rid, (str, int, float)) else json.dumps(
        {"id": None, **reply})
