"""Which goals came in which API submission, and how each ended: the control process's book.

It reads the controller's window of goal records, so it lives where the controller does; the
service process asks it (``wait``) and is told each submission's end as it happens.
"""

from __future__ import annotations

import dataclasses
from typing import Any

KEPT_SUBMISSIONS = 1000  # submissions a wait may name (older ended ones are forgotten)
RECENT_GOALS = 20  # goal records in a status


class GoalBook:
    """Which goals came in which submission, and how each ended (the controller's goal records).
    A submission's goals are named ``#N steps[i]`` so their records can be told apart.

    A daemon runs for weeks: the book keeps the newest ``KEPT_SUBMISSIONS`` submissions (older
    ended ones are forgotten, and counted; the event log has every goal's end). It reads the
    controller's window of goal records at every submission, status and wait: submissions run one
    at a time, so a submission's records are read before the window can drop them. A record
    dropped unread all the same (a queue longer than the window, aborted at once) is counted
    (``unread``), and its goal is reported ``unknown``."""

    def __init__(self, controller: Any):
        self.c = controller
        self.submissions: dict[int, list[str]] = {}
        self.ended: dict[str, dict[str, Any]] = {}
        self._wheres: set[str] = set()  # the goals of the submissions kept
        self._seen = 0
        self._next = 1
        self.forgotten = 0
        self.unread = 0
        self._unsettled = False  # records were dropped unread: their goals are to be marked unknown
        self._first = 0 if controller.goals else 1  # the first submission's number
        self.version = 0  # changes with every submission (a status built before it is stale)
        self._open: set[int] = set()  # submissions whose end the service process has not been told
        self._reported_at: tuple[int, bool] = (-1, False)
        self._dirty = False
        self.adopt_queued()

    def adopt_queued(self) -> None:
        """Goals queued without the API (a --run task) are submission 0."""
        if self.c.goals and 0 not in self.submissions and self._next == 1:
            self._keep(0, [g.where for g in self.c.goals])
            self._open.add(0)
            self._first = 0

    def add(self, goals: list[Any]) -> tuple[int, list[Any]]:
        self._update()
        n, self._next = self._next, self._next + 1
        self.version += 1
        named = [dataclasses.replace(g, where=f"#{n} {g.where}") for g in goals]
        self._keep(n, [g.where for g in named])
        self._open.add(n)
        self._dirty = True
        self._forget_old()
        return n, named

    def _keep(self, n: int, wheres: list[str]) -> None:
        self.submissions[n] = wheres
        self._wheres.update(wheres)

    def _forget_old(self) -> None:
        """The oldest ended submissions beyond ``KEPT_SUBMISSIONS`` go, with their records."""
        while len(self.submissions) > KEPT_SUBMISSIONS:
            n = next(iter(self.submissions))
            if any(w not in self.ended for w in self.submissions[n]):
                return  # still running (submissions run in order)
            for w in self.submissions.pop(n):
                del self.ended[w]
                self._wheres.discard(w)
            self.forgotten += 1

    def _update(self) -> None:
        records, lost = self.c.goal_records.since(self._seen)
        self.unread += lost
        self._unsettled = self._unsettled or lost > 0
        for r in records:
            if r["where"] in self._wheres:
                self.ended[r["where"]] = r
        self._seen = self.c.goal_records.total
        if self._unsettled and not self.c.busy:  # nothing queued or running: what has not ended, ended unread
            for w in self._wheres:
                self.ended.setdefault(w, {"where": w, "outcome": "unknown", "error":
                                          "its record left the controller's window unread (the event log has it)"})
            self._unsettled = False

    def why_unknown(self, n: int) -> str:
        """Why ``wait n`` names no submission it can answer for."""
        if self._first <= n < self._next:
            return (f"submission {n} is forgotten: plcd keeps the newest {KEPT_SUBMISSIONS} "
                    f"(the event log has its goals)")
        ns = list(self.submissions)
        known = ", ".join(map(str, ns)) if len(ns) <= 10 else f"{ns[0]} … {ns[-1]}"
        return f"no submission {n} (known: {known or 'none'})"

    def outcome(self, n: int) -> dict[str, Any] | None:
        """None while a goal of submission ``n`` is queued or running; else its records."""
        self._update()
        wheres = self.submissions[n]
        if any(w not in self.ended for w in wheres):
            return None
        records = [self.ended[w] for w in wheres]
        return {"submission": n, "ok": all(r["outcome"] == "done" for r in records), "goals": records}

    def completed(self) -> list[tuple[int, dict[str, Any]]]:
        """The submissions that ended since the last call, with their outcomes (each once): what
        the control process tells the service process, whose waits answer on it."""
        mark = (self.c.goal_records.total, self.c.busy)
        if mark == self._reported_at and not self._dirty:
            return []
        self._reported_at, self._dirty = mark, False
        out = []
        for n in sorted(self._open):
            if n not in self.submissions:  # forgotten
                self._open.discard(n)
                continue
            got = self.outcome(n)
            if got is None:
                break  # submissions run in order: the later ones have not ended either
            out.append((n, got))
            self._open.discard(n)
        return out

    def report(self) -> dict[str, Any]:
        self._update()
        c = self.c
        queued = [g.where for g in c.goals]
        waiting = set(queued)
        running = None
        if c.busy:
            running = next((w for ws in reversed(self.submissions.values()) for w in ws  # the newest runs
                            if w not in self.ended and w not in waiting), None)
        return {"queued": queued, "running": running, "done": c.goals_done, "failed": c.goals_failed,
                "aborted": c.goals_aborted, "recent": c.goal_records[-RECENT_GOALS:],
                "records": {"kept": len(c.goal_records), "dropped": c.goal_records.dropped,
                            "unread": self.unread, "submissions_forgotten": self.forgotten}}
