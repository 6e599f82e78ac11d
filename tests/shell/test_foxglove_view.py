"""plcd --foxglove: the live view serves the recording's telemetry channels over the Foxglove
WebSocket protocol, with the controller's estimate in them, and no viewer holds publishing up.

A client here speaks the protocol as Foxglove does (subprotocol ``foxglove.sdk.v1``, which the
SDK's server requires: the same protocol as ``foxglove.websocket.v1`` under a new name): it reads
``serverInfo`` and ``advertise``, sends ``subscribe`` and decodes binary ``messageData`` frames
(opcode 0x01, uint32 subscription id, uint64 log time, payload). Timing is compared with a
baseline on the same machine, never with a wall-clock number.
"""

from __future__ import annotations

import base64
import json
import math
import os
import socket
import struct
import time
from pathlib import Path
from typing import Any

import pytest

from plc_ctrl.config import load_config
from plc_ctrl.control.goals.move_joint import MoveJoint
from plc_ctrl.io.journal import write_journal_body
from plc_ctrl.io.record import CHANNELS
from plc_ctrl.shell.endpoint import ControlEndpoint
from plc_ctrl.shell.foxglove_view import (TOPICS, FoxgloveView, ViewError, foxglove_problem, parse_address,
                                          sample_from_telemetry)
from plc_ctrl.shell.live import telemetry
from plc_ctrl.shell.recording import RecordTap, record_sample
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep
from tests.shell.test_api import until
from tests.conftest import assert_angles_equal, config_path

pytest.importorskip("foxglove", reason="the live view needs the Foxglove SDK: pip install 'foxglove-sdk>=0.30,<0.31'")
ws_sync = pytest.importorskip("websockets.sync.client", reason="the test's client: pip install websockets")

ARM = config_path("five_unit_arm.yaml")
WAIT_S = 30.0  # bounds, not expectations
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
RED = {"r": 0.9, "g": 0.1, "b": 0.1, "a": 1.0}
GREEN = {"r": 0.2, "g": 0.7, "b": 0.3, "a": 1.0}


class Viewer:
    """A Foxglove WebSocket client: the server's hello, its channels, subscriptions, messages."""

    def __init__(self, port: int, host: str = "127.0.0.1"):
        self.ws = ws_sync.connect(f"ws://{host}:{port}", subprotocols=SUBPROTOCOLS, proxy=None,
                                  open_timeout=WAIT_S, max_size=None).__enter__()  # (closed by close)
        assert self.ws.subprotocol in SUBPROTOCOLS
        self.info = json.loads(self.ws.recv(timeout=WAIT_S))
        assert self.info["op"] == "serverInfo"
        self.channels: dict[str, dict[str, Any]] = {}
        while set(self.channels) < set(TOPICS):
            msg = json.loads(self.ws.recv(timeout=WAIT_S))
            if msg["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in msg["channels"]})
        self.topic_of: dict[int, str] = {}

    def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sid = len(self.topic_of) + 1
            self.topic_of[sid] = topic
            subs.append({"id": sid, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def message(self, timeout_s: float = WAIT_S) -> tuple[str, int, dict[str, Any]]:
        """The next messageData: (topic, log time ns, body)."""
        deadline = time.monotonic() + timeout_s
        while True:
            frame = self.ws.recv(timeout=max(0.0, deadline - time.monotonic()))
            if isinstance(frame, bytes) and frame[0] == 0x01:
                sid, t_ns = struct.unpack_from("<IQ", frame, 1)
                return self.topic_of[sid], t_ns, json.loads(frame[13:])

    def until(self, want, timeout_s: float = WAIT_S) -> dict[str, Any]:
        """Messages until ``want(topic, body)``; the last body of each topic seen."""
        last: dict[str, Any] = {}
        deadline = time.monotonic() + timeout_s
        while True:
            topic, _, body = self.message(max(0.0, deadline - time.monotonic()))
            last[topic] = body
            if want(topic, body):
                return last

    def close(self) -> None:
        self.ws.close()


class StuckViewer:
    """A viewer that connects, subscribes and then never reads again (a frozen laptop): a raw
    socket with a small receive buffer, so the server's writes to it stop soon."""

    RCVBUF = 32768

    def __init__(self, port: int, channel_ids: list[int]):
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.RCVBUF)
        self.sock.settimeout(WAIT_S)
        self.sock.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           f"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)  # the response, and not a byte more
        assert head.startswith(b"HTTP/1.1 101"), head
        subscribe = json.dumps({"op": "subscribe", "subscriptions": [{"id": i + 1, "channelId": c}
                                                                      for i, c in enumerate(channel_ids)]}).encode()
        self.sock.sendall(_client_frame(subscribe))

    def has_message_data(self) -> bool:
        """Whether a messageData frame waits in its receive queue (looked at, never read)."""
        try:
            data = self.sock.recv(1 << 20, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        except BlockingIOError:
            return False
        i = 0
        while i + 2 <= len(data):
            opcode, n = data[i] & 0x0F, data[i + 1] & 0x7F
            i += 2
            if n == 126:
                n, i = struct.unpack_from(">H", data, i)[0], i + 2
            elif n == 127:
                n, i = struct.unpack_from(">Q", data, i)[0], i + 8
            if opcode == 0x2 and i < len(data) and data[i] == 0x01:
                return True
            i += n
        return False

    def close(self) -> None:
        self.sock.close()


def _client_frame(payload: bytes) -> bytes:
    """One masked text frame, as a client must send."""
    mask = os.urandom(4)
    n = len(payload)
    head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n))
    return head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


def _doubted_state_dir(tmp_path: Path, q_deg: list[float], uncertain_joint: int) -> Path:
    state = tmp_path / "state"
    state.mkdir(mode=0o700)
    write_journal_body(state, {"robot": "five_unit_arm", "q_deg": {"arm": q_deg}, "in_motion": {},
                               "uncertain": {"arm": {str(uncertain_joint): {"reason": "a test's doubt", "t": 0.0}}}})
    return state


@pytest.fixture
def view():
    v = FoxgloveView(load_config(ARM), "127.0.0.1:0")
    yield v
    v.close()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A lockstep session of the arm that starts with joint 3 uncertain and moves joint 4, its
    recording's items kept as the control process sends them to the service process."""
    cfg = load_config(ARM)
    session = Session(cfg, SessionOptions(state_dir=_doubted_state_dir(tmp_path_factory.mktemp("run"),
                                                                       [0.0, 36.0, 72.0, 0.0, 0.0], 3)))
    items: list[tuple] = []
    RecordTap(session, items.append, events=False)
    session.submit([MoveJoint("arm", 4, math.radians(-36))])
    try:
        result = run_lockstep(session, 60.0)
        tel, snapshot = telemetry(session), ControlEndpoint(session).snapshot()
        now = record_sample(session, session.now_s)
    finally:
        session.close()
    assert result["goals_done"] == 1 and result["uncertain_joints"] == [3]
    return cfg, items, result, tel, snapshot, now


def _subscribed(view: FoxgloveView, *topics: str) -> bool:
    return all(view.channels[t].has_sinks() for t in topics)


# -- the channels ------------------------------------------------------------------------------
def test_the_view_advertises_the_recordings_telemetry_channels_and_schemas(view):
    v = Viewer(view.port)
    try:
        assert set(v.channels) == set(TOPICS) and set(TOPICS) <= set(CHANNELS)
        for topic, c in v.channels.items():
            name, schema = CHANNELS[topic]
            assert (c["encoding"], c["schemaName"], c["schemaEncoding"]) == ("json", name, "jsonschema")
            assert json.loads(c["schema"]) == schema
        assert v.channels["/plc/scene"]["schemaName"] == "foxglove.SceneUpdate"
        assert view.url == f"ws://127.0.0.1:{view.port}" and view.port > 0
    finally:
        v.close()


def test_estimate_and_scene_over_the_wire_are_the_controllers(view, run):
    cfg, items, result, _, _, _ = run
    v = Viewer(view.port)
    try:
        v.subscribe("/plc/estimate", "/plc/scene", "/plc/state")
        until(lambda: _subscribed(view, "/plc/estimate", "/plc/scene", "/plc/state"))
        view.on_record(items)  # as service.py hands them on
        t_last, s_last = [item[1:] for item in items if item[0] == "sample"][-1]
        last = v.until(lambda topic, body: topic == "/plc/estimate" and body["t"] == t_last)
        assert "/plc/scene" in last and "/plc/state" in last
    finally:
        v.close()
    est = last["/plc/estimate"]["chains"]["arm"]
    assert_angles_equal(est["q_deg"], result["q_deg_estimated"])  # what the controller estimates
    assert_angles_equal(est["q_deg"], [0.0, 36.0, 72.0, -36.0, 0.0])
    assert est["known"] == [True, True, False, True, True] and est["uncertain"] == {"3": "a test's doubt"}
    scene = last["/plc/scene"]["entities"][0]
    assert scene["id"] == "chain/arm" and scene["frame_id"] == "plc_base"
    points = scene["lines"][0]["points"]
    assert len(points) == 5 + 2  # base, five unit exits, tool tip
    assert [points[-1][k] for k in "xyz"] == pytest.approx([x / 1000 for x in result["tip_mm"]], abs=1e-6)
    assert [s["color"] for s in scene["spheres"]] == [GREEN, GREEN, RED, GREEN, GREEN]  # joint 3 uncertain
    assert last["/plc/state"] == {"t": t_last, "state": s_last["state"], "fault": None,
                                  "all_locked": s_last["all_locked"]}


def test_events_go_out_as_they_come(view):
    v = Viewer(view.port)
    try:
        v.subscribe("/plc/events")
        until(lambda: _subscribed(view, "/plc/events"))
        view.on_events([{"t": 1.5, "ts": time.time(), "event": "goal_done", "level": "info", "goal": 1}])
        topic, t_ns, body = v.message()
    finally:
        v.close()
    assert topic == "/plc/events" and body["event"] == "goal_done" and body["goal"] == 1 and t_ns > 0


def test_without_a_recording_telemetry_and_the_snapshot_make_the_same_messages(run):
    """The API's telemetry sample (one chain's fields plain) and the newest snapshot stand in
    for the recording's sample: the same estimate, the same scene."""
    from plc_ctrl.io.record import SampleTopics

    cfg, _, _, tel, snapshot, now = run
    made = sample_from_telemetry(cfg, tel, snapshot)
    a = dict(SampleTopics(cfg).messages(now["t"], now, 0))
    b = dict(SampleTopics(cfg).messages(made["t"], made, 0))
    assert b["/plc/estimate"] == a["/plc/estimate"] and b["/plc/state"] == a["/plc/state"]
    assert b["/plc/tension"] == a["/plc/tension"] and b["/plc/shaft"] == a["/plc/shaft"]
    pa = a["/plc/scene"]["entities"][0]["lines"][0]["points"]
    pb = b["/plc/scene"]["entities"][0]["lines"][0]["points"]
    assert [p[k] for p in pb for k in "xyz"] == pytest.approx([p[k] for p in pa for k in "xyz"], abs=1e-9)
    assert b["/plc/scene"]["entities"][0]["spheres"] == a["/plc/scene"]["entities"][0]["spheres"]
    reasonless = sample_from_telemetry(cfg, tel, None)  # no snapshot yet: still red, the reason to come
    assert reasonless["uncertain"] == {"arm": [3]} and "3" in reasonless["reasons"]["arm"]


def test_once_the_recordings_samples_come_telemetry_is_not_shown_twice(view, run):
    cfg, items, _, tel, snapshot, _ = run
    v = Viewer(view.port)
    try:
        v.subscribe("/plc/state")
        until(lambda: _subscribed(view, "/plc/state"))
        view.on_telemetry(tel, snapshot)
        assert v.message()[0] == "/plc/state" and view.published == 1
        view.on_record([item for item in items if item[0] == "sample"][:1])
        view.on_telemetry(tel, snapshot)
        assert view.published == 2 and view.from_record
    finally:
        v.close()


# -- a viewer never holds publishing up ------------------------------------------------------------
def _workload(run, n: int, event_bytes: int) -> list[tuple[float, dict[str, Any], dict[str, Any]]]:
    """n samples of a robot in motion (every one a new scene: the most the view sends), each
    with a large event, so that what goes out is far more than any socket buffers hold."""
    now = run[5]
    out = []
    for k in range(n):
        s = dict(now, t=now["t"] + k * 0.02, q_rad={"arm": [q + 1e-4 * k for q in now["q_rad"]["arm"]]})
        out.append((s["t"], s, {"t": s["t"], "ts": 0.0, "event": "test_padding", "level": "debug",
                                "padding": "x" * event_bytes}))
    return out


def _publish(view: FoxgloveView, work) -> float:
    t0 = time.perf_counter()
    for t, s, e in work:
        view.sample(t, s)
        view.on_events([e])
    return time.perf_counter() - t0


def _kernel_buffers() -> int:
    """The most a peer's socket buffers can hold of what is sent to it (send side + receive side)."""
    try:
        wmem = int(Path("/proc/sys/net/ipv4/tcp_wmem").read_text().split()[2])
    except (OSError, IndexError, ValueError):
        wmem = 4 << 20
    return wmem + 2 * StuckViewer.RCVBUF


@pytest.mark.slow
def test_a_viewer_that_never_reads_does_not_stall_publishing(run):
    """A stuck viewer, subscribed to everything, costs publishing no more than a few times what
    one reading viewer costs (same machine, same messages), and the reading viewer still gets
    the newest message: the server skips what the stuck one cannot take (its own threads, a
    bounded backlog)."""
    cfg = run[0]
    n = 600
    work = _workload(run, n, event_bytes=2 * _kernel_buffers() // n + 1)  # twice what its buffers hold
    last_t = work[-1][0]

    def newest(topic: str, body: dict[str, Any]) -> bool:
        return topic == "/plc/estimate" and body["t"] == last_t

    view = FoxgloveView(cfg, "127.0.0.1:0")
    reader = stuck = None
    try:
        reader = Viewer(view.port)
        reader.subscribe(*TOPICS)
        until(lambda: _subscribed(view, *TOPICS))
        baseline = []
        for _ in range(2):
            baseline.append(_publish(view, work))
            reader.until(newest)

        stuck = StuckViewer(view.port, [c["id"] for c in reader.channels.values()])
        until(lambda: _publish(view, work[:1]) is not None and stuck.has_message_data())  # its subscription holds
        stalled = []
        for _ in range(2):
            stalled.append(_publish(view, work))
            assert newest("/plc/estimate", reader.until(newest)["/plc/estimate"])  # the reader still gets the newest
        assert max(stalled) < 5 * max(baseline), (stalled, baseline)
    finally:
        for client in (stuck, reader):
            if client is not None:
                client.close()
        view.close()


# -- plcd's side -------------------------------------------------------------------------------------
def test_the_address_and_what_plcd_refuses_in_one_line():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for bad in ("", "x", "host:", ":80", "70000", "::1:80"):
        with pytest.raises(ValueError, match="--foxglove"):
            parse_address(bad)
    assert foxglove_problem(None) is None and foxglove_problem("127.0.0.1:0") is None
    assert "lockstep" in foxglove_problem("8765", lockstep=True)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        problem = foxglove_problem(f"127.0.0.1:{port}")
        assert problem.startswith(f"--foxglove 127.0.0.1:{port}: cannot listen there") and "\n" not in problem
        with pytest.raises(ViewError, match="cannot serve"):
            FoxgloveView(load_config(ARM), f"127.0.0.1:{port}")


def test_a_missing_sdk_is_one_line_naming_the_pip_install(monkeypatch):
    import importlib.util
    import sys

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "foxglove" else real(name, *a))
    problem = foxglove_problem("8765")
    assert problem == "--foxglove: the Foxglove SDK is not installed: pip install 'foxglove-sdk>=0.30,<0.31'"
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove → ImportError
    with pytest.raises(ViewError, match=r"pip install 'foxglove-sdk>=0.30,<0.31'"):
        FoxgloveView(load_config(ARM), "127.0.0.1:0")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
@pytest.mark.parametrize("fed_by", ["telemetry", "recording"])
def test_plcd_serves_the_live_view_from_its_service_process(tmp_path, fed_by):
    """A real-time plcd --sim --foxglove (fed by the API's telemetry, or with --record by the
    recording's samples): the estimate and the scene a viewer gets are what the API's status
    says, before and after a move."""
    from tests.shell.test_api import Plcd

    state = _doubted_state_dir(tmp_path, [0.0, 36.0, 72.0, 0.0, 0.0], 3)
    port = _free_port()
    record = ["--record", str(tmp_path / "r")] if fed_by == "recording" else []
    d = Plcd(state, "--foxglove", f"127.0.0.1:{port}", *record)
    try:
        api = d.api()
        status = d.wait_state(api, "IDLE")
        v = until(lambda: _connect(port))
        stuck = StuckViewer(port, [c["id"] for c in v.channels.values()])  # there all along, never reading
        v.subscribe("/plc/estimate", "/plc/scene")
        last = v.until(lambda topic, body: topic == "/plc/scene")  # (sent at least once a second)
        est = v.until(lambda topic, body: topic == "/plc/estimate")["/plc/estimate"]["chains"]["arm"]
        assert_angles_equal(est["q_deg"], status["q_deg_estimated"])
        assert est["known"] == [True, True, False, True, True] and est["uncertain"] == {"3": "a test's doubt"}
        assert [s["color"] for s in last["/plc/scene"]["entities"][0]["spheres"]] == [GREEN, GREEN, RED, GREEN, GREEN]
        n = api.result("submit", steps=[{"move_joint": {"joint": 4, "q_deg": -36}}])["submission"]
        assert api.result("wait", submission=n)["ok"]
        status = api.result("status")
        est = v.until(lambda topic, body: topic == "/plc/estimate"
                      and abs((body["chains"]["arm"]["q_deg"][3] + 36.0 + 180.0) % 360.0 - 180.0) < 1e-6
                      )["/plc/estimate"]["chains"]["arm"]
        assert_angles_equal(est["q_deg"], status["q_deg_estimated"])
        v.close()
        api.result("stop")
        rc, r = d.finish()
        assert rc == 0 and r["state"] == "STOPPED"
        stuck.close()
    finally:
        d.kill()
    events = [json.loads(line) for line in (state / "events.jsonl").read_text().splitlines()]
    assert {"event": "foxglove_serving", "url": f"ws://127.0.0.1:{port}"}.items() <= next(
        e for e in events if e["event"] == "foxglove_serving").items()
    assert not [e for e in events if e["event"] in ("service_fell_behind", "foxglove_failed")]


def _connect(port: int) -> Viewer | None:
    try:
        return Viewer(port)
    except OSError:
        return None


def test_plcd_refuses_a_live_view_it_cannot_serve_in_one_line(tmp_path):
    import subprocess
    import sys

    from tests.conftest import ROOT

    task = str(config_path("tasks/arm_reconfigure.yaml"))
    for args, said in ((["--run", task], "--foxglove: a lockstep run"), (["--foxglove", "x:y"], "the port must be")):
        argv = [sys.executable, "-m", "plc_ctrl.shell.daemon", "--config", str(ARM), "--sim", "--state-dir",
                str(tmp_path / "state"), *(["--foxglove", "8765"] if "--run" in args else []), *args]
        p = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=60)
        assert p.returncode == 2 and said in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
