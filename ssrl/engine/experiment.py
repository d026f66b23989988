"""An experiment as the engine sees it, and the run lifecycle every experiment shares.

An experiment (Experiment 1, Experiment 2, a user's own) is a subclass of `Experiment` that
states what is its own: its name and config type, what its run folder holds, the columns of
its trial table, how to build one Follower's member of a run, and how to summarise and draw a
finished run. The rest is written once here: creating and checking the run folder
(`prepare_run_dir`), one Follower's resumable run (`run_follower`), every Follower in parallel
with a clean stop on SIGINT/SIGTERM (`run`), and trials.csv and summary.json at the end
(`finish`). Replay (`replay.RunData`) takes the same object to reopen a run folder.

Seeding is the engine's too: each trial's start-pose noise is seeded by (seed, trial), the same
for every Follower (common random numbers, `trial_seed`), and each Follower's own randomness by
(seed, follower name) (`follower_seed`), so a run is reproducible bit for bit and a resumed run
equals an uninterrupted one.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ssrl.config import ConfigError, check_range, from_dict, to_dict
from ssrl.engine import records, runs
from ssrl.engine.parallel import StopRequest, run_members
from ssrl.engine.progress import Progress
from ssrl.engine.runlock import follower_lock, run_lock
from ssrl.engine.runs import RunInterrupted, json_ready
from ssrl.followers.registry import file_label
from ssrl.provenance import stamp
from ssrl.storage import atomic_write_json, remove_stale_temporaries

__all__ = ["Experiment", "follower_seed", "trial_seed"]


def trial_seed(seed: int, trial: int) -> int:
    """The start-pose seed of a trial: shared by every Follower, independent across trials."""
    return int(np.random.SeedSequence([seed, trial]).generate_state(1)[0])


def follower_seed(seed: int, name: str) -> np.random.SeedSequence:
    """A Follower's own random stream in a run: independent across Follower names."""
    return np.random.SeedSequence([seed, zlib.crc32(name.encode())])


class Experiment:
    """One experiment's definition (class attributes and hooks) and its run lifecycle.

    Subclasses set the class attributes and implement `n_trials`, `make_env`, `member`,
    `summarize` and `figures`; `check_before_run` and `before_members` are optional. An
    instance holds no state, so it pickles by reference to its class: the worker processes of
    `run` receive it with each job.
    """

    name: ClassVar[str]  # "exp1": config.json's "experiment" and the `ssrl` sub-command
    config_type: ClassVar[type]  # the config dataclass, written to config.json
    run_kind: ClassVar[runs.RunKind]  # what its run folder holds: all that --fresh may delete
    trial_columns: ClassVar[tuple[str, ...]]  # trials.csv's columns, "follower" first
    row_types: ClassVar[Mapping[str, Callable[[str], Any]]]  # trials.csv's typed columns
    unit: ClassVar[str] = "trial"  # what one member's step of a run is called in messages
    # Paths (dotted keys) of summary.json stored relative to the run folder (`provenance.stamp`).
    summary_paths: ClassVar[tuple[str, ...]] = ()

    # -- what each experiment says --------------------------------------------------------------

    def n_trials(self, config: Any) -> int:
        """Trials (or episodes) each Follower runs."""
        raise NotImplementedError

    def make_env(self, config: Any) -> Any:
        """The dm_control environment one member runs in."""
        raise NotImplementedError

    def member(self, config: Any, name: str, run_dir: Path) -> runs.Member:
        """Follower `name`'s part of a run in `run_dir`, ready to run trial 0."""
        raise NotImplementedError

    def summarize(
        self, run_dir: Path, config: Any, rows: dict[str, list[dict]], steps: dict[str, dict]
    ) -> dict:
        """summary.json of a finished run."""
        raise NotImplementedError

    def figures(self, run_dir: Path, config: Any, rows: dict, steps: dict, summary: dict) -> None:
        """Draws the run's figures into `run_dir`."""
        raise NotImplementedError

    def read_steps(self, run_dir: Path, label: str) -> dict[str, np.ndarray]:
        """One Follower's per-step records, as `finish` summarises them."""
        return records.read_steps(run_dir, label)

    def check_before_run(self, config: Any) -> None:
        """Refuses, before any work, a config whose inputs are missing (default: none)."""

    def before_members(self, config: Any, run_dir: Path, workers: int | None, quiet: bool) -> None:
        """Work that precedes the members, inside the run lock (default: none)."""

    # -- the run folder -------------------------------------------------------------------------

    def check_config(self, data: Mapping, path: Path) -> None:
        """Refuses a config mapping with unknown keys or bad values, naming `path`."""
        try:
            from_dict(self.config_type, data)
        except ConfigError as e:
            raise ConfigError(f"{path}: {e}") from None

    def load_config(self, run_dir: str | os.PathLike) -> Any:
        """The config of a run folder, checked field by field (errors name the file)."""
        path = Path(run_dir) / "config.json"
        data = runs.read_run_json(path, self.name)
        try:
            config = from_dict(self.config_type, data["config"])
        except ConfigError as e:
            raise ConfigError(f"{path}: {e}") from None
        return self.resolved(config, Path(run_dir))

    def resolved(self, config: Any, run_dir: Path) -> Any:
        """A config read from `run_dir`, its stored relative paths resolved (default: as is)."""
        return config

    def stored(self, config_json: dict, run_dir: Path) -> dict:
        """A config as `run_dir`'s config.json stores it: paths relative to the folder, so the
        folder names no absolute path (default: as is)."""
        return config_json

    def absolute(self, config: Any) -> Any:
        """A config given by a caller, its paths made absolute from the working directory
        (default: as is)."""
        return config

    def read_trials(self, path: str | os.PathLike) -> dict[str, list[dict]]:
        """trials.csv as {follower: [row, ...]} with typed values."""
        return runs.read_csv_rows(Path(path), self.row_types)

    def finished(self, run_dir: Path, followers: Any) -> bool:
        """True if `run_dir` holds summary.json and every Follower's finished trial table."""
        return (run_dir / "summary.json").exists() and all(
            (run_dir / f"trials_{file_label(n)}.csv").exists() for n in followers
        )

    def prepare_run_dir(self, run_dir: str | os.PathLike, config: Any, fresh: bool) -> bool:
        """Creates or reopens a run folder; True if it already holds this config's finished run.

        A different config in an existing folder is refused, and so is `fresh` on a folder that
        is not a run of this experiment (`runs.fresh_delete`). The folder's config is read at
        this version's defaults, so a field added since, at its default, is no difference."""
        run_dir = Path(run_dir)
        config = self.absolute(config)
        return runs.prepare_run_dir(
            run_dir,
            self.name,
            self.stored(to_dict(config), run_dir),
            fresh,
            lambda data: self.check_config(data, run_dir / "config.json"),
            self.run_kind,
            lambda d: self.finished(d, config.followers),
            lambda data: self.stored(to_dict(from_dict(self.config_type, data)), run_dir),
        )

    # -- one Follower's run ---------------------------------------------------------------------

    def checkpoint_meta(self, config: Any, run_dir: str | os.PathLike) -> dict:
        """What a checkpoint must agree with to be resumed in this run; its config as the run
        folder's config.json stores it (`stored`: paths relative to the folder)."""
        config_json = self.stored(json_ready(to_dict(config)), Path(run_dir))
        return {"experiment": self.name, "n_trials": self.n_trials(config), "config": config_json}

    def _stored_config(self, run_dir: Path) -> Callable[[dict], dict]:
        """A checkpoint's config as this version stores it, for comparing: an older
        checkpoint's absolute paths become the relative ones `checkpoint_meta` writes."""
        return lambda config_json: self.stored(config_json, run_dir)

    def checkpoint_trials(self, run_dir: str | os.PathLike, name: str) -> int:
        """Trials Follower `name`'s checkpoint holds (0 if none or unreadable)."""
        return runs.checkpoint_trials(Path(run_dir), file_label(name))

    def load_checkpoint(self, run_dir: str | os.PathLike, name: str, config: Any):
        """(next trial, member) of a Follower's checkpoint; CheckpointError naming the file."""
        run_dir = Path(run_dir)
        path = runs.checkpoint_path(run_dir, file_label(name))
        member = self.member(config, name, run_dir)
        try:
            meta = self.checkpoint_meta(config, run_dir)
            next_trial, state = runs.load_checkpoint(
                path, name, meta, self.n_trials(config), self._stored_config(run_dir)
            )
            member.load_state_dict(state)
        except (ValueError, KeyError, TypeError, IndexError, AttributeError) as e:
            raise runs.damaged(path, name, e) from None
        return next_trial, member

    def run_follower(
        self,
        config: Any,
        name: str,
        run_dir: str | os.PathLike,
        progress: runs.Progress | None = None,
        stop_after: int | None = None,
        stop: Callable[[], int | bool | None] | None = None,
    ) -> None:
        """Runs one Follower's trials from its last checkpoint, checkpointing as it goes.

        `stop` is polled at every trial boundary; once it returns a true value (a signal
        number, or True for SIGINT) the Follower's state is checkpointed there and
        `RunInterrupted` raised. Holds the Follower's lock (`runlock`) while it runs.
        """
        run_dir = Path(run_dir)
        runs.run_member(
            self.member(config, name, run_dir),
            name,
            file_label(name),
            run_dir,
            self.n_trials(config),
            config.checkpoint_every,
            self.checkpoint_meta(config, run_dir),
            self.trial_columns,
            progress,
            stop_after,
            stop,
            unit=self.unit,
            stored_config=self._stored_config(run_dir),
        )

    def member_job(self, config_dict: dict, name: str, run_dir: str, report, stop) -> None:
        """One Follower's run, as `parallel.run_members` starts it (here or in a worker)."""
        config = from_dict(self.config_type, config_dict)
        self.run_follower(config, name, run_dir, report, stop=stop)

    # -- the whole run --------------------------------------------------------------------------

    def run(
        self,
        config: Any,
        out: str | os.PathLike,
        workers: int | None = None,
        fresh: bool = False,
        figures: bool = True,
        quiet: bool = False,
    ) -> dict:
        """Runs the experiment into `out` (resuming what is there) and returns the summary.

        Holds the run folder's lock throughout: a second process on the same folder is refused
        (`RunLockedError`). SIGINT/SIGTERM stop every Follower at its next trial boundary after
        a checkpoint and raise `RunInterrupted`; calling again resumes to the same files.
        """
        if not isinstance(config, self.config_type):
            raise TypeError(
                f"config must be an {self.config_type.__name__}, got {type(config).__name__}"
            )
        if workers is not None:
            check_range(f"run_{self.name}", "workers", workers, 1, None, integer=True)
        self.check_before_run(config)
        run_dir = Path(out)
        runs.ensure_writable(run_dir)
        with run_lock(run_dir).acquire():
            names = list(config.followers)
            # Workers of an earlier, killed run may still hold a Follower: they stop at their
            # next trial boundary, so wait for them before touching anything.
            for name in names:
                lock = follower_lock(run_dir, file_label(name))
                lock.acquire(wait=runs.FOLLOWER_LOCK_WAIT).release()
            finished = self.prepare_run_dir(run_dir, config, fresh)
            remove_stale_temporaries(run_dir)  # safe: no one else writes here now
            self.before_members(config, run_dir, workers, quiet)
            if not finished:
                workers = max(1, min(workers or os.cpu_count() or 1, len(names)))
                progress = None if quiet else Progress(names)
                with StopRequest(announce=not quiet, unit=self.unit).installed() as stop:
                    run_members(
                        self.member_job,
                        to_dict(config),
                        names,
                        run_dir,
                        self.n_trials(config),
                        workers,
                        progress.update if progress else None,
                        stop,
                        lambda signum, saved: self.interrupted(run_dir, config, signum, saved),
                    )
            return self.finish(run_dir, config, figures)

    def interrupted(
        self, run_dir: Path, config: Any, signum: int, saved: dict[str, tuple[int, int]]
    ) -> RunInterrupted:
        """The RunInterrupted that names each Follower's saved trials and how to resume."""
        total = self.n_trials(config)
        parts = []
        for name in config.followers:
            done, _ = saved.get(name, (self.checkpoint_trials(run_dir, name), total))
            state = "finished" if done == total else f"{done}/{total} {self.unit}s saved"
            parts.append(f"{name} {state}")
        return RunInterrupted(
            f"stopped by {runs.signal_name(signum)}: {', '.join(parts)}. Run the same command "
            f"on {run_dir} again to resume from there (--fresh starts over)",
            signum,
            saved,
        )

    def finish(self, run_dir: str | os.PathLike, config: Any, figures: bool = True) -> dict:
        """Writes trials.csv, summary.json and the figures from the per-Follower files."""
        run_dir = Path(run_dir)
        with run_lock(run_dir).acquire():
            labels = {n: file_label(n) for n in config.followers}
            unfinished = [
                n for n, lb in labels.items() if not (run_dir / f"trials_{lb}.csv").exists()
            ]
            if unfinished:
                total = self.n_trials(config)
                states = ", ".join(
                    f"{n} {self.checkpoint_trials(run_dir, n)}/{total}" for n in unfinished
                )
                raise ValueError(
                    f"{run_dir}: the run is not finished ({self.unit}s saved: {states}); run "
                    f"`ssrl {self.name}` with the same options and --out again to resume it"
                )
            runs.write_trials_csv(run_dir, labels.values(), self.trial_columns)
            steps = {n: self.read_steps(run_dir, lb) for n, lb in labels.items()}
            rows = self.read_trials(run_dir / "trials.csv")
            summary = self.summarize(run_dir, config, rows, steps)
            stamp(summary, run_dir, paths=self.summary_paths, run_folder=True)
            atomic_write_json(run_dir / "summary.json", summary)
            if figures:
                self.figures(run_dir, config, rows, steps, summary)
            return summary
