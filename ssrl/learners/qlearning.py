"""Tabular Q-learning for the Follower's policies (paper section 4.2, eqs. 7-9).

The Follower's state s = [rho, alpha] (distance and bearing to its current internal goal) is
discretised into 10 x 8 cells and its action set is the 5 x 2 product of handle angles and
wheel speeds (section 5.1). Each internal goal G^m gets its own :class:`QTable`.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ssrl.learners.kernels import boltzmann_index, q_update, q_update_at, state_cell
from ssrl.learners.predictors import (
    StateDict,
    _check_float,
    _check_index,
    _check_int,
    _readonly,
    _state_array,
    _state_scalar,
)

__all__ = [
    "FOLLOWER_ACTIONS",
    "FOLLOWER_DRIVE",
    "FOLLOWER_STEER",
    "QTable",
    "StateDiscretizer",
]

FOLLOWER_STEER: tuple[float, ...] = (-math.pi / 4, -math.pi / 8, 0.0, math.pi / 8, math.pi / 4)
"""Follower handle angles theta_F in radians (section 5.1)."""

FOLLOWER_DRIVE: tuple[float, ...] = (0.0, 3.0)
"""Follower wheel speeds omega_F (section 5.1)."""


def _follower_actions() -> np.ndarray:
    actions = np.array([(theta, omega) for theta in FOLLOWER_STEER for omega in FOLLOWER_DRIVE])
    actions.flags.writeable = False
    return actions


FOLLOWER_ACTIONS: np.ndarray = _follower_actions()
"""Read-only (10, 2) array of (theta_F, omega_F); steer-major: row = 2 * i_steer + i_drive."""


class StateDiscretizer:
    """Maps the Follower's continuous state s = [rho, alpha] to a cell index (section 5.1).

    rho (distance to the goal, >= 0) is cut into ``n_rho`` equal bins on [0, rho_max]; every
    rho >= rho_max falls in the last bin, so far-away goals share one "far" cell.

    alpha (bearing to the goal in radians, any real; wrapped to [-pi, pi)) is cut into
    ``n_alpha`` equal bins with edges -pi + k * 2 pi / n_alpha. ``n_alpha`` must be even, so
    0 is always an edge, shared by the two middle bins: [-w, 0) "goal slightly to one side"
    and [0, w) "goal slightly to the other side". The alternative, a bin centred on
    alpha = 0, would lump together bearings that need opposite steering; with the split at 0
    the sign of the bearing, which decides the steering direction, is always known from the
    cell. The wrap-around edge at +-pi joins the first and last bins, which are physically
    adjacent (goal behind).

    The flat index is ``i_rho * n_alpha + i_alpha``.
    """

    def __init__(self, rho_max: float, n_rho: int = 10, n_alpha: int = 8) -> None:
        self._rho_max = _check_float("rho_max", rho_max, low=0.0, low_open=True)
        self._n_rho = _check_int("n_rho", n_rho, minimum=1)
        self._n_alpha = _check_int("n_alpha", n_alpha, minimum=2)
        if self._n_alpha % 2:
            raise ValueError(f"n_alpha must be even so that 0 is a bin edge, got {n_alpha}")
        self._rho_edges = np.linspace(0.0, self._rho_max, self._n_rho + 1)
        self._alpha_edges = np.linspace(-math.pi, math.pi, self._n_alpha + 1)

    @property
    def rho_max(self) -> float:
        return self._rho_max

    @property
    def n_rho(self) -> int:
        return self._n_rho

    @property
    def n_alpha(self) -> int:
        return self._n_alpha

    @property
    def n_states(self) -> int:
        """Number of cells, n_rho * n_alpha."""
        return self._n_rho * self._n_alpha

    @property
    def rho_edges(self) -> np.ndarray:
        """Read-only bin edges of rho, shape (n_rho + 1,), from 0 to rho_max."""
        return _readonly(self._rho_edges)

    @property
    def alpha_edges(self) -> np.ndarray:
        """Read-only bin edges of alpha, shape (n_alpha + 1,), from -pi to pi."""
        return _readonly(self._alpha_edges)

    @staticmethod
    def wrap_angle(alpha: float) -> float:
        """alpha wrapped to [-pi, pi)."""
        wrapped = (alpha + math.pi) % (2.0 * math.pi) - math.pi
        # The modulo can round a tiny negative input up to exactly 2 pi, giving +pi.
        return wrapped - 2.0 * math.pi if wrapped >= math.pi else wrapped

    def index(self, rho: float, alpha: float) -> int:
        """Flat cell index of s = [rho, alpha], in [0, n_states)."""
        rho = _check_float("rho", rho, low=0.0)
        alpha = _check_float("alpha", alpha)
        return self._index(rho, alpha)

    def _index(self, rho: float, alpha: float) -> int:
        """index() for a finite float rho >= 0 and a finite float alpha, checked already."""
        # Wrapped as `wrap_angle`, then bisected on the stored edges (kernels.state_cell), so
        # the cell boundaries are exactly where rho_edges / alpha_edges say they are; bins are
        # closed on the left (searchsorted side="right").
        return state_cell(self._rho_edges, self._alpha_edges, rho, alpha)

    def __repr__(self) -> str:
        return (
            f"StateDiscretizer(rho_max={self._rho_max!r}, n_rho={self._n_rho}, "
            f"n_alpha={self._n_alpha})"
        )


# --------------------------------------------------------------------------------------------
# Boltzmann selection, shared with the goal-switching network (eq. 10 has the same form).
# --------------------------------------------------------------------------------------------


def _boltzmann(values: np.ndarray, beta: float) -> np.ndarray:
    """exp(beta v_a) / sum_a' exp(beta v_a'), shifted by max v so it cannot overflow."""
    if beta == 0.0:
        # Handled apart because 0 * (-inf) below would be NaN when values span > 1.8e308.
        return np.full(values.shape, 1.0 / values.size)
    row = values.tolist()
    if math.isfinite(sum(row)):
        weights = _exp_weights(row, beta)
        total = sum(weights)
        return np.array([w / total for w in weights])
    # A NaN or inf among the values: numpy's NaN propagation decides.
    with np.errstate(over="ignore", invalid="ignore"):
        weights = np.exp((values - values.max()) * beta)
    weights /= np.add.reduce(weights)
    return weights


def _exp_weights(row: list[float], beta: float) -> list[float]:
    """The unnormalised weights exp(beta (v - max v)) of a finite row, on Python floats: for a
    handful of entries numpy's per-call overhead costs more than the arithmetic. Every
    exponent is <= 0, so math.exp cannot overflow (an exponent that overflows to -inf gives
    the right weight, 0), and the largest entry's weight is exactly 1."""
    top = max(row)
    return [math.exp((v - top) * beta) for v in row]


def _draw(row: list[float], beta: float, rng: np.random.Generator) -> int:
    """An index drawn from the Boltzmann distribution of `row` (Python floats) at inverse
    temperature `beta`: `_sample_unchecked(_boltzmann(row, beta), rng)`, without building the
    normalised probabilities (the inverse CDF scales the draw by the total instead)."""
    if beta == 0.0 or not math.isfinite(sum(row)):
        return _sample_unchecked(_boltzmann(np.array(row), beta), rng)
    cdf = list(itertools.accumulate(_exp_weights(row, beta)))
    choice = bisect.bisect_right(cdf, rng.random() * cdf[-1])
    return min(choice, len(cdf) - 1)


def _draw_row(values: np.ndarray, s: int, beta: float, rng: np.random.Generator) -> int:
    """`_draw(values[s].tolist(), beta, rng)` for a row of a 2-d float64 array: at beta > 0 one
    compiled call (`kernels.boltzmann_index`); one uniform draw either way."""
    if beta == 0.0:
        return _draw(values[s].tolist(), beta, rng)
    u = rng.random()
    choice = boltzmann_index(values, s, beta, u)
    if choice < 0:  # a NaN or inf in the row: numpy's NaN propagation decides
        choice = _sample_at(_boltzmann(values[s], beta), u)
    return choice


def _check_rng(rng: Any) -> None:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")


def _sample_unchecked(probabilities: np.ndarray, rng: np.random.Generator) -> int:
    return _sample_at(probabilities, rng.random())


def _sample_at(probabilities: np.ndarray, u: float) -> int:
    # Inverse CDF at one uniform draw u; bisect_right (searchsorted side="right") can never
    # pick an entry whose probability is 0. The running sum is sequential, as np.cumsum's, so
    # the CDF is the same to the bit.
    cdf = list(itertools.accumulate(probabilities.tolist()))
    choice = bisect.bisect_right(cdf, u * cdf[-1])
    return min(choice, len(cdf) - 1)


class QTable:
    """Tabular action-value function Q(s, a) learned by Q-learning (eqs. 7-9).

    Args:
        n_states: number of discrete states (>= 1).
        n_actions: number of discrete actions (>= 1).
        lr: learning rate alpha in (0, 1].
        gamma: discount factor in [0, 1).
        init: initial value of every Q(s, a) (finite).
    """

    def __init__(
        self, n_states: int, n_actions: int, lr: float, gamma: float, init: float = 0.0
    ) -> None:
        self._n_states = _check_int("n_states", n_states, minimum=1)
        self._n_actions = _check_int("n_actions", n_actions, minimum=1)
        self._lr = _check_float("lr", lr, low=0.0, high=1.0, low_open=True)
        self._gamma = _check_float("gamma", gamma, low=0.0, high=1.0, high_open=True)
        self._init = _check_float("init", init)
        self._values = np.full((self._n_states, self._n_actions), self._init)

    @property
    def n_states(self) -> int:
        return self._n_states

    @property
    def n_actions(self) -> int:
        return self._n_actions

    @property
    def lr(self) -> float:
        return self._lr

    @property
    def gamma(self) -> float:
        return self._gamma

    @property
    def values(self) -> np.ndarray:
        """Read-only view of Q, shape (n_states, n_actions)."""
        return _readonly(self._values)

    def update(self, s: int, a: int, r: float, s_next: int, terminal: bool) -> float:
        """One Q-learning step, eq. 7: Q(s,a) <- Q(s,a) + lr (r + gamma V(s') - Q(s,a)).

        V(s') = max_a' Q(s', a'), or 0 if the transition ended the episode.

        Returns:
            The TD error r + gamma V(s') - Q(s, a) before the update.
        """
        s = _check_index("s", s, self._n_states)
        a = _check_index("a", a, self._n_actions)
        s_next = _check_index("s_next", s_next, self._n_states)
        r = _check_float("r", r)
        return self._update(s, a, r, s_next, terminal)

    def _update(self, s: int, a: int, r: float, s_next: int, terminal: bool) -> float:
        """update() for in-range int indices and a finite float r, checked already."""
        return q_update(self._values, s, a, r, s_next, terminal, self._lr, self._gamma)

    def _update_at(
        self,
        cells: StateDiscretizer,
        s: int,
        a: int,
        r: float,
        rho: float,
        alpha: float,
        terminal: bool,
    ) -> int:
        """`_update(s, a, r, cells._index(rho, alpha), terminal)` in one compiled call
        (`kernels.q_update_at`), returning that next cell: a Follower's learning step, for
        in-range int indices and finite floats r, rho >= 0 and alpha, checked already."""
        return q_update_at(
            self._values,
            cells._rho_edges,
            cells._alpha_edges,
            rho,
            alpha,
            s,
            a,
            r,
            terminal,
            self._lr,
            self._gamma,
        )

    def greedy(self, s: int) -> int:
        """Greedy action argmax_a Q(s, a), eq. 8; ties go to the lowest index."""
        s = _check_index("s", s, self._n_states)
        return int(np.argmax(self._values[s]))

    def probabilities(self, s: int, beta: float) -> np.ndarray:
        """Boltzmann probabilities p(a|s) = exp(beta Q(s,a)) / sum_a' exp(beta Q(s,a')), eq. 9.

        The paper's eq. 9 omits the exp in the denominator (a typo). Computed with the max of
        Q(s, .) subtracted, so it is finite for any finite Q and beta; beta = 0 is uniform.
        """
        s = _check_index("s", s, self._n_states)
        beta = _check_float("beta", beta, low=0.0)
        return _boltzmann(self._values[s], beta)

    def boltzmann(self, s: int, beta: float, rng: np.random.Generator) -> int:
        """Draw an action from the Boltzmann distribution of eq. 9."""
        s = _check_index("s", s, self._n_states)
        beta = _check_float("beta", beta, low=0.0)
        _check_rng(rng)
        return _draw_row(self._values, s, beta, rng)

    def _boltzmann(self, s: int, beta: float, rng: np.random.Generator) -> int:
        """boltzmann() for an in-range int s, a finite float beta >= 0 and a Generator."""
        return _draw_row(self._values, s, beta, rng)

    def state_dict(self) -> StateDict:
        return {
            "n_states": self._n_states,
            "n_actions": self._n_actions,
            "lr": self._lr,
            "gamma": self._gamma,
            "init": self._init,
            "values": self._values.copy(),
        }

    @classmethod
    def from_state_dict(cls, d: Mapping[str, Any]) -> QTable:
        new = cls(
            _state_scalar(d, "n_states"),
            _state_scalar(d, "n_actions"),
            _state_scalar(d, "lr"),
            _state_scalar(d, "gamma"),
            _state_scalar(d, "init"),
        )
        new._values = _state_array(d, "values", (new._n_states, new._n_actions))
        return new

    def __repr__(self) -> str:
        return (
            f"QTable(n_states={self._n_states}, n_actions={self._n_actions}, lr={self._lr!r}, "
            f"gamma={self._gamma!r})"
        )
