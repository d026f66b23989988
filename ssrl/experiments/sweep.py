"""Sweeps: one experiment per seed, run in parallel, aggregated over seeds.

`run_sweep("exp1", seeds="0-15", out="runs/sweep-exp1")` runs Experiment 1 once per seed, each
in its own run folder ``<out>/seed<N>`` (so each seed resumes from its checkpoints when the
sweep is run again), and writes:

  sweep.json         per follower and table (exp1: phases, switching blocks, overall; exp2:
                     overall): mean, sample sd, 95 % interval and per-seed values of each metric
  sweep.csv          the same, one row per (follower, table, group, metric[, key])
  sweep_success.png  success over trials (episodes) per follower: mean over seeds, 95 % band
  sweep_errors.log   full tracebacks of failed attempts (only when a seed failed)

Intervals are two-sided Student-t intervals over seeds, mean +- t(0.975, n - 1) s / sqrt(n) with
s the sample standard deviation (ddof = 1), over the seeds that have a value; none with fewer
than two. `recovery_trials` is averaged over the seeds that recovered, and the seeds that never
did are counted.

Backends: ``local`` (default) runs the seeds in a pool of spawned processes, one per core;
``ray`` submits them as Ray tasks (``ray.init(address=...)``), so the same command scales from
one machine to a cluster. Each seed's experiment itself runs in one process: the parallelism is
across seeds. A failed seed is retried once; a seed that fails twice is reported in sweep.json
and the others are aggregated without it.

`run_sweep("exp2", seeds="0-7", exp1_sweep="runs/sweep-exp1")` runs Experiment 2 per seed on
that seed's own trained Experiment 1: ``<exp1_sweep>/seed<N>`` (an exp1 sweep's seed folder,
reused untouched when finished, trained or resumed there otherwise), by default
``<out>/seed<N>/exp1``; `from_dir` shares one trained Exp1 run across all seeds instead.

A new experiment joins by adding an `Experiment` (how to build its config for a seed, run it in
one process, read its summary's cells and success curves, and which metrics of which tables to
aggregate) to `EXPERIMENTS`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import signal
import socket
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ssrl.config import ConfigError, FollowerConfig, from_dict, parse_list, to_dict
from ssrl.engine import runs
from ssrl.engine.parallel import (
    LocalBackend,
    RayBackend,
    default_workers,
    sigterm_interrupts,
)
from ssrl.engine.progress import SeedProgress, compact_seeds
from ssrl.engine.runlock import run_lock
from ssrl.experiments.exp1 import EXP1, Exp1Config, parse_schedule, run_exp1
from ssrl.experiments.exp2 import (
    EXP2,
    EXP2_FOLLOWERS,
    Exp2Config,
    base_file,
    check_from_dir,
    run_exp2,
    trained_alike,
)
from ssrl.experiments.metrics import CONFIDENCE, merged_order, moving_average, t_interval
from ssrl.experiments.report import sweep_report
from ssrl.followers.registry import FOLLOWERS, file_label, resolve_follower
from ssrl.provenance import portable_path, resolve_path, seed_commits, stamp
from ssrl.storage import atomic_write_json, atomic_write_text, read_json

SEED_MAX = 2**32 - 1  # Exp1Config.seed's range
MAX_SEEDS = 100_000  # a typo guard: "0-1000000" is not a sweep anyone means
SMOOTH = 50  # trials in the per-seed moving average of the success figure
INTERVAL_DEFINITION = (
    "two-sided 95% Student-t interval over seeds: mean +- t(0.975, n-1) * s / sqrt(n), s the "
    "sample standard deviation (ddof=1), n the seeds with a value; null when n < 2"
)
# Exit codes of `sweep_main` (2 is the CLI's code for bad input, raised as ValueError).
EXIT_OK, EXIT_ALL_FAILED, EXIT_SOME_FAILED = 0, 1, 3


class SweepError(ValueError):
    """Bad sweep input (seeds, backend, experiment, an occupied run folder)."""


class SweepInterrupted(KeyboardInterrupt):
    """SIGINT/SIGTERM stopped the sweep; the seeds in flight saved their checkpoints.

    A KeyboardInterrupt with `signum`, like the experiments' own `RunInterrupted`, so the CLI
    reports it the same way (exit 128 + signum).
    """

    def __init__(self, message: str, signum: int) -> None:
        super().__init__(message)
        self.signum = int(signum)

    def __str__(self) -> str:
        return str(self.args[0])


# -- seeds -----------------------------------------------------------------------------------


def parse_seeds(text: str | Sequence[int]) -> tuple[int, ...]:
    """'0-15', '0,3,7' or '0-3,8' -> the seeds in the order given; duplicates are refused."""
    if not isinstance(text, str):
        items = list(text)
        if not all(isinstance(s, int | np.integer) and not isinstance(s, bool) for s in items):
            raise SweepError(f"seeds must be integers, got {items!r}")
        text = ",".join(str(int(s)) for s in items)
    if not text.strip():
        raise SweepError("no seeds given; use e.g. '0-15', '0,3,7' or '0-3,8'")
    try:
        items = parse_list(text, int, ranges=True, limit=MAX_SEEDS)
    except ConfigError as e:
        raise SweepError(f"bad seeds: {e}; use e.g. '0-15', '0,3,7' or '0-3,8'") from None
    seeds: list[int] = []
    seen: set[int] = set()
    for s in items:
        if not 0 <= s <= SEED_MAX:
            raise SweepError(f"seed {s} in {text!r} is outside 0..{SEED_MAX}")
        if s in seen:
            raise SweepError(f"seed {s} appears twice in {text!r}")
        seen.add(s)
        seeds.append(s)
    return tuple(seeds)


# -- experiments -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Metric:
    """A per-cell field of an experiment's summary to aggregate over seeds.

    `none_means`: what a null value says (e.g. "never_recovered"); such seeds are counted under
    that name and left out of the mean. `kind`: "value" (a number), "counts" (a mapping of
    counts, e.g. how the episodes ended: each key's count over seeds, a missing key counting 0,
    and its total), "shares" (the same, each seed's counts divided by that seed's sum first) or
    "by_key" (a mapping of one value per key, e.g. situations used per Leader goal: each key's
    value over the seeds that have the key; a missing key is no value there, not a 0).
    """

    name: str
    none_means: str = "n_null"
    kind: str = "value"

    def __post_init__(self) -> None:
        if self.kind not in METRIC_KINDS:
            raise ValueError(
                f"metric {self.name!r}: kind must be one of {', '.join(METRIC_KINDS)}, "
                f"got {self.kind!r}"
            )


METRIC_KINDS = ("value", "counts", "shares", "by_key")


@dataclass(frozen=True)
class Table:
    """One kind of cell of a summary: `followers[<name>][<table>]` in sweep.json holds a list
    of rows (one per group) or, with no group columns, one row."""

    name: str
    group_columns: tuple[str, ...]
    metrics: tuple[Metric, ...]


def _followers_of(config: Any) -> tuple[str, ...]:
    return tuple(config.followers)


def _identity(config_json: dict) -> dict:
    return config_json


def _without_seed(config_json: dict) -> dict:
    out = dict(config_json)
    out.pop("seed", None)
    return out


@dataclass(frozen=True)
class Experiment:
    """What a sweep needs to know about an experiment.

    All callables are module-level functions, so a worker process or a Ray task finds the
    experiment again by its name.
    """

    name: str
    # (seed, options, the seed's run folder) -> its config; options: the sweep's, not None
    build_config: Callable[[int, Mapping[str, Any], Path], Any]
    load_config: Callable[[Mapping[str, Any]], Any]  # inverse of `to_json`
    run: Callable[[Any, Path], dict]  # one seed in one process, quietly -> its summary
    cells: Callable[[Mapping], Iterator[tuple[str, str, tuple, dict]]]  # table, follower, group
    curves: Callable[[Path], dict[str, dict[str, list]]]  # follower -> success, phase per trial
    tables: tuple[Table, ...]
    options: frozenset[str]  # the sweep options it takes
    followers: Callable[[Any], tuple[str, ...]] = field(default=_followers_of)
    run_kind: Callable[[], runs.RunKind] | None = None  # its run folders, for --fresh
    to_json: Callable[[Any], dict] = field(default=to_dict)
    # config json -> [(folder, the run config its config.json must hold)], checked up front
    folders: Callable[[dict, Path], list[tuple[Path, dict]]] = lambda c, d: [(d, c)]
    shared_config: Callable[[dict], dict] = field(default=_without_seed)  # -> sweep config
    check: Callable[[Any], None] = lambda config: None  # more checks before anything runs
    unit: str = "trial"  # of the success curves
    resolve_followers: bool = True  # resolve `followers(config)` up front (exp2: in `check`)

    def table(self, name: str) -> Table:
        return next(t for t in self.tables if t.name == name)


EXP1_OPTIONS = (
    "schedule",
    "trials_per_phase",
    "switch_every",
    "trials_per_k",
    "mid_trial_trials",
    "task_kwargs",
)


# With the options above, the Followers' own config (FollowerConfig: the learners'
# hyper-parameters, `--follower-config` FILE), the same for every seed.
EXP1_KEYS = (*EXP1_OPTIONS, "follower")


def _follower_config(value: Any) -> FollowerConfig:
    if isinstance(value, FollowerConfig):
        return value
    if not isinstance(value, Mapping):
        raise SweepError(f"follower must be a FollowerConfig or a mapping, got {value!r}")
    try:
        return from_dict(FollowerConfig, value)
    except ConfigError as e:
        raise SweepError(f"follower config: {e}") from None


def _exp1_config(seed: int, options: Mapping[str, Any], followers_key: str):
    kwargs: dict[str, Any] = {k: options[k] for k in EXP1_KEYS if k in options}
    if "follower" in kwargs:
        kwargs["follower"] = _follower_config(kwargs["follower"])
    if followers_key in options:
        kwargs["followers"] = tuple(options[followers_key])
    return Exp1Config(seed=seed, **kwargs)


def _exp1_build(seed: int, options: Mapping[str, Any], run_dir: Path):
    return _exp1_config(seed, options, "followers")


def _exp1_load(data: Mapping[str, Any]):
    return from_dict(Exp1Config, data)


def _exp1_finished(config, run_dir: Path) -> bool:
    """A finished run of exactly this config: what a sweep reuses without touching a file."""
    try:
        old = read_json(run_dir / "config.json").get("config")
    except (OSError, ValueError, AttributeError):
        return False
    config_json = json.loads(json.dumps(to_dict(config)))
    return old == config_json and EXP1.finished(run_dir, config.followers)


def _exp1_run(config, run_dir: Path) -> dict:
    if _exp1_finished(config, run_dir):  # e.g. an exp1 sweep's seed reused by an exp2 sweep
        return read_json(run_dir / "summary.json")
    # Per-seed figures are left out: the sweep draws its own across seeds.
    return run_exp1(config, run_dir, workers=1, fresh=False, figures=False, quiet=True)


def _exp1_kind() -> runs.RunKind:
    return EXP1.run_kind


def _exp1_cells(summary: Mapping) -> Iterator[tuple[str, str, tuple, dict]]:
    for name, f in summary["followers"].items():
        yield "overall", name, (), f
        for p in f["phases"]:
            yield "phases", name, (p["phase"], p["leader_goal"]), p
    for e in summary.get("switching", ()):
        yield "switching", e["follower"], (e["k"],), e


def _exp1_curves(run_dir: Path) -> dict[str, dict[str, list]]:
    rows = EXP1.read_trials(run_dir / "trials.csv")
    return {
        name: {"success": [r["success"] for r in r_], "phase": [r["phase"] for r in r_]}
        for name, r_ in rows.items()
    }


# -- Experiment 2: each seed's own trained Experiment 1 (or one shared), then Experiment 2 ----

EXP2_OPTIONS = frozenset(
    {"episodes", "followers", "exp1_followers", "from_dir", "exp1_sweep", *EXP1_KEYS}
)


@dataclass(frozen=True)
class Exp2Seed:
    """One seed of an Experiment 2 sweep: the Exp1 to train first (None: `exp2.from_dir` is a
    finished run given by --from) and the Exp2 run on its Followers."""

    exp2: Any  # Exp2Config, from_dir set
    exp1: Any = None  # Exp1Config to train (or reuse, when finished) in exp2.from_dir


def _exp2_build(seed: int, options: Mapping[str, Any], run_dir: Path) -> Exp2Seed:
    kwargs: dict[str, Any] = {"seed": seed}
    if "episodes" in options:
        kwargs["episodes"] = options["episodes"]
    if "followers" in options:
        kwargs["followers"] = tuple(options["followers"])
    if "task_kwargs" in options:  # the same conditions for the Exp1 it trains and for Exp2
        kwargs["task_kwargs"] = dict(options["task_kwargs"])
    if "from_dir" in options:
        return Exp2Seed(Exp2Config(from_dir=str(Path(options["from_dir"]).resolve()), **kwargs))
    exp1_options = dict(options)
    if "exp1_task_kwargs" in options:
        exp1_options["task_kwargs"] = options["exp1_task_kwargs"]
    exp1 = _exp1_config(seed, exp1_options, "exp1_followers")
    if "exp1_sweep" in options:
        exp1_dir = Path(options["exp1_sweep"]) / f"seed{seed}"
    else:
        exp1_dir = run_dir / "exp1"
    return Exp2Seed(Exp2Config(from_dir=str(exp1_dir.resolve()), **kwargs), exp1)


def _exp2_to_json(config: Exp2Seed) -> dict:
    return {
        "exp2": to_dict(config.exp2),
        "exp1": None if config.exp1 is None else to_dict(config.exp1),
    }


def _exp2_load(data: Mapping[str, Any]) -> Exp2Seed:
    exp1 = None if data["exp1"] is None else from_dict(Exp1Config, data["exp1"])
    return Exp2Seed(from_dict(Exp2Config, data["exp2"]), exp1)


def _exp2_folders(config_json: dict, run_dir: Path) -> list[tuple[Path, dict]]:
    out = [(run_dir, config_json["exp2"])]
    if config_json["exp1"] is not None:
        out.append((Path(config_json["exp2"]["from_dir"]), config_json["exp1"]))
    return out


def _exp2_shared(config_json: dict) -> dict:
    exp2 = {k: v for k, v in config_json["exp2"].items() if k not in ("seed", "from_dir")}
    exp1 = config_json["exp1"]
    return {"exp2": exp2, "exp1": None if exp1 is None else _without_seed(exp1)}


def _exp2_check(config: Exp2Seed) -> None:
    """Refuses, before anything runs, an Exp1 that would not train a Follower Exp2 needs."""
    # Exp2's own names (oracle-own) are no registry's; the rest are resolved as in any sweep.
    _check_followers_import([n for n in config.exp2.followers if n not in EXP2_FOLLOWERS])
    if config.exp1 is None:
        try:
            check_from_dir(config.exp2)
        except FileNotFoundError as e:
            raise SweepError(f"--from {e}") from None
        return
    if not trained_alike(to_dict(config.exp1), config.exp2.task_kwargs):
        raise SweepError(
            f"the Exp1 was trained under task_kwargs {json.dumps(config.exp1.task_kwargs)}, "
            f"Experiment 2 runs under {json.dumps(config.exp2.task_kwargs)}: train an Exp1 "
            "under these"
        )
    trained = {file_label(n) for n in config.exp1.followers}
    needed = [n for n in config.exp2.followers if (n in FOLLOWERS or n in EXP2_FOLLOWERS)]
    missing = sorted({base_file(n) for n in needed} - trained)
    if missing:
        raise SweepError(
            f"Experiment 2's followers start from Exp1's {', '.join(missing)}, which the Exp1 "
            f"follower list ({', '.join(config.exp1.followers)}) does not train"
        )


def _exp2_run(config: Exp2Seed, run_dir: Path) -> dict:
    if config.exp1 is not None:
        # The Exp2 folder's config.json first: a seed stopped while its Exp1 trains (in
        # seed<N>/exp1) is then a run folder that --fresh recognises and a resume checks.
        runs.ensure_writable(run_dir)
        with run_lock(run_dir).acquire():
            EXP2.prepare_run_dir(run_dir, config.exp2, fresh=False)
        # Trains the Exp1, resumes it, or finds it finished and writes nothing.
        _exp1_run(config.exp1, Path(config.exp2.from_dir))
    return run_exp2(config.exp2, run_dir, workers=1, fresh=False, figures=False, quiet=True)


def _exp2_followers(config: Exp2Seed) -> tuple[str, ...]:
    return tuple(config.exp2.followers)


def _exp2_kind() -> runs.RunKind:
    return EXP2.run_kind


def _exp2_cells(summary: Mapping) -> Iterator[tuple[str, str, tuple, dict]]:
    for name, f in summary["followers"].items():
        yield "overall", name, (), f


def _exp2_curves(run_dir: Path) -> dict[str, dict[str, list]]:
    rows = EXP2.read_trials(run_dir / "trials.csv")
    return {
        name: {"success": [r["success"] for r in r_], "phase": [0] * len(r_)}
        for name, r_ in rows.items()
    }


_PURITY = Metric("situation_purity", none_means="not_measured")
_NMI = Metric("situation_nmi", none_means="not_measured")
_DELAYS = tuple(
    Metric(f"{kind}_delay_{q}", none_means="undetected")
    for kind in ("detection", "majority", "goal")
    for q in ("median", "p90")
)
# The identifiability probe's: the earliest any observer could tell (None: the switch was
# never identifiable) and the detection delay beyond it (None: never detected).
_IDENT = tuple(
    Metric(f"{kind}_delay_{q}", none_means=none)
    for kind, none in (("identifiability", "unidentifiable"), ("excess", "undetected"))
    for q in ("median", "p90")
)

EXPERIMENTS: dict[str, Experiment] = {
    "exp1": Experiment(
        name="exp1",
        build_config=_exp1_build,
        load_config=_exp1_load,
        run=_exp1_run,
        cells=_exp1_cells,
        curves=_exp1_curves,
        options=frozenset({"followers", *EXP1_KEYS}),
        run_kind=_exp1_kind,
        tables=(
            Table(
                "phases",
                ("phase", "leader_goal"),
                (
                    Metric("success_last100"),
                    Metric("recovery_trials", none_means="never_recovered"),
                    _PURITY,
                    Metric("success_rate"),
                    Metric("goal_match"),
                    Metric("n_situations"),
                    Metric("situations_used"),
                ),
            ),
            Table(
                "switching",
                ("k",),
                (
                    Metric("success_rate"),
                    Metric("goal_match"),
                    _PURITY,
                    _NMI,
                    *_DELAYS[:2],
                    Metric("n_switches"),
                    Metric("undetected_switches"),
                    Metric("false_switch_rate"),
                    *_IDENT,
                    # by_key: a block of k = 100 may not hold one of the goals at all, and
                    # no situation used under a goal that never came is no 0.
                    Metric("situations_used_per_goal", kind="by_key"),
                ),
            ),
            Table(
                "overall",
                (),
                (
                    Metric("success_rate"),
                    Metric("goal_match"),
                    _PURITY,
                    _NMI,
                    Metric("n_situations"),
                    Metric("unstable_trials"),
                ),
            ),
        ),
    ),
    "exp2": Experiment(
        name="exp2",
        build_config=_exp2_build,
        load_config=_exp2_load,
        run=_exp2_run,
        cells=_exp2_cells,
        curves=_exp2_curves,
        options=EXP2_OPTIONS,
        followers=_exp2_followers,
        run_kind=_exp2_kind,
        to_json=_exp2_to_json,
        folders=_exp2_folders,
        shared_config=_exp2_shared,
        check=_exp2_check,
        unit="episode",
        resolve_followers=False,
        tables=(
            Table(
                "overall",
                (),
                (
                    Metric("success_last100"),
                    Metric("success_rate"),
                    *_DELAYS,
                    Metric("n_switches"),
                    Metric("undetected_switches"),
                    Metric("false_switch_rate"),
                    *_IDENT,
                    _PURITY,
                    _NMI,
                    Metric("situations_used_per_move", kind="by_key"),
                    Metric("unstable_episodes"),
                    Metric("status_counts", kind="counts"),
                    Metric("paths_last100", kind="shares"),
                ),
            ),
        ),
    ),
}


def get_experiment(name: str) -> Experiment:
    if name in EXPERIMENTS:
        return EXPERIMENTS[name]
    raise SweepError(f"unknown experiment {name!r}; sweeps run: {', '.join(sorted(EXPERIMENTS))}")


def run_seed(experiment: str, config: Mapping[str, Any], run_dir: str) -> dict:
    """One seed's experiment, run where the backend put it; returns what the sweep aggregates.

    The summary and success curves travel back in the result, so aggregation needs no shared
    file system between a Ray cluster's nodes and the driver.
    """
    exp = get_experiment(experiment)
    cfg = exp.load_config(config)
    path = Path(run_dir)
    t0 = time.perf_counter()
    summary = exp.run(cfg, path)
    return {
        "summary": summary,
        "curves": exp.curves(path),
        "elapsed_s": time.perf_counter() - t0,
        "host": socket.gethostname(),
    }


# -- statistics ------------------------------------------------------------------------------


def _band(curves: np.ndarray, confidence: float = CONFIDENCE) -> tuple[np.ndarray, ...]:
    """Per-trial mean and t-interval over seeds (rows) of equally long curves."""
    from scipy import stats

    n = curves.shape[0]
    mean = curves.mean(axis=0)
    if n < 2:
        return mean, mean, mean
    half = stats.t.ppf(0.5 + confidence / 2, n - 1) * curves.std(axis=0, ddof=1) / math.sqrt(n)
    return mean, mean - half, mean + half


def _value_stats(values: Mapping[int, Any], none_means: str) -> dict[str, Any]:
    stats = t_interval(list(values.values()))
    stats[none_means] = sum(v is None for v in values.values())
    stats["values"] = {str(s): v for s, v in values.items()}  # per seed, in seed order
    return stats


def _mapping_stats(values: Mapping[int, Mapping], shares: bool) -> dict[str, dict]:
    """Per key of the seeds' mappings: its count (or share) over seeds, 0 where a seed lacks
    it, with the total count over seeds; keys by total, largest first."""
    keys: dict[str, int] = {}
    for v in values.values():
        for k, c in (v or {}).items():
            keys[k] = keys.get(k, 0) + c
    out: dict[str, dict] = {}
    for k in sorted(keys, key=lambda k: (-keys[k], k)):
        per_seed = {}
        for s, v in values.items():
            v = v or {}
            total = sum(v.values())
            c = v.get(k, 0)
            per_seed[s] = (c / total if total else None) if shares else c
        entry = t_interval(list(per_seed.values()))
        entry["total"] = keys[k]
        entry["values"] = {str(s): x for s, x in per_seed.items()}
        out[k] = entry
    return out


def _keyed_stats(values: Mapping[int, Mapping | None]) -> dict[str, dict]:
    """Per key of the seeds' mappings: its value's stats over the seeds whose mapping has it
    (`values` by seed, those seeds only); keys in the mappings' own order (`merged_order`)."""
    per_seed = {s: v or {} for s, v in values.items()}
    out: dict[str, dict] = {}
    for k in merged_order([list(v) for v in per_seed.values()]):
        got = {s: v[k] for s, v in per_seed.items() if k in v}
        entry = t_interval(list(got.values()))
        entry["values"] = {str(s): x for s, x in got.items()}
        out[k] = entry
    return out


def aggregate(
    experiment: Experiment,
    summaries: Mapping[int, Mapping],
    followers: Sequence[str],
) -> dict[str, dict]:
    """Per follower, per table (exp1: phases, switching blocks, overall), per group (exp1's
    phases: phase and Leader goal; switching: k): each metric's stats over seeds."""
    # cells[follower][table][group][metric] = {seed: value}; groups in the order first seen
    cells: dict[str, dict[str, dict[tuple, dict[str, dict]]]] = {
        name: {t.name: {} for t in experiment.tables} for name in followers
    }
    tables = {t.name: t for t in experiment.tables}
    for seed in sorted(summaries):
        for table, name, group, values in experiment.cells(summaries[seed]):
            by_table = cells.setdefault(name, {t: {} for t in tables})
            slot = by_table[table].setdefault(tuple(group), {})
            for m in tables[table].metrics:
                if m.name in values:  # absent: the metric does not apply to this follower
                    slot.setdefault(m.name, {})[seed] = values[m.name]
    out: dict[str, dict] = {}
    for name, by_table in cells.items():
        out[name] = {}
        for table, groups in by_table.items():
            t = tables[table]
            rows = []
            for group, got in groups.items():
                entry: dict[str, Any] = dict(zip(t.group_columns, group, strict=True))
                for m in t.metrics:
                    if m.name not in got:
                        continue
                    if m.kind == "value":
                        entry[m.name] = _value_stats(got[m.name], m.none_means)
                    elif m.kind == "by_key":
                        entry[m.name] = _keyed_stats(got[m.name])
                    else:
                        entry[m.name] = _mapping_stats(got[m.name], m.kind == "shares")
                rows.append(entry)
            if t.group_columns:
                out[name][table] = rows
            elif rows:
                out[name][table] = rows[0]
    return out


def _csv(experiment: Experiment, followers: Mapping[str, dict]) -> str:
    """One row per (follower, table, group, metric[, key]): group as `column=value` pairs."""
    cols = ("follower", "table", "group", "metric", "key", "n", "mean", "std")
    cols += ("ci95_low", "ci95_high", "n_null")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for name, f in followers.items():
        for t in experiment.tables:
            rows = f.get(t.name)
            if rows is None:
                continue
            for entry in rows if t.group_columns else [rows]:
                group = " ".join(f"{c}={entry[c]}" for c in t.group_columns)
                for m in t.metrics:
                    s = entry.get(m.name)
                    if s is None:
                        continue
                    items = [("", s)] if m.kind == "value" else list(s.items())
                    for key, st in items:
                        nulls = st.get(m.none_means, "") if m.kind == "value" else ""
                        vals = [st["n"], st["mean"], st["std"], st["ci_low"], st["ci_high"]]
                        vals = ["" if v is None else v for v in vals]
                        w.writerow([name, t.name, group, m.name, key, *vals, nulls])
    return buf.getvalue()


def _success_figure(
    path: Path,
    curves: Mapping[int, Mapping[str, Mapping[str, list]]],
    followers: Sequence[str],
    phase_labels: Mapping[int, str] | None = None,
    unit: str = "trial",
) -> None:
    # Figure + Agg canvas directly: no pyplot, so the caller's matplotlib backend is untouched.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    n_seeds = len(curves)
    phases = None
    for i, name in enumerate(followers):
        per_seed = [c[name]["success"] for c in curves.values() if name in c]
        if not per_seed:
            continue
        length = min(len(s) for s in per_seed)
        smooth = np.array([moving_average(s[:length], SMOOTH) for s in per_seed])
        mean, lo, hi = _band(smooth)
        t = np.arange(1, length + 1)
        color = f"C{i}"
        ax.plot(t, mean, color=color, lw=1.5, label=f"{name} (n={len(per_seed)})")
        ax.fill_between(t, np.clip(lo, 0, 1), np.clip(hi, 0, 1), color=color, alpha=0.2, lw=0)
        if phases is None:
            phases = next(c[name]["phase"] for c in curves.values() if name in c)[:length]
    if phases is not None:
        starts = [0] + [k for k in range(1, len(phases)) if phases[k] != phases[k - 1]]
        for k in starts[1:]:
            ax.axvline(k + 0.5, color="0.5", ls="--", lw=0.8)
        for k in starts:
            label = (phase_labels or {}).get(phases[k])
            if label:
                ax.annotate(label, (k + 1, 1.0), xytext=(3, -12), textcoords="offset points")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(unit)
    ax.set_ylabel(f"success (moving average of {SMOOTH} {unit}s)")
    ax.set_title(f"Success over trials: mean over {n_seeds} seeds, 95% t-interval band")
    ax.legend(loc="lower right", fontsize=8)
    fig.savefig(path, dpi=110)


# -- backends --------------------------------------------------------------------------------


# -- the sweep -------------------------------------------------------------------------------


def _check_sweep_folder(out_dir: Path, kind: runs.RunKind) -> None:
    """Refuses a folder whose config.json says it holds something other than this sweep."""
    existing = out_dir / "config.json"
    if not existing.exists():
        return  # a new folder, or a sweep from before sweeps wrote config.json
    try:
        found = read_json(existing).get("experiment")
    except (ValueError, AttributeError):
        found = None
    if found != kind.experiment:
        raise SweepError(
            f"{out_dir} holds {found!r} (its config.json), not a {kind.experiment}; use "
            "another --out"
        )


def _check_seed_folder(run_dir: Path, config_json: dict) -> None:
    """Refuses, before anything starts, a seed folder that holds a run with another config."""
    existing = run_dir / "config.json"
    if not existing.exists():
        return
    try:
        old = read_json(existing).get("config")
    except (ValueError, AttributeError):
        old = None
    if isinstance(old, dict) and isinstance(old.get("from_dir"), str):
        # An Exp2 folder stores its Exp1 folder relative to itself; compared resolved.
        old = {**old, "from_dir": str(resolve_path(old["from_dir"], run_dir).resolve())}
    if old != json.loads(json.dumps(config_json)):
        raise SweepError(
            f"{run_dir} holds a run with a different config (another scale or follower list?); "
            "use another --out, or delete that folder to start it over"
        )


SWEEP_FORMAT_VERSION = 1  # config.json of a sweep folder


def sweep_kind(exp: Experiment) -> runs.RunKind:
    """What a sweep writes into its folder (each seed folder a run of `exp`): what --fresh
    may delete."""
    return runs.RunKind(
        f"sweep-{exp.name}",
        files=(
            r"config\.json",
            r"sweep\.json",
            r"sweep\.csv",
            r"sweep_success\.png",
            r"sweep_errors\.log",
        ),
        subruns={r"seed\d+": exp.run_kind()} if exp.run_kind else {},
    )


def _exp1_sweep_defaults(exp1_sweep: Path) -> dict[str, Any]:
    """The Exp1 options of an existing exp1 sweep folder (its config.json), so an exp2 sweep
    pointed at it with --exp1-sweep reuses its seeds without repeating them."""
    path = exp1_sweep / "config.json"
    if not path.exists():
        return {}
    try:
        data = read_json(path)
    except ValueError as e:
        raise SweepError(f"{path}: {e}") from None
    if data.get("experiment") != "sweep-exp1":
        raise SweepError(
            f"--exp1-sweep {exp1_sweep} holds {data.get('experiment')!r} (its config.json), not "
            "an exp1 sweep"
        )
    config = data.get("config", {})
    out = {k: config[k] for k in EXP1_KEYS if k in config}
    if "followers" in config:
        out["exp1_followers"] = tuple(config["followers"])
    # Its seeds were trained under these conditions, whatever --task-kwargs gives Exp2 (whose
    # run checks that the two agree: `exp2.run.check_from_dir`).
    out["exp1_task_kwargs"] = dict(config.get("task_kwargs") or {})
    return out


def _schedule(schedule: str | Sequence[str]) -> tuple[str, ...]:

    try:
        return parse_schedule(schedule)
    except ConfigError as e:
        raise SweepError(str(e)) from None


def run_sweep(
    experiment: str = "exp1",
    seeds: str | Sequence[int] = "0-15",
    out: str | os.PathLike | None = None,
    backend: str = "local",
    address: str | None = None,
    workers: int | None = None,
    trials_per_phase: int | None = None,
    followers: Sequence[str] | None = None,
    figures: bool = True,
    quiet: bool = False,
    retries: int = 1,
    stream=None,
    fresh: bool = False,
    *,
    schedule: str | Sequence[str] | None = None,
    switch_every: Sequence[int] | None = None,
    trials_per_k: int | None = None,
    mid_trial_trials: int | None = None,
    episodes: int | None = None,
    exp1_followers: Sequence[str] | None = None,
    from_dir: str | os.PathLike | None = None,
    exp1_sweep: str | os.PathLike | None = None,
    task_kwargs: Mapping[str, Any] | None = None,
    follower: FollowerConfig | Mapping[str, Any] | None = None,
) -> dict:
    """Runs `experiment` once per seed into ``<out>/seed<N>`` and aggregates over seeds.

    Returns what it writes to ``<out>/sweep.json``. Bad input raises `SweepError` (a
    ValueError) before any seed starts; a failing seed never does (see ``failed_seeds``).
    Options left None are the experiment's own defaults. `fresh` deletes what an earlier sweep
    of this experiment wrote there first (`runs.fresh_delete`: refused, deleting nothing, for a
    folder that is not such a sweep).

    Experiment 1 takes `schedule`, `trials_per_phase`, `followers`, `switch_every`,
    `trials_per_k`, `mid_trial_trials`, `task_kwargs` (the task's conditions; in an
    Experiment 2 sweep they hold for its per-seed Exp1 and for Exp2) and `follower` (the
    learners' `FollowerConfig`, or a mapping of its fields). Experiment 2 takes
    `episodes` and `followers` (its own), and per seed first trains that seed's Experiment 1
    (`Exp1Config(seed=N)` with the Exp1 options above and `exp1_followers`: the same run an
    exp1 sweep of those options makes for seed N) into ``<out>/seed<N>/exp1``, or into
    ``<exp1_sweep>/seed<N>`` (reused untouched when finished, trained or resumed there
    otherwise; the Exp1 options default to that sweep's own), or shares one finished Exp1 run
    `from_dir` across all seeds.
    """
    exp = get_experiment(experiment)
    seed_list = parse_seeds(seeds)
    if backend not in ("local", "ray"):
        raise SweepError(f"unknown backend {backend!r}; choose 'local' or 'ray'")
    if address is not None and backend != "ray":
        raise SweepError("--address names a Ray cluster; it needs --backend ray")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)):
        raise SweepError(f"workers must be an integer >= 1, got {workers!r}")
    if workers is not None and workers < 1:
        raise SweepError(f"workers must be >= 1, got {workers}")
    if retries < 0:
        raise SweepError(f"retries must be >= 0, got {retries}")
    out_dir = Path(out if out is not None else f"runs/sweep-{experiment}")
    given = {
        "schedule": None if schedule is None else _schedule(schedule),
        "trials_per_phase": trials_per_phase,
        "followers": None if followers is None else tuple(followers),
        "switch_every": None if switch_every is None else tuple(switch_every),
        "trials_per_k": trials_per_k,
        "mid_trial_trials": mid_trial_trials,
        "episodes": episodes,
        "exp1_followers": None if exp1_followers is None else tuple(exp1_followers),
        "from_dir": None if from_dir is None else str(from_dir),
        "exp1_sweep": None if exp1_sweep is None else str(exp1_sweep),
        "task_kwargs": None if task_kwargs is None else dict(task_kwargs),
        "follower": None if follower is None else _follower_config(follower),
    }
    options = {k: v for k, v in given.items() if v is not None}
    wrong = sorted(set(options) - exp.options)
    if wrong:
        raise SweepError(f"a sweep of {exp.name} does not take {', '.join(wrong)}")
    if "from_dir" in options:
        if "exp1_sweep" in options:
            raise SweepError("--from and --exp1-sweep both name the trained Exp1; give one")
        # task_kwargs are Experiment 2's conditions then; the rest would train an Exp1
        exp1_given = sorted(set(options) & {"exp1_followers", *EXP1_KEYS} - {"task_kwargs"})
        if exp1_given:
            raise SweepError(
                f"--from shares a trained Exp1 run; {', '.join(exp1_given)} would train another"
            )
    if "exp1_sweep" in options:
        exp1_sweep_dir = Path(options["exp1_sweep"])
        if exp1_sweep_dir.resolve() == out_dir.resolve():
            raise SweepError("--exp1-sweep must be another folder than --out")
        options = {**_exp1_sweep_defaults(exp1_sweep_dir), **options}

    configs = {s: exp.build_config(s, options, out_dir / f"seed{s}") for s in seed_list}
    base = configs[seed_list[0]]
    exp.check(base)
    names = exp.followers(base)
    if exp.resolve_followers:
        _check_followers_import(names)
    config_json = {s: json.loads(json.dumps(exp.to_json(c))) for s, c in configs.items()}
    kind = sweep_kind(exp)
    folders = [f for s in seed_list for f in exp.folders(config_json[s], out_dir / f"seed{s}")]
    if fresh:  # what --fresh keeps (an --exp1-sweep's folders) is checked before it deletes
        outside = [(f, c) for f, c in folders if not f.resolve().is_relative_to(out_dir.resolve())]
        for folder, run_config in outside:
            _check_seed_folder(folder, run_config)
        runs.ensure_writable(out_dir)
        runs.fresh_delete(out_dir, kind)
    else:  # refused before anything is created
        _check_sweep_folder(out_dir, kind)
        for folder, run_config in folders:
            _check_seed_folder(folder, run_config)
        runs.ensure_writable(out_dir)
    base_json = exp.shared_config(config_json[seed_list[0]])
    if "exp1_sweep" in options:  # where the Exp1 runs are, as the user named it
        base_json["exp1_sweep"] = portable_path(options["exp1_sweep"], out_dir)
        if not (exp1_sweep_dir / "config.json").exists():  # so `ssrl sweep exp1` knows it
            runs.ensure_writable(exp1_sweep_dir)
            atomic_write_json(
                exp1_sweep_dir / "config.json",
                {
                    "experiment": "sweep-exp1",
                    "format_version": SWEEP_FORMAT_VERSION,
                    "config": base_json["exp1"],
                },
            )
    if "from_dir" in options:
        base_json["from"] = portable_path(options["from_dir"], out_dir)
    atomic_write_json(
        out_dir / "config.json",
        {
            "experiment": kind.experiment,
            "format_version": SWEEP_FORMAT_VERSION,
            "config": base_json,
        },
    )
    tasks = {
        s: (exp.name, config_json[s], str((out_dir / f"seed{s}").resolve())) for s in seed_list
    }

    if backend == "local":
        pool: LocalBackend | RayBackend = LocalBackend(
            min(workers or default_workers(), len(seed_list)), run_seed
        )
    else:
        try:
            pool = RayBackend(run_seed, address, workers)
        except ImportError:
            raise SweepError(
                "the ray backend needs Ray: pip install 'ssrl[ray]' (or use --backend local)"
            ) from None
    progress = SeedProgress(
        f"sweep {exp.name} [{pool.name}, {pool.workers} workers]", len(seed_list), stream, quiet
    )
    t0 = time.time()
    with sigterm_interrupts():
        results, failures, log = _drive(pool, tasks, retries, progress)
    elapsed = time.time() - t0

    if log:
        atomic_write_text(out_dir / "sweep_errors.log", "".join(log))
    elif (out_dir / "sweep_errors.log").exists():
        (out_dir / "sweep_errors.log").unlink()  # an earlier sweep's: stale now
    done = [s for s in seed_list if s in results]
    sweep = {
        "experiment": exp.name,
        "seeds": list(seed_list),
        "completed_seeds": done,
        "failed_seeds": {str(s): failures[s] for s in seed_list if s in failures},
        "backend": pool.name,
        "workers": pool.workers,
        "elapsed_s": round(elapsed, 3),
        "seed_elapsed_s": {str(s): round(results[s]["elapsed_s"], 3) for s in done},
        "confidence": CONFIDENCE,
        "interval": INTERVAL_DEFINITION,
        "config": base_json,
        "followers": aggregate(exp, {s: results[s]["summary"] for s in done}, names),
    }
    sweep = json.loads(json.dumps(sweep))  # what the file holds: tuples as lists
    stamp(sweep, out_dir)  # its config's paths are relative to out_dir already
    sweep["provenance"]["seeds"] = seed_commits({s: results[s]["summary"] for s in done})
    atomic_write_json(out_dir / "sweep.json", sweep)
    atomic_write_text(out_dir / "sweep.csv", _csv(exp, sweep["followers"]))
    if figures and done:
        labels = None
        if exp.name == "exp1":
            first = next(iter(sweep["followers"].values()))["phases"]
            labels = {p["phase"]: p["leader_goal"] for p in first}
        curves = {s: results[s]["curves"] for s in done}
        _success_figure(out_dir / "sweep_success.png", curves, names, labels, exp.unit)
    return sweep


def _check_followers_import(names: Sequence[str]) -> None:
    """Resolves every follower name once here, so a typo fails now and not in every seed."""

    for name in names:
        try:
            resolve_follower(name)
        except ConfigError as e:
            raise SweepError(str(e)) from None


def _drive(
    pool, tasks: Mapping[int, tuple], retries: int, progress: SeedProgress
) -> tuple[dict[int, dict], dict[int, dict], list[str]]:
    queue = list(tasks)
    attempts = dict.fromkeys(tasks, 0)
    running: set[int] = set()
    results: dict[int, dict] = {}
    failures: dict[int, dict] = {}
    log: list[str] = []
    interrupted = False
    try:
        while queue or running:
            while queue and pool.capacity() > 0:
                seed = queue.pop(0)
                attempts[seed] += 1
                pool.submit(seed, tasks[seed])
                running.add(seed)
            progress.show(list(results), running, list(failures))
            for seed, ok, payload in pool.wait(timeout=1.0):
                running.discard(seed)
                if ok:
                    results[seed] = payload
                    continue
                text = str(payload).rstrip()
                last = text.splitlines()[-1] if text else "unknown error"
                log.append(f"=== seed {seed}, attempt {attempts[seed]} ===\n{text}\n\n")
                if attempts[seed] <= retries:
                    progress.note(f"seed {seed} failed ({last}); retrying")
                    queue.append(seed)
                else:
                    progress.note(f"seed {seed} failed ({last}); giving up on it")
                    failures[seed] = {"attempts": attempts[seed], "error": last}
        progress.show(list(results), running, list(failures))
    except KeyboardInterrupt as e:
        interrupted = True
        signum = getattr(e, "signum", signal.SIGINT)
        name = signal.Signals(signum).name
        progress.note(f"{name}: stopping; the running seeds save their checkpoints first")
        pool.close(interrupted=True)
        parts = [f"seeds done: {compact_seeds(results)}"]
        if running:
            parts.append(f"stopped at a checkpoint: {compact_seeds(running)}")
        if queue:
            parts.append(f"not started: {compact_seeds(queue)}")
        raise SweepInterrupted(
            f"sweep stopped by {name} ({'; '.join(parts)}); run the same command again to "
            "resume (complete seeds are not run again)",
            signum,
        ) from None
    finally:
        if not interrupted:
            pool.close()
        progress.close()
    return results, failures, log


# -- the CLI -------------------------------------------------------------------------------


def format_sweep(sweep: Mapping) -> str:
    """The sweep's tables (`ssrl report`'s, of its sweep.json), then its failed seeds."""

    lines = [sweep_report(sweep)]
    if sweep["failed_seeds"]:
        failed = ", ".join(f"{s} ({v['error']})" for s, v in sweep["failed_seeds"].items())
        lines.append(f"failed seeds: {failed}")
    return "\n".join(lines)


def _names(text: str | None, flag: str) -> tuple[str, ...] | None:
    return None if text is None else _listed(text, str, flag)


def _ints(text: str | None, flag: str) -> tuple[int, ...] | None:
    return None if text is None else _listed(text, int, flag)


def _listed(text: str, kind: type, flag: str) -> tuple:
    try:
        return parse_list(text, kind)
    except ConfigError as e:
        raise SweepError(f"{flag}: {e}") from None


def sweep_main(
    experiment: str,
    seeds: str,
    backend: str,
    address: str | None,
    out: str | None,
    workers: int | None,
    trials_per_phase: int | None,
    followers: str | None,
    fresh: bool = False,
    schedule: str | None = None,
    switch_every: str | None = None,
    trials_per_k: int | None = None,
    mid_trial_trials: int | None = None,
    episodes: int | None = None,
    exp1_followers: str | None = None,
    from_dir: str | None = None,
    exp1_sweep: str | None = None,
) -> int:
    """`ssrl sweep`: 0 if every seed finished, 3 if some failed (the rest are aggregated), 1 if
    all failed. Bad input raises a ValueError (the CLI's exit 2)."""
    out = out or f"runs/sweep-{experiment}"
    sweep = run_sweep(
        experiment,
        seeds,
        out,
        backend=backend,
        address=address,
        workers=workers,
        trials_per_phase=trials_per_phase,
        followers=_names(followers, "--followers"),
        fresh=fresh,
        schedule=schedule,
        switch_every=_ints(switch_every, "--switch-every"),
        trials_per_k=trials_per_k,
        mid_trial_trials=mid_trial_trials,
        episodes=episodes,
        exp1_followers=_names(exp1_followers, "--exp1-followers"),
        from_dir=from_dir,
        exp1_sweep=exp1_sweep,
    )
    print(f"sweep folder: {out}")
    print(format_sweep(sweep))
    return exit_code(sweep)


def exit_code(sweep: Mapping) -> int:
    """0: every seed finished; 3: some failed (the rest aggregated); 1: every seed failed."""
    if not sweep["completed_seeds"]:
        return EXIT_ALL_FAILED
    return EXIT_SOME_FAILED if sweep["failed_seeds"] else EXIT_OK
