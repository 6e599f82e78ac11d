"""Regenerate the pictures of the shipped tasks and robots in docs/img/.

    .venv/bin/python tools/gen_pictures.py [OUTDIR]     # OUTDIR: docs/img by default; --help

Per task config/tasks/<robot>_*.yaml: <task>.png (every configuration of its plan, the last bold)
and, when the plan moves, <task>.gif (animated through them) — what
``plc plan --config C TASK --plot FILE`` writes. Per robot config: robot_<name>.png, every chain
at its initial angles (``plc fk --plot``). Prints one JSON line per file (path, bytes, seconds).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from plc_ctrl.commands import pictures  # noqa: E402
from plc_ctrl.config import load_config  # noqa: E402
from plc_ctrl.commands.plans import build_plan  # noqa: E402
from plc_ctrl.control.tasks import load_task  # noqa: E402

DEFAULT_OUTDIR = ROOT / "docs" / "img"

# a task file's name starts with the robot it is written for
ROBOT_OF_PREFIX = {"arm": "five_unit_arm", "gripper": "gripper", "pipe": "pipe_robot"}


def robot_config(task: Path) -> Path | None:
    name = ROBOT_OF_PREFIX.get(task.stem.split("_", 1)[0])
    return None if name is None else ROOT / "config" / f"{name}.yaml"


def timed(write, path: Path) -> dict:
    t0 = time.perf_counter()
    write(path)
    return {"path": str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path),
            "bytes": path.stat().st_size, "seconds": round(time.perf_counter() - t0, 3)}


def task_pictures(task_path: Path, outdir: Path) -> list[dict]:
    config = robot_config(task_path)
    if config is None:
        print(f"gen_pictures: {task_path.name}: no robot config for its prefix (known: "
              f"{', '.join(ROBOT_OF_PREFIX)}); skipped", file=sys.stderr)
        return []
    cfg = load_config(config)
    report = build_plan(cfg, load_task(task_path, cfg))
    out = [timed(lambda p: pictures.write_plan_picture(report, p), outdir / f"{task_path.stem}.png")]
    if report.joint_moves:
        out.append(timed(lambda p: pictures.write_plan_picture(report, p), outdir / f"{task_path.stem}.gif"))
    return out


def robot_picture(config: Path, outdir: Path) -> dict:
    import numpy as np

    cfg = load_config(config)
    chains = [(c.geometry(), np.array(c.initial_q_rad)) for c in cfg.chains]
    return timed(lambda p: pictures.write_configuration_picture(chains, p, title=f"{cfg.name}: initial angles"),
                 outdir / f"robot_{cfg.name}.png")


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="tools/gen_pictures.py",
        description="Regenerate the pictures of the shipped tasks and robots: per task config/tasks/<robot>_*.yaml "
                    "<task>.png (and <task>.gif when its plan moves), per robot config robot_<name>.png. Prints one "
                    "JSON line per file (path, bytes, seconds).")
    ap.add_argument("outdir", nargs="?", type=Path, default=DEFAULT_OUTDIR, metavar="OUTDIR",
                    help=f"directory to write the pictures into, made if missing (default: "
                         f"{DEFAULT_OUTDIR.relative_to(ROOT)} of the checkout)")
    return ap


def main(argv: list[str] | None = None) -> int:
    outdir = parser().parse_args(argv).outdir
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"gen_pictures: {outdir}: cannot make the directory: {e.strerror or e}", file=sys.stderr)
        return 2
    written = [robot_picture(ROOT / "config" / f"{name}.yaml", outdir) for name in sorted(set(ROBOT_OF_PREFIX.values()))]
    for task in sorted((ROOT / "config" / "tasks").glob("*.yaml")):
        written += task_pictures(task, outdir)
    for w in written:
        print(json.dumps(w))
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except (pictures.PictureError, pictures.MatplotlibMissing, ValueError) as e:
        print(f"gen_pictures: {e}", file=sys.stderr)
        sys.exit(1)
