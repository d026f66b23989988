"""`ssrl-bocpd`: the run-length posterior on synthetic error streams, the Follower's saving and
resuming, and a tiny Experiment 1 with switching blocks."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import drive

from ssrl.config import FollowerConfig
from ssrl.experiments import exp2
from ssrl.experiments.exp1 import Exp1Config, run_exp1
from ssrl.followers.bocpd import BocpdConfig, BocpdDetector, BocpdSSRLFollower
from ssrl.followers.registry import FOLLOWERS, load_follower
from ssrl.learners.bocpd import RunLengthPosterior, gaussian_log_lik
from ssrl.storage import atomic_savez, load_npz

SIGMA = 0.07  # residual scale of the synthetic streams, (rad/s)
OFFSETS = np.array([0.0, 0.2, 0.28])  # the three predictors' outputs relative to predictor 0


def _errors(truth: np.ndarray, seed: int) -> np.ndarray:
    """Squared errors of three predictors whose outputs differ by OFFSETS; `truth[t]` is the
    right one at step t, its residual N(0, SIGMA^2)."""
    rng = np.random.default_rng(seed)
    res = rng.normal(0.0, SIGMA, len(truth))
    return (res[:, None] - (OFFSETS[None, :] - OFFSETS[truth][:, None])) ** 2


def test_run_length_posterior_detects_a_change_within_a_few_steps():
    for seed in range(5):
        truth = np.array([0] * 150 + [1] * 100)
        post = RunLengthPosterior(hazard=0.01, max_run=100)
        short, best = [], []
        for e in _errors(truth, seed):
            post.update(gaussian_log_lik(e, SIGMA))
            short.append(post.change_probability(5))
            best.append(int(np.argmax(post.model_posterior())))
        assert abs(post.run_length().sum() - 1.0) < 1e-12
        assert len(post.run_length()) == 100  # truncated
        after = np.flatnonzero(np.array(short[150:]) > 0.5)
        assert after.size and after[0] <= 5, (seed, after[:3])
        assert np.mean(np.array(best[150 + 6 :]) == 1) >= 0.95, seed  # 2 is 1.1 sigma off
        assert max(short[20:150]) < 0.5  # no change believed before the change


def test_no_false_alarm_on_a_stationary_stream_at_the_stated_hazard():
    hazard = 0.01
    truth = np.zeros(3000, dtype=np.int64)
    post = RunLengthPosterior(hazard=hazard, max_run=200)
    p_new = []
    det = BocpdDetector(BocpdConfig(hazard=hazard, sigma_init=SIGMA, sigma_min=SIGMA))
    j = 0
    for e in _errors(truth, 7):
        post.update(gaussian_log_lik(e, SIGMA))
        p_new.append(post.run_length()[0])
        j = det.step(e.tolist(), j)
    # Under the model P(r = 1) averages to H over data with changes; without any it is below.
    assert np.mean(p_new[10:]) <= 1.5 * hazard
    assert det.n_alarms == 0 and j == 0


def test_detector_follows_a_switching_stream_and_resizes():
    truth = np.array([0] * 100 + [2] * 100 + [0] * 100)
    det = BocpdDetector(BocpdConfig(sigma_init=SIGMA, sigma_min=SIGMA))
    sel, j = [], 0
    for e in _errors(truth, 3):
        j = det.step(e.tolist(), j)
        sel.append(j)
    sel = np.array(sel)
    assert 2 <= det.n_alarms <= 4  # 0 -> 2 may pass through 1, which lies between them
    assert set(sel[120:200].tolist()) == {2} and set(sel[220:].tolist()) == {0}
    assert np.flatnonzero(sel[100:] == 2)[0] <= 5 and np.flatnonzero(sel[200:] == 0)[0] <= 5
    det.posterior.resize(4)  # a candidate: prior share in every run
    np.testing.assert_allclose(np.exp(det.posterior.log_w).sum(1), 1.0)
    det.posterior.resize(3)
    np.testing.assert_allclose(np.exp(det.posterior.log_w).sum(1), 1.0)


def test_config_is_checked():
    with pytest.raises(ValueError, match="hazard"):
        BocpdConfig(hazard=0.0)
    with pytest.raises(ValueError, match="threshold"):
        BocpdConfig(threshold=1.0)


def test_follower_is_registered_and_resumes_bit_identically(tmp_path):
    assert FOLLOWERS["ssrl-bocpd"] is BocpdSSRLFollower
    assert "ssrl-bocpd" in exp2.RECOGNIZERS and exp2.base_file("ssrl-bocpd") == "ssrl"
    goals = {"a": (0.0, 5.0), "b": (5.0, 0.0)}
    f = BocpdSSRLFollower(goals, FollowerConfig(), 0)
    sits = drive(f, [0] * 300 + [1] * 300, seed=0)
    assert f.recognizer.n_situations == 2 and len(set(sits[-100:].tolist())) == 1
    atomic_savez(tmp_path / "f.npz", f.state_dict())
    g = load_follower(tmp_path / "f.npz")
    assert type(g) is BocpdSSRLFollower
    a, b = f.state_dict(), g.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    schedule = [1] * 50 + [0] * 100
    assert drive(f, schedule, 5, 1).tolist() == drive(g, schedule, 5, 1).tolist()
    for k, v in f.state_dict().items():
        np.testing.assert_array_equal(v, g.state_dict()[k], err_msg=k)
    # from_ssrl keeps the trained SSRL's learning and replaces only the selection.
    h = BocpdSSRLFollower.from_ssrl(g, BocpdConfig(hazard=0.05))
    assert h.bocpd.hazard == 0.05 and h.recognizer.n_situations == 2
    assert load_npz(tmp_path / "f.npz")["bocpd.config"].shape == ()


def test_follower_runs_a_tiny_exp1_with_switching_blocks(tmp_path):
    config = Exp1Config(
        schedule=("up", "right"),
        trials_per_phase=3,
        checkpoint_every=2,
        followers=("ssrl-bocpd",),
        switch_every=(1,),
        trials_per_k=3,
        mid_trial_trials=2,
    )
    summary = run_exp1(config, tmp_path, workers=1, quiet=True, figures=False)
    ks = [(e["follower"], e["k"]) for e in summary["switching"]]
    assert ("ssrl-bocpd", 1) in ks and ("ssrl-bocpd", "mid") in ks
    k1 = next(e for e in summary["switching"] if e["k"] == 1)
    assert "false_switch_rate" in k1 and k1["n_switches"] >= 2
    assert (tmp_path / "follower_ssrl-bocpd.npz").exists()
