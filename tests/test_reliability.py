"""Runs that survive (issue 6): kills, Ctrl-C, a second writer, bad input, damaged files,
physics faults and a full disk.

The tests run as root here, where chmod does not stop writes: an unwritable run folder is made
by putting it under a regular file, or by a monkeypatched write that fails.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
from same_run import assert_same_run

from ssrl.cli import main
from ssrl.config import ConfigError, FollowerConfig, from_dict
from ssrl.engine import runs
from ssrl.engine.records import read_steps
from ssrl.engine.rollout import run_trial
from ssrl.engine.runlock import RunLockedError, follower_lock, run_lock
from ssrl.experiments import exp1
from ssrl.experiments.exp1 import (
    CheckpointError,
    Exp1Config,
    RunInterrupted,
    load_config,
    run_exp1,
)
from ssrl.followers.modular import FORMAT_VERSION, load_follower, make_follower, save_follower
from ssrl.leader import PDLeader
from ssrl.storage import WriteError, atomic_savez, load_npz

# The run the kill and Ctrl-C tests interrupt, as CLI options and as the config they give.
CLI_ARGS = ["--trials-per-phase", "4", "--schedule", "1,2", "--checkpoint-every", "2"]
CONFIG = Exp1Config(schedule=("up", "upper_right"), trials_per_phase=4, checkpoint_every=2)
# The SIGKILL test's run: long enough (about 3.5 s of trials here) that three kills land before
# it ends even on a machine twice as fast; the 10 ms physics made CONFIG too short for that.
KILL_ARGS = ["--trials-per-phase", "16", "--schedule", "1,2", "--checkpoint-every", "2"]
KILL_CONFIG = dataclasses.replace(CONFIG, trials_per_phase=16)
# A one-Follower run for the tests that only need some checkpoint.
TINY = Exp1Config(
    schedule=("up", "right"), trials_per_phase=3, checkpoint_every=2, followers=("ssrl",)
)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """CONFIG run once, uninterrupted: what every interrupted run must end up equal to."""
    out = tmp_path_factory.mktemp("reference")
    run_exp1(CONFIG, out, workers=1, quiet=True, figures=False)
    return out


@pytest.fixture(scope="module")
def kill_reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("kill-reference")
    run_exp1(KILL_CONFIG, out, workers=1, quiet=True, figures=False)
    return out


@pytest.fixture(scope="module")
def tiny_reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tiny")
    run_exp1(TINY, out, workers=1, quiet=True, figures=False)
    return out


def assert_same_results(run: Path, ref: Path) -> None:
    assert_same_run(run, ref, step_records=False)


def _as_from_a_terminal() -> None:
    # A job a non-interactive shell starts in the background (`cmd &`, as a CI runner may
    # start us) inherits SIGINT ignored, and the CLI rightly leaves an ignored SIGINT alone.
    # The run under test is what a user starts in a terminal, where Ctrl-C is delivered.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_cli(
    out: Path, *extra: str, new_session: bool = False, args: list[str] = CLI_ARGS
) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "ssrl.cli", "exp1", *args, *extra, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=new_session,
        preexec_fn=_as_from_a_terminal,
    )


def checkpoint_stamps(out: Path) -> dict[str, tuple[int, int]]:
    stamps = {}
    for p in out.glob("checkpoint_*.npz"):
        try:
            st = p.stat()
        except FileNotFoundError:
            continue
        stamps[p.name] = (st.st_mtime_ns, st.st_size)
    return stamps


def wait_for_new_checkpoint(proc: subprocess.Popen, out: Path, timeout: float = 120) -> bool:
    """Waits until a checkpoint is (re)written; False if the process ended first."""
    before = checkpoint_stamps(out)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        now = checkpoint_stamps(out)
        if any(before.get(k) != v for k, v in now.items()):
            return True
        time.sleep(0.02)
    raise AssertionError("no checkpoint written in time")


def live_processes_in_group(pgid: int, timeout: float = 10.0) -> list[int]:
    """Processes of a process group that are still running (zombies awaiting a reaper are
    done), after waiting up to `timeout` for them to finish."""
    proc = Path("/proc")
    if not proc.is_dir():
        return []
    deadline = time.monotonic() + timeout
    while True:
        live = []
        for d in proc.iterdir():
            try:
                stat = (d / "stat").read_text()
            except (OSError, ValueError):
                continue
            fields = stat.rsplit(")", 1)[-1].split()
            if int(fields[2]) == pgid and fields[0] != "Z":
                live.append(int(d.name))
        if not live or time.monotonic() > deadline:
            return live
        time.sleep(0.1)


# -- resumable runs -------------------------------------------------------------------------


def test_sigkill_at_random_points_then_resume_equals_uninterrupted(kill_reference, tmp_path):
    rng = random.Random(6)
    out = tmp_path / "run"
    kills = 0
    for round_ in range(3):
        proc = start_cli(out, "--workers", "1", args=KILL_ARGS)
        if round_ == 0:
            time.sleep(rng.uniform(0.2, 1.5))  # anywhere, start-up included
        elif not wait_for_new_checkpoint(proc, out):
            break
        else:
            # A checkpoint comes every ~50 ms, so this lands mid-trial, mid-write, between
            # Followers, ...
            time.sleep(rng.uniform(0.0, 0.3))
        if proc.poll() is None:
            proc.kill()
            kills += 1
        proc.communicate()
    assert kills >= 2, "the run finished before it could be killed: make it longer"
    # Resumed in this process, to skip the figures a CLI run draws; the state it resumes from
    # is whatever the kills left.
    run_exp1(KILL_CONFIG, out, workers=1, quiet=True, figures=False)
    assert_same_results(out, kill_reference)


def test_sigint_stops_after_a_checkpoint_with_exit_130(tmp_path):
    out = tmp_path / "run"
    proc = start_cli(out, "--workers", "1", "--fresh")
    assert wait_for_new_checkpoint(proc, out)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "stopped by SIGINT (Ctrl-C)" in err and "trials saved" in err
    resume = [line for line in err.splitlines() if line.startswith("to resume: ")]
    assert resume and "--fresh" not in resume[0] and str(out) in resume[0]
    # The checkpoint is at the trial boundary the stop happened on, not the last scheduled one
    # (resuming from it is checked with the parallel run below).
    saved = exp1.EXP1.checkpoint_trials(out, "ssrl")
    assert f"ssrl {saved}/8 trials saved" in err or "ssrl finished" in err
    assert not list(out.glob(".*.tmp"))


def test_ctrl_c_to_the_process_group_stops_parallel_workers_cleanly(reference, tmp_path):
    # A terminal's Ctrl-C reaches the parent and its pool workers alike.
    out = tmp_path / "run"
    proc = start_cli(out, "--workers", "2", new_session=True)
    assert wait_for_new_checkpoint(proc, out)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "stopped by SIGINT" in err and "Traceback" not in err
    assert live_processes_in_group(proc.pid) == []  # no worker left behind
    # Every Follower's lock is free again, and the run resumes to the uninterrupted result.
    for name in CONFIG.followers:
        follower_lock(out, name).acquire().release()
    run_exp1(CONFIG, out, workers=1, quiet=True, figures=False)
    assert_same_results(out, reference)


def test_sigkill_of_a_parallel_run_leaves_no_worker_behind(reference, tmp_path):
    # The pool's workers outlive a SIGKILLed parent: they must stop at their next trial
    # boundary (checkpointing) and exit, not go on writing beside the resumed run.
    out = tmp_path / "run"
    proc = start_cli(out, "--workers", "2", new_session=True)
    assert wait_for_new_checkpoint(proc, out)
    proc.kill()
    proc.communicate()
    assert live_processes_in_group(proc.pid) == []
    run_exp1(CONFIG, out, workers=1, quiet=True, figures=False)
    assert_same_results(out, reference)


def test_stop_request_checkpoints_at_the_trial_boundary(tiny_reference, tmp_path):
    exp1.EXP1.prepare_run_dir(tmp_path, TINY, fresh=False)
    calls = []

    def stop():
        calls.append(1)
        return signal.SIGTERM if len(calls) == 4 else None  # before trial 3 (not a multiple of 2)

    with pytest.raises(RunInterrupted, match="SIGTERM after trial 3/6") as e:
        exp1.EXP1.run_follower(TINY, "ssrl", tmp_path, stop=stop)
    assert e.value.signum == signal.SIGTERM and e.value.saved == {"ssrl": (3, 6)}
    assert isinstance(e.value, KeyboardInterrupt)
    assert exp1.EXP1.checkpoint_trials(tmp_path, "ssrl") == 3
    run_exp1(TINY, tmp_path, workers=1, quiet=True, figures=False)
    assert_same_results(tmp_path, tiny_reference)


def test_summarize_refuses_an_unfinished_run(tmp_path):
    exp1.EXP1.prepare_run_dir(tmp_path, TINY, fresh=False)
    exp1.EXP1.run_follower(TINY, "ssrl", tmp_path, stop_after=2)
    with pytest.raises(ValueError, match=r"not finished \(trials saved: ssrl 2/6\)"):
        exp1.finish_exp1(tmp_path, TINY)


def test_stale_temporary_files_are_removed_on_start(tmp_path):
    exp1.EXP1.prepare_run_dir(tmp_path, TINY, fresh=False)
    stale = tmp_path / ".checkpoint_ssrl.npz.x1y2.tmp"
    stale.write_bytes(b"half a checkpoint")
    run_exp1(TINY, tmp_path, workers=1, quiet=True, figures=False)
    assert not stale.exists()


# -- one writer per run folder ------------------------------------------------------------

_HOLD = """
import sys, time
from ssrl.engine.runlock import follower_lock, run_lock
lock = run_lock(sys.argv[1]) if sys.argv[2] == "run" else follower_lock(sys.argv[1], sys.argv[2])
lock.acquire()
print("locked", flush=True)
time.sleep(120)
"""


def hold_lock(run_dir: Path, which: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(run_dir), which], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_writer_is_refused_and_a_dead_one_leaves_no_lock(tmp_path, capsys):
    holder = hold_lock(tmp_path, "run")
    try:
        with pytest.raises(RunLockedError, match=rf"in use by process {holder.pid} on "):
            run_exp1(TINY, tmp_path, workers=1, quiet=True)
        assert main(["exp1", "--followers", "ssrl", "--out", str(tmp_path)]) == 1
        assert f"in use by process {holder.pid}" in capsys.readouterr().err
        with pytest.raises(RunLockedError):
            run_lock(tmp_path).acquire()
    finally:
        holder.kill()  # SIGKILL: no chance to clean up
        holder.wait()
    run_lock(tmp_path).acquire().release()  # the OS dropped it with the process
    assert not (tmp_path / "config.json").exists()  # the refused runs wrote nothing


def test_a_follower_still_held_by_an_orphan_worker_is_waited_for_then_refused(
    tmp_path, monkeypatch
):
    monkeypatch.setattr(runs, "FOLLOWER_LOCK_WAIT", 0.3)
    holder = hold_lock(tmp_path, "ssrl")
    try:
        with pytest.raises(RunLockedError, match=rf"follower 'ssrl' .* process {holder.pid}"):
            run_exp1(TINY, tmp_path, workers=1, quiet=True)
        with pytest.raises(RunLockedError, match="follower 'ssrl'"):
            exp1.EXP1.run_follower(TINY, "ssrl", tmp_path)
    finally:
        holder.kill()
        holder.wait()
    assert not (tmp_path / "config.json").exists()


def test_locks_are_reentrant_in_a_thread_and_exclusive_across_threads(tmp_path):
    lock = run_lock(tmp_path).acquire()
    try:
        run_lock(tmp_path).acquire().release()  # finish_exp1 inside run_exp1
        errors = []

        def other():
            try:
                run_lock(tmp_path).acquire()
            except RunLockedError as e:
                errors.append(str(e))

        t = threading.Thread(target=other)
        t.start()
        t.join()
        assert errors and "another thread" in errors[0]
    finally:
        lock.release()
    run_lock(tmp_path).acquire().release()


# -- config validation --------------------------------------------------------------------

# Every field: bad values, each refused with a message naming the field and the value (or what
# is wrong); range errors also give the allowed range.
FOLLOWER_BAD = {
    "sigma": [0.0, -1.0, math.nan, "0.05"],
    "delta_l": [0.0, -0.01, 0.03],  # 0.03 = delta_u: delta_l must stay below it
    "delta_u": [-1.0, 0.012, math.inf],
    "decay": [0.0, 1.5, -0.1],
    "max_predictors": [0, 65, 2.5, True],
    "promote_steps": [0, -3],
    "ridge": [0.0, -1e-3],
    "q_lr": [0.0, -0.1, 1.1],
    "gamma": [1.0, -0.1],
    "beta": [-1.0, math.inf],
    "q_init": [math.nan, None],
    "kappa": [0.0, -0.1],
    "rho_max": [0.0, -8.0],
    "n_rho": [0, 1001],
    "n_alpha": [1, 8.0],
    "switch_lr": [0.0, -0.5, 2.0],
    "switch_beta": [-20.0],
    "switch_init": [math.inf, "1"],
}
EXP1_BAD = {
    "schedule": ["1,4", "left", "", 5],
    "trials_per_phase": [0, -1, 1.5],
    "seed": [-1, 2**32, "0"],
    "followers": [(), ("ssrl", "ssrl"), ("mm rl",), "ssrl", (1,)],
    "time_limit": [0.0, -16.0, math.nan],
    "checkpoint_every": [0, 2.0],
    "follower": ["fast", {"sigma": 1.0}],
    "switch_every": [(0,), 3, (1.5,)],
    "trials_per_k": [0],
    "mid_trial_trials": [-1],
    "mid_trial_steps": [(0, 10), (50, 20), (1, 2, 3), 20],
    "task_kwargs": ["release_after=2", {"gravity": 1.0}, {"authority": 1.5}, {"leader_delay": -1}],
}


def _cases(table):
    return [(f, v) for f, values in table.items() for v in values]


def test_every_config_field_has_bad_input_cases():
    assert set(FOLLOWER_BAD) == {f.name for f in dataclasses.fields(FollowerConfig)}
    assert set(EXP1_BAD) == {f.name for f in dataclasses.fields(Exp1Config)}


def _assert_names(e: ConfigError, owner: str, field: str, value) -> None:
    msg = str(e)
    assert f"{owner}.{field}" in msg or field == "schedule", msg
    if isinstance(value, int | float) and not isinstance(value, bool):
        assert repr(value) in msg, msg
        if "outside" in msg:
            assert "allowed range" in msg


@pytest.mark.parametrize(("field", "value"), _cases(FOLLOWER_BAD))
def test_follower_config_refuses_bad_values(field, value):
    with pytest.raises(ConfigError) as e:
        FollowerConfig(**{field: value})
    _assert_names(e.value, "FollowerConfig", field, value)
    # The same from a file's mapping (from_dict converts ints to floats first).
    with pytest.raises(ConfigError):
        from_dict(FollowerConfig, {field: value})


@pytest.mark.parametrize(("field", "value"), _cases(EXP1_BAD))
def test_exp1_config_refuses_bad_values(field, value):
    with pytest.raises(ConfigError) as e:
        Exp1Config(**{field: value})
    _assert_names(e.value, "Exp1Config", field, value)


def test_exp1_config_range_messages():
    with pytest.raises(ConfigError, match=r"Exp1Config.seed = -1 is outside .* \[0, 4294967295\]"):
        Exp1Config(seed=-1)
    with pytest.raises(ConfigError, match=r"delta_l = 0.03 must be < delta_u = 0.03"):
        FollowerConfig(delta_l=0.03)
    with pytest.raises(ConfigError, match=r"sigma must be a number in \(0, inf\), got '0.05'"):
        FollowerConfig(sigma="0.05")
    with pytest.raises(ConfigError, match=r"mid_trial_steps = 500 is outside .* \[20, 159\]"):
        Exp1Config(mid_trial_trials=1, mid_trial_steps=(20, 500))
    # The mid-trial switch range is checked against the trial length only when it is used.
    assert Exp1Config(time_limit=2.0).time_limit == 2.0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--schedule", "1,left"], "unknown goal 'left'"),
        (["--schedule", "1,4"], "unknown goal '4'"),
        (["--trials-per-phase", "0"], "--trials-per-phase = 0 is outside"),
        (["--checkpoint-every", "0"], "--checkpoint-every = 0 is outside"),
        (["--seed", "-1"], "--seed = -1 is outside"),
        (["--followers", ""], "argument --followers: empty list ''"),
        (["--followers", "ssrl,mm rl"], "--followers: unknown follower 'mm rl'"),
        (["--switch-every", "0"], "--switch-every = 0 is outside"),
        (["--switch-every", "a"], "argument --switch-every: bad item 'a' in 'a'"),
        (["--workers", "0"], "argument --workers: expected an integer >= 1, got 0"),
    ],
)
def test_cli_reports_each_bad_option(argv, message, tmp_path, capsys):
    assert main(["exp1", *argv, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "run" / "config.json").exists()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ({"sigma": 0.0}, "FollowerConfig.sigma = 0.0 is outside the allowed range (0, inf)"),
        (
            {"delta_l": 0.05, "delta_u": 0.03},
            "delta_l = 0.05 must be < delta_u = 0.03",
        ),
        ({"q_lr": -0.1}, "FollowerConfig.q_lr = -0.1 is outside"),
        ({"sigmaa": 0.05}, "unknown key(s) ['sigmaa'] for FollowerConfig"),
        ([0.05], "FollowerConfig expects a mapping, got list"),
        ("{not json", "not valid JSON"),
    ],
)
@pytest.mark.parametrize("command", [["exp1"], ["sweep", "exp1", "--seeds", "0"]])
def test_cli_follower_config_file_errors_name_the_file(content, message, command, tmp_path, capsys):
    path = tmp_path / "follower.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    argv = [*command, "--follower-config", str(path), "--out", str(tmp_path / "run")]
    assert main(argv) == 2
    assert not (tmp_path / "run").exists()
    err = capsys.readouterr().err
    assert str(path) in err and message in err, err


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["config"].update(trials=3), r"unknown key\(s\) \['trials'\] for Exp1Config"),
        (lambda d: d["config"]["follower"].update(sigma=-1.0), r"FollowerConfig.sigma = -1.0"),
        (lambda d: d["config"].update(schedule=["up", "left"]), "unknown goal 'left'"),
        (lambda d: d.update(format_version=99), "run folder format version 99; .* version 2"),
        (lambda d: d.update(experiment="exp2"), "holds a 'exp2' run, not exp1"),
        (lambda d: d.pop("config"), "no 'config' entry"),
    ],
)
def test_a_tampered_run_config_is_refused_on_resume_and_on_load(edit, message, tmp_path):
    exp1.EXP1.prepare_run_dir(tmp_path, TINY, fresh=False)
    path = tmp_path / "config.json"
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=message) as e:
        run_exp1(TINY, tmp_path, workers=1, quiet=True)
    assert str(path) in str(e.value)
    with pytest.raises(ValueError, match=message):
        load_config(tmp_path)


def test_run_config_json_has_a_format_version(tmp_path):
    exp1.EXP1.prepare_run_dir(tmp_path, TINY, fresh=False)
    data = json.loads((tmp_path / "config.json").read_text())
    assert data["format_version"] == exp1.RUN_FORMAT_VERSION and data["experiment"] == "exp1"
    assert load_config(tmp_path) == TINY
    del data["format_version"]  # a folder from before versions: the same layout, version 1
    (tmp_path / "config.json").write_text(json.dumps(data))
    assert load_config(tmp_path) == TINY


# -- damaged saved files ------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """A run folder with ssrl's checkpoint at trial 2 of TINY."""
    out = tmp_path_factory.mktemp("ckpt")
    exp1.EXP1.prepare_run_dir(out, TINY, fresh=False)
    exp1.EXP1.run_follower(TINY, "ssrl", out, stop_after=2)
    return out


def _copy_run(src: Path, dst: Path) -> Path:
    for name in ("config.json", "checkpoint_ssrl.npz"):
        (dst / name).write_bytes((src / name).read_bytes())
    shutil.copytree(src / "steps_ssrl", dst / "steps_ssrl")
    return dst / "checkpoint_ssrl.npz"


def _chunk(checkpoint: Path) -> Path:
    (chunk,) = (checkpoint.parent / "steps_ssrl").glob("chunk-*.npz")
    return chunk


def _rewrite(path: Path, change) -> None:
    d = load_npz(path)
    change(d)
    atomic_savez(path, d)


def _set_header(d, **changes):
    meta = json.loads(str(d["checkpoint"]))
    meta.update(changes)
    d["checkpoint"] = np.array(json.dumps(meta))


def _wrong_q_shape(d):
    # n_states changed with it, so the table is self-consistent; only the run's config says no.
    d["follower.q0.values"] = np.zeros((50, d["follower.q0.values"].shape[1]))
    d["follower.q0.n_states"] = np.array(50)


CHECKPOINT_DAMAGE = {
    "truncated": (lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]), "truncated"),
    "empty": (lambda p: p.write_bytes(b""), "truncated or corrupted"),
    "corrupted": (
        lambda p: p.write_bytes(p.read_bytes()[:600] + b"\xff" * 64 + p.read_bytes()[664:]),
        "truncated or corrupted",
    ),
    "not an npz": (lambda p: p.write_text("hello"), "truncated or corrupted"),
    "wrong version": (
        lambda p: _rewrite(p, lambda d: _set_header(d, format_version=99)),
        "checkpoint format version 99; this version of ssrl reads version 2",
    ),
    "another follower": (
        lambda p: _rewrite(p, lambda d: _set_header(d, follower="single")),
        "belongs to follower 'single'",
    ),
    "another run": (
        lambda p: _rewrite(p, lambda d: _set_header(d, config={"seed": 3})),
        "another config",
    ),
    "wrong Q shape": (
        lambda p: _rewrite(p, _wrong_q_shape),
        r"Q-table 'q0.values' has shape \(50, 10\), expected \(80, 10\)",
    ),
    "wrong Q size, same n_states": (
        lambda p: _rewrite(p, lambda d: d.update({"follower.q0.values": np.zeros((80, 3))})),
        r"Q-table 'q0.values' has shape \(80, 3\)",
    ),
    "missing step records": (
        lambda p: _chunk(p).unlink(),
        "the step records hold 0 trials but the checkpoint 2",
    ),
    "missing rows": (
        lambda p: _rewrite(_chunk(p), lambda d: d.update(rows=np.array("[]"))),
        "holds 0 rows for trials 0..1",
    ),
    "bad step log": (
        lambda p: _rewrite(_chunk(p), lambda d: d.update({"step.action": np.zeros((3, 2))})),
        "per-step array 'action' has 3 rows, expected",
    ),
    "old layout": (
        lambda p: _rewrite(p, lambda d: _set_header(d, format_version=1)),
        "checkpoint format version 1 .step records inside the checkpoint",
    ),
    "follower version": (
        lambda p: _rewrite(
            p,
            lambda d: d.update(
                {
                    "follower.meta": np.array(
                        str(d["follower.meta"]).replace(
                            '"format_version": 1', '"format_version": 7'
                        )
                    )
                }
            ),
        ),
        "follower format version 7",
    ),
}


@pytest.mark.parametrize("damage", list(CHECKPOINT_DAMAGE))
def test_a_damaged_checkpoint_is_refused_naming_the_file(damage, tiny_checkpoint, tmp_path):
    path = _copy_run(tiny_checkpoint, tmp_path)
    spoil, message = CHECKPOINT_DAMAGE[damage]
    spoil(path)
    with pytest.raises(CheckpointError, match=message) as e:
        run_exp1(TINY, tmp_path, workers=1, quiet=True, figures=False)
    assert str(e.value).startswith(f"{path}: cannot resume from this checkpoint")
    assert "--fresh" in str(e.value)


def test_random_byte_damage_never_escapes_as_a_numpy_traceback(tiny_checkpoint, tmp_path):

    path = _copy_run(tiny_checkpoint, tmp_path)
    good = path.read_bytes()
    rng = random.Random(0)
    n_refused = 0
    for _ in range(40):
        data = bytearray(good)
        for _ in range(rng.choice([1, 4, 32])):
            data[rng.randrange(len(data))] = rng.randrange(256)
        if rng.random() < 0.3:
            data = data[: rng.randrange(len(data))]
        path.write_bytes(bytes(data))
        try:
            exp1.EXP1.load_checkpoint(tmp_path, "ssrl", TINY)
        except CheckpointError as e:
            assert str(e).startswith(str(path))
            n_refused += 1
    assert n_refused >= 30  # damage the zip CRCs do not see (e.g. in padding) may load


def test_checkpoints_carry_a_format_version(tiny_checkpoint):
    d = load_npz(tiny_checkpoint / "checkpoint_ssrl.npz")
    meta = json.loads(str(d["checkpoint"]))
    assert meta["format_version"] == exp1.CHECKPOINT_FORMAT_VERSION
    assert meta["follower"] == "ssrl" and meta["n_trials"] == 6
    assert all(v.dtype != object for v in d.values())


@pytest.fixture
def follower_file(tmp_path) -> Path:
    path = tmp_path / "follower_ssrl.npz"
    save_follower(make_follower("ssrl", {"up": (0.0, 7.0), "right": (7.0, 0.0)}), path)
    return path


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("truncated", "truncated or corrupted npz"),
        ("corrupted", "truncated or corrupted npz"),
        ("wrong version", f"follower format version 99, this code reads {FORMAT_VERSION}"),
        ("not a follower", "not a saved Follower"),
        ("wrong shape", "'q0.values' has shape \\(80, 3\\), expected \\(80, 10\\)"),
    ],
)
def test_a_damaged_follower_file_is_refused_naming_the_file(damage, message, follower_file):
    p = follower_file
    if damage == "truncated":
        p.write_bytes(p.read_bytes()[:500])
    elif damage == "corrupted":
        p.write_bytes(p.read_bytes()[:300] + b"\x00" * 200 + p.read_bytes()[500:])
    elif damage == "wrong version":
        _rewrite(
            p,
            lambda d: d.update(
                meta=np.array(str(d["meta"]).replace('"format_version": 1', '"format_version": 99'))
            ),
        )
    elif damage == "not a follower":
        atomic_savez(p, {"x": np.zeros(3)})
    elif damage == "wrong shape":
        _rewrite(p, lambda d: d.update({"q0.values": np.zeros((80, 3))}))
    with pytest.raises(ValueError, match=message) as e:
        load_follower(p)
    assert str(p) in str(e.value)


def test_saved_files_are_never_unpickled(tmp_path):
    path = tmp_path / "evil.npz"
    np.savez(path, x=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ValueError, match=f"{path}: holds pickled objects"):
        load_npz(path)
    with pytest.raises(TypeError, match="would need pickle"):
        atomic_savez(tmp_path / "x.npz", {"x": np.array([None], dtype=object)})


# -- physics faults -----------------------------------------------------------------------


class FaultyEnv:
    """A truck env that breaks at chosen (trial, step): a real blow-up, NaN, a MuJoCo error."""

    def __init__(self, env, faults: dict[int, tuple[int, str]]) -> None:
        self._env, self.faults = env, faults
        self.trial, self.step_i = -1, 0

    def __getattr__(self, name):
        return getattr(self._env, name)

    def reset(self):
        self.trial += 1
        self.step_i = 0
        if self.faults.get(self.trial) == (-1, "reset"):
            raise mujoco.FatalError("injected at reset")
        return self._env.reset()

    def step(self, action):
        step, kind = self.faults.get(self.trial, (None, None))
        if self.step_i == step:
            if kind == "blow-up":  # MuJoCo itself warns: dm_control raises PhysicsError
                self._env.physics.data.qvel[:] = 1e30
            elif kind == "fatal":
                raise mujoco.FatalError("injected")
            elif kind == "nan":  # no exception, just a NaN in what the sensors read
                ts = self._env.step(action)
                return ts._replace(observation={**ts.observation, "yaw_rate": np.array([np.nan])})
        self.step_i += 1
        return self._env.step(action)


FAULTS = {1: (5, "blow-up"), 2: (7, "nan"), 3: (0, "fatal"), 4: (-1, "reset")}


def test_a_physics_fault_ends_the_trial_as_unstable_and_the_run_goes_on(tmp_path, monkeypatch):
    make_env = exp1.make_env
    monkeypatch.setattr(exp1.run, "make_env", lambda c: FaultyEnv(make_env(c), FAULTS))
    config = Exp1Config(
        schedule=("up", "right"),
        trials_per_phase=3,
        checkpoint_every=2,
        followers=("ssrl", "oracle"),
    )
    summary = run_exp1(config, tmp_path, workers=1, quiet=True, figures=False)
    rows = exp1.read_trials(tmp_path / "trials.csv")
    for name in config.followers:
        assert summary["followers"][name]["unstable_trials"] == 4
        status = [(r["status"], r["steps"]) for r in rows[name]]
        assert status[1:5] == [("unstable", 5), ("unstable", 7), ("unstable", 0), ("unstable", 0)]
        assert status[0][0] != "unstable" and status[5][0] != "unstable" and status[5][1] > 0
        steps = read_steps(tmp_path, name)
        np.testing.assert_array_equal(
            np.diff(steps["step_offsets"]), [r["steps"] for r in rows[name]]
        )
        assert np.all(np.isfinite(steps["path"])) and np.all(np.isfinite(steps["posterior"]))


def test_run_trial_keeps_only_the_steps_before_the_fault():
    from ssrl.tasks import truck

    env = FaultyEnv(truck.load("push", task_kwargs={"random": 0}), {0: (12, "nan")})
    follower = make_follower("ssrl", env.task.goals)
    leader = PDLeader(env.task.goals, control_timestep=env.control_timestep())
    rec = run_trial(env, leader, follower, "up", record=True)
    assert (rec.status, rec.steps, rec.success) == ("unstable", 12, False)
    assert "non-finite yaw_rate" in rec.fault
    assert rec.path.shape == (13, 2) and rec.actions.shape == (12, 2) and len(rec.infos) == 12
    assert np.all(np.isfinite(rec.final_position))
    # The next trial runs normally on the same env.
    assert run_trial(env, leader, follower, "up").status != "unstable"


# -- unwritable folder, full disk ---------------------------------------------------------


def test_an_unwritable_run_folder_is_refused_at_start(tmp_path, capsys, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(ValueError, match=f"run folder {blocker / 'run'} is not writable"):
        run_exp1(TINY, blocker / "run", workers=1, quiet=True)
    assert main(["exp1", "--followers", "ssrl", "--out", str(blocker / "run")]) == 2
    assert f"is a file, not a folder ({blocker})" in capsys.readouterr().err
    # A folder that exists but refuses writes (root ignores chmod, so the write is patched).
    real = Path.write_text

    def refuse(self, *a, **k):
        if self.name.startswith(".write-test"):
            raise PermissionError(errno.EACCES, "Permission denied", str(self))
        return real(self, *a, **k)

    monkeypatch.setattr(Path, "write_text", refuse)
    with pytest.raises(ValueError, match="is not writable: Permission denied"):
        run_exp1(TINY, tmp_path / "ro", workers=1, quiet=True)


def test_a_full_disk_mid_run_keeps_the_last_checkpoint_and_says_so(
    tiny_reference, tmp_path, monkeypatch, capsys
):
    import ssrl.storage

    real_replace = os.replace
    good: dict[str, bytes] = {}

    def replace(src, dst):
        dst = Path(dst)
        if dst.name == "checkpoint_ssrl.npz" and dst.exists():
            good["bytes"] = dst.read_bytes()  # the checkpoint at trial 2
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(ssrl.storage.os, "replace", replace)
    with pytest.raises(WriteError) as e:
        run_exp1(TINY, tmp_path, workers=1, quiet=True, figures=False)
    msg = str(e.value)
    assert e.value.errno == errno.ENOSPC
    assert "checkpoint_ssrl.npz: No space left on device" in msg
    assert "last good checkpoint, trial 2, is intact" in msg and "run the same command" in msg
    assert (tmp_path / "checkpoint_ssrl.npz").read_bytes() == good["bytes"]
    assert not list(tmp_path.glob(".*.tmp"))
    # The CLI says the same, without a traceback, and exits 1.
    argv = ["exp1", "--schedule", "up,right", "--trials-per-phase", "3", "--checkpoint-every", "2"]
    assert main([*argv, "--followers", "ssrl", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "No space left on device" in err and "Traceback" not in err
    monkeypatch.setattr(ssrl.storage.os, "replace", real_replace)  # space freed
    run_exp1(TINY, tmp_path, workers=1, quiet=True, figures=False)
    assert_same_results(tmp_path, tiny_reference)
