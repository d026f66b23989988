"""Tests of the situation recognizer (paper section 4.1, eqs. 4-6 and cases 1-3)."""

import dataclasses
import io
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssrl.learners import Recognition, RecognizerConfig, SituationRecognizer, posterior

# ---------------------------------------------------------------------------------------------
# Eq. 5
# ---------------------------------------------------------------------------------------------


def test_posterior_matches_hand_computed_softmax() -> None:
    # e_bar = [0.1, 0.4, 1.0], sigma = 0.5, so 2 sigma^2 = 0.5 and the exponents are
    # [-0.2, -0.8, -2.0]: exp = [0.8187307531, 0.4493289641, 0.1353352832], sum 1.4033950004,
    # so P = exp / sum.
    p = posterior(np.array([0.1, 0.4, 1.0]), sigma=0.5)
    np.testing.assert_allclose(p, [0.5833929527, 0.3201728408, 0.0964342065], rtol=1e-9)


def test_posterior_of_equal_errors_is_uniform_and_of_nothing_is_empty() -> None:
    np.testing.assert_allclose(posterior(np.full(4, 7.0), 0.1), np.full(4, 0.25))
    assert posterior(np.empty(0), 1.0).shape == (0,)


@settings(max_examples=200, deadline=None)
@given(
    log_errors=st.lists(st.floats(-300.0, 300.0), min_size=1, max_size=8),
    log_sigma=st.floats(-6.0, 3.0),
)
def test_posterior_is_a_finite_distribution(log_errors: list[float], log_sigma: float) -> None:
    errors = 10.0 ** np.array(log_errors)
    p = posterior(errors, 10.0**log_sigma)
    assert p.shape == errors.shape
    assert np.all(np.isfinite(p))
    assert np.all(p >= 0.0)
    assert p.sum() == pytest.approx(1.0, abs=1e-12)
    # The smallest error is always (one of) the most probable situations.
    assert p[np.argmin(errors)] == p.max()


@pytest.mark.parametrize(
    ("errors", "sigma", "match"),
    [
        ([1.0, np.nan], 1.0, "avg_errors must be finite"),
        ([[1.0, 2.0]], 1.0, "one-dimensional"),
        ([1.0], 0.0, "sigma"),
        ([1.0], -1.0, "sigma"),
    ],
)
def test_posterior_validates(errors, sigma: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        posterior(np.array(errors), sigma)


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------

GOOD = {
    "sigma": 1.0,
    "delta_l": 0.05,
    "delta_u": 2.5,
    "decay": 0.1,
    "max_predictors": 4,
    "promote_steps": 10,
    "ridge": 1e-3,
}


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"sigma": 0.0}, r"RecognizerConfig\.sigma .*\(0\.0, inf\].*0\.0"),
        ({"sigma": -2.0}, r"RecognizerConfig\.sigma"),
        ({"sigma": math.inf}, r"RecognizerConfig\.sigma"),
        ({"delta_l": 3.0}, r"delta_l must be < delta_u, got delta_l=3\.0, delta_u=2\.5"),
        ({"delta_l": 2.5}, r"delta_l must be < delta_u"),
        ({"delta_l": 0.0}, r"RecognizerConfig\.delta_l"),
        ({"delta_u": math.nan}, r"RecognizerConfig\.delta_u"),
        ({"decay": 0.0}, r"RecognizerConfig\.decay .*\(0\.0, 1\.0\].*0\.0"),
        ({"decay": 1.5}, r"RecognizerConfig\.decay .*1\.5"),
        ({"max_predictors": 0}, r"RecognizerConfig\.max_predictors must be >= 1, got 0"),
        ({"max_predictors": 2.0}, r"RecognizerConfig\.max_predictors must be an integer"),
        ({"promote_steps": 0}, r"RecognizerConfig\.promote_steps must be >= 1, got 0"),
        ({"ridge": 0.0}, r"RecognizerConfig\.ridge"),
    ],
)
def test_config_validation_names_the_field(changes: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        RecognizerConfig(**{**GOOD, **changes})


def test_config_accepts_decay_one_and_normalises_types() -> None:
    cfg = RecognizerConfig(**{**GOOD, "decay": 1, "sigma": 2})
    assert cfg.decay == 1.0 and isinstance(cfg.decay, float) and isinstance(cfg.sigma, float)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.sigma = 3.0  # type: ignore[misc]


# ---------------------------------------------------------------------------------------------
# A synthetic two-regime system y = A_k phi + noise
# ---------------------------------------------------------------------------------------------
#
# phi is a random unit vector in R^3 and A_B - A_A = s Q with Q orthogonal, so the model of
# the wrong regime errs by exactly ||s Q phi||^2 = s^2 =: E (plus noise), whatever phi is, and
# the model of the right regime by about 3 * NOISE^2 ~ 3e-4. With decay lambda, after k samples
# of a new regime
#     e_bar(leaving model) ~ E (1 - (1 - lambda)^k),   e_bar(returning model) ~ E (1 - lambda)^k.

S = 2.0
E = S**2  # error of the wrong model
NOISE = 0.01
SEG = 400  # regime A for 400 steps, B for 400, A for 400, B for 400
SWITCHES = (SEG, 2 * SEG, 3 * SEG)
MARGIN = 2  # steps of slack for noise and the residual of the fitted predictors


def steps_until(fraction: float, decay: float) -> int:
    """Smallest k with (1 - decay)^k < fraction."""
    return math.floor(math.log(fraction) / math.log(1.0 - decay)) + 1


def make_stream(seed: int, n_segments: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    rng = np.random.default_rng(seed)
    a_a = rng.normal(size=(3, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    mats = [a_a, a_a + S * q]
    n = n_segments * SEG
    phis = rng.normal(size=(n, 3))
    phis /= np.linalg.norm(phis, axis=1, keepdims=True)
    regime = (np.arange(n) // SEG) % 2
    ys = np.einsum("nij,nj->ni", np.stack([mats[k] for k in regime]), phis)
    ys += NOISE * rng.normal(size=ys.shape)
    return phis, ys, regime, mats


def run(
    cfg: RecognizerConfig, phis: np.ndarray, ys: np.ndarray
) -> tuple[SituationRecognizer, list[Recognition], list[bool]]:
    rec = SituationRecognizer(cfg, 3, 3)
    out, ignore_changed = [], []
    for phi, y in zip(phis, ys, strict=True):
        before = rec.predictors
        r = rec.step(phi, y)
        out.append(r)
        if r.case == "ignore":
            after = rec.predictors
            ignore_changed.append(
                len(after) != len(before)
                or any(
                    not np.array_equal(p.weights, q.weights)
                    or not np.array_equal(p.inverse_gram, q.inverse_gram)
                    or p.n_samples != q.n_samples
                    for p, q in zip(before, after, strict=True)
                )
            )
    return rec, out, ignore_changed


def detection_step(results: list[Recognition], start: int, right: int) -> int:
    """Number of samples of the regime starting at ``start`` after which ``selected`` is
    ``right`` and stays so until the regime ends."""
    segment = [r.selected for r in results[start : start + SEG]]
    wrong = [i for i, sel in enumerate(segment) if sel != right]
    return wrong[-1] + 2 if wrong else 1


# Scenario 1: delta_u above E / 2. When a known regime returns, the two averaged errors cross
# at ~E/2 < delta_u, so j*'s e_bar never exceeds delta_u: no candidate is allocated, the
# returning predictor is selected from the crossing on and assimilates again once below
# delta_l. A new regime is detected when the old model's e_bar passes delta_u.
CFG1 = RecognizerConfig(**GOOD)  # delta_l 0.05, delta_u 2.5, decay 0.1, promote_steps 10
NEW_REGIME_BOUND = steps_until(1.0 - CFG1.delta_u / E, CFG1.decay)  # = 10
CROSSING_BOUND = steps_until(0.5, CFG1.decay)  # = 7
REASSIMILATE_BOUND = steps_until(CFG1.delta_l / E, CFG1.decay)  # = 42


@pytest.fixture(scope="module")
def scenario1():
    phis, ys, regime, mats = make_stream(seed=0)
    rec, results, ignore_changed = run(CFG1, phis, ys)
    return rec, results, ignore_changed, mats


def test_bounds_are_what_the_comments_say() -> None:
    assert (NEW_REGIME_BOUND, CROSSING_BOUND, REASSIMILATE_BOUND) == (10, 7, 42)
    assert E / 2 < CFG1.delta_u < E  # the premise of scenario 1


def test_two_regimes_give_exactly_two_predictors(scenario1) -> None:
    rec, results, _, mats = scenario1
    assert rec.n_situations == 2
    assert not rec.candidate_active
    assert sum(r.allocated for r in results) == 2
    assert sum(r.promoted for r in results) == 2
    assert not any(r.dropped for r in results)
    assert max(r.n_situations for r in results) == 2
    # Predictor 0 learned regime A and predictor 1 regime B.
    for predictor, a in zip(rec.predictors, mats, strict=True):
        np.testing.assert_allclose(predictor.weights.T, a, atol=0.01)


def test_first_regime_is_allocated_and_promoted(scenario1) -> None:
    _, results, _, _ = scenario1
    assert results[0].case == "allocate" and results[0].selected == 0
    promoted_at = next(i for i, r in enumerate(results) if r.promoted)
    # The first candidate starts at e_bar = delta_u and needs promote_steps below delta_l.
    assert promoted_at < SEG
    assert all(r.case == "candidate" for r in results[1:promoted_at])
    assert results[promoted_at].n_situations == 1
    assert all(r.case == "assimilate" and r.selected == 0 for r in results[promoted_at + 1 : SEG])


def test_new_regime_is_detected_within_bound(scenario1) -> None:
    _, results, _, _ = scenario1
    n = detection_step(results, SEG, right=1)
    assert n <= NEW_REGIME_BOUND + MARGIN
    allocation = results[SEG + n - 1]
    assert allocation.case == "allocate" and allocation.selected == 1
    # Case 2: the candidate starts as bad as the best existing model.
    assert allocation.candidate_avg_error == allocation.avg_errors[0] > CFG1.delta_u
    # Until then the sample was ignored (case 3), in between the thresholds.
    assert {r.case for r in results[SEG + 1 : SEG + n - 1]} == {"ignore"}


@pytest.mark.parametrize(("start", "right"), [(2 * SEG, 0), (3 * SEG, 1)])
def test_returning_regime_reuses_its_predictor_within_bound(scenario1, start, right) -> None:
    _, results, _, _ = scenario1
    segment = results[start : start + SEG]
    assert detection_step(results, start, right) <= CROSSING_BOUND + MARGIN
    assert not any(r.allocated or r.promoted or r.dropped for r in segment)
    first_assimilation = next(i for i, r in enumerate(segment) if r.case == "assimilate")
    assert first_assimilation + 1 <= REASSIMILATE_BOUND + MARGIN
    assert {r.case for r in segment[:first_assimilation]} == {"ignore"}
    assert all(r.case == "assimilate" for r in segment[first_assimilation:])


def test_all_cases_occur_and_case_3_changes_no_predictor(scenario1) -> None:
    _, results, ignore_changed, _ = scenario1
    assert {r.case for r in results} == {"allocate", "candidate", "assimilate", "ignore"}
    assert len(ignore_changed) > 0
    assert not any(ignore_changed)


def test_recognition_arrays_are_consistent(scenario1) -> None:
    _, results, _, _ = scenario1
    for r in results:
        n = r.n_situations
        assert r.errors.shape == r.avg_errors.shape == r.posterior.shape == (n,)
        if n:
            assert r.posterior.sum() == pytest.approx(1.0)
        candidate = not math.isnan(r.candidate_avg_error)
        assert (r.selected == n) == candidate
        if not candidate:
            assert r.selected == int(np.argmax(r.posterior))


# Scenario 2: delta_u below E / 2, so the leaving model's e_bar passes delta_u before the
# returning one's drops below it and a candidate is allocated. The candidate starts at
# e_bar ~ delta_u; the returning predictor reaches delta_l after REASSIMILATE_BOUND = 42 steps,
# while the candidate would need at least promote_steps = 60 more steps after reaching delta_l,
# so the returning predictor wins and the candidate is dropped.
CFG2 = RecognizerConfig(**{**GOOD, "delta_u": 0.5, "promote_steps": 60})


def test_candidate_is_dropped_when_a_known_regime_returns() -> None:
    assert CFG2.delta_u < E / 2
    assert CFG2.promote_steps > math.log(E / CFG2.delta_u) / CFG2.decay  # class docstring rule
    phis, ys, _, _ = make_stream(seed=1)
    rec, results, _ = run(CFG2, phis, ys)
    assert rec.n_situations == 2
    new_regime = steps_until(1.0 - CFG2.delta_u / E, CFG2.decay)  # = 2
    assert detection_step(results, SEG, right=1) <= new_regime + MARGIN
    for start, right in [(2 * SEG, 0), (3 * SEG, 1)]:
        segment = results[start : start + SEG]
        assert sum(r.allocated for r in segment) == 1
        drop = next(i for i, r in enumerate(segment) if r.dropped)
        assert drop + 1 <= REASSIMILATE_BOUND + MARGIN
        assert segment[drop].case == "assimilate" and segment[drop].selected == right
        assert not any(r.promoted for r in segment)
        assert detection_step(results, start, right) == drop + 1


def test_cap_one_predictor_reports_capped() -> None:
    cfg = RecognizerConfig(**{**GOOD, "max_predictors": 1})
    phis, ys, _, _ = make_stream(seed=2, n_segments=2)
    rec = SituationRecognizer(cfg, 3, 3)
    results = [rec.step(phi, y) for phi, y in zip(phis, ys, strict=True)]
    assert max(r.n_situations for r in results) == 1
    assert sum(r.allocated for r in results) == 1
    capped = [r for r in results if r.case == "capped"]
    assert len(capped) > SEG // 2
    assert all(r.selected == 0 and r.avg_errors[0] > cfg.delta_u for r in capped)


# ---------------------------------------------------------------------------------------------
# Persistence and input checks
# ---------------------------------------------------------------------------------------------


def assert_same_recognition(a: Recognition, b: Recognition) -> None:
    for field in dataclasses.fields(Recognition):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            assert np.array_equal(x, y), field.name
        elif isinstance(x, float) and math.isnan(x):
            assert math.isnan(y), field.name
        else:
            assert x == y, field.name


def assert_same_state(d1: dict, d2: dict) -> None:
    assert d1.keys() == d2.keys()
    for key in d1:
        assert np.array_equal(d1[key], d2[key]), key


@pytest.mark.parametrize("cfg", [CFG1, CFG2], ids=["scenario1", "candidate-dropped"])
def test_the_lean_step_is_the_step_less_the_recognition(cfg) -> None:
    """`_step_lean` (SSRL's Follower, every control step) returns what `_step` returns of the
    same step, selected, posterior, allocated and dropped, and leaves the same state."""
    phis, ys, _, _ = make_stream(seed=4, n_segments=4)
    full, lean = SituationRecognizer(cfg, 3, 3), SituationRecognizer(cfg, 3, 3)
    seen = set()
    for phi, y in zip(phis, ys, strict=True):
        r = full._step(phi, y)
        selected, post, allocated, dropped = lean._step_lean(phi, y)
        assert (selected, allocated, dropped) == (r.selected, r.allocated, r.dropped)
        assert np.array_equal(post, r.posterior) and not post.flags.writeable
        seen.update({r.case, "allocated"} if r.allocated else {r.case})
        seen.update({"dropped"} if r.dropped else set())
    assert_same_state(full.state_dict(), lean.state_dict())
    assert {"allocated", "assimilate", "ignore", "candidate"} <= seen  # the cases were there
    if cfg is CFG2:
        assert "dropped" in seen


@pytest.mark.parametrize("save_at", [0, 1, SEG + 20, SEG + 60, 2 * SEG + 30])
def test_state_dict_round_trip_then_continue_is_identical(save_at: int) -> None:
    phis, ys, _, _ = make_stream(seed=3, n_segments=3)
    # With this configuration a candidate is active at the save points after SEG, and at
    # SEG + 60 it is part-way through its promote_steps streak.
    cfg = CFG2
    reference = SituationRecognizer(cfg, 3, 3)
    ref_results = [reference.step(phi, y) for phi, y in zip(phis, ys, strict=True)]

    first = SituationRecognizer(cfg, 3, 3)
    for phi, y in zip(phis[:save_at], ys[:save_at], strict=True):
        first.step(phi, y)
    if save_at > SEG:
        assert first.candidate_active
    state = first.state_dict()
    if save_at == SEG + 60:
        assert 0 < state["candidate_streak"] < cfg.promote_steps
    buffer = io.BytesIO()
    np.savez(buffer, **state)
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as loaded:
        restored = SituationRecognizer.from_state_dict(loaded)
    assert_same_state(restored.state_dict(), state)

    for i in range(save_at, len(phis)):
        assert_same_recognition(restored.step(phis[i], ys[i]), ref_results[i])
    assert_same_state(restored.state_dict(), reference.state_dict())


def test_rejected_sample_leaves_recognizer_unchanged() -> None:
    phis, ys, _, _ = make_stream(seed=4, n_segments=1)
    rec = SituationRecognizer(CFG1, 3, 3)
    for phi, y in zip(phis[:50], ys[:50], strict=True):
        rec.step(phi, y)
    before = rec.state_dict()
    with pytest.raises(ValueError, match="phi must be finite"):
        rec.step(np.array([0.0, np.nan, 1.0]), ys[0])
    with pytest.raises(ValueError, match=r"y must have shape \(3,\)"):
        rec.step(phis[0], ys[0][:2])
    with pytest.raises(ValueError, match="overflow"):
        rec.step(np.full(3, 1e200), ys[0])
    assert_same_state(rec.state_dict(), before)


def test_recognizer_starts_empty() -> None:
    rec = SituationRecognizer(CFG1, 2, 1)
    assert rec.n_situations == 0 and not rec.candidate_active
    assert rec.avg_errors.shape == (0,) and rec.predictors == ()
    r = rec.step(np.array([1.0, 0.0]), np.array([1.0]))
    assert (r.case, r.selected, r.allocated, r.n_situations) == ("allocate", 0, True, 0)
    assert r.candidate_avg_error == CFG1.delta_u
    assert r.posterior.shape == (0,)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    max_predictors=st.integers(1, 3),
    decay=st.floats(0.05, 1.0),
    delta_u=st.floats(0.1, 5.0),
    promote_steps=st.integers(1, 20),
    n_regimes=st.integers(1, 5),
    segment=st.integers(5, 60),
)
def test_random_streams_never_exceed_the_cap(
    seed, max_predictors, decay, delta_u, promote_steps, n_regimes, segment
) -> None:
    rng = np.random.default_rng(seed)
    mats = rng.normal(scale=2.0, size=(n_regimes, 2, 3))
    cfg = RecognizerConfig(
        sigma=1.0,
        delta_l=delta_u / 20,
        delta_u=delta_u,
        decay=decay,
        max_predictors=max_predictors,
        promote_steps=promote_steps,
        ridge=1e-3,
    )
    regimes = rng.integers(n_regimes, size=8)
    rec = SituationRecognizer(cfg, 3, 2)
    for t in range(8 * segment):
        phi = rng.normal(size=3)
        y = mats[regimes[t // segment]] @ phi + 0.05 * rng.normal(size=2)
        r = rec.step(phi, y)
        assert r.n_situations == rec.n_situations <= max_predictors
        assert 0 <= r.selected <= r.n_situations
        assert r.selected < r.n_situations or rec.candidate_active
