"""`ssrl identifiability --compare ... --frozen` and `--paired-summary`: the oracle, the ideal
observer and SSRL with frozen copies of one trained SSRL's tables and common random numbers
per trial, so that a trial in which a Follower believes the told goal throughout is the
oracle's trial exactly (the construction check of an upper bound)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ssrl.cli import main
from ssrl.engine.experiment import trial_seed
from ssrl.engine.rollout import play_trial
from ssrl.engine.stepper import Stepper
from ssrl.experiments.exp1 import Exp1Config, make_env, run_exp1
from ssrl.experiments.metrics import t_interval
from ssrl.followers.cusum import CusumSSRLFollower
from ssrl.followers.registry import load_follower
from ssrl.leader import PDLeader
from ssrl.learners.recognizer import RecognizerConfig, SituationRecognizer
from ssrl.provenance import PROVENANCE_KEY
from ssrl.studies.identifiability import (
    PAIRS,
    compare_block,
    compare_blocks,
    paired_difference,
    paired_table,
)

ARGS = ["--k", "1,2", "--trials", "6"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run = tmp_path_factory.mktemp("trained")
    config = Exp1Config(schedule=("up", "right"), trials_per_phase=3, followers=("ssrl",))
    run_exp1(config, run, workers=1, quiet=True, figures=False)
    return run


@pytest.fixture(scope="module")
def frozen_files(trained):
    files = []
    for name in ("a", "b"):  # the same call twice: determinism
        f = trained / f"frozen-{name}.json"
        args = ["identifiability", "--compare", str(trained), *ARGS, "--frozen"]
        assert main([*args, "--seed", "0", "--json", str(f)]) == 0
        files.append(f)
    return files


def _learned(follower) -> dict[str, np.ndarray]:
    """What a Follower has learned: its state but the inference that moves without learning
    (averaged errors, posterior, the selected goal and situation, the random state)."""
    moving = {"meta", "posterior", "avg_errors", "candidate_avg_error", "candidate_streak"}
    return {
        k: np.array(v, copy=True)
        for k, v in follower.state_dict().items()
        if k.rsplit(".", 1)[-1] not in moving
    }


@pytest.mark.parametrize("frozen", [True, False])
def test_frozen_learns_nothing_and_learning_on_does(trained, frozen):
    follower = load_follower(trained / "follower_ssrl.npz")
    if frozen:
        follower.freeze()
    before = _learned(follower)
    env = make_env(Exp1Config())
    stepper = Stepper(env, PDLeader(env.task.goals, control_timestep=env.control_timestep()))
    for t, goal in enumerate(("up", "right", "upper_right")):
        env.task.random.seed(trial_seed(0, t))
        play_trial(stepper, follower, goal, t)
    after = _learned(follower)
    assert set(after) == set(before)
    changed = [k for k in before if not np.array_equal(before[k], after[k])]
    if frozen:
        assert changed == []
    else:  # the same trials learning on change the Q-tables: the check above can fail
        assert any(k.startswith("q") for k in changed)


def test_a_follower_whose_detector_learns_on_its_own_cannot_be_frozen():
    f = CusumSSRLFollower({"a": [0.0, 1.0], "b": [1.0, 0.0]})
    with pytest.raises(ValueError, match="ssrl-cusum"):
        f.freeze()
    assert f.learning


def test_infer_moves_the_averaged_errors_as_step_does_and_learns_nothing():
    rng = np.random.default_rng(0)
    config = RecognizerConfig(
        sigma=1.0,
        delta_l=0.01,
        delta_u=0.1,
        decay=0.5,
        max_predictors=3,
        promote_steps=2,
        ridge=1e-3,
    )
    rec = SituationRecognizer(config, 2, 1)
    w = np.array([1.0, -2.0])
    for _ in range(60):  # one situation learned
        phi = rng.normal(size=2)
        rec.step(phi, np.array([phi @ w]))
    assert rec.n_situations == 1
    twin = SituationRecognizer.from_state_dict(rec.state_dict())
    weights = [p.weights.copy() for p in rec.predictors]
    phi = rng.normal(size=2)
    y = np.array([phi @ w + 5.0])  # a sample far from the learned predictor
    got = rec.infer(phi, y)
    want = twin.step(phi, y)  # learning on, the same a-priori error enters the average
    np.testing.assert_array_equal(got.avg_errors, want.avg_errors[: got.avg_errors.size])
    assert got.selected == 0 and not got.allocated and rec.n_situations == 1
    assert not rec.candidate_active and want.allocated  # step starts a candidate, infer not
    for p, w0 in zip(rec.predictors, weights, strict=True):
        np.testing.assert_array_equal(p.weights, w0)
    empty = SituationRecognizer(config, 2, 1)
    assert empty.infer(phi, y).selected == -1 and empty.n_situations == 0


def test_where_the_belief_is_the_told_goal_the_trial_is_the_oracles(frozen_files):
    r = json.loads(frozen_files[0].read_text())
    assert r["reading"] == "frozen" and "frozen" in r["reading_text"]
    never_wrong = wrong = 0
    for k, block in r["blocks"].items():
        oracle = block["oracle"]["per_trial"]
        assert set(oracle["wrong_belief_steps"]) == {0}  # told: its belief is never wrong
        for name, _ in PAIRS:
            rec = block[name]["per_trial"]
            for t, n_wrong in enumerate(rec["wrong_belief_steps"]):
                if n_wrong == 0:
                    never_wrong += 1
                    # The same table, the same draws, the same physics: the same trial, to
                    # the step count (a strictly stronger check than success alone).
                    assert rec["success"][t] == oracle["success"][t], (k, name, t)
                    assert rec["steps"][t] == oracle["steps"][t], (k, name, t)
                else:
                    wrong += 1
            assert r["differences"][k][f"{name} - oracle"]["differ_belief_never_wrong"] == 0
    # Both kinds occur, so the check above is not empty: k = 2 keeps the goal in some
    # trials (the ideal observer holds it from the trial before), k = 1 never does.
    assert never_wrong > 0 and wrong > 0


def test_the_same_call_twice_gives_the_same_json_but_its_provenance(frozen_files):
    a, b = (json.loads(f.read_text()) for f in frozen_files)
    assert a.pop(PROVENANCE_KEY)["version"] and b.pop(PROVENANCE_KEY)["version"]
    assert a == b


def test_a_paired_difference_is_the_t_interval_of_the_per_trial_differences():
    a = {"success": [1, 1, 0, 1, 0], "wrong_belief_steps": [0, 3, 2, 0, 0]}
    b = {"success": [1, 0, 1, 1, 1], "wrong_belief_steps": [0, 0, 0, 0, 0]}
    e = paired_difference(a, b)
    t = t_interval([0, 1, -1, 0, -1])
    assert (e["mean"], e["std"], e["ci_low"], e["ci_high"]) == (
        t["mean"],
        t["std"],
        t["ci_low"],
        t["ci_high"],
    )
    assert (e["differ"], e["a_better"], e["b_better"]) == (3, 1, 2)
    assert (e["belief_wrong_trials"], e["differ_belief_wrong"]) == (2, 2)
    assert (e["belief_never_wrong_trials"], e["differ_belief_never_wrong"]) == (3, 1)
    # The core both paired comparisons share (this one and ssrl exp2-eval's).
    from ssrl.experiments.metrics import paired_success

    core = paired_success(a["success"], b["success"])
    assert {k: core[k] for k in ("mean", "std", "n", "a_better", "b_better")} == {
        "mean": t["mean"],
        "std": t["std"],
        "n": 5,
        "a_better": 1,
        "b_better": 2,
    }
    with pytest.raises(ValueError, match="5 and 4 trials"):
        paired_success(a["success"], b["success"][:4])


def test_the_paired_summary_prints_each_seed_and_the_seeds(trained, frozen_files, capsys):
    r0 = json.loads(frozen_files[0].read_text())
    r1 = dict(r0, seed=1)  # a second seed with the same numbers: the sd over seeds is 0
    f1 = trained / "frozen-seed1.json"
    f1.write_text(json.dumps(r1))
    assert main(["identifiability", "--paired-summary", str(frozen_files[0]), str(f1)]) == 0
    printed = capsys.readouterr().out.strip()
    assert printed == paired_table([r0, r1])
    e = r0["differences"]["1"]["ideal-observer - oracle"]
    row = next(
        line for line in printed.splitlines() if line.startswith("| frozen | 1 | ideal-observer")
    )
    cells = row.split(" | ")
    assert cells[3] == "0"
    want = f"{e['mean']:.3f}"
    if e["std"] is not None:
        want += f" ± {e['std']:.3f} [{e['ci_low']:.3f}, {e['ci_high']:.3f}]"
    assert cells[4] == want
    assert cells[5] == f"{e['differ']} ({e['a_better']} / {e['b_better']})"
    block = r0["blocks"]["1"]
    assert cells[8] == (
        f"{block['ideal-observer']['success']:.2f}, {block['oracle']['success']:.2f} |"
    )
    rows = [line for line in printed.splitlines() if line.startswith("| frozen |")]
    assert len(rows) == 2 * len(PAIRS) * 3  # per k and pair: two seeds and "all"
    with pytest.raises(ValueError, match="twice"):
        paired_table([r0, r0])


def test_bad_input_is_refused_naming_the_value(trained, capsys):
    with pytest.raises(ValueError, match="unpaired"):
        compare_blocks(trained, (1,), 2, 0, paired=False, frozen=True)
    with pytest.raises(ValueError, match="got 0"):
        compare_block(trained, 1, 0, 0, frozen=True)
    with pytest.raises(ValueError, match="got -2"):
        compare_blocks(trained, (1, -2), 2, 0, frozen=True)
    assert main(["identifiability", "--compare", str(trained), "--frozen", "--unpaired"]) == 2
    assert "--unpaired" in capsys.readouterr().err
    old = {"seed": 0, "trials": 2, "blocks": {"1": {}}, "reading": "frozen"}
    with pytest.raises(ValueError, match="per-trial records"):
        paired_table([old])
