"""The compliance study's table and figures: pure functions of its summary.json.

`summary_table` gives one Markdown table per condition (success per Follower against the
condition's value), and below each the values where (a) the told oracle and the ideal
observer still succeed and (b) the best reactive Follower falls well below both.
`draw_figures` draws success against the value, one PNG per condition.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

FORMAT_VERSION = 1
REACTIVE_PREFIX = "reactive"
# The study's two questions, as thresholds on the k = 1 block's success rate: (a) the oracle
# and the ideal observer "still succeed" at SUCCEED or more; (b) the best reactive Follower
# is "well below" them at GAP or more under the lower of the two.
SUCCEED = 0.8
GAP = 0.2
MARKERS = "osD^v<>ph*"


# The pairs whose success must hold for the goal's knowledge to pay: the learners told and
# inferring the goal (their driving is a learned table), and the same two driving by the
# Leader's own PD law (`compliance.told_copy`, `compliance.ideal_copy`).
# Under sensor noise the plain ideal copy's model takes the readings as exact; the noise-aware
# one's has their noise (`followers.ideal.noise_sigma`), the pair a grid of noise is read by.
REFERENCES = {
    "learned": ("oracle", "ideal-observer"),
    "PD-driven": ("ssrl.studies.compliance:told_copy", "ssrl.studies.compliance:ideal_copy"),
    "PD-driven, noise-aware": (
        "ssrl.studies.compliance:told_copy",
        "ssrl.studies.compliance:ideal_copy_aware",
    ),
}


IDEAL_COPY = REFERENCES["PD-driven"][1]
IDEAL_COPIES = (IDEAL_COPY, REFERENCES["PD-driven, noise-aware"][1])


def _goal_match(entry: Mapping | None) -> str:
    """The mean over seeds of the share of trials ending on the Leader's goal."""
    values = [v for v in ((entry or {}).get("goal_match_per_seed") or {}).values() if v is not None]
    return f"{sum(values) / len(values):.2f}" if values else "-"


def display(name: str) -> str:
    """A Follower's name in tables: a study factory 'module:told_copy' as 'told-copy'."""
    return name.rsplit(":", 1)[-1].replace("_", "-")


def point_label(task_kwargs: Mapping[str, Any]) -> str:
    """A condition value's folder name: 'paper-task', or 'key=value' joined by '+'."""
    if not task_kwargs:
        return "paper-task"
    return "+".join(f"{k}={value_label(v)}" for k, v in sorted(task_kwargs.items()))


def value_label(v: Any) -> str:
    if isinstance(v, str):  # a name (release_clock)
        return v
    return "never" if v is None else f"{v:g}"


def _check(summary: Mapping) -> None:
    found = summary.get("format_version") if isinstance(summary, Mapping) else None
    if found != FORMAT_VERSION or summary.get("study") != "compliance":
        raise ValueError(
            f"not a compliance summary of format {FORMAT_VERSION} (format_version {found!r})"
        )


def conditions(summary: Mapping) -> dict[str, list[dict]]:
    """The summary's points grouped by condition, in their order."""
    _check(summary)
    out: dict[str, list[dict]] = {}
    for p in summary["points"]:
        out.setdefault(p["condition"], []).append(p)
    return out


def _mean(entry: Mapping | None) -> float | None:
    return None if entry is None else entry.get("mean")


def reactive_best(point: Mapping) -> tuple[str | None, float | None]:
    """The reactive Follower with the highest mean success at this point, and that mean."""
    best: tuple[str | None, float | None] = (None, None)
    for name, entry in point["success"].items():
        m = _mean(entry)
        if name.startswith(REACTIVE_PREFIX) and m is not None and (best[1] is None or m > best[1]):
            best = (name, m)
    return best


def discriminates(
    point: Mapping,
    succeed: float = SUCCEED,
    gap: float = GAP,
    references: Sequence[str] = REFERENCES["learned"],
) -> bool:
    """(a) the told and the inferring Follower (`references`) both at `succeed` or more and
    (b) the best reactive Follower at least `gap` below the lower of them."""
    told = [_mean(point["success"].get(n)) for n in references]
    _, best = reactive_best(point)
    if any(m is None for m in told) or best is None:
        return False
    return min(told) >= succeed and best <= min(told) - gap


def _cell(entry: Mapping | None) -> str:
    if entry is None or entry.get("mean") is None:
        return "-"
    if entry.get("n", 1) >= 2 and entry.get("ci_low") is not None:
        return f"{entry['mean']:.2f} [{entry['ci_low']:.2f}, {entry['ci_high']:.2f}]"
    return f"{entry['mean']:.2f}"


def summary_table(summary: Mapping, succeed: float = SUCCEED, gap: float = GAP) -> str:
    """Markdown: per condition, success in the k = 1 block per Follower and value; "gap": the
    lower of a reference pair (`REFERENCES`) minus the best reactive Follower; "goal match":
    the share of trials at whose end each ideal copy believes the Leader's goal."""
    groups = conditions(summary)
    # Only the Followers that played somewhere: a grid that trains no learner shows none.
    played = {n for p in summary["points"] for n in p["success"]}
    names = [n for n in summary["followers"] if n in played]
    scale = summary["scale"]
    seeds = scale["seeds"]
    how = "mean [95 % t-interval]" if len(seeds) > 1 else "success rate"
    trained = (
        f"{scale['trials_per_phase']} trials per phase of {','.join(scale['schedule'])}"
        if any(p.get("learners_trained", True) for p in summary["points"])
        else "none (only the Followers that need no training play)"
    )
    lines = [
        f"Compliance study: success in the k = 1 block ({scale['trials_per_k']} trials), "
        f"{how}; seeds {', '.join(map(str, seeds))}; learners trained {trained}{held(summary)}.",
    ]
    refs = {what: r for what, r in REFERENCES.items() if all(n in names for n in r)}
    for key, points in groups.items():
        head = [key, *(f"`{display(n)}`" for n in names), "best reactive"]
        head += [f"gap {what}" for what in refs]
        copies = [n for n in IDEAL_COPIES if n in names]
        head += [f"`{display(n)}` goal match" for n in copies]
        lines += ["", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for p in points:
            best_name, best = reactive_best(p)
            cells = [value_label(p["value"]), *(_cell(p["success"].get(n)) for n in names)]
            cells.append("-" if best_name is None else f"`{best_name}`")
            for pair in refs.values():
                told = [_mean(p["success"].get(n)) for n in pair]
                ok = best is not None and None not in told
                cells.append(f"{min(told) - best:+.2f}" if ok else "-")
            cells += [_goal_match(p["success"].get(n)) for n in copies]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        for what, pair in refs.items():
            hits = [value_label(p["value"]) for p in points if discriminates(p, succeed, gap, pair)]
            lines.append(
                f"{key}, {what}: {' and '.join(display(r) for r in pair)} >= {succeed:.2f} with "
                f"the best reactive Follower >= {gap:.2f} below both at: "
                f"{', '.join(hits) if hits else 'no value'}."
            )
    return "\n".join(lines)


HEADLINE = ("told-copy", "ideal-copy", "oracle", "ssrl")  # shown names, beside the best reactive


def headline_table(summary: Mapping, condition: str = "release_after") -> str:
    """The README's table: for one condition, the best reactive Follower against the references
    that drive by the Leader's PD law (told the goal; inferring it) and the learned Followers."""
    groups = conditions(summary)
    if condition not in groups:
        raise ValueError(f"no condition {condition!r} in the summary; it has {sorted(groups)}")
    names = [n for shown in HEADLINE for n in summary["followers"] if display(n) == shown]
    head = [condition, "best reactive", *(f"`{display(n)}`" for n in names)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in groups[condition]:
        best_name, _ = reactive_best(p)
        best = "-" if best_name is None else f"{_cell(p['success'][best_name])} (`{best_name}`)"
        cells = [value_label(p["value"]), best, *(_cell(p["success"].get(n)) for n in names)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def held(summary: Mapping) -> str:
    """The conditions every point holds ("; every point under release_after 2"), or ""."""
    base = summary.get("base") or {}
    if not base:
        return ""
    return "; every point under " + ", ".join(f"{k} {value_label(v)}" for k, v in base.items())


def figure_name(summary: Mapping, key: str) -> str:
    """compliance_<condition>.png, with the held conditions after "_under_" where there are
    any, so a grid under show and release never overwrites the one from the paper's task."""
    base = summary.get("base") or {}
    under = f"_under_{point_label(base).replace('=', '-')}" if base else ""
    return f"compliance_{key}{under}.png"


def _positions(values: Sequence[Any]) -> tuple[list[float], list[str]]:
    """x positions and tick labels; None ('never') one step right of the largest value."""
    finite = [float(v) for v in values if v is not None]
    top = max(finite, default=0.0)
    step = (top - min(finite, default=0.0)) / max(len(finite) - 1, 1) or 1.0
    xs = [top + step if v is None else float(v) for v in values]
    return xs, [value_label(v) for v in values]


def draw_figures(summary: Mapping, folder: str | os.PathLike) -> list[Path]:
    """compliance_<condition>.png in `folder`: success against the condition's value, one
    line per Follower (reactive ones dashed), seed intervals as error bars."""
    # Figure + Agg canvas directly: no pyplot, so the caller's matplotlib backend is untouched.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    groups = conditions(summary)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for key, points in groups.items():
        points = sorted(points, key=lambda p: math.inf if p["value"] is None else p["value"])
        xs, labels = _positions([p["value"] for p in points])
        fig = Figure(figsize=(8.0, 4.0))
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        n = len(summary["followers"])
        span = (max(xs) - min(xs)) if len(xs) > 1 else 1.0
        width = 0.012 * span
        for i, name in enumerate(summary["followers"]):
            # Only the values the Follower played (the learners train at some), joined up;
            # each Follower a little off the value so that equal curves stay visible.
            shift = (i - (n - 1) / 2) * width
            px, ys, lo, hi = [], [], [], []
            for x, p in zip(xs, points, strict=True):
                e = p["success"].get(name) or {}
                m = e.get("mean")
                if m is None:
                    continue
                has_ci = e.get("ci_low") is not None
                px.append(x + shift)
                ys.append(m)
                lo.append(m - e["ci_low"] if has_ci else 0.0)
                hi.append(e["ci_high"] - m if has_ci else 0.0)
            style = "--" if name.startswith(REACTIVE_PREFIX) else "-"
            marker = MARKERS[i % len(MARKERS)]
            ax.errorbar(
                px,
                ys,
                yerr=[lo, hi],
                fmt=style,
                marker=marker,
                ms=4,
                capsize=3,
                label=display(name),
            )
        ax.set_xticks(xs, labels)
        ax.set_xlabel(key)
        ax.set_ylabel("success, k = 1 block")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
        scale = summary["scale"]
        ax.set_title(
            f"{key}: {scale['trials_per_phase']}/phase, {scale['trials_per_k']} k=1 trials, "
            f"seeds {','.join(map(str, scale['seeds']))}{held(summary)}",
            fontsize=9,
        )
        fig.tight_layout()
        path = folder / figure_name(summary, key)
        fig.savefig(path, dpi=110)
        written.append(path)
    return written
