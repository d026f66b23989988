"""Tests of the locally linear predictor F^j (paper eq. 4, ridge regression by RLS)."""

import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssrl.learners import LinearPredictor


def closed_form_ridge(x: np.ndarray, y: np.ndarray, ridge: float) -> np.ndarray:
    return np.linalg.solve(x.T @ x + ridge * np.eye(x.shape[1]), x.T @ y)


def assert_same_state(a: LinearPredictor, b: LinearPredictor) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for key in sa:
        assert np.array_equal(sa[key], sb[key]), key


@pytest.mark.parametrize("n", [1, 10, 500])
@pytest.mark.parametrize("ridge", [1e-3, 0.5])
def test_rls_equals_closed_form_ridge(n: int, ridge: float) -> None:
    rng = np.random.default_rng(n)
    d, o = 6, 3
    x = rng.normal(size=(n, d))
    y = x @ rng.normal(size=(d, o)) + 0.1 * rng.normal(size=(n, o))
    p = LinearPredictor(d, o, ridge)
    for phi, target in zip(x, y, strict=True):
        p.update(phi, target)
    assert p.n_samples == n
    expected = closed_form_ridge(x, y, ridge)
    scale = np.abs(expected).max()
    np.testing.assert_allclose(p.weights, expected, rtol=1e-8, atol=1e-8 * scale)
    np.testing.assert_allclose(
        p.inverse_gram, np.linalg.inv(x.T @ x + ridge * np.eye(d)), rtol=1e-8, atol=1e-12
    )
    phi = rng.normal(size=d)
    np.testing.assert_allclose(p.predict(phi), expected.T @ phi, rtol=1e-8, atol=1e-8 * scale)


def test_fresh_predictor_predicts_zero_and_has_inverse_gram_identity_over_ridge() -> None:
    p = LinearPredictor(3, 2, ridge=4.0)
    assert p.n_samples == 0
    assert np.array_equal(p.predict(np.array([1.0, -2.0, 3.0])), np.zeros(2))
    assert np.array_equal(p.inverse_gram, np.eye(3) / 4.0)


def test_learns_known_linear_map_from_noiseless_data() -> None:
    rng = np.random.default_rng(1)
    a = np.array([[1.5, -2.0, 0.25, 3.0], [0.0, 0.5, -1.0, 2.0]])  # y = A phi
    p = LinearPredictor(4, 2, ridge=1e-9)
    for _ in range(200):
        phi = rng.uniform(-1.0, 1.0, size=4)
        p.update(phi, a @ phi)
    np.testing.assert_allclose(p.weights.T, a, atol=1e-6)
    for _ in range(20):
        phi = rng.uniform(-2.0, 2.0, size=4)
        np.testing.assert_allclose(p.predict(phi), a @ phi, atol=1e-6)
        assert p.error(phi, a @ phi) < 1e-10


def test_error_is_squared_norm_of_residual_eq4() -> None:
    p = LinearPredictor(2, 2, ridge=1.0)
    p.update(np.array([1.0, 0.0]), np.array([2.0, 4.0]))
    # One sample with ridge 1: W = phi y^T / (1 + phi^T phi) = [[1, 2], [0, 0]].
    np.testing.assert_allclose(p.weights, [[1.0, 2.0], [0.0, 0.0]])
    # F([1, 1]) = [1, 2]; y = [0, 5]; e = 1^2 + 3^2 = 10.
    assert p.error(np.array([1.0, 1.0]), np.array([0.0, 5.0])) == pytest.approx(10.0)


finite_scalars = st.floats(-1e3, 1e3, allow_nan=False, allow_subnormal=False)


@settings(max_examples=60, deadline=None)
@given(
    xs=st.lists(finite_scalars, min_size=1, max_size=150),
    ys=st.lists(finite_scalars, min_size=150, max_size=150),
    ridge=st.sampled_from([1e-6, 1e-3, 1.0]),
)
def test_stable_on_collinear_features(xs: list[float], ys: list[float], ridge: float) -> None:
    # Columns 0..2 are multiples of one another and column 3 is constant: X^T X is singular.
    p = LinearPredictor(4, 1, ridge)
    for x, y in zip(xs, ys, strict=False):
        p.update(np.array([x, 2.0 * x, -x, 1.0]), np.array([y]))
    probe = np.array([xs[0], 2.0 * xs[0], -xs[0], 1.0])
    assert np.all(np.isfinite(p.predict(probe)))
    assert np.all(np.isfinite(p.weights))
    assert np.array_equal(p.inverse_gram, p.inverse_gram.T)
    assert np.linalg.eigvalsh(p.inverse_gram).min() > 0.0


@settings(max_examples=30, deadline=None)
@given(
    ys=st.lists(finite_scalars, min_size=1, max_size=150),
    ridge=st.sampled_from([1e-6, 1e-3, 1.0]),
)
def test_stable_on_constant_features(ys: list[float], ridge: float) -> None:
    p = LinearPredictor(3, 1, ridge)
    phi = np.ones(3)
    for y in ys:
        p.update(phi, np.array([y]))
    pred = p.predict(phi)
    assert np.all(np.isfinite(pred))
    # With constant features the fit is the (ridge-shrunk) mean: 3 n / (3 n + ridge) * mean.
    n = len(ys)
    expected = 3.0 * n / (3.0 * n + ridge) * np.mean(ys)
    assert pred[0] == pytest.approx(expected, rel=1e-6, abs=1e-6)


@pytest.mark.parametrize(
    ("phi", "y", "match"),
    [
        ([1.0, np.nan, 0.0], [0.0, 0.0], r"phi must be finite.*indices \[1\]"),
        ([1.0, 0.0, 0.0], [np.inf, 0.0], r"y must be finite.*indices \[0\]"),
        ([1.0, 0.0], [0.0, 0.0], r"phi must have shape \(3,\), got shape \(2,\)"),
        ([[1.0, 0.0, 0.0]], [0.0, 0.0], r"phi must have shape \(3,\), got shape \(1, 3\)"),
        ([1.0, 0.0, 0.0], [0.0, 0.0, 0.0], r"y must have shape \(2,\), got shape \(3,\)"),
        (["a", "b", "c"], [0.0, 0.0], "phi must be a numeric array"),
    ],
)
def test_rejected_input_raises_and_leaves_state_unchanged(phi, y, match: str) -> None:
    rng = np.random.default_rng(2)
    p = LinearPredictor(3, 2, ridge=0.1)
    for _ in range(5):
        p.update(rng.normal(size=3), rng.normal(size=2))
    before = p.copy()
    with pytest.raises(ValueError, match=match):
        p.update(phi, y)
    assert_same_state(p, before)
    with pytest.raises(ValueError, match=match):
        p.error(phi, y)


def test_update_that_would_overflow_is_rejected_and_leaves_state_unchanged() -> None:
    # phi^T P phi overflows to inf, which would silently zero the gain.
    p = LinearPredictor(3, 2, ridge=0.1)
    p.update(np.array([1.0, 2.0, 3.0]), np.array([1.0, -1.0]))
    before = p.copy()
    with pytest.raises(ValueError, match="non-finite"):
        p.update(np.full(3, 1e200), np.zeros(2))
    assert_same_state(p, before)


@pytest.mark.parametrize("ridge", [0.0, -1.0, float("nan"), float("inf")])
def test_ridge_must_be_positive_and_finite(ridge: float) -> None:
    with pytest.raises(ValueError, match="ridge"):
        LinearPredictor(2, 1, ridge)


@pytest.mark.parametrize(("n_features", "n_outputs"), [(0, 1), (1, 0), (2.0, 1), (True, 1)])
def test_dimensions_must_be_positive_integers(n_features, n_outputs) -> None:
    with pytest.raises(ValueError, match="n_features|n_outputs"):
        LinearPredictor(n_features, n_outputs, 1.0)


def test_state_dict_round_trip_is_exact_and_continues_identically() -> None:
    rng = np.random.default_rng(3)
    p = LinearPredictor(4, 2, ridge=0.01)
    for _ in range(37):
        p.update(rng.normal(size=4), rng.normal(size=2))
    state = p.state_dict()
    assert all(isinstance(v, np.ndarray | int | float) for v in state.values())
    q = LinearPredictor.from_state_dict(state)
    assert_same_state(p, q)

    # Through an npz file, which stores scalars as 0-d arrays and must not need pickle.
    buffer = io.BytesIO()
    np.savez(buffer, **state)
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as loaded:
        r = LinearPredictor.from_state_dict(loaded)
    assert_same_state(p, r)

    for _ in range(20):
        phi, y = rng.normal(size=4), rng.normal(size=2)
        for pred in (p, q, r):
            pred.update(phi, y)
        assert np.array_equal(p.predict(phi), r.predict(phi))
    assert_same_state(p, q)
    assert_same_state(p, r)


def test_state_dict_is_a_copy_and_from_state_dict_validates_shapes() -> None:
    p = LinearPredictor(2, 1, ridge=1.0)
    state = p.state_dict()
    state["weights"][0, 0] = 99.0
    assert p.weights[0, 0] == 0.0
    state["inverse_gram"] = np.eye(3)
    with pytest.raises(ValueError, match="inverse_gram"):
        LinearPredictor.from_state_dict(state)
    del state["inverse_gram"]
    with pytest.raises(ValueError, match="missing key 'inverse_gram'"):
        LinearPredictor.from_state_dict(state)


def test_copy_is_independent() -> None:
    p = LinearPredictor(2, 1, ridge=1.0)
    q = p.copy()
    q.update(np.array([1.0, 2.0]), np.array([3.0]))
    assert p.n_samples == 0 and q.n_samples == 1
    assert np.array_equal(p.weights, np.zeros((2, 1)))


def test_views_are_read_only() -> None:
    p = LinearPredictor(2, 1, ridge=1.0)
    with pytest.raises(ValueError):
        p.weights[0, 0] = 1.0
    with pytest.raises(ValueError):
        p.inverse_gram[0, 0] = 1.0


def _long_run(n: int) -> None:
    rng = np.random.default_rng(4)
    d, o, ridge = 5, 2, 1e-4
    x = rng.normal(size=(n, d)) * np.array([1.0, 10.0, 0.1, 1.0, 1.0])
    x[:, 4] = 1.0  # constant (bias) feature, as the Follower's features will have
    y = x @ rng.normal(size=(d, o)) + 0.05 * rng.normal(size=(n, o))
    p = LinearPredictor(d, o, ridge)
    for phi, target in zip(x, y, strict=True):
        p._update(phi, target)
    expected = closed_form_ridge(x, y, ridge)
    np.testing.assert_allclose(p.weights, expected, rtol=1e-8, atol=1e-8 * np.abs(expected).max())
    assert np.array_equal(p.inverse_gram, p.inverse_gram.T)
    assert np.linalg.eigvalsh(p.inverse_gram).min() > 0.0


def test_long_run_stays_equal_to_closed_form() -> None:
    _long_run(20_000)


@pytest.mark.slow
def test_very_long_run_stays_equal_to_closed_form() -> None:
    _long_run(300_000)
