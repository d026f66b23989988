"""The learners' fast paths against slow, obviously-correct reference implementations.

The hot path of a decision (recognizer step, RLS update, discretizer, Boltzmann selection,
Q update) skips re-validating its inputs, stacks every predictor's state into one product,
works in place and on Python floats where numpy's per-call overhead dominates. The references
here are the textbook forms written plainly (np.outer, np.searchsorted, np.cumsum, np.exp, a
fresh array per operation), and each test drives both on fixed synthetic data. Discrete
outcomes (the recognizer's case and selection, the discretizer's cell, every sampled action and
goal) must be equal; the numbers may differ by rounding only, because the fast paths regroup
the same arithmetic (one matrix-vector product for all predictors, the RLS downdate as one
rank-one product of the block [P; W^T], math.exp instead of numpy's exp), so they are compared
with a relative tolerance of `RTOL` = 1e-9 of the largest entry (observed: about 1e-13). The
RLS reference is also checked against the closed-form ridge solution, so it is not merely a
copy of the code under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ssrl.config import FollowerConfig
from ssrl.followers.base import FollowerObservation, TrialOutcome
from ssrl.followers.modular import FOLLOWERS, predictor_features
from ssrl.learners import (
    GoalSwitchingNetwork,
    LinearPredictor,
    QTable,
    RecognizerConfig,
    SituationRecognizer,
    StateDiscretizer,
    posterior,
)
from ssrl.learners.qlearning import FOLLOWER_ACTIONS

RTOL = 1e-9  # regrouped arithmetic: rounding only (see the module docstring)


def assert_close(actual, expected, rtol: float = RTOL) -> None:
    """Equal up to rounding: within rtol of each entry plus rtol of the largest entry."""
    expected = np.asarray(expected, dtype=np.float64)
    scale = float(np.max(np.abs(expected), initial=0.0))
    np.testing.assert_allclose(actual, expected, rtol=rtol, atol=rtol * scale)


# -- references ----------------------------------------------------------------------------


class RefRLS:
    """Recursive least squares exactly as the textbook writes it."""

    def __init__(self, d: int, k: int, ridge: float) -> None:
        self.W = np.zeros((d, k))
        self.P = np.eye(d) / ridge

    def error(self, phi, y) -> float:
        r = y - self.W.T @ phi
        return float(r @ r)

    def update(self, phi, y) -> None:
        u = self.P @ phi
        denom = max(1.0 + float(phi @ u), 1.0)
        gain = u / denom
        residual = y - self.W.T @ phi
        self.W = self.W + np.outer(gain, residual)
        P = self.P - np.outer(u, gain)
        self.P = 0.5 * (P + P.T)


def ref_posterior(e, sigma):
    e = np.asarray(e, dtype=np.float64)
    exponent = (e - e.min()) / sigma / sigma / 2.0
    w = np.exp(-exponent)
    return w / w.sum()


def ref_boltzmann(values, beta):
    if beta == 0.0:
        return np.full(values.shape, 1.0 / values.size)
    w = np.exp(beta * (values - values.max()))
    return w / w.sum()


def ref_sample(p, rng) -> int:
    cdf = np.cumsum(p)
    return min(int(np.searchsorted(cdf, rng.random() * cdf[-1], side="right")), p.size - 1)


def ref_index(rho_max, n_rho, n_alpha, rho, alpha) -> int:
    rho_edges = np.linspace(0.0, rho_max, n_rho + 1)
    alpha_edges = np.linspace(-math.pi, math.pi, n_alpha + 1)
    alpha = (alpha + math.pi) % (2.0 * math.pi) - math.pi
    if alpha >= math.pi:
        alpha -= 2.0 * math.pi
    i_rho = min(int(np.searchsorted(rho_edges, rho, side="right")) - 1, n_rho - 1)
    i_alpha = min(max(int(np.searchsorted(alpha_edges, alpha, side="right")) - 1, 0), n_alpha - 1)
    return i_rho * n_alpha + i_alpha


class RefRecognizer:
    """The hypothesis tests of section 4.1 as the SituationRecognizer docstring states them."""

    def __init__(self, cfg: RecognizerConfig, d: int, k: int) -> None:
        self.cfg, self.d, self.k = cfg, d, k
        self.preds: list[RefRLS] = []
        self.avg = np.empty(0)
        self.cand: RefRLS | None = None
        self.cand_avg = 0.0
        self.streak = 0

    def step(self, phi, y):
        c, lam = self.cfg, self.cfg.decay
        errors = np.array([p.error(phi, y) for p in self.preds], dtype=np.float64)
        avg = (1.0 - lam) * self.avg + lam * errors
        cand_err = self.cand.error(phi, y) if self.cand is not None else 0.0
        cand_avg = (1.0 - lam) * self.cand_avg + lam * cand_err
        if not self.preds and self.cand is None:
            self.cand = RefRLS(self.d, self.k, c.ridge)
            self.cand.update(phi, y)
            cand_avg, self.streak, selected, case = c.delta_u, 0, 0, "allocate"
        elif self.cand is not None:
            if self.preds and avg.min() < c.delta_l:
                selected = int(np.argmin(avg))
                self.preds[selected].update(phi, y)
                self.cand, self.streak, case = None, 0, "assimilate"
            else:
                self.cand.update(phi, y)
                self.streak = self.streak + 1 if cand_avg < c.delta_l else 0
                selected, case = len(self.preds), "candidate"
                if self.streak >= c.promote_steps:
                    self.preds.append(self.cand)
                    errors, avg = np.append(errors, cand_err), np.append(avg, cand_avg)
                    self.cand, self.streak = None, 0
        else:
            selected = int(np.argmin(avg))
            if avg[selected] < c.delta_l:
                self.preds[selected].update(phi, y)
                case = "assimilate"
            elif avg[selected] > c.delta_u:
                if len(self.preds) < c.max_predictors:
                    self.cand = RefRLS(self.d, self.k, c.ridge)
                    self.cand.update(phi, y)
                    cand_avg, self.streak = float(avg[selected]), 0
                    selected, case = len(self.preds), "allocate"
                else:
                    case = "capped"
            else:
                case = "ignore"
        self.avg = avg
        self.cand_avg = cand_avg if self.cand is not None else 0.0
        post = ref_posterior(avg, c.sigma) if avg.size else np.empty(0)
        return errors, avg, post, selected, case


def regime_stream(n: int, seed: int, d: int = 7, scale: float = 1.0):
    """Samples (phi, y) from a few linear regimes that switch every 150 steps, with noise."""
    rng = np.random.default_rng(seed)
    truths = rng.normal(0.0, 1.0, size=(4, d, 1))
    for t in range(n):
        phi = rng.normal(0.0, scale, size=d)
        phi[-1] = 1.0
        y = truths[(t // 150) % 4].T @ phi + rng.normal(0.0, 0.05, size=1)
        yield phi, y


# -- the references are right -----------------------------------------------------------------


def test_reference_rls_is_the_closed_form_ridge_solution():
    rng = np.random.default_rng(3)
    X, Y, ridge = rng.normal(size=(60, 5)), rng.normal(size=(60, 2)), 0.3
    ref = RefRLS(5, 2, ridge)
    for phi, y in zip(X, Y, strict=True):
        ref.update(phi, y)
    closed = np.linalg.solve(X.T @ X + ridge * np.eye(5), X.T @ Y)
    np.testing.assert_allclose(ref.W, closed, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ref.P, np.linalg.inv(X.T @ X + ridge * np.eye(5)), rtol=1e-9)


# -- the fast paths equal the references up to rounding ---------------------------------------


# At |phi| ~ 1e3 with ridge 0.05 the first samples cancel P = I / ridge down by a factor ~1e7
# in their direction, so any RLS rounding lands ~1e-9 off the exact ridge solution (the
# reference's as much as the fast path's, checked against exact rational arithmetic): there the
# two agree to 1e-6 of the largest entry, not 1e-9.
@pytest.mark.parametrize(
    ("k", "scale", "rtol"), [(1, 1.0, RTOL), (2, 1.0, RTOL), (1, 1e-4, RTOL), (1, 1e3, 1e-6)]
)
def test_predictor_updates_and_errors_equal_the_reference(k, scale, rtol):
    rng = np.random.default_rng(k)
    fast, ref = LinearPredictor(7, k, 0.05), RefRLS(7, k, 0.05)
    for _ in range(400):
        phi, y = rng.normal(0.0, scale, size=7), rng.normal(0.0, scale, size=k)
        assert_close(fast.error(phi, y), ref.error(phi, y), rtol)
        fast.update(phi, y)
        ref.update(phi, y)
        assert_close(fast.weights, ref.W, rtol)
        assert_close(fast.inverse_gram, ref.P, rtol)
        assert np.array_equal(fast.inverse_gram, fast.inverse_gram.T)  # exactly symmetric


@pytest.mark.parametrize("seed", [0, 1])
def test_recognizer_steps_equal_the_reference(seed):
    cfg = RecognizerConfig(
        sigma=0.1, delta_l=0.02, delta_u=0.2, decay=0.05, max_predictors=3, promote_steps=20,
        ridge=0.01,
    )  # fmt: skip
    fast, ref = SituationRecognizer(cfg, 7, 1), RefRecognizer(cfg, 7, 1)
    cases = set()
    for phi, y in regime_stream(1500, seed):
        rec = fast.step(phi, y)
        errors, avg, post, selected, case = ref.step(phi, y)
        assert (rec.selected, rec.case) == (selected, case)
        assert_close(rec.errors, errors)
        assert_close(rec.avg_errors, avg)
        assert_close(rec.posterior, post)
        cases.add(case)
    # The stream exercises every branch of the hypothesis tests, the cap included.
    assert cases >= {"allocate", "candidate", "assimilate", "capped"}
    for p, r in zip(fast.predictors, ref.preds, strict=True):
        assert_close(p.weights, r.W)
        assert_close(p.inverse_gram, r.P)


def test_recognitions_carry_the_candidates_a_priori_error():
    # What ssrl-cusum and ssrl-bocpd read as the candidate's evidence: its error on the sample
    # before it learned it, as a copy of the candidate predicts it; NaN where none was active.
    cfg = RecognizerConfig(
        sigma=0.1, delta_l=0.02, delta_u=0.2, decay=0.05, max_predictors=3, promote_steps=20,
        ridge=0.01,
    )  # fmt: skip
    rec = SituationRecognizer(cfg, 7, 1)
    seen = 0
    for phi, y in regime_stream(600, 2):
        before = rec._candidate
        r = rec.step(phi, y)
        if before is None:
            assert math.isnan(r.candidate_error)
        else:
            assert_close(r.candidate_error, before.error(phi, y))
            seen += 1
    assert seen > 50  # the stream had candidates to check


def _ref_mmrl_step(preds, resp, phi, y, alpha, sigma, floor, min_weight):
    """Doya et al.'s responsibilities and weighted RLS, in numpy on the reference RLS."""
    errors = np.array([p.error(phi, y) for p in preds])
    log_r = alpha * np.log(resp) - errors / (2.0 * sigma**2)
    r = np.exp(log_r - log_r.max())
    r = np.maximum(r / r.sum(), floor)
    r = r / r.sum()
    for p, w in zip(preds, r, strict=True):
        if w >= min_weight:
            p.update(math.sqrt(w) * phi, math.sqrt(w) * y)
    return r


def test_mmrl_modules_equal_the_reference():
    from ssrl.learners.kernels import mmrl_step

    m, ridge = 3, 0.01
    init = np.random.default_rng(5).normal(0.0, 0.1, size=(m, 7, 1))
    refs = [RefRLS(7, 1, ridge) for _ in range(m)]
    blocks = np.zeros((m, 8, 7))
    for i in range(m):
        refs[i].W = init[i].copy()
        blocks[i, :7] = np.eye(7) / ridge
        blocks[i, 7:] = init[i].T
    counts = np.zeros(m, dtype=np.int64)
    resp = np.full(m, 1.0 / m)
    ref_resp = resp.copy()
    for phi, y in regime_stream(900, 3):
        ok, blocks, counts, resp, selected = mmrl_step(
            blocks, counts, resp, phi, y, 0.8, 0.1, 1e-4, 1e-3
        )
        ref_resp = _ref_mmrl_step(refs, ref_resp, phi, y, 0.8, 0.1, 1e-4, 1e-3)
        assert ok
        assert_close(resp, ref_resp)
        assert selected == int(np.argmax(ref_resp))
    for i in range(m):
        assert_close(blocks[i, 7:].T, refs[i].W)
        assert_close(blocks[i, :7], refs[i].P)
    assert counts.min() > 0
    # An update that would not be finite is refused with nothing written: fresh modules
    # (P = I / ridge) and phi ~ 1e154 make phi^T P phi overflow while the errors (~1e307)
    # and, at sigma = 1e3, the responsibilities stay finite.
    fresh = np.zeros((m, 8, 7))
    fresh[:, :7] = np.eye(7) / ridge
    fresh[:, 7:] = init.transpose(0, 2, 1)
    before = fresh.copy()
    ok, *_ = mmrl_step(
        fresh, counts, np.full(m, 1.0 / m), np.full(7, 1e154), np.ones(1), 0.8, 1e3, 1e-4, 1e-3
    )
    assert not ok and np.array_equal(fresh, before)
    # Errors that all overflow (phi ~ 1e200 squared) leave no module ahead of another: the
    # responsibilities would be NaN, and NaN would stay; the step is refused instead.
    resp = np.full(m, 1.0 / m)
    ok, _, _, r, _ = mmrl_step(
        before, counts, resp, np.full(7, 1e200), np.ones(1), 0.8, 0.1, 1e-4, 1e-3
    )
    assert not ok and np.array_equal(r, resp) and np.array_equal(fresh, before)


def test_posterior_equals_the_reference():
    rng = np.random.default_rng(5)
    for _ in range(2000):
        e = np.abs(rng.normal(size=int(rng.integers(1, 12)))) * 10.0 ** rng.uniform(-6, 3)
        sigma = 10.0 ** rng.uniform(-3, 1)
        with np.errstate(over="ignore"):
            expected = ref_posterior(e, sigma)
        assert_close(posterior(e, sigma), expected)


def test_discretizer_equals_searchsorted_on_the_edges():
    rng = np.random.default_rng(6)
    for rho_max, n_rho, n_alpha in [(10.0, 10, 8), (7.3, 3, 2), (1e-3, 7, 12)]:
        d = StateDiscretizer(rho_max, n_rho, n_alpha)
        # Random points, and every edge exactly and one ulp either side of it.
        edges = np.concatenate([d.rho_edges, d.alpha_edges])
        points = np.concatenate(
            [rng.uniform(-10, 10, 500) * rho_max, edges, np.nextafter(edges, -np.inf),
             np.nextafter(edges, np.inf)]
        )  # fmt: skip
        for rho in np.abs(points):
            for alpha in points[:: max(1, points.size // 40)]:
                want = ref_index(rho_max, n_rho, n_alpha, float(rho), float(alpha))
                assert d.index(float(rho), float(alpha)) == want


def test_qtable_updates_and_boltzmann_draws_equal_the_reference():
    q = QTable(80, 10, lr=0.1, gamma=0.95, init=0.5)
    ref_values = np.full((80, 10), 0.5)
    rng_a, rng_b, data = (
        np.random.default_rng(7),
        np.random.default_rng(7),
        np.random.default_rng(8),
    )
    for _ in range(3000):
        s, a, s2 = (int(v) for v in data.integers(0, [80, 10, 80]))
        r, terminal, beta = (
            float(data.normal()),
            bool(data.random() < 0.1),
            float(data.uniform(0, 8)),
        )
        v_next = 0.0 if terminal else float(ref_values[s2].max())
        td = r + 0.95 * v_next - float(ref_values[s, a])
        ref_values[s, a] += 0.1 * td
        assert q.update(s, a, r, s2, terminal) == td
        assert_close(q.probabilities(s, beta), ref_boltzmann(ref_values[s], beta))
        assert q.boltzmann(s, beta, rng_a) == ref_sample(ref_boltzmann(ref_values[s], beta), rng_b)
    assert np.array_equal(q.values, ref_values)


def test_the_fused_learning_step_is_the_cell_then_the_update():
    """`kernels.q_update_at` (a Follower's next cell and eq. 7 in one call) against
    `state_cell` then `q_update` on a copy of the table: the same cell and values, bit for
    bit, on random points and on the cell edges."""
    from ssrl.learners.kernels import q_update, q_update_at, state_cell

    d = StateDiscretizer(10.0, 10, 8)
    rho_e, alpha_e = np.asarray(d.rho_edges), np.asarray(d.alpha_edges)
    rng = np.random.default_rng(9)
    fused = rng.normal(size=(80, 10))
    apart = fused.copy()
    points = np.concatenate([rho_e, alpha_e, rng.uniform(-20, 20, 300)])
    for _ in range(3000):
        rho, alpha = abs(float(rng.choice(points))), float(rng.choice(points))
        s, a = int(rng.integers(80)), int(rng.integers(10))
        r, terminal = float(rng.normal()), bool(rng.random() < 0.1)
        cell = q_update_at(fused, rho_e, alpha_e, rho, alpha, s, a, r, terminal, 0.1, 0.95)
        expected = state_cell(rho_e, alpha_e, rho, alpha)
        q_update(apart, s, a, r, expected, terminal, 0.1, 0.95)
        assert cell == expected == d.index(rho, alpha)
    assert fused.tobytes() == apart.tobytes()


def test_switching_selection_equals_the_reference():
    net = GoalSwitchingNetwork(2, 3, inverse_temperature=4.0, lr=0.2)
    rng_a, rng_b, data = (
        np.random.default_rng(9),
        np.random.default_rng(9),
        np.random.default_rng(1),
    )
    for _ in range(500):
        j, m = int(data.integers(2)), int(data.integers(3))
        net.update(j, m, float(data.normal()))
        w = np.array(net.weights[j])
        assert net.select(j, rng_a) == ref_sample(ref_boltzmann(w, 4.0), rng_b)


# -- a whole Follower against one built from the references -----------------------------------


class RefFollower:
    """What SSRLFollower / SingleFollower / OracleFollower compute, from the references only.

    The goal-selection logic is the Followers' own (eqs. 10-11 through a reference switching
    table); the predictors, recognizer, Q-tables, discretizer and sampling are the references.
    """

    def __init__(self, kind: str, goals: dict, config: FollowerConfig, seed: int) -> None:
        self.kind, self.c = kind, config
        self.names, self.xy = tuple(goals), np.array(list(goals.values()), dtype=np.float64)
        self.rng = np.random.default_rng(seed)
        n_tables = 1 if kind == "single" else len(goals)
        n_states = config.n_rho * config.n_alpha
        self.q = [np.full((n_states, 10), config.q_init) for _ in range(n_tables)]
        rows = {"ssrl": 0, "single": 1, "oracle": 0}[kind]
        self.w = np.full((rows, len(goals)), config.switch_init)
        self.recognizer = RefRecognizer(
            RecognizerConfig(
                config.sigma, config.delta_l, config.delta_u, config.decay,
                config.max_predictors, config.promote_steps, config.ridge,
            ), 7, 1,
        )  # fmt: skip
        self.goal, self.situation = 0, 0 if kind == "single" else -1
        self.prev = self.origin = self.start = None

    def table(self, m):
        return self.q[0 if self.kind == "single" else m]

    def state(self, pos, heading, m) -> int:
        g = self.xy[m]
        rho = math.hypot(g[0] - pos[0], g[1] - pos[1])
        alpha = math.atan2(g[1] - pos[1], g[0] - pos[0]) - heading
        return ref_index(self.c.rho_max, self.c.n_rho, self.c.n_alpha, rho, alpha)

    def dist(self, pos, m) -> float:
        return math.hypot(self.xy[m][0] - pos[0], self.xy[m][1] - pos[1])

    def set_goal(self, m, pos):
        self.goal, self.start = m, self.dist(pos, m)

    def select(self, obs):
        if self.kind == "oracle":
            m = self.names.index(obs.message)
        elif self.situation < 0:
            m = int(self.rng.integers(len(self.names)))
        else:
            m = ref_sample(ref_boltzmann(self.w[self.situation], self.c.switch_beta), self.rng)
        self.set_goal(m, obs.position)

    def learn(self, obs):
        pos, heading, action, s, a, m = self.prev
        changed = False
        if self.kind == "ssrl":
            phi = predictor_features(pos, heading, self.origin, action)
            n_before = len(self.recognizer.preds) + (self.recognizer.cand is not None)
            _, _, _, selected, case = self.recognizer.step(phi, np.array([obs.yaw_rate]))
            n_after = len(self.recognizer.preds) + (self.recognizer.cand is not None)
            if n_after < n_before:  # a candidate was dropped
                self.w = self.w[:-1]
            if case == "allocate":
                self.w = np.vstack([self.w, np.full(len(self.names), self.c.switch_init)])
            changed, self.situation = selected != self.situation, selected
        d = self.dist(obs.position, m)
        r = 5.0 if d < 1.0 else self.c.kappa * (1.0 - d)
        q = self.table(m)
        v_next = 0.0 if d < 1.0 else float(q[self.state(obs.position, obs.heading, m)].max())
        q[s, a] += self.c.q_lr * (r + self.c.gamma * v_next - float(q[s, a]))
        return changed

    def begin_trial(self, trial):
        self.prev = self.origin = self.start = None

    def act(self, obs):
        if self.origin is None:
            self.origin = obs.position.copy()
            self.select(obs)
        else:
            changed = self.learn(obs)
            if self.kind == "ssrl" and changed:
                self.select(obs)
            elif self.kind == "oracle" and self.names.index(obs.message) != self.goal:
                self.set_goal(self.names.index(obs.message), obs.position)
        m = self.goal
        s = self.state(obs.position, obs.heading, m)
        a = ref_sample(ref_boltzmann(self.table(m)[s], self.c.beta), self.rng)
        self.prev = (obs.position.copy(), obs.heading, FOLLOWER_ACTIONS[a], s, a, m)
        return float(FOLLOWER_ACTIONS[a][0]), float(FOLLOWER_ACTIONS[a][1])

    def end_trial(self, obs, outcome):
        if self.prev is not None and outcome.status != "unstable":
            self.learn(obs)
        m, d_end = self.goal, self.dist(obs.position, self.goal)
        if self.start is not None and self.kind != "oracle" and self.situation >= 0:
            progress = 1.0 if d_end < 1.0 else 1.0 - d_end / max(self.start, 1e-9)
            j = self.situation
            self.w[j, m] = self.c.switch_lr * progress + (1.0 - self.c.switch_lr) * self.w[j, m]


def synthetic_trials(n_trials: int, seed: int):
    """Observation streams of a cart driving arcs whose curvature depends on the 'intention'
    (one of three per block of trials), the Follower's action nudging the turn rate."""
    rng = np.random.default_rng(seed)
    goal_names = ("up", "upper_right", "right")
    for trial in range(n_trials):
        goal = goal_names[(trial // 6) % 3]
        turn = {"up": 0.5, "upper_right": 0.0, "right": -0.5}[goal]
        yield trial, goal, turn, rng


@pytest.mark.parametrize("kind", ["ssrl", "single", "oracle"])
def test_followers_decide_and_learn_as_the_reference_does(kind):
    goals = {"up": (0.0, 8.0), "upper_right": (6.0, 6.0), "right": (8.0, 0.0)}
    config = FollowerConfig()
    fast = FOLLOWERS[kind](goals, config, 11)
    ref = RefFollower(kind, goals, config, 11)
    for trial, goal, turn, rng in synthetic_trials(24, 4):
        fast.begin_trial(trial)
        ref.begin_trial(trial)
        pos, heading = np.zeros(2), math.pi / 2
        for step in range(60):
            message = goal if kind == "oracle" else None
            yaw = turn + 0.05 * rng.normal()
            obs = FollowerObservation(pos.copy(), heading, yaw, step, message)
            a_fast, a_ref = fast.act(obs), ref.act(obs)
            assert a_fast == a_ref, (trial, step)
            heading += 0.1 * (yaw + 0.3 * a_fast[0])
            pos = pos + 0.1 * (0.5 + 0.2 * a_fast[1]) * np.array(
                [math.cos(heading), math.sin(heading)]
            )
        outcome = TrialOutcome(False, 60, "time_limit")
        fast.end_trial(obs, outcome)
        ref.end_trial(obs, outcome)
        assert (fast.goal, fast.situation) == (ref.goal, ref.situation)
    for q_fast, q_ref in zip(fast.q, ref.q, strict=True):
        assert_close(q_fast.values, q_ref)
    if fast.switching is not None:
        assert_close(fast.switching.weights, ref.w)
    if kind == "ssrl":
        assert fast.recognizer.n_situations >= 2  # the stream did exercise recognition
        for p, r in zip(fast.recognizer.predictors, ref.recognizer.preds, strict=True):
            assert_close(p.weights, r.W)
            assert_close(p.inverse_gram, r.P)


def test_a_follower_refuses_a_non_finite_observation_naming_it():
    goals = {"up": (0.0, 8.0), "right": (8.0, 0.0)}
    for kind in ("ssrl", "single", "oracle"):
        f = FOLLOWERS[kind](goals, FollowerConfig(), 0)
        f.begin_trial(0)
        f.act(FollowerObservation(np.zeros(2), 0.0, 0.0, 0, "up"))
        with pytest.raises(
            ValueError, match=r"FollowerObservation.yaw_rate must be finite, got nan"
        ):
            f.act(FollowerObservation(np.zeros(2), 0.0, math.nan, 1, "up"))
        with pytest.raises(ValueError, match=r"FollowerObservation.position must be finite"):
            f.act(FollowerObservation(np.array([0.0, math.inf]), 0.0, 0.0, 1, "up"))
