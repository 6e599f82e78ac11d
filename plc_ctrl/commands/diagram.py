"""`plc diagram`: both state machines, drawn from the definitions the controller runs.

The robot's hierarchical machine and the joints' machine are built here from
``plc_ctrl.control.states`` with transitions' diagram machines, so a picture can never drift from
the code. Mermaid text (``stateDiagram-v2``) needs nothing installed; dot source needs the
``graphviz`` Python package (the ``plots`` extra); svg and png also need Graphviz's ``dot``
program. ``docs/state_machine.md`` holds the mermaid diagrams (``tools/gen_docs.py`` rewrites
them; a test fails when they are stale).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from typing import Any

from plc_ctrl.control.states import make_joint_machine, make_robot_machine, JointModel, RobotModel

FORMATS = ("mermaid", "dot", "svg", "png")
MACHINES = ("robot", "joint")


class DiagramError(Exception):
    """A diagram that cannot be drawn here: the message says what to install."""


def _graph(machine: str, engine: str, title: str) -> Any:
    from transitions.extensions.diagrams import GraphMachine, HierarchicalGraphMachine

    if machine == "robot":
        model: Any = RobotModel()
        make_robot_machine(model, HierarchicalGraphMachine, graph_engine=engine, title=title, show_conditions=False)
    else:
        model = JointModel("chain", 1)
        make_joint_machine([model], GraphMachine, graph_engine=engine, title=title)
    return model.get_graph()


def titles(config: Any = None) -> dict[str, str]:
    robot = f"{config.name}: robot" if config is not None else "robot"
    joints = "joint (one machine over every joint)"
    if config is not None:
        joints = f"{config.name}: joint (one machine over " + ", ".join(
            f"{c.name} joints 1–{c.n_joints}" for c in config.chains) + ")"
    return {"robot": robot, "joint": joints}


def mermaid(machine: str, title: str | None = None) -> str:
    """The machine as mermaid ``stateDiagram-v2`` text."""
    return _graph(machine, "mermaid", title or machine).draw(None).strip() + "\n"


def dot_source(machine: str, title: str | None = None) -> str:
    try:
        import graphviz  # noqa: F401
    except ImportError:
        raise DiagramError("dot, svg and png need the graphviz Python package: pip install graphviz "
                           "(or install plc-ctrl with its 'plots' extra); --format mermaid needs nothing") from None
    return _graph(machine, "graphviz", title or machine).source


def render(machines: list[str], fmt: str, config: Any = None) -> str | bytes:
    t = titles(config)
    if fmt == "mermaid":
        return "\n".join(mermaid(m, t[m]) for m in machines)
    sources = [dot_source(m, t[m]) for m in machines]
    if fmt == "dot":
        return "\n".join(sources)
    if shutil.which("dot") is None:
        raise DiagramError(f"--format {fmt} needs Graphviz's dot program on PATH (Debian: apt install graphviz); "
                           f"--format dot or mermaid work without it")
    import graphviz

    if len(sources) == 1:
        return graphviz.Source(sources[0]).pipe(format=fmt)
    # two machines in one picture: each its own cluster
    body = []
    for m, src in zip(machines, sources):
        inner = src[src.index("{") + 1: src.rindex("}")]
        body.append(f"subgraph cluster_{m} {{\n{inner}\n}}")
    return graphviz.Source("digraph plc {\n" + "\n".join(body) + "\n}").pipe(format=fmt)


# -- docs/state_machine.md -----------------------------------------------------------------------
def _markers(machine: str) -> tuple[str, str]:
    return f"<!-- diagram:{machine}:begin -->", f"<!-- diagram:{machine}:end -->"


def render_doc(text: str) -> str:
    """``text`` with the generated mermaid blocks between their markers rewritten."""
    for m in MACHINES:
        begin, end = _markers(m)
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        text = f"{head}{begin}\n```mermaid\n{mermaid(m, titles()[m])}```\n{end}{tail}"
    return text


# -- the command ---------------------------------------------------------------------------------
def register(sub: Any) -> None:
    p = sub.add_parser("diagram", help="draw the robot and joint state machines (mermaid, dot, svg, png)")
    p.add_argument("--config", help="robot config: names the robot and its joints in the titles")
    p.add_argument("--format", default="mermaid", choices=FORMATS,
                   help="mermaid text (default; needs nothing), dot source (the graphviz package), "
                        "or svg / png (also Graphviz's dot program; need --out)")
    p.add_argument("--machine", default="both", choices=("both",) + MACHINES,
                   help="the robot's machine, the joints' machine, or both (default)")
    p.add_argument("--out", type=Path, help="write here instead of stdout (svg and png need it)")
    p.set_defaults(func=_cmd)


PREFIX = "plc diagram"  # every error line: "plc diagram: <what>: <why>"


def _cmd(args: argparse.Namespace) -> int:
    from plc_ctrl.config import ConfigError, load_config

    if args.format in ("svg", "png") and args.out is None:
        print(f"{PREFIX}: --format {args.format} needs --out FILE", file=sys.stderr)
        return 2
    try:
        cfg = load_config(args.config, check_budget=False) if args.config else None  # names only
    except ConfigError as e:
        print(f"{PREFIX}: {e}", file=sys.stderr)
        return 2
    machines = list(MACHINES) if args.machine == "both" else [args.machine]
    try:
        out = render(machines, args.format, cfg)
    except DiagramError as e:
        print(f"{PREFIX}: {e}", file=sys.stderr)
        return 1
    if args.out is None:
        sys.stdout.write(out if isinstance(out, str) else out.decode())
        return 0
    try:
        if isinstance(out, bytes):
            args.out.write_bytes(out)
        else:
            args.out.write_text(out)
    except OSError as e:
        print(f"{PREFIX}: --out {args.out}: cannot write: {e.strerror or e}", file=sys.stderr)
        return 2
    return 0
