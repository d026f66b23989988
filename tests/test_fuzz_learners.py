"""Property-based fuzzing of the learners: what tests/test_learners_*.py check on chosen
examples (or not at all), checked here on generated ones.

Already covered there and not repeated: eq. 5's posterior on errors 1e-300..1e300 with any
sigma, the recognizer's cap on random regime streams, ridge updates on collinear and constant
features, and a few fixed rejected inputs. Added here: the switching network's and Q-table's
probabilities for any weights and temperatures, the recognizer's posterior as `step` returns it
at input scales from tiny to huge, and "a rejected input changes nothing" for generated bad
inputs to every learner.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssrl.learners import GoalSwitchingNetwork, RecognizerConfig, SituationRecognizer
from ssrl.learners.predictors import LinearPredictor
from ssrl.learners.qlearning import QTable

# Any finite float, the extremes and subnormals included.
any_finite = st.floats(allow_nan=False, allow_infinity=False)
temperatures = st.one_of(st.just(0.0), st.floats(1e-300, 1e300), st.sampled_from([1e-6, 1.0, 20.0]))
non_finite = st.sampled_from([math.nan, math.inf, -math.inf])


def assert_distribution(p: np.ndarray, n: int) -> None:
    assert p.shape == (n,)
    assert np.all(np.isfinite(p)) and np.all(p >= 0.0)
    assert p.sum() == pytest.approx(1.0, abs=1e-12)


def same_state(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


# -- goal-switching network (eq. 10) ------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(weights=st.lists(any_finite, min_size=1, max_size=8), beta=temperatures)
def test_switching_probabilities_are_a_distribution_for_any_weights(weights, beta):
    net = GoalSwitchingNetwork(1, len(weights), beta, lr=0.1)
    net = GoalSwitchingNetwork.from_state_dict({**net.state_dict(), "weights": np.array([weights])})
    p = net.probabilities(0)
    assert_distribution(p, len(weights))
    # The most strongly connected goal is always among the most probable.
    assert p[int(np.argmax(weights))] == p.max()
    assert 0 <= net.select(0, np.random.default_rng(0)) < len(weights)


@settings(max_examples=100, deadline=None)
@given(
    rewards=st.lists(any_finite, min_size=1, max_size=30),
    lr=st.floats(1e-9, 1.0),
    beta=temperatures,
)
def test_switching_updates_stay_finite_and_bounded_by_the_rewards(rewards, lr, beta):
    # Eq. 11 is a convex combination of the old weight and R: never outside [min, max].
    net = GoalSwitchingNetwork(1, 2, beta, lr, init=0.0)
    for r in rewards:
        net.update(0, 0, r)
    w = net.weights[0, 0]
    assert math.isfinite(w)
    lo, hi = min(0.0, *rewards), max(0.0, *rewards)
    slack = 4 * sys.float_info.epsilon  # relative: rounding of the two products
    assert lo - slack * abs(lo) <= float(w) <= hi + slack * abs(hi)
    assert_distribution(net.probabilities(0), 2)


@settings(max_examples=100, deadline=None)
@given(
    j=st.integers(-5, 10),
    m=st.integers(-5, 10),
    reward=st.one_of(any_finite, non_finite, st.just("1.0"), st.just(None)),
)
def test_switching_rejected_updates_change_nothing(j, m, reward):
    net = GoalSwitchingNetwork(2, 3, 5.0, 0.5, init=0.25)
    net.update(1, 2, 0.75)
    before = net.state_dict()
    valid = 0 <= j < 2 and 0 <= m < 3 and isinstance(reward, float) and math.isfinite(reward)
    if valid:
        net.update(j, m, reward)
        return
    with pytest.raises(ValueError):
        net.update(j, m, reward)
    assert same_state(net.state_dict(), before)


# -- Q-table (eq. 9) ------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(values=st.lists(any_finite, min_size=1, max_size=10), beta=temperatures)
def test_q_probabilities_are_a_distribution_for_any_values(values, beta):
    q = QTable(1, len(values), lr=0.1, gamma=0.9)
    q = QTable.from_state_dict({**q.state_dict(), "values": np.array([values])})
    p = q.probabilities(0, beta)
    assert_distribution(p, len(values))
    assert p[int(np.argmax(values))] == p.max()


# -- predictor (eq. 4, ridge by RLS) ------------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    log_scale=st.floats(-150.0, 150.0),
    n=st.integers(1, 40),
    ridge=st.sampled_from([1e-6, 1e-2, 1.0]),
)
def test_predictor_updates_at_any_scale_are_finite_or_rejected_unchanged(seed, log_scale, n, ridge):
    rng = np.random.default_rng(seed)
    p = LinearPredictor(3, 2, ridge)
    scale = 10.0**log_scale
    for _ in range(n):
        phi = rng.normal(size=3) * scale
        phi[2] = phi[0]  # collinear columns too
        y = rng.normal(size=2) * scale
        before = p.state_dict()
        try:
            p.update(phi, y)
        except ValueError as e:
            assert "rejected" in str(e)
            assert same_state(p.state_dict(), before)
            continue
        assert np.all(np.isfinite(p.weights)) and np.all(np.isfinite(p.inverse_gram))
        assert np.array_equal(p.inverse_gram, p.inverse_gram.T)


@settings(max_examples=100, deadline=None)
@given(
    bad_index=st.integers(0, 4),
    bad=non_finite,
    shape=st.sampled_from(["ok", "short", "long", "2d"]),
)
def test_predictor_rejected_inputs_change_nothing(bad_index, bad, shape):
    rng = np.random.default_rng(1)
    p = LinearPredictor(3, 2, 0.1)
    for _ in range(5):
        p.update(rng.normal(size=3), rng.normal(size=2))
    before = p.state_dict()
    phi, y = rng.normal(size=3), rng.normal(size=2)
    sample = np.concatenate([phi, y])
    sample[bad_index] = bad
    phi, y = sample[:3], sample[3:]
    if shape == "short":
        phi = phi[:2]
    elif shape == "long":
        y = np.append(y, 0.0)
    elif shape == "2d":
        phi = phi[None, :]
    with pytest.raises(ValueError):
        p.update(phi, y)
    assert same_state(p.state_dict(), before)


# -- situation recognizer (eqs. 4-6) ------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    log_scale=st.floats(-150.0, 150.0),
    log_sigma=st.floats(-150.0, 150.0),
    max_predictors=st.integers(1, 4),
)
def test_recognizer_posterior_is_a_distribution_at_any_scale(
    seed, log_scale, log_sigma, max_predictors
):
    rng = np.random.default_rng(seed)
    cfg = RecognizerConfig(
        sigma=10.0**log_sigma,
        delta_l=0.05,
        delta_u=0.5,
        decay=0.2,
        max_predictors=max_predictors,
        promote_steps=3,
        ridge=1e-2,
    )
    rec = SituationRecognizer(cfg, 3, 1)
    mats = rng.normal(size=(3, 3))
    scale = 10.0**log_scale
    for t in range(60):
        phi = rng.normal(size=3) * scale
        y = np.array([mats[(t // 15) % 3] @ phi])  # three regimes, so the cap is exercised
        before = rec.state_dict()
        try:
            r = rec.step(phi, y)
        except ValueError as e:
            assert "overflow" in str(e) or "rejected" in str(e)
            assert same_state(rec.state_dict(), before)
            continue
        assert r.n_situations == rec.n_situations <= max_predictors
        if r.n_situations:
            assert_distribution(np.asarray(r.posterior), r.n_situations)
        assert np.all(np.isfinite(r.avg_errors))


@settings(max_examples=60, deadline=None)
@given(
    bad_index=st.integers(0, 3),
    bad=non_finite,
    warmup=st.integers(0, 40),
)
def test_recognizer_rejected_inputs_change_nothing(bad_index, bad, warmup):
    rng = np.random.default_rng(2)
    cfg = RecognizerConfig(
        sigma=0.5,
        delta_l=0.05,
        delta_u=0.5,
        decay=0.2,
        max_predictors=3,
        promote_steps=3,
        ridge=1e-2,
    )
    rec = SituationRecognizer(cfg, 3, 1)
    for _ in range(warmup):
        phi = rng.normal(size=3)
        rec.step(phi, np.array([phi.sum()]))
    before = rec.state_dict()
    sample = rng.normal(size=4)
    sample[bad_index] = bad
    with pytest.raises(ValueError, match="must be finite"):
        rec.step(sample[:3], sample[3:])
    assert same_state(rec.state_dict(), before)
