"""Property-based fuzzing of every input the tools take (hypothesis). Prints JSON.

Targets — the same strategies and properties tests/test_fuzz_inputs.py runs briefly in the suite:

- ``yaml``:     the shipped files' bytes, mutated (bytes replaced, inserted, cut, lines repeated),
                through the loader and the config / task / scenario parser of their kind.
- ``config``:   the shipped configs as data, mutated (values replaced by hostile ones, keys dropped
                or added), parsed both as data and through YAML text; an accepted one builds the
                Controller and the simulator and runs a few ticks.
- ``task``:     tasks in today's format (reconfigure, move_joint, wait), generated and mutated,
                through YAML text, against a shipped config.
- ``scenario``: shipped and generated scenarios, mutated, checked against a shipped config; an
                accepted one drives the simulator at the times it names.
- ``frames``:   random CAN frames (any id, any length, real ids with garbage payloads) mixed into
                the simulator's traffic into ``Controller.step`` while a move runs.

The property everywhere: the input is accepted, or refused with ONE ``ConfigError`` line of at
most 300 characters that names the input; no other exception escapes; the Controller never
faults with "internal error".

    python tools/fuzz.py [--examples 2000] [--target config ...] [--seed 1]

prints ``{"seed", "examples", "targets": {name: {"examples", "accepted", "refused", "s",
"failure"}}}`` and exits 1 if any target found a failure (its shrunk example is in "failure").
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable

import yaml
from hypothesis import HealthCheck, Verbosity, given, seed, settings
from hypothesis import strategies as st

import firmware_protocol as fp
from firmware_protocol import Frame
from plc_ctrl.busload import check_bus_budget
from plc_ctrl.config import ConfigError, RobotConfig, load_config, parse_config
from plc_ctrl.control.controller import Controller, MoveJoint
from plc_ctrl.reader import MAX_MESSAGE, parse_yaml, parse_yaml_bytes
from plc_ctrl.sim import SimRobot
from plc_ctrl.sim.scenario import apply_to_sim, check_scenario, parse_scenario
from plc_ctrl.tasks import parse_task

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


def tooth_angles(teeth: int):
    tooth = 360.0 / teeth
    return mostly(st.integers(-2 * teeth, 2 * teeth).map(lambda k: k * tooth), odds=20)


@st.composite
def task_data(draw, cfg: RobotConfig) -> dict:
    """A task in today's format: steps reconfigure / move_joint / wait (and the odd unknown one)."""
    chain = draw(st.sampled_from(cfg.chains))
    steps = []
    for _ in range(draw(st.integers(0, 4))):
        kind = draw(mostly(st.sampled_from(["reconfigure", "move_joint", "move_joint", "wait"]), odds=30))
        body: dict[str, Any] = {}
        if kind in ("reconfigure", "move_joint") and (len(cfg.chains) > 1 or draw(st.booleans())):
            body["chain"] = draw(mostly(st.sampled_from([c.name for c in cfg.chains])))
        if kind == "reconfigure":
            n = draw(mostly(st.just(chain.n_joints), odds=10).filter(lambda x: isinstance(x, int)))
            body["q_deg"] = draw(st.lists(tooth_angles(chain.teeth), min_size=min(max(n, 0), 50),
                                          max_size=min(max(n, 0), 50)))
        elif kind == "move_joint":
            body["joint"] = draw(mostly(st.integers(1, chain.n_joints), odds=12))
            body["q_deg"] = draw(tooth_angles(chain.teeth))
        else:
            body["seconds"] = draw(mostly(st.floats(0, 5)))
        steps.append({kind: body} if isinstance(kind, str) else kind)
    return draw(mutated({"name": "fuzz", "steps": steps}, max_changes=draw(st.sampled_from([0, 0, 1, 2]))))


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


def task_property(tally: Tally, cfg: RobotConfig, data: Any) -> None:
    # through YAML text, as task files come (the loader refuses integers no float can hold)
    accepted_or_refused(tally, lambda: parse_task(parse_yaml(yaml.safe_dump(data, allow_unicode=True), NAME),
                                                  cfg, NAME))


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
    "task": (configs.flatmap(lambda c: st.tuples(st.just(c), task_data(c))), task_property),
    "scenario": (configs.flatmap(lambda c: st.tuples(st.just(c), scenario_data(c))), scenario_property),
    "frames": (configs.flatmap(lambda c: st.tuples(st.just(c), st.lists(
        st.tuples(st.integers(0, 10_000), st.integers(0, 100), frames_for(c)), max_size=80))), frames_property),
}


def run_target(name: str, examples: int, seed_value: int | None = None) -> dict[str, Any]:
    strategy, prop = TARGETS[name]
    tally = Tally()

    @settings(max_examples=examples, deadline=None, database=None, verbosity=Verbosity.quiet,
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def property_test(args):
        prop(tally, *args)

    if seed_value is not None:
        property_test = seed(seed_value)(property_test)
    t0 = time.perf_counter()
    failure = None
    try:
        property_test()
    except Exception as e:  # the shrunk counterexample: report it, do not crash the run
        notes = "; ".join(getattr(e, "__notes__", []))
        failure = f"{type(e).__name__}: {str(e)[:500]}" + (f" ({notes[:2000]})" if notes else "")
    return {"examples": tally.accepted + tally.refused, "accepted": tally.accepted, "refused": tally.refused,
            "s": round(time.perf_counter() - t0, 2), "failure": failure}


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
