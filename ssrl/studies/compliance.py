"""The compliance study: where does knowing the Leader's goal beat complying with its motion?

For each task condition (`tasks.conditions`) and each of its values, and each seed:

1. Experiment 1's learning schedule trains the learners (`trained`: `oracle`, `ssrl`) under
   that condition, by the normal `run_exp1` path, in ``<out>/<point>/seed<N>/train``
   (resumable: running the same command again continues where it stopped).
2. One k = 1 switching block (the Leader picks a new random goal every trial; learning stays
   on, as in Experiment 1) is played by every Follower on the same trials, the ones that
   Experiment 1 with ``switch_every=(1,)`` would play after that schedule (same goals, same
   start poses): the trained learners from their end-of-schedule state; the reactive
   Followers as they are (they learn nothing); the ideal observer with a copy of the oracle's
   end-of-schedule Q-tables. The ideal observer learns its own tables from its MAP goal just
   as the oracle does from the told one, so over a schedule whose goal is fixed per phase the
   two would train alike wherever the goal can be identified; sharing the tables saves its
   7x cost per step over the schedule, and where the goal cannot be identified it can only
   help it. Each block is one ``kblock_<follower>.json`` beside ``train/``.
3. ``summary.json`` (committed size): success per Follower per condition value, per seed and,
   over more than one seed, the mean with its t-interval; the scale, the git commit, a dirty
   flag, the package version and the command line. `summary_table` and `draw_figures` are
   pure functions of it: ``ssrl compliance --summary FILE`` reprints the table and redraws
   the figures without running anything.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ssrl.config import ConfigError, check_range, from_dict, parse_list, to_dict
from ssrl.engine.runs import json_ready
from ssrl.experiments.exp1 import Exp1Config, Exp1Member, parse_schedule, run_exp1
from ssrl.experiments.metrics import t_interval
from ssrl.followers.base import FollowerObservation
from ssrl.followers.ideal import IdealObserverFollower
from ssrl.followers.registry import check_follower_spec, file_label
from ssrl.followers.scripted import CopyFollower
from ssrl.leader import PDLeader
from ssrl.provenance import provenance as code_provenance
from ssrl.storage import atomic_write_json, load_npz, read_json
from ssrl.studies.compliance_report import (
    FORMAT_VERSION,
    draw_figures,
    headline_table,
    point_label,
    summary_table,
    value_label,
)

__all__ = [
    "ComplianceConfig",
    "FORMAT_VERSION",
    "build_summary",
    "draw_figures",
    "main",
    "point_label",
    "summary_table",
]

REACTIVE = ("reactive", "reactive-filtered", "reactive-hold", "reactive-admittance")
IDEAL = "ideal-observer"
TOLD_COPY = "ssrl.studies.compliance:told_copy"
IDEAL_COPY = "ssrl.studies.compliance:ideal_copy"
IDEAL_COPY_AWARE = "ssrl.studies.compliance:ideal_copy_aware"
DEFAULT_SWEEPS: dict[str, tuple] = {
    "release_after": (0.0, 1.0, 2.0, 4.0, None),
    "leader_duty": (0.3, 0.6, 1.0),
    "authority": (0.1, 0.25, 0.5),
}


@dataclass(frozen=True)
class ComplianceConfig:
    """The study's grid and scale. Defaults: the scale of the committed summary."""

    sweeps: dict[str, tuple] = field(default_factory=lambda: dict(DEFAULT_SWEEPS))
    """Condition name (a `tasks.conditions.Conditions` field) -> the values to run. A value
    equal to the condition's default is the paper's task, one run shared by every sweep;
    ``None`` is allowed where it is the default (release_after: the Leader never lets go)."""
    seeds: tuple[int, ...] = (0,)
    """Independently trained seeds per value: start poses, Leader goals, Followers."""
    schedule: tuple[str, ...] = ("up", "upper_right", "right")
    """Experiment 1's learning schedule: the Leader's goal per phase."""
    trials_per_phase: int = 400
    """Trials per phase of the schedule (the oracle needs about 300 per goal on the paper's
    task before it succeeds at 90 %)."""
    trials_per_k: int = 90
    """Trials of the k = 1 block that every Follower plays after the schedule."""
    trained: tuple[str, ...] = ("oracle", "ssrl")
    """Followers trained over the schedule under the condition (`run_exp1`)."""
    evaluated: tuple[str, ...] = (*REACTIVE, IDEAL, TOLD_COPY, IDEAL_COPY, IDEAL_COPY_AWARE)
    """Followers that play only the k = 1 block: the reactive ones (no learning), the ideal
    observer (the oracle's end-of-schedule Q-tables; needs `oracle` in `trained`), and two
    that drive by the Leader's own PD law instead of a learned table, so that what they show
    is the goal's worth, not a learner's driving: `told_copy` (told the goal: is it reachable?)
    and `ideal_copy` (the ideal observer's MAP goal: is it identifiable in time?), with
    `ideal_copy_aware` beside it, whose model knows the sensor noise (under noise the plain
    one takes noisy readings as exact; without noise the two are one)."""
    base: dict[str, Any] = field(default_factory=dict)
    """Conditions held at these values at every point, the swept one varied on top of them
    (say sensor noise under show and release); empty: each sweep from the paper's task."""
    train_at: dict[str, tuple] | None = field(
        default_factory=lambda: {"release_after": (0.0, 1.0, 4.0)}
    )
    """Sweep -> the values at which the learners are trained (None: every value). At the
    other values only the Followers that need no training play (the reactive ones and the
    two PD-driven ones); a value shared with a trained one (the paper's task) is trained.
    Training costs ~100x the block, so the learners go where they tell most (the default: the
    committed summary's, what a loaded 2-core machine finished)."""
    out: str = "runs/compliance"
    """The folder of the runs, one sub-folder per condition value and seed."""
    workers: int | None = None
    """Processes at once (default: one per core)."""

    def __post_init__(self) -> None:

        o = type(self).__name__
        object.__setattr__(self, "sweeps", _check_sweeps(o, self.sweeps))
        object.__setattr__(self, "base", _check_base(o, self.base, self.sweeps))
        for name in ("seeds", "trained", "evaluated"):
            value = getattr(self, name)
            if isinstance(value, str) or not isinstance(value, Sequence) or not value:
                raise ConfigError(f"{o}.{name} must be a non-empty sequence, got {value!r}")
            object.__setattr__(self, name, tuple(value))
        for s in self.seeds:
            check_range(o, "seeds", s, 0, 2**32 - 1, integer=True)
        if len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"{o}.seeds lists a seed twice: {list(self.seeds)}")
        object.__setattr__(self, "schedule", parse_schedule(self.schedule))
        check_range(o, "trials_per_phase", self.trials_per_phase, 1, None, integer=True)
        check_range(o, "trials_per_k", self.trials_per_k, 1, None, integer=True)
        if IDEAL in self.trained:
            raise ConfigError(f"{o}.trained: {IDEAL} plays the k = 1 block only (evaluated)")
        names = (*self.trained, *self.evaluated)
        for name in names:
            try:
                check_follower_spec(name)
            except ConfigError as e:
                raise ConfigError(f"{o}: {e}") from None
        if len(set(names)) != len(names):
            raise ConfigError(f"{o}: a follower is listed twice in trained + evaluated: {names}")
        if IDEAL in self.evaluated and "oracle" not in self.trained:
            raise ConfigError(f"{o}.evaluated: {IDEAL} needs 'oracle' in trained (its tables)")
        if not isinstance(self.out, str) or not self.out:
            raise ConfigError(f"{o}.out must be a folder path, got {self.out!r}")
        if self.workers is not None:
            check_range(o, "workers", self.workers, 1, None, integer=True)
        if self.train_at is not None:
            if not isinstance(self.train_at, Mapping):
                raise ConfigError(
                    f"{o}.train_at must be a mapping of sweep -> values or None, "
                    f"got {self.train_at!r}"
                )
            train_at = {}
            for key, values in self.train_at.items():
                if key not in self.sweeps:
                    raise ConfigError(
                        f"{o}.train_at: {key!r} is not one of the sweeps {list(self.sweeps)}"
                    )
                if isinstance(values, str) or not isinstance(values, Sequence):
                    raise ConfigError(f"{o}.train_at[{key!r}] must be a list, got {values!r}")
                for v in values:
                    if v not in self.sweeps[key]:
                        raise ConfigError(
                            f"{o}.train_at[{key!r}]: {v!r} is not one of the sweep's values "
                            f"{list(self.sweeps[key])}"
                        )
                train_at[key] = tuple(values)
            object.__setattr__(self, "train_at", train_at)

    @property
    def followers(self) -> tuple[str, ...]:
        return (*self.evaluated, *self.trained)

    def untrained(self) -> tuple[str, ...]:
        """The Followers that play the block without any training of their own."""
        return tuple(n for n in self.evaluated if n != IDEAL)

    def plan(self) -> dict[str, tuple[dict, bool]]:
        """Point label -> (task_kwargs, whether its learners are trained), each point once."""
        out: dict[str, tuple[dict, bool]] = {}
        for key, value, kw in self.points():
            train = self.train_at is None or value in self.train_at.get(key, ())
            label = point_label(kw)
            out[label] = (kw, train or out.get(label, (kw, False))[1])
        return out

    def points(self) -> list[tuple[str, Any, dict]]:
        """(condition, value, task_kwargs) of every point of every sweep, in order."""
        from ssrl.tasks.conditions import Conditions

        default = Conditions()
        return [
            (key, v, {**self.base, **({} if v == getattr(default, key) else {key: v})})
            for key, values in self.sweeps.items()
            for v in values
        ]


def told_copy(goals, config, seed):
    """The reachability reference: told the Leader's goal, it issues the Leader's own PD
    commands (`scripted.CopyFollower`), so where the Leader lets go it carries on as the Leader
    would have. No learning; a registry factory (goals, config, seed)."""

    return CopyFollower(goals)


def ideal_copy(goals, config, seed):
    """The ideal observer's exact posterior over the Leader's goal, driving by the Leader's PD
    law toward its MAP goal (`IdealCopyFollower`). A registry factory (goals, config, seed)."""
    return IdealCopyFollower(goals, config, seed)


def ideal_copy_aware(goals, config, seed):
    """`ideal_copy` whose observation model has the Follower's sensor noise
    (`followers.ideal.noise_sigma`)."""
    return IdealCopyFollower(goals, config, seed, noise_aware=True)


class IdealCopyFollower(IdealObserverFollower):
    """Infers the goal as the ideal observer does (the same filter, fed its own action) and
    steers as the Leader would toward the goal it believes; it learns nothing. It tells the
    goal's identifiability from the learners' skill: under full authority (a Leader that
    lets go) a learned table that still explores loses trials the goal's knowledge would win."""

    name = "ideal-copy"

    def __init__(self, goals, config=None, seed=0, noise_aware: bool = False) -> None:
        super().__init__(goals, config, seed, noise_aware=noise_aware)
        if noise_aware:
            self.name = "ideal-copy-aware"
        self._drive = PDLeader(dict(zip(self.goal_names, self._goal_list, strict=True)))

    def begin_trial(self, trial: int) -> None:
        super().begin_trial(trial)
        self._drive.reset()

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        self._absorb(obs)
        # The goal is set directly, not through the tables' bookkeeping: nothing is learned.
        self.goal = self._map_goal()
        action = self._drive.act(obs.position, obs.heading, self.goal_names[self.goal])
        self._predict(obs, action)
        return action


def _check_sweeps(owner: str, sweeps: Any) -> dict[str, tuple]:
    from ssrl.tasks.conditions import NAMES, Conditions, conditions_from

    if not isinstance(sweeps, Mapping) or not sweeps:
        raise ConfigError(f"{owner}.sweeps must be a non-empty mapping, got {sweeps!r}")
    out = {}
    for key, values in sweeps.items():
        if key not in NAMES:
            raise ConfigError(f"{owner}.sweeps: unknown condition {key!r}; choose from {NAMES}")
        if isinstance(values, str) or not isinstance(values, Sequence) or not values:
            raise ConfigError(f"{owner}.sweeps[{key!r}] must be a non-empty list, got {values!r}")
        for v in values:
            if v is None and getattr(Conditions(), key) is not None:
                raise ConfigError(f"{owner}.sweeps[{key!r}]: None is not a value of {key}")
            if v is not None:
                try:
                    conditions_from({key: v})
                except ValueError as e:
                    raise ConfigError(f"{owner}.sweeps[{key!r}]: {e}") from None
        if len(set(values)) != len(values):
            raise ConfigError(f"{owner}.sweeps[{key!r}] lists a value twice: {list(values)}")
        out[key] = tuple(values)
    return out


def _check_base(owner: str, base: Any, sweeps: Mapping[str, tuple]) -> dict[str, Any]:
    from ssrl.tasks.conditions import NAMES, conditions_from

    if not isinstance(base, Mapping):
        raise ConfigError(f"{owner}.base must be a mapping of condition -> value, got {base!r}")
    for key in base:
        if key not in NAMES:
            raise ConfigError(f"{owner}.base: unknown condition {key!r}; choose from {NAMES}")
        if key in sweeps:
            raise ConfigError(f"{owner}.base: {key!r} is also swept; hold it or sweep it")
    try:
        conditions_from(dict(base))
    except ValueError as e:
        raise ConfigError(f"{owner}.base: {e}") from None
    return dict(base)


# -- the runs ------------------------------------------------------------------------------


def _train_config(config: ComplianceConfig, seed: int, task_kwargs: dict):

    return Exp1Config(
        schedule=config.schedule,
        trials_per_phase=config.trials_per_phase,
        seed=seed,
        followers=config.trained,
        task_kwargs=task_kwargs,
    )


def _block_config(config: ComplianceConfig, seed: int, task_kwargs: dict):
    from dataclasses import replace

    train = _train_config(config, seed, task_kwargs)
    return replace(train, switch_every=(1,), trials_per_k=config.trials_per_k)


def seed_dir(config: ComplianceConfig, task_kwargs: dict, seed: int) -> Path:
    return Path(config.out) / point_label(task_kwargs) / f"seed{seed}"


def play_block(config_json: dict, name: str, run_dir: str, tables_from: str | None) -> dict:
    """One Follower's k = 1 block after the schedule (`Exp1Member.run_trial`, learning on),
    from the end-of-schedule state in ``run_dir/train`` (its own, or `tables_from`'s Q-tables,
    or none for a Follower that learns nothing)."""

    block = from_dict(Exp1Config, config_json)
    path = Path(run_dir) / f"kblock_{file_label(name)}.json"
    if path.exists():
        saved = read_json(path)
        if saved.get("config") == json_ready(config_json) and saved.get("follower") == name:
            return saved
    member = Exp1Member(block, name)
    member.probe = None  # identifiability delays are not this study's measure
    train = Path(run_dir) / "train"
    source = tables_from or (name if name in block.followers else None)
    if source is not None:
        donor = member if source == name else Exp1Member(block, source)
        state = load_npz(train / f"follower_{file_label(source)}.npz")
        donor.load_state_dict({f"follower.{k}": v for k, v in state.items()})
        if donor is not member:
            member.follower.q = donor.follower.copied_q_tables(member.follower.name)
    first = len(block.schedule) * block.trials_per_phase
    rows = [member.run_trial(t)[0] for t in range(first, block.n_trials)]
    out = {
        "follower": name,
        "tables_from": tables_from,
        "config": json_ready(config_json),
        "first_trial": first,
        "success": [r["success"] for r in rows],
        "leader_goal": [r["leader_goal"] for r in rows],
        "follower_goal": [r["follower_goal"] for r in rows],
        "status": [r["status"] for r in rows],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, out)
    return out


def _train(config: ComplianceConfig, seed: int, task_kwargs: dict, workers: int) -> None:

    train = _train_config(config, seed, task_kwargs)
    run_exp1(
        train,
        seed_dir(config, task_kwargs, seed) / "train",
        workers=workers,
        figures=False,
        quiet=True,
    )


def run_study(config: ComplianceConfig, quiet: bool = False) -> None:
    """Trains every point's learners (resuming), then plays every Follower's k = 1 block."""
    workers = config.workers or os.cpu_count() or 1
    plan = config.plan()
    for label, (kw, trained) in plan.items():
        for seed in config.seeds if trained else ():
            if not quiet:
                print(f"training {label} seed {seed}", flush=True)
            _train(config, seed, kw, workers)
    jobs = []
    for kw, trained in plan.values():
        for seed in config.seeds:
            block = to_dict(_block_config(config, seed, kw))
            folder = str(seed_dir(config, kw, seed))
            for name in config.followers if trained else config.untrained():
                source = "oracle" if name == IDEAL else None
                jobs.append((block, name, folder, source))
    if workers == 1:
        for job in jobs:
            play_block(*job)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for done in pool.map(play_block, *zip(*jobs, strict=True)):
            if not quiet:
                print(f"k = 1 block done: {done['follower']}", flush=True)


# -- the summary -----------------------------------------------------------------------------


def _t_interval(values: Sequence[float]) -> dict:

    return t_interval(values)


def _learned(run_dir: Path) -> dict[str, list[float]]:
    """Each trained Follower's success over the last 100 trials of each phase."""

    summary = read_json(run_dir / "train" / "summary.json")
    return {
        name: [p["success_last100"] for p in f["phases"]]
        for name, f in summary["followers"].items()
    }


def _relative(path: str) -> str:
    return os.path.relpath(path) if os.path.isabs(path) else path


def command_line(config: ComplianceConfig, results: str, figures: str) -> str:
    """The `ssrl compliance` command that reruns `config` (relative paths)."""
    parts = ["ssrl", "compliance"]
    for key, values in config.sweeps.items():
        parts += ["--sweep", f"{key}={','.join(value_label(v) for v in values)}"]
    for key, value in config.base.items():
        parts += ["--base", f"{key}={value_label(value)}"]
    parts += ["--seeds", ",".join(map(str, config.seeds))]
    if config.train_at is None:
        parts += ["--train-at", "all"]
    elif not config.train_at:
        parts += ["--train-at", "none"]
    for key, values in (config.train_at or {}).items():
        parts += ["--train-at", f"{key}={','.join(value_label(v) for v in values)}"]
    parts += ["--trials-per-phase", str(config.trials_per_phase)]
    parts += ["--trials-per-k", str(config.trials_per_k), "--out", _relative(config.out)]
    parts += ["--results", _relative(results), "--figures", _relative(figures)]
    return shlex.join(parts)


def provenance(command: str) -> dict:
    """`ssrl.provenance.provenance` (commit, dirty flag, package and library versions) with the
    study's own command line (relative paths) in place of the process's argv."""
    out = code_provenance()
    del out["argv"]
    return {**out, "command": command}


def build_summary(config: ComplianceConfig, command: str = "") -> dict:
    """summary.json from the finished runs in `config.out` (relative paths only)."""

    points = []
    plan = config.plan()
    for key, value, kw in config.points():
        label = point_label(kw)
        trained = plan[label][1]
        per_follower: dict[str, dict] = {}
        learned: dict[str, dict] = {n: {} for n in config.trained} if trained else {}
        for seed in config.seeds:
            d = seed_dir(config, kw, seed)
            for name in config.followers if trained else config.untrained():
                block = read_json(d / f"kblock_{file_label(name)}.json")
                s = block["success"]
                entry = per_follower.setdefault(
                    name, {"per_seed": {}, "goal_match_per_seed": {}, "trials": len(s)}
                )
                entry["per_seed"][str(seed)] = sum(s) / len(s)
                # A Follower without a belief (reactive, told copy) names no goal: None.
                believes = any(block["follower_goal"])
                match = zip(block["follower_goal"], block["leader_goal"], strict=True)
                entry["goal_match_per_seed"][str(seed)] = (
                    sum(f == g for f, g in match) / len(s) if believes else None
                )
            for name, phases in (_learned(d) if trained else {}).items():
                learned[name][str(seed)] = phases
        for entry in per_follower.values():
            entry.update(_t_interval(list(entry["per_seed"].values())))
        points.append(
            {
                "condition": key,
                "value": value,
                "task_kwargs": kw,
                "run": f"{Path(config.out).name}/{label}",
                "learners_trained": trained,
                "success": per_follower,
                "learning_last100": learned,
            }
        )
    return {
        "format_version": FORMAT_VERSION,
        "study": "compliance",
        "provenance": provenance(command),
        "scale": {
            "seeds": list(config.seeds),
            "schedule": list(config.schedule),
            "trials_per_phase": config.trials_per_phase,
            "k": 1,
            "trials_per_k": config.trials_per_k,
            "time_limit_s": 16.0,
        },
        "method": (
            "Per condition value and seed: oracle and ssrl trained over Experiment 1's schedule "
            "under the condition (run_exp1); then every Follower plays the same k = 1 block "
            "(the trials Exp1 with switch_every=(1,) plays next), learning on: the learners "
            "from their end-of-schedule state, the reactive Followers as they are, the ideal "
            "observer with a copy of the oracle's end-of-schedule Q-tables. success: share of "
            "the block's trials that reach the goal; over seeds, mean with the 95 % t-interval. "
            "goal_match: share of the block's trials whose Follower ends on the Leader's goal "
            "(the told and inferring Followers' belief; the reactive ones have none)."
        ),
        "base": dict(config.base),
        "trained": list(config.trained),
        "train_at": None
        if config.train_at is None
        else {k: list(v) for k, v in config.train_at.items()},
        "followers": list(config.followers),
        "points": points,
    }


# -- the command -----------------------------------------------------------------------------


def _parse_sweep(text: str, flag: str = "--sweep") -> tuple[str, tuple]:
    key, sep, values = text.partition("=")
    if not sep or not values:
        raise ConfigError(f"{flag} takes KEY=V1,V2,... got {text!r}")
    out: list[Any] = []
    for raw in values.split(","):
        raw = raw.strip()
        if raw == "never":
            out.append(None)
            continue
        if key.strip() == "release_clock":  # a name, not a number
            out.append(raw)
            continue
        try:
            out.append(int(raw) if key.strip() == "leader_delay" else float(raw))
        except ValueError:
            raise ConfigError(f"{flag} {key}: {raw!r} is not a number") from None
    return key.strip(), tuple(out)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `ssrl compliance`; their defaults are ComplianceConfig's."""
    d = ComplianceConfig()
    p.add_argument(
        "--summary",
        help="print the table of this summary.json and redraw its figures; run nothing",
    )
    p.add_argument(
        "--headline",
        action="store_true",
        help="with --summary: print only the README's table (release_after, the key Followers)",
    )
    p.add_argument(
        "--sweep",
        action="append",
        help="KEY=V1,V2,... one condition's values ('never' for release_after's default); "
        "repeat for more (default: "
        + "; ".join(f"{k}={','.join(value_label(v) for v in vs)}" for k, vs in d.sweeps.items())
        + ")",
    )
    p.add_argument(
        "--base",
        action="append",
        help="KEY=V: a condition held at V at every point, the swept ones varied on top "
        "(repeat for more; default: none, each sweep from the paper's task)",
    )
    p.add_argument("--seeds", help="comma list (default 0)")
    p.add_argument(
        "--train-at",
        action="append",
        help="KEY=V1,V2,... the values of a sweep at which the learners are trained, repeat "
        "per sweep, 'all' or 'none' (default: "
        + "; ".join(f"{k}={','.join(value_label(v) for v in vs)}" for k, vs in d.train_at.items())
        + "; with --sweep: all); elsewhere only the Followers that need no training play",
    )
    p.add_argument(
        "--trials-per-phase",
        type=int,
        default=d.trials_per_phase,
        help=f"learning trials per phase of the schedule (default {d.trials_per_phase})",
    )
    p.add_argument(
        "--trials-per-k",
        type=int,
        default=d.trials_per_k,
        help=f"trials of the k = 1 block (default {d.trials_per_k})",
    )
    p.add_argument("--out", default=d.out, help=f"the runs (default {d.out})")
    p.add_argument("--results", default="docs/results/compliance", help="summary.json's folder")
    p.add_argument("--figures", default="docs/figures", help="compliance_<condition>.png folder")
    p.add_argument("--workers", type=int, help="processes at once (default: one per core)")


def run_from_args(args: argparse.Namespace) -> int:
    """Runs the study of the options (resuming) and writes its summary, table and figures;
    with --summary only reprints and redraws."""

    if args.summary:
        summary = read_json(args.summary)
        if args.headline:
            print(headline_table(summary))
            return 0
        print(summary_table(summary))
        for path in draw_figures(summary, args.figures):
            print(f"figure: {path}")
        return 0
    sweeps = dict(_parse_sweep(s) for s in args.sweep) if args.sweep else dict(DEFAULT_SWEEPS)
    try:
        seeds = parse_list(args.seeds, int, ranges=True) if args.seeds else (0,)
    except ValueError:
        raise ConfigError(f"--seeds takes a comma list of integers, got {args.seeds!r}") from None
    # The default's values are the default sweeps'; with sweeps of one's own, train at all.
    train_at: dict | None = None if args.sweep else ComplianceConfig().train_at
    if args.train_at == ["all"]:
        train_at = None
    elif args.train_at == ["none"]:
        train_at = {}
    elif args.train_at:
        train_at = dict(_parse_sweep(t) for t in args.train_at)
    base = {}
    for text in args.base or ():
        key, values = _parse_sweep(text, "--base")
        if len(values) != 1:
            raise ConfigError(f"--base takes KEY=V, one value, got {text!r}")
        base[key] = values[0]
    config = ComplianceConfig(
        sweeps=sweeps,
        base=base,
        seeds=seeds,
        train_at=train_at,
        trials_per_phase=args.trials_per_phase,
        trials_per_k=args.trials_per_k,
        out=args.out,
        workers=args.workers,
    )
    run_study(config)
    summary = build_summary(config, command_line(config, args.results, args.figures))
    path = Path(args.results) / "summary.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, summary)
    print(summary_table(summary))
    print(f"summary: {path}")
    for fig in draw_figures(read_json(path), args.figures):
        print(f"figure: {fig}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """`ssrl compliance [options]` (or `python -m ssrl.studies.compliance`)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="ssrl compliance", description=__doc__.split("\n")[0])
    add_arguments(p)
    return run_from_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
