"""Experiment 2's paired evaluation (`ssrl exp2-eval`, ssrl/studies/exp2_eval.py): a frozen
Leader, common random numbers, and paired differences to the oracle."""

import json

import numpy as np
import pytest

from ssrl import cli
from ssrl.config import ConfigError, FollowerConfig
from ssrl.experiments.exp2 import MOVE_LETTERS, Exp2Config, follower_from_exp1, run_exp2
from ssrl.followers.registry import build_follower, file_label
from ssrl.planner import FrozenPlanner, QPlanner
from ssrl.storage import atomic_savez, load_npz, read_json
from ssrl.studies.exp2_eval import Exp2EvalConfig, eval_name, eval_seeds, evaluate_run
from ssrl.tasks import checkpoints, truck

TWIN = "eval_twin:oracle_twin"  # tests/eval_twin.py: the oracle under another name
FOLLOWERS = ("oracle", TWIN, "single-told", "ssrl-cusum")
SEED = 3


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A finished, tiny Exp2 run (2 learning episodes of short segments) of FOLLOWERS."""
    root = tmp_path_factory.mktemp("exp2eval")
    exp1 = root / "exp1"
    exp1.mkdir()
    rng = np.random.default_rng(0)
    for kind in ("ssrl", "single-told"):
        f = build_follower(kind, truck.DEFAULT_GOALS, FollowerConfig(), 0)
        if kind == "ssrl":  # tables of its own, so that the oracle does not drive as untrained
            for q in f.q:  # single-told does
                q._values[:] = rng.normal(0.0, 1.0, q._values.shape)
        atomic_savez(exp1 / f"follower_{kind}.npz", f.state_dict())
    config = Exp2Config(
        seed=SEED, episodes=2, followers=FOLLOWERS, from_dir=str(exp1), segment_time_limit=3.0
    )
    # The twin starts from what the Exp2 oracle starts from, but for its random stream: only
    # the evaluation's shared per-episode streams can make the two drive alike.
    oracle = follower_from_exp1("oracle", exp1, config)
    oracle.rng = np.random.default_rng(12345)
    atomic_savez(exp1 / f"follower_{file_label(TWIN)}.npz", oracle.state_dict())
    out = root / "run"
    run_exp2(config, out, workers=1, figures=False, quiet=True)
    return out


def _eval(run, **kw):
    return evaluate_run(run, Exp2EvalConfig(**kw), write=False)


def _prefix(a: str, b: str) -> bool:
    x, y = a.split("-"), b.split("-")
    n = min(len(x), len(y))
    return x[:n] == y[:n]


def test_every_follower_is_given_the_same_start_and_leader_moves(run):
    r = _eval(run, episodes=6, epsilon=0.5)
    ref = r["followers"]["oracle"]["episodes"]
    # The common Leader's moves are its frozen table's, drawn from the episode's shared stream.
    leader = FrozenPlanner(QPlanner.from_state_dict(load_npz(run / "planner_oracle.npz")), 0.5)
    first = []
    for e in range(6):
        leader.start_episode(eval_seeds(SEED, e)[1])
        first.append(MOVE_LETTERS[leader.choose(0)])
    assert [m.split("-")[0] for m in ref["moves"]] == first
    assert len(set(first)) > 1  # epsilon 0.5: the plan differs between episodes...
    assert len(set(ref["start"])) == 6  # ...and so do the start poses
    for name, f in r["followers"].items():
        e = f["episodes"]
        assert e["start"] == ref["start"], name
        assert all(_prefix(a, b) for a, b in zip(e["moves"], ref["moves"], strict=True)), name
        assert f["paired_vs_oracle"]["plan_agrees"] == 6
        assert f["paired_vs_oracle"]["same_start"] == 6


def test_own_leaders_are_each_followers_final_planner(run):
    r = _eval(run, episodes=1, leader="own", followers=("oracle", "single-told"))
    for name in ("oracle", "single-told"):
        planner = QPlanner.from_state_dict(load_npz(run / f"planner_{name}.npz"))
        assert r["followers"][name]["leader_greedy_nodes"] == planner.greedy_path()


def test_the_frozen_planner_learns_nothing_and_repeats_its_draws():
    lattice = checkpoints.build_lattice()
    trained = QPlanner(lattice.successors, lattice.final, seed=0)
    trained.q[0, 0] = 1.0  # U is the greedy move at the start
    a, b = FrozenPlanner(trained, 0.3), FrozenPlanner(trained, 0.3)
    q = a.q.copy()
    moves = []
    for frozen in (a, b):
        frozen.start_episode(np.random.SeedSequence(7))
        moves.append([frozen.choose(n) for n in (0, 1, 0, 2, 0, 0, 1)])
        frozen.update(0, 0, "cliff")
        frozen.end_episode()
    assert moves[0] == moves[1]
    np.testing.assert_array_equal(a.q, q)
    assert a.epsilon == 0.3
    greedy = FrozenPlanner(trained)
    greedy.start_episode(0)
    assert {greedy.choose(0) for _ in range(20)} == {0}
    with pytest.raises(ValueError, match="1.5"):
        FrozenPlanner(trained, 1.5)


def test_the_evaluation_is_deterministic_and_does_not_depend_on_who_else_plays(run):
    ev = Exp2EvalConfig(episodes=3, followers=("oracle", "single-told"))
    first = evaluate_run(run, ev)
    written = read_json(run / eval_name(ev))
    again = evaluate_run(run, ev)
    assert read_json(run / eval_name(ev)).keys() == written.keys()
    for r in (written, first, again):
        assert r.pop("provenance")["argv"]
    assert written == json.loads(json.dumps(first)) and first == again
    assert str(run) not in (run / eval_name(ev)).read_text()  # no absolute path
    other = _eval(run, episodes=3, followers=("ssrl-cusum", "single-told", "oracle"))
    assert other["followers"]["oracle"]["episodes"] == first["followers"]["oracle"]["episodes"]


def test_a_follower_given_exactly_the_oracles_information_differs_from_it_by_zero(run):
    r = _eval(run, episodes=4, state="initial", followers=("oracle", TWIN, "single-told"))
    oracle, twin = r["followers"]["oracle"], r["followers"][TWIN]
    assert twin["episodes"] == oracle["episodes"]  # the same path, step for step
    p = twin["paired_vs_oracle"]
    assert (p["n"], p["mean"], p["std"], p["ci_low"], p["ci_high"]) == (4, 0.0, 0.0, 0.0, 0.0)
    assert p["same_path"] == 4
    # Other Q-tables drive elsewhere, so equal paths are not what every Follower gets.
    assert r["followers"]["single-told"]["episodes"]["final"] != oracle["episodes"]["final"]
    assert r["followers"]["single-told"]["paired_vs_oracle"]["same_path"] < 4


@pytest.mark.parametrize(
    "kw, named",
    [
        ({"episodes": 0}, "episodes = 0"),
        ({"leader": "mine"}, "'mine'"),
        ({"state": "later"}, "'later'"),
        ({"epsilon": 1.5}, "epsilon = 1.5"),
        ({"followers": ("single-told",)}, "reference 'oracle'"),
        ({"leader_from": ""}, "leader_from"),
    ],
)
def test_a_bad_setting_is_refused_by_name(kw, named):
    with pytest.raises(ConfigError, match=named):
        Exp2EvalConfig(**kw)


def test_a_follower_or_leader_the_run_lacks_is_refused_by_name(run):
    with pytest.raises(ConfigError, match="'mmrl'"):
        _eval(run, episodes=1, followers=("oracle", "mmrl"))
    with pytest.raises(ConfigError, match="'ideal-observer'"):
        _eval(run, episodes=1, leader_from="ideal-observer")


def test_the_command_names_a_bad_value(run, tmp_path, capsys):
    assert cli.main(["exp2-eval", str(run), "--leader", "mine"]) == 2
    assert "'mine'" in capsys.readouterr().err
    assert cli.main(["exp2-eval", str(run), "--episodes", "0"]) == 2
    assert "--episodes = 0" in capsys.readouterr().err
    assert cli.main(["exp2-eval", str(tmp_path / "nowhere")]) == 2
    assert "nowhere: no such folder" in capsys.readouterr().err
    argv = ["exp2-eval", str(run), "--episodes", "1", "--followers", "oracle,single-told"]
    assert cli.main(argv) == 0
    assert "single-told" in capsys.readouterr().out
    assert (run / "eval-common-oracle-final.json").exists()


def test_fresh_deletes_an_evaluation_with_its_run(run, tmp_path):
    import shutil

    from ssrl.engine.runs import fresh_delete
    from ssrl.experiments.exp2 import EXP2

    shutil.copytree(run.parent, tmp_path / "root")  # with exp1/, which the run names relative
    copy = tmp_path / "root" / run.name
    evaluate_run(copy, Exp2EvalConfig(episodes=1, followers=("oracle",)))
    assert (copy / "eval-common-oracle-final.json").exists()
    fresh_delete(copy, EXP2.run_kind)  # refused if the run folder held a file it does not own
    assert not (copy / "eval-common-oracle-final.json").exists()


@pytest.fixture(scope="module")
def beside(run):
    """A run of the same experiment and seed as `run` with another Follower, as the baseline
    readings' sweep sits beside the benchmark's."""
    config = Exp2Config(
        seed=SEED,
        episodes=2,
        followers=("single-given",),
        from_dir=str(run.parent / "exp1"),
        segment_time_limit=3.0,
    )
    single = build_follower("single-given", truck.DEFAULT_GOALS, FollowerConfig(), 0)
    atomic_savez(run.parent / "exp1" / "follower_single-given.npz", single.state_dict())
    out = run.parent / "beside"
    run_exp2(config, out, workers=1, figures=False, quiet=True)
    return out


def test_followers_of_a_run_beside_play_the_same_episodes_under_its_leader(run, beside):
    names = ("oracle", "single-told", "single-given")
    r = evaluate_run(run, Exp2EvalConfig(episodes=3, followers=names), beside=[beside])
    f = r["followers"]
    assert list(f) == list(names) and f["single-given"]["run"] == "../beside"
    assert r["beside"] == ["../beside"]
    # Same start poses, and the oracle's planner leads the guest too.
    assert f["single-given"]["episodes"]["start"] == f["oracle"]["episodes"]["start"]
    assert f["single-given"]["leader_greedy_nodes"] == f["oracle"]["leader_greedy_nodes"]
    # The guest plays what it plays at home, with the same Leader: its episodes do not depend on
    # which run hosts the evaluation.
    alone = evaluate_run(
        beside,
        Exp2EvalConfig(
            episodes=3, leader="own", followers=("single-given",), reference="single-given"
        ),
        write=False,
    )
    own = FrozenPlanner(QPlanner.from_state_dict(load_npz(beside / "planner_single-given.npz")))
    if own.greedy_path() == f["oracle"]["leader_greedy_nodes"]:
        assert alone["followers"]["single-given"]["episodes"] == f["single-given"]["episodes"]
    assert (run / "eval-common-oracle-final-beside.json").exists()


def test_a_run_beside_must_be_the_same_experiment(run, beside, tmp_path):
    import shutil

    other = tmp_path / "other"
    shutil.copytree(beside, other)
    saved = json.loads((other / "config.json").read_text())
    saved["config"]["seed"] = SEED + 1
    (other / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ConfigError, match="differs in seed"):
        evaluate_run(run, Exp2EvalConfig(episodes=1, followers=("oracle",)), beside=[other])
    with pytest.raises(ConfigError, match="no Follower 'single-given' in this run"):
        evaluate_run(run, Exp2EvalConfig(episodes=1, followers=("oracle", "single-given")))
    with pytest.raises(ConfigError, match=r"'mmrl' in this run .* nor beside it \(single-given\)"):
        evaluate_run(run, Exp2EvalConfig(episodes=1, followers=("oracle", "mmrl")), beside=[beside])
    # The command matches a beside run to each run by seed, and says where there is none.
    assert cli.main(["exp2-eval", str(run), "--beside", str(other), "--episodes", "1"]) == 2


def test_a_sweep_folder_stands_for_its_seeds_though_it_has_a_config_of_its_own(tmp_path):
    from ssrl.studies.exp2_eval import run_folders

    sweep = tmp_path / "sweep"
    for seed in (10, 2):
        (sweep / f"seed{seed}").mkdir(parents=True)
        (sweep / f"seed{seed}" / "config.json").write_text("{}")
    (sweep / "config.json").write_text('{"experiment": "sweep-exp2"}')  # as sweeps write it
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")
    assert run_folders([sweep, run]) == [sweep / "seed2", sweep / "seed10", run]
    with pytest.raises(FileNotFoundError, match="neither an Exp2 run folder nor a sweep"):
        run_folders([tmp_path])


def test_the_summary_prints_saved_evaluations_as_the_run_did(run, tmp_path, capsys):
    r = evaluate_run(run, Exp2EvalConfig(episodes=2, followers=("oracle", "single-told")))
    saved = run / eval_name(Exp2EvalConfig(episodes=2, followers=("oracle", "single-told")))
    from ssrl.studies.exp2_eval import format_eval

    assert cli.main(["exp2-eval", "--summary", str(saved)]) == 0
    assert capsys.readouterr().out.strip() == format_eval([r], [str(saved)])
    assert cli.main(["exp2-eval", str(run), "--summary", str(saved)]) == 2
    assert "give no run folders" in capsys.readouterr().err
    assert cli.main(["exp2-eval"]) == 2


def test_lost_episodes_are_counted_by_the_segment_they_ended_in():
    from collections import Counter

    from ssrl.studies.exp2_eval import lost_in_segment

    episodes = {"success": "1000", "moves": ["U-R-R", "U-R-R", "U", ""]}
    assert lost_in_segment(episodes) == Counter({3: 1, 1: 1, 0: 1})
