"""What the real-time loop asks of the kernel (``plcd --rt``, ``--cpu N``), and how it waits.

``apply_realtime(request)`` gives the loop's thread, each only if asked for: SCHED_FIFO at the
config's ``realtime.priority``, one CPU, all its memory locked (``mlockall`` through ctypes: no
page fault in a tick) and the garbage collector out of the way (``gc.freeze`` of everything
start-up made, automatic collection off; ``collect_garbage_if_due`` collects when a tick leaves
time to spare). A refusal is one line in ``RealtimeGrant.refused`` and the loop carries on
without it: the deadlines stay absolute and overruns are counted and skipped, the nodes'
watchdogs still guard the robot, so a loop without real-time priority is a loop with worse
timing (its JSON shows how much), not an unsafe one, and refusing to start would leave the robot
without its host. ``RealtimeGrant.restore()`` undoes everything when the loop ends.

``Waker`` wakes the asyncio loop at an absolute ``time.monotonic()`` instant. asyncio's own
timers go through epoll, whose timeout is in milliseconds (rounded up): up to 1 ms late. A
timerfd armed for the instant wakes the epoll by its readiness, to the kernel timer's precision,
so the loop sleeps until ``Waker.margin_s`` (200 µs) before a deadline and spins only the rest.
Without timerfd (not Linux) it falls back to asyncio.sleep with a 1.5 ms margin.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import errno
import gc
import os
import resource
import time
from dataclasses import dataclass, field
from typing import Any

TIMERFD_MARGIN_S = 0.0002  # a timerfd wake-up (and asyncio's dispatch of it) is well within this
ASYNCIO_MARGIN_S = 0.0015  # asyncio.sleep wakes up to 1 ms late (epoll's ms timeout) plus dispatch
GC_SPARE_S = 0.0005  # a tick must leave this much before the next wake-up for a collection
GC_PILE_UP = 10  # ... unless this many thresholds of garbage have piled up: then it collects anyway

_MCL_CURRENT, _MCL_FUTURE = 1, 2
_CLOCK_MONOTONIC = 1
_TFD_CLOEXEC, _TFD_NONBLOCK, _TFD_TIMER_ABSTIME = 0o2000000, 0o4000, 1


def _libc() -> Any:
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


@dataclass(frozen=True)
class RealtimeRequest:
    rt: bool = False  # SCHED_FIFO at priority, memory locked, GC frozen
    cpu: int | None = None  # pin the loop's thread to this CPU
    priority: int = 40
    timerfd: bool = True  # False: wait with asyncio.sleep (the loop before the timerfd, for comparison)


@dataclass
class RealtimeGrant:
    """What the loop got; ``refused`` has one line per request the kernel turned down."""

    request: RealtimeRequest
    scheduler: str = "SCHED_OTHER"
    priority: int = 0
    cpu: int | None = None
    memory_locked: bool = False
    gc_frozen: bool = False
    refused: list[str] = field(default_factory=list)
    gc_collections: int = 0
    gc_forced: int = 0  # collections done without time to spare (the garbage piled up)
    _undo: list[Any] = field(default_factory=list)

    def report(self) -> dict[str, Any]:
        return {"scheduler": self.scheduler, "priority": self.priority, "cpu": self.cpu,
                "memory_locked": self.memory_locked, "gc_frozen": self.gc_frozen, "refused": list(self.refused),
                "gc_collections": self.gc_collections, "gc_forced": self.gc_forced}

    def restore(self) -> None:
        while self._undo:
            self._undo.pop()()


def apply_realtime(req: RealtimeRequest) -> RealtimeGrant:
    """Ask for what ``req`` names, in this order: CPU, scheduler, memory lock, GC."""
    grant = RealtimeGrant(req)
    if req.cpu is not None:
        _pin(grant, req.cpu)
    if req.rt:
        _fifo(grant, req.priority)
        _lock_memory(grant)
        _freeze_gc(grant)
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
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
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


def _freeze_gc(grant: RealtimeGrant) -> None:
    was_enabled = gc.isenabled()
    gc.collect()
    gc.freeze()  # what start-up made is never scanned again
    gc.disable()
    grant.gc_frozen = True

    def undo() -> None:
        gc.unfreeze()
        if was_enabled:
            gc.enable()

    grant._undo.append(undo)


def collect_garbage_if_due(grant: RealtimeGrant, spare_s: float) -> None:
    """With automatic collection off: collect the oldest generation past its threshold when the
    tick left ``spare_s`` ≥ GC_SPARE_S before the next wake-up, or when GC_PILE_UP thresholds of
    garbage have piled up without such a tick."""
    if not grant.gc_frozen:
        return
    counts, thresholds = gc.get_count(), gc.get_threshold()
    if counts[0] < thresholds[0]:
        return
    if spare_s < GC_SPARE_S:
        if counts[0] < GC_PILE_UP * thresholds[0]:
            return
        grant.gc_forced += 1
    generation = 0
    for g in (1, 2):
        if counts[g] >= thresholds[g]:
            generation = g
    gc.collect(generation)
    grant.gc_collections += 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


class Waker:
    """``await wait_until(t)``: back on the loop at time.monotonic() ``t`` (at least once through
    the loop even when ``t`` has passed), ``margin_s`` before the deadline it serves."""

    def __init__(self, use_timerfd: bool = True):
        self._fd = -1
        self._future: asyncio.Future[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        if use_timerfd and _monotonic_is_clock_monotonic():
            try:
                self._libc = _libc()
                self._fd = self._libc.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
            except (OSError, AttributeError):
                self._fd = -1
        self.kind = "timerfd" if self._fd >= 0 else "asyncio.sleep"
        self.margin_s = TIMERFD_MARGIN_S if self._fd >= 0 else ASYNCIO_MARGIN_S

    async def wait_until(self, t: float) -> None:
        if self._fd < 0:
            await asyncio.sleep(max(0.0, t - time.monotonic()))
            return
        loop = asyncio.get_running_loop()
        if self._loop is not loop:
            loop.add_reader(self._fd, self._on_ready)
            self._loop = loop
        self._arm(t)
        self._future = loop.create_future()
        try:
            await self._future
        finally:
            self._future = None

    def _arm(self, t: float) -> None:
        sec = max(0.0, t)
        spec = _Itimerspec(_Timespec(0, 0), _Timespec(int(sec), int((sec % 1.0) * 1e9) or 1))
        if self._libc.timerfd_settime(self._fd, _TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
            raise OSError(ctypes.get_errno(), f"timerfd_settime: {os.strerror(ctypes.get_errno())}")

    def _on_ready(self) -> None:
        try:
            os.read(self._fd, 8)
        except BlockingIOError:
            return
        if self._future is not None and not self._future.done():
            self._future.set_result(None)

    def close(self) -> None:
        if self._fd < 0:
            return
        if self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(self._fd)
        os.close(self._fd)
        self._fd = -1


def _monotonic_is_clock_monotonic() -> bool:
    """The timerfd's clock is the one time.monotonic() reads (Linux)."""
    return time.get_clock_info("monotonic").implementation == "clock_gettime(CLOCK_MONOTONIC)"
