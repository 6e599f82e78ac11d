"""The service process: everything of plcd that is not the tick.

Started by the control process (``service_link.py``) with one end of the channel. It serves the
API (``plc_ctrl/shell/api.py``), runs dry runs in a worker process with a time limit
(``dryrun_worker.py``), writes the event log (``io/eventlog.py``) and the recording
(``io/record.py``'s writer), and fans out events and telemetry to subscribers (and, with ``plcd
--foxglove``, to Foxglove: ``foxglove_view.py``) — all from what the control process sends it:
per tick at most one packet of events, replies, ended submissions, a status snapshot, a
telemetry sample and recording items. Its commands go back the same way and are answered
between two ticks.

Signals: SIGINT and SIGHUP are the control process's (a terminal's Ctrl-C or hang-up reaches the
whole process group: plcd decides); SIGTERM ends this process cleanly; it also ends when the
control process does (the channel closes; PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import os
import signal
import socket
import sys
import time
from typing import Any

from .channel import REOPEN_MARK, Channel
from .replies import ApiError

LOST_SAID_EVERY_S = 5.0


class Service:
    def __init__(self, channel: Channel):
        self.channel = channel
        self.hello: dict[str, Any] = {}
        self.info: dict[str, Any] = {}
        self.snapshot: dict[str, Any] | None = None
        self.snapshot_version = 0
        self.snapshot_at = 0.0
        self.log_out: Any = None
        self.recorder: Any = None
        self.view: Any = None  # plcd --foxglove: foxglove_view.FoxgloveView
        self.api: Any = None
        self.dry_runner: Any = None
        self._replies: dict[int, asyncio.Future] = {}
        self._ids = itertools.count(1)
        self._telemetry_hz = 0.0
        self._api_hz = 0.0  # what the API's subscribers ask for
        self._view_hz = 0.0  # what the live view asks for (without a recording's samples)
        self._done = asyncio.Event()
        self._writer_on = False
        self._api_task: asyncio.Task | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.lost_said: dict[str, int] = {}
        self._lost_said_at = -LOST_SAID_EVERY_S

    # -- the link the API uses ------------------------------------------------------------------
    async def command(self, op: str, **args: Any) -> dict[str, Any]:
        rid = next(self._ids)
        future = asyncio.get_running_loop().create_future()
        self._replies[rid] = future
        self._send({"commands": [(rid, op, args)]})
        from plc_ctrl.shell.api import COMMAND_TIMEOUT_S

        try:
            return await asyncio.wait_for(future, COMMAND_TIMEOUT_S)
        except asyncio.TimeoutError:
            raise ApiError(f"the control process did not answer {op!r} within {COMMAND_TIMEOUT_S:g} s", "internal") from None
        finally:
            self._replies.pop(rid, None)

    def set_telemetry_hz(self, hz: float) -> None:
        self._api_hz = hz
        hz = max(hz, self._view_hz)
        if hz != self._telemetry_hz:
            self._telemetry_hz = hz
            self._send({"commands": [(None, "telemetry", {"hz": hz})]})

    def log(self, event: str, level: str = "info", **fields: Any) -> None:
        """An event of the service process's own, in the same log and streams as the tick's."""
        t = self.snapshot["t"] if self.snapshot else 0.0
        e = {"t": t, "ts": round(time.time(), 6), "event": event, "level": level, **fields}
        self._events([e])

    def _send(self, packet: dict[str, Any]) -> None:
        self.channel.put(packet)
        self._want_write()

    def _want_write(self) -> None:
        loop = asyncio.get_running_loop()
        if self.channel.outbox and not self._writer_on:
            loop.add_writer(self.channel.sock, self._flush)
            self._writer_on = True

    def _flush(self) -> None:
        if self.channel.flush() or self.channel.closed:
            asyncio.get_running_loop().remove_writer(self.channel.sock)
            self._writer_on = False

    # -- what the control process sends ---------------------------------------------------------
    def _on_readable(self) -> None:
        for packet in self.channel.recv(256):
            self._dispatch(packet)
        if self.channel.closed:
            self._done.set()

    def _dispatch(self, p: dict[str, Any]) -> None:
        if "hello" in p:
            self.hello = p["hello"]
            self._setup()
            self._api_task = asyncio.get_running_loop().create_task(self._start_api())
        if "snapshot" in p:
            self.snapshot = p["snapshot"]
            self.snapshot_version += 1
            self.snapshot_at = time.monotonic()
        if "events" in p:
            self._events(p["events"])
        for rid, reply in p.get("replies", ()):
            future = self._replies.get(rid)
            if future is not None and not future.done():
                future.set_result(reply)
        if "outcomes" in p and self.api is not None:
            self.api.on_outcomes(p["outcomes"])
        if "sample" in p and self.api is not None:
            self.api.on_sample(p["sample"])
        if "sample" in p and self.view is not None:
            self.view.on_telemetry(p["sample"], self.snapshot)
        if "record" in p and self.view is not None:
            self.view.on_record(p["record"])
        if "record" in p and self.recorder is not None:
            for item in p["record"]:
                self.recorder.put(item)
        if "dropped" in p:
            self._said_lost(p["dropped"])
        if p.get("bye"):
            self._done.set()

    def _events(self, events: list[dict[str, Any]]) -> None:
        if self.log_out is not None:
            for e in events:  # (in order: the reopen goes into the writer's queue between two lines)
                if e.pop(REOPEN_MARK, False):
                    self.log_out.reopen()
                self.log_out.write(e)
        if self.api is not None:
            self.api.on_events(events)
        if self.view is not None:
            self.view.on_events(events)
        if self.recorder is not None:
            for e in events:
                self.recorder.put(("event", e.get("t") or 0.0, e))

    def _said_lost(self, dropped: dict[str, int]) -> None:
        """What the control process dropped while this process did not read: said at most every
        LOST_SAID_EVERY_S (an episode is one line, not one a packet)."""
        now = time.monotonic()
        if now - self._lost_said_at < LOST_SAID_EVERY_S:
            return
        new = {k: n - self.lost_said.get(k, 0) for k, n in dropped.items() if n > self.lost_said.get(k, 0)}
        if new:
            self._lost_said_at = now
            self.lost_said.update(dropped)
            self.log("service_fell_behind", level="warning", lost=new,
                     why="the control process dropped what this process did not read in time")

    # -- life -----------------------------------------------------------------------------------
    def _setup(self) -> None:
        """The log, the recording and the dry runner, before the packets that follow the hello."""
        from pathlib import Path

        from plc_ctrl.io.eventlog import EventLog

        from .dryrun_worker import DryRunner

        h = self.hello
        if h.get("cpus") and hasattr(os, "sched_setaffinity"):
            try:  # off the control loop's CPU, when plcd --cpu pinned it
                os.sched_setaffinity(0, set(h["cpus"]))
            except OSError:
                pass
        self.info = {"robot": h["robot"], "config_path": h["config_path"], "control_pid": h["control_pid"],
                     "control_rate_hz": h["control_rate_hz"]}
        self.log_out = EventLog(Path(h["log_path"]) if h["log_path"] else None, h["log_level"])
        cfg = None
        if h.get("record_dir") or h.get("foxglove"):
            from plc_ctrl.config import parse_config
            from plc_ctrl.reader import parse_yaml

            cfg = parse_config(parse_yaml(h["config_text"], h["config_path"]), h["config_path"])
        if h.get("record_dir"):
            from plc_ctrl.io.record import RecordWriter

            self.recorder = RecordWriter(Path(h["record_dir"]), cfg, h["record_channel"], on_error=self._recording_failed)
        if h.get("foxglove"):
            self._start_view(cfg)
        if h.get("recording_lost"):
            self.log("recording_ended", level="warning", record_dir=h["recording_lost"],
                     why="the service process that wrote it ended; a recording is not continued by another")
        self.dry_runner = DryRunner(h["config_path"], h["config_text"], h["dry_run_limit_s"])

    def _start_view(self, cfg: Any) -> None:
        """plcd --foxglove: the live view, fed by the recording's samples when the control process
        records (its tap runs for as long as that process does), else by telemetry at VIEW_HZ.
        One that cannot start is said; the rest of plcd goes on."""
        from .foxglove_view import VIEW_HZ, FoxgloveView, ViewError

        where = self.hello["foxglove"]
        try:
            self.view = FoxgloveView(cfg, where, on_error=self._view_failed)
        except ViewError as e:
            _say(f"plcd: --foxglove {where}: {e}")
            self.log("foxglove_failed", level="error", address=where, error=str(e))
            return
        _say(f"plcd: live view for Foxglove at {self.view.url}")
        self.log("foxglove_serving", url=self.view.url)
        if not (self.hello.get("record_dir") or self.hello.get("recording_lost")):
            self._view_hz = VIEW_HZ
            self.set_telemetry_hz(self._api_hz)

    def _view_failed(self, why: str) -> None:
        _say(f"plcd: --foxglove {self.hello.get('foxglove')}: {why}")
        self.log("foxglove_failed", level="error", error=why)

    def _recording_failed(self, why: str) -> None:
        """From the writer's thread: said in the log (and on stderr) as it happens, once."""
        loop = self._loop
        line = f"plcd: --record {self.hello.get('record_dir')}: {why}"
        try:
            print(line, file=sys.stderr, flush=True)
        except OSError:
            pass
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(lambda: self.log("recording_failed", level="error", error=why))

    async def _start_api(self) -> None:
        from pathlib import Path

        h = self.hello
        if h.get("socket"):
            from plc_ctrl.shell.api import ApiServer

            self.api = ApiServer(self, Path(h["socket"]), allowed_uid=h.get("uid"), **h.get("api", {}))
            await self.api.start()
            try:
                await self.dry_runner.start()  # warm, before the first submit
            except ApiError as e:  # the next submit starts one again
                self.log("dry_run_worker_failed", level="warning", error=str(e))

    async def run(self) -> int:
        loop = self._loop = asyncio.get_running_loop()
        loop.add_reader(self.channel.sock, self._on_readable)
        loop.add_signal_handler(signal.SIGTERM, self._done.set)
        await self._done.wait()
        loop.remove_reader(self.channel.sock)
        await self._close()
        return 0

    async def _close(self) -> None:
        """Everything ends in a bounded time: the worker killed first, the start-up cancelled,
        clients cut off, the recording and the log finished."""
        if self.dry_runner is not None:
            self.dry_runner.kill()
        if self._api_task is not None and not self._api_task.done():
            self._api_task.cancel()
            try:
                await self._api_task
            except BaseException:
                pass
        if self.api is not None:
            await self.api.close()
        if self.dry_runner is not None:
            await self.dry_runner.close()
        if self.view is not None:
            self.view.close()
        if self.recorder is not None:
            for problem in self.recorder.close()[1:]:  # (the first was said when it happened)
                print(f"plcd: --record {self.hello.get('record_dir')}: {problem}", file=sys.stderr)
        if self.log_out is not None:
            self.log_out.close()


def _say(line: str) -> None:
    try:
        print(line, file=sys.stderr, flush=True)
    except OSError:
        pass  # a terminal that hung up


def _die_with_parent() -> None:
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="plcd-service", description="plcd's service process (started by plcd)")
    p.add_argument("--channel-fd", type=int, required=True)
    args = p.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    from plc_ctrl.shell.signals import unblock_in_child

    unblock_in_child()  # (plcd's loop defers them: this process acts on its own)
    _die_with_parent()
    sock = socket.socket(fileno=args.channel_fd)
    if os.getppid() == 1:
        return 0  # the control process is already gone
    code = asyncio.run(_run(Service(Channel(sock))))
    sys.stderr.flush()
    os._exit(code)  # what is written is written: nothing left to wait on at the interpreter's exit


async def _run(service: Service) -> int:
    asyncio.get_running_loop().set_exception_handler(_quiet_at_the_end)
    return await service.run()


def _quiet_at_the_end(loop: asyncio.AbstractEventLoop, context: dict) -> None:
    """A connection cut off as the service ends says nothing; anything else as asyncio would."""
    if isinstance(context.get("exception"), (asyncio.CancelledError, ConnectionError)):
        return
    loop.default_exception_handler(context)


if __name__ == "__main__":
    sys.exit(main())
