"""What runs beside the real-time tick, in the same asyncio loop: the API server and systemd's
notifications (READY=1 once the handshake is done, WATCHDOG=1 while ticks go on)."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plc_ctrl.io import sdnotify


@dataclass
class ServiceOptions:
    socket: Path | None = None  # serve the API here
    api: dict[str, Any] = field(default_factory=dict)  # ApiServer's keyword options (limits, in tests)


class Services:
    def __init__(self, session: Any, timing: Any, opts: ServiceOptions):
        self.session = session
        self.timing = timing
        self.opts = opts
        self.api = None
        self._tasks: list[asyncio.Task] = []

    async def start(self) -> "Services":
        if self.opts.socket is not None:
            from plc_ctrl.api import ApiServer

            self.api = ApiServer(self.session, self.opts.socket, self.timing, **self.opts.api)
            await self.api.start()
        if self.session.log is not None:
            self.session.log.listeners.append(self._on_event)
        period = sdnotify.watchdog_period_s()
        if period is not None:
            self._tasks.append(asyncio.get_running_loop().create_task(self._watchdog(period)))
        return self

    async def close(self) -> None:
        sdnotify.notify("STOPPING=1")
        if self.session.log is not None and self._on_event in self.session.log.listeners:
            self.session.log.listeners.remove(self._on_event)
        for t in self._tasks:
            t.cancel()
        if self.api is not None:
            await self.api.close()

    def _on_event(self, e: dict[str, Any]) -> None:
        if e.get("event") == "ready":  # the handshake is done: nodes identified, limits set, enabled
            sdnotify.notify(f"READY=1\nSTATUS=ready: {self.session.controller.state}")
        elif e.get("event") == "fault":
            sdnotify.notify(f"STATUS=FAULT: {self.session.controller.fault_reason}")

    async def _watchdog(self, period_s: float) -> None:
        """WATCHDOG=1 only while ticks advance: a stuck loop is killed and restarted by systemd."""
        c = self.session.controller
        last = -1
        while True:
            ticks = c.stats["ticks"]
            if ticks != last:
                sdnotify.notify("WATCHDOG=1")
                last = ticks
            await asyncio.sleep(period_s)


async def start_services(session: Any, timing: Any, opts: ServiceOptions | None) -> Services:
    return await Services(session, timing, opts or ServiceOptions()).start()
