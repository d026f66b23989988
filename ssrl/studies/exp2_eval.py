"""Experiment 2's paired evaluation (`ssrl exp2-eval`): every Follower plays the same episodes
with one frozen Leader and common random numbers.

In an Experiment 2 run each Follower's Leader learns with that Follower alone, so two
Followers' successes differ by the Followers and by two Leaders' learning. Here, after the
run's learning episodes, every Follower of a finished run plays the same `episodes` evaluation
episodes:

* **The Leader is frozen** (`planner.FrozenPlanner`): no learning, greedy (ties to the lowest
  move) or epsilon-greedy at a fixed `epsilon`, its draws from one stream per episode shared by
  every Follower. `leader` common: one Q-table for every Follower, `leader_from`'s final
  planner, so every Follower is given the same moves as long as its team reaches the same
  checkpoints (each next move depends only on the table, the node and the shared draws); own:
  each Follower's own final planner, frozen.
* **Common random numbers**: episode e's start pose, the Leader's draws and the Follower's own
  random stream (its Boltzmann action draws, its situation sampling) are seeded by (the run's
  seed, e) alone, the same for every Follower, and apart from the learning episodes' seeds.
* **The Followers do not carry learning across episodes**: each evaluation episode starts from
  the same state (`state` final: its state at the end of the run, follower_<name>.npz;
  initial: as the run built it from the Exp1 run, before any Exp2 episode, where `oracle`,
  `ideal-observer`, `ssrl-cusum`, `mmrl` and `ssrl-bocpd` hold the same copy of the trained
  SSRL's Q-tables). Inside an episode their online updates run as in the run (the Followers
  have no switch that stops every one of them; a recogniser's predictor updates and
  allocations are also how it infers). So the episodes are exchangeable, and the result does
  not depend on their order.

Per run folder it writes ``eval-<reading>.json``: per Follower the success over the episodes
and the per-episode outcomes; the paired difference to `reference` (default `oracle`),
d_e = success_f,e - success_ref,e, with its mean, sample std and Student-t interval
(`experiments.metrics.t_interval`; episodes are independent, d_e takes the values -1, 0, 1, so
the interval is the usual large-sample reading); how many episodes went each way; and how many
episodes' move sequences agree with the reference's (one a prefix of the other) and how many
episodes it drove the reference's very path (the same end point after the same steps). It costs the
episodes alone (no identifiability probe, no per-step records), so it is not resumable: it
writes once, at the end, and a rerun recomputes it (about 0.3 s of CPU per Follower episode
here: 100 episodes of six Followers, the ideal observer among them, take about 3 minutes).
"""

from __future__ import annotations

import os
import zlib
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ssrl.config import ConfigError, check_range, parse_list
from ssrl.experiments.exp2 import EXP2, MOVE_LETTERS, Exp2Config, run_episode
from ssrl.experiments.metrics import paired_success, t_interval
from ssrl.followers.registry import file_label
from ssrl.planner import FrozenPlanner, QPlanner
from ssrl.provenance import stamp
from ssrl.storage import atomic_write_json, load_npz

__all__ = [
    "LEADERS",
    "STATES",
    "Exp2EvalConfig",
    "eval_name",
    "eval_seeds",
    "evaluate_run",
    "format_eval",
    "exp2_eval_main",
    "run_folders",
]

LEADERS = ("common", "own")
STATES = ("final", "initial")
FORMAT_VERSION = 1


@dataclass(frozen=True)
class Exp2EvalConfig:
    """The paired evaluation of finished Experiment 2 runs (the module docstring)."""

    episodes: int = 100
    """Evaluation episodes every Follower plays with the frozen Leader, >= 1."""
    leader: Literal["common", "own"] = "common"
    """Whose frozen planner leads: common (leader_from's final planner, one Q-table for every
    Follower) or own (each Follower's own final planner)."""
    leader_from: str = "oracle"
    """With leader common: the run's Follower whose final planner (planner_<name>.npz) leads
    every Follower."""
    epsilon: float = 0.0
    """The frozen Leader's exploration, in [0, 1]: 0 plays its greedy plan; above 0, a random
    legal move with this probability, drawn from a per-episode stream shared by every
    Follower."""
    state: Literal["final", "initial"] = "final"
    """What each Follower starts every evaluation episode from: final (its state at the end of
    the run's learning episodes) or initial (as the run built it from the Exp1 run, before any
    Exp2 episode)."""
    followers: tuple[str, ...] = ()
    """The run's Followers to evaluate, a comma list; empty: all of the run's."""
    reference: str = "oracle"
    """The Follower every paired difference is taken against; it must be evaluated too."""

    def __post_init__(self) -> None:
        o = type(self).__name__
        check_range(o, "episodes", self.episodes, 1, None, integer=True)
        check_range(o, "epsilon", self.epsilon, 0, 1)
        for name, allowed in (("leader", LEADERS), ("state", STATES)):
            if getattr(self, name) not in allowed:
                raise ConfigError(
                    f"{o}.{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}"
                )
        if isinstance(self.followers, str):
            object.__setattr__(self, "followers", parse_list(self.followers))
        object.__setattr__(self, "followers", tuple(self.followers))
        for name in ("leader_from", "reference"):
            if not (isinstance(getattr(self, name), str) and getattr(self, name)):
                raise ConfigError(
                    f"{o}.{name} must be a Follower name, got {getattr(self, name)!r}"
                )
        if self.followers and self.reference not in self.followers:
            raise ConfigError(
                f"{o}.reference {self.reference!r} is not among the followers evaluated "
                f"({', '.join(self.followers)})"
            )


def eval_name(ev: Exp2EvalConfig, beside: bool = False) -> str:
    """The result's file name in the run folder: one per reading, so readings do not clash
    (an evaluation with Followers of runs beside this one has its own)."""
    leader = f"common-{file_label(ev.leader_from)}" if ev.leader == "common" else "own"
    eps = "" if ev.epsilon == 0 else f"-eps{ev.epsilon:g}"
    return f"eval-{leader}-{ev.state}{eps}{'-beside' if beside else ''}.json"


def eval_seeds(
    seed: int, episode: int
) -> tuple[int, np.random.SeedSequence, np.random.SeedSequence]:
    """Evaluation episode `episode`'s start-pose seed, Leader stream and Follower stream: the
    same for every Follower (common random numbers), apart from the learning episodes'
    `trial_seed(seed, episode)` by the tag."""
    root = np.random.SeedSequence([seed, zlib.crc32(b"exp2-eval"), episode])
    pose, leader, follower = root.spawn(3)
    return int(pose.generate_state(1)[0]), leader, follower


def run_folders(paths: Sequence[str | Path]) -> list[Path]:
    """Each path as an Exp2 run folder, a sweep folder standing for its seed<N> run folders."""
    out: list[Path] = []
    for p in map(Path, paths):
        if not p.is_dir():
            raise FileNotFoundError(f"{p}: no such folder")
        # A sweep folder has a config.json of its own (the sweep's), so its seed<N> run
        # folders are what tells it from a run folder.
        seeds = sorted(
            (d for d in p.glob("seed*") if (d / "config.json").exists()),
            key=lambda d: int(d.name[4:]) if d.name[4:].isdigit() else -1,
        )
        if seeds:
            out.extend(seeds)
        elif (p / "config.json").exists():
            out.append(p)
        else:
            raise FileNotFoundError(f"{p}: neither an Exp2 run folder nor a sweep of them")
    return out


def _planner(run_dir: Path, name: str, why: str) -> QPlanner:
    path = run_dir / f"planner_{file_label(name)}.npz"
    if not path.exists():
        raise FileNotFoundError(
            f"{run_dir}: no {path.name} for {why} {name!r} (is the run finished?)"
        )
    return QPlanner.from_state_dict(load_npz(path))


def _xy(point: np.ndarray) -> str:
    # One short string per position keeps the file small; 1e-6 m tells two paths apart.
    return f"{float(point[0]):.6f},{float(point[1]):.6f}"


def _moves(letters: str) -> list[str]:
    return letters.split("-") if letters else []


def _agrees(a: str, b: str) -> bool:
    """One episode's move sequence is a prefix of the other's (the shorter one ended first)."""
    x, y = _moves(a), _moves(b)
    n = min(len(x), len(y))
    return x[:n] == y[:n]


def evaluate_follower(
    run_dir: Path, config: Exp2Config, name: str, leader: QPlanner, ev: Exp2EvalConfig
) -> dict[str, list]:
    """Follower `name` of the run in `run_dir` over the evaluation episodes: per episode its
    success, how it ended, the Leader's moves, the control steps, and the cart's start and end
    positions ("x,y", to 1e-6 m)."""
    member = EXP2.member(config, name, run_dir)
    inner = member.inner
    has_state = hasattr(inner, "state_dict")
    if ev.state == "final" and has_state:
        path = run_dir / f"follower_{file_label(name)}.npz"
        if not path.exists():
            raise FileNotFoundError(f"{run_dir}: no {path.name} (is the run finished?)")
        inner.load_state_dict(load_npz(path))
    snapshot = inner.state_dict() if has_state else None
    frozen = FrozenPlanner(leader, ev.epsilon)
    out: dict[str, list] = {
        k: [] for k in ("success", "status", "moves", "steps", "start", "final")
    }
    for e in range(ev.episodes):
        if snapshot is not None:  # no learning carried from one evaluation episode to the next
            inner.load_state_dict(snapshot)
        pose, leader_seed, follower_seed = eval_seeds(config.seed, e)
        if hasattr(inner, "rng"):
            inner.rng = np.random.default_rng(follower_seed)
        frozen.start_episode(leader_seed)
        member.env.task.random.seed(pose)
        rec = run_episode(member.stepper, member.follower, frozen)
        path = member.buffer.view()["path"]
        out["success"].append(int(rec.success))
        out["status"].append(rec.status)
        out["moves"].append("-".join(MOVE_LETTERS[m] for m in rec.moves))
        out["steps"].append(int(rec.steps))
        out["start"].append(_xy(path[0]))
        out["final"].append(_xy(path[-1]))
    return out


def _paired(per: dict[str, list], ref: dict[str, list]) -> dict[str, Any]:
    core = paired_success(per["success"], ref["success"])
    entry = {k: core[k] for k in ("n", "mean", "std", "ci_low", "ci_high")}
    entry.update(
        follower_only=core["a_better"],
        reference_only=core["b_better"],
        plan_agrees=int(
            sum(_agrees(a, b) for a, b in zip(per["moves"], ref["moves"], strict=True))
        ),
        same_start=int(sum(a == b for a, b in zip(per["start"], ref["start"], strict=True))),
        # The same end point after the same number of steps: the two drove the same path.
        same_path=int(
            sum(
                f == g and s1 == s2
                for f, g, s1, s2 in zip(
                    per["final"], ref["final"], per["steps"], ref["steps"], strict=True
                )
            )
        ),
    )
    return entry


# What two runs of one seed may differ in and still be evaluated side by side: their
# Followers, and the Exp1 run each trained them in (the same seed and conditions).
_BESIDE_MAY_DIFFER = ("followers", "from_dir")


def _check_beside(run_dir: Path, config: Exp2Config, other: Path) -> Exp2Config:
    """The config of `other`, a finished run evaluated beside `run_dir`'s: refused where it is
    not the same experiment (seed, arena, Leader, conditions) but for its Followers."""
    theirs = EXP2.load_config(other)
    if not EXP2.finished(other, theirs.followers):
        raise ValueError(f"{other}: the Experiment 2 run is not finished (no summary.json)")
    mine, them = asdict(config), asdict(theirs)
    differ = [k for k in mine if k not in _BESIDE_MAY_DIFFER and mine[k] != them.get(k)]
    if differ:
        raise ConfigError(
            f"{other} is not {run_dir}'s experiment with other Followers: it differs in "
            f"{', '.join(differ)}"
        )
    return theirs


def evaluate_run(
    run_dir: str | Path,
    ev: Exp2EvalConfig,
    write: bool = True,
    beside: Sequence[str | Path] = (),
) -> dict[str, Any]:
    """The paired evaluation of one finished Experiment 2 run; with `write`, also saved as
    `eval_name(ev, beside)` in the run folder (provenance stamped). Returns the result.

    `beside`: finished runs of the same experiment and seed with other Followers (the
    baseline readings' sweep beside the benchmark's): their Followers named in `ev.followers`
    play the same evaluation episodes, under this run's Leader where it is common."""
    run_dir = Path(run_dir)
    config = EXP2.load_config(run_dir)
    if not EXP2.finished(run_dir, config.followers):
        raise ValueError(f"{run_dir}: the Experiment 2 run is not finished (no summary.json)")
    home: dict[str, tuple[Path, Exp2Config]] = {n: (run_dir, config) for n in config.followers}
    for other in map(Path, beside):
        theirs = _check_beside(run_dir, config, other)
        for n in theirs.followers:
            if n in home and (ev.followers == () or n in ev.followers):
                raise ConfigError(
                    f"Follower {n!r} is in {home[n][0]} and in {other}: evaluate it from one"
                )
            home.setdefault(n, (other, theirs))
    # Exp2EvalConfig holds the reference among its followers; all of the run's hold it where it
    # is the run's (checked next).
    names = ev.followers or config.followers
    missing = [n for n in (*names, ev.reference) if n not in home]
    if ev.leader == "common" and ev.leader_from not in config.followers:
        missing.append(ev.leader_from)
    if missing:
        raise ConfigError(
            f"{run_dir}: no Follower {', '.join(map(repr, dict.fromkeys(missing)))} in this run "
            f"(it has {', '.join(config.followers)})"
            + (
                f" nor beside it ({', '.join(sorted(set(home) - set(config.followers)))})"
                if beside
                else ""
            )
        )
    common = _planner(run_dir, ev.leader_from, "leader_from") if ev.leader == "common" else None
    per: dict[str, dict[str, list]] = {}
    plans: dict[str, list[int]] = {}
    for name in names:
        folder, cfg = home[name]
        leader = common if common is not None else _planner(folder, name, "the Follower")
        plans[name] = FrozenPlanner(leader).greedy_path()
        per[name] = evaluate_follower(folder, cfg, name, leader, ev)
    ref = per[ev.reference]
    followers = {}
    for name in names:
        p = per[name]
        followers[name] = {
            "success": float(np.mean(p["success"])),
            "success_interval": t_interval([float(x) for x in p["success"]]),
            "statuses": dict(Counter(p["status"]).most_common()),
            "leader_greedy_nodes": plans[name],
            f"paired_vs_{ev.reference}": _paired(p, ref),
            # Per episode, in episode order; success as a string of 0/1 keeps the file small.
            "episodes": {**p, "success": "".join(map(str, p["success"]))},
        }
        if home[name][0] != run_dir:
            followers[name]["run"] = os.path.relpath(home[name][0], run_dir)
    result: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "study": "exp2-eval",
        "seed": config.seed,
        "learning_episodes": config.episodes,
        "config": {**asdict(ev), "followers": list(names)},
        "followers": followers,
    }
    if beside:
        result["beside"] = [os.path.relpath(b, run_dir) for b in beside]
    if write:
        atomic_write_json(run_dir / eval_name(ev, bool(beside)), stamp(result, run_dir))
    return result


def _cell(t: dict[str, Any]) -> str:
    if t["mean"] is None:
        return "-"
    if t["std"] is None:
        return f"{t['mean']:+.3f}"
    return f"{t['mean']:+.3f} ± {t['std']:.3f} [{t['ci_low']:+.3f}, {t['ci_high']:+.3f}]"


def format_eval(results: Sequence[dict[str, Any]], labels: Sequence[str]) -> str:
    """Each run's table, then (over more than one run) the per-seed paired differences' mean
    with its t-interval over seeds."""
    lines: list[str] = []
    by_follower: dict[str, list[float]] = {}
    lost_by_follower: dict[str, Counter] = {}
    for r, label in zip(results, labels, strict=True):
        c = r["config"]
        ref = c["reference"]
        leader = f"{c['leader_from']}'s final planner" if c["leader"] == "common" else "each own"
        lines.append(
            f"{label} (seed {r['seed']}): {c['episodes']} episodes, frozen Leader {leader}, "
            f"epsilon {c['epsilon']:g}, Followers from their {c['state']} state"
        )
        lines.append(
            f"  {'follower':<16}{'success':>8}  {f'vs {ref}: mean ± sd [95 % t]':<44}"
            f"{'+/-':>8}{'plan same':>10}{'path same':>10}  leader's greedy nodes"
            "  lost in segment"
        )
        for name, f in r["followers"].items():
            p = f[f"paired_vs_{ref}"]
            by_follower.setdefault(name, []).append(p["mean"])
            lost = lost_in_segment(f["episodes"])
            lost_by_follower.setdefault(name, Counter()).update(lost)
            lines.append(
                f"  {name:<16}{f['success']:>8.2f}  {_cell(p):<44}"
                f"{p['follower_only']:>4}/{p['reference_only']:<3}"
                f"{p['plan_agrees']:>6}/{p['n']:<3}{p['same_path']:>6}/{p['n']:<3}"
                f"  {'-'.join(map(str, f['leader_greedy_nodes'])):<21}  {_lost(lost)}"
            )
    if len(results) > 1:
        lines.append(
            f"over {len(results)} seeds: mean of the per-seed paired differences; the episodes "
            "lost, by segment"
        )
        for name, values in by_follower.items():
            lines.append(
                f"  {name:<16}{_cell(t_interval(values)):<44}  {_lost(lost_by_follower[name])}"
            )
    return "\n".join(lines)


def lost_in_segment(episodes: dict[str, Any]) -> Counter:
    """The episodes a Follower did not finish, counted by the segment they ended in (1 is the
    first move: a lost episode's moves end with the segment it was lost in)."""
    return Counter(
        len(_moves(moves))
        for ok, moves in zip(episodes["success"], episodes["moves"], strict=True)
        if ok == "0"
    )


def _lost(counts: Counter) -> str:
    return " ".join(f"{k}:{counts[k]}" for k in sorted(counts)) or "-"


def exp2_eval_main(
    run_dirs: Sequence[str | Path], ev: Exp2EvalConfig, beside: Sequence[str | Path] = ()
) -> int:
    """`ssrl exp2-eval`: evaluates each run folder (a sweep folder: each of its seeds), writes
    each one's JSON and prints the tables; returns the exit status. `beside`: runs or sweeps
    whose Followers join each run's evaluation, matched to it by seed."""
    folders = run_folders(run_dirs)
    others = [(d, EXP2.load_config(d).seed) for d in run_folders(beside)] if beside else []
    results = []
    for d in folders:
        seed = EXP2.load_config(d).seed
        mine = [o for o, s in others if s == seed]
        if beside and not mine:
            raise ConfigError(f"{d}: no run of seed {seed} in {', '.join(map(str, beside))}")
        results.append(evaluate_run(d, ev, beside=mine))
        print(f"wrote {d / eval_name(ev, bool(mine))}", flush=True)
    print(format_eval(results, [str(d) for d in folders]))
    return 0
