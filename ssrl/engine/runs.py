"""Run folders: create, lock, version, check the config, resume, start over safely.

Every experiment's run folder works the same way (README, "Reliability"):

* `prepare_run_dir` creates the folder (refusing one that cannot be written before any work),
  writes ``config.json`` with the experiment's name and a format version, and on a rerun checks
  that the folder holds the same experiment with the same config;
* ``--fresh`` (`fresh_delete`) deletes only the files that experiment writes, and only in a
  folder whose ``config.json`` says it is a run of that experiment; anything else is refused;
* `run_member` trains one Follower (a *member* of the run) trial by trial, appending its step
  records in chunks (`records`), checkpointing every ``checkpoint_every`` trials, resuming
  from the last checkpoint, and stopping at a trial boundary when asked (`RunInterrupted`).

Locks are `runlock`'s; the pool of worker processes and the stop requests are `parallel`'s.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import signal
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ssrl import __version__
from ssrl.engine import records
from ssrl.engine.runlock import follower_lock
from ssrl.provenance import add_commit
from ssrl.storage import (
    WriteError,
    atomic_savez,
    atomic_write_json,
    atomic_write_text,
    check_format_version,
    load_npz,
    read_json,
)

# config.json of a run folder: {"experiment", "format_version", "ssrl_version", "config"}.
# Version 2: step records in chunks (`records`), checkpoints without them. Version 1 folders
# (one steps_<follower>.npz each) are read, never resumed.
RUN_FORMAT_VERSION = 2
READABLE_RUN_VERSIONS = (1, 2)
CHECKPOINT_FORMAT_VERSION = 2
# A worker orphaned by a killed main process stops at its next trial boundary; a restarted run
# waits this long (s) for it to let go of its Follower before refusing.
FOLLOWER_LOCK_WAIT = 30.0


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed from: damaged, another version, another run."""


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by SIGINT/SIGTERM at a trial boundary, after saving its checkpoints.

    A KeyboardInterrupt, so that Ctrl-C still reads as one to callers; `signum` is the signal
    and `saved` maps each Follower to (trials saved, trials planned).
    """

    def __init__(
        self, message: str, signum: int = signal.SIGINT, saved: dict | None = None
    ) -> None:
        super().__init__(message)
        self.signum = int(signum)
        self.saved: dict[str, tuple[int, int]] = dict(saved or {})

    def __str__(self) -> str:
        return str(self.args[0])


def signal_name(signum: int) -> str:
    try:
        name = signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"
    return f"{name} (Ctrl-C)" if signum == signal.SIGINT else name


def json_ready(data: Any) -> Any:
    return json.loads(json.dumps(data))  # tuples -> lists, as read back


# -- the folder ------------------------------------------------------------------------------


def ensure_writable(run_dir: Path) -> None:
    """Creates the run folder; an error naming it if it cannot be created or written."""
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        # Named per process and thread, so that a refused second run never deletes the probe
        # of the run holding the folder; a probe left by a kill is a stale temporary (.tmp).
        probe = run_dir / f".write-test-{os.getpid()}-{threading.get_ident()}.tmp"
        probe.write_text("ok")
        probe.unlink(missing_ok=True)
    except OSError as e:
        raise ValueError(
            f"run folder {run_dir} is not writable: {e.strerror or e} "
            f"({type(e).__name__}); choose another --out"
        ) from None


def read_run_json(path: Path, experiment: str) -> dict:
    """A run folder's config.json, checked: a run of `experiment` in a format we read."""
    data = read_json(path)
    if not isinstance(data, dict) or "config" not in data:
        raise ValueError(f"{path}: not an ssrl run's config.json (no 'config' entry)")
    # Experiment 1 folders from before the field existed are exp1 runs.
    found = data.get("experiment", "exp1")
    if found != experiment:
        raise ValueError(f"{path}: holds a {found!r} run, not {experiment}")
    version = data.get("format_version", 1)  # before versions: the layout of version 1
    if isinstance(version, bool) or version not in READABLE_RUN_VERSIONS:
        check_format_version(path, version, RUN_FORMAT_VERSION, "run folder")
    return data


def prepare_run_dir(
    run_dir: Path,
    experiment: str,
    config_json: dict,
    fresh: bool,
    check_config: Callable[[dict], None],
    kind: RunKind,
    finished: Callable[[Path], bool] | None = None,
    normalize: Callable[[dict], dict] | None = None,
) -> bool:
    """Creates or reopens a run folder for `experiment`; True if it holds this config's run
    already finished (as `finished(run_dir)` tells). A different config in the folder is
    refused, and so is `fresh` on a folder that is not this experiment's run (`fresh_delete`).
    `normalize` maps the folder's config to this version's form before the comparison (a field
    added since, at its default, is then no difference)."""
    run_dir = Path(run_dir)
    ensure_writable(run_dir)
    existing = run_dir / "config.json"
    config_json = json_ready(config_json)
    commits: list[str] = []  # the code that stepped this run's trials, resumes included
    if fresh:
        fresh_delete(run_dir, kind)
    elif existing.exists():
        old = read_run_json(existing, experiment)
        check_config(old["config"])  # unknown keys and bad values, named
        if old.get("format_version", 1) != RUN_FORMAT_VERSION:
            raise ValueError(
                f"{existing}: a run folder of format version {old.get('format_version', 1)} "
                "(one step-record file per Follower), which this version of ssrl reads but "
                f"does not resume (it writes version {RUN_FORMAT_VERSION}); use another --out"
            )
        old_config = old.get("config")
        if normalize is not None and isinstance(old_config, dict):
            old_config = json_ready(normalize(old_config))
        if old_config != config_json:
            raise ValueError(
                f"{run_dir} holds a run with a different config; use --fresh to start over "
                "or another --out"
            )
        commits = old.get("commits") or []
    atomic_write_json(
        existing,
        {
            "experiment": experiment,
            "format_version": RUN_FORMAT_VERSION,
            "ssrl_version": __version__,
            "commits": add_commit(commits),
            "config": config_json,
        },
    )
    return bool(finished and finished(run_dir))


class RunKind:
    """What an experiment's run folder holds: the names of the files and folders it writes."""

    def __init__(
        self,
        experiment: str,
        files: Sequence[str],
        folders: Sequence[str] = (),
        subruns: Mapping[str, RunKind] | None = None,
    ) -> None:
        self.experiment = experiment
        self._files = [re.compile(p) for p in files]
        self._folders = [re.compile(p) for p in folders]
        # folder name pattern -> the kind of run such a folder holds (checked as its own run)
        self.subruns = [(re.compile(k), v) for k, v in (subruns or {}).items()]

    def owns_file(self, name: str) -> bool:
        return any(p.fullmatch(name) for p in self._files)

    def subrun(self, name: str) -> RunKind | None:
        return next((kind for p, kind in self.subruns if p.fullmatch(name)), None)

    def owns_folder(self, name: str) -> bool:
        return any(p.fullmatch(name) for p in self._folders)


_ALWAYS = re.compile(r"^\.lock(-.*)?$|^\..*\.tmp$")  # locks (kept) and stale temporaries


def fresh_delete(run_dir: Path, kind: RunKind) -> list[Path]:
    """Deletes what a run of `kind` wrote in `run_dir`, after checking that that is all it holds.

    Refused, deleting nothing, unless the folder is empty or its config.json says it is a run of
    the same experiment and every other entry is one that experiment writes. Lock files stay
    (deleting one another process holds would let two writers in).
    """
    plan: list[Path] = []
    _plan_fresh(Path(run_dir), kind, plan)
    for p in plan:
        if p.is_dir():
            for q in p.iterdir():
                q.unlink()
            p.rmdir()
        else:
            p.unlink(missing_ok=True)
    return plan


def _plan_fresh(run_dir: Path, kind: RunKind, plan: list[Path]) -> None:
    if not run_dir.exists():
        return
    entries = [p for p in run_dir.iterdir() if not _ALWAYS.match(p.name)]
    if not entries:
        return
    config = run_dir / "config.json"
    refuse = f"--fresh refused: {run_dir}"
    if not config.is_file():
        raise ValueError(
            f"{refuse} has no config.json, so it is not an {kind.experiment} run folder; it "
            f"holds {_listing(entries)}. Nothing was deleted; choose another --out"
        )
    try:
        data = read_json(config)
        found = data.get("experiment", "exp1") if isinstance(data, dict) else None
    except ValueError as e:
        raise ValueError(f"{refuse}: {e}. Nothing was deleted") from None
    if found != kind.experiment:
        raise ValueError(
            f"{refuse} holds {'a ' + repr(found) if found else 'no'} run (config.json), not "
            f"{kind.experiment}. Nothing was deleted; choose another --out"
        )
    foreign, mine = [], []
    for p in entries:
        if p.is_file() and not p.is_symlink() and kind.owns_file(p.name):
            mine.append(p)
        elif p.is_dir() and not p.is_symlink() and kind.subrun(p.name) is not None:
            _plan_fresh(p, kind.subrun(p.name), mine)
        elif p.is_dir() and not p.is_symlink() and kind.owns_folder(p.name):
            inside = [q for q in p.iterdir() if not (q.is_file() and _CHUNK_FILE.match(q.name))]
            if inside:
                foreign += inside
            else:
                mine.append(p)
        else:
            foreign.append(p)
    if foreign:
        raise ValueError(
            f"{refuse} holds files an {kind.experiment} run does not write: "
            f"{_listing(foreign)}. Nothing was deleted; move them away or choose another --out"
        )
    # The folders' chunks are deleted with the folder; config.json last, so that a --fresh
    # killed halfway is still recognised as this experiment's run.
    mine.sort(key=lambda p: p.name == "config.json")
    plan += mine


_CHUNK_FILE = re.compile(r"^chunk-\d{7}-\d{7}\.npz$|^\..*\.tmp$")


def _listing(paths: Iterable[Path], limit: int = 5) -> str:
    names = sorted(p.name + ("/" if p.is_dir() else "") for p in paths)
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


# -- trial tables ----------------------------------------------------------------------------


def rows_csv(rows: Iterable[Mapping], columns: Sequence[str], **fixed: Any) -> str:
    """Rows as CSV lines (no header), `fixed` columns filled in for every row."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    for r in rows:
        w.writerow({**fixed, **r})
    return buf.getvalue()


def read_csv_rows(path: Path, types: Mapping[str, Callable[[str], Any]]) -> dict[str, list[dict]]:
    """A trials.csv as {follower: [row, ...]}, each column converted by `types` (else str)."""
    out: dict[str, list[dict]] = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row = {k: types.get(k, str)(v) for k, v in r.items() if k != "follower"}
            out.setdefault(r["follower"], []).append(row)
    return out


def write_trials_csv(run_dir: Path, labels: Iterable[str], columns: Sequence[str]) -> None:
    """trials.csv from each finished Follower's trials_<label>.csv, in the given order."""
    header = ",".join(columns) + "\n"
    body = "".join((run_dir / f"trials_{lb}.csv").read_text() for lb in labels)
    atomic_write_text(run_dir / "trials.csv", header + body)


# -- one Follower's run ----------------------------------------------------------------------


class Member(Protocol):
    """One Follower's part of a run, as `run_member` drives it."""

    def state_dict(self) -> dict[str, np.ndarray] | None:
        """Everything to resume from; None if this member cannot be resumed (it restarts)."""

    def load_state_dict(self, state: Mapping[str, np.ndarray]) -> None: ...

    def run_trial(self, trial: int) -> tuple[dict, Mapping[str, np.ndarray]]:
        """Runs trial `trial`: its row (JSON-able) and its per-step arrays."""

    def finish(self, run_dir: Path, label: str) -> None:
        """Writes the member's end-of-run files (trained Follower, ...)."""


def checkpoint_path(run_dir: Path, label: str) -> Path:
    return run_dir / f"checkpoint_{label}.npz"


def checkpoint_trials(run_dir: Path, label: str) -> int:
    """Trials a Follower's checkpoint holds (0 if none or unreadable), reading only that."""
    try:
        with np.load(checkpoint_path(run_dir, label), allow_pickle=False) as z:
            return int(z["next_trial"])
    except Exception:
        return 0


_RESERVED = {"next_trial", "checkpoint"}  # a checkpoint's own keys beside the member's state


def save_checkpoint(
    path: Path, name: str, next_trial: int, state: Mapping[str, np.ndarray], meta: Mapping
) -> None:
    clash = set(state) & _RESERVED
    if clash:
        raise ValueError(f"member state keys {sorted(clash)} are reserved for the checkpoint")
    arrays = dict(state)
    arrays["next_trial"] = np.array(next_trial)
    header = {
        "format_version": CHECKPOINT_FORMAT_VERSION,
        "follower": name,
        "ssrl_version": __version__,
        **meta,
    }
    arrays["checkpoint"] = np.array(json.dumps(header))
    atomic_savez(path, arrays)


def load_checkpoint(
    path: Path,
    name: str,
    meta: Mapping,
    n_trials: int,
    stored_config: Callable[[dict], dict] | None = None,
) -> tuple[int, dict[str, np.ndarray]]:
    """(next trial, member state) of a checkpoint, checked against this run; ValueError else.
    `stored_config` maps the checkpoint's config to the form `meta` holds it in before they
    are compared (an older checkpoint's absolute paths to relative ones)."""
    d = load_npz(path)  # truncated or corrupted: a ValueError naming the file
    header = json.loads(str(d["checkpoint"]))
    if not isinstance(header, dict):
        raise ValueError("the header is not a JSON object")
    version = header.get("format_version")
    if version == 1:
        raise ValueError(
            "checkpoint format version 1 (step records inside the checkpoint, before chunked "
            f"records); this version of ssrl reads version {CHECKPOINT_FORMAT_VERSION} only"
        )
    check_format_version(path, version, CHECKPOINT_FORMAT_VERSION, "checkpoint")
    if header.get("follower") != name:
        raise ValueError(f"it belongs to follower {header.get('follower')!r}, not {name!r}")
    for key, value in meta.items():
        got = header.get(key)
        if key == "config" and stored_config is not None and isinstance(got, dict):
            got = stored_config(got)
        if got != value:
            what = "another config" if key == "config" else f"another {key}"
            raise ValueError(f"it was written by a run with {what}")
    next_trial = int(d["next_trial"])
    if not 0 <= next_trial <= n_trials:
        raise ValueError(f"next_trial = {next_trial} is outside [0, {n_trials}]")
    state = {k: v for k, v in d.items() if k not in _RESERVED}
    return next_trial, state


def damaged(path: Path, name: str, e: Exception) -> CheckpointError:
    what = str(e).removeprefix(f"{path}: ")
    if not isinstance(e, ValueError):
        what = f"{type(e).__name__}: {what}"
    return CheckpointError(
        f"{path}: cannot resume from this checkpoint: {what}. Delete it to train {name!r} "
        "again from trial 0, or start the whole run over with --fresh"
    )


Progress = Callable[[str, int, int, float], None]  # (follower, done, total, success rate)


def run_member(
    member: Member,
    name: str,
    label: str,
    run_dir: Path,
    n_trials: int,
    checkpoint_every: int,
    meta: Mapping,
    columns: Sequence[str],
    progress: Progress | None = None,
    stop_after: int | None = None,
    stop: Callable[[], int | bool | None] | None = None,
    unit: str = "trial",
    on_checkpoint: Callable[[int, float], None] | None = None,
    stored_config: Callable[[dict], dict] | None = None,
) -> None:
    """Runs one member's trials from its last checkpoint to the end, holding its lock.

    Every `checkpoint_every` trials (and after the last) the new trials' step records are
    written as one chunk, then the member's state as its checkpoint. `stop` is polled at every
    trial boundary; once it returns a true value (a signal number, or True for SIGINT) the
    member is checkpointed there and `RunInterrupted` raised. When all trials are done it
    writes ``trials_<label>.csv`` (the mark of a finished member) and `member.finish`.
    `on_checkpoint(done, seconds)` hears how long each checkpoint took to write;
    `stored_config` is `load_checkpoint`'s.
    """
    with follower_lock(run_dir, label).acquire(wait=FOLLOWER_LOCK_WAIT):
        ckpt = checkpoint_path(run_dir, label)
        folder = records.steps_folder(run_dir, label)
        start = 0
        try:
            if ckpt.exists():
                start, state = load_checkpoint(ckpt, name, meta, n_trials, stored_config)
                member.load_state_dict(state)
            writer = records.ChunkWriter(folder, start)
            rows = records.read_rows(run_dir, label, start, check=True)
            successes = [r["success"] for r in rows[-50:]]
        except (ValueError, KeyError, TypeError, IndexError, AttributeError) as e:
            # ValueError includes load_npz's (truncated, corrupted) and JSONDecodeError.
            raise damaged(ckpt, name, e) from None
        saved = start  # the trials the checkpoint on disk holds
        resumable = member.state_dict() is not None

        def checkpoint(done: int) -> None:
            nonlocal saved
            t0 = time.perf_counter()
            try:
                writer.flush()
                state = member.state_dict()
                if state is not None:  # else it restarts: its chunks are removed then
                    save_checkpoint(ckpt, name, done, state, meta)
            except WriteError as e:
                kept = f"{unit} {saved}" if saved else "none yet"
                raise WriteError(
                    e.errno,
                    f"{e} (follower {name!r}: its last good checkpoint, {kept}, is intact; "
                    "make room and run the same command again to resume)",
                ) from None
            if resumable:
                saved = done
            if on_checkpoint is not None:
                on_checkpoint(done, time.perf_counter() - t0)

        for trial in range(start, n_trials):
            signum = stop() if stop is not None else None
            if signum:
                if trial != saved:
                    checkpoint(trial)
                signum = signal.SIGINT if signum is True else signum
                raise RunInterrupted(
                    f"{name}: stopped by {signal_name(signum)} after {unit} {trial}/{n_trials}",
                    signum,
                    {name: (saved, n_trials)},
                )
            row, arrays = member.run_trial(trial)
            writer.add(row, arrays)
            successes.append(int(row["success"]))
            del successes[:-50]
            done = trial + 1
            if progress is not None:
                progress(name, done, n_trials, sum(successes) / len(successes))
            if done % checkpoint_every == 0 or done == n_trials:
                checkpoint(done)
            if stop_after is not None and done >= stop_after:
                return
        rows = records.read_rows(run_dir, label)
        member.finish(run_dir, label)
        atomic_write_text(run_dir / f"trials_{label}.csv", rows_csv(rows, columns, follower=name))
