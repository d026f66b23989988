"""Goal-switching network of SSRL (paper section 4.3, eqs. 10-11).

A weight w_jm links situation F^j to internal goal G^m. In situation j the Follower draws its
goal from a Boltzmann distribution over w_j (eq. 10), and after pursuing goal m for a while it
moves w_jm towards the reward R it collected (eq. 11). Under the paper's assumptions A1-A3 the
goal that is easiest to achieve in a situation is the partner's intention, so the network
ends up selecting it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ssrl.learners.predictors import (
    StateDict,
    _check_float,
    _check_index,
    _check_int,
    _readonly,
    _state_array,
    _state_scalar,
)
from ssrl.learners.qlearning import _boltzmann, _check_rng, _draw_row

__all__ = ["GoalSwitchingNetwork"]


class GoalSwitchingNetwork:
    """Weights w (n_situations x n_goals) from situations to internal goals (eqs. 10-11).

    Rows are added as the recognizer allocates situations (:meth:`add_situation`) and the
    last one removed again if its candidate is dropped (:meth:`remove_last_situation`).

    Args:
        n_situations: initial number of rows (>= 0; the recognizer starts with none).
        n_goals: number of internal goals q (>= 1).
        inverse_temperature: B >= 0 of eq. 10; 0 selects goals uniformly.
        lr: learning rate nu in (0, 1] of eq. 11.
        init: initial weight of every (new) row entry (finite).
    """

    def __init__(
        self,
        n_situations: int,
        n_goals: int,
        inverse_temperature: float,
        lr: float,
        init: float = 0.0,
    ) -> None:
        n_situations = _check_int("n_situations", n_situations, minimum=0)
        self._n_goals = _check_int("n_goals", n_goals, minimum=1)
        self._beta = _check_float("inverse_temperature", inverse_temperature, low=0.0)
        self._lr = _check_float("lr", lr, low=0.0, high=1.0, low_open=True)
        self._init = _check_float("init", init)
        self._weights = np.full((n_situations, self._n_goals), self._init)

    @property
    def n_situations(self) -> int:
        return self._weights.shape[0]

    @property
    def n_goals(self) -> int:
        return self._n_goals

    @property
    def inverse_temperature(self) -> float:
        return self._beta

    @property
    def lr(self) -> float:
        return self._lr

    @property
    def weights(self) -> np.ndarray:
        """Read-only view of w, shape (n_situations, n_goals)."""
        return _readonly(self._weights)

    def probabilities(self, j: int) -> np.ndarray:
        """p(m | j) = exp(B w_jm) / sum_i exp(B w_ji), eq. 10, shape (n_goals,).

        Computed with max_m w_jm subtracted, so it is finite for any finite weights.
        """
        j = _check_index("j", j, self.n_situations)
        return _boltzmann(self._weights[j], self._beta)

    def select(self, j: int, rng: np.random.Generator) -> int:
        """Draw an internal goal for situation j from eq. 10."""
        j = _check_index("j", j, self.n_situations)
        _check_rng(rng)
        return _draw_row(self._weights, j, self._beta, rng)

    def _select(self, j: int, rng: np.random.Generator) -> int:
        """select() for an in-range int j and a Generator, checked already."""
        return _draw_row(self._weights, j, self._beta, rng)

    def greedy(self, j: int) -> int:
        """Most strongly connected goal of situation j; ties go to the lowest index."""
        j = _check_index("j", j, self.n_situations)
        return int(np.argmax(self._weights[j]))

    def update(self, j: int, m: int, reward: float) -> None:
        """Eq. 11: w_jm <- nu R + (1 - nu) w_jm, R the reward summed while pursuing goal m."""
        j = _check_index("j", j, self.n_situations)
        m = _check_index("m", m, self._n_goals)
        reward = _check_float("reward", reward)
        self._weights[j, m] = self._lr * reward + (1.0 - self._lr) * self._weights[j, m]

    def add_situation(self) -> int:
        """Append a row of ``init`` weights for a new situation; returns its index."""
        row = np.full((1, self._n_goals), self._init)
        self._weights = np.concatenate([self._weights, row], axis=0)
        return self.n_situations - 1

    def reset_situation(self, j: int) -> None:
        """Set row j back to ``init``."""
        j = _check_index("j", j, self.n_situations)
        self._weights[j] = self._init

    def remove_last_situation(self) -> None:
        """Delete the last row (the row of a candidate situation that was dropped)."""
        if self.n_situations == 0:
            raise ValueError("remove_last_situation: there is no situation to remove")
        self._weights = self._weights[:-1].copy()

    def state_dict(self) -> StateDict:
        return {
            "n_situations": self.n_situations,
            "n_goals": self._n_goals,
            "inverse_temperature": self._beta,
            "lr": self._lr,
            "init": self._init,
            "weights": self._weights.copy(),
        }

    @classmethod
    def from_state_dict(cls, d: Mapping[str, Any]) -> GoalSwitchingNetwork:
        new = cls(
            _state_scalar(d, "n_situations"),
            _state_scalar(d, "n_goals"),
            _state_scalar(d, "inverse_temperature"),
            _state_scalar(d, "lr"),
            _state_scalar(d, "init"),
        )
        new._weights = _state_array(d, "weights", (new.n_situations, new._n_goals))
        return new

    def __repr__(self) -> str:
        return (
            f"GoalSwitchingNetwork(n_situations={self.n_situations}, n_goals={self._n_goals}, "
            f"inverse_temperature={self._beta!r}, lr={self._lr!r})"
        )
