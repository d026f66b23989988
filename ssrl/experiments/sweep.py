"""Sweeps: one experiment per seed, run in parallel, aggregated over seeds.

`run_sweep("exp1", seeds="0-15", out="runs/sweep-exp1")` runs Experiment 1 once per seed, each
in its own run folder ``<out>/seed<N>`` (so each seed resumes from its checkpoints when the
sweep is run again), and writes:

  sweep.json         per follower and phase: mean and 95 % interval over seeds of each metric
  sweep.csv          the same, one row per (follower, phase, metric)
  sweep_success.png  success over trials per follower: mean over seeds with a 95 % band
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

A new experiment joins by adding an `Experiment` (how to build its config for a seed, run it in
one process, read its summary's cells and success curves, and which metrics to aggregate) to
`EXPERIMENTS`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import signal
import socket
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ssrl.config import ConfigError, from_dict, to_dict
from ssrl.experiments import runs
from ssrl.experiments.parallel import Event, LocalBackend, default_workers, sigterm_interrupts
from ssrl.experiments.progress import SeedProgress, compact_seeds
from ssrl.storage import atomic_write_json, atomic_write_text, read_json

SEED_MAX = 2**32 - 1  # Exp1Config.seed's range
MAX_SEEDS = 100_000  # a typo guard: "0-1000000" is not a sweep anyone means
CONFIDENCE = 0.95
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
    seeds: list[int] = []
    seen: set[int] = set()
    for part in text.split(","):
        item = part.strip()
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", item, flags=re.ASCII)
        if m is None:
            raise SweepError(
                f"bad seed item {item!r} in {text!r}; use non-negative integers and ranges "
                "like '0-15', '0,3,7' or '0-3,8'"
            )
        lo = int(m[1])
        hi = lo if m[2] is None else int(m[2])
        if hi < lo:
            raise SweepError(f"seed range {item!r} runs backwards; write it as '{hi}-{lo}'")
        if hi > SEED_MAX:
            raise SweepError(f"seed {hi} in {item!r} is above the largest seed {SEED_MAX}")
        if len(seeds) + hi - lo + 1 > MAX_SEEDS:
            raise SweepError(f"{text!r} names more than {MAX_SEEDS} seeds")
        for s in range(lo, hi + 1):
            if s in seen:
                raise SweepError(f"seed {s} appears twice in {text!r}")
            seen.add(s)
            seeds.append(s)
    return tuple(seeds)


# -- experiments -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Metric:
    """A per-cell number of an experiment's summary to aggregate over seeds.

    `none_means`: what a null value says (e.g. "never_recovered"); such seeds are counted under
    that name and left out of the mean.
    """

    name: str
    none_means: str = "n_null"


def _followers_of(config: Any) -> tuple[str, ...]:
    return tuple(config.followers)


@dataclass(frozen=True)
class Experiment:
    """What a sweep needs to know about an experiment.

    All callables are module-level functions, so a worker process or a Ray task finds the
    experiment again by its name.
    """

    name: str
    build_config: Callable[[int, int | None, tuple[str, ...] | None], Any]  # seed, scale
    load_config: Callable[[Mapping[str, Any]], Any]  # inverse of ssrl.config.to_dict
    run: Callable[[Any, Path], dict]  # one seed in one process, quietly -> its summary
    cells: Callable[[Mapping], Iterator[tuple[str, tuple, dict]]]  # (follower, group, values)
    curves: Callable[[Path], dict[str, dict[str, list]]]  # follower -> success, phase per trial
    group_columns: tuple[str, ...]
    metrics: tuple[Metric, ...]
    followers: Callable[[Any], tuple[str, ...]] = field(default=_followers_of)
    run_kind: Callable[[], runs.RunKind] | None = None  # its run folders, for --fresh


def _exp1_build(seed: int, trials_per_phase: int | None, followers: tuple[str, ...] | None):
    from ssrl.experiments.exp1 import Exp1Config

    kwargs: dict[str, Any] = {"seed": seed}
    if trials_per_phase is not None:
        kwargs["trials_per_phase"] = trials_per_phase
    if followers is not None:
        kwargs["followers"] = tuple(followers)
    return Exp1Config(**kwargs)


def _exp1_load(data: Mapping[str, Any]):
    from ssrl.experiments.exp1 import Exp1Config

    return from_dict(Exp1Config, data)


def _exp1_run(config, run_dir: Path) -> dict:
    from ssrl.experiments.exp1 import run_exp1

    # Per-seed figures are left out: the sweep draws its own across seeds.
    return run_exp1(config, run_dir, workers=1, fresh=False, figures=False, quiet=True)


def _exp1_kind() -> runs.RunKind:
    from ssrl.experiments.exp1 import RUN_KIND

    return RUN_KIND


def _exp1_cells(summary: Mapping) -> Iterator[tuple[str, tuple, dict]]:
    for name, f in summary["followers"].items():
        for p in f["phases"]:
            yield name, (p["phase"], p["leader_goal"]), p


def _exp1_curves(run_dir: Path) -> dict[str, dict[str, list]]:
    from ssrl.experiments.exp1 import read_trials

    rows = read_trials(run_dir / "trials.csv")
    return {
        name: {"success": [r["success"] for r in r_], "phase": [r["phase"] for r in r_]}
        for name, r_ in rows.items()
    }


EXPERIMENTS: dict[str, Experiment] = {
    "exp1": Experiment(
        name="exp1",
        build_config=_exp1_build,
        load_config=_exp1_load,
        run=_exp1_run,
        cells=_exp1_cells,
        curves=_exp1_curves,
        group_columns=("phase", "leader_goal"),
        run_kind=_exp1_kind,
        metrics=(
            Metric("success_last100"),
            Metric("recovery_trials", none_means="never_recovered"),
            Metric("situation_purity", none_means="not_measured"),
            Metric("success_rate"),
            Metric("goal_match"),
        ),
    ),
}
# Experiment 2 needs a trained Experiment 1 (--from) per sweep, which the sweep cannot pass yet.
_NOT_YET = {
    "exp2": "Experiment 2 is not registered for sweeps yet (it needs --from an Exp1 run): "
    "run `ssrl exp2 --from RUN --seed N` per seed"
}


def get_experiment(name: str) -> Experiment:
    if name in EXPERIMENTS:
        return EXPERIMENTS[name]
    why = _NOT_YET.get(name, f"unknown experiment {name!r}")
    raise SweepError(f"{why}; sweeps run: {', '.join(sorted(EXPERIMENTS))}")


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


def t_interval(values: Sequence[float], confidence: float = CONFIDENCE) -> dict[str, Any]:
    """Mean, sample std and the two-sided Student-t interval of the mean over `values`."""
    from scipy import stats

    x = np.asarray([v for v in values if v is not None], dtype=np.float64)
    n = int(x.size)
    out: dict[str, Any] = {"n": n, "mean": None, "std": None, "ci_low": None, "ci_high": None}
    if n == 0:
        return out
    mean = float(x.mean())
    out["mean"] = mean
    if n >= 2:
        std = float(x.std(ddof=1))
        half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * std / math.sqrt(n)
        out.update(std=std, ci_low=mean - half, ci_high=mean + half)
    return out


def _band(curves: np.ndarray, confidence: float = CONFIDENCE) -> tuple[np.ndarray, ...]:
    """Per-trial mean and t-interval over seeds (rows) of equally long curves."""
    from scipy import stats

    n = curves.shape[0]
    mean = curves.mean(axis=0)
    if n < 2:
        return mean, mean, mean
    half = stats.t.ppf(0.5 + confidence / 2, n - 1) * curves.std(axis=0, ddof=1) / math.sqrt(n)
    return mean, mean - half, mean + half


def aggregate(
    experiment: Experiment,
    summaries: Mapping[int, Mapping],
    followers: Sequence[str],
) -> dict[str, dict]:
    """Per follower, per group (exp1: phase and Leader goal): each metric's stats over seeds."""
    cells: dict[str, dict[tuple, dict[str, list]]] = {name: {} for name in followers}
    for seed in sorted(summaries):
        for name, group, values in experiment.cells(summaries[seed]):
            slot = cells.setdefault(name, {}).setdefault(tuple(group), {})
            for m in experiment.metrics:
                if m.name in values:  # absent: the metric does not apply to this follower
                    slot.setdefault(m.name, []).append(values[m.name])
    out: dict[str, dict] = {}
    for name, groups in cells.items():
        rows = []
        for group in sorted(groups):
            entry: dict[str, Any] = dict(zip(experiment.group_columns, group, strict=True))
            for m in experiment.metrics:
                if m.name not in groups[group]:
                    continue
                vals = groups[group][m.name]
                stats = t_interval(vals)
                stats[m.none_means] = sum(v is None for v in vals)
                entry[m.name] = stats
            rows.append(entry)
        out[name] = {"phases": rows}
    return out


def _csv(experiment: Experiment, followers: Mapping[str, dict]) -> str:
    cols = ("follower", *experiment.group_columns, "metric", "n", "mean", "std")
    cols += ("ci95_low", "ci95_high", "n_null")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for name, f in followers.items():
        for entry in f["phases"]:
            group = [entry[c] for c in experiment.group_columns]
            for m in experiment.metrics:
                s = entry.get(m.name)
                if s is None:
                    continue
                vals = [s["n"], s["mean"], s["std"], s["ci_low"], s["ci_high"], s[m.none_means]]
                w.writerow([name, *group, m.name, *("" if v is None else v for v in vals)])
    return buf.getvalue()


def _success_figure(
    path: Path,
    curves: Mapping[int, Mapping[str, Mapping[str, list]]],
    followers: Sequence[str],
    phase_labels: Mapping[int, str] | None = None,
) -> None:
    # Figure + Agg canvas directly: no pyplot, so the caller's matplotlib backend is untouched.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ssrl.experiments.metrics import moving_average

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
    ax.set_xlabel("trial")
    ax.set_ylabel(f"success (moving average of {SMOOTH} trials)")
    ax.set_title(f"Success over trials: mean over {n_seeds} seeds, 95% t-interval band")
    ax.legend(loc="lower right", fontsize=8)
    fig.savefig(path, dpi=110)


# -- backends --------------------------------------------------------------------------------


class RayBackend:
    """Seeds as Ray tasks of one CPU each; Ray is imported only here (an optional extra).

    Every node needs `ssrl` (and any user's follower module) installed. Each seed's run folder
    is written where its task runs: point `out` at a shared file system to resume on a cluster.
    The results themselves come back through Ray.
    """

    name = "ray"

    def __init__(self, address: str | None, workers: int | None) -> None:
        try:
            import ray
        except ImportError:
            raise SweepError(
                "the ray backend needs Ray: pip install 'ssrl[ray]' (or use --backend local)"
            ) from None
        self._ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            kwargs: dict[str, Any] = {"address": address, "log_to_driver": False}
            if address is None:  # a local Ray of our own: as many CPUs as workers asked for
                kwargs.update(num_cpus=workers, include_dashboard=False)
            ray.init(**kwargs)
        self.workers = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        # Retries are the sweep's own (once, for every backend alike), so Ray's are off.
        self._remote = ray.remote(num_cpus=1, max_retries=0)(run_seed)
        self._refs: dict = {}

    def capacity(self) -> int:
        return self.workers - len(self._refs)

    def submit(self, seed: int, args: tuple) -> None:
        self._refs[self._remote.remote(*args)] = seed

    def wait(self, timeout: float) -> list[Event]:
        if not self._refs:
            time.sleep(timeout)
            return []
        ready, _ = self._ray.wait(list(self._refs), num_returns=len(self._refs), timeout=timeout)
        events: list[Event] = []
        for ref in ready:
            seed = self._refs.pop(ref)
            try:
                events.append((seed, True, self._ray.get(ref)))
            except Exception as e:  # RayTaskError (the seed's own), WorkerCrashedError, ...
                events.append((seed, False, str(e)))
        return events

    def close(self, interrupted: bool = False) -> None:
        for ref in self._refs:
            # Not forced: a KeyboardInterrupt inside the task, whose files are all whole.
            self._ray.cancel(ref, force=False)
        self._refs.clear()
        if self._owns:
            self._ray.shutdown()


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
) -> dict:
    """Runs `experiment` once per seed into ``<out>/seed<N>`` and aggregates over seeds.

    Returns what it writes to ``<out>/sweep.json``. Bad input raises `SweepError` (a
    ValueError) before any seed starts; a failing seed never does (see ``failed_seeds``).
    `trials_per_phase` and `followers` default to the experiment's own defaults. `fresh`
    deletes what an earlier sweep of this experiment wrote there first (`runs.fresh_delete`:
    refused, deleting nothing, for a folder that is not such a sweep).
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
    followers = None if followers is None else tuple(followers)

    configs = {s: exp.build_config(s, trials_per_phase, followers) for s in seed_list}
    base = configs[seed_list[0]]
    names = exp.followers(base)
    _check_followers_import(names)
    config_json = {s: to_dict(c) for s, c in configs.items()}
    runs.ensure_writable(out_dir)
    kind = sweep_kind(exp)
    if fresh:
        runs.fresh_delete(out_dir, kind)
    else:
        _check_sweep_folder(out_dir, kind)
    for s in seed_list:
        _check_seed_folder(out_dir / f"seed{s}", config_json[s])
    base_json = dict(config_json[seed_list[0]])
    base_json.pop("seed", None)
    atomic_write_json(
        out_dir / "config.json",
        {
            "experiment": kind.experiment,
            "format_version": SWEEP_FORMAT_VERSION,
            "config": json.loads(json.dumps(base_json)),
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
        pool = RayBackend(address, workers)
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
    atomic_write_json(out_dir / "sweep.json", sweep)
    atomic_write_text(out_dir / "sweep.csv", _csv(exp, sweep["followers"]))
    if figures and done:
        labels = None
        if {"phase", "leader_goal"} <= set(exp.group_columns):
            first = next(iter(sweep["followers"].values()))["phases"]
            labels = {p["phase"]: p["leader_goal"] for p in first}
        curves = {s: results[s]["curves"] for s in done}
        _success_figure(out_dir / "sweep_success.png", curves, names, labels)
    return sweep


def _check_followers_import(names: Sequence[str]) -> None:
    """Resolves every follower name once here, so a typo fails now and not in every seed."""
    from ssrl.followers.registry import resolve_follower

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
    """A table of the sweep's main metrics: mean [95% interval] over seeds."""

    def cell(s: Mapping | None) -> str:
        if s is None or s["mean"] is None:
            return "-"
        if s["ci_low"] is None:
            return f"{s['mean']:.2f}"
        return f"{s['mean']:.2f} [{s['ci_low']:.2f}, {s['ci_high']:.2f}]"

    lines = [
        f"{'follower':<10}{'phase':>6} {'leader goal':<12}{'success_last100':>22}"
        f"{'recovery (never)':>28}{'purity':>22}"
    ]
    for name, f in sweep["followers"].items():
        for p in f["phases"]:
            rec = p.get("recovery_trials")
            rec_text = "-" if rec is None else f"{cell(rec)} ({rec['never_recovered']})"
            lines.append(
                f"{name:<10}{p['phase'] + 1:>6} {p['leader_goal']:<12}"
                f"{cell(p.get('success_last100')):>22}{rec_text:>28}"
                f"{cell(p.get('situation_purity')):>22}"
            )
    n = len(sweep["completed_seeds"])
    lines.append(f"mean [95% t-interval] over {n} seed(s); recovery in trials, (never recovered)")
    if sweep["failed_seeds"]:
        failed = ", ".join(f"{s} ({v['error']})" for s, v in sweep["failed_seeds"].items())
        lines.append(f"failed seeds: {failed}")
    return "\n".join(lines)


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
) -> int:
    """`ssrl sweep`: 0 if every seed finished, 3 if some failed (the rest are aggregated), 1 if
    all failed. Bad input raises a ValueError (the CLI's exit 2)."""
    names = None
    if followers is not None:
        names = tuple(f.strip() for f in followers.split(",") if f.strip())
        if not names:
            raise SweepError(f"no followers in {followers!r}")
    out = out or f"runs/sweep-{experiment}"
    sweep = run_sweep(
        experiment,
        seeds,
        out,
        backend=backend,
        address=address,
        workers=workers,
        trials_per_phase=trials_per_phase,
        followers=names,
        fresh=fresh,
    )
    print(f"sweep folder: {out}")
    print(format_sweep(sweep))
    return exit_code(sweep)


def exit_code(sweep: Mapping) -> int:
    """0: every seed finished; 3: some failed (the rest aggregated); 1: every seed failed."""
    if not sweep["completed_seeds"]:
        return EXIT_ALL_FAILED
    return EXIT_SOME_FAILED if sweep["failed_seeds"] else EXIT_OK
