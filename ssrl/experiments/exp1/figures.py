"""Figures after the paper's (Figs. 10-14), drawn with matplotlib's Agg backend."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ssrl.experiments.metrics import moving_average
from ssrl.followers.registry import FOLLOWERS

GOAL_RADIUS = 1.0
SMOOTH = 50  # trials in the moving averages of the time-course figures


def pyplot():
    """matplotlib's pyplot on the Agg backend (files only, no display), loaded at the first
    figure: importing an experiment loads no plotting library."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _phase_bounds(rows: list[dict]) -> list[int]:
    return [r["trial"] for a, r in zip(rows, rows[1:], strict=False) if r["phase"] != a["phase"]]


def _draw_goals(ax, goals: Mapping[str, Sequence[float]], highlight: str | None = None) -> None:
    import matplotlib.patches as mpatches

    for name, (x, y) in goals.items():
        on = name == highlight
        ax.add_patch(
            mpatches.Circle(
                (x, y),
                GOAL_RADIUS,
                fill=on,
                alpha=0.35 if on else 1.0,
                lw=1.2,
                ec="tab:orange" if on else "0.5",
                fc="tab:orange",
            )
        )
        ax.annotate(name, (x, y), ha="center", va="center", fontsize=7)


def trajectories(
    path: Path,
    goals: Mapping[str, Sequence[float]],
    rows: Mapping[str, list[dict]],
    steps: Mapping[str, dict],
    max_per_panel: int = 1000,
) -> None:
    """Figs. 10-11: every trial's path per Follower and phase; red reached, grey missed."""
    plt = pyplot()
    from matplotlib.collections import LineCollection

    names = list(rows)
    phases = sorted({r["phase"] for r in rows[names[0]] if r.get("block", "learn") == "learn"})
    fig, axes = plt.subplots(
        len(names), len(phases), figsize=(3.2 * len(phases), 3.2 * len(names)), squeeze=False
    )
    for i, name in enumerate(names):
        st, r = steps[name], rows[name]
        po = st["path_offsets"]
        for j, p in enumerate(phases):
            ax = axes[i][j]
            trials = [x for x in r if x["phase"] == p][-max_per_panel:]
            ok = [st["path"][po[x["trial"]] : po[x["trial"] + 1]] for x in trials if x["success"]]
            bad = [
                st["path"][po[x["trial"]] : po[x["trial"] + 1]] for x in trials if not x["success"]
            ]
            ax.add_collection(LineCollection(bad, colors="0.6", linewidths=0.3, alpha=0.4))
            ax.add_collection(LineCollection(ok, colors="tab:red", linewidths=0.3, alpha=0.4))
            rate = np.mean([x["success"] for x in trials]) if trials else float("nan")
            _draw_goals(ax, goals, trials[0]["leader_goal"] if trials else None)
            ax.set_title(
                f"{name}, phase {p + 1} ({trials[0]['leader_goal']}): {rate:.0%}", fontsize=8
            )
            ax.set_xlim(-2, 9)
            ax.set_ylim(-2, 9)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def success_curves(path: Path, rows: Mapping[str, list[dict]], window: int = SMOOTH) -> None:
    """Moving success rate of every Follower, phase boundaries dashed."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for name, r in rows.items():
        ax.plot(moving_average([x["success"] for x in r], window), label=name, lw=1.2)
    for b in _phase_bounds(next(iter(rows.values()))):
        ax.axvline(b, color="k", ls="--", lw=0.8)
    ax.set_xlabel("trial")
    ax.set_ylabel(f"success ({window}-trial moving mean)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _per_trial_share(values: np.ndarray, offsets: np.ndarray, k: int) -> np.ndarray:
    """Share of each trial's steps with each value 0..k-1, shape (trials, k)."""
    n = len(offsets) - 1
    trial = np.repeat(np.arange(n), np.diff(offsets))
    counts = np.zeros((n, k))
    ok = (values >= 0) & (values < k)
    np.add.at(counts, (trial[ok], values[ok].astype(np.int64)), 1.0)
    return counts / np.maximum(np.diff(offsets), 1)[:, None]


def goal_probabilities(
    path: Path, goal_names: Sequence[str], rows: Mapping[str, list[dict]], steps: Mapping[str, dict]
) -> None:
    """Fig. 12: share of decision steps with internal goal m selected, over trials."""
    plt = pyplot()
    # Followers told the Leader's goal (oracle, single-told) would only plot the schedule.
    names = [n for n in rows if not getattr(FOLLOWERS.get(n), "listens", False)] or list(rows)
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.4 * len(names)), squeeze=False)
    for ax, name in zip(axes[:, 0], names, strict=True):
        share = _per_trial_share(steps[name]["goal"], steps[name]["step_offsets"], len(goal_names))
        for m, g in enumerate(goal_names):
            ax.plot(moving_average(share[:, m], SMOOTH), label=f"G{m + 1} {g}", lw=1.2)
        for b in _phase_bounds(rows[name]):
            ax.axvline(b, color="k", ls="--", lw=0.8)
        ax.set_ylabel("P(goal m)")
        ax.set_title(name, fontsize=9)
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=7, loc="right")
    axes[-1, 0].set_xlabel("trial")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def situation_probabilities(path: Path, rows: list[dict], st: Mapping[str, np.ndarray]) -> None:
    """Fig. 13: mean posterior P(situation j) per trial (SSRL)."""
    plt = pyplot()
    post = st["posterior"].astype(np.float64)
    offsets = st["step_offsets"]
    n = len(offsets) - 1
    trial = np.repeat(np.arange(n), np.diff(offsets))
    sums = np.zeros((n, post.shape[1]))
    np.add.at(sums, trial, post)
    mean = sums / np.maximum(np.diff(offsets), 1)[:, None]
    fig, ax = plt.subplots(figsize=(8, 3.0))
    for j in range(post.shape[1]):
        if mean[:, j].max() > 0.05:
            ax.plot(moving_average(mean[:, j], SMOOTH), label=f"situation {j}", lw=1.2)
    for b in _phase_bounds(rows):
        ax.axvline(b, color="k", ls="--", lw=0.8)
    ax.set_xlabel("trial")
    ax.set_ylabel("P(situation j)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def reward_functions(path: Path, goals: Mapping[str, Sequence[float]], kappa: float) -> None:
    """Fig. 14: the internal reward G^m (eq. 19) of each goal over the arena."""
    plt = pyplot()
    xs = np.linspace(-2, 9, 221)
    X, Y = np.meshgrid(xs, xs)
    fig, axes = plt.subplots(1, len(goals), figsize=(3.4 * len(goals), 3.0), squeeze=False)
    for ax, (name, (gx, gy)) in zip(axes[0], goals.items(), strict=True):
        d = np.hypot(X - gx, Y - gy)
        g = np.where(d < GOAL_RADIUS, 5.0, kappa * (1 - d))
        im = ax.imshow(g, origin="lower", extent=(xs[0], xs[-1], xs[0], xs[-1]), cmap="viridis")
        ax.set_title(f"G for {name}", fontsize=9)
        ax.tick_params(labelsize=6)
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def switching_figure(path: Path, switching: list[dict]) -> None:
    """Success against k (log axis) per Follower; detection delay against k where recognised."""
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.4))
    names = list(dict.fromkeys(e["follower"] for e in switching))
    for name in names:
        es = [e for e in switching if e["follower"] == name and e["k"] != "mid"]
        ks = [e["k"] for e in es]
        line = ax1.plot(ks, [e["success_rate"] for e in es], "o-", label=name)[0]
        mid = [e for e in switching if e["follower"] == name and e["k"] == "mid"]
        if mid:
            ax1.axhline(mid[0]["success_rate"], color=line.get_color(), ls=":", lw=1)
        d = [(e["k"], e["detection_delay_median"], e["detection_delay_p90"]) for e in es]
        d = [x for x in d if x[1] is not None]
        if d:
            k, med, p90 = zip(*d, strict=True)
            ax2.plot(k, med, "o-", color=line.get_color(), label=f"{name} median")
            p90 = [np.nan if v is None else v for v in p90]
            ax2.plot(k, p90, "s--", color=line.get_color(), label=f"{name} p90", alpha=0.6)
    for ax in (ax1, ax2):
        ax.set_xscale("log")
        ax.set_xlabel("k: trials between the Leader's goal changes")
    ax1.set_ylabel("success rate (dotted: mid-trial switch)")
    ax1.set_ylim(-0.02, 1.02)
    ax2.set_ylabel("detection delay (control steps)")
    ax1.legend(fontsize=7)
    if ax2.lines:
        ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def exp1_figures(
    run_dir: Path,
    config,
    goals: Mapping[str, Sequence[float]],
    rows: Mapping[str, list[dict]],
    steps: Mapping[str, dict],
    summary: dict,
) -> list[Path]:
    """Every Experiment 1 figure into the run folder; returns their paths."""
    out = []
    p = run_dir / "trajectories.png"
    trajectories(p, goals, rows, steps)
    out.append(p)
    p = run_dir / "success.png"
    success_curves(p, rows)
    out.append(p)
    if summary.get("switching"):
        p = run_dir / "switching.png"
        switching_figure(p, summary["switching"])
        out.append(p)
    p = run_dir / "goal_probabilities.png"
    goal_probabilities(p, list(goals), rows, steps)
    out.append(p)
    if "ssrl" in rows:
        p = run_dir / "situation_probabilities.png"
        situation_probabilities(p, rows["ssrl"], steps["ssrl"])
        out.append(p)
    p = run_dir / "reward_functions.png"
    reward_functions(p, goals, config.follower.kappa)
    out.append(p)
    return out
