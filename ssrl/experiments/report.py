"""`ssrl report RUN_DIR...`: Markdown tables of Experiments 1 and 2 over seeds.

From per-seed run folders (their summary.json): Experiment 1's cells are the mean over the runs
given with the range (min-max) across them; Experiment 2's the mean ± sample sd [95 % t interval]
with the per-seed values. From a sweep folder (or its sweep.json): `sweep_report`, the mean ±
sample sd [95 % t interval] that the sweep computed, with the seeds counted; `per_seed_report`
(`--per-seed`), the per-seed values behind the leading success columns. Every table is a
pure function of the loaded JSON, so a README table is printed from the measured files rather
than copied by hand (tests/test_readme_numbers.py regenerates them).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ssrl.engine.progress import compact_seeds
from ssrl.experiments.metrics import SITUATION_USE_SHARE, merged_order, t_interval
from ssrl.provenance import PROVENANCE_KEY, commits_behind
from ssrl.storage import read_json

IDENT_KEYS = (
    "identifiability_delay_median",
    "identifiability_delay_p90",
    "excess_delay_median",
    "excess_delay_p90",
)
UND = "undetected"  # a detection delay's None: the switch was not detected
IDENT_HEAD = " identifiable median | identifiable p90 | excess median | excess p90 |"


def _cell(values: Sequence, digits: int = 2, null: str = "") -> str:
    """Mean (min-max) over the seeds with a value. A missing key (...) or a None is no value,
    "-", unless `null` names what None means (a recovery that never came: "never"); then the
    seeds with None are counted under that name."""
    values = [v for v in values if v is not ... and (null or v is not None)]
    if not values:
        return "-"
    vals = [v for v in values if v is not None]
    missing = len(values) - len(vals)
    if not vals:
        return null
    lo, hi, mean = min(vals), max(vals), float(np.mean(vals))
    text = (
        f"{mean:.{digits}f}" if lo == hi else f"{mean:.{digits}f} ({lo:.{digits}f}-{hi:.{digits}f})"
    )
    return text + (f", {missing} {null}" if missing else "")


def _applicable(entry: dict, key: str):
    # Only Followers with a recognizer have purity and delays (they carry n_switches); one
    # whose belief is its goal (the ideal observer) has delays but no purity (None there).
    if "n_switches" not in entry:
        return ...
    value = entry.get(key)
    return ... if value is None and key.startswith("situation_") else value


def exp1_report(run_dirs: Sequence[str | os.PathLike]) -> str:
    summaries = [read_json(Path(d) / "summary.json") for d in run_dirs]
    seeds = [s["seed"] for s in summaries]
    followers = list(summaries[0]["followers"])
    head = (
        f"One run, seed {seeds[0]}."
        if len(seeds) == 1
        else f"Seeds {', '.join(map(str, seeds))}: mean (min-max over seeds)."
    )
    code = code_line(summaries)
    lines = [head + (f" {code}" if code else ""), ""]
    lines.append(
        "| follower | phase | Leader goal | success_last100 | recovery_trials | goal_match | "
        "situation_purity | situations | situations used |"
    )
    lines.append("|---|---|---|---|---|---|---|---|---|")
    for name in followers:
        for p, phase in enumerate(summaries[0]["followers"][name]["phases"]):
            got = [s["followers"][name]["phases"][p] for s in summaries]
            lines.append(
                f"| {name} | {p + 1} | {phase['leader_goal']} "
                f"| {_cell([g['success_last100'] for g in got])} "
                f"| {_cell([g['recovery_trials'] for g in got], 0, 'never')} "
                f"| {_cell([g['goal_match'] for g in got])} "
                f"| {_cell([g.get('situation_purity', ...) for g in got], 3)} "
                f"| {_cell([g.get('n_situations', ...) for g in got], 0)} "
                f"| {_cell([g.get('situations_used', ...) for g in got], 0)} |"
            )
    nmi = [
        (name, [s["followers"][name].get("situation_nmi", ...) for s in summaries])
        for name in followers
    ]
    nmi = [(name, v) for name, v in nmi if any(x is not ... for x in v)]
    if nmi:
        lines += ["", "| follower | situation NMI with the Leader's goal, learning phases |"]
        lines.append("|---|---|")
        lines += [f"| {name} | {_cell(v, 3)} |" for name, v in nmi]
    if all("switching" in s for s in summaries):
        # Runs made with the identifiability probe add the identifiability and excess delays.
        ident = any(IDENT_KEYS[0] in e for s in summaries for e in s["switching"])
        head = "| follower | k | success | goal match | purity | NMI | delay median | delay p90 |"
        if ident:
            head += IDENT_HEAD
        lines += ["", head]
        lines.append("|---" * (8 + 4 * ident) + "|")
        keys = [(e["follower"], e["k"]) for e in summaries[0]["switching"]]
        for name, k in keys:
            got = [
                next(e for e in s["switching"] if e["follower"] == name and e["k"] == k)
                for s in summaries
            ]
            lines.append(
                f"| {name} | {k} | {_cell([g['success_rate'] for g in got])} "
                f"| {_cell([g['goal_match'] for g in got])} "
                f"| {_cell([_applicable(g, 'situation_purity') for g in got], 3)} "
                f"| {_cell([_applicable(g, 'situation_nmi') for g in got], 3)} "
                f"| {_cell([_applicable(g, 'detection_delay_median') for g in got], 0, UND)} "
                f"| {_cell([_applicable(g, 'detection_delay_p90') for g in got], 0, UND)} |"
                + (
                    "".join(
                        f" {_cell([g.get(k, ...) for g in got], 0, 'unidentifiable')} |"
                        for k in IDENT_KEYS[:2]
                    )
                    + "".join(
                        f" {_cell([_applicable(g, k) for g in got], 0, UND)} |"
                        for k in IDENT_KEYS[2:]
                    )
                    if ident
                    else ""
                )
            )
    return "\n".join(lines)


def _belief_cell(entries: Sequence[Mapping], key: str, digits: int = 2) -> str:
    """`mean_sd` of a belief's timing over seeds; "-" for a Follower with no inferred belief
    (no n_switches: told, reactive), whose delays are not undetected but do not apply."""
    if not all("n_switches" in e for e in entries):
        return "-"
    return mean_sd([e.get(key) for e in entries], digits)


def mean_sd(values: Sequence[float | None], digits: int = 2) -> str:
    """Mean ± sample standard deviation [95 % Student-t interval] over seeds, then the per-seed
    values in seed order. A seed whose value is None (an order statistic that falls on an
    undetected switch) is shown as "—", and then no mean is given."""

    per_seed = ", ".join("—" if v is None else f"{v:.{digits}f}" for v in values)
    undetected = sum(v is None for v in values)
    if undetected:  # a mean over the other seeds would hide them: give the values only
        return f"— in {undetected} of {len(values)} ({per_seed})"
    t = t_interval(values)
    if t["std"] is None:
        return f"{t['mean']:.{digits}f} ({per_seed})"
    return (
        f"{t['mean']:.{digits}f} ± {t['std']:.{digits}f} "
        f"[{t['ci_low']:.{digits}f}, {t['ci_high']:.{digits}f}] ({per_seed})"
    )


def _nmi_cell(values: Sequence[float | None]) -> str:
    """NMI or purity over seeds; "-" for a Follower with no situations (None in every seed,
    or a summary from before the metric)."""
    return "-" if all(v is None for v in values) else mean_sd(values, 3)


def exp2_report(run_dirs: Sequence[str | os.PathLike]) -> str:
    """Experiment 2 over seeds: success, detection and false switches per Follower, then how
    the episodes ended and which paths the Leader took, summed over seeds."""
    summaries = [read_json(Path(d) / "summary.json") for d in run_dirs]
    for d, s in zip(run_dirs, summaries, strict=True):
        if s.get("experiment") != "exp2":
            raise ValueError(
                f"{d} is not an Experiment 2 run (summary.json: {s.get('experiment')})"
            )
    seeds = [s["seed"] for s in summaries]
    followers = list(summaries[0]["followers"])
    episodes = sorted({s["episodes"] for s in summaries})
    lines = [
        (
            f"Seeds {', '.join(map(str, seeds))}, {'/'.join(map(str, episodes))} Leader episodes "
            "each: mean ± sample standard deviation [95 % t-interval] (per-seed values). "
            + code_line(summaries)
        ).rstrip(),
        "",
        "| follower | success_last100 | success, all episodes | detection delay median "
        "| delay p90 | false switches / 100 steps | situation purity with the move "
        "| situation NMI with the move |",
        "|---|---|---|---|---|---|---|---|",
    ]
    ident = any(IDENT_KEYS[0] in f for s in summaries for f in s["followers"].values())
    if ident:  # runs made with the identifiability probe
        lines[-2] += IDENT_HEAD
        lines[-1] += "---|" * 4
    for name in followers:
        got = [s["followers"][name] for s in summaries]
        extra = "".join(f" {mean_sd([g.get(k) for g in got], 0)} |" for k in IDENT_KEYS if ident)
        lines.append(
            f"| `{name}` | {mean_sd([g['success_last100'] for g in got])} "
            f"| {mean_sd([g['success_rate'] for g in got])} "
            f"| {_belief_cell(got, 'detection_delay_median', 0)} "
            f"| {_belief_cell(got, 'detection_delay_p90', 0)} "
            f"| {_belief_cell(got, 'false_switch_rate')} "
            f"| {_nmi_cell([g.get('situation_purity') for g in got])} "
            f"| {_nmi_cell([g.get('situation_nmi') for g in got])} |" + extra
        )
    lines += [
        "",
        "| follower | how the episodes ended (all seeds) | Leader's paths, last 100 "
        "episodes of each seed |",
        "|---|---|---|",
    ]
    for name in followers:
        ends: dict[str, int] = {}
        paths: dict[str, int] = {}
        for s in summaries:
            for k, v in s["followers"][name]["status_counts"].items():
                ends[k] = ends.get(k, 0) + v
            for k, v in s["followers"][name]["paths_last100"].items():
                paths[k] = paths.get(k, 0) + v
        total = sum(paths.values())
        end_text = ", ".join(f"{k} {v}" for k, v in sorted(ends.items(), key=lambda kv: -kv[1]))
        path_text = ", ".join(
            f"{k or '(none)'} {100 * v / total:.0f} %"
            for k, v in sorted(paths.items(), key=lambda kv: -kv[1])[:3]
        )
        lines.append(f"| `{name}` | {end_text} | {path_text} |")
    return "\n".join(lines)


# -- sweeps: the tables of a sweep.json --------------------------------------------------------


def _fmt(x: float, digits: int) -> str:
    return f"{x:.{digits}f}"


def _stat(s: Mapping | None, digits: int = 2, n_seeds: int | None = None, null: str = "") -> str:
    """Mean ± sample sd [95 % t interval] of one metric over seeds; "(n=k)" where fewer seeds
    than the sweep's have a value. A null value (`null` names its meaning, e.g. an undetected
    switch's order statistic) gives "— in k of n" instead of a mean over the other seeds."""
    if s is None:
        return "-"
    nulls = s.get(null, 0) if null else 0
    if nulls:
        return f"— in {nulls} of {s['n'] + nulls}"
    if s["mean"] is None:
        return "-"
    if s["std"] is None:
        text = _fmt(s["mean"], digits)
    else:
        text = (
            f"{_fmt(s['mean'], digits)} ± {_fmt(s['std'], digits)} "
            f"[{_fmt(s['ci_low'], digits)}, {_fmt(s['ci_high'], digits)}]"
        )
    if n_seeds is not None and s["n"] != n_seeds:
        text += f" (n={s['n']})"
    return text


def _measured(s: Mapping | None, null: str) -> Mapping | None:
    """A metric that only some Followers measure (purity, NMI: None in every seed for one
    without situations) as "-" rather than "— in n of n"."""
    if s is None or s["n"] == 0:
        return None
    return s


MEAN_SD = "mean ± sample standard deviation [95 % Student-t interval] over seeds"


def _ident_cells(e: Mapping, n: int, excess: bool = True) -> str:
    """The IDENT_KEYS cells of one sweep row: the identifiability delay (null: never
    identifiable) and the excess over it (null: never detected; with `excess` False, as for
    a Follower without a detection delay to exceed it, "-")."""
    nulls = ("unidentifiable", "unidentifiable", "undetected", "undetected")
    cells = [
        _stat(e.get(k) if excess or k.startswith("identifiability") else None, 0, n, null)
        for k, null in zip(IDENT_KEYS, nulls, strict=True)
    ]
    return "".join(f" {c} |" for c in cells)


OLD_RULE = "the rule before ssrl.experiments.detection"


def legacy_line(results: Sequence[Mapping]) -> str:
    """What a table of files made before commits were recorded says of itself: the commit
    that committed them (`provenance.committed_in`) and, where their `provenance.legacy`
    says so, that their detection delays and false switches follow the earlier rule, so they
    are not read beside tables under the one rule. Empty for files with no such record."""
    legacy = [
        p for r in results if isinstance(p := r.get(PROVENANCE_KEY), Mapping) and p.get("legacy")
    ]
    if not legacy:
        return ""
    committed = sorted({str(p["committed_in"])[:7] for p in legacy if p.get("committed_in")})
    text = "Code: not recorded (made before result files recorded it"
    text += f"; committed in {', '.join(committed)})." if committed else ")."
    if any(OLD_RULE in str(p["legacy"]) for p in legacy):
        text += (
            " Detection under the earlier rule (a detection is the first single step whose "
            "situation stands for the new goal, a false switch any other change of situation; "
            "the file's provenance says for which goal a situation stands), not the one rule "
            "of ssrl.experiments.detection."
        )
    return text


def code_line(results: Sequence[Mapping]) -> str:
    """The commit(s) behind a table of these result files (summaries or a sweep.json), marked
    MIXED where they name more than one; for files made before commits were recorded, what
    their own `provenance.legacy` says (`legacy_line`)."""
    commits: list[str] = []
    for r in results:
        for c in commits_behind(r):
            if c not in commits:
                commits.append(c)
    short = [c[:7] + ("+dirty" if c.endswith("+dirty") else "") for c in commits]
    if not commits:
        return legacy_line(results)
    if len(commits) == 1:
        return f"Code: commit {short[0]}."
    return f"Code: MIXED commits {', '.join(short)}."


def conditions_text(task_kwargs: Mapping | None) -> str:
    """The task's conditions as a table heading says them: "" for the paper's task, else
    " under release_after 2.0" (keys in the order given)."""
    if not task_kwargs:
        return ""
    return " under " + ", ".join(f"{k} {v}" for k, v in task_kwargs.items())


def _sweep_conditions(sweep: Mapping) -> Mapping | None:
    config = sweep.get("config", {})
    if sweep.get("experiment") == "exp2":
        config = config.get("exp2", {})
    return config.get("task_kwargs")


def _header(sweep: Mapping, what: str, how: str = MEAN_SD) -> str:

    done = sweep["completed_seeds"]
    what += conditions_text(_sweep_conditions(sweep))
    text = f"{what}, {len(done)} seeds ({compact_seeds(done)}): {how}"
    if sweep.get("failed_seeds"):
        text += f"; failed seeds left out: {', '.join(sweep['failed_seeds'])}"
    code = code_line([sweep])
    return text + "." + (f" {code}" if code else "")


def exp1_sweep_tables(sweep: Mapping) -> str:
    """An Experiment 1 sweep: the learning phases, NMI over them, and the switching blocks."""
    n = len(sweep["completed_seeds"])
    followers = sweep["followers"]
    lines = [_header(sweep, "Experiment 1"), ""]
    lines.append(
        "| follower | phase | Leader goal | success_last100 | recovery_trials "
        "| goal_match | situation_purity | situations used |"
    )
    lines.append("|---|---|---|---|---|---|---|---|")
    for name, f in followers.items():
        for p in f.get("phases", ()):
            rec = p.get("recovery_trials")
            rec_text = "-"
            if rec is not None:  # the mean over the seeds that recovered; the others counted
                never = rec["never_recovered"]
                rec_text = "never" if rec["mean"] is None else _stat(rec, 0, n)
                if never and rec["mean"] is not None:
                    rec_text += f", {never} never"
            lines.append(
                f"| `{name}` | {p['phase'] + 1} | {p['leader_goal']} "
                f"| {_stat(p.get('success_last100'), 2, n)} | {rec_text} "
                f"| {_stat(p.get('goal_match'), 2, n)} "
                f"| {_stat(_measured(p.get('situation_purity'), ''), 3, n)} "
                f"| {_stat(p.get('situations_used'), 1, n)} |"
            )
    overall = [(name, f["overall"]) for name, f in followers.items() if "overall" in f]
    nmi = [(name, o) for name, o in overall if _measured(o.get("situation_nmi"), "")]
    if nmi:
        lines += [
            "",
            "| follower | situation purity, all phases | situation NMI with the Leader's goal |",
            "|---|---|---|",
        ]
        for name, o in nmi:
            lines.append(
                f"| `{name}` | {_stat(o.get('situation_purity'), 3, n)} "
                f"| {_stat(o.get('situation_nmi'), 3, n)} |"
            )
    switching = [(name, e) for name, f in followers.items() for e in f.get("switching", ())]
    if switching:
        lines += [
            "",
            "| follower | k | success | goal match | purity | NMI | delay median | delay p90 "
            "| switches (undetected), mean per seed | false switches / 100 steps |" + IDENT_HEAD,
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name, e in switching:
            recognizes = "n_switches" in e  # only a recognizer's switches are timed
            med = e.get("detection_delay_median") if recognizes else None
            p90 = e.get("detection_delay_p90") if recognizes else None
            sw = "-"
            if recognizes and e["n_switches"]["mean"] is not None:
                und = e.get("undetected_switches") or {"mean": None}
                sw = f"{e['n_switches']['mean']:.1f}"
                if und["mean"] is not None:
                    sw += f" ({und['mean']:.1f})"
            lines.append(
                f"| `{name}` | {e['k']} | {_stat(e.get('success_rate'), 2, n)} "
                f"| {_stat(e.get('goal_match'), 2, n)} "
                f"| {_stat(_measured(e.get('situation_purity'), ''), 3, n)} "
                f"| {_stat(_measured(e.get('situation_nmi'), ''), 3, n)} "
                f"| {_stat(med, 0, n, 'undetected')} | {_stat(p90, 0, n, 'undetected')} | {sw} "
                f"| {_stat(e.get('false_switch_rate'), 2, n)} |"
                # The excess over the identifiability delay needs a detection delay to exceed.
                + _ident_cells(e, n, excess=recognizes)
            )
    used = [
        (f"`{name}` | {e['k']}", e["situations_used_per_goal"])
        for name, e in switching
        if e.get("situations_used_per_goal")
    ]
    if any("total" in st for _, by_goal in used for st in by_goal.values()):
        # The "counts" form of sweeps aggregated before "by_key": a goal missing from a seed's
        # block counted 0 situations there, which a mean would pass off as measured.
        lines += [
            "",
            "Situations used per Leader goal: not shown, as this sweep.json counts a goal "
            "missing from a seed's block as 0 situations (aggregated by an older ssrl); run "
            "its `ssrl sweep exp1` command again to re-aggregate it.",
        ]
    elif used:
        lines += _per_key_table(
            f"Situations used per Leader goal in the switching blocks: distinct situations "
            f"selected on ≥ {_share()} of the block's steps under that Leader goal (steps with "
            "no situation left out; a seed whose block never holds the goal has no value "
            "there)",
            "follower | k",
            used,
            n,
        )
    return "\n".join(lines)


def _paired(a: Mapping | None, b: Mapping | None) -> dict | None:
    """The seed-by-seed difference a - b of two sweep statistics (their `values` by seed), as
    a t_interval over the seeds both have: the paired comparison, whose interval is narrower
    than the two means' when the seeds move both alike."""
    if a is None or b is None or "values" not in a or "values" not in b:
        return None
    seeds = [s for s in a["values"] if s in b["values"]]
    diffs = [
        a["values"][s] - b["values"][s]
        for s in seeds
        if a["values"][s] is not None and b["values"][s] is not None
    ]
    return t_interval(diffs) if diffs else None


def _signed(s: Mapping | None, digits: int = 2) -> str:
    if s is None or s["mean"] is None:
        return "-"
    if s["ci_low"] is None:
        return f"{s['mean']:+.{digits}f}"
    return f"{s['mean']:+.{digits}f} [{s['ci_low']:+.{digits}f}, {s['ci_high']:+.{digits}f}]"


def _interval(s: Mapping | None, digits: int = 2) -> str:
    if s is None or s["mean"] is None:
        return "-"
    if s["ci_low"] is None:
        return _fmt(s["mean"], digits)
    return f"{_fmt(s['mean'], digits)} [{_fmt(s['ci_low'], digits)}, {_fmt(s['ci_high'], digits)}]"


REACTIVE_PREFIX = "reactive"  # the compliance Followers' names (followers.reactive)


def _references(
    names: Sequence[str], success: Callable[[str], Mapping | None]
) -> tuple[str | None, list[str]]:
    """The headline's references among `names`: the best reactive Follower (the `reactive*`
    one with the highest mean success) and `oracle`, each where present."""
    reactive = [n for n in names if n.startswith(REACTIVE_PREFIX) and success(n)]
    best = max(reactive, key=lambda n: success(n)["mean"], default=None)
    return best, [r for r in (best, "oracle") if r is not None and r in names]


def _versus(name: str, success: Callable[[str], Mapping | None], refs: Sequence[str]) -> list:
    """`name`'s paired difference to each reference ("0" against itself)."""
    return ["0" if r == name else _signed(_paired(success(name), success(r))) for r in refs]


def _delay_cell(delay: Mapping | None, n: int) -> str:
    if delay is not None and delay.get(UND):  # some seed's median switch never detected
        return _stat(delay, 0, n, UND)
    return _interval(delay, 0)


def exp1_headline_table(sweep: Mapping) -> str:
    """One row per Follower of an Experiment 1 sweep's switching blocks: success at each k
    (mean [95 % t interval] over seeds), its paired difference to the best reactive Follower
    and to `oracle` at the first k, and the detection delay and false switches there.

    The best reactive Follower is the `reactive*` one with the highest mean success at the
    first k (chosen on the same seeds it is compared on: an optimistic reference, which makes
    the comparison harder for the others, not easier)."""
    followers = sweep["followers"]
    blocks = {
        name: {e["k"]: e for e in f.get("switching", ()) if e["k"] != "mid"}
        for name, f in followers.items()
    }
    ks = sorted({k for b in blocks.values() for k in b})
    if not ks:
        raise ValueError("--headline needs an Experiment 1 sweep with --switch-every blocks")
    k0 = ks[0]

    def success(name: str, k) -> Mapping | None:
        return blocks[name].get(k, {}).get("success_rate")

    def first(name: str) -> Mapping | None:
        return success(name, k0)

    best, refs = _references(list(followers), first)
    n = len(sweep["completed_seeds"])
    lines = [
        _header(
            sweep,
            "Experiment 1",
            "success where the Leader picks a new goal every k trials, mean [95 % Student-t "
            "interval] over seeds; a difference is paired seed by seed",
        ),
        "",
        "| follower | "
        + " | ".join(f"success, k = {k}" for k in ks)
        + "".join(f" | minus `{r}`, k = {k0}" for r in refs)
        + f" | detection delay median (steps), k = {k0} | false switches / 100 steps, k = {k0} |",
        "|---|" + "---|" * (len(ks) + len(refs) + 2),
    ]
    for name in followers:
        e = blocks[name].get(k0, {})
        recognizes = "n_switches" in e
        cells = [_interval(success(name, k)) for k in ks] + _versus(name, first, refs)
        cells.append(_delay_cell(e.get("detection_delay_median") if recognizes else None, n))
        cells.append(_interval(e.get("false_switch_rate")) if recognizes else "-")
        lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
    if best is not None:
        lines += ["", f"Best reactive Follower at k = {k0}: `{best}`."]
    return "\n".join(lines)


def exp2_headline_table(sweep: Mapping) -> str:
    """One row per Follower of an Experiment 2 sweep: success over the last 100 Leader episodes
    and over all of them (mean [95 % t interval] over seeds), the paired difference of the
    first to the best reactive Follower's and to `oracle`'s, and the detection delay and false
    switches. The best reactive Follower is chosen as in `exp1_headline_table`."""
    followers = {n: f["overall"] for n, f in sweep["followers"].items() if "overall" in f}

    def success(name: str) -> Mapping | None:
        return followers[name].get("success_last100")

    best, refs = _references(list(followers), success)
    n = len(sweep["completed_seeds"])
    lines = [
        _header(
            sweep,
            _exp2_what(sweep),
            "success over the last 100 Leader episodes and over all, mean [95 % Student-t "
            "interval] over seeds; a difference is paired seed by seed",
        ),
        "",
        "| follower | success, last 100 | success, all episodes"
        + "".join(f" | minus `{r}`, last 100" for r in refs)
        + " | detection delay median (steps) | false switches / 100 steps |",
        "|---|" + "---|" * (len(refs) + 4),
    ]
    for name, o in followers.items():
        recognizes = o.get("n_switches") is not None  # its belief is timed, as in the tables
        cells = [_interval(success(name)), _interval(o.get("success_rate"))]
        cells += _versus(name, success, refs)
        cells.append(_delay_cell(o.get("detection_delay_median") if recognizes else None, n))
        rate = o.get("false_switch_rate") if recognizes else None
        cells.append(_interval(rate) if rate and rate.get("mean") is not None else "-")
        lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
    if best is not None:
        lines += ["", f"Best reactive Follower over the last 100 episodes: `{best}`."]
    return "\n".join(lines)


def headline_report(sweep_dirs: Sequence[str | os.PathLike], merge: bool = False) -> str:
    """`ssrl report --headline`: each sweep's one-table summary, Experiment 1's or 2's (with
    `merge`, one table of the sweeps merged: `merge_sweeps`)."""
    out = []
    sweeps = _loaded_sweeps(sweep_dirs, "--headline", merge)
    labels = [" + ".join(map(str, sweep_dirs))] if merge else list(map(str, sweep_dirs))
    tables = {"exp1": exp1_headline_table, "exp2": exp2_headline_table}
    for d, sweep in zip(labels, sweeps, strict=True):
        if sweep.get("experiment") not in tables:
            raise ValueError(f"--headline takes sweeps: {d} is {sweep.get('experiment')!r}")
        out.append(tables[sweep["experiment"]](sweep))
    return "\n\n".join(out)


def _share() -> str:
    """`metrics.SITUATION_USE_SHARE` as the tables write a percentage ("1 %")."""

    return f"{100 * SITUATION_USE_SHARE:g} %"


def _per_key_table(
    heading: str, row_head: str, rows: Sequence[tuple[str, Mapping]], n: int
) -> list[str]:
    """A table of a by-key metric (sweep.Metric kind "by_key"): one row per (label, its keys'
    stats), one column per key, in the keys' order over all rows (`metrics.merged_order`);
    each cell its mean ± sd [interval] with one decimal, "-" where the row has no such key."""

    keys = merged_order([list(stats) for _, stats in rows])
    width = row_head.count("|") + 1 + len(keys)
    lines = ["", heading + "; " + MEAN_SD + ".", ""]
    lines.append(f"| {row_head} |" + "".join(f" {k} |" for k in keys))
    lines.append("|---" * width + "|")
    for label, stats in rows:
        lines.append(f"| {label} |" + "".join(f" {_stat(stats.get(k), 1, n)} |" for k in keys))
    return lines


def _shares(entries: Mapping[str, Mapping], top: int = 3) -> str:
    """The largest mean shares, as percentages: mean ± sd."""
    ranked = sorted(entries.items(), key=lambda kv: -(kv[1]["mean"] or 0.0))[:top]
    parts = []
    for k, s in ranked:
        text = f"{k or '(none)'} {100 * s['mean']:.0f}"
        if s["std"] is not None:
            text += f" ± {100 * s['std']:.0f}"
        parts.append(text + " %")
    return ", ".join(parts) or "-"


def _exp2_what(sweep: Mapping) -> str:
    episodes = sweep.get("config", {}).get("exp2", {}).get("episodes")
    return "Experiment 2" + (f", {episodes} Leader episodes per seed" if episodes else "")


def exp2_sweep_tables(sweep: Mapping) -> str:
    """An Experiment 2 sweep: success, detection and false switches per Follower, then how the
    episodes ended (total over seeds) and the Leader's paths (share of each seed's last 100)."""
    n = len(sweep["completed_seeds"])
    lines = [
        _header(sweep, _exp2_what(sweep)),
        "",
        "| follower | success_last100 | success, all episodes | detection delay median "
        "| delay p90 | false switches / 100 steps | situation purity with the move "
        "| situation NMI with the move |" + IDENT_HEAD,
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = [(name, f["overall"]) for name, f in sweep["followers"].items() if "overall" in f]
    for name, o in rows:
        lines.append(
            f"| `{name}` | {_stat(o.get('success_last100'), 2, n)} "
            f"| {_stat(o.get('success_rate'), 2, n)} "
            f"| {_stat(o.get('detection_delay_median'), 0, n, 'undetected')} "
            f"| {_stat(o.get('detection_delay_p90'), 0, n, 'undetected')} "
            f"| {_stat(o.get('false_switch_rate'), 2, n)} "
            f"| {_stat(_measured(o.get('situation_purity'), ''), 3, n)} "
            f"| {_stat(_measured(o.get('situation_nmi'), ''), 3, n)} |" + _ident_cells(o, n)
        )
    used = [
        (f"`{name}`", o["situations_used_per_move"])
        for name, o in rows
        if o.get("situations_used_per_move")
    ]
    if used:
        lines += _per_key_table(
            f"Situations used per Leader move: distinct situations selected on ≥ {_share()} "
            "of the Follower's steps under that move (steps with no situation left out; a "
            "seed whose Leader never took the move has no value there)",
            "follower",
            used,
            n,
        )
    lines += [
        "",
        "| follower | how the episodes ended (total over seeds) | Leader's paths, last 100 "
        "episodes: mean share ± sd over seeds |",
        "|---|---|---|",
    ]
    for name, o in rows:
        ends = o.get("status_counts", {})
        end_text = ", ".join(f"{k} {v['total']}" for k, v in ends.items()) or "-"
        lines.append(f"| `{name}` | {end_text} | {_shares(o.get('paths_last100', {}))} |")
    return "\n".join(lines)


# -- per-seed values: what each mean of a sweep table is the mean of --------------------------


def _seed_head(sweep: Mapping, metric: str) -> tuple[list, str]:
    """The seeds in order and the header cells of one column each (the metric named in the
    first), so that prose about one seed ("seed 3 never recovers") is printed, not copied."""
    seeds = sorted(sweep["completed_seeds"])
    cells = [f"{metric}, seed {seeds[0]}", *(f"seed {s}" for s in seeds[1:])] if seeds else []
    return seeds, "".join(f" {c} |" for c in cells)


def _seed_cells(s: Mapping | None, seeds: Sequence, digits: int = 2) -> str:
    """One metric's value in each seed (sweep.json keys them by the seed as a string); "-"
    where a seed has none: a null, or no value at all (a metric this seed did not measure)."""
    values = (s or {}).get("values") or {}
    cells = (values.get(str(seed)) for seed in seeds)
    return "".join(f" {'-' if v is None else _fmt(v, digits)} |" for v in cells)


def _seed_table(
    sweep: Mapping, row_head: str, metric: str, rows: Sequence[tuple[str, Mapping | None]]
) -> list[str]:
    """One per-seed table: a column per completed seed, one row per (label cells, that row's
    aggregated `metric`); `row_head` names the label columns ("follower | k")."""
    seeds, head = _seed_head(sweep, metric)
    width = row_head.count("|") + 1 + len(seeds)
    lines = [f"| {row_head} |" + head, "|---" * width + "|"]
    return lines + [f"| {label} |" + _seed_cells(stats, seeds) for label, stats in rows]


def exp1_per_seed_tables(sweep: Mapping) -> str:
    """An Experiment 1 sweep's per-seed values behind `exp1_sweep_tables`' leading columns:
    success_last100 of each learning phase, each switching block's success, and the blocks'
    false switches per 100 steps (Followers that select a situation or believe a goal)."""
    followers = sweep["followers"]
    phases = [
        (f"`{name}` | {p['phase'] + 1} | {p['leader_goal']}", p.get("success_last100"))
        for name, f in followers.items()
        for p in f.get("phases", ())
    ]
    lines = [_header(sweep, "Experiment 1", "per-seed values"), ""]
    lines += _seed_table(sweep, "follower | phase | Leader goal", "success_last100", phases)
    switching = [(name, e) for name, f in followers.items() for e in f.get("switching", ())]
    if switching:
        rows = [(f"`{name}` | {e['k']}", e.get("success_rate")) for name, e in switching]
        lines += ["", *_seed_table(sweep, "follower | k", "success", rows)]
        # A closed-loop rate beside an open-loop replay of the same seed is compared per seed.
        rows = [
            (f"`{name}` | {e['k']}", e.get("false_switch_rate"))
            for name, e in switching
            if _seed_values(e.get("false_switch_rate"))
        ]
        if rows:
            lines += ["", *_seed_table(sweep, "follower | k", "false switches / 100 steps", rows)]
    return "\n".join(lines)


def _seed_values(s: Mapping | None) -> list:
    """The non-null per-seed values of one aggregated metric."""
    return [v for v in ((s or {}).get("values") or {}).values() if v is not None]


def exp2_per_seed_tables(sweep: Mapping) -> str:
    """An Experiment 2 sweep's per-seed values of the metric its table leads with,
    success_last100."""
    rows = [
        (f"`{name}`", f["overall"].get("success_last100"))
        for name, f in sweep["followers"].items()
        if "overall" in f
    ]
    lines = [_header(sweep, _exp2_what(sweep), "per-seed values"), ""]
    return "\n".join(lines + _seed_table(sweep, "follower", "success_last100", rows))


def _by_experiment(sweep: Mapping, tables: Mapping[str, Callable[[Mapping], str]]) -> str:
    kind = sweep.get("experiment")
    if kind not in tables:
        raise ValueError(f"not a sweep of {' or '.join(tables)}: experiment {kind!r}")
    return tables[kind](sweep)


def sweep_report(sweep: Mapping) -> str:
    """The tables of a sweep.json (as loaded), by its experiment."""
    return _by_experiment(sweep, {"exp1": exp1_sweep_tables, "exp2": exp2_sweep_tables})


def per_seed_sweep_report(sweep: Mapping) -> str:
    """The per-seed tables of a sweep.json (as loaded), by its experiment."""
    return _by_experiment(sweep, {"exp1": exp1_per_seed_tables, "exp2": exp2_per_seed_tables})


def _sweep_file(path: str | os.PathLike) -> Path | None:
    """A sweep.json, or a folder holding one and no summary.json; None for a run folder."""
    path = Path(path)
    if path.is_file() and path.name == "sweep.json":
        return path
    if (path / "sweep.json").exists() and not (path / "summary.json").exists():
        return path / "sweep.json"
    return None


def _sweep_files(dirs: Sequence[str | os.PathLike], flag: str) -> list[Path]:
    """The sweep.json of each of `dirs`, for a view (`flag`) that only a sweep has; any other
    folder is refused by name."""
    files = []
    for d in dirs:
        f = _sweep_file(d)
        if f is None:
            raise ValueError(f"{flag} takes sweep folders (or their sweep.json): {d} is not one")
        files.append(f)
    return files


# What sweeps to be merged may differ in: their Follower lists, and an Exp2 sweep's
# exp1_sweep folder (Followers trained by two exp1 sweeps of the same seeds and conditions: the
# per-seed Exp1 configs, compared as the rest, hold those).
_MAY_DIFFER = ("followers", "exp1_followers", "exp1_sweep")


def _without_parts(config: Any) -> Any:
    if isinstance(config, Mapping):
        return {k: _without_parts(v) for k, v in config.items() if k not in _MAY_DIFFER}
    return config


def _first_difference(a: Any, b: Any, where: str = "config") -> str | None:
    """The dotted key at which two JSON values first differ ("config.task_kwargs"), or None."""
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        for k in [*a, *(k for k in b if k not in a)]:
            d = _first_difference(a.get(k), b.get(k), f"{where}.{k}")
            if d is not None:
                return d
        return None
    return None if a == b else where


def merge_sweeps(sweeps: Sequence[Mapping], names: Sequence[str] | None = None) -> dict:
    """Sweeps of one experiment that differ only in their Followers, read as one sweep.

    Within a seed every Follower runs on the same trials whatever the others are (a trial's
    plan and random numbers come from the seed and the trial, a Follower's from the seed and
    its name), so Followers swept separately on the same seeds and conditions are paired seed by
    seed as if they had been swept together. Refused, naming what differs: another experiment,
    other completed seeds, another configuration (anything but the Follower lists), another
    interval, or a Follower in two of them. The result keeps each part's provenance under
    `provenance.merged_from`, so its tables name every commit behind them."""
    names = list(names) if names is not None else [f"sweep {i + 1}" for i in range(len(sweeps))]
    if len(sweeps) < 2:
        raise ValueError("merging takes two or more sweeps")
    first, n0 = sweeps[0], names[0]
    followers: dict[str, Any] = {}
    owner: dict[str, str] = {}
    for sweep, name in zip(sweeps, names, strict=True):
        for key in ("experiment", "confidence", "interval"):
            if sweep.get(key) != first.get(key):
                raise ValueError(
                    f"cannot merge {name} with {n0}: {key} {sweep.get(key)!r} against "
                    f"{first.get(key)!r}"
                )
        if sorted(sweep["completed_seeds"]) != sorted(first["completed_seeds"]):
            raise ValueError(
                f"cannot merge {name} with {n0}: completed seeds "
                f"{compact_seeds(sweep['completed_seeds'])} against "
                f"{compact_seeds(first['completed_seeds'])}"
            )
        diff = _first_difference(
            _without_parts(first.get("config", {})), _without_parts(sweep.get("config", {}))
        )
        if diff is not None:
            raise ValueError(f"cannot merge {name} with {n0}: they differ in {diff}")
        for f, entry in sweep["followers"].items():
            if f in followers:
                raise ValueError(f"cannot merge: Follower {f!r} is in both {owner[f]} and {name}")
            followers[f] = entry
            owner[f] = name
    config = dict(first.get("config", {}))
    if "followers" in config:
        config["followers"] = list(followers)
    return {
        "experiment": first["experiment"],
        "seeds": list(first.get("seeds", first["completed_seeds"])),
        "completed_seeds": list(first["completed_seeds"]),
        "failed_seeds": {k: v for s in sweeps for k, v in (s.get("failed_seeds") or {}).items()},
        "confidence": first.get("confidence"),
        "interval": first.get("interval"),
        "config": config,
        "followers": followers,
        "provenance": {"merged_from": [s.get("provenance", {}) for s in sweeps]},
    }


def _loaded_sweeps(dirs: Sequence[str | os.PathLike], flag: str, merge: bool) -> list[Mapping]:
    """The sweeps a sweep-only view (`flag`) reads: each of `dirs`, or with `merge` one sweep
    merged from all of them (`merge_sweeps`)."""
    sweeps = [read_json(f) for f in _sweep_files(dirs, flag)]
    return [merge_sweeps(sweeps, [str(d) for d in dirs])] if merge else sweeps


def report(run_dirs: Sequence[str | os.PathLike], merge: bool = False) -> str:
    """The tables of `ssrl report`: Experiment 1 or Experiment 2 runs, by their summary.json,
    or sweeps (a sweep folder or its sweep.json), one after the other, or with `merge` the
    sweeps' tables as one sweep's (`merge_sweeps`)."""
    if merge:
        return "\n\n".join(sweep_report(s) for s in _loaded_sweeps(run_dirs, "--merge", True))
    sweeps = [_sweep_file(d) for d in run_dirs]
    if any(sweeps):
        if not all(sweeps):
            raise ValueError("ssrl report takes run folders or sweep folders, not a mix")
        return "\n\n".join(sweep_report(read_json(f)) for f in sweeps)
    kinds = {read_json(Path(d) / "summary.json").get("experiment", "exp1") for d in run_dirs}
    if len(kinds) > 1:
        raise ValueError(f"ssrl report takes runs of one experiment, got {sorted(kinds)}")
    if kinds == {"play"}:
        return play_report(run_dirs)
    return exp2_report(run_dirs) if kinds == {"exp2"} else exp1_report(run_dirs)


def play_report(session_dirs: Sequence[str | os.PathLike]) -> str:
    """`ssrl play` sessions (a person as the Leader), one row each: success and the fluency
    measures of their summary.json."""
    lines = [
        "Play sessions: a person leads; the push shares are of the session's time.",
        "",
        "| session | Follower | trials | success | disagreement (rad) | Leader alone "
        "| Follower alone | both push | neither | detection delay median (steps) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d in session_dirs:
        s = read_json(Path(d) / "summary.json")
        config = read_json(Path(d) / "config.json") if (Path(d) / "config.json").exists() else {}
        share = s.get("push_share", {})
        delay = (s.get("detection_delay") or {}).get("median")
        cells = [
            Path(d).name,
            str(config.get("config", config).get("follower", "-")),
            str(s["trials"]),
            _formatted(s.get("success_rate"), "{:.2f}"),
            _formatted(s.get("disagreement"), "{:.3f}"),
            *(_formatted(share.get(k), "{:.2f}") for k in _PUSH_SHARES),
            _formatted(delay, "{:.0f}"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


_PUSH_SHARES = ("leader_push", "follower_push", "both_push", "neither_push")


def _formatted(value, fmt: str) -> str:
    return "-" if value is None else fmt.format(value)


def per_seed_report(sweep_dirs: Sequence[str | os.PathLike], merge: bool = False) -> str:
    """`ssrl report --per-seed`: each sweep's per-seed tables, one after the other (with
    `merge`, the merged sweep's). Only a sweep keeps the values by seed, so a run folder (or
    any other) is refused by name."""
    sweeps = _loaded_sweeps(sweep_dirs, "--per-seed", merge)
    return "\n\n".join(per_seed_sweep_report(s) for s in sweeps)
