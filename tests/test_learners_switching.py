"""Tests of the goal-switching network (paper section 4.3, eqs. 10-11)."""

import io
import math

import numpy as np
import pytest

from ssrl.learners import GoalSwitchingNetwork


def test_update_is_eq11_on_hand_numbers() -> None:
    net = GoalSwitchingNetwork(2, 3, inverse_temperature=2.0, lr=0.25)
    net.update(0, 1, 2.0)  # 0.25 * 2 + 0.75 * 0 = 0.5
    assert net.weights[0, 1] == 0.5
    net.update(0, 1, -1.0)  # 0.25 * -1 + 0.75 * 0.5 = 0.125
    assert net.weights[0, 1] == 0.125
    net.update(0, 0, 0.5)  # 0.125
    assert net.weights[0, 0] == 0.125
    np.testing.assert_array_equal(net.weights, [[0.125, 0.125, 0.0], [0.0, 0.0, 0.0]])


def test_probabilities_are_eq10_on_hand_numbers() -> None:
    net = GoalSwitchingNetwork(1, 3, inverse_temperature=2.0, lr=0.25)
    net.update(0, 0, 0.5)  # w = [0.125, 0, 0]
    net.update(0, 1, 2.0)  # w = [0.125, 0.5, 0]
    # B w = [0.25, 1.0, 0.0]; exp = [1.2840254167, 2.7182818285, 1.0], sum 5.0023072451.
    np.testing.assert_allclose(
        net.probabilities(0), [0.2566866355, 0.5434056117, 0.1999077528], rtol=1e-9
    )
    assert net.greedy(0) == 1


def test_zero_inverse_temperature_is_uniform_and_huge_weights_stay_finite() -> None:
    net = GoalSwitchingNetwork(1, 4, inverse_temperature=0.0, lr=1.0)
    net.update(0, 2, 1e300)
    np.testing.assert_array_equal(net.probabilities(0), np.full(4, 0.25))
    hot = GoalSwitchingNetwork.from_state_dict({**net.state_dict(), "inverse_temperature": 50.0})
    p = hot.probabilities(0)
    assert np.all(np.isfinite(p))
    np.testing.assert_array_equal(p, [0.0, 0.0, 1.0, 0.0])
    assert hot.select(0, np.random.default_rng(0)) == 2


def test_three_armed_bandit_learns_the_best_arm() -> None:
    # Arm means 0.2, 0.5, 0.8 with N(0, 0.1^2) noise. The fixed point of eq. 11 is w ~ means,
    # where eq. 10 with B = 20 gives the best arm 1 / (1 + exp(-6) + exp(-12)) = 0.9975.
    # init = 1.0 lies above every mean, so each arm is tried before it can be written off.
    # (Checked: p(best) > 0.9 after 300 pulls for each of 1000 seeds.)
    means = np.array([0.2, 0.5, 0.8])
    net = GoalSwitchingNetwork(1, 3, inverse_temperature=20.0, lr=0.1, init=1.0)
    rng = np.random.default_rng(2024)
    pulls = np.zeros(3, dtype=int)
    for _ in range(300):
        m = net.select(0, rng)
        pulls[m] += 1
        net.update(0, m, float(means[m] + 0.1 * rng.normal()))
    assert net.probabilities(0)[2] > 0.9
    assert net.greedy(0) == 2
    assert pulls[2] == pulls.max()
    np.testing.assert_allclose(net.weights[0, 2], 0.8, atol=0.1)


def test_add_reset_and_remove_rows() -> None:
    net = GoalSwitchingNetwork(0, 2, inverse_temperature=1.0, lr=0.5, init=0.25)
    assert net.n_situations == 0 and net.weights.shape == (0, 2)
    assert net.add_situation() == 0
    assert net.add_situation() == 1
    np.testing.assert_array_equal(net.weights, np.full((2, 2), 0.25))
    net.update(0, 0, 1.0)
    net.update(1, 1, -1.0)
    assert net.weights[1, 1] == -0.375
    net.reset_situation(1)
    np.testing.assert_array_equal(net.weights[1], [0.25, 0.25])
    assert net.weights[0, 0] == 0.625
    net.remove_last_situation()
    assert net.n_situations == 1
    np.testing.assert_array_equal(net.weights, [[0.625, 0.25]])
    net.remove_last_situation()
    with pytest.raises(ValueError, match="no situation to remove"):
        net.remove_last_situation()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"inverse_temperature": -1.0}, "inverse_temperature"),
        ({"inverse_temperature": math.inf}, "inverse_temperature"),
        ({"lr": 0.0}, "lr"),
        ({"lr": 1.01}, "lr"),
        ({"n_goals": 0}, "n_goals"),
        ({"n_situations": -1}, "n_situations"),
    ],
)
def test_construction_is_validated(kwargs: dict, match: str) -> None:
    args = {"n_situations": 2, "n_goals": 3, "inverse_temperature": 1.0, "lr": 0.1, **kwargs}
    with pytest.raises(ValueError, match=match):
        GoalSwitchingNetwork(**args)


def test_calls_are_validated_and_rejections_change_nothing() -> None:
    net = GoalSwitchingNetwork(2, 3, inverse_temperature=1.0, lr=0.1)
    with pytest.raises(ValueError, match=r"j must be in \[0, 2\), got 2"):
        net.update(2, 0, 1.0)
    with pytest.raises(ValueError, match=r"m must be in \[0, 3\), got 3"):
        net.update(0, 3, 1.0)
    with pytest.raises(ValueError, match="reward must be finite"):
        net.update(0, 0, math.nan)
    with pytest.raises(ValueError, match="j must be"):
        net.probabilities(-1)
    with pytest.raises(ValueError, match="j must be"):
        net.reset_situation(5)
    with pytest.raises(TypeError, match="Generator"):
        net.select(0, None)
    np.testing.assert_array_equal(net.weights, np.zeros((2, 3)))


def test_state_dict_round_trip() -> None:
    net = GoalSwitchingNetwork(1, 3, inverse_temperature=3.0, lr=0.2, init=-0.5)
    net.add_situation()
    net.update(1, 2, 4.0)
    buffer = io.BytesIO()
    np.savez(buffer, **net.state_dict())
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as loaded:
        copy = GoalSwitchingNetwork.from_state_dict(loaded)
    assert np.array_equal(copy.weights, net.weights)
    assert copy.state_dict().keys() == net.state_dict().keys()
    assert copy.add_situation() == 2
    np.testing.assert_array_equal(copy.weights[2], [-0.5, -0.5, -0.5])
    rng1, rng2 = np.random.default_rng(5), np.random.default_rng(5)
    assert [net.select(1, rng1) for _ in range(20)] == [copy.select(1, rng2) for _ in range(20)]
