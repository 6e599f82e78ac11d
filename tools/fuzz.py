"""Property-based fuzzing of every input the tools take (hypothesis). Prints JSON.

Targets — the same strategies and properties tests/commands/test_fuzz_inputs.py runs briefly in the suite:

- ``yaml``:     the shipped files' bytes, mutated (bytes replaced, inserted, cut, lines repeated),
                through the loader and the config / task / scenario parser of their kind.
- ``config``:   the shipped configs as data, mutated (values replaced by hostile ones, keys dropped
                or added), parsed both as data and through YAML text; an accepted one builds the
                Controller and the simulator and runs a few ticks.
- ``task``:     tasks of every step kind (reconfigure, move_joint, rotate_joint, wait, stiffness
                with numbers, presets, slack, auto, groups or joints, set_estimate with nulls,
                locate; ``load:`` on any step, a mapping or ``none``), generated for a shipped
                config and mutated, through YAML text or as data, into ``parse_task``: accepted,
                or refused with one line naming the file and a key path.
- ``task_run``: such tasks unmutated; an accepted one's goals run in lockstep on the simulator
                for a few simulated seconds: no "internal error" fault, and the invariants
                hold on every tick (until a set_estimate or locate: the robot believes those).
- ``scenario``: shipped and generated scenarios, mutated, checked against a shipped config; an
                accepted one drives the simulator at the times it names.
- ``frames``:   random CAN frames (any id, any length, real ids with garbage payloads) mixed into
                the simulator's traffic into ``Controller.step`` while a move runs.

The property everywhere: the input is accepted, or refused with ONE ``ConfigError`` line of at
most 300 characters that names the input; no other exception escapes; the Controller never
faults with "internal error".

    python tools/fuzz.py [--examples 2000] [--target config ...] [--seed 1]

prints ``{"seed", "examples", "targets": {name: {"examples", "accepted", "refused", "s",
"failure", "example"}}}`` and exits 1 if any target found a failure ("example" is the shrunk
input that shows it).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import re
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml
from hypothesis import HealthCheck, Verbosity, given, seed, settings
from hypothesis import strategies as st

import firmware_protocol as fp
from firmware_protocol import Frame
from plc_ctrl.busload import check_bus_budget
from plc_ctrl.config import RESERVED_TENSIONS, ChainConfig, ConfigError, RobotConfig, load_config, parse_config
from plc_ctrl.control.controller import Controller
from plc_ctrl.control.goals import MoveJoint
from plc_ctrl.model.kinematics import chain_fk
from plc_ctrl.reader import MAX_MESSAGE, parse_yaml, parse_yaml_bytes
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep
from plc_ctrl.sim import SimRobot
from plc_ctrl.sim.invariants import InvariantChecker
from plc_ctrl.sim.scenario import apply_to_sim, check_scenario, parse_scenario
from plc_ctrl.control.tasks import parse_task, step_kinds

ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = ROOT / "config"
CONFIG_FILES = sorted(CONFIG_DIR.glob("*.yaml"))
TASK_FILES = sorted((CONFIG_DIR / "tasks").glob("*.yaml"))
SCENARIO_FILES = sorted((CONFIG_DIR / "scenarios").glob("*.yaml"))
CONFIGS: dict[str, RobotConfig] = {p.name: load_config(p) for p in CONFIG_FILES}
CONFIG_DATA: dict[str, Any] = {p.name: yaml.safe_load(p.read_text()) for p in CONFIG_FILES}
SCENARIO_DATA: list[Any] = [yaml.safe_load(p.read_text()) for p in SCENARIO_FILES]
TASK_DATA: list[Any] = [yaml.safe_load(p.read_text()) for p in TASK_FILES]
NAME = "fuzz.yaml"


class Tally:
    def __init__(self) -> None:
        self.accepted = 0
        self.refused = 0


def check_refusal(e: ConfigError, name: str = NAME) -> None:
    """A refusal is one line of at most MAX_MESSAGE characters that names the input."""
    msg = str(e)
    assert "\n" not in msg and "\r" not in msg, f"multi-line error: {msg!r}"
    assert len(msg) <= MAX_MESSAGE, f"error of {len(msg)} characters: {msg[:120]!r}…"
    assert msg.startswith(name[:100]), f"error does not name {name!r}: {msg!r}"


def accepted_or_refused(tally: Tally, run: Callable[[], Any], name: str = NAME) -> Any:
    try:
        out = run()
    except ConfigError as e:
        check_refusal(e, name)
        tally.refused += 1
        return None
    tally.accepted += 1
    return out


# ---------------------------------------------------------------------------------------------
# strategies

HOSTILE = [math.nan, math.inf, -math.inf, 5e-324, -5e-324, 1e-300, 1e308, -1e308, 0, 0.0, -1, 1, 2**63, -(2**63),
           10**400, -(10**400), True, False, None, "", " ", "x", "nan", "\x00\x07\x1b[2J", "é" * 70, "a" * 5000, [],
           {}, [[[[]]]], [0, 0], [0, 0, 0], [math.nan] * 3, {"k": 1}]

hostile_values = st.one_of(
    st.sampled_from(HOSTILE).map(copy.deepcopy),  # a fresh copy: mutations must not change HOSTILE
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.text(max_size=12),
    st.lists(st.one_of(st.integers(-400, 400), st.floats()), max_size=6),
)


def mostly(valid, odds: int = 8):
    """``valid``, or a hostile value once in ``odds`` draws."""
    return st.integers(1, odds).flatmap(lambda i: hostile_values if i == 1 else valid)


def _positions(data: Any, out: list | None = None) -> list[tuple[Any, Any]]:
    """Every (container, key or index) in nested dicts and lists."""
    out = [] if out is None else out
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else ()
    for k, v in items:
        out.append((data, k))
        _positions(v, out)
    return out


@st.composite
def mutated(draw, base: Any, max_changes: int = 3) -> Any:
    """``base`` with 0..max_changes values replaced, keys dropped or unknown keys added."""
    data = copy.deepcopy(base)
    for _ in range(draw(st.integers(0, max_changes))):
        positions = _positions(data)
        if not positions:
            break
        container, key = draw(st.sampled_from(positions))
        op = draw(st.sampled_from(["replace", "replace", "replace", "drop", "add", "repeat"]))
        if op == "replace":
            container[key] = draw(hostile_values)
        elif op == "drop":
            del container[key]
        elif op == "add" and isinstance(container, dict):
            container[draw(st.sampled_from(["extra", "name", "x" * 300, "1"]))] = draw(hostile_values)
        elif op == "repeat" and isinstance(container, list):
            container.append(copy.deepcopy(container[key]))
    return data


def always(valid, odds: int = 0):
    """``valid``: the counterpart of ``mostly`` for inputs meant to pass the schema."""
    return valid


def tooth_angles(teeth: int, m=mostly):
    tooth = 360.0 / teeth
    return m(st.integers(-2 * teeth, 2 * teeth).map(lambda k: k * tooth), odds=20)


def _tip_near(cfg: RobotConfig, chain_name: str, teeth: list[int], noise_mm: float) -> list[float]:
    """The tool tip of a tooth configuration (what a measured tip would read), nudged."""
    chain = cfg.chain(chain_name)
    _, p = chain_fk(np.asarray(teeth) * chain.tooth_rad, [u.length_mm for u in chain.units],
                    [u.beta_rad for u in chain.units], np.array(chain.tool_mm))
    return [round(float(x) + noise_mm, 4) for x in p]


@st.composite
def load_change(draw, cfg: RobotConfig, chain: ChainConfig, named: bool, m=mostly) -> Any:
    """A step's ``load:``: ``none`` (or null), or a force at a unit, naming the chain when it must."""
    if draw(st.integers(0, 3)) == 0:
        return draw(st.sampled_from([None, "none"]))
    force = st.lists(st.floats(-12, 12).map(lambda x: round(x, 2)), min_size=3, max_size=3)
    body: dict[str, Any] = {"force_n": draw(m(force, odds=12))}
    if named or draw(st.booleans()):
        body["chain"] = draw(m(st.just(chain.name), odds=15))
    if draw(st.booleans()):
        body["unit"] = draw(m(st.integers(0, chain.n_joints), odds=12))
    if draw(st.integers(0, 3)) == 0:
        body["offset_mm"] = draw(m(st.lists(st.floats(-30, 30), min_size=3, max_size=3), odds=12))
    return body


def _tension(cfg: RobotConfig, chain: ChainConfig, m=mostly):
    lo = max(g.engage_tension_n for g in chain.groups)
    hi = min(g.max_tension_n for g in chain.groups)
    words = [name for name, _ in cfg.stiffness_presets_n] + list(RESERVED_TENSIONS)
    valid = st.one_of(st.sampled_from(words), st.floats(lo, hi).map(lambda x: round(x, 1)), st.integers(int(lo), int(hi)))
    if m is always:
        return valid
    return mostly(st.one_of(valid, st.sampled_from(["stiff", "Soft", "0"])), odds=15)


def _step_body(draw, cfg: RobotConfig, chain: ChainConfig, kind: str, m=mostly) -> dict[str, Any]:
    """The fields of one step of ``kind`` on ``chain``: valid, now and then hostile (``m``: ``mostly``),
    or valid only (``m``: ``always``)."""
    tooth = 360.0 / chain.teeth
    body: dict[str, Any] = {}
    if kind != "wait" and (len(cfg.chains) > 1 or draw(st.booleans())):
        body["chain"] = draw(m(st.just(chain.name), odds=15))
    if kind in ("reconfigure", "set_estimate"):
        n = draw(m(st.just(chain.n_joints), odds=10).filter(lambda x: isinstance(x, int) and not isinstance(x, bool)))
        angle = tooth_angles(chain.teeth, m)
        if kind == "set_estimate":  # null: leave that joint as it is
            angle = st.one_of(angle, st.none())
        size = min(max(n, 0), 50)
        body["q_deg"] = draw(st.lists(angle, min_size=size, max_size=size))
    elif kind in ("move_joint", "rotate_joint"):
        body["joint"] = draw(m(st.integers(1, chain.n_joints), odds=12))
        if kind == "move_joint":
            body["q_deg"] = draw(tooth_angles(chain.teeth, m))
        else:
            turns = st.integers(-3 * chain.teeth, 3 * chain.teeth).map(lambda k: k * tooth)
            body["delta_deg"] = draw(m(turns, odds=12))
    elif kind == "wait":
        body["seconds"] = draw(m(st.floats(0, 2).map(lambda x: round(x, 3))))
    elif kind == "stiffness":
        pick = draw(st.sampled_from(["all", "groups", "joints"]))
        least = 0 if m is mostly else 1
        if pick == "groups":
            names = m(st.sampled_from([g.name for g in chain.groups]), odds=15)
            body["groups"] = draw(st.lists(names, min_size=least, max_size=3))
        elif pick == "joints":
            body["joints"] = draw(st.lists(m(st.integers(1, chain.n_joints), odds=15), min_size=least, max_size=3))
        body["tension_n"] = draw(_tension(cfg, chain, m))
    elif kind == "locate":
        teeth = draw(st.lists(st.integers(0, chain.teeth - 1), min_size=chain.n_joints, max_size=chain.n_joints))
        body["tip_mm"] = draw(m(st.floats(-0.5, 0.5).map(lambda d: _tip_near(cfg, chain.name, teeth, d)), odds=10))
        if draw(st.booleans()):
            body["tolerance_mm"] = draw(m(st.floats(0.1, 5)))
    elif kind == "reach":
        teeth = draw(st.lists(st.integers(0, chain.teeth - 1), min_size=chain.n_joints, max_size=chain.n_joints))
        body["target_mm"] = draw(m(st.floats(-3, 3).map(lambda d: _tip_near(cfg, chain.name, teeth, d)), odds=10))
        if draw(st.booleans()):
            body["tolerance_mm"] = draw(m(st.floats(0.5, 20)))
        if draw(st.booleans()):
            body["cost"] = draw(m(st.sampled_from(["reference", "moves", "stiffness"]), odds=12))
        if draw(st.integers(0, 3)) == 0:
            body["method"] = draw(m(st.sampled_from(["auto", "kdtree", "mitm"]), odds=12))
    elif kind == "screw":
        body["joint"] = draw(m(st.integers(1, chain.n_joints), odds=12))
        body["direction"] = draw(m(st.sampled_from(["tighten", "loosen"]), odds=12))
        body["max_turns"] = draw(m(st.floats(0.1, 3).map(lambda x: round(x, 2))))
        limit = chain.shaft.torque_limit_nmm
        body["seat_torque_nmm"] = draw(m(st.floats(2.5 * chain.shaft.friction_nmm, limit).map(lambda x: round(x, 1))))
    if draw(st.integers(0, 3)) == 0:
        body["load"] = draw(load_change(cfg, chain, kind == "wait" and len(cfg.chains) > 1, m))
    return body


STEP_WEIGHTS = ["reconfigure", "move_joint", "move_joint", "rotate_joint", "rotate_joint", "wait", "stiffness",
                "stiffness", "set_estimate", "locate", "reach", "screw"]
assert set(STEP_WEIGHTS) == set(step_kinds()), "every step kind of the task format is fuzzed"


@st.composite
def task_data(draw, cfg: RobotConfig, hostile: bool = True) -> dict:
    """A task of every step kind the format has (reconfigure, move_joint, rotate_joint, wait,
    stiffness, set_estimate, locate, reach, screw; ``load:`` on any), generated for ``cfg`` and, when
    ``hostile``, mutated (and the odd unknown step)."""
    steps = []
    for _ in range(draw(st.integers(0 if hostile else 1, 4))):
        chain = draw(st.sampled_from(cfg.chains))
        kind = draw(mostly(st.sampled_from(STEP_WEIGHTS), odds=30) if hostile else st.sampled_from(STEP_WEIGHTS))
        if not isinstance(kind, str) or kind not in step_kinds():
            steps.append({kind: {}} if isinstance(kind, str) else kind)
            continue
        body = _step_body(draw, cfg, chain, kind, mostly if hostile else always)
        steps.append({kind: body if body or draw(st.booleans()) else None})
    data = {"name": "fuzz", "steps": steps}
    if draw(st.integers(0, 5)) == 0:
        data["description"] = draw(st.text(max_size=20))
    if not hostile:
        return data
    return draw(mutated(data, max_changes=draw(st.sampled_from([0, 0, 1, 2]))))


def window():
    return st.fixed_dictionaries({}, optional={"start_s": mostly(st.floats(0, 3)), "end_s": mostly(st.floats(3, 5))})


def _node(cfg: RobotConfig):
    return mostly(st.one_of(st.sampled_from(cfg.node_ids), st.integers(0, 130)))


@st.composite
def scenario_data(draw, cfg: RobotConfig) -> dict:
    """A shipped scenario, or one generated for ``cfg``, then mutated."""
    if draw(st.booleans()):
        return draw(mutated(draw(st.sampled_from(SCENARIO_DATA))))
    chain = draw(st.sampled_from(cfg.chains))
    chains = mostly(st.just(chain.name))
    profile = st.lists(st.floats(0, 4), min_size=1, max_size=4, unique=True).map(sorted).flatmap(
        lambda ts: st.tuples(*[st.tuples(st.just(t), st.floats(-2, 2)) for t in ts])).map(
        lambda pts: [list(p) for p in pts])
    profile = mostly(profile)
    data: dict[str, Any] = {"seed": draw(mostly(st.integers(0, 10)))}
    data["bus"] = draw(st.lists(st.one_of(
        st.builds(lambda w, n: {"kind": "silence", "node": n, **w}, window(), _node(cfg)),
        st.builds(lambda w, n, r: {"kind": "drop", "node": n, "rate": r, **w}, window(), _node(cfg),
                  mostly(st.floats(0, 1))),
        st.builds(lambda w, i: {"kind": "delay", "id": i, "steps": 2, **w}, window(),
                  mostly(st.one_of(st.integers(0, 0x7FF), st.lists(st.integers(0, 0x7FF), max_size=3)))),
        st.builds(lambda m: {"kind": "corrupt", "message": m, "bits": 3},
                  mostly(st.sampled_from(fp.message_names()))),
    ), max_size=3))
    data["plant"] = draw(st.lists(st.one_of(
        st.builds(lambda w, g: {"kind": "tendon_snap", "group": g, **w}, window(),
                  mostly(st.sampled_from([g.name for g in cfg.groups]))),
        st.builds(lambda w, n, s, v: {"kind": "sensor_bias", "node": n, "signal": s, "value": v, **w}, window(),
                  _node(cfg), st.sampled_from(["tension_n", "position_mm", "angle_rad", "torque_nmm", "volts"]),
                  mostly(st.floats(-10, 10))),
        st.builds(lambda w, c, j: {"kind": "jammed_joint", "chain": c, "joint": j, **w}, window(), chains,
                  mostly(st.integers(0, chain.n_joints + 1))),
    ), max_size=3))
    data["loads"] = draw(st.lists(st.builds(
        lambda c, f, u, p: {"chain": c, "force_n": f, "unit": u, "profile": p}, chains,
        mostly(st.lists(st.floats(-30, 30), min_size=3, max_size=3)),
        mostly(st.integers(0, chain.n_joints + 1)), profile), max_size=2))
    data["screws"] = draw(st.lists(st.builds(
        lambda c, j, t: {"chain": c, "joint": j, "run_torque_nmm": t}, chains,
        mostly(st.integers(0, chain.n_joints + 1)), mostly(st.floats(0, 50))), max_size=2))
    return draw(mutated(data, max_changes=draw(st.sampled_from([0, 0, 1, 2]))))


@st.composite
def mutated_bytes(draw, base: bytes) -> bytes:
    data = bytearray(base)
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(data)))
        op = draw(st.sampled_from(["replace", "insert", "cut", "repeat_line"]))
        if op == "replace" and i < len(data):
            data[i] = draw(st.integers(0, 255))
        elif op == "insert":
            data[i:i] = draw(st.one_of(st.binary(max_size=8), st.sampled_from(
                [b"&a ", b"*a", b"<<: ", b"[", b"{", b"]", b"\n  ", b": ", b"- ", b"!!python/none ", b"\xff", b".nan"])))
        elif op == "cut":
            del data[i:i + draw(st.integers(1, 40))]
        elif op == "repeat_line":
            start = data.rfind(b"\n", 0, i) + 1
            end = data.find(b"\n", i)
            end = len(data) if end < 0 else end + 1
            data[end:end] = data[start:end]
    return bytes(data)


def frames_for(cfg: RobotConfig):
    real = [(fp.frame_id(name, node), fp.message_length(name)) for name in fp.message_names()
            if not fp.is_broadcast(name) for node in cfg.node_ids]
    real_with_payload = st.sampled_from(real).flatmap(
        lambda r: st.binary(min_size=r[1], max_size=r[1]).map(lambda b: Frame(r[0], b)))
    return st.one_of(
        real_with_payload,
        st.builds(Frame, st.integers(0, 0x7FF), st.binary(max_size=8)),
        st.builds(Frame, st.sampled_from([r[0] for r in real] + [fp.ESTOP_ID]), st.binary(max_size=12)),
        st.builds(Frame, st.integers(0x800, 0x1FFFFFFF), st.binary(max_size=64)),
    )


# ---------------------------------------------------------------------------------------------
# properties (each takes what the strategies drew; a failing assertion or exception is a finding)


def run_accepted_config(cfg: RobotConfig, ticks: int = 5) -> None:
    """An accepted config builds what plcd builds and runs a few ticks."""
    for c in cfg.chains:
        c.geometry()
    ctrl = Controller(cfg)
    sim = SimRobot(cfg)
    out: list[Frame] = []
    for k in range(ticks):
        sim.receive(out, k * cfg.period_s)
        out = ctrl.step(k * cfg.period_s, sim.step(k * cfg.period_s))
    assert not (ctrl.fault_reason or "").startswith("internal error"), ctrl.fault_reason


def config_property(tally: Tally, data: Any, through_text: bool) -> None:
    def parse():
        d = parse_yaml(yaml.safe_dump(data, allow_unicode=True), NAME) if through_text else data
        cfg = parse_config(d, NAME)
        check_bus_budget(cfg)
        return cfg

    cfg = accepted_or_refused(tally, parse)
    if cfg is not None:
        run_accepted_config(cfg)


def yaml_bytes_property(tally: Tally, kind: str, data: bytes, cfg: RobotConfig) -> None:
    def parse():
        d = parse_yaml_bytes(data, NAME)
        if kind == "config":
            return parse_config(d, NAME)
        if kind == "task":
            return parse_task(d, cfg, NAME)
        check_scenario(parse_scenario(d, NAME), cfg)
        return True

    accepted_or_refused(tally, parse)


KEY_PATH = re.compile(r"(\(top level\)|[A-Za-z_]\w*(\[\d+\])*(\.[A-Za-z_]\w*(\[\d+\])*)*): \S")


def check_task_refusal(e: ConfigError, name: str = NAME) -> None:
    """A task refusal: one line naming the file, then the key path of what is wrong."""
    check_refusal(e, name)
    rest = str(e)[len(name) + 2:]
    assert str(e).startswith(f"{name}: ") and KEY_PATH.match(rest), f"no key path after the file: {str(e)!r}"


def read_task(tally: Tally, cfg: RobotConfig, data: Any, through_text: bool):
    """``parse_task`` on ``data`` (through YAML text, as task files come, or as data, as an API
    payload would): the Task, or None when refused in one line with a key path."""
    if through_text:
        try:  # the loader refuses, e.g., integers no float can hold: its line names the file and line
            data = parse_yaml(yaml.safe_dump(data, allow_unicode=True), NAME)
        except ConfigError as e:
            check_refusal(e)
            tally.refused += 1
            return None
    try:
        task = parse_task(data, cfg, NAME)
    except ConfigError as e:  # TaskError is one; anything else escaping is a finding
        check_task_refusal(e)
        tally.refused += 1
        return None
    tally.accepted += 1
    return task


def task_property(tally: Tally, cfg: RobotConfig, data: Any, through_text: bool = True) -> None:
    read_task(tally, cfg, data, through_text)


TASK_RUN_S = 2.0  # of simulated time: start-up, a move or so, then the run is cut short


class CheckUntilTold:
    """The invariants on every tick — until an operator statement (set_estimate, locate) has run:
    a fuzzed one says what it likes, and the robot believes it, as it must."""

    TOLD = ("set_estimate", "locate")

    def __init__(self, cfg: RobotConfig):
        self.checker = InvariantChecker(cfg)
        self.told = False

    def __call__(self, session: Session, now_s: float, frames_out) -> None:
        if not self.told:
            self.told = any(g["kind"] in self.TOLD for g in session.controller.goal_records)
        if not self.told:
            self.checker(session, now_s, frames_out)


def run_task_goals(cfg: RobotConfig, goals, max_sim_s: float) -> dict[str, Any]:
    """A task's goals in lockstep on the simulator for at most ``max_sim_s`` of simulated time,
    the invariants checked on every tick (up to an operator statement)."""
    session = Session(cfg, SessionOptions())
    session.hooks.append(CheckUntilTold(cfg))
    session.submit(list(goals))
    try:
        return run_lockstep(session, max_sim_s)
    finally:
        session.close()


def task_run_property(tally: Tally, cfg: RobotConfig, data: Any) -> None:
    """An accepted task's goals, run: the invariants hold and the robot never faults with
    "internal error" (a goal the dry run let through that an executor cannot handle)."""
    task = read_task(tally, cfg, data, through_text=False)
    if task is None:
        return
    r = run_task_goals(cfg, task.goals, TASK_RUN_S)
    assert not str(r["fault"]).startswith("internal error"), f"{r['fault']} (goals {task.goals})"


def scenario_property(tally: Tally, cfg: RobotConfig, data: Any) -> None:
    def parse():
        sc = parse_scenario(data, NAME)
        check_scenario(sc, cfg)
        return sc

    sc = accepted_or_refused(tally, parse)
    if sc is None:
        return
    sim = SimRobot(cfg)
    apply_to_sim(sc, sim)
    times = {0.0, cfg.period_s}
    for ld in sc.loads:
        times |= {t for t, _ in ld.profile if math.isfinite(t)}
    for f in sc.plant:
        times |= {f.start_s, f.end_s if math.isfinite(f.end_s) else f.start_s}
    for t in sorted(times):
        sim.step(t)
        sim.step(t + cfg.period_s)


def frames_property(tally: Tally, cfg: RobotConfig, junk: list[tuple[int, int, Frame]], ticks: int = 150) -> None:
    """Junk frames (tick, position, frame) mixed into the sim's traffic while a move runs."""
    ctrl = Controller(cfg)
    ctrl.submit([MoveJoint(c.name, c.n_joints, c.tooth_rad) for c in cfg.chains])
    sim = SimRobot(cfg)
    by_tick: dict[int, list[tuple[int, Frame]]] = {}
    for tick, pos, frame in junk:
        by_tick.setdefault(tick % ticks, []).append((pos, frame))
    out: list[Frame] = []
    for k in range(ticks):
        now = k * cfg.period_s
        sim.receive(out, now)
        frames = sim.step(now)
        for pos, frame in by_tick.get(k, []):
            frames.insert(pos % (len(frames) + 1), frame)
        out = ctrl.step(now, frames)
        assert not (ctrl.fault_reason or "").startswith("internal error"), ctrl.fault_reason
    tally.accepted += 1


# ---------------------------------------------------------------------------------------------
# targets: (strategy, property) — the test module draws the same


def _shipped_bytes() -> list[tuple[str, bytes, str]]:
    out = [("config", p.read_bytes(), p.name) for p in CONFIG_FILES]
    out += [("task", p.read_bytes(), "five_unit_arm.yaml" if "arm" in p.name else
             "gripper.yaml" if "gripper" in p.name else "pipe_robot.yaml") for p in TASK_FILES]
    out += [("scenario", p.read_bytes(), "gripper.yaml" if "gripper" in p.name else
             "five_unit_arm.yaml" if "dropout" in p.name else "pipe_robot.yaml") for p in SCENARIO_FILES]
    return out


configs = st.sampled_from(sorted(CONFIGS)).map(CONFIGS.__getitem__)

TARGETS: dict[str, tuple[Any, Callable[..., None]]] = {
    "yaml": (st.sampled_from(_shipped_bytes()).flatmap(
        lambda k: st.tuples(st.just(k[0]), mutated_bytes(k[1]), st.just(CONFIGS[k[2]]))), yaml_bytes_property),
    "config": (st.tuples(st.sampled_from(sorted(CONFIG_DATA)).flatmap(lambda n: mutated(CONFIG_DATA[n])),
                         st.booleans()), config_property),
    "task": (configs.flatmap(lambda c: st.tuples(st.just(c), task_data(c), st.booleans())), task_property),
    "task_run": (configs.flatmap(lambda c: st.tuples(st.just(c), task_data(c, hostile=False))), task_run_property),
    "scenario": (configs.flatmap(lambda c: st.tuples(st.just(c), scenario_data(c))), scenario_property),
    "frames": (configs.flatmap(lambda c: st.tuples(st.just(c), st.lists(
        st.tuples(st.integers(0, 10_000), st.integers(0, 100), frames_for(c)), max_size=80))), frames_property),
}


def show_example(args: tuple) -> str:
    """A failing example, short: a config by its name, the rest as repr."""
    return ", ".join(f"<config {a.name}>" if isinstance(a, RobotConfig) else repr(a) for a in args)[:4000]


def run_target(name: str, examples: int, seed_value: int | None = None) -> dict[str, Any]:
    strategy, prop = TARGETS[name]
    tally = Tally()
    failing: list[tuple] = []  # hypothesis runs the shrunk example last

    @settings(max_examples=examples, deadline=None, database=None, verbosity=Verbosity.quiet,
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def property_test(args):
        try:
            prop(tally, *args)
        except Exception:
            failing.append(args)
            raise

    if seed_value is not None:
        property_test = seed(seed_value)(property_test)
    t0 = time.perf_counter()
    failure = example = None
    try:
        property_test()
    except Exception as e:  # the shrunk counterexample: report it, do not crash the run
        notes = "; ".join(getattr(e, "__notes__", []))
        failure = f"{type(e).__name__}: {str(e)[:500]}" + (f" ({notes[:2000]})" if notes else "")
        example = show_example(failing[-1]) if failing else None
    return {"examples": tally.accepted + tally.refused, "accepted": tally.accepted, "refused": tally.refused,
            "s": round(time.perf_counter() - t0, 2), "failure": failure, "example": example}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Fuzz every input the tools take; prints JSON.")
    p.add_argument("--examples", type=int, default=1000, help="examples per target (default 1000)")
    p.add_argument("--target", action="append", choices=sorted(TARGETS), help="default: all")
    p.add_argument("--seed", type=int, help="hypothesis seed (default: random)")
    args = p.parse_args(argv)
    if args.examples < 1:
        print("fuzz: --examples must be at least 1", file=sys.stderr)
        return 2
    targets = args.target or list(TARGETS)
    report = {"seed": args.seed, "examples": args.examples,
              "targets": {t: run_target(t, args.examples, args.seed) for t in targets}}
    print(json.dumps(report, indent=2))
    return 1 if any(r["failure"] for r in report["targets"].values()) else 0


if __name__ == "__main__":
    sys.exit(main())
