"""What the real-time loop asks of the kernel (``plcd --rt``, ``--cpu N``).

``apply_realtime(request)`` gives the control process's loop thread, each only if asked for:
one CPU, SCHED_FIFO at the config's ``realtime.priority``, and all its memory locked
(``mlockall`` through ctypes: no page fault in a tick). A refusal is one line in
``RealtimeGrant.refused`` and the loop carries on without it: the deadlines stay absolute and
overruns are counted and skipped, the nodes' watchdogs still guard the robot, so a loop without
real-time priority is a loop with worse timing (its JSON shows how much), not an unsafe one, and
refusing to start would leave the robot without its host. ``RealtimeGrant.restore()`` undoes
everything when the loop ends. The garbage collector is the control process's own business
(``shell/gc_policy.py``: frozen after start-up with or without ``--rt``); how the loop waits is
``shell/pacing.py``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import resource
from dataclasses import dataclass, field
from typing import Any

_MCL_CURRENT, _MCL_FUTURE = 1, 2


def _libc() -> Any:
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


@dataclass(frozen=True)
class RealtimeRequest:
    rt: bool = False  # SCHED_FIFO at priority, memory locked
    cpu: int | None = None  # pin the loop's thread to this CPU
    priority: int = 40


@dataclass
class RealtimeGrant:
    """What the loop got; ``refused`` has one line per request the kernel turned down."""

    request: RealtimeRequest
    scheduler: str = "SCHED_OTHER"
    priority: int = 0
    cpu: int | None = None
    memory_locked: bool = False
    refused: list[str] = field(default_factory=list)
    gc: Any = None  # the loop's GcPolicy, whose state the report shows beside the grant
    _undo: list[Any] = field(default_factory=list)

    def report(self) -> dict[str, Any]:
        gc = self.gc
        return {"scheduler": self.scheduler, "priority": self.priority, "cpu": self.cpu,
                "memory_locked": self.memory_locked, "gc_frozen": bool(gc is not None and gc.used),
                "refused": list(self.refused), "gc_collections": sum(gc.collections) if gc is not None else 0,
                "gc_forced": gc.forced if gc is not None else 0}

    def restore(self) -> None:
        while self._undo:
            self._undo.pop()()


def apply_realtime(req: RealtimeRequest) -> RealtimeGrant:
    """Ask for what ``req`` names, in this order: CPU, scheduler, memory lock."""
    grant = RealtimeGrant(req)
    if req.cpu is not None:
        _pin(grant, req.cpu)
    if req.rt:
        _fifo(grant, req.priority)
        _lock_memory(grant)
    return grant


def _pin(grant: RealtimeGrant, cpu: int) -> None:
    before = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError as e:
        grant.refused.append(f"--cpu {cpu}: not pinned ({e.strerror}); the loop runs on CPUs "
                             f"{','.join(map(str, sorted(before)))}")
        return
    grant.cpu = cpu
    grant._undo.append(lambda: os.sched_setaffinity(0, before))


def _fifo(grant: RealtimeGrant, priority: int) -> None:
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        # reset on fork: a process the loop starts (the service process, again) runs at normal priority
        os.sched_setscheduler(0, os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0), os.sched_param(priority))
    except OSError as e:
        limit = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
        grant.refused.append(f"--rt: SCHED_FIFO priority {priority} refused ({e.strerror}; RLIMIT_RTPRIO is "
                             f"{'unlimited' if limit == resource.RLIM_INFINITY else limit}: needs CAP_SYS_NICE "
                             f"or LimitRTPRIO={priority} in the service unit); running at normal priority")
        return
    grant.scheduler, grant.priority = "SCHED_FIFO", priority
    grant._undo.append(lambda: os.sched_setscheduler(0, policy, param))


def _lock_memory(grant: RealtimeGrant) -> None:
    try:
        libc = _libc()
        failed = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0
        code = ctypes.get_errno() if failed else 0
    except (OSError, AttributeError) as e:  # no libc with mlockall here
        grant.refused.append(f"--rt: memory not locked (no mlockall: {e}); page faults can delay a tick")
        return
    if failed:
        limit = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
        shown = "unlimited" if limit == resource.RLIM_INFINITY else f"{limit // 1024} KiB"
        grant.refused.append(f"--rt: memory not locked (mlockall: {errno.errorcode.get(code, code)}: "
                             f"{os.strerror(code)}; RLIMIT_MEMLOCK is {shown}: needs CAP_IPC_LOCK or "
                             f"LimitMEMLOCK=infinity in the service unit); page faults can delay a tick")
        return
    grant.memory_locked = True
    grant._undo.append(libc.munlockall)

