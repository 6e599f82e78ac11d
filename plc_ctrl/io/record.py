"""``plcd --record DIR``: what crossed the bus, and what the robot did, in files stock tools read.

- ``DIR/can.log``: every frame the host read or sent, candump log format (python-can's
  ``CanutilsLogWriter``; ``R`` read, ``T`` sent), stamped ``wall0 + t`` (t: controller time).
  ``plc dbc --config C`` writes the DBC that decodes it (``python -m cantools decode``).
- ``DIR/telemetry.mcap``: JSON channels (JSON-schema) — ``/plc/state``, ``/plc/estimate`` (known
  or uncertain per joint), ``/plc/tension``, ``/plc/shaft``, ``/plc/events``, and ``/plc/scene``,
  the backbone as a Foxglove ``SceneUpdate`` (Foxglove shows the robot moving in 3D) — at
  ``telemetry_hz``; and what ``plc replay`` needs to rerun the controller: ``/plc/session`` (the
  config's text, the starting estimate, the controller's flags), ``/plc/tick`` (every tick's time
  and how many frames it read and sent) and ``/plc/input`` (every call the shell made on the
  controller between ticks: goals, stop, clear, e-stop, journal acknowledgements).
  ``plcd --foxglove`` serves the same telemetry channels live (plc_ctrl/shell/foxglove_view.py),
  made by the same ``SampleTopics``.

How it hooks in (plc_ctrl/shell/recording.py): ``RecordTap`` is one of the Session's taps (``Session.taps``: every input the
shell gives the controller, every tick's frames in and out) and listens to its event log; it only
makes small tuples (``items``) and hands them to a sink. ``RecordWriter`` takes the items on a
thread of its own and formats and writes both files. In one process (lockstep) ``Recorder`` joins
the two; in the real-time daemon the tap runs in the control process and the items cross the
channel to the writer in the service process, so the tick never formats a frame.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import queue
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from plc_ctrl.jsonout import dumps_compact

CAN_LOG = "can.log"
TELEMETRY = "telemetry.mcap"
TELEMETRY_HZ = 50.0
SCENE_KEYFRAME_S = 1.0  # the scene is sent when the robot moved, and at least this often
CHAIN_SPACING_MM = 100.0  # chains are drawn side by side: a config gives no base poses


def record_dir_problem(directory: Path) -> str | None:
    if directory.exists() and not directory.is_dir():
        return f"--record {directory}: is a file, not a directory"
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"--record {directory}: cannot create the directory: {e.strerror or e}"
    if not os.access(directory, os.W_OK | os.X_OK):
        return f"--record {directory}: not writable"
    return None


# ---------------------------------------------------------------------------------------------
# what the controller was given, as JSON (for replay)


def _recordable_types() -> dict[str, type]:
    """The dataclasses a recorded input may hold: the goal kinds and what a dry run attached."""
    from plc_ctrl.control.goals.common import DeclaredLoad, OnChains
    from plc_ctrl.control.goals.registry import goal_types
    from plc_ctrl.control.reach import ReachPlan
    from plc_ctrl.model.locate import LocateResult

    return {**goal_types(), "DeclaredLoad": DeclaredLoad, "OnChains": OnChains, "ReachPlan": ReachPlan,
            "LocateResult": LocateResult}


def encode_value(v: Any) -> Any:
    from plc_ctrl.control.goals import KEEP_LOAD

    if v is KEEP_LOAD:
        return {"__keep_load__": True}
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {"__type__": type(v).__name__, **{f.name: encode_value(getattr(v, f.name)) for f in dataclasses.fields(v)}}
    if isinstance(v, (list, tuple)):
        return [encode_value(x) for x in v]
    if isinstance(v, np.ndarray):
        return {"__ndarray__": v.tolist(), "dtype": str(v.dtype)}
    if isinstance(v, np.generic):
        return v.item()
    return v


def decode_value(v: Any, types: dict[str, type] | None = None) -> Any:
    from plc_ctrl.control.goals.common import KEEP_LOAD

    types = types if types is not None else _recordable_types()
    if isinstance(v, list):
        return tuple(decode_value(x, types) for x in v)
    if isinstance(v, dict):
        if v.get("__keep_load__"):
            return KEEP_LOAD
        if "__ndarray__" in v:
            return np.array(v["__ndarray__"], dtype=v["dtype"])
        cls = types[v["__type__"]]
        return cls(**{k: decode_value(x, types) for k, x in v.items() if k != "__type__"})
    return v


def encode_estimate(est: Any) -> dict[str, Any]:
    return {"q_rad": est.q_rad,
            "doubts": [[c, j, d.reason, d.since_s] for (c, j), d in sorted(est.doubts.items())],
            "in_motion": sorted([c, j] for c, j in est.in_motion)}


def decode_estimate(cfg: Any, body: dict[str, Any]) -> Any:
    from plc_ctrl.control.estimate import Doubt, Estimate

    est = Estimate(cfg, body["q_rad"])
    est.doubts = {(c, j): Doubt(reason, t) for c, j, reason, t in body["doubts"]}
    est.in_motion = {(c, j) for c, j in body["in_motion"]}
    return est


# ---------------------------------------------------------------------------------------------
# schemas (JSON Schema) of the channels


def _obj(**props: Any) -> dict[str, Any]:
    return {"type": "object", "properties": props}


_NUM, _STR, _INT = {"type": "number"}, {"type": "string"}, {"type": "integer"}
_VEC3 = _obj(x=_NUM, y=_NUM, z=_NUM)
_TIME = _obj(sec=_INT, nsec=_INT)
_COLOR = _obj(r=_NUM, g=_NUM, b=_NUM, a=_NUM)
_POSE = _obj(position=_VEC3, orientation=_obj(x=_NUM, y=_NUM, z=_NUM, w=_NUM))
_ANY_ARRAY = {"type": "array", "items": {"type": "object"}}
SCENE_UPDATE_SCHEMA = {
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities in a 3D scene (the Foxglove schema's JSON form, the fields plc-ctrl uses)",
    **_obj(
        deletions={"type": "array", "items": _obj(timestamp=_TIME, type=_INT, id=_STR)},
        entities={"type": "array", "items": _obj(
            timestamp=_TIME, frame_id=_STR, id=_STR, lifetime=_TIME, frame_locked={"type": "boolean"},
            metadata={"type": "array", "items": _obj(key=_STR, value=_STR)},
            lines={"type": "array", "items": _obj(
                type=_INT, pose=_POSE, thickness=_NUM, scale_invariant={"type": "boolean"},
                points={"type": "array", "items": _VEC3}, color=_COLOR,
                colors={"type": "array", "items": _COLOR}, indices={"type": "array", "items": _INT})},
            spheres={"type": "array", "items": _obj(pose=_POSE, size=_VEC3, color=_COLOR)},
            arrows=_ANY_ARRAY, cubes=_ANY_ARRAY, cylinders=_ANY_ARRAY, triangles=_ANY_ARRAY, texts=_ANY_ARRAY,
            models=_ANY_ARRAY)}),
}
_PER_CHAIN = {"type": "object", "additionalProperties": True}
CHANNELS: dict[str, tuple[str, dict[str, Any]]] = {
    "/plc/session": ("plc.Session", _obj(version=_STR, robot=_STR, config_path=_STR, config_yaml=_STR,
                                         estimate=_PER_CHAIN, wall0=_NUM, period_s=_NUM)),
    "/plc/tick": ("plc.Tick", _obj(t=_NUM, k=_INT, rx=_INT, tx=_INT)),
    "/plc/input": ("plc.ControllerInput", _obj(before_tick=_INT, call=_STR, args={"type": "array"})),
    "/plc/state": ("plc.State", _obj(t=_NUM, state=_STR, fault={"type": ["string", "null"]}, all_locked={"type": "boolean"})),
    "/plc/estimate": ("plc.Estimate", _obj(t=_NUM, chains={"type": "object", "additionalProperties": _obj(
        q_deg={"type": "array", "items": _NUM}, known={"type": "array", "items": {"type": "boolean"}},
        uncertain=_PER_CHAIN)})),
    "/plc/tension": ("plc.Tension", _obj(t=_NUM, tension_n=_PER_CHAIN, tendon_mm=_PER_CHAIN)),
    "/plc/shaft": ("plc.Shaft", _obj(t=_NUM, shaft_rad=_PER_CHAIN)),
    "/plc/events": ("plc.Event", _obj(t=_NUM, ts=_NUM, event=_STR, level=_STR)),
    "/plc/scene": ("foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA),
}


# ---------------------------------------------------------------------------------------------
# the backbone as a Foxglove scene


def backbone_mm(cfg: Any, q_rad: dict[str, list[float]]) -> dict[str, np.ndarray]:
    """Per chain, the base and every unit's exit (and the tool tip): (n + 2, 3) mm, in the robot
    frame (each chain from its base pose)."""
    from plc_ctrl.model.kinematics import chain_frames

    out = {}
    for c in cfg.chains:
        g = c.geometry()
        R, p = chain_frames(np.asarray(q_rad[c.name]), g.length_mm, g.beta_rad)
        tip = p[-1] + R[-1] @ np.asarray(g.tool_mm)
        out[c.name] = g.to_robot_mm(np.vstack([p, tip]))
    return out


def scene_update(cfg: Any, q_rad: dict[str, list[float]], uncertain: dict[str, list[int]], t_ns: int) -> dict[str, Any]:
    """One entity per chain: the backbone as a line, a sphere per joint (red: uncertain)."""
    stamp = {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}
    pose = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    entities = []
    for i, (name, pts) in enumerate(backbone_mm(cfg, q_rad).items()):
        offset = np.array([0.0, i * CHAIN_SPACING_MM, 0.0])
        m = [{"x": float(x), "y": float(y), "z": float(z)} for x, y, z in (pts + offset) / 1000.0]
        doubt = set(uncertain.get(name, []))
        spheres = [{"pose": {**pose, "position": m[j - 1]}, "size": {"x": 0.008, "y": 0.008, "z": 0.008},
                    "color": ({"r": 0.9, "g": 0.1, "b": 0.1, "a": 1.0} if j in doubt else
                              {"r": 0.2, "g": 0.7, "b": 0.3, "a": 1.0})}
                   for j in range(1, len(m) - 1)]
        entities.append({
            "timestamp": stamp, "frame_id": "plc_base", "id": f"chain/{name}", "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [{"key": "chain", "value": name}],
            "lines": [{"type": 0, "pose": pose, "thickness": 0.004, "scale_invariant": False, "points": m,
                       "color": {"r": 0.2, "g": 0.4, "b": 0.9, "a": 1.0}, "colors": [], "indices": []}],
            "spheres": spheres, "arrows": [], "cubes": [], "cylinders": [], "triangles": [], "texts": [], "models": []})
    return {"deletions": [], "entities": entities}


class SampleTopics:
    """A sample (``record_sample``'s shape, plc_ctrl/shell/recording.py) as its messages on the
    telemetry topics: ``/plc/state``, ``/plc/estimate``, ``/plc/tension``, ``/plc/shaft``, and
    ``/plc/scene`` when the robot moved or its doubts changed (and at least every
    SCENE_KEYFRAME_S). One a stream of samples: the recording's writer and the live view
    (plc_ctrl/shell/foxglove_view.py) each keep their own, and make the same messages of them."""

    def __init__(self, cfg: Any):
        self.cfg = cfg
        self.scene: tuple | None = None  # the scene last sent: angles and uncertain joints
        self.scene_s = -math.inf

    def messages(self, t: float, s: dict[str, Any], t_ns: int) -> list[tuple[str, Any]]:
        """(topic, body) in the order they are written; ``t_ns`` stamps the scene."""
        out: list[tuple[str, Any]] = [
            ("/plc/state", {"t": t, "state": s["state"], "fault": s["fault"], "all_locked": s["all_locked"]}),
            ("/plc/estimate", {"t": t, "chains": {
                ch.name: {"q_deg": [round(math.degrees(q), 6) for q in s["q_rad"][ch.name]],
                          "known": [j not in s["uncertain"][ch.name] for j in range(1, ch.n_joints + 1)],
                          "uncertain": s["reasons"][ch.name]} for ch in self.cfg.chains}}),
            ("/plc/tension", {"t": t, "tension_n": s["tension_n"], "tendon_mm": s["tendon_mm"]}),
            ("/plc/shaft", {"t": t, "shaft_rad": s["shaft_rad"]})]
        scene = (tuple(tuple(q) for q in s["q_rad"].values()), tuple(tuple(j) for j in s["uncertain"].values()))
        if scene != self.scene or t - self.scene_s >= SCENE_KEYFRAME_S:  # entities stay until replaced
            self.scene, self.scene_s = scene, t
            out.append(("/plc/scene", scene_update(self.cfg, s["q_rad"], s["uncertain"], t_ns)))
        return out


# ---------------------------------------------------------------------------------------------
# the writer, where there is time to write (the tap: plc_ctrl/shell/recording.py)


class RecordWriter(threading.Thread):
    """Owns both files of ``directory``; takes the tap's items (``put``) and writes them."""

    def __init__(self, directory: Path, cfg: Any, channel: str, on_error: Callable[[str], None] | None = None):
        super().__init__(name="plc-record-writer", daemon=True)
        self.on_error = on_error  # called once, from this thread, when writing fails
        self.lost = 0  # items not written after a failure
        import can
        from mcap.writer import Writer

        from plc_ctrl import __version__

        self.cfg = cfg
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.q: "queue.SimpleQueue[tuple | None]" = queue.SimpleQueue()
        self.can = can
        self.channel = channel
        self.can_log = can.io.CanutilsLogWriter(str(self.directory / CAN_LOG), channel=channel)
        self.stream = open(self.directory / TELEMETRY, "wb")
        self.mcap = Writer(self.stream)
        self.mcap.start(profile="", library=f"plc-ctrl {__version__}")
        self.channels: dict[str, int] = {}
        for topic, (name, schema) in CHANNELS.items():
            sid = self.mcap.register_schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())
            self.channels[topic] = self.mcap.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self.errors: list[str] = []
        self.wall0 = time.time()
        self.topics = SampleTopics(cfg)
        self.closed = False
        self.start()

    def put(self, item: tuple) -> None:
        self.q.put(item)

    def close(self, timeout_s: float = 10.0) -> list[str]:
        """Finish both files; the writer's errors, if any."""
        if not self.closed:
            self.closed = True
            self.q.put(None)
            self.join(timeout=timeout_s)
        return self.errors

    def run(self) -> None:
        failed = False
        while True:
            item = self.q.get()
            if item is None:
                break
            if failed:
                self.lost += 1
                continue
            try:
                self._write(item)
            except Exception as e:  # a recording that fails must not take the daemon down: it stops
                failed = True
                self.lost += 1
                self.errors.append(f"{type(e).__name__}: {e}: the recording stopped there")
                if self.on_error is not None:
                    self.on_error(self.errors[-1])
        for finish in (self.can_log.stop, self.mcap.finish, self.stream.close):
            try:
                finish()
            except Exception as e:
                if not failed:
                    failed = True
                    self.errors.append(f"{type(e).__name__}: {e}: the recording's end was not written")

    def _ns(self, t_s: float) -> int:
        return int(round((self.wall0 + t_s) * 1e9))

    def _write(self, item: tuple) -> None:
        kind, t = item[0], item[1]
        if kind == "tick":
            _, _, k, rx, tx = item
            ts = self.wall0 + t
            self._frames(ts, rx, True)
            self._frames(ts, tx, False)
            self._message("/plc/tick", t, {"t": t, "k": k, "rx": len(rx), "tx": len(tx)})
        elif kind == "sample":
            self._sample(t, item[2])
        elif kind == "event":
            self._message("/plc/events", t, item[2])
        elif kind == "input":
            self._message("/plc/input", t, item[2])
        elif kind == "session":
            self.wall0 = item[2]["wall0"]
            self._message("/plc/session", t, item[2])

    def _frames(self, ts: float, frames: list[tuple[int, bytes]], is_rx: bool) -> None:
        for can_id, data in frames:
            extended = can_id >= 1 << 29
            self.can_log.on_message_received(self.can.Message(
                timestamp=ts, arbitration_id=can_id & 0x1FFFFFFF if extended else can_id, data=data,
                is_extended_id=extended, is_rx=is_rx, channel=self.channel))

    def _sample(self, t: float, s: dict[str, Any]) -> None:
        for topic, body in self.topics.messages(t, s, self._ns(t)):
            self._message(topic, t, body)

    def _message(self, topic: str, t_s: float, body: Any) -> None:
        t_ns = self._ns(t_s)
        data = dumps_compact(body).encode()
        self.mcap.add_message(channel_id=self.channels[topic], log_time=t_ns, data=data, publish_time=t_ns)
