"""Pictures of configurations: the backbone of every chain of a robot in 3D, in the robot frame.

``backbone_mm`` is the geometry (pure numpy, vectorised over configurations): each unit's centre
curve sampled along its arc, the ring centres and frames, the tool tip — all from
``model.kinematics``. The drawing functions take configurations and write a file:

- ``write_configuration_picture``: one configuration (``plc fk --plot``): units, rings, tool;
- ``write_plan_picture``: a plan's configurations (``plc plan --plot``), a GIF animated through
  them (matplotlib's PillowWriter) or a PNG of them all, the last one bold.

matplotlib (the ``plots`` extra) is imported only when drawing, with the Agg backend; without it
``MatplotlibMissing`` says how to install it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from plc_ctrl.model.kinematics import ChainGeometry, chain_frames, unit_transform
from .plots import MatplotlibMissing, pyplot

__all__ = ["Backbone", "PictureError", "MatplotlibMissing", "PLAN_SUFFIXES", "FK_SUFFIXES", "backbone_mm",
           "ring_circles_mm", "check_picture_path", "write_configuration_picture", "write_plan_picture",
           "PICTURE_SIZE_IN", "PNG_DPI", "GIF_DPI"]

PLAN_SUFFIXES = (".gif", ".png")
FK_SUFFIXES = (".png",)
SAMPLES_PER_UNIT = 8  # points along each unit's arc (a bent unit is a circular arc)
PICTURE_SIZE_IN = (5.0, 4.5)
PNG_DPI = 100  # 500 x 450 px
GIF_DPI = 72  # 360 x 324 px: an animation of tens of frames stays a few hundred kB
GIF_FPS = 2
RING_SEGMENTS = 24


class PictureError(ValueError):
    """A picture that cannot be written: one line naming the file."""


# --------------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class Backbone:
    """One chain over M configurations, robot frame, mm."""

    centre_mm: np.ndarray  # (M, n * SAMPLES + 1, 3): the units' centre curves, base to end frame
    frames_R: np.ndarray  # (M, n + 1, 3, 3): frame i-1 sits at joint i (its z: the joint's axis); frame n the end
    frames_p_mm: np.ndarray  # (M, n + 1, 3): the ring centres (joints 1..n), then the end of the last unit
    tip_mm: np.ndarray  # (M, 3): the tool tip
    samples_per_unit: int

    def unit_curve(self, unit: int) -> np.ndarray:
        """(M, samples + 1, 3): the centre curve of unit ``unit`` (1-based)."""
        s = self.samples_per_unit
        return self.centre_mm[:, (unit - 1) * s: unit * s + 1]


def backbone_mm(geometry: ChainGeometry, q_rad, samples_per_unit: int = SAMPLES_PER_UNIT) -> Backbone:
    """The backbone of ``geometry`` at configurations ``q_rad`` ((M, n) or (n,): M = 1).

    A point a fraction f along a unit is the exit of the same arc with length f L and bend f beta,
    so every sample is exact on the arc; the sample at f = 1 is the unit's exit frame."""
    q = np.atleast_2d(np.asarray(q_rad, float))
    M, n = q.shape
    Rc, pc = chain_frames(q, geometry.length_mm, geometry.beta_rad)  # (M, n+1, 3, 3), (M, n+1, 3)
    f = np.arange(1, samples_per_unit + 1) / samples_per_unit
    centre = np.empty((M, n * samples_per_unit + 1, 3))
    centre[:, 0] = pc[:, 0]
    for j in range(n):  # a loop over units, vectorised over configurations and samples
        _, p_local = unit_transform(q[:, j, None], f * geometry.length_mm[j], f * geometry.beta_rad[j])
        centre[:, 1 + j * samples_per_unit: 1 + (j + 1) * samples_per_unit] = (
            pc[:, j, None] + np.einsum("mab,msb->msa", Rc[:, j], p_local))
    tip = pc[:, -1] + np.einsum("mab,b->ma", Rc[:, -1], geometry.tool_mm)
    Rb = geometry.base_rotation
    return Backbone(geometry.to_robot_mm(centre), np.einsum("ab,mkbc->mkac", Rb, Rc), geometry.to_robot_mm(pc),
                    geometry.to_robot_mm(tip), samples_per_unit)


def ring_circles_mm(backbone: Backbone, radius_mm: float, segments: int = RING_SEGMENTS) -> np.ndarray:
    """(M, n, segments + 1, 3): the locking ring of every joint, a circle about its axis."""
    a = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    R = backbone.frames_R[:, :-1]
    x, y = R[..., :, 0], R[..., :, 1]  # (M, n, 3): the ring's plane
    return (backbone.frames_p_mm[:, :-1, None, :]
            + radius_mm * (np.cos(a)[None, None, :, None] * x[:, :, None, :]
                           + np.sin(a)[None, None, :, None] * y[:, :, None, :]))


def _ring_radius_mm(geometry: ChainGeometry) -> float:
    return 0.5 * geometry.skin_outer_diameter_mm


# --------------------------------------------------------------------------------- files
def check_picture_path(path: str | os.PathLike, suffixes: Sequence[str]) -> Path:
    """The picture's path, or a PictureError before anything is computed."""
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise PictureError(f"--plot {path}: unsupported picture type {p.suffix or '(none)'!r} "
                           f"(use {' or '.join(suffixes)})")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise PictureError(f"--plot {path}: no such directory {str(parent)!r}")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise PictureError(f"--plot {path}: not writable")
    return p


def _save_png(fig, path: str) -> None:
    """A palette PNG (a line drawing needs no more than 128 colours): a few tens of kB."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=PNG_DPI)
    buf.seek(0)
    with Image.open(buf) as im:
        small = im.convert("RGB").quantize(colors=128)
    _saved(lambda: small.save(path, format="PNG", optimize=True), path)


def _saved(write, path) -> None:
    try:
        write()
    except OSError as e:
        raise PictureError(f"--plot {path}: {e.strerror or e}") from None


# --------------------------------------------------------------------------------- drawing
CHAIN_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


class _ChainArtists:
    """The lines of one chain in one configuration; ``show(k)`` moves them to configuration k."""

    def __init__(self, ax, geometry: ChainGeometry, backbone: Backbone, colour: str, *, alpha: float = 1.0,
                 width: float = 3.0, rings: bool = True):
        self.b = backbone
        self.rings = ring_circles_mm(backbone, _ring_radius_mm(geometry)) if rings else None
        light = _lighter(colour)
        self.units = [ax.plot([], [], [], color=colour if u % 2 else light, lw=width, alpha=alpha,
                              solid_capstyle="round")[0] for u in range(1, geometry.n + 1)]
        self.ring_lines = ([ax.plot([], [], [], color="0.35", lw=0.8, alpha=alpha)[0] for _ in range(geometry.n)]
                           if rings else [])
        self.tool = ax.plot([], [], [], color="k", lw=1.5, alpha=alpha)[0]
        self.tip = ax.plot([], [], [], "o", color="k", ms=3.5, alpha=alpha)[0]

    def show(self, k: int) -> list:
        for u, line in enumerate(self.units, 1):
            _set(line, self.b.unit_curve(u)[k])
        for j, line in enumerate(self.ring_lines):
            _set(line, self.rings[k, j])
        _set(self.tool, np.stack([self.b.frames_p_mm[k, -1], self.b.tip_mm[k]]))
        _set(self.tip, self.b.tip_mm[k][None])
        return [*self.units, *self.ring_lines, self.tool, self.tip]


def _set(line, pts: np.ndarray) -> None:
    line.set_data_3d(pts[:, 0], pts[:, 1], pts[:, 2])


def _lighter(colour: str) -> tuple:
    from matplotlib.colors import to_rgb

    return tuple(0.55 * c + 0.45 for c in to_rgb(colour))


def _axes(title: str, dpi: int):
    plt = pyplot()
    fig = plt.figure(figsize=PICTURE_SIZE_IN, dpi=dpi)
    ax = fig.add_axes((0.0, 0.05, 0.95, 0.88), projection="3d")
    ax.set_xlabel("x (mm)", fontsize=8), ax.set_ylabel("y (mm)", fontsize=8), ax.set_zlabel("z (mm)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.view_init(elev=18, azim=-62)
    fig.suptitle(title, fontsize=9, y=0.98)
    return fig, ax


def _fit(ax, points: np.ndarray) -> None:
    """Equal scale on every axis, every point in view."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    mid, half = (lo + hi) / 2.0, max(float((hi - lo).max()) / 2.0, 10.0) * 1.05
    ax.set_xlim(mid[0] - half, mid[0] + half), ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1), zoom=1.0)


def _all_points(pairs) -> np.ndarray:
    pts = []
    for g, b in pairs:
        pts += [b.centre_mm.reshape(-1, 3), b.tip_mm, ring_circles_mm(b, _ring_radius_mm(g)).reshape(-1, 3)]
    return np.concatenate(pts)


def _bases(ax, pairs) -> None:
    """Each chain's base (a black square) and its name."""
    for g, b in pairs:
        base = b.frames_p_mm[0, 0]
        ax.scatter(*base, marker="s", color="k", s=16)
        ax.text(base[0], base[1], base[2] - 1.5 * _ring_radius_mm(g), g.name, fontsize=8, ha="center")


def _close(fig) -> None:
    import matplotlib.pyplot as plt

    plt.close(fig)


def write_configuration_picture(chains: Sequence[tuple[ChainGeometry, Any]], path, *, title: str = "",
                                label_joints: bool = True) -> str:
    """One configuration of a robot: ``chains`` is (geometry, q_rad (n,)) for every chain drawn.
    Units alternate shades, every joint's ring is drawn, the tool is the black segment."""
    path = os.fspath(path)
    check_picture_path(path, FK_SUFFIXES)
    fig, ax = _axes(title, PNG_DPI)
    pairs = [(g, backbone_mm(g, q)) for g, q in chains]
    _bases(ax, pairs)
    for i, (g, b) in enumerate(pairs):
        _ChainArtists(ax, g, b, CHAIN_COLOURS[i % len(CHAIN_COLOURS)]).show(0)
        if label_joints:
            rim = b.frames_p_mm[0, :-1] + 1.3 * _ring_radius_mm(g) * b.frames_R[0, :-1, :, 0]
            for j in range(g.n):
                ax.text(*rim[j], f"{j + 1}", fontsize=7, color="0.2")
    _fit(ax, _all_points(pairs))
    _save_png(fig, path)
    _close(fig)
    return path


def plan_backbones(report) -> list[tuple[ChainGeometry, Backbone]]:
    """Every chain of a plan over all its configurations, in order (one FK call per chain)."""
    cfg, configs = report.cfg, report.configurations
    out = []
    for chain in cfg.chains:
        q = np.array([c.teeth[chain.name] for c in configs], float) * chain.tooth_rad
        g = chain.geometry()
        out.append((g, backbone_mm(g, q)))
    return out


def write_plan_picture(report, path) -> str:
    """A plan's configurations (``plc_ctrl.commands.plans.PlanReport``): an animated GIF, one frame per
    configuration, the start shown faint throughout; or a PNG of them all, the last one bold."""
    path = os.fspath(path)
    check_picture_path(path, PLAN_SUFFIXES)
    pairs = plan_backbones(report)
    labels = [c.after for c in report.configurations]
    if path.lower().endswith(".gif"):
        _write_gif(report.task, pairs, labels, path)
    else:
        _write_png(report.task, pairs, labels, path)
    return path


def _start_ghosts(ax, pairs) -> None:
    for g, b in pairs:
        ax.plot(*b.centre_mm[0].T, color="0.6", lw=1.0, ls="--")


def _write_png(task: str, pairs, labels, path: str) -> None:
    fig, ax = _axes(f"{task}: {len(labels)} configurations (start dashed, end bold)", PNG_DPI)
    _start_ghosts(ax, pairs)
    _bases(ax, pairs)
    last = len(labels) - 1
    for i, (g, b) in enumerate(pairs):
        colour = CHAIN_COLOURS[i % len(CHAIN_COLOURS)]
        for k in range(1, last):
            ax.plot(*b.centre_mm[k].T, color=colour, lw=1.0, alpha=0.3)
        _ChainArtists(ax, g, b, colour).show(last)
    _fit(ax, _all_points(pairs))
    _save_png(fig, path)
    _close(fig)


def _write_gif(task: str, pairs, labels, path: str) -> None:
    from matplotlib.animation import FuncAnimation, PillowWriter

    fig, ax = _axes(task, GIF_DPI)
    _start_ghosts(ax, pairs)
    _bases(ax, pairs)
    artists = [_ChainArtists(ax, g, b, CHAIN_COLOURS[i % len(CHAIN_COLOURS)]) for i, (g, b) in enumerate(pairs)]
    caption = fig.text(0.02, 0.02, "", fontsize=7)
    _fit(ax, _all_points(pairs))

    def frame(k: int) -> list:
        caption.set_text(f"{k + 1}/{len(labels)}: {labels[k]}")
        return [a for c in artists for a in c.show(k)] + [caption]

    anim = FuncAnimation(fig, frame, frames=len(labels), blit=False)
    _saved(lambda: anim.save(path, writer=PillowWriter(fps=GIF_FPS), dpi=GIF_DPI), path)
    _close(fig)
