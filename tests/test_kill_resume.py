"""Runs SIGKILLed again and again at points spread across them resume to the uninterrupted result.

For Experiment 1 and Experiment 2 (which starts --from a tiny Experiment 1 made here), a run of
at least 4 checkpoints per Follower is started from the command line, killed with SIGKILL as
soon as 10, 30, 50, 70 and 90 % of its trials (episodes) are on disk (read from its own step
records, never a fixed sleep), started again with the same command after each kill, and at last
let finish. Every kill must land mid-run, and trials.csv, summary.json and every step record
must equal an uninterrupted run's.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from same_run import assert_same_run

from ssrl.engine import records
from ssrl.experiments.exp1 import Exp1Config, run_exp1
from ssrl.experiments.exp2 import Exp2Config, run_exp2

FRACTIONS = (0.1, 0.3, 0.5, 0.7, 0.9)
EXP1_ARGS = ["--schedule", "1,2", "--trials-per-phase", "5", "--checkpoint-every", "2"]
EXP1 = Exp1Config(
    schedule=("up", "upper_right"),
    trials_per_phase=5,
    checkpoint_every=2,
    followers=("ssrl", "single"),
)
EXP2_ARGS = ["--episodes", "10", "--checkpoint-every", "2", "--followers", "single,ssrl"]


def _as_from_a_terminal() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def saved_trials(out: Path, labels) -> int:
    """Trials (episodes) of all Followers whose step records are on disk."""
    n = 0
    for label in labels:
        try:
            chunks = records.list_chunks(records.steps_folder(out, label))
        except (OSError, ValueError):
            continue  # a chunk being renamed into place
        n += chunks[-1][1] if chunks else 0
    return n


def kill_at_progress(argv: list[str], out: Path, labels, total: int) -> list[int]:
    """Starts `argv` again after each SIGKILL, at each fraction of `total`; returns what was
    saved at each kill. Then lets it finish."""
    landed = []
    for fraction in FRACTIONS:
        target = max(1, round(fraction * total))
        proc = subprocess.Popen(
            argv,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=_as_from_a_terminal,
        )
        deadline = time.monotonic() + 300
        while saved_trials(out, labels) < target:
            assert proc.poll() is None, f"the run ended before {target}/{total}: {proc.stderr}"
            assert time.monotonic() < deadline, "no progress"
            time.sleep(0.01)
        alive = proc.poll() is None
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        assert alive, f"the run had finished before the kill at {fraction:.0%}"
        assert not (out / "summary.json").exists(), "a kill landed after the run had finished"
        landed.append(saved_trials(out, labels))
    assert len(set(landed)) >= 4, f"the kills were not spread across the run: {landed}"
    assert landed[-1] < total
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return landed


@pytest.fixture(scope="module")
def exp1_reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("exp1ref")
    run_exp1(EXP1, out, workers=1, quiet=True)
    return out


@pytest.mark.slow  # five killed subprocess runs; CI runs -m slow
def test_exp1_killed_at_five_points_resumes_to_the_uninterrupted_run(exp1_reference, tmp_path):
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "ssrl.cli", "exp1", *EXP1_ARGS, "--followers", "ssrl,single"]
    argv += ["--workers", "1", "--out", str(out)]
    kill_at_progress(argv, out, EXP1.followers, EXP1.n_trials * len(EXP1.followers))
    assert_same_run(out, exp1_reference)


@pytest.mark.slow  # five killed subprocess runs; CI runs -m slow
def test_exp2_killed_at_five_points_resumes_to_the_uninterrupted_run(exp1_reference, tmp_path):
    config = Exp2Config(
        episodes=10,
        followers=("single", "ssrl"),
        from_dir=str(exp1_reference),
        checkpoint_every=2,
    )
    ref = tmp_path / "ref"
    run_exp2(config, ref, workers=1, quiet=True)
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "ssrl.cli", "exp2", *EXP2_ARGS, "--from", str(exp1_reference)]
    argv += ["--workers", "1", "--out", str(out)]
    kill_at_progress(argv, out, config.followers, config.episodes * len(config.followers))
    assert_same_run(out, ref)
