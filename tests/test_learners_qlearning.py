"""Tests of state discretisation and Q-learning (paper sections 4.2 and 5.1, eqs. 7-9)."""

import io
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssrl.learners import FOLLOWER_ACTIONS, FOLLOWER_DRIVE, FOLLOWER_STEER, QTable, StateDiscretizer

PI = math.pi

# ---------------------------------------------------------------------------------------------
# StateDiscretizer
# ---------------------------------------------------------------------------------------------


def test_discretizer_edges_and_size() -> None:
    d = StateDiscretizer(rho_max=5.0)  # the paper's 10 x 8 grid
    assert d.n_states == 80
    np.testing.assert_allclose(d.rho_edges, np.arange(11) * 0.5)
    np.testing.assert_allclose(d.alpha_edges, np.arange(-4, 5) * PI / 4)
    assert d.alpha_edges[4] == 0.0  # the two middle bins share the edge 0 exactly


@pytest.mark.parametrize(
    ("rho", "i_rho"),
    [(0.0, 0), (0.49, 0), (0.5, 1), (2.3, 4), (4.99, 9), (5.0, 9), (1e6, 9)],
)
def test_rho_bins(rho: float, i_rho: int) -> None:
    d = StateDiscretizer(rho_max=5.0)
    assert d.index(rho, 0.1) == i_rho * 8 + 4


@pytest.mark.parametrize(
    ("alpha", "i_alpha"),
    [
        (0.0, 4),  # straight ahead: first bin right of the middle edge
        (-1e-9, 3),
        (1e-9, 4),
        (PI / 4 - 0.01, 4),
        (PI / 4 + 0.01, 5),
        (-PI / 2 - 0.01, 1),
        (3 * PI / 4 + 0.01, 7),
        (-PI, 0),
        (PI, 0),  # wraps to -pi
        (PI - 1e-9, 7),
        (2 * PI + 0.1, 4),  # wraps to 0.1
        (-2 * PI - 0.1, 3),  # wraps to -0.1
        (5 * PI / 2 + 0.01, 6),  # wraps to pi/2 + 0.01
        (-7 * PI / 2 + 0.01, 6),  # wraps to pi/2 + 0.01
    ],
)
def test_alpha_bins_with_wrap_around(alpha: float, i_alpha: int) -> None:
    d = StateDiscretizer(rho_max=5.0)
    assert d.index(0.0, alpha) == i_alpha
    assert d.index(3.2, alpha) == 6 * 8 + i_alpha


@settings(max_examples=300, deadline=None)
@given(
    rho=st.floats(0.0, 1e9),
    alpha=st.floats(-1e6, 1e6),
)
def test_index_is_in_range_and_wrap_is_in_half_open_interval(rho: float, alpha: float) -> None:
    d = StateDiscretizer(rho_max=5.0)
    wrapped = StateDiscretizer.wrap_angle(alpha)
    assert -PI <= wrapped < PI
    assert math.isclose(math.cos(wrapped), math.cos(alpha), abs_tol=1e-6)
    assert 0 <= d.index(rho, alpha) < d.n_states


def test_tiny_negative_angle_never_wraps_to_plus_pi() -> None:
    assert StateDiscretizer.wrap_angle(-1e-300) < PI
    assert StateDiscretizer.wrap_angle(-PI - 4e-16) < PI


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rho_max": 0.0}, "rho_max"),
        ({"rho_max": 5.0, "n_rho": 0}, "n_rho"),
        ({"rho_max": 5.0, "n_alpha": 7}, "n_alpha must be even"),
    ],
)
def test_discretizer_validates_construction(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        StateDiscretizer(**kwargs)


@pytest.mark.parametrize(
    ("rho", "alpha", "match"),
    [(-0.1, 0.0, "rho"), (math.nan, 0.0, "rho"), (1.0, math.inf, "alpha")],
)
def test_discretizer_validates_state(rho: float, alpha: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        StateDiscretizer(rho_max=5.0).index(rho, alpha)


def test_follower_action_set_is_the_steer_major_product() -> None:
    assert FOLLOWER_STEER == (-PI / 4, -PI / 8, 0.0, PI / 8, PI / 4)
    assert FOLLOWER_DRIVE == (0.0, 3.0)
    assert FOLLOWER_ACTIONS.shape == (10, 2)
    np.testing.assert_array_equal(FOLLOWER_ACTIONS[0], [-PI / 4, 0.0])
    np.testing.assert_array_equal(FOLLOWER_ACTIONS[1], [-PI / 4, 3.0])
    np.testing.assert_array_equal(FOLLOWER_ACTIONS[4], [0.0, 0.0])
    np.testing.assert_array_equal(FOLLOWER_ACTIONS[9], [PI / 4, 3.0])
    with pytest.raises(ValueError):
        FOLLOWER_ACTIONS[0, 0] = 1.0


# ---------------------------------------------------------------------------------------------
# QTable
# ---------------------------------------------------------------------------------------------


def q_with(values: np.ndarray, lr: float = 0.5, gamma: float = 0.9) -> QTable:
    values = np.asarray(values, dtype=float)
    q = QTable(values.shape[0], values.shape[1], lr=lr, gamma=gamma)
    return QTable.from_state_dict({**q.state_dict(), "values": values})


def test_update_is_eq7_on_hand_numbers() -> None:
    q = q_with([[1.0, 2.0], [3.0, -1.0]], lr=0.5, gamma=0.9)
    # td = r + gamma max Q(s', .) - Q(s, a) = 1 + 0.9 * 3 - 2 = 1.7; Q <- 2 + 0.5 * 1.7.
    assert q.update(0, 1, 1.0, 1, terminal=False) == pytest.approx(1.7)
    assert q.values[0, 1] == pytest.approx(2.85)
    # Terminal: V(s') = 0, td = 1 - 2.85.
    assert q.update(0, 1, 1.0, 1, terminal=True) == pytest.approx(-1.85)
    assert q.values[0, 1] == pytest.approx(2.85 - 0.925)
    np.testing.assert_array_equal(q.values[1], [3.0, -1.0])  # nothing else moved


def test_q_learning_converges_on_a_deterministic_chain() -> None:
    # States 0..3 and terminal goal 4; action 0 = left (stays at 0 from 0), 1 = right.
    # Reward 1 on entering 4, else 0. With gamma = 0.9: V*(s) = gamma^(3 - s), and
    # Q*(s, right) = gamma^(3 - s) = [0.729, 0.81, 0.9, 1.0],
    # Q*(s, left) = gamma V*(max(s - 1, 0)) = [0.6561, 0.6561, 0.729, 0.81].
    q_star = np.array([[0.6561, 0.729], [0.6561, 0.81], [0.729, 0.9], [0.81, 1.0]])
    q = QTable(n_states=5, n_actions=2, lr=0.5, gamma=0.9)
    rng = np.random.default_rng(0)
    for _ in range(4000):
        s, a = int(rng.integers(4)), int(rng.integers(2))
        s_next = max(s - 1, 0) if a == 0 else s + 1
        q.update(s, a, 1.0 if s_next == 4 else 0.0, s_next, terminal=s_next == 4)
    np.testing.assert_allclose(q.values[:4], q_star, atol=1e-3)
    assert [q.greedy(s) for s in range(4)] == [1, 1, 1, 1]


def test_greedy_breaks_ties_by_lowest_index() -> None:
    q = q_with([[0.0, 5.0, 5.0, 1.0]])
    assert q.greedy(0) == 1
    assert QTable(1, 3, lr=0.1, gamma=0.5).greedy(0) == 0


def test_boltzmann_frequencies_match_eq9() -> None:
    row = np.array([1.0, 0.5, 0.0, -1.0, 2.0])
    beta = 1.5
    expected = np.exp(beta * row) / np.exp(beta * row).sum()  # eq. 9 with the exp restored
    q = q_with(row[None, :])
    np.testing.assert_allclose(q.probabilities(0, beta), expected, rtol=1e-12)
    rng = np.random.default_rng(12345)
    n = 20_000
    counts = np.bincount([q.boltzmann(0, beta, rng) for _ in range(n)], minlength=5)
    # Each count is Binomial(n, p): allow 4 standard deviations.
    tolerance = 4.0 * np.sqrt(n * expected * (1.0 - expected))
    assert np.all(np.abs(counts - n * expected) <= tolerance), (counts, n * expected)


def test_beta_zero_is_uniform() -> None:
    q = q_with([[1e308, -1e308, 0.0, 3.0]])  # spread beyond float range must not matter
    np.testing.assert_array_equal(q.probabilities(0, 0.0), np.full(4, 0.25))
    rng = np.random.default_rng(7)
    counts = np.bincount([q.boltzmann(0, 0.0, rng) for _ in range(4000)], minlength=4)
    assert np.all(np.abs(counts - 1000) <= 4.0 * np.sqrt(4000 * 0.25 * 0.75))


@pytest.mark.parametrize("beta", [1.0, 1e3, 1e300])
def test_huge_q_values_give_finite_probabilities(beta: float) -> None:
    q = q_with([[1e300, -1e300, 5e299, 1e300 * (1 - 1e-15)]])
    p = q.probabilities(0, beta)
    assert np.all(np.isfinite(p)) and np.all(p >= 0.0)
    assert p.sum() == pytest.approx(1.0)
    assert p[0] == p.max()
    assert q.boltzmann(0, beta, np.random.default_rng(0)) in {0, 3}


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lr": 0.0}, "lr"),
        ({"lr": 1.5}, "lr"),
        ({"gamma": 1.0}, "gamma"),
        ({"gamma": -0.1}, "gamma"),
        ({"n_states": 0}, "n_states"),
        ({"init": math.nan}, "init"),
    ],
)
def test_qtable_validates_construction(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        QTable(**{"n_states": 3, "n_actions": 2, "lr": 0.1, "gamma": 0.9, **kwargs})


def test_qtable_validates_calls_and_rejects_without_change() -> None:
    q = QTable(3, 2, lr=0.1, gamma=0.9)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"s must be in \[0, 3\), got 3"):
        q.update(3, 0, 0.0, 0, False)
    with pytest.raises(ValueError, match=r"a must be in \[0, 2\), got -1"):
        q.update(0, -1, 0.0, 0, False)
    with pytest.raises(ValueError, match="s_next"):
        q.update(0, 0, 0.0, 5, False)
    with pytest.raises(ValueError, match="r must be finite"):
        q.update(0, 0, math.nan, 0, False)
    with pytest.raises(ValueError, match="integer index"):
        q.greedy(1.0)
    with pytest.raises(ValueError, match="beta"):
        q.probabilities(0, -1.0)
    with pytest.raises(ValueError, match="beta"):
        q.boltzmann(0, math.inf, rng)
    with pytest.raises(TypeError, match="Generator"):
        q.boltzmann(0, 1.0, np.random.RandomState(0))
    np.testing.assert_array_equal(q.values, np.zeros((3, 2)))
    with pytest.raises(ValueError):
        q.values[0, 0] = 1.0


def test_qtable_state_dict_round_trip() -> None:
    q = QTable(4, 3, lr=0.3, gamma=0.95, init=0.5)
    rng = np.random.default_rng(1)
    for _ in range(50):
        q.update(int(rng.integers(4)), int(rng.integers(3)), float(rng.normal()), 2, False)
    buffer = io.BytesIO()
    np.savez(buffer, **q.state_dict())
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as loaded:
        r = QTable.from_state_dict(loaded)
    assert np.array_equal(r.values, q.values)
    assert (r.lr, r.gamma, r.n_states, r.n_actions) == (0.3, 0.95, 4, 3)
    assert q.update(1, 1, 1.0, 3, False) == r.update(1, 1, 1.0, 3, False)
    with pytest.raises(ValueError, match="values"):
        QTable.from_state_dict({**q.state_dict(), "values": np.zeros((2, 3))})
