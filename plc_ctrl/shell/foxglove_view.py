"""``plcd --foxglove [HOST:]PORT``: the robot live in Foxglove, from the service process.

A WebSocket server of the Foxglove SDK (``pip install 'foxglove-sdk>=0.30,<0.31'``, imported only
when asked for) serves the telemetry channels of the recording's ``telemetry.mcap``, with the same
schemas and the same messages (plc_ctrl/io/record.py's ``CHANNELS`` and ``SampleTopics``):
``/plc/state``, ``/plc/estimate`` (known or uncertain per joint), ``/plc/tension``, ``/plc/shaft``,
``/plc/events`` and ``/plc/scene`` (the backbone as a Foxglove ``SceneUpdate``, uncertain joints
red). Open Foxglove, connect to ``ws://127.0.0.1:PORT`` (Foxglove WebSocket), add a 3D panel.

It is fed by the service process (``service.py``) from the packets the recording and the API's
subscribers get: with ``--record``, the recording's own samples (50 Hz); without, the API's
telemetry samples, asked for at ``VIEW_HZ`` (with the newest status snapshot for what a telemetry
sample does not carry: the fault, whether all joints are locked, why a joint is uncertain — those
are at most one snapshot old, 0.5 s); events as they come.

Nothing here waits on a viewer: ``Channel.log`` hands the message to the SDK's server, which runs
on threads of its own and keeps at most ``BACKLOG`` messages for each client, dropping the oldest
for one that does not read (a stuck viewer is skipped; one whose control messages pile up is
disconnected). Messages are made only for channels someone is subscribed to. The control process
never knows the view is there.
"""

from __future__ import annotations

import importlib.util
import json
import math
import socket
import time
from typing import Any, Callable

from plc_ctrl.io.record import CHANNELS, TELEMETRY_HZ, SampleTopics
from plc_ctrl.jsonout import dumps_compact

DEFAULT_HOST = "127.0.0.1"
TOPICS = ("/plc/state", "/plc/estimate", "/plc/tension", "/plc/shaft", "/plc/events", "/plc/scene")
VIEW_HZ = TELEMETRY_HZ  # samples a second, as the recording's
BACKLOG = 256  # messages kept for a client that does not read (about a second of samples); the oldest go
SDK_PIP = "pip install 'foxglove-sdk>=0.30,<0.31'"
UNCERTAIN_WHY_LATER = "uncertain (its reason comes with the next status snapshot)"


class ViewError(Exception):
    """The view cannot be served; said in one line."""


def parse_address(text: str) -> tuple[str, int]:
    """``PORT``, ``HOST:PORT`` or ``[IPV6]:PORT`` → (host, port); host 127.0.0.1 unless given;
    port 0: any free one."""
    value = text.strip()
    host, sep, port_text = value.rpartition(":")
    if not sep:
        host, port_text = DEFAULT_HOST, value
    elif host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise ValueError(f"--foxglove {text}: an IPv6 address goes in brackets: [{host}]:{port_text}")
    if not host:
        raise ValueError(f"--foxglove {text}: no host before the colon (give PORT, or HOST:PORT)")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"--foxglove {text}: the port must be a number 0..65535 (give PORT, or HOST:PORT)") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"--foxglove {text}: the port must be 0..65535")
    return host, port


def sdk_missing() -> str | None:
    """One line when the Foxglove SDK is not installed (looked for, not imported)."""
    if importlib.util.find_spec("foxglove") is None:
        return f"the Foxglove SDK is not installed: {SDK_PIP}"
    return None


def foxglove_problem(value: str | None, lockstep: bool = False) -> str | None:
    """What is wrong with ``plcd --foxglove VALUE``, in one line, or None (checked by plcd before
    it starts: the address, the SDK, and that nothing listens there already)."""
    if value is None:
        return None
    if lockstep:
        return ("--foxglove: a lockstep run (--sim --run) has no service process to serve a live view: add "
                "--realtime, or record it (--record DIR) and open the recording in Foxglove")
    try:
        host, port = parse_address(value)
    except ValueError as e:
        return str(e)
    missing = sdk_missing()
    if missing:
        return f"--foxglove: {missing}"
    return _listen_problem(value, host, port)


def _listen_problem(value: str, host: str, port: int) -> str | None:
    if port == 0:
        return None
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError as e:
        return f"--foxglove {value}: unknown host {host!r}: {e.strerror or e}"
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # (as the SDK's server binds)
        try:
            s.bind(address)
        except OSError as e:
            return f"--foxglove {value}: cannot listen there: {e.strerror or e}"
    return None


def sample_from_telemetry(cfg: Any, tel: dict[str, Any], snapshot: dict[str, Any] | None) -> dict[str, Any]:
    """An API telemetry sample (plc_ctrl/shell/live.py: ``telemetry``; one chain's fields plain)
    and the newest status snapshot as a recording's sample (``record_sample``'s shape)."""
    one = tel.get("chain")

    def per_chain(v: Any) -> Any:
        return {one: v} if one is not None else v

    snap = snapshot or {}
    doubts = {(c, j): reason for c, j, reason, _ in (snap.get("estimate") or {}).get("doubts", ())}
    uncertain = per_chain(tel["uncertain_joints"])
    return {"t": tel["t"], "state": tel["state"], "fault": snap.get("fault"), "all_locked": snap.get("all_locked"),
            "q_rad": {k: [math.radians(x) for x in v] for k, v in per_chain(tel["q_deg_estimated"]).items()},
            "uncertain": uncertain,
            "reasons": {ch.name: {str(j): doubts.get((ch.name, j), UNCERTAIN_WHY_LATER) for j in uncertain[ch.name]}
                        for ch in cfg.chains},
            "tension_n": tel["tension_n"], "tendon_mm": tel["tendon_mm"], "shaft_rad": per_chain(tel["shaft_rad"])}


def _import_sdk() -> Any:
    try:
        import foxglove
    except ImportError as e:
        raise ViewError(f"the Foxglove SDK is not installed ({e}): {SDK_PIP}") from None
    return foxglove


class FoxgloveView:
    """The live view's server and channels. ``on_record`` (the recording's items), ``on_telemetry``
    (an API sample) and ``on_events`` publish; none of them waits on a viewer, and none raises:
    a failure is said once through ``on_error`` and the view stops publishing."""

    def __init__(self, cfg: Any, address: str, *, backlog: int = BACKLOG,
                 on_error: Callable[[str], None] | None = None):
        try:
            host, port = parse_address(address)
        except ValueError as e:
            raise ViewError(str(e)) from None
        foxglove = _import_sdk()
        self.cfg = cfg
        self.address = address
        self.on_error = on_error
        self.context = foxglove.Context()  # channels of this view only (not the SDK's global context)
        self.channels = {}
        for topic in TOPICS:
            name, schema = CHANNELS[topic]
            self.channels[topic] = foxglove.Channel(
                topic, schema=foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode()),
                message_encoding="json", context=self.context)
        try:
            self.server = foxglove.start_server(name=f"plcd {cfg.name}", host=host, port=port, context=self.context,
                                                message_backlog_size=backlog)
        except RuntimeError as e:
            raise ViewError(f"cannot serve at {host}:{port}: {e}") from None
        self.host = host
        self.port = self.server.port
        self.topics = SampleTopics(cfg)
        self.wall0: float | None = None  # log times are wall0 + controller time, as the recording's
        self.from_record = False  # the recording's samples came: the API's telemetry is not used
        self.published = 0
        self.failed: str | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    # -- what the service process hands on ------------------------------------------------------
    def on_record(self, items: list[tuple]) -> None:
        """The recording's items: its samples (and the session's wall clock); ticks are not shown."""
        for item in items:
            kind = item[0]
            if kind == "sample":
                self.from_record = True
                self.sample(item[1], item[2])
            elif kind == "session" and self.wall0 is None:
                self.wall0 = item[2]["wall0"]

    def on_telemetry(self, tel: dict[str, Any], snapshot: dict[str, Any] | None) -> None:
        if not self.from_record and self._live():
            self._guarded(lambda: self.sample(tel["t"], sample_from_telemetry(self.cfg, tel, snapshot)))

    def on_events(self, events: list[dict[str, Any]]) -> None:
        channel = self.channels["/plc/events"]
        if self.failed is None and events and channel.has_sinks():
            self._guarded(lambda: self._events(channel, events))

    def sample(self, t: float, s: dict[str, Any]) -> None:
        """One sample (``record_sample``'s shape) on the sample topics with a subscriber."""
        if self._live():
            self._guarded(lambda: self._sample(t, s))

    def close(self) -> None:
        try:
            self.server.stop()
        except Exception:
            pass

    # -- inside ---------------------------------------------------------------------------------
    def _live(self) -> bool:
        return self.failed is None and any(c.has_sinks() for c in self.channels.values())

    def _sample(self, t: float, s: dict[str, Any]) -> None:
        for topic, body in self.topics.messages(t, s, self._ns(t)):
            channel = self.channels[topic]
            if channel.has_sinks():
                self._log(channel, t, body)

    def _events(self, channel: Any, events: list[dict[str, Any]]) -> None:
        for e in events:
            self._log(channel, e.get("t") or 0.0, e)

    def _ns(self, t_s: float) -> int:
        if self.wall0 is None:
            self.wall0 = time.time() - t_s
        return int(round((self.wall0 + t_s) * 1e9))

    def _log(self, channel: Any, t_s: float, body: Any) -> None:
        channel.log(dumps_compact(body).encode(), log_time=self._ns(t_s))
        self.published += 1

    def _guarded(self, publish: Callable[[], Any]) -> None:
        try:
            publish()
        except Exception as e:  # a view that fails must not take the service process down: it stops
            self.failed = f"{type(e).__name__}: {e}: the live view stopped publishing"
            if self.on_error is not None:
                self.on_error(self.failed)
