"""The run engine under every experiment (issue 11): --fresh that deletes only what a run of the
same experiment wrote, Experiment 2 as safe as Experiment 1, chunked step records, the layers."""

from __future__ import annotations

import ast
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from same_run import assert_same_run

from ssrl.cli import main
from ssrl.config import FollowerConfig
from ssrl.engine import records, runs
from ssrl.engine.replay import RunData
from ssrl.engine.runlock import RunLockedError, run_lock
from ssrl.experiments import exp1, exp2, sweep
from ssrl.experiments.exp1 import EXP1, Exp1Config, run_exp1
from ssrl.experiments.exp2 import Exp2Config, run_exp2
from ssrl.followers.registry import build_follower
from ssrl.storage import atomic_savez, load_npz, read_json
from ssrl.tasks import checkpoints as cp

ROOT = Path(__file__).resolve().parents[1]
TINY1 = Exp1Config(
    schedule=("up", "right"), trials_per_phase=3, checkpoint_every=2, followers=("ssrl",)
)


def listing(folder: Path) -> dict[str, bytes]:
    """Every file under `folder` with its bytes (locks aside): to prove nothing changed."""
    return {
        str(p.relative_to(folder)): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not p.name.startswith(".lock")
    }


@pytest.fixture(scope="module")
def exp1_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("exp1")
    run_exp1(TINY1, out, workers=1, quiet=True, figures=False)
    return out


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """An Exp1 folder with untrained Followers saved: enough for Experiment 2's plumbing."""
    d = tmp_path_factory.mktemp("followers")
    for kind in ("ssrl", "single", "oracle"):
        f = build_follower(kind, dict(cp.MOVES), FollowerConfig(), 0)
        atomic_savez(d / f"follower_{kind}.npz", f.state_dict())
    return d


def tiny2(trained: Path, **changes) -> Exp2Config:
    kwargs = dict(
        episodes=5,
        followers=("single", "ssrl"),
        from_dir=str(trained),
        checkpoint_every=2,
        segment_time_limit=4.0,
    )
    kwargs.update(changes)
    return Exp2Config(**kwargs)


@pytest.fixture(scope="module")
def exp2_reference(trained, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("exp2ref")
    run_exp2(tiny2(trained), out, workers=1, quiet=True, figures=False)
    return out


# -- --fresh -----------------------------------------------------------------------------------


KINDS = {
    "exp1": (exp1.RUN_KIND, ["trials.csv", "checkpoint_ssrl.npz", "success.png"]),
    "exp2": (exp2.EXP2.run_kind, ["trials.csv", "planner_ssrl.npz", "trajectories.png"]),
    "sweep-exp1": (sweep.sweep_kind(sweep.EXPERIMENTS["exp1"]), ["sweep.json", "sweep.csv"]),
}


def fake_run(folder: Path, experiment: str | None, files) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    if experiment is not None:
        (folder / "config.json").write_text(json.dumps({"experiment": experiment, "config": {}}))
    for f in files:
        (folder / f).write_bytes(b"x")


@pytest.mark.parametrize("kind", list(KINDS))
def test_fresh_deletes_only_the_files_its_own_kind_of_run_writes(kind, tmp_path):
    run_kind, files = KINDS[kind]
    fake_run(tmp_path, kind, files)
    (tmp_path / ".lock").write_text("{}")
    (tmp_path / ".x.npz.abc.tmp").write_text("stale")
    chunks = tmp_path / "steps_ssrl"
    if kind != "sweep-exp1":
        chunks.mkdir()
        (chunks / "chunk-0000000-0000002.npz").write_bytes(b"x")
    runs.fresh_delete(tmp_path, run_kind)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".lock", ".x.npz.abc.tmp"]


@pytest.mark.parametrize("kind", list(KINDS))
def test_fresh_refuses_a_folder_without_config_json(kind, tmp_path):
    run_kind, files = KINDS[kind]
    fake_run(tmp_path, None, files)
    before = listing(tmp_path)
    with pytest.raises(ValueError, match="has no config.json") as e:
        runs.fresh_delete(tmp_path, run_kind)
    assert str(tmp_path) in str(e.value) and files[0] in str(e.value)
    assert "Nothing was deleted" in str(e.value)
    assert listing(tmp_path) == before


@pytest.mark.parametrize("kind", list(KINDS))
def test_fresh_refuses_another_experiments_run(kind, tmp_path):
    run_kind, files = KINDS[kind]
    other = {"exp1": "exp2", "exp2": "exp1", "sweep-exp1": "exp1"}[kind]
    fake_run(tmp_path, other, files)
    before = listing(tmp_path)
    with pytest.raises(ValueError, match=f"holds a '{other}' run") as e:
        runs.fresh_delete(tmp_path, run_kind)
    assert str(tmp_path) in str(e.value)
    assert listing(tmp_path) == before


@pytest.mark.parametrize("kind", list(KINDS))
def test_fresh_refuses_a_run_folder_holding_other_files(kind, tmp_path):
    run_kind, files = KINDS[kind]
    fake_run(tmp_path, kind, [*files, "my-notes.txt"])
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "keep.csv").write_text("mine")
    before = listing(tmp_path)
    with pytest.raises(ValueError, match="does not write: data/, my-notes.txt") as e:
        runs.fresh_delete(tmp_path, run_kind)
    assert str(tmp_path) in str(e.value)
    assert listing(tmp_path) == before


def test_fresh_checks_the_runs_inside_a_sweep_or_an_exp2_run(tmp_path):
    # A seed folder that is no exp1 run stops the sweep's --fresh before anything is deleted.
    fake_run(tmp_path, "sweep-exp1", ["sweep.json"])
    fake_run(tmp_path / "seed0", "exp1", ["trials.csv"])
    fake_run(tmp_path / "seed1", "exp1", ["trials.csv", "thesis.tex"])
    before = listing(tmp_path)
    with pytest.raises(ValueError, match=r"seed1 holds files .* thesis.tex"):
        runs.fresh_delete(tmp_path, KINDS["sweep-exp1"][0])
    assert listing(tmp_path) == before
    (tmp_path / "seed1" / "thesis.tex").unlink()
    runs.fresh_delete(tmp_path, KINDS["sweep-exp1"][0])
    assert listing(tmp_path) == {}
    fake_run(tmp_path / "e2", "exp2", ["trials.csv"])
    fake_run(tmp_path / "e2" / "exp1", "exp1", ["follower_ssrl.npz"])
    runs.fresh_delete(tmp_path / "e2", KINDS["exp2"][0])
    assert listing(tmp_path / "e2") == {}


def test_exp2_fresh_on_an_exp1_run_refuses_and_deletes_nothing(exp1_run, trained, capsys):
    before = listing(exp1_run)
    argv = ["exp2", "--from", str(trained), "--followers", "single", "--episodes", "1"]
    assert main([*argv, "--out", str(exp1_run), "--fresh"]) == 2
    err = capsys.readouterr().err
    assert f"--fresh refused: {exp1_run} holds a 'exp1' run" in err and "not exp2" in err
    assert listing(exp1_run) == before


def test_exp1_fresh_on_an_exp1_run_starts_over_and_on_a_foreign_folder_refuses(tmp_path, capsys):
    run_exp1(TINY1, tmp_path, workers=1, quiet=True, figures=False)
    ref = (tmp_path / "trials.csv").read_bytes()
    (tmp_path / "summary.json").write_text("{}")  # a run's own file, stale: --fresh rewrites it
    run_exp1(TINY1, tmp_path, workers=1, quiet=True, figures=False, fresh=True)
    assert (tmp_path / "trials.csv").read_bytes() == ref
    assert read_json(tmp_path / "summary.json")["followers"]
    (tmp_path / "README").write_text("my folder")
    before = listing(tmp_path)
    args = ["exp1", "--followers", "ssrl", "--trials-per-phase", "3", "--schedule", "up,right"]
    assert main([*args, "--checkpoint-every", "2", "--out", str(tmp_path), "--fresh"]) == 2
    assert "does not write: README" in capsys.readouterr().err
    assert listing(tmp_path) == before


def test_sweep_fresh_refuses_an_exp1_run(exp1_run, capsys):
    before = listing(exp1_run)
    argv = ["sweep", "exp1", "--seeds", "0", "--trials-per-phase", "1", "--followers", "single"]
    assert main([*argv, "--out", str(exp1_run), "--fresh"]) == 2
    assert f"--fresh refused: {exp1_run} holds a 'exp1' run" in capsys.readouterr().err
    assert listing(exp1_run) == before


# -- Experiment 2 on the engine ---------------------------------------------------------------


def test_exp2_writes_a_versioned_config_and_knows_a_finished_run(exp2_reference, trained):
    data = read_json(exp2_reference / "config.json")
    assert data["experiment"] == "exp2" and data["format_version"] == runs.RUN_FORMAT_VERSION
    assert exp2.EXP2.prepare_run_dir(exp2_reference, tiny2(trained), fresh=False) is True
    with pytest.raises(ValueError, match="different config"):
        exp2.EXP2.prepare_run_dir(exp2_reference, tiny2(trained, seed=4), fresh=False)
    # Checkpoints every 2 episodes: the step records are 3 chunks (2 + 2 + 1 episodes).
    chunks = records.list_chunks(records.steps_folder(exp2_reference, "ssrl"))
    assert [(a, b) for a, b, _ in chunks] == [(0, 2), (2, 4), (4, 5)]
    summary = read_json(exp2_reference / "summary.json")
    assert summary["followers"]["ssrl"]["unstable_episodes"] == 0


def test_exp2_stop_request_checkpoints_then_resumes_to_the_same_files(
    exp2_reference, trained, tmp_path
):
    config = tiny2(trained)
    exp2.EXP2.prepare_run_dir(tmp_path, config, fresh=False)
    calls = []

    def stop():
        calls.append(1)
        return signal.SIGTERM if len(calls) == 4 else None  # before episode 3

    with pytest.raises(runs.RunInterrupted, match="SIGTERM after episode 3/5") as e:
        exp2.EXP2.run_follower(config, "ssrl", tmp_path, stop=stop)
    assert e.value.saved == {"ssrl": (3, 5)}
    assert runs.checkpoint_trials(tmp_path, "ssrl") == 3
    run_exp2(config, tmp_path, workers=1, quiet=True, figures=False)
    assert_same_run(tmp_path, exp2_reference)


def test_exp2_with_a_stateless_follower_resumes_its_leaders_plan(trained, tmp_path):
    """`straight` has no file and no state, but its Leader learns: the checkpoint keeps the
    Leader's plan, so a stopped run resumes to the uninterrupted one."""
    config = tiny2(trained, followers=("straight",))
    reference = tmp_path / "reference"
    run_exp2(config, reference, workers=1, quiet=True, figures=False)
    run = tmp_path / "run"
    exp2.EXP2.prepare_run_dir(run, config, fresh=False)
    calls = []

    def stop():
        calls.append(1)
        return signal.SIGTERM if len(calls) == 4 else None

    with pytest.raises(runs.RunInterrupted, match="SIGTERM after episode 3/5"):
        exp2.EXP2.run_follower(config, "straight", run, stop=stop)
    assert runs.checkpoint_trials(run, "straight") == 3
    run_exp2(config, run, workers=1, quiet=True, figures=False)
    assert_same_run(run, reference)


_HOLD = """
import sys, time
from ssrl.engine.runlock import run_lock
run_lock(sys.argv[1]).acquire()
print("locked", flush=True)
time.sleep(120)
"""


def test_a_second_exp2_on_a_folder_in_use_is_refused_naming_the_holder(trained, tmp_path, capsys):
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(RunLockedError, match=rf"in use by process {holder.pid}"):
            run_exp2(tiny2(trained), tmp_path, workers=1, quiet=True)
        argv = ["exp2", "--from", str(trained), "--followers", "single", "--out", str(tmp_path)]
        assert main(argv) == 1
        assert f"in use by process {holder.pid}" in capsys.readouterr().err
    finally:
        holder.kill()
        holder.wait()
    assert not (tmp_path / "config.json").exists()
    run_lock(tmp_path).acquire().release()


def test_an_unwritable_exp2_folder_is_refused_before_any_work(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    out = blocker / "run"
    with pytest.raises(ValueError, match=f"run folder {out} is not writable"):
        run_exp2(Exp2Config(episodes=1, followers=("single",)), out, workers=1, quiet=True)
    assert main(["exp2", "--followers", "single", "--out", str(out)]) == 2
    assert f"is a file, not a folder ({blocker})" in capsys.readouterr().err


def test_exp2_ctrl_c_stops_at_an_episode_boundary_with_exit_130_and_resumes(
    exp2_reference, trained, tmp_path
):
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "ssrl.cli", "exp2", "--from", str(trained), "--episodes", "5"]
    argv += ["--followers", "single,ssrl", "--checkpoint-every", "2", "--workers", "1"]
    proc = subprocess.Popen(
        [*argv, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    while not (out / "checkpoint_single.npz").exists():
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "stopped by SIGINT (Ctrl-C)" in err and "episodes saved" in err
    assert "to resume: ssrl exp2" in err and "Traceback" not in err
    config = exp2.load_config(out)  # from_dir stored relative to the run, resolved
    run_exp2(config, out, workers=1, quiet=True, figures=False)
    run_exp2(config, tmp_path / "ref", workers=1, quiet=True, figures=False)
    assert_same_run(out, tmp_path / "ref")


class BlowUp:
    """An Exp2 env whose physics blows up at step 3 of its second episode."""

    def __init__(self, env) -> None:
        self._env, self.episode, self.step_i = env, -1, 0

    def __getattr__(self, name):
        return getattr(self._env, name)

    def reset(self):
        self.episode += 1
        self.step_i = 0
        return self._env.reset()

    def step(self, action):
        if self.episode == 1 and self.step_i == 3:
            self._env.physics.data.qvel[:] = 1e30  # MuJoCo warns: dm_control's PhysicsError
        self.step_i += 1
        return self._env.step(action)


def test_a_physics_fault_ends_the_episode_as_unstable_and_the_run_goes_on(
    trained, tmp_path, monkeypatch
):
    make_env = exp2.make_env
    monkeypatch.setattr(exp2.run, "make_env", lambda c: BlowUp(make_env(c)))
    config = tiny2(trained, episodes=3, followers=("single",))
    summary = run_exp2(config, tmp_path, workers=1, quiet=True, figures=False)
    rows = exp2.read_trials(tmp_path / "trials.csv")["single"]
    assert [r["status"] for r in rows][1] == "unstable" and rows[1]["steps"] == 3
    assert rows[2]["status"] != "unstable" and rows[2]["steps"] > 0
    assert summary["followers"]["single"]["unstable_episodes"] == 1
    st = records.read_steps(tmp_path, "single")
    assert np.diff(st["step_offsets"]).tolist() == [r["steps"] for r in rows]
    assert np.all(np.isfinite(st["path"]))


def test_a_users_follower_runs_in_exp2_by_name(trained, tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "path", [*sys.path, str(ROOT)])
    spec = "examples.custom_follower:make"
    config = tiny2(trained, episodes=2, followers=(spec, "single"))
    summary = run_exp2(config, tmp_path, workers=1, quiet=True, figures=False)
    # A user's Follower that does not say it believes its goal has no belief to time.
    assert summary["followers"][spec]["belief"] is None
    assert "detection_delay_median" not in summary["followers"][spec]
    assert len(exp2.read_trials(tmp_path / "trials.csv")[spec]) == 2


# -- chunked step records ---------------------------------------------------------------------


def test_checkpoints_hold_no_step_records_and_chunks_follow_the_checkpoints(exp1_run):
    d = load_npz(exp1_run / "checkpoint_ssrl.npz")
    assert int(d["next_trial"]) == 6
    assert not [k for k in d if k.startswith(("log.", "step.", "rows"))]
    chunks = records.list_chunks(records.steps_folder(exp1_run, "ssrl"))
    assert [(a, b) for a, b, _ in chunks] == [(0, 2), (2, 4), (4, 6)]
    rows = exp1.read_trials(exp1_run / "trials.csv")["ssrl"]
    assert records.read_rows(exp1_run, "ssrl") == rows


def test_the_single_file_layout_is_read_and_never_resumed(exp1_run, tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    for name in ("trials.csv", "config.json"):
        (old / name).write_bytes((exp1_run / name).read_bytes())
    steps = records.read_steps(exp1_run, "ssrl")
    atomic_savez(old / "steps_ssrl.npz", steps)
    data = read_json(old / "config.json")
    data["format_version"] = 1
    (old / "config.json").write_text(json.dumps(data))
    got = RunData(old, EXP1).steps("ssrl")
    for k in steps:
        np.testing.assert_array_equal(got[k], steps[k])
    with pytest.raises(ValueError, match="format version 1 .* does not resume"):
        run_exp1(TINY1, old, workers=1, quiet=True, figures=False)


def test_a_chunk_written_after_the_last_checkpoint_is_dropped_and_rerun(exp1_run, tmp_path):
    exp1.EXP1.prepare_run_dir(tmp_path, TINY1, fresh=False)
    exp1.EXP1.run_follower(TINY1, "ssrl", tmp_path, stop_after=2)
    # As if killed between writing the next chunk and the checkpoint that counts it:
    folder = records.steps_folder(tmp_path, "ssrl")
    (folder / "chunk-0000002-0000004.npz").write_bytes(
        (records.steps_folder(exp1_run, "ssrl") / "chunk-0000002-0000004.npz").read_bytes()[:50]
    )
    run_exp1(TINY1, tmp_path, workers=1, quiet=True, figures=False)
    assert_same_run(tmp_path, exp1_run)


# -- layers ------------------------------------------------------------------------------------


def test_the_agents_import_no_physics():
    code = (
        "import importlib, pkgutil, sys\n"
        "import ssrl.learners, ssrl.followers, ssrl.leader, ssrl.planner\n"
        "for pkg in (ssrl.learners, ssrl.followers):\n"
        "    for m in pkgutil.iter_modules(pkg.__path__):\n"
        "        importlib.import_module(f'{pkg.__name__}.{m.name}')\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'dm_control'))\n"
        "print(bad)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.strip() == "[]", out.stdout


def test_nothing_in_tasks_imports_the_rest_of_ssrl():
    """The task (installed as ssrl.tasks, with its models as ssrl.models) imports only itself."""
    own = ("ssrl.tasks", "ssrl.models")
    for path in sorted((ROOT / "tasks").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            other = [n for n in names if n.split(".")[0] == "ssrl" and not n.startswith(own)]
            assert not other, f"{path}: {names}"


def test_every_cli_option_has_help_and_the_config_defaults():
    from ssrl.cli import build_parser

    parser = build_parser()
    subs = next(a for a in parser._actions if a.dest == "command").choices
    missing = [
        f"{name} {a.option_strings or a.dest}"
        for name, sub in subs.items()
        for a in sub._actions
        if a.dest != "help" and not a.help
    ]
    assert missing == []
    e1 = subs["exp1"].parse_args([])
    assert (e1.trials_per_phase, e1.checkpoint_every) == (
        Exp1Config.trials_per_phase,
        Exp1Config.checkpoint_every,
    )
    e2 = subs["exp2"].parse_args([])
    assert (e2.episodes, e2.checkpoint_every, e2.followers) == (
        Exp2Config.episodes,
        Exp2Config.checkpoint_every,
        Exp2Config.followers,
    )
