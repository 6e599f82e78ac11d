"""Pictures of the models (optional extra: ``pip install -e '.[plots]'``).

matplotlib is imported lazily inside each function; without it a
:class:`MatplotlibMissing` error says how to install it.  Every function writes one PNG to
``path`` and returns the path.  ``python -m plc_ctrl.commands.plots [OUTDIR]`` renders the docs'
figures (into ``docs`` by default; ``--help`` says so).
"""
from __future__ import annotations

import argparse
import errno
import os
import sys

import numpy as np

from plc_ctrl.model import stiffness as st
from plc_ctrl.model import torsion as tor
from plc_ctrl.model.kinematics import ChainGeometry

__all__ = ["MatplotlibMissing", "plot_workspace", "plot_anisotropy", "plot_normalized_scatter",
           "plot_torsion", "plot_force_deflection", "render_docs_figures"]

MISSING_MSG = "matplotlib is not installed: pip install -e '.[plots]'"


class MatplotlibMissing(RuntimeError):
    pass


def pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg", force=True)
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover - depends on the environment
        raise MatplotlibMissing(MISSING_MSG) from None
    return plt


def save_figure(fig, path):
    d = os.path.dirname(os.path.abspath(os.fspath(path)))
    if os.path.exists(d) and not os.path.isdir(d):  # else makedirs says only "File exists"
        raise NotADirectoryError(errno.ENOTDIR, f"{d} is not a directory", d)
    os.makedirs(d, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def _weakest_stiffness(C):
    """Stiffness along the most compliant direction: 1 / lambda_max(C) (N/mm)."""
    return 1.0 / np.linalg.eigvalsh(C)[..., -1]


def plot_workspace(geometry: ChainGeometry, workspace, path, *, model: str = "paper",
                   max_points: int = 40_000, seed: int = 0):
    """Workspace point cloud (fig:kinematics C) coloured by the firmed stiffness along the
    weakest direction, best configuration per tip."""
    plt = pyplot()
    U = workspace.unique_positions
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(U, min(U, max_points), replace=False))
    # best (stiffest) configuration at each picked tip
    counts = np.diff(workspace.starts)[pick]
    cfg = workspace.configs_of_unique(pick)
    k = _weakest_stiffness(st.firmed_compliance_q(geometry, workspace.q_rad(cfg), model=model))
    owner = np.repeat(np.arange(len(pick)), counts)
    kbest = np.full(len(pick), -np.inf)
    np.maximum.at(kbest, owner, k)
    P = workspace.unique_positions_mm[pick]
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    sc = ax.scatter(P[:, 0], P[:, 1], P[:, 2], c=kbest, s=1.0, cmap="viridis")
    ax.set_xlabel("x (mm)"), ax.set_ylabel("y (mm)"), ax.set_zlabel("z (mm)")
    ax.set_title(f"{geometry.name}: {workspace.configurations} configurations, "
                 f"{workspace.unique_positions} tips")
    fig.colorbar(sc, ax=ax, shrink=0.6, pad=0.12, label="weakest-direction firmed stiffness (N/mm)")
    ax2 = fig.add_subplot(1, 2, 2)
    band = np.abs(P[:, 1]) < 3.0  # section view: thickness of the working surface
    ax2.scatter(P[band, 0], P[band, 2], c=kbest[band], s=2.0, cmap="viridis")
    ax2.set_aspect("equal")
    ax2.set_xlabel("x (mm)"), ax2.set_ylabel("z (mm)")
    ax2.set_title("section |y| < 3 mm")
    return save_figure(fig, path)


def plot_anisotropy(geometry: ChainGeometry, q_list_rad, path, *, model: str = "paper",
                    force_n: float = 50.0, all_configurations: bool | None = None):
    """fig:omnistiffness: (C) displacement clouds under ``force_n`` in sampled directions for
    the given configurations, coloured by |F|/|delta|; (D) k_x, k_y, k_z over all
    configurations (when enumerable, up to 10^6)."""
    plt = pyplot()
    qs = [np.asarray(q, float) for q in q_list_rad][:4]
    if all_configurations is None:
        all_configurations = geometry.teeth**geometry.n <= 10**6 and geometry.individually_controllable.all()
    ncol = len(qs) + (1 if all_configurations else 0)
    fig = plt.figure(figsize=(5.4 * ncol, 4.6))
    u = st.sphere_directions(24, 48)
    for i, q in enumerate(qs):
        C = st.firmed_compliance_q(geometry, q, model=model)
        _, disp, secant, _ = st.anisotropy_sphere(C, u, force_n)
        ax = fig.add_subplot(1, ncol, i + 1, projection="3d")
        sc = ax.scatter(disp[:, 0], disp[:, 1], disp[:, 2], c=secant, s=3, cmap="plasma")
        ax.set_title("q = [" + " ".join(f"{d:.0f}" for d in np.degrees(q) % 360) + "] deg", fontsize=9)
        ax.set_xlabel("dx (mm)"), ax.set_ylabel("dy (mm)"), ax.set_zlabel("dz (mm)")
        fig.colorbar(sc, ax=ax, shrink=0.55, pad=0.16, label=f"|F|/|d| (N/mm), |F| = {force_n:g} N")
    if all_configurations:
        from plc_ctrl.model.workspace import build_workspace

        ws = build_workspace(geometry)
        k = st.stiffness_xyz_n_per_mm(st.firmed_compliance_q(geometry, ws.all_q_rad(), model=model))
        ax = fig.add_subplot(1, ncol, ncol)
        bins = np.linspace(k.min() * 0.95, k.max() * 1.05, 80)
        for j, name in enumerate("xyz"):
            ax.hist(k[:, j], bins=bins, histtype="step", label=f"k_{name}")
        ax.set_xlabel("firmed stiffness (N/mm)"), ax.set_ylabel("configurations")
        ax.set_title(f"all {ws.configurations} configurations")
        ax.legend()
    return save_figure(fig, path)


def plot_normalized_scatter(table: dict, path):
    """fig:summarize scatter: normalised min vs max stiffness, log-log, ratio lines 2/5/10."""
    plt = pyplot()
    ok = np.isfinite(table["max_normalized"]) & np.isfinite(table["min_normalized"])
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    for i in np.flatnonzero(ok):
        ours = bool(table["ours"][i])
        ax.scatter(table["min_normalized"][i], table["max_normalized"][i], s=60 if ours else 25,
                   marker="*" if ours else "o", color="crimson" if ours else "steelblue", zorder=3)
        ax.annotate(table["reference"][i].split(" (")[0], (table["min_normalized"][i], table["max_normalized"][i]),
                    fontsize=6, xytext=(3, 3), textcoords="offset points")
    lo = np.nanmin(table["min_normalized"][ok]) / 2
    hi = np.nanmax(table["max_normalized"][ok]) * 2
    x = np.geomspace(lo, hi, 10)
    for r in (2, 5, 10):
        ax.plot(x, r * x, "--", lw=0.8, color="gray")
        ax.annotate(f"x{r}", (x[2], r * x[2]), fontsize=7, color="gray")
    ax.set_xscale("log"), ax.set_yscale("log")
    ax.set_xlabel("normalised min stiffness (N/mm^2)"), ax.set_ylabel("normalised max stiffness (N/mm^2)")
    ax.set_title("Appendix B: K_nb = K_b L^3 / R^4 (table rows incl. off-plot *)")
    return save_figure(fig, path)


def plot_torsion(geometry: ChainGeometry, path, *, torque_nmm: float = 1000.0):
    """fig:experiment_setup: (A) twist stiffness of skin vs spine for skin diameters,
    (B) skin twist under 1 N m vs inner diameter for 2, 4, 6, 8 convolutions (they overlap)."""
    plt = pyplot()
    g = geometry
    l0 = float(g.length_mm[0])
    d = np.linspace(12.0, g.skin_outer_diameter_mm - 1.0, 40)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    spine_k = torque_nmm / tor.spine_twist_rad(torque_nmm, l0, g.spine_outer_diameter_mm,
                                               g.spine_inner_diameter_mm, g.shear_modulus_mpa)
    for D in (18.0, 22.0, 26.0):
        dd = d[d < D]
        k = torque_nmm / tor.skin_twist_rad(torque_nmm, l0, D, dd, g.skin_thickness_mm,
                                            g.skin_shear_modulus_mpa, 4)
        a.plot(dd, k / 1000.0, label=f"skin, D = {D:g} mm")
    a.axhline(spine_k / 1000.0, color="k", ls="--", label="resin spine")
    a.set_yscale("log")
    a.set_xlabel("skin inner diameter d (mm)"), a.set_ylabel("twist stiffness (N m/rad)")
    a.legend(fontsize=8)
    for N, ls in zip((2, 4, 6, 8), ("-", "--", ":", "-.")):
        tw = tor.skin_twist_rad(torque_nmm, l0, g.skin_outer_diameter_mm, d, g.skin_thickness_mm,
                                g.skin_shear_modulus_mpa, N)
        b.plot(d, np.degrees(tw), ls, label=f"{N} convolutions")
    b.set_xlabel("skin inner diameter d (mm)"), b.set_ylabel(f"twist under {torque_nmm / 1000:g} N m (deg)")
    b.set_title("curves overlap: no dependence on convolutions")
    b.legend(fontsize=8)
    return save_figure(fig, path)


def plot_force_deflection(geometry: ChainGeometry, path, tensions_n=(0, 30, 40, 50)):
    """fig:unlock_stiff_experiment_setup B (loading branch): force vs deflection per tension."""
    plt = pyplot()
    d = np.linspace(0.0, 8.0, 200)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    k_f = float(st.single_unit_firmed_stiffness_n_per_mm(geometry))
    for T in tensions_n:
        ax.plot(d, st.force_deflection_n(d, T, geometry), label=f"T = {T:g} N")
    ax.plot(d, k_f * d, "k--", lw=0.8, label=f"firmed {k_f:.1f} N/mm")
    ax.set_ylim(0, 1.1 * float(st.force_deflection_n(8.0, max(tensions_n), geometry)))
    ax.set_xlabel("deflection (mm)"), ax.set_ylabel("push force (N)")
    ax.set_title(f"single unit, push {geometry.fulcrum_height_mm:g} mm above the fulcrum")
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def render_docs_figures(outdir="docs"):
    """Render the docs' model pictures into ``outdir``."""
    from plc_ctrl.model.data import comparison_table_resource
    from plc_ctrl.model.workspace import build_workspace

    arm = ChainGeometry.paper_arm(5)
    out = []
    out.append(plot_workspace(arm, build_workspace(arm), os.path.join(outdir, "workspace.png")))
    qs = np.radians([[0, 0, 0, 0, 0], [0, 180, 0, 180, 0], [0, 36, 72, 108, 144], [0, 90, 270, 0, 180]])
    qs = np.radians(np.round(np.degrees(qs) / 36) * 36)
    out.append(plot_anisotropy(arm, qs, os.path.join(outdir, "anisotropy.png")))
    table = st.parse_comparison_csv(comparison_table_resource().read_text())
    out.append(plot_normalized_scatter(table, os.path.join(outdir, "normalized_stiffness.png")))
    out.append(plot_torsion(arm, os.path.join(outdir, "torsion.png")))
    out.append(plot_force_deflection(ChainGeometry.paper_arm(1), os.path.join(outdir, "force_deflection.png")))
    return out


def bench_push(runs: list, path: str) -> None:
    """``plc experiment bench-push --plot``: force against deformation, one line a tension."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for run in runs:
        line, = ax.plot(run.deflection_mm[run.outbound], run.force_n[run.outbound], lw=1.6,
                        label=f"T = {run.tension_n:g} N (sep. {run.separation_force_n:.1f} N)")
        ax.plot(run.deflection_mm[~run.outbound], run.force_n[~run.outbound], lw=1.0, ls="--", color=line.get_color())
    ax.set_xlabel("deformation (mm)")
    ax.set_ylabel("force (N)")
    ax.set_title("single unit push, 0 → 8 mm and back (dashed): simulated")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    """``python -m plc_ctrl.commands.plots [OUTDIR]``: the docs' model figures."""
    ap = argparse.ArgumentParser(
        prog="python -m plc_ctrl.commands.plots",
        description="Render the docs' model figures (workspace, anisotropy, normalised stiffness, torsion, "
                    "force-deflection) as PNG files into OUTDIR. Needs the plots extra: pip install -e '.[plots]'.")
    ap.add_argument("outdir", nargs="?", default="docs", metavar="OUTDIR",
                    help="directory to write the PNG files into, made if missing (default: docs)")
    args = ap.parse_args(argv)
    try:
        for path in render_docs_figures(args.outdir):
            print(path)
    except MatplotlibMissing as e:
        print(f"plots: {e}", file=sys.stderr)
        return 1
    except OSError as e:
        print(f"plots: {args.outdir}: cannot write: {e.strerror or e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

