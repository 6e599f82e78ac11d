"""How the control process keeps time, and what it measures of itself and of the machine.

``Pacer.wait_until(deadline)`` blocks on a timerfd armed for ``margin_s`` before the deadline
(an absolute ``time.monotonic()`` instant) and spins the rest. Measured here: a timerfd wakes
~50 µs late at the median (the kernel's timer slack); with a 50 µs margin the loop wakes on time
at the median and its spin costs ~3 % of a core at 500 Hz, where the 200 µs the loop used to
spin cost 10 %. Without timerfd (not Linux) it sleeps with ``time.sleep`` and a 1.5 ms margin.
A signal during the wait runs its handler and the wait goes on (PEP 475): handlers only set
flags, which the loop reads after the tick's wake-up.

``LoopTiming`` keeps per tick the lateness (woken after the deadline), the compute time and the
time spun, in arrays allocated up front (percentiles over the last ``window`` ticks, maxima over
the whole run), the overruns and skipped ticks, the process's CPU time over the wall time, and
``StealMeter``: the CPU time the hypervisor gave to others meanwhile (``/proc/stat``'s steal), so a
figure measured on a shared VM says what the machine did beside it. ``null_loop`` runs the same
pacer with nothing to do: the baseline a benchmark prints beside the loop.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import time
from typing import Any, Callable

import numpy as np

TIMERFD_MARGIN_S = 50e-6
SLEEP_MARGIN_S = 0.0015  # time.sleep wakes up to ~1 ms late here
_CLOCK_MONOTONIC = 1
_TFD_CLOEXEC, _TFD_TIMER_ABSTIME = 0o2000000, 1
_PR_SET_TIMERSLACK = 29


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _libc() -> Any:
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


def _monotonic_is_clock_monotonic() -> bool:
    return time.get_clock_info("monotonic").implementation == "clock_gettime(CLOCK_MONOTONIC)"


class Pacer:
    """Blocks until an absolute monotonic instant: timerfd to ``margin_s`` before it, then a spin."""

    def __init__(self, margin_s: float | None = None, use_timerfd: bool = True):
        self._fd = -1
        if use_timerfd and _monotonic_is_clock_monotonic():
            try:
                self._libc = _libc()
                self._fd = self._libc.timerfd_create(_CLOCK_MONOTONIC, _TFD_CLOEXEC)
                self._libc.prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0)  # 1 ns: wake when asked (this thread)
            except (OSError, AttributeError):
                self._fd = -1
        self.kind = "timerfd" if self._fd >= 0 else "sleep"
        default = TIMERFD_MARGIN_S if self._fd >= 0 else SLEEP_MARGIN_S
        self.margin_s = default if margin_s is None else margin_s
        self._spec = _Itimerspec()

    def wait_until(self, deadline_s: float) -> float:
        """Back at ``deadline_s`` (never before it); the time spun before it (s)."""
        wake = deadline_s - self.margin_s
        if time.monotonic() < wake:
            if self._fd >= 0:
                self._arm(wake)
                os.read(self._fd, 8)
            else:
                time.sleep(max(0.0, wake - time.monotonic()))
        spin_from = time.monotonic()
        while time.monotonic() < deadline_s:
            pass
        return max(0.0, deadline_s - spin_from)

    def _arm(self, t: float) -> None:
        value = self._spec.it_value
        value.tv_sec, value.tv_nsec = int(t), int((t % 1.0) * 1e9) or 1
        if self._libc.timerfd_settime(self._fd, _TFD_TIMER_ABSTIME, ctypes.byref(self._spec), None) != 0:
            raise OSError(ctypes.get_errno(), f"timerfd_settime: {os.strerror(ctypes.get_errno())}")

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def read_proc_stat() -> tuple[int, int] | None:
    """(steal, total) jiffies of all CPUs since boot, or None where /proc/stat has none."""
    try:
        with open("/proc/stat", "rb") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if len(fields) < 9 or fields[0] != b"cpu":
        return None
    values = [int(x) for x in fields[1:]]
    return values[7], sum(values[:8])  # guest time is already counted in user


class StealMeter:
    """What the hypervisor took between ``start`` and ``report``: steal as a % of all CPU time,
    and in cores (steal % × the CPU count)."""

    def __init__(self) -> None:
        self._start = read_proc_stat()

    def report(self) -> dict[str, Any]:
        end = read_proc_stat()
        if self._start is None or end is None or end[1] <= self._start[1]:
            return {"steal_percent": None, "steal_cores": None}
        share = (end[0] - self._start[0]) / (end[1] - self._start[1])
        return {"steal_percent": round(100.0 * share, 2), "steal_cores": round(share * (os.cpu_count() or 1), 3)}


class LoopTiming:
    PARTS = ("lateness", "compute", "spin")

    def __init__(self, period_s: float, window: int = 1 << 19):
        self.period_s = period_s
        self.ticks = 0
        self._s = np.zeros((len(self.PARTS), window))
        self._max_s = np.zeros(len(self.PARTS))
        self.overruns = 0
        self.skipped_ticks = 0
        self.waker = ""
        self.margin_s = 0.0
        self.grant: Any = None  # realtime.RealtimeGrant
        self.gc: Any = None  # gc_policy.GcPolicy
        self.longest_gap_s = 0.0  # the longest time between two ticks: what the nodes saw of a stall
        self._wall_s = self._cpu_s = 0.0
        self._steal: StealMeter | None = None
        self._steal_report: dict[str, Any] = {}
        self._mark: tuple[int, int, int, float, float, StealMeter] | None = None
        self._mark_report: dict[str, Any] = {}

    def start(self) -> None:
        self._wall_s, self._cpu_s = time.monotonic(), time.process_time()
        self._steal = StealMeter()

    @property
    def marked(self) -> bool:
        return self._mark is not None

    def mark(self) -> None:
        """From here on is what ``report()["since_ready"]`` covers (start-up left out)."""
        self._mark = (self.ticks, self.overruns, self.skipped_ticks, time.monotonic(), time.process_time(),
                      StealMeter())

    def stop(self) -> None:
        if self._mark is not None:
            k, overruns, skipped, wall0, cpu0, steal = self._mark
            wall = time.monotonic() - wall0
            self._mark_report = {"ticks": self.ticks - k, "overruns": self.overruns - overruns,
                                 "skipped_ticks": self.skipped_ticks - skipped,
                                 "cpu_percent": round(100.0 * (time.process_time() - cpu0) / wall, 1) if wall > 0 else None,
                                 **steal.report()}
        self._wall_s, self._cpu_s = time.monotonic() - self._wall_s, time.process_time() - self._cpu_s
        self._steal_report = self._steal.report() if self._steal is not None else {}

    def record(self, lateness_s: float, compute_s: float, spin_s: float) -> None:
        column = self._s[:, self.ticks % self._s.shape[1]]
        column[0], column[1], column[2] = lateness_s, compute_s, spin_s
        if lateness_s > self._max_s[0]:
            self._max_s[0] = lateness_s
        if compute_s > self._max_s[1]:
            self._max_s[1] = compute_s
        if spin_s > self._max_s[2]:
            self._max_s[2] = spin_s
        self.ticks += 1

    def recent_s(self, part: str, count: int) -> np.ndarray:
        """The last ``count`` (or fewer) samples of one part, oldest first."""
        n = min(self.ticks, self._s.shape[1], count)
        columns = np.arange(self.ticks - n, self.ticks) % self._s.shape[1]
        return self._s[self.PARTS.index(part), columns]

    def report(self) -> dict[str, Any]:
        n = min(self.ticks, self._s.shape[1])

        def pct(i: int) -> dict[str, float]:
            if not n:
                return {}
            a = self._s[i, :n] * 1e3
            return {"p50_ms": round(float(np.percentile(a, 50)), 3), "p99_ms": round(float(np.percentile(a, 99)), 3),
                    "max_ms": round(float(self._max_s[i]) * 1e3, 3)}

        out: dict[str, Any] = {"period_ms": round(self.period_s * 1e3, 3), "ticks": self.ticks}
        out.update({part: pct(i) for i, part in enumerate(self.PARTS)})
        out.update({
            "overruns": self.overruns, "skipped_ticks": self.skipped_ticks,
            "late_by_a_period": int(np.count_nonzero(self._s[0, :n] > self.period_s)),
            "cpu_percent": round(100.0 * self._cpu_s / self._wall_s, 1) if self._wall_s > 0 else None,
            "longest_gap_ms": round(self.longest_gap_s * 1e3, 3),
            "waker": self.waker, "margin_ms": round(self.margin_s * 1e3, 3), **self._steal_report})
        if n < self.ticks:
            out["percentiles_over_last_ticks"] = n
        if self._mark_report and self._mark is not None:
            since = dict(self._mark_report)
            first = self._mark[0]
            if self.ticks - first <= self._s.shape[1] and self.ticks > first:
                columns = np.arange(first, self.ticks) % self._s.shape[1]
                for i, part in enumerate(self.PARTS):
                    a = self._s[i, columns] * 1e3
                    since[part] = {"p50_ms": round(float(np.percentile(a, 50)), 3),
                                   "p99_ms": round(float(np.percentile(a, 99)), 3), "max_ms": round(float(a.max()), 3)}
                since["late_by_a_period"] = int(np.count_nonzero(self._s[0, columns] > self.period_s))
            out["since_ready"] = since
        if self.grant is not None:
            out["realtime"] = self.grant.report()
        if self.gc is not None:
            out["gc"] = self.gc.report()
        return out


def paced_loop(period_s: float, pacer: Pacer, timing: LoopTiming, tick: Callable[[float, float], bool]) -> None:
    """Call ``tick(now_s, next_wake_mono)`` at absolute deadlines every ``period_s`` until it
    returns False: ``now_s`` since the first deadline, ``next_wake_mono`` the monotonic instant
    the pacer next wakes (what is left before it is the tick's slack, for work that may wait: the
    GC). An overrun (a tick past the next deadline) is counted and the deadlines already gone are
    skipped, never bunched."""
    t0 = time.monotonic() + period_s
    k = 0
    previous = t0 - period_s
    timing.waker, timing.margin_s = pacer.kind, pacer.margin_s
    timing.start()
    try:
        while True:
            deadline = t0 + k * period_s
            spun = pacer.wait_until(deadline)
            woke = time.monotonic()
            go_on = tick(woke - t0, t0 + (k + 1) * period_s - pacer.margin_s)
            done = time.monotonic()
            timing.record(woke - deadline, done - woke, spun)
            if woke - previous > timing.longest_gap_s:
                timing.longest_gap_s = woke - previous
            previous = woke
            if not go_on:
                return
            k += 1
            if done > t0 + k * period_s:
                timing.overruns += 1
                missed = int((done - t0) / period_s) - k + 1
                timing.skipped_ticks += missed
                k += missed
    finally:
        timing.stop()


def null_loop(ticks: int, period_s: float, margin_s: float | None = None) -> dict[str, Any]:
    """The pacer alone, ``ticks`` ticks with nothing to do: what the machine gives any loop."""
    pacer = Pacer(margin_s)
    timing = LoopTiming(period_s, window=max(ticks, 1))
    left = [ticks]

    def tick(now_s: float, next_wake_mono: float) -> bool:
        left[0] -= 1
        return left[0] > 0

    try:
        paced_loop(period_s, pacer, timing, tick)
    finally:
        pacer.close()
    return timing.report()
