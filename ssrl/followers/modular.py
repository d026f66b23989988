"""The learning Followers: `ssrl` (the paper's method), its baseline in three readings
(`single`, `single-given`, `single-told`), and `oracle`.

All share the same Q-learning on the same state and reward, and differ only in how the
current internal goal G^m is chosen and in how many Q-tables they learn:

* `SSRLFollower`: a situation recognizer (section 4.1) tracks which subjective dynamics the
  cart shows; a goal-switching network (eqs. 10-11) maps each situation to a goal; one Q-table
  per goal (eqs. 7-9).
* `SingleFollower`: the paper's baseline (Fig. 10 caption, "single Q-table and internal
  goal-switching module without state predictors"): one situation, so the switching network
  has a single row, and one Q-table shared by every goal. Its state [rho, alpha] is relative
  to whichever goal it has selected.
* `SingleGivenFollower` (`single-given`): section 5.2's "simple Q-learning with explicitly
  given internal goals": one Q-table and one internal goal, given by the experimenter and fixed
  (`give_goal`; Experiment 1 gives the schedule's first goal, Experiment 2 keeps the goal of
  its Exp1 file), no switching module and no recognizer.
* `SingleToldFollower` (`single-told`): section 5.3's "single Q-learning architecture and a
  perfect internal goal switch": told the Leader's goal every step as `oracle` is (the
  explicit channel, `listens`), but learning every goal into one shared Q-table.
* `OracleFollower`: explicit communication (section 2.2.1): told the Leader's goal, it uses
  that goal's Q-table. The upper bound for implicit estimation.

The Follower's state is s = [rho, alpha], distance and bearing from the cart to its selected
goal, digitised 10 x 8; its reward is eq. 19 for that goal. It knows where its candidate goals
are (they are its internal reward functions), never which one the Leader pursues.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence

import numpy as np

from ssrl.config import FollowerConfig, from_dict, to_dict
from ssrl.followers.base import FollowerObservation, TrialOutcome
from ssrl.learners.predictors import _check_float
from ssrl.learners.qlearning import FOLLOWER_ACTIONS, QTable, StateDiscretizer
from ssrl.learners.recognizer import Recognition, RecognizerConfig, SituationRecognizer
from ssrl.learners.switching import GoalSwitchingNetwork
from ssrl.storage import atomic_savez, load_npz

# The action table as Python floats: the same numbers as FOLLOWER_ACTIONS, read without a
# numpy scalar per step.
_ACTIONS: tuple[tuple[float, float], ...] = tuple(map(tuple, FOLLOWER_ACTIONS.tolist()))

_CERTAIN = np.ones(1)  # the posterior of a Follower with one situation; read-only, shared
_CERTAIN.flags.writeable = False

GOAL_RADIUS = 1.0  # m, eq. 19
GOAL_REWARD = 5.0  # eq. 19
N_FEATURES = 7
FORMAT_VERSION = 1


def goal_reward(distance: float, kappa: float) -> float:
    """Paper eq. 19, the internal reward G^m of a goal at `distance` (m)."""
    return GOAL_REWARD if distance < GOAL_RADIUS else kappa * (1.0 - distance)


def predictor_features(
    position: np.ndarray, heading: float, origin: np.ndarray, action: np.ndarray
) -> np.ndarray:
    """phi(x, u_F) of the state predictors: [cos h, sin h, x, y, theta_F, omega_F, 1].

    Position is relative to where the trial started, so predictors carry over to any start.
    Locally linear in these, the Leader's PD law for a fixed goal gives the yaw rate well (own
    error 0.003-0.008 (rad/s)^2) and separates the goals (another goal's predictor: >= 0.034).
    """
    return predictor_features_into(np.empty(N_FEATURES), position, heading, origin, action)


def predictor_features_into(
    out: np.ndarray, position: np.ndarray, heading: float, origin: np.ndarray, action
) -> np.ndarray:
    """`predictor_features` written into `out` (float64, N_FEATURES), which it returns: a
    Follower that computes them every control step keeps one buffer instead of a new array."""
    out[0] = math.cos(heading)
    out[1] = math.sin(heading)
    out[2] = position[0] - origin[0]
    out[3] = position[1] - origin[1]
    out[4] = action[0]
    out[5] = action[1] / 3.0
    out[6] = 1.0
    return out


class ModularFollower:
    """Q-learning toward a selected internal goal; subclasses choose the goal."""

    name = "modular"
    listens = False
    shared_q = False
    recognizes_situations = False  # True: summaries report situation purity
    # Whether `freeze` can stop all of this Follower's learning; a subclass whose detector
    # learns in `_observe_dynamics` by its own rule (cusum, bocpd, mmrl) says False.
    freezable = True

    def __init__(
        self,
        goals: Mapping[str, Sequence[float]],
        config: FollowerConfig | None = None,
        seed: int | np.random.SeedSequence = 0,
    ) -> None:
        if not goals:
            raise ValueError("a Follower needs at least one internal goal")
        self.config = config or FollowerConfig()
        self.goal_names = tuple(goals)
        self.goal_xy = np.array([goals[g] for g in self.goal_names], dtype=np.float64)
        self._goal_list: list[list[float]] = self.goal_xy.tolist()
        self.rng = np.random.default_rng(seed)
        c = self.config
        self.discretizer = StateDiscretizer(c.rho_max, c.n_rho, c.n_alpha)
        n_tables = 1 if self.shared_q else len(self.goal_names)
        self.q = [
            QTable(self.discretizer.n_states, len(FOLLOWER_ACTIONS), c.q_lr, c.gamma, c.q_init)
            for _ in range(n_tables)
        ]
        self._beta = _check_float("FollowerConfig.beta", c.beta, low=0.0)
        self.goal = 0  # index of the selected internal goal G^m
        self.situation = -1  # the selected situation j*; -1 before any
        self.switching: GoalSwitchingNetwork | None = None  # eqs. 10-11, where there is one
        # False after `freeze`: nothing is learned, the Follower only infers and acts.
        self.learning = True
        # The draws of the goal switch (eq. 10), where set: an evaluation that gives every
        # Follower one stream of action draws keeps them aligned although only some of them
        # also draw goals. None: the one `rng` draws both, as in every run.
        self.goal_rng: np.random.Generator | None = None
        self._reset_trial_state()

    @property
    def goals(self) -> dict[str, list[float]]:
        """The internal goals {name: [x, y]} it was built with, to build another one like it."""
        return dict(zip(self.goal_names, self.goal_xy.tolist(), strict=True))

    def copied_q_tables(self, needed_by: str) -> list[QTable]:
        """A copy of each goal's Q-table, for a Follower (`needed_by`) that acts and learns on
        its own from where this one's tables are."""
        if self.shared_q:
            raise ValueError(
                f"{self.name} shares one Q-table across goals; {needed_by} needs one per goal"
            )
        return [QTable.from_state_dict(q.state_dict()) for q in self.q]

    def _new_switching(self, rows: int) -> GoalSwitchingNetwork:
        """A goal-switching network of `rows` situations with this Follower's parameters."""
        c = self.config
        return GoalSwitchingNetwork(
            rows, len(self.goal_names), c.switch_beta, c.switch_lr, c.switch_init
        )

    def freeze(self) -> None:
        """Stops all learning: no Q-table (eq. 7) nor switching network (eq. 11) changes, and
        SSRL's predictors neither learn nor are allocated (`SituationRecognizer.infer`). What
        the Follower infers (its averaged errors, the ideal observer's posterior) still moves
        with what it senses, so it acts as the fixed policy it has become."""
        if not self.freezable:
            raise ValueError(
                f"the {self.name} Follower cannot be frozen: its detector learns its own "
                "predictors in every step"
            )
        self.learning = False

    def _goal_draws(self) -> np.random.Generator:
        """The generator of the goal switch's draws (`goal_rng`, else `rng`)."""
        return self.rng if self.goal_rng is None else self.goal_rng

    # -- the Follower protocol ------------------------------------------------------------
    def begin_trial(self, trial: int) -> None:
        self._reset_trial_state()

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        x, y = _check_observation(obs)
        position = obs.position
        if self._origin is None:
            self._origin = position.copy()
            self._select_goal(obs)
            located = None
        else:
            located = self._learn(obs, x, y)
            self._update_goal(obs)
        m = self.goal
        # _learn located this observation relative to its goal already; unless the goal has
        # changed since, that is this step's state too.
        if located is not None and located[0] == m:
            s = located[1]
        else:
            s = self._locate(x, y, obs.heading, m)[1]
        # The observation was checked above and everything else is this Follower's own:
        # the unchecked internals skip re-validating the same numbers on every call.
        a = self._table(m)._boltzmann(s, self._beta, self.rng)
        action = _ACTIONS[a]
        self._previous = (position.copy(), obs.heading, action, s, a, m)
        return action

    def end_trial(self, obs: FollowerObservation, outcome: TrialOutcome) -> None:
        # After a physics fault the last observation is stale: learn nothing from it.
        if self._previous is not None and outcome.status != "unstable":
            self._learn(obs, *_check_observation(obs))
        m = self.goal
        d_end = self._distance(obs.position, m)
        if self._goal_start_distance is not None and self.learning:
            self._end_of_trial_credit(m, d_end)

    def info(self) -> dict[str, float | int | str]:
        return {"situation": self.situation, "goal": self.goal_names[self.goal]}

    def situation_posterior(self) -> np.ndarray:
        """P(situation j) now, read-only; a single certain situation for Followers without a
        recognizer."""
        return _CERTAIN

    # -- pieces ---------------------------------------------------------------------------
    def _reset_trial_state(self) -> None:
        self._origin: np.ndarray | None = None
        self._previous = None
        self._goal_start_distance: float | None = None

    def _table(self, m: int) -> QTable:
        return self.q[0 if self.shared_q else m]

    def _distance(self, position: np.ndarray, m: int) -> float:
        g = self.goal_xy[m]
        return math.hypot(g[0] - position[0], g[1] - position[1])

    def _polar(self, x: float, y: float, heading: float, m: int) -> tuple[float, float]:
        """s = [rho, alpha] for goal m from the cart at (x, y): the distance (as _distance)
        and the bearing, both finite (else the discretizer's error names the value)."""
        gx, gy = self._goal_list[m]
        dx = gx - x
        dy = gy - y
        rho = math.hypot(dx, dy)
        alpha = math.atan2(dy, dx) - heading
        if not (math.isfinite(rho) and math.isfinite(alpha)):
            self.discretizer.index(rho, alpha)  # raises, naming the value
        return rho, alpha

    def _locate(self, x: float, y: float, heading: float, m: int) -> tuple[float, int]:
        """The distance rho to goal m from the cart at (x, y) and the cell of s = [rho, alpha]."""
        rho, alpha = self._polar(x, y, heading, m)
        return rho, self.discretizer._index(rho, alpha)

    def _learn(self, obs: FollowerObservation, x: float, y: float) -> tuple[int, int]:
        """Learns from the step just taken: the dynamics it showed, then eq. 7 for its goal.
        (x, y) is obs.position as floats; returns (goal, cell) of the observation, the goal
        the step was taken toward."""
        prev_pos, prev_heading, prev_action, s, a, m = self._previous
        self._observe_dynamics(prev_pos, prev_heading, prev_action, obs)
        rho, alpha = self._polar(x, y, obs.heading, m)
        if not self.learning:
            return m, self.discretizer._index(rho, alpha)
        r = goal_reward(rho, self.config.kappa)
        # Reaching goal m ends G^m's episode; any other end of the trial is a truncation. The
        # next cell and the update are one compiled call.
        s_next = self._table(m)._update_at(self.discretizer, s, a, r, rho, alpha, rho < GOAL_RADIUS)
        return m, s_next

    def _set_goal(self, m: int, position: np.ndarray) -> None:
        self.goal = m
        self._goal_start_distance = self._distance(position, m)

    def _end_of_trial_credit(self, m: int, d_end: float) -> None:
        pass

    def _observe_dynamics(self, prev_pos, prev_heading, prev_action, obs) -> None:
        pass

    def _select_goal(self, obs: FollowerObservation) -> None:
        """Picks the internal goal at the start of a trial."""
        raise NotImplementedError

    def _update_goal(self, obs: FollowerObservation) -> None:
        """Re-picks the internal goal after a step, where the Follower has a reason to."""

    # -- saving ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, np.ndarray]:
        """Everything the Follower has learned, as arrays; loads without pickle."""
        meta = {
            "format_version": FORMAT_VERSION,
            "kind": self.name,
            "goals": {
                n: list(map(float, xy)) for n, xy in zip(self.goal_names, self.goal_xy, strict=True)
            },
            "config": to_dict(self.config),
            "goal": self.goal,
            "situation": self.situation,
            "rng": self.rng.bit_generator.state,
        }
        out = {"meta": np.array(json.dumps(meta))}
        for i, q in enumerate(self.q):
            for k, v in q.state_dict().items():
                out[f"q{i}.{k}"] = np.asarray(v)
        if self.switching is not None:
            for k, v in self.switching.state_dict().items():
                out[f"switching.{k}"] = np.asarray(v)
        return out

    def load_state_dict(self, d: Mapping[str, np.ndarray]) -> None:
        meta = json.loads(str(d["meta"]))
        self.goal = int(meta["goal"])
        self.situation = int(meta["situation"])
        self.rng.bit_generator.state = meta["rng"]
        for i in range(len(self.q)):
            self.q[i] = QTable.from_state_dict(prefixed(d, f"q{i}."))
        if self.switching is not None:
            self.switching = GoalSwitchingNetwork.from_state_dict(prefixed(d, "switching."))


def recognize(recognizer: SituationRecognizer, phi: np.ndarray, y: np.ndarray) -> Recognition:
    """recognizer.step(phi, y) for features built from checked observations. A step the
    unchecked path refuses (features that overflowed, positions near 1e308) changes nothing
    and is taken again by the checked path, which names the bad value."""
    try:
        return recognizer._step(phi, y)
    except ValueError:
        return recognizer.step(phi, y)


def recognize_lean(
    recognizer: SituationRecognizer, phi: np.ndarray, y: np.ndarray
) -> tuple[int, np.ndarray, bool, bool]:
    """`recognize`, returning (selected, posterior, allocated, dropped) of its Recognition
    without building it; a step the unchecked path refuses goes the checked way, as there."""
    try:
        return recognizer._step_lean(phi, y)
    except ValueError:
        rec = recognizer.step(phi, y)
        return rec.selected, rec.posterior, rec.allocated, rec.dropped


def _check_observation(obs: FollowerObservation) -> tuple[float, float]:
    """Refuses an observation with a non-finite reading, naming it; the learners downstream
    trust the numbers. Returns the position as Python floats (x, y)."""
    position = obs.position
    x, y = float(position[0]), float(position[1])
    # A finite sum proves all four readings finite; only otherwise are they looked at one by
    # one (finite readings whose sum overflows pass).
    if not math.isfinite(x + y + obs.heading + obs.yaw_rate):
        for name, value in (
            ("position", np.asarray(position).tolist()),
            ("heading", obs.heading),
            ("yaw_rate", obs.yaw_rate),
        ):
            if not np.all(np.isfinite(value)):
                raise ValueError(f"FollowerObservation.{name} must be finite, got {value!r}")
    return x, y


def prefixed(d: Mapping[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    """The entries of `d` under `prefix`, the prefix removed: one part of a state dict."""
    return {k[len(prefix) :]: v for k, v in d.items() if k.startswith(prefix)}


class SSRLFollower(ModularFollower):
    """The paper's Situation-Sensitive RL Follower (section 4)."""

    name = "ssrl"
    recognizes_situations = True

    def __init__(
        self,
        goals: Mapping[str, Sequence[float]],
        config: FollowerConfig | None = None,
        seed: int | np.random.SeedSequence = 0,
    ) -> None:
        super().__init__(goals, config, seed)
        c = self.config
        self.recognizer_config = RecognizerConfig(
            sigma=c.sigma,
            delta_l=c.delta_l,
            delta_u=c.delta_u,
            decay=c.decay,
            max_predictors=c.max_predictors,
            promote_steps=c.promote_steps,
            ridge=c.ridge,
        )
        self.recognizer = SituationRecognizer(self.recognizer_config, N_FEATURES, 1)
        # Row j of the network is situation j; one extra row follows an active candidate.
        self.switching = self._new_switching(0)
        self._posterior = np.ones(0)
        self._situation_changed = False
        self._phi = np.empty(N_FEATURES)  # predictor_features_into's buffer
        self._y = np.empty(1)  # the yaw-rate reading's

    def info(self) -> dict[str, float | int | str]:
        return {
            "situation": self.situation,
            "goal": self.goal_names[self.goal],
            "n_situations": self.recognizer.n_situations,
        }

    def situation_posterior(self) -> np.ndarray:
        return self._posterior

    def _observe_dynamics(self, prev_pos, prev_heading, prev_action, obs) -> None:
        # phi and y in buffers of their own, written in place every step (the recognizer reads
        # them and keeps nothing of them): two arrays fewer to build per control step.
        phi = predictor_features_into(self._phi, prev_pos, prev_heading, self._origin, prev_action)
        y = self._y
        y[0] = obs.yaw_rate
        if self.learning:
            selected, posterior, allocated, dropped = recognize_lean(self.recognizer, phi, y)
        else:
            rec = self.recognizer.infer(phi, y)
            selected, posterior, allocated, dropped = rec.selected, rec.posterior, False, False
        self._posterior = posterior
        if dropped:
            self.switching.remove_last_situation()
        if allocated:
            self.switching.add_situation()
        self._situation_changed = selected != self.situation
        self.situation = selected

    def _update_goal(self, obs: FollowerObservation) -> None:
        # A new situation means the Leader's intention may have changed: re-pick the goal.
        if self._situation_changed:
            self._select_goal(obs)

    def _select_goal(self, obs: FollowerObservation) -> None:
        if self.situation < 0:
            m = int(self._goal_draws().integers(len(self.goal_names)))
        else:
            m = self.switching.select(self.situation, self._goal_draws())
        self._set_goal(m, obs.position)

    def _end_of_trial_credit(self, m: int, d_end: float) -> None:
        if self.situation >= 0:
            self.switching.update(self.situation, m, progress(self._goal_start_distance, d_end))

    def state_dict(self) -> dict[str, np.ndarray]:
        out = super().state_dict()
        for k, v in self.recognizer.state_dict().items():
            out[f"recognizer.{k}"] = np.asarray(v)
        out["posterior"] = np.asarray(self._posterior, dtype=np.float64)
        return out

    def load_state_dict(self, d: Mapping[str, np.ndarray]) -> None:
        super().load_state_dict(d)
        self.recognizer = SituationRecognizer.from_state_dict(prefixed(d, "recognizer."))
        self._posterior = np.array(d["posterior"], dtype=np.float64)


class SingleFollower(ModularFollower):
    """The paper's baseline: one Q-table for every goal and a one-row switching network."""

    name = "single"
    shared_q = True

    def __init__(
        self,
        goals: Mapping[str, Sequence[float]],
        config: FollowerConfig | None = None,
        seed: int | np.random.SeedSequence = 0,
    ) -> None:
        super().__init__(goals, config, seed)
        self.switching = self._new_switching(1)
        self.situation = 0

    def _select_goal(self, obs: FollowerObservation) -> None:
        self._set_goal(self.switching.select(0, self._goal_draws()), obs.position)

    def _end_of_trial_credit(self, m: int, d_end: float) -> None:
        self.switching.update(0, m, progress(self._goal_start_distance, d_end))


class OracleFollower(ModularFollower):
    """Explicit communication: told the Leader's goal, it uses that goal's Q-table."""

    name = "oracle"
    listens = True

    def _told(self, obs: FollowerObservation) -> int:
        if obs.message is None:
            raise RuntimeError(
                f"the {self.name} Follower needs the explicit channel (listens=True)"
            )
        return self.goal_names.index(obs.message)

    def _select_goal(self, obs: FollowerObservation) -> None:
        self._set_goal(self._told(obs), obs.position)

    def _update_goal(self, obs: FollowerObservation) -> None:
        m = self._told(obs)
        if m != self.goal:
            self._set_goal(m, obs.position)


class SingleGivenFollower(ModularFollower):
    """The baseline with an explicitly given internal goal (section 5.2): one Q-table, one
    fixed goal, no switching module. The goal is the first of `goals` until `give_goal`."""

    name = "single-given"
    shared_q = True

    def give_goal(self, goal: str) -> None:
        """Fixes the internal goal to `goal` (one of this Follower's goals); the experiment
        calls it once, before the first trial."""
        if goal not in self.goal_names:
            raise ValueError(f"given goal {goal!r} is not one of {list(self.goal_names)}")
        self.goal = self.goal_names.index(goal)

    def _select_goal(self, obs: FollowerObservation) -> None:
        self._set_goal(self.goal, obs.position)


class SingleToldFollower(OracleFollower):
    """The baseline with a perfect goal switch (section 5.3): told the Leader's goal as the
    oracle is, but one Q-table shared by every goal."""

    name = "single-told"
    shared_q = True


def progress(d_start: float, d_end: float) -> float:
    """Eq. 11's R: 1 if the goal was reached, else the fraction of the distance covered."""
    if d_end < GOAL_RADIUS:
        return 1.0
    return 1.0 - d_end / max(d_start, 1e-9)


FOLLOWERS: dict[str, type[ModularFollower]] = {
    "ssrl": SSRLFollower,
    "single": SingleFollower,
    "single-given": SingleGivenFollower,
    "single-told": SingleToldFollower,
    "oracle": OracleFollower,
}


def make_follower(
    name: str,
    goals: Mapping[str, Sequence[float]],
    config: FollowerConfig | None = None,
    seed: int | np.random.SeedSequence = 0,
) -> ModularFollower:
    """One of our Followers by name."""
    try:
        cls = FOLLOWERS[name]
    except KeyError:
        raise ValueError(f"unknown follower {name!r}; available: {sorted(FOLLOWERS)}") from None
    return cls(goals, config, seed)


# State keys of our Followers whose size grows with learning (situations found so far); every
# other key is fixed by the FollowerConfig and the goals, and must match a fresh Follower's.
_GROWING = {
    "meta",
    "posterior",
    "n_situations",
    "avg_errors",
    "candidate_active",
    "candidate_avg_error",
    "candidate_streak",
}


def check_saved_state(fresh: Mapping[str, np.ndarray], saved: Mapping[str, np.ndarray]) -> None:
    """Raises ValueError where a saved state does not fit a fresh Follower's (`fresh`, built
    with the config and goals it must match)."""
    meta = json.loads(str(saved["meta"]))
    ref = json.loads(str(fresh["meta"]))
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"follower format version {meta.get('format_version')!r}, this code reads "
            f"{FORMAT_VERSION}"
        )
    for k in ("kind", "goals", "config"):
        if meta.get(k) != ref[k]:
            raise ValueError(f"the saved Follower has another {k} than expected")
    if not (isinstance(meta.get("goal"), int) and 0 <= meta["goal"] < len(ref["goals"])):
        raise ValueError(f"selected goal {meta.get('goal')!r} is not a goal index")
    extra = sorted(k for k in saved if k.startswith("q") and k not in fresh)
    if extra:
        raise ValueError(f"unexpected Q-table entries {extra[:3]}")
    missing = [k for k in fresh if k not in saved]
    if missing:
        raise ValueError(f"missing {missing[:3]}")
    # Array shapes first: they say what is wrong more plainly than the sizes stored beside them.
    order = sorted(fresh, key=lambda k: k.rsplit(".", 1)[-1] not in ("values", "weights"))
    for key in order:
        last = key.rsplit(".", 1)[-1]
        got = np.asarray(saved[key])
        want = np.asarray(fresh[key])
        if last in _GROWING:
            continue
        if last == "values":  # a Q-table: (states, actions) from the discretizer
            if got.shape != want.shape:
                raise ValueError(f"Q-table {key!r} has shape {got.shape}, expected {want.shape}")
        elif last == "weights":  # the switching network: one row per situation
            if got.ndim != 2 or got.shape[1] != want.shape[1]:
                raise ValueError(
                    f"{key!r} has shape {got.shape}, expected (situations, {want.shape[1]})"
                )
        elif got.shape != want.shape or not np.array_equal(got, want):
            raise ValueError(f"{key!r} = {got.tolist()!r}, the config gives {want.tolist()}")


def save_follower(follower: ModularFollower, path) -> None:
    """Writes a Follower to an .npz file (arrays and a JSON header; no pickle)."""

    atomic_savez(path, follower.state_dict())


def load_follower(path) -> ModularFollower:
    """Reads a Follower written by `save_follower`."""

    d = load_npz(path)
    try:
        meta = json.loads(str(d["meta"]))
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"{path}: follower format version {meta.get('format_version')!r}, "
                f"this code reads {FORMAT_VERSION}"
            )
        config = from_dict(FollowerConfig, meta["config"])
        follower = make_follower(meta["kind"], meta["goals"], config)
        # Sizes are fixed by the config: a Q-table of another size is damage, even when the
        # sizes stored beside it agree with it.
        check_saved_state(follower.state_dict(), d)
        follower.load_state_dict(d)
    except (KeyError, TypeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a saved Follower ({type(e).__name__}: {e})") from None
    except ValueError as e:
        raise ValueError(f"{path}: damaged Follower file: {e}") from None
    return follower
