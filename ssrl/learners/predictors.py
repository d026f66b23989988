"""Locally linear state predictors F^j of SSRL (paper section 4.1, eq. 4).

Each situation j owns one predictor F^j that maps a feature vector phi (built by the caller
from the state x and the motor output u) to the predicted observation y. The paper learns
F^j "by ridge regression based on the assimilated experiences"; here that regression is done
incrementally by recursive least squares so the cost per sample does not grow with the
number of samples.

This module also holds the small argument checks shared by the other learner modules.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from typing import Any

import numpy as np

# A saved state: a flat mapping of names to numpy arrays or JSON-able scalars, so that it can
# be written with ``np.savez`` (loaded with ``allow_pickle=False``) or, scalars only, as JSON.
StateDict = dict[str, np.ndarray | int | float | bool]

__all__ = ["LinearPredictor", "StateDict"]


# --------------------------------------------------------------------------------------------
# Shared argument checks (private to the learners package).
# --------------------------------------------------------------------------------------------


def _check_int(name: str, value: Any, minimum: int | None = None) -> int:
    # bool is an int subclass; accepting True as "1 predictor" would hide caller bugs.
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value


def _check_index(name: str, value: Any, size: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer index, got {value!r}")
    value = int(value)
    if not 0 <= value < size:
        raise ValueError(f"{name} must be in [0, {size}), got {value}")
    return value


def _check_float(
    name: str,
    value: Any,
    *,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Return ``value`` as a finite float in the given interval, else raise ValueError."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    value = float(value)
    lo_ok = value > low if low_open else value >= low
    hi_ok = value < high if high_open else value <= high
    if not math.isfinite(value) or not lo_ok or not hi_ok:
        interval = f"{'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
        raise ValueError(f"{name} must be finite and in {interval}, got {value!r}")
    return value


def _as_vector(name: str, value: Any, size: int) -> np.ndarray:
    """Return ``value`` as a fresh finite float64 vector of shape (size,), else raise."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {value!r}") from exc
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got shape {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(
            f"{name} must be finite; non-finite values {arr[bad].tolist()} at indices "
            f"{bad.tolist()}"
        )
    return arr


def _state_scalar(d: Mapping[str, Any], key: str) -> Any:
    # np.savez turns scalars into 0-d arrays; accept both those and plain Python scalars.
    if key not in d:
        raise ValueError(f"state dict is missing key {key!r}")
    value = d[key]
    if isinstance(value, np.ndarray):
        if value.shape != ():
            raise ValueError(f"state dict entry {key!r} must be a scalar, got shape {value.shape}")
        value = value.item()
    return value


def _state_array(d: Mapping[str, Any], key: str, shape: tuple[int, ...]) -> np.ndarray:
    if key not in d:
        raise ValueError(f"state dict is missing key {key!r}")
    arr = np.array(d[key], dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"state dict entry {key!r} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"state dict entry {key!r} contains non-finite values")
    return arr


def _readonly(arr: np.ndarray) -> np.ndarray:
    view = arr.view()
    view.flags.writeable = False
    return view


# --------------------------------------------------------------------------------------------
# The predictor.
# --------------------------------------------------------------------------------------------


class LinearPredictor:
    """Locally linear state predictor F^j(phi) = W^T phi, fitted by incremental ridge regression.

    After assimilating samples (phi_i, y_i), i = 1..n, the weights equal the closed-form ridge
    solution ``W = (X^T X + ridge I)^-1 X^T Y`` (X rows phi_i, Y rows y_i). They are maintained
    by recursive least squares: with ``P = (ridge I + sum_i phi_i phi_i^T)^-1`` (initially
    ``I / ridge``) and ``W = 0``, each sample costs O(d^2) through the Sherman-Morrison identity

        u = P phi,   k = u / (1 + phi^T u),   W <- W + k e^T,   P <- P - u k^T

    where ``e = y - W^T phi`` is the a-priori prediction error.

    The state is one block ``B = [P; W^T]`` of shape (d + n_outputs, d), so that one
    matrix-vector product ``B phi = [u; W^T phi]`` gives the gain direction and the prediction
    together, and the whole update is one rank-one downdate of B (`_downdated`).

    Numerical stability: the downdate of P is formed as ``v v^T`` with ``v = u / sqrt(1 + phi^T
    u)``, whose entries ``v_i v_j`` and ``v_j v_i`` are the same floating-point product, so P
    stays exactly symmetric from update to update (starting from the symmetric ``I / ridge``).
    Over hundreds of thousands of updates an asymmetric rounding of ``u k^T`` would accumulate
    an antisymmetric part in P, which feeds back into the gain and can destroy positive
    definiteness. An update whose result would not be finite is rejected as a whole.

    The model has no implicit bias term: append a constant feature to phi for an affine F^j.

    Args:
        n_features: dimension d of phi (>= 1).
        n_outputs: dimension of y (>= 1).
        ridge: ridge strength lambda > 0; it also keeps P well defined for collinear or
            constant features.
    """

    def __init__(self, n_features: int, n_outputs: int, ridge: float) -> None:
        self._n_features = _check_int("n_features", n_features, minimum=1)
        self._n_outputs = _check_int("n_outputs", n_outputs, minimum=1)
        self._ridge = _check_float("ridge", ridge, low=0.0, low_open=True)
        self._block = _fresh_block(self._n_features, self._n_outputs, self._ridge)
        self._n_samples = 0

    # -- properties -------------------------------------------------------------------------

    @property
    def n_features(self) -> int:
        return self._n_features

    @property
    def n_outputs(self) -> int:
        return self._n_outputs

    @property
    def ridge(self) -> float:
        return self._ridge

    @property
    def n_samples(self) -> int:
        """Number of samples assimilated so far."""
        return self._n_samples

    @property
    def weights(self) -> np.ndarray:
        """Read-only view of W, shape (n_features, n_outputs); F(phi) = W^T phi."""
        return _readonly(self._weights)

    @property
    def inverse_gram(self) -> np.ndarray:
        """Read-only view of P = (ridge I + sum phi phi^T)^-1, shape (n_features, n_features)."""
        return _readonly(self._block[: self._n_features])

    @property
    def _weights(self) -> np.ndarray:
        # W as a view of the block's last rows (W^T); an update replaces the block, so a view
        # handed out earlier keeps the weights it showed.
        return self._block[self._n_features :].T

    @_weights.setter
    def _weights(self, weights: np.ndarray) -> None:
        block = self._block.copy()
        block[self._n_features :] = np.asarray(weights, dtype=np.float64).T
        self._block = block

    # -- prediction and learning ------------------------------------------------------------

    def predict(self, phi: np.ndarray) -> np.ndarray:
        """Predicted observation F^j(phi), shape (n_outputs,)."""
        return self._predict(_as_vector("phi", phi, self._n_features))

    def error(self, phi: np.ndarray, y: np.ndarray) -> float:
        """Squared prediction error e^j = ||y - F^j(phi)||^2 (eq. 4); inf if it overflows."""
        phi = _as_vector("phi", phi, self._n_features)
        y = _as_vector("y", y, self._n_outputs)
        return self._error(phi, y)

    def update(self, phi: np.ndarray, y: np.ndarray) -> None:
        """Assimilate one sample (phi, y) by recursive least squares, O(d^2).

        Raises:
            ValueError: if phi or y has the wrong shape or non-finite entries, or if the
                update would make the state non-finite; the state is then unchanged.
        """
        phi = _as_vector("phi", phi, self._n_features)
        y = _as_vector("y", y, self._n_outputs)
        self._update(phi, y)

    def copy(self) -> LinearPredictor:
        """Independent deep copy."""
        return _from_block(self._block.copy(), self._ridge, self._n_samples)

    # -- persistence ------------------------------------------------------------------------

    def state_dict(self) -> StateDict:
        """Flat, pickle-free state: arrays for W and P, Python scalars for the rest."""
        return {
            "n_features": self._n_features,
            "n_outputs": self._n_outputs,
            "ridge": self._ridge,
            "n_samples": self._n_samples,
            "weights": self._weights.copy(),
            "inverse_gram": self._block[: self._n_features].copy(),
        }

    @classmethod
    def from_state_dict(cls, d: Mapping[str, Any]) -> LinearPredictor:
        """Rebuild a predictor from :meth:`state_dict` output (also after np.savez/np.load)."""
        new = cls(
            _state_scalar(d, "n_features"),
            _state_scalar(d, "n_outputs"),
            _state_scalar(d, "ridge"),
        )
        new._n_samples = _check_int("n_samples", _state_scalar(d, "n_samples"), minimum=0)
        weights = _state_array(d, "weights", (new._n_features, new._n_outputs))
        inverse_gram = _state_array(d, "inverse_gram", (new._n_features, new._n_features))
        new._block = np.concatenate([inverse_gram, weights.T])
        return new

    def __repr__(self) -> str:
        return (
            f"LinearPredictor(n_features={self._n_features}, n_outputs={self._n_outputs}, "
            f"ridge={self._ridge!r}, n_samples={self._n_samples})"
        )

    # -- unchecked internals, for callers that validated phi and y already -------------------

    def _predict(self, phi: np.ndarray) -> np.ndarray:
        return self._block[self._n_features :] @ phi

    def _error(self, phi: np.ndarray, y: np.ndarray) -> float:
        # An error too large for float64 is reported as inf rather than warned about; the
        # recognizer turns it into a clear ValueError.
        with np.errstate(over="ignore", invalid="ignore"):
            return self._error_quiet(phi, y)

    def _error_quiet(self, phi: np.ndarray, y: np.ndarray) -> float:
        """_error for a caller that already holds ``np.errstate(over=..., invalid=...)``
        ignoring; one context per control step instead of one per predictor."""
        residual = y - self._block[self._n_features :] @ phi
        if self._n_outputs == 1:
            # Python floats overflow to inf silently, as the errstate asks of numpy.
            r = residual.item()
            return r * r
        return float(residual @ residual)

    def _update(self, phi: np.ndarray, y: np.ndarray) -> None:
        with np.errstate(over="ignore", invalid="ignore"):
            self._update_quiet(phi, y)

    def _update_quiet(self, phi: np.ndarray, y: np.ndarray) -> None:
        """_update for a caller that already holds ``np.errstate`` ignoring over and invalid.

        Raises ValueError (state unchanged) where the result would not be finite.
        """
        g = self._block @ phi
        g[self._n_features :] -= y
        block = _downdated(self._block, phi, g)
        if block is None:
            raise _rejected(phi, y)
        self._block = block
        self._n_samples += 1


_sum = np.add.reduce


def _fresh_block(n_features: int, n_outputs: int, ridge: float) -> np.ndarray:
    """[P; W^T] of a predictor that has seen nothing: P = I / ridge, W = 0."""
    block = np.zeros((n_features + n_outputs, n_features))
    block[:n_features] = np.eye(n_features) / ridge
    return block


def _from_block(block: np.ndarray, ridge: float, n_samples: int) -> LinearPredictor:
    """A LinearPredictor owning `block` ([P; W^T], shape (d + n_outputs, d))."""
    new = LinearPredictor.__new__(LinearPredictor)
    new._n_features = block.shape[1]
    new._n_outputs = block.shape[0] - block.shape[1]
    new._ridge = ridge
    new._block = block
    new._n_samples = n_samples
    return new


def _downdated(block: np.ndarray, phi: np.ndarray, g: np.ndarray) -> np.ndarray | None:
    """The RLS update of one predictor's block ``B = [P; W^T]``, as a new array; None where
    the result would not be finite. The caller holds ``np.errstate`` ignoring over and invalid.

    ``g = B phi - [0; y] = [u; W^T phi - y]`` is given (the recognizer has it from the product
    that gave every predictor's error). With ``h = g / sqrt(1 + phi^T u)`` the update is
    ``B <- B - h h[:d]^T``: ``P - u u^T / (1 + phi^T u)`` and ``W^T + e u^T / (1 + phi^T u)``
    (``e = y - W^T phi``), the Sherman-Morrison recursion of `LinearPredictor`.
    """
    d = phi.shape[0]
    u = g[:d]
    # 1 + phi^T P phi >= 1 in exact arithmetic because P is positive definite; rounding
    # in a nearly singular direction could push it below, so do not let it shrink.
    denom = max(1.0 + float(u @ phi), 1.0)
    h = g * (1.0 / math.sqrt(denom))
    new = np.multiply.outer(h, h[:d])
    np.subtract(block, new, out=new)
    # Checking denom too: with |phi| ~ 1e200, phi^T u overflows to inf, h becomes 0 and the
    # "update" would silently assimilate nothing. A non-finite u_i or residual shows in the
    # new block (its square or product is inf or NaN there). A finite sum proves every entry
    # finite (an inf or NaN entry makes it inf or NaN); only a sum that is not finite needs
    # the elementwise test.
    if math.isfinite(denom) and (
        math.isfinite(float(_sum(new, None))) or bool(np.isfinite(new).all())
    ):
        return new
    return None


def _rejected(phi: np.ndarray, y: Any) -> ValueError:
    return ValueError(
        "update rejected: it would make the predictor state non-finite "
        f"(|phi|max={np.max(np.abs(phi)):.3g}, |y|max={np.max(np.abs(y)):.3g})"
    )
