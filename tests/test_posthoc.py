"""Identifiability after the fact: a run made with the probe, its flags stripped (a run from
before the probe), replayed by `ssrl identifiability --replay`, gives the in-run numbers."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from ssrl.cli import main
from ssrl.engine import records
from ssrl.engine.runlock import RunLockedError
from ssrl.experiments.exp1 import Exp1Config, run_exp1
from ssrl.storage import atomic_savez, load_npz

CONFIG = dict(
    schedule=("up", "right"),
    trials_per_phase=3,
    checkpoint_every=4,
    switch_every=(1,),
    trials_per_k=6,
    mid_trial_trials=4,
    followers=("ssrl", "oracle"),
)


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    out = tmp_path_factory.mktemp("probed")
    run_exp1(Exp1Config(**CONFIG), out, workers=1, quiet=True, figures=False)
    return out


def _strip(run_dir):
    """The run as the code before the probe wrote it: no `identified` in any chunk."""
    for name in CONFIG["followers"]:
        for _, _, p in records.list_chunks(records.steps_folder(run_dir, name)):
            d = load_npz(p)
            del d["step.identified"]
            atomic_savez(p, d)
        assert "identified" not in records.read_steps(run_dir, name)


def _digests(run_dir):
    return {
        p.relative_to(run_dir).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(run_dir.rglob("*"))
        if p.is_file() and not p.name.startswith(".lock")
    }


@pytest.fixture
def old(made, tmp_path):
    run = tmp_path / "old"
    shutil.copytree(made, run)
    _strip(run)
    # Its summary as `ssrl summarize` gave it before the probe: no identifiability fields.
    assert main(["summarize", str(run)]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert all("identifiability_delay_median" not in e for e in summary["switching"])
    return run


def test_replayed_flags_and_summary_equal_the_in_run_ones(made, old):
    before = _digests(old)
    assert main(["identifiability", "--replay", str(old), "--no-figures"]) == 0
    summed = 0
    for name in CONFIG["followers"]:
        in_run = records.read_steps(made, name)
        side = records.load_identified(old, name, in_run["step_offsets"])
        assert side is not None and side.dtype == np.int8
        np.testing.assert_array_equal(side, in_run["identified"])
        summed += int(in_run["identified"].sum())
    assert summed > 0, "the small run must identify some switches for the test to mean anything"
    want = json.loads((made / "summary.json").read_text())
    got = json.loads((old / "summary.json").read_text())
    assert got == want  # every field, the identifiability ones included
    fields = [e["identifiability_delay_median"] for e in got["switching"]]
    assert any(v is not None for v in fields)
    # Only summary.json changed; the side files are new.
    after = _digests(old)
    changed = {k for k in before if before[k] != after.get(k)}
    assert changed == {"summary.json"}
    assert set(after) - set(before) == {f"identified_{n}.npz" for n in CONFIG["followers"]}
    # Run again: the side files are reused, nothing is replayed, the summary is the same.
    side_before = _digests(old)
    assert main(["identifiability", "--replay", str(old), "--no-figures"]) == 0
    assert _digests(old) == side_before


def test_a_locked_run_folder_is_refused_and_left_alone(old):
    from ssrl.studies.posthoc import identify_run

    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl, os, sys, time\n"
            f"fd = os.open({str(old / '.lock')!r}, os.O_RDWR | os.O_CREAT)\n"
            "fcntl.flock(fd, fcntl.LOCK_EX)\n"
            "print('held', flush=True)\n"
            "time.sleep(60)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        before = _digests(old)
        with pytest.raises(RunLockedError):
            identify_run(old, figures=False, log=None)
        assert _digests(old) == before
    finally:
        holder.kill()
        holder.wait()


def test_a_side_file_of_other_records_is_refused(old, made):
    st = records.read_steps(made, "ssrl")
    offsets = st["step_offsets"].copy()
    offsets[-1] += 1
    records.save_identified(old, "ssrl", np.zeros(int(offsets[-1]), np.int8), offsets)
    with pytest.raises(ValueError, match="do not belong"):
        records.load_identified(old, "ssrl", st["step_offsets"])


def test_an_unfinished_run_is_refused(old):
    from ssrl.studies.posthoc import identify_run

    (old / "trials_oracle.csv").unlink()
    with pytest.raises(ValueError, match="oracle has not finished"):
        identify_run(old, figures=False, log=None)
    assert not list(old.glob("identified_*.npz"))


def test_a_run_begun_before_the_probe_and_resumed_after_reads_without_flags(made, tmp_path):
    """A run whose early chunks lack `identified` (written by the code before the probe) and
    whose later ones have it (resumed after) reads as a run without flags, summarises, and
    --replay then gives it the in-run numbers."""
    run = tmp_path / "mixed"
    shutil.copytree(made, run)
    for name in CONFIG["followers"]:
        chunks = records.list_chunks(records.steps_folder(run, name))
        assert len(chunks) > 1
        d = load_npz(chunks[0][2])
        del d["step.identified"]
        atomic_savez(chunks[0][2], d)
        steps = records.read_steps(run, name)
        assert "identified" not in steps and "situation" in steps
    assert main(["summarize", str(run)]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert all("identifiability_delay_median" not in e for e in summary["switching"])
    assert main(["identifiability", "--replay", str(run), "--no-figures"]) == 0
    assert json.loads((run / "summary.json").read_text()) == json.loads(
        (made / "summary.json").read_text()
    )
