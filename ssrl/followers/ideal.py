"""The ideal observer: the exact Bayesian posterior over the Leader's goal.

An implicit upper bound: never told the goal, it knows everything else. It knows the Leader's
PD law for every candidate goal (`ssrl.leader.PDLeader` with the Leader's gains) and is given
a **predictor** of the shared physics: for a list of Leader commands and its own action, what
it would sense next, (dx, dy, dheading, yaw rate) from its present reading. The predictor
is the experiments layer's (`ssrl.engine.identifiability.observation_predictor`, a
fork of the run's MjData holding the full state); this module stays pure numpy and receives it
through `attach_predictor`.

The model (a hidden Markov model over the Leader's goal g_t, the goal of its command at step t):

- transition: g_t = g_{t-1} with probability 1 - h, else one of the other K - 1 goals
  uniformly; h = `HAZARD` = 0.01 per control step, fixed (in Exp1's k = 1 block the Leader in
  fact switches every trial, ~1/160 steps; at k = 100, ~1/16000; the switches are so clearly
  visible in the physics that h matters little), the same at a trial's start;
- the Leader's command under (g_{t-1} = i, g_t = j): PD toward j with the derivative memory of
  the bearing error toward i at the previous step (none at a trial's or segment's start, where
  the Leader resets): exactly the real Leader's arithmetic, so a mid-trial switch's one-step
  derivative kick is modelled too;
- observation: y_{t+1} ~ N(prediction(i -> j), diag(SIGMA^2)), SIGMA = the identifiability
  tolerance (1e-4 m, 1e-4 m, 1e-4 rad, 1e-3 rad/s). Under the true hypothesis the prediction
  is the real step itself (residual 0 in Exp1, ~1e-15 from the lattice frame shift in Exp2).

The forward filter P(g_t | y_1..y_{t+1}) ∝ Σ_i P(g_{t-1} = i | y_1..y_t) T(i, j) N(y_{t+1};
pred_ij) is kept in log space. Each step costs one predicted control step per distinct command
among the K^2 pairs (K at a trial's start). It acts with the MAP goal's Q-table and learns that
table, as `oracle` does with the told goal (Exp1's learning phases: it learns its own tables so;
Exp2: a copy of the trained SSRL's tables, `from_trained`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from ssrl.config import FollowerConfig
from ssrl.followers.base import FollowerObservation, TrialOutcome
from ssrl.followers.modular import ModularFollower
from ssrl.leader import PDLeader, wrap_angle

HAZARD = 0.01  # P(the Leader changes goal) per control step
SIGMA = np.array([1e-4, 1e-4, 1e-4, 1e-3])  # dx, dy (m), dheading (rad), yaw rate (rad/s)

# (leader commands [(theta_L, omega_L)], follower action) -> next readings, one 4-vector (or
# None where the physics faulted) per command.
Predictor = Callable[[Sequence[tuple[float, float]], Sequence[float]], list]


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    return np.squeeze(m, axis) + np.log(np.sum(np.exp(a - m), axis=axis))


class GoalFilter:
    """The forward filter over K goals with a fixed switch hazard (pure numpy)."""

    def __init__(self, k: int, hazard: float = HAZARD) -> None:
        if k < 1 or not 0.0 <= hazard <= 1.0:
            raise ValueError(f"need k >= 1 and 0 <= hazard <= 1, got {k!r}, {hazard!r}")
        self.k = k
        self.hazard = hazard
        self.log_p = np.full(k, -math.log(k))
        stay = math.log1p(-hazard) if hazard < 1 else -math.inf
        move = math.log(hazard / (k - 1)) if k > 1 and hazard > 0 else -math.inf
        self.log_t = np.full((k, k), move)
        np.fill_diagonal(self.log_t, 0.0 if k == 1 else stay)

    @property
    def posterior(self) -> np.ndarray:
        return np.exp(self.log_p)

    def update(self, log_likelihood: np.ndarray) -> None:
        """One step: `log_likelihood[i, j]` = log p(y | g_{t-1} = i, g_t = j). A step whose
        every entry is -inf (no prediction) leaves the posterior as it was."""
        joint = self.log_p[:, None] + self.log_t + log_likelihood
        if not np.any(np.isfinite(joint)):
            return
        new = _logsumexp(joint, 0)
        self.log_p = new - _logsumexp(new, 0)


def noise_sigma(noise: Mapping[str, float] | None) -> np.ndarray:
    """The observation model's standard deviations for a Follower whose readings carry
    independent Gaussian noise of these standard deviations (`tasks.conditions` keys:
    position_reading_noise per axis, heading_reading_noise, yaw_rate_noise; absent: 0).

    A step's change of position and of heading is the difference of two noisy readings
    (variance 2 sigma^2), the yaw rate one reading (sigma^2); each is added in quadrature to
    `SIGMA`, the noise-free model's floor. Successive differences share a reading
    (correlation -1/2), which the filter, taking steps as independent, ignores: it counts a
    little more evidence per step than there is."""
    noise = noise or {}
    p = float(noise.get("position_reading_noise", 0.0))
    h = float(noise.get("heading_reading_noise", 0.0))
    w = float(noise.get("yaw_rate_noise", 0.0))
    added = np.array([2 * p * p, 2 * p * p, 2 * h * h, w * w])
    return np.sqrt(SIGMA**2 + added)


def gaussian_log_likelihood(y: np.ndarray, prediction, sigma: np.ndarray = SIGMA) -> float:
    """log N(y; prediction, diag sigma^2) up to a constant shared by every hypothesis (the
    heading residual wrapped); -inf where there is no prediction."""
    if prediction is None:
        return -math.inf
    r = (np.asarray(y, np.float64) - prediction) / sigma
    r[2] = wrap_angle(float(y[2] - prediction[2])) / sigma[2]
    return -0.5 * float(r @ r)


class IdealObserverFollower(ModularFollower):
    """The exact Bayesian posterior over the Leader's goals; acts with the MAP goal."""

    name = "ideal-observer"
    believes_goal = True  # its selected goal is its belief (the summaries' detection delay)

    def __init__(
        self,
        goals: Mapping[str, Sequence[float]],
        config: FollowerConfig | None = None,
        seed: int | np.random.SeedSequence = 0,
        hazard: float = HAZARD,
        sigma: Sequence[float] = tuple(SIGMA),
        noise_aware: bool = False,
    ) -> None:
        """`noise_aware`: take the observation model's sd from the Follower's sensor noise,
        which the predictor carries (`noise_sigma`), instead of `sigma`; the default keeps
        `sigma` (the noise-free model, which treats noisy readings as exact)."""
        super().__init__(goals, config, seed)
        self.filter = GoalFilter(len(self.goal_names), hazard)
        self.sigma = np.asarray(sigma, np.float64)
        self.noise_aware = bool(noise_aware)
        self._pd = PDLeader(dict(zip(self.goal_names, self._goal_list, strict=True)))
        self.predictor: Predictor | None = None
        self.predictions = 0  # predicted control steps so far (the cost)
        self._reset_filter_trial()

    @classmethod
    def from_trained(cls, trained: ModularFollower) -> IdealObserverFollower:
        """An ideal observer acting with a copy of `trained`'s Q-tables (Exp2, as `oracle`)."""
        out = cls(trained.goals, trained.config, 0)
        out.q = trained.copied_q_tables(out.name)
        return out

    def attach_predictor(self, predictor: Predictor) -> None:
        self.predictor = predictor
        if self.noise_aware:  # the task's sensor noise, as the predictor's physics has it
            self.sigma = noise_sigma(getattr(predictor, "reading_noise", None))

    # -- the filter around the modular Follower's act ------------------------------------
    def _reset_filter_trial(self) -> None:
        self._errors: list[float] | None = None  # bearing error toward each goal, last step
        self._pending: tuple[np.ndarray, np.ndarray, list] | None = None

    def begin_trial(self, trial: int) -> None:
        super().begin_trial(trial)
        self._reset_filter_trial()  # the Leader resets its derivative memory here too

    def _reading(self, obs: FollowerObservation) -> np.ndarray:
        return np.array([obs.position[0], obs.position[1], obs.heading, obs.yaw_rate])

    def _absorb(self, obs: FollowerObservation) -> None:
        if self._pending is None:
            return
        before, pairs, predictions = self._pending
        self._pending = None
        now = self._reading(obs)
        y = np.array([now[0] - before[0], now[1] - before[1], now[2] - before[2], now[3]])
        ll = np.full((self.filter.k, self.filter.k), -math.inf)
        for (i, j), c in pairs.items():
            ll[i, j] = gaussian_log_likelihood(y, predictions[c], self.sigma)
        self.filter.update(ll)

    def _map_goal(self) -> int:
        return int(np.argmax(self.filter.log_p))

    def _select_goal(self, obs: FollowerObservation) -> None:
        self._set_goal(self._map_goal(), obs.position)

    def _update_goal(self, obs: FollowerObservation) -> None:
        m = self._map_goal()
        if m != self.goal:
            self._set_goal(m, obs.position)

    def _predict(self, obs: FollowerObservation, action: tuple[float, float]) -> None:
        if self.predictor is None:
            raise RuntimeError(
                "the ideal observer needs the physics: the experiment attaches a predictor "
                "(attach_predictor); it runs in Experiment 1 and 2 runs"
            )
        k = self.filter.k
        pd = self._pd
        errors = [0.0] * k
        commands: dict[tuple[float, float], int] = {}
        pairs: dict[tuple[int, int], int] = {}
        previous = self._errors
        for j, goal in enumerate(self.goal_names):
            for i in range(k) if previous is not None else [None]:
                pd._previous_error = None if i is None else previous[i]
                cmd = pd.act(obs.position, obs.heading, goal)
                c = commands.setdefault(cmd, len(commands))
                if i is None:
                    for i2 in range(k):
                        pairs[(i2, j)] = c
                else:
                    pairs[(i, j)] = c
            errors[j] = pd._previous_error
        self._errors = errors
        predictions = self.predictor(list(commands), action)
        self.predictions += len(commands)
        self._pending = (self._reading(obs), pairs, predictions)

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        self._absorb(obs)
        action = super().act(obs)
        self._predict(obs, action)
        return action

    def end_trial(self, obs: FollowerObservation, outcome: TrialOutcome) -> None:
        if outcome.status != "unstable":
            self._absorb(obs)
        self._pending = None
        super().end_trial(obs, outcome)

    def info(self) -> dict[str, float | int | str]:
        return {"situation": -1, "goal": self.goal_names[self.goal]}

    def situation_posterior(self) -> np.ndarray:
        """The posterior over the goals (recorded where others record P(situation))."""
        return self.filter.posterior

    def state_dict(self) -> dict[str, np.ndarray]:
        out = super().state_dict()
        out["goal_log_posterior"] = np.asarray(self.filter.log_p, np.float64)
        return out

    def load_state_dict(self, d: Mapping[str, np.ndarray]) -> None:
        super().load_state_dict(d)
        if "goal_log_posterior" in d:
            self.filter.log_p = np.array(d["goal_log_posterior"], np.float64)
