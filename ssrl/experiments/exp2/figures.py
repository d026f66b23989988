"""Experiment 2's figures: cart paths over the lattice and the cliffs (Figs. 16-17), and success
over the Leader's learning episodes (Fig. 18)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ssrl.experiments.exp1.figures import pyplot
from ssrl.experiments.exp2.config import Exp2Config
from ssrl.tasks import checkpoints as cp


def _draw_arena(ax) -> None:
    import matplotlib.patches as mpatches  # matplotlib loads at the first figure

    lattice = cp.build_lattice()
    for x0, x1, y0, y1 in cp.PITS.values():
        ax.add_patch(mpatches.Rectangle((x0, y0), x1 - x0, y1 - y0, fc="darkred", alpha=0.7))
    for k, (x, y) in enumerate(lattice.nodes):
        final = k == lattice.final
        ax.add_patch(
            mpatches.Circle(
                (x, y), cp.GOAL_RADIUS, fill=final, fc="tab:orange", ec="0.4", alpha=0.5
            )
        )
    (ax0, ax1), (ay0, ay1) = cp.ARENA
    ax.set_xlim(ax0, ax1)
    ax.set_ylim(ay0, ay1)
    ax.set_aspect("equal")


def exp2_figures(run_dir: Path, config: Exp2Config, rows, steps, summary, last: int = 200) -> None:

    plt = pyplot()
    from matplotlib.collections import LineCollection

    names = list(config.followers)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.6), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        st, r = steps[name], rows[name][-last:]
        po = st["path_offsets"]
        ok = [st["path"][po[x["episode"]] : po[x["episode"] + 1]] for x in r if x["success"]]
        bad = [st["path"][po[x["episode"]] : po[x["episode"] + 1]] for x in r if not x["success"]]
        _draw_arena(ax)
        ax.add_collection(LineCollection(bad, colors="0.45", linewidths=0.4, alpha=0.5))
        ax.add_collection(LineCollection(ok, colors="tab:red", linewidths=0.4, alpha=0.5))
        rate = np.mean([x["success"] for x in r])
        ax.set_title(f"{name}: last {len(r)} episodes, {rate:.0%} reach F", fontsize=8)
    fig.tight_layout()
    fig.savefig(run_dir / "trajectories.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for name in names:
        curve = summary["followers"][name]["learning_curve"]
        x = (np.arange(len(curve)) + 1) * config.block
        ax.plot(x, curve, marker="o", ms=3, label=name)
    ax.set_xlabel("Leader's learning episode")
    ax.set_ylabel(f"success per {config.block} episodes")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(run_dir / "success.png", dpi=120)
    plt.close(fig)
