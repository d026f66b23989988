"""The deep-RL comparison over training seeds (`ssrl.studies.deeprl_compare`).

Without PyTorch: the crossing that stays on hand-built curves, the probe's classifier against
its closed-form optimality conditions and on data whose answer is known, and the comparison
JSON and tables from hand-written files. With it (``-m sb3``): the recording Follower keeps
the LSTM state the policy acts from, and the probe command writes its JSON.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from ssrl.studies import deeprl, deeprl_compare
from ssrl.studies.deeprl import steps_to_success
from ssrl.studies.deeprl_compare import crossing_that_stays

X = [10, 20, 30, 40, 50]


@pytest.mark.parametrize(
    ("y", "stays", "first"),
    [
        ([0.0, 0.95, 0.5, 0.92, 0.93], 40, 20),  # a transient peak at 20 does not count
        ([0.95, 0.91, 0.9, 0.99, 1.0], 10, 10),  # at the target counts as reaching it
        ([0.0, 0.95, 0.96, 0.97, 0.5], None, 20),  # it ends below: none within the budget
        ([0.0, 0.1, 0.2, 0.3, 0.4], None, None),
    ],
)
def test_the_crossing_that_stays_is_the_first_point_never_followed_by_a_drop(y, stays, first):
    assert crossing_that_stays(X, y, 0.9) == stays
    assert steps_to_success(X, y, 0.9) == first


def test_the_crossing_refuses_curves_of_two_lengths_and_has_none_when_empty():
    assert crossing_that_stays([], [], 0.9) is None
    with pytest.raises(ValueError, match="5 points"):
        crossing_that_stays(X, [1.0], 0.9)


def test_the_softmax_fit_meets_its_optimality_condition():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(90, 3))
    y = rng.integers(0, 3, size=90)
    l2 = 0.1
    w, b = deeprl_compare.fit_softmax(x, y, 3, l2)
    z = x @ w + b
    p = np.exp(z - z.max(axis=1, keepdims=True))
    p /= p.sum(axis=1, keepdims=True)
    g = (p - np.eye(3)[y]) / len(y)
    # The regularised cross-entropy's gradient vanishes at its minimum: X'(P - Y)/n + l2 W = 0
    # and the bias's column sums of (P - Y)/n = 0.
    np.testing.assert_allclose(x.T @ g + l2 * w, 0.0, atol=1e-5)
    np.testing.assert_allclose(g.sum(axis=0), 0.0, atol=1e-5)


def test_cross_validated_accuracy_finds_a_separable_goal_and_not_a_random_one():
    rng = np.random.default_rng(1)
    y = rng.integers(0, 3, size=150)
    centres = np.array([[3.0, 0.0], [0.0, 3.0], [-3.0, -3.0]])
    x = centres[y] + 0.3 * rng.normal(size=(150, 2))
    assert deeprl_compare.cv_accuracy(x, y, 3) > 0.97
    noise = rng.normal(size=(150, 2))
    assert deeprl_compare.cv_accuracy(noise, y, 3) < 0.5  # chance is about 1/3
    with pytest.raises(ValueError, match="too few"):
        deeprl_compare.cv_accuracy(x[:3], y[:3], 3)


def test_the_probe_tells_a_state_that_holds_the_goal_from_sensors_that_do_not():
    rng = np.random.default_rng(2)
    n, steps = 60, 12
    goal = np.arange(n) % 3
    states = rng.normal(size=(n, steps, 4))
    states[np.arange(n), :, goal] += 4.0  # the goal, in the state at every step
    sensors = rng.normal(size=(n, steps, 5))
    length = np.full(n, steps)
    length[:30] = 5  # half the trials end after 5 decisions
    recorded = {"states": states, "sensors": sensors, "goal": goal, "length": length}
    out = deeprl_compare.probe(recorded, steps=(1, 5, 10))
    rows = {r["step"]: r for r in out["by_step"]}
    assert [rows[s]["n"] for s in (1, 5, 10)] == [60, 60, 30]
    for s in (1, 5, 10):
        assert rows[s]["lstm"] > 0.95
        assert rows[s]["sensors"] < 0.6
    assert rows[1]["chance"] == pytest.approx(1 / 3)


def _curve(path: Path, points):
    deeprl.write_curve(
        path / "curve.csv",
        [
            {
                "env_steps": n,
                "episodes": n // 100,
                "success_rate": s,
                "rollout_success": s,
                "mean_return": 0.0,
                "wall_s": float(i),
            }
            for i, (n, s) in enumerate(points)
        ],
    )


def _trials(path: Path, follower: str, successes):
    path.mkdir(parents=True, exist_ok=True)
    with open(path / "trials.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=("follower", "trial", "block", "success", "steps"))
        w.writeheader()
        for i, s in enumerate(successes):
            w.writerow(
                {"follower": follower, "trial": i, "block": "k=1", "success": s, "steps": 10}
            )


def test_compare_gathers_each_seed_and_the_tables_print_it(tmp_path):
    seeds = [0, 1]
    evals, curves, probes = [], [], []
    for s in seeds:
        ev = tmp_path / f"ev{s}"
        ev.mkdir()
        blocks = {
            "k=1": {"trials": 10, "success_rate": 0.8 + 0.1 * s, "by_goal": {"up": [4, 5]}},
            "k=10": {"trials": 10, "success_rate": 0.7, "by_goal": {"up": [7, 10]}},
        }
        (ev / "summary.json").write_text(json.dumps({"env_steps": 500, "blocks": blocks}))
        evals.append(ev)
        cu = tmp_path / f"cu{s}"
        cu.mkdir()
        _curve(cu, [(100, 0.2), (200, 0.95), (300, 0.6), (400, 0.92), (500, 0.93)])
        if s == 0:  # a training folder that recorded its code; the other one predates that
            (cu / "state.json").write_text(json.dumps({"commits": ["1234567" + "0" * 33]}))
        curves.append(cu)
        pr = tmp_path / f"pr{s}"
        pr.mkdir()
        row = {"step": 20, "n": 9, "lstm": 0.9, "sensors": 0.5 + 0.1 * s, "chance": 0.4}
        (pr / "probe.json").write_text(json.dumps({"probe": {"by_step": [row]}}))
        probes.append(pr)
        # 100 failures, then successes: the moving rate reaches 0.5 after 150 trials.
        _trials(tmp_path / "scratch" / f"seed{s}", "oracle", [0] * 100 + [1] * 100)
    sweep = tmp_path / "sweep.json"
    values = {"success_rate": {"values": {"0": 0.9, "1": 1.0, "2": 0.0}}}
    sweep.write_text(
        json.dumps(
            {
                "provenance": {"commit": "abcdef1234"},
                "followers": {"oracle": {"switching": [{"k": 1, **values}]}},
            }
        )
    )
    summary = deeprl_compare.compare(
        seeds, evals, curves, probes, tmp_path / "scratch", ["oracle"], [sweep]
    )
    assert summary["rppo"]["success"] == {"k=1": [0.8, 0.9], "k=10": [0.7, 0.7]}
    assert [c["steps_to"]["0.9"] for c in summary["rppo"]["curve"]] == [400, 400]
    assert [c["first_crossing"]["0.9"] for c in summary["rppo"]["curve"]] == [200, 200]
    oracle = summary["same_schedule"]["oracle"]
    assert [e["steps_to"]["0.5"] for e in oracle] == [1500, 1500]  # 150 trials of 10 steps
    assert [e["steps_to"]["0.9"] for e in oracle] == [1900, 1900]
    assert summary["sweep"]["followers"]["oracle"] == {"k=1": [0.9, 1.0]}
    text = deeprl_compare.table(summary)
    assert "| RecurrentPPO | 0.85 [0.21, 1.49] | 0.70 [0.70, 0.70] | 0.80, 0.90 |" in text
    assert "| `oracle` | 0.95 [0.31, 1.59] | — | 0.90, 1.00 |" in text
    assert "| RecurrentPPO | 200; 200 | 400; 400 | 0.93 [0.93, 0.93] |" in text
    assert "| `oracle` | 1,500; 1,500 | 1,900; 1,900 | 1.00 [1.00, 1.00] |" in text
    assert "| 2.0 | 0.90 [0.90, 0.90] | 0.55 [-0.09, 1.19] | 0.40 [0.40, 0.40] | 9-9 |" in text
    assert "Other Followers (their sweep.json): Code: commit abcdef1." in text
    assert "RecurrentPPO's training: commits 1234567." in text
    assert "The Exp1 learners' run: no sweep.json" in text
    with pytest.raises(ValueError, match="2 seeds but 1 probes"):
        deeprl_compare.compare(seeds, evals, curves, probes[:1], None, [], [sweep])


# -- with PyTorch ---------------------------------------------------------------------------


@pytest.mark.sb3
def test_the_recording_follower_keeps_the_state_it_acts_from_and_the_probe_writes_json(
    tmp_path,
):
    pytest.importorskip("sb3_contrib", reason="needs ssrl[sb3]")
    from ssrl.experiments.exp1 import Exp1Config
    from ssrl.followers.policy import PolicyFollower

    out = tmp_path / "rppo"
    tiny = {"n_envs": 2, "n_steps": 32, "batch_size": 32, "n_epochs": 1, "checkpoint_every": 64}
    config = deeprl.TrainConfig(k=1, seed=3, time_limit=2.0, **tiny)
    deeprl.train(config, 64, out, log=lambda m: None)
    exp1 = Exp1Config(
        schedule="1", trials_per_phase=1, seed=2, time_limit=2.0, switch_every=(1,),
        trials_per_k=6,
    )  # fmt: skip
    rec = deeprl_compare.record(out, exp1, ["k=1"])
    assert rec["states"].shape[0] == rec["sensors"].shape[0] == 6
    assert rec["sensors"].shape[2] == 5
    assert list(rec["trial"]) == [1, 2, 3, 4, 5, 6]
    # Replaying trial 1's sensor readings through a fresh policy gives the same states.
    follower = PolicyFollower(out)
    follower.begin_trial(0)
    for t in range(int(rec["length"][0])):
        x = follower.normalize(rec["sensors"][0, t])
        _, follower.state = follower.policy.predict(
            x[None, :],
            state=follower.state,
            episode_start=np.array([t == 0]),
            deterministic=True,
        )
        h, c = follower.state
        np.testing.assert_array_equal(np.concatenate([h.ravel(), c.ravel()]), rec["states"][0, t])
    with pytest.raises(ValueError, match=r"blocks \['k=3'\]"):
        deeprl_compare.record(out, exp1, ["k=3"])
    args = ["probe", "--policy", str(out), "--seed", "2", "--schedule", "1"]
    args += ["--trials-per-phase", "1", "--switch-every", "1", "--trials-per-k", "6"]
    args += ["--blocks", "k=1", "--out", str(tmp_path / "probe")]
    assert deeprl_compare.main(args) == 0
    saved = json.loads((tmp_path / "probe" / "probe.json").read_text())
    assert saved["blocks"] == ["k=1"] and saved["env_steps"] == 64
    assert not Path(saved["policy"]).is_absolute()
    assert all(r["n"] <= 6 for r in saved["probe"]["by_step"])
    assert math.isfinite(saved["success"])


RELEASE = Path(__file__).resolve().parents[1] / "docs" / "results" / "deeprl-release"


@pytest.mark.sb3
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_committed_release_policy_replays_its_committed_evaluation(seed, tmp_path):
    """The committed policy files (json + npz, loaded without pickle) play the first k = 1
    trials of their seed again as `deeprl evaluate` recorded them."""
    pytest.importorskip("sb3_contrib", reason="needs ssrl[sb3]")
    from ssrl.experiments.exp1 import Exp1Config

    folder = RELEASE / f"seed{seed}"
    summary = json.loads((folder / "eval" / "summary.json").read_text())
    saved = summary["exp1_config"]
    # The k = 1 block's first trials do not depend on the block's length (its goals are drawn
    # in order, its start poses seeded by trial index), so three of them stand for the block.
    config = Exp1Config(
        schedule=tuple(saved["schedule"]),
        trials_per_phase=saved["trials_per_phase"],
        seed=seed,
        switch_every=(1,),
        trials_per_k=3,
        task_kwargs=saved["task_kwargs"],
    )
    out = deeprl.evaluate(folder / "policy", config, tmp_path, log=lambda m: None)
    assert out["env_steps"] == summary["env_steps"]
    with open(folder / "eval" / "trials.csv", newline="") as f:
        recorded = [r for r in csv.DictReader(f) if r["block"] == "k=1"][:3]
    with open(tmp_path / "trials.csv", newline="") as f:
        again = list(csv.DictReader(f))
    for a, b in zip(recorded, again, strict=True):
        assert (a["trial"], a["leader_goal"], a["success"], a["status"]) == (
            b["trial"],
            b["leader_goal"],
            b["success"],
            b["status"],
        )
        # The same machine type replays it bit for bit; another CPU's float32 kernels may move
        # the last bits of an action, so the positions are held to a millimetre.
        for key in ("final_x", "final_y"):
            assert abs(float(a[key]) - float(b[key])) < 1e-3
