"""The control process's end of the service process: start it, feed it, hear it, restart it.

The service process (``plc_ctrl.shell.service``) is a child started with one end of the channel
(``channel.py``). Everything here is non-blocking and bounded, so the tick can call it: ``serve``
reads at most ``COMMANDS_PER_TICK`` commands and has the endpoint answer them, ``publish`` queues
the tick's packet. A service process that dies is said once on stderr and in the log and started
again (after 1, 2, 4 … 30 s), the channel's outbox keeping the events meanwhile; a recording ends
with the process that wrote it. ``stop`` is called once the loop has ended (no tick to keep).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from typing import Any

from .channel import Channel, channel_pair

COMMANDS_PER_TICK = 16
FLUSH_EVERY_S = 0.01
LISTS = ("events", "replies", "outcomes", "record")
RESTART_BACKOFF_S = (1.0, 2.0, 4.0, 8.0, 16.0, 30.0)
STOP_TIMEOUT_S = 5.0
HEALTHY_S = 60.0  # a service process that ran this long: the next restart waits the shortest backoff again


class ServiceLink:
    def __init__(self, spec: dict[str, Any], log: Any):
        self.spec = dict(spec)
        self.log = log
        self.proc: subprocess.Popen | None = None
        self.channel: Channel | None = None
        self.starts = 0
        self.deaths: list[str] = []
        self._restart_at: float | None = None
        self._pending: dict[str, Any] = {}
        self._flush_due = 0.0
        self._backoff = 0
        self._started_at = 0.0

    def start(self) -> None:
        mine, theirs = channel_pair()
        fd = theirs.fileno()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "plc_ctrl.shell.service", "--channel-fd", str(fd)],
            pass_fds=(fd,), stdin=subprocess.DEVNULL, close_fds=True)
        theirs.close()
        outbox = self.channel.outbox if self.channel is not None else None
        self.channel = Channel(mine)
        if outbox:  # what the dead one never read
            self.channel.outbox.extend(outbox)
        self.channel.outbox.appendleft({"hello": {**self.spec, "control_pid": os.getpid(), "start": self.starts}})
        self.channel.flush()
        self.starts += 1
        self._started_at = time.monotonic()
        if self.spec.get("record_dir"):  # a recording cannot be continued by another process
            self.spec["recording_lost"] = self.spec.pop("record_dir")

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None and self.channel is not None and not self.channel.closed

    def serve(self, endpoint: Any) -> None:
        """The commands waiting (at most COMMANDS_PER_TICK), answered by the endpoint."""
        ch = self.channel
        if ch is None:
            return
        for _ in range(COMMANDS_PER_TICK):
            got = ch.recv(1)
            if not got:
                return
            heavy = False
            for rid, op, args in got[0].get("commands", ()):
                endpoint.reply_later(rid, endpoint.handle(op, args))
                heavy = heavy or "goals" in args
            if heavy:
                return  # a part of a submission's goals: enough for one tick

    def publish(self, packet: dict[str, Any] | None, now_mono: float) -> None:
        """Queue the tick's packet. What is not urgent (events, telemetry, the recording) is held
        and sent every FLUSH_EVERY_S: a send per tick cost the control process a syscall and a
        wake-up of the other process 500 times a second. Replies and ended submissions go at once."""
        ch = self.channel
        if ch is None:
            return
        if packet is not None:
            self._merge(packet)
        pending = self._pending
        if pending and ("replies" in pending or "outcomes" in pending or now_mono >= self._flush_due):
            if ch.dropped["packets"]:
                pending["dropped"] = dict(ch.dropped)
            self._pending = {}
            self._flush_due = now_mono + FLUSH_EVERY_S
            ch.put(pending)
        elif ch.outbox:
            ch.flush()

    def _merge(self, packet: dict[str, Any]) -> None:
        pending = self._pending
        for key, value in packet.items():
            if key in LISTS and key in pending:
                pending[key].extend(value)
            else:
                pending[key] = value  # the newest snapshot and sample replace the older ones

    def tend(self, now_mono: float) -> None:
        """Notice a dead service process and start another when its backoff has passed (cheap;
        called every tick)."""
        if self.proc is None:
            return
        if self._restart_at is None:
            if self.proc.poll() is None and self.channel is not None and not self.channel.closed:
                return
            code = self.proc.poll()
            why = f"exit {code}" if code is not None else "its channel closed"
            self.deaths.append(why)
            if now_mono - self._started_at >= HEALTHY_S:
                self._backoff = 0
            delay = RESTART_BACKOFF_S[min(self._backoff, len(RESTART_BACKOFF_S) - 1)]
            self._backoff += 1
            self._restart_at = now_mono + delay
            line = (f"plcd: the service process (API, event log, recording) ended ({why}): starting it again in "
                    f"{delay:g} s; the robot is not affected")
            _say(line)
            self.log({"event": "service_process_ended", "level": "error", "why": why, "restart_in_s": delay})
            if self.proc.poll() is None:
                self.proc.kill()
            return
        if now_mono >= self._restart_at:
            self._restart_at = None
            try:
                self.proc.wait(timeout=0)
            except subprocess.TimeoutExpired:
                return
            self.start()
            self.log({"event": "service_process_started", "level": "warning", "pid": self.proc.pid, "starts": self.starts})

    def stop(self, final: dict[str, Any] | None = None) -> None:
        """After the loop: the last packet, then ``bye``; wait (bounded) for the service process
        to write what it has and exit; kill it if it does not."""
        if self.proc is None or self.channel is None:
            return
        ch = self.channel
        if final is not None:
            self._merge(final)
        if self._pending:
            ch.put(self._pending)
            self._pending = {}
        ch.put({"bye": True})
        deadline = time.monotonic() + STOP_TIMEOUT_S
        while not ch.flush() and not ch.closed and time.monotonic() < deadline and self.proc.poll() is None:
            time.sleep(0.005)
        try:
            self.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            _say(f"plcd: the service process did not end within {STOP_TIMEOUT_S:g} s: killed")
            self.proc.kill()
            self.proc.wait(timeout=5)
        ch.close()


def _say(line: str) -> None:
    try:
        print(line, file=sys.stderr, flush=True)
    except OSError:
        pass  # a terminal that hung up
