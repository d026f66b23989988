"""`ssrl calibrate cusum`: the noise-model fit, the false-alarm bound and the fitted CUSUM."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic import drive

from ssrl.config import FollowerConfig
from ssrl.followers.cusum import CusumConfig, CusumSSRLFollower
from ssrl.followers.modular import SSRLFollower
from ssrl.studies import calibrate_cusum as cc
from ssrl.tasks import checkpoints as cp

# -- the fit ------------------------------------------------------------------------------------


def test_the_fit_recovers_a_known_sigma_from_gaussian_residuals():
    rng = np.random.default_rng(0)
    r = rng.normal(0.0, 0.07, 20_000)
    assert cc.fit_sigma(r) == pytest.approx(0.07, rel=0.02)
    nu, scale = cc.fit_student_t(r)
    assert nu > 30  # Gaussian data: a Student-t with many degrees of freedom
    assert scale == pytest.approx(0.07, rel=0.05)


def test_the_fit_recovers_a_known_ar1_coefficient_and_student_t():
    rng = np.random.default_rng(1)
    series = []
    for _ in range(50):
        w = 0.02 * rng.standard_t(3.0, 400)
        r = np.zeros_like(w)
        for t in range(1, len(w)):
            r[t] = 0.6 * r[t - 1] + w[t]
        series.append(r)
    assert cc.fit_ar1(series) == pytest.approx(0.6, abs=0.02)
    white = np.concatenate([s[1:] - 0.6 * s[:-1] for s in series])
    nu, scale = cc.fit_student_t(white)
    assert nu == pytest.approx(3.0, rel=0.2)
    assert scale == pytest.approx(0.02, rel=0.05)


# -- the bound on synthetic i.i.d. data ----------------------------------------------------------


def _iid_residuals(rng, steps, sigma=0.05, offset=0.05):
    """(steps, 2) residuals of a correct predictor (column 0) and one off by `offset`."""
    r = rng.normal(0.0, sigma, steps)
    return np.stack([r, r + offset], 1)


def test_the_iid_run_length_matches_a_simulated_one_and_lorden_holds():
    model = CusumConfig(sigma=0.05, drift=0.0, threshold=4.0)  # the true ratio of the data
    rng = np.random.default_rng(2)
    sample = cc.increments(_iid_residuals(rng, 20_000), 0, model)
    # A true log-likelihood ratio: E_0[e^LLR] = 1.
    assert np.mean(np.exp(sample)) == pytest.approx(1.0, abs=0.05)
    predicted = cc.iid_arl(sample, model.threshold, model.drift, 400_000, rng)
    fresh = cc.increments(_iid_residuals(np.random.default_rng(3), 400_000), 0, model)
    simulated = len(fresh) / cc.cusum_alarms(fresh, model.threshold, model.drift)
    assert predicted == pytest.approx(simulated, rel=0.15)
    assert simulated >= cc.wald_bound(model.threshold)  # Lorden: at least e^h
    # A wrong sigma (residuals twice as wide as the model says) breaks the bound.
    narrow = CusumConfig(sigma=0.025, drift=0.0, threshold=4.0)
    z = cc.increments(_iid_residuals(rng, 100_000), 0, narrow)
    assert len(z) / cc.cusum_alarms(z, 4.0, 0.0) < cc.wald_bound(4.0) / 2


def test_the_poisson_interval_brackets_the_rate():
    lo, hi = cc.poisson_interval(10_000, 10)
    assert lo < 1000 < hi
    assert cc.poisson_interval(100, 0)[1] == math.inf


# -- the fitted model in the Follower ------------------------------------------------------------


def test_config_validates_the_noise_model():
    with pytest.raises(ValueError, match="noise"):
        CusumConfig(noise="laplace")
    with pytest.raises(ValueError, match="nu"):
        CusumConfig(noise="student-t")
    with pytest.raises(ValueError, match="ar1"):
        CusumConfig(ar1=1.0)
    assert CusumConfig().plain and not CusumConfig(ar1=0.5).plain


def test_student_t_with_many_degrees_of_freedom_is_the_gaussian():
    r = np.linspace(-0.3, 0.3, 61)
    g = CusumConfig(sigma=0.05).log_likelihood(r)
    t = CusumConfig(sigma=0.05, noise="student-t", nu=1e9).log_likelihood(r)
    np.testing.assert_allclose(t, g, rtol=1e-6, atol=1e-9)


@pytest.fixture(scope="module")
def trained_ssrl():
    f = SSRLFollower(dict(cp.MOVES), FollowerConfig(), 0)
    drive(f, [0] * 400 + [1] * 400 + [0] * 300, seed=0)
    assert f.recognizer.n_situations == 2
    return f


def test_the_followers_fitted_statistic_is_the_offline_one(trained_ssrl):
    """The Follower's whitened Student-t CUSUM equals the calibration's replay of its residuals:
    the signs, the whitening and the ratio are the same computation. The Leader changes its
    mind after 30 steps and the threshold is out of reach, so the statistic grows."""
    model = CusumConfig(sigma=0.03, drift=0.0, threshold=1e9, noise="student-t", nu=2.0, ar1=0.5)
    f = cc._Recording.from_ssrl(trained_ssrl, model)
    f.log = []
    drive(f, [0] * 30 + [1] * 170, seed=4)
    before = np.array([s[0] for s in f.log])
    j = int(before[-1])
    assert np.all(before[1:] == j)  # no alarm: the current situation never moved
    r = np.array([s[1] for s in f.log])
    z = cc.increments(r, j, model)
    s = np.zeros(z.shape[1])
    for row in z[1:]:  # the first step chose j; the test runs from the second
        s = np.maximum(0.0, s + row)
    assert s.max() > 100.0
    np.testing.assert_allclose(np.delete(f._stat[: r.shape[1]], j), s, rtol=1e-9, atol=1e-12)


def test_a_gaussian_through_the_fitted_path_switches_as_the_plain_one(trained_ssrl):
    plain = CusumSSRLFollower.from_ssrl(trained_ssrl)
    fitted = CusumSSRLFollower.from_ssrl(
        trained_ssrl, CusumConfig(noise="student-t", nu=1e12, sigma=0.05)
    )
    schedule = [0] * 100 + [1] * 150 + [0] * 100
    a, b = drive(plain, schedule, seed=5), drive(fitted, schedule, seed=5)
    np.testing.assert_array_equal(a, b)
    assert plain.n_alarms == fitted.n_alarms > 0


def test_an_exp2_folder_from_before_the_noise_fields_reopens(tmp_path):
    import json

    from ssrl.experiments import exp2

    config = exp2.Exp2Config()
    exp2.EXP2.prepare_run_dir(tmp_path, config, fresh=False)
    path = tmp_path / "config.json"
    data = json.loads(path.read_text())
    for key in ("noise", "nu", "ar1"):
        del data["config"]["cusum"][key]
    path.write_text(json.dumps(data))
    assert not exp2.EXP2.prepare_run_dir(tmp_path, config, fresh=False)  # the same config
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="different config"):
        exp2.EXP2.prepare_run_dir(
            tmp_path, exp2.Exp2Config(cusum=CusumConfig(ar1=0.5)), fresh=False
        )
