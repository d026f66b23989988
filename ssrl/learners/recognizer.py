"""Situation recognizer of SSRL (paper section 4.1, eqs. 4-6 and the three hypothesis tests).

The recognizer keeps a list of established locally linear predictors F^j, one per situation,
and an exponentially averaged prediction error for each. From the averaged errors it forms the
posterior over situations (eq. 5), picks the most probable situation (eq. 6), and then, by
comparing that situation's averaged error with two thresholds, either lets its predictor
assimilate the sample (case 1), starts an exceptional candidate predictor for a new situation
(case 2), or ignores the sample (case 3).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ssrl.learners.kernels import CASES, OK, OVERFLOW, recognizer_infer, recognizer_step
from ssrl.learners.predictors import (
    LinearPredictor,
    StateDict,
    _as_vector,
    _check_float,
    _check_int,
    _fresh_block,
    _from_block,
    _readonly,
    _rejected,
    _state_array,
    _state_scalar,
)

__all__ = ["Recognition", "RecognizerConfig", "SituationRecognizer", "posterior"]

Case = Literal["assimilate", "allocate", "ignore", "candidate", "capped"]


def posterior(avg_errors: np.ndarray, sigma: float) -> np.ndarray:
    """Posterior over situations P(j | e_bar), eq. 5: softmax of -e_bar_j / (2 sigma^2).

    Evaluated with the logsumexp shift: the smallest averaged error is subtracted before
    scaling, so the best situation has exponent 0 and every other exponent is <= 0. The
    result is therefore finite, non-negative and sums to 1 even for errors near 1e300 with a
    tiny sigma (where the unshifted exponents would be -inf for every j, giving 0/0). Dividing
    by sigma twice instead of by sigma^2 keeps sigma^2 from underflowing to 0.

    Args:
        avg_errors: averaged errors e_bar_j, shape (p,), finite. p may be 0.
        sigma: temperature sigma > 0 of eq. 5.

    Returns:
        Array of shape (p,); empty if p == 0.
    """
    sigma = _check_float("sigma", sigma, low=0.0, low_open=True)
    try:
        e = np.array(avg_errors, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"avg_errors must be a numeric array, got {avg_errors!r}") from exc
    if e.ndim != 1:
        raise ValueError(f"avg_errors must be one-dimensional, got shape {e.shape}")
    if e.size == 0:
        return np.empty(0)
    if not np.all(np.isfinite(e)):
        raise ValueError(f"avg_errors must be finite, got {e.tolist()}")
    return _posterior(e, sigma)


def _posterior(e: np.ndarray, sigma: float) -> np.ndarray:
    """posterior() for a finite float64 vector ``e`` of length >= 1 and a valid sigma."""
    with np.errstate(over="ignore"):
        return _posterior_quiet(e, sigma)


def _posterior_quiet(e: np.ndarray, sigma: float) -> np.ndarray:
    """_posterior for a caller that already holds ``np.errstate(over="ignore")``."""
    return np.array(_posterior_values(e.tolist(), sigma))


def _posterior_values(values: list[float], sigma: float) -> list[float]:
    """The posterior of the averaged errors given as Python floats, as Python floats."""
    # On Python floats: for a handful of situations numpy's per-call overhead would cost more
    # than the arithmetic. Every exponent is <= 0 (the smallest error is subtracted), so
    # math.exp cannot overflow; one that overflows to -inf in the scaling gives weight 0, the
    # right weight. The best situation's weight is exp(0) = 1, so the sum is >= 1.
    best = min(values)
    weights = [math.exp(-((v - best) / sigma / sigma / 2.0)) for v in values]
    total = sum(weights)
    return [w / total for w in weights]


_NO_ERRORS = np.empty(0)
_NO_ERRORS.flags.writeable = False


def _recognition(
    rows: np.ndarray,
    selected: int,
    case: Case,
    allocated: bool,
    promoted: bool,
    dropped: bool,
    n_situations: int,
    candidate_avg_error: float,
    candidate_error: float,
) -> Recognition:
    """A Recognition of the rows (errors, averaged errors, posterior), built as its frozen
    dataclass __init__ would build it but with one attribute write, not ten: it is made on
    every control step."""
    r = _new(Recognition)
    _set(
        r,
        "__dict__",
        {
            "errors": rows[0],
            "avg_errors": rows[1],
            "posterior": rows[2],
            "selected": selected,
            "case": case,
            "allocated": allocated,
            "promoted": promoted,
            "dropped": dropped,
            "n_situations": n_situations,
            "candidate_avg_error": candidate_avg_error,
            "candidate_error": candidate_error,
        },
    )
    return r


def _overflowed(phi: np.ndarray, y: Any) -> ValueError:
    return ValueError(
        "prediction error overflowed; phi or y is too large in magnitude "
        f"(|phi|max={np.max(np.abs(phi)):.3g}, |y|max={np.max(np.abs(y)):.3g})"
    )


_new, _set = object.__new__, object.__setattr__


@dataclass(frozen=True)
class RecognizerConfig:
    """Parameters of the situation recognizer (section 4.1).

    Attributes:
        sigma: temperature sigma > 0 of the posterior, eq. 5.
        delta_l: lower hypothesis-test threshold, 0 < delta_l < delta_u (case 1 below it).
        delta_u: upper hypothesis-test threshold (case 2 above it).
        decay: rate lambda in (0, 1] of the exponential average e_bar <- (1-lambda) e_bar +
            lambda e; roughly 1/lambda samples are averaged.
        max_predictors: most established predictors, >= 1.
        promote_steps: consecutive steps, >= 1, a candidate's e_bar must stay below delta_l
            before it joins the established list.
        ridge: ridge strength > 0 of every predictor.
    """

    sigma: float
    delta_l: float
    delta_u: float
    decay: float
    max_predictors: int
    promote_steps: int
    ridge: float

    def __post_init__(self) -> None:
        def set_(name: str, value: Any) -> None:
            # Normalise the type (e.g. int sigma -> float) so saved states are uniform.
            object.__setattr__(self, name, value)

        prefix = "RecognizerConfig."
        set_("sigma", _check_float(prefix + "sigma", self.sigma, low=0.0, low_open=True))
        set_("delta_l", _check_float(prefix + "delta_l", self.delta_l, low=0.0, low_open=True))
        set_("delta_u", _check_float(prefix + "delta_u", self.delta_u, low=0.0, low_open=True))
        if not self.delta_l < self.delta_u:
            raise ValueError(
                f"RecognizerConfig.delta_l must be < delta_u, got delta_l={self.delta_l!r}, "
                f"delta_u={self.delta_u!r}"
            )
        set_(
            "decay",
            _check_float(prefix + "decay", self.decay, low=0.0, high=1.0, low_open=True),
        )
        set_("max_predictors", _check_int(prefix + "max_predictors", self.max_predictors, 1))
        set_("promote_steps", _check_int(prefix + "promote_steps", self.promote_steps, 1))
        set_("ridge", _check_float(prefix + "ridge", self.ridge, low=0.0, low_open=True))


@dataclass(frozen=True, eq=False)
class Recognition:
    """Outcome of one :meth:`SituationRecognizer.step`.

    The arrays describe the established predictors as they stand after the step (so a
    predictor promoted in this step is included, with the error it made on this sample), and
    all have length ``n_situations``. They are read-only.

    Attributes:
        errors: e^j of this sample for every established predictor, eq. 4.
        avg_errors: averaged errors e_bar^j after this sample.
        posterior: P(j | e_bar), eq. 5; empty if there is no established predictor.
        selected: the current situation. The most probable established situation (argmax of
            eq. 5; the paper's eq. 6 writes argmin, a typo), or, while a candidate is active,
            the candidate's index p = n_situations, which is also the index it gets when
            promoted. step() never returns -1: the first sample always allocates a candidate.
            Callers can use -1 for "no situation yet".
        case: "assimilate" (case 1, or a candidate dropped in favour of an established
            predictor), "allocate" (case 2, a candidate was created), "ignore" (case 3),
            "candidate" (the active candidate assimilated the sample), or "capped" (case 2 at
            max_predictors: sample ignored).
        allocated: a candidate was created in this step.
        promoted: the candidate joined the established list in this step.
        dropped: the candidate was discarded in this step.
        n_situations: number of established predictors after the step.
        candidate_avg_error: the candidate's e_bar after the step; NaN if none is active.
        candidate_error: the a-priori error e (eq. 4) of this sample for the candidate that
            was active before the step (before it learned the sample); NaN if none was.
    """

    errors: np.ndarray
    avg_errors: np.ndarray
    posterior: np.ndarray
    selected: int
    case: Case
    allocated: bool
    promoted: bool
    dropped: bool
    n_situations: int
    candidate_avg_error: float
    candidate_error: float = math.nan


class SituationRecognizer:
    """Recognizes situations by hypothesis tests on averaged prediction errors (section 4.1).

    Per sample (phi, y), in this order:

    (a) every established predictor j and the candidate (if any) compute e^j (eq. 4) before
        learning from the sample, and update e_bar^j <- (1-lambda) e_bar^j + lambda e^j.
        The averages are carried across calls and never reset.
    (b) With nothing yet, a candidate is allocated and assimilates the sample. Its e_bar
        starts at delta_u: it is treated as an outlier model until it has earned promotion.
    (c) While a candidate is active: if some established e_bar^j is below delta_l, the
        established predictor j* = argmax posterior is right after all, the candidate is
        dropped and j* assimilates the sample. Otherwise the candidate assimilates the
        sample; it is promoted (appended to the list, keeping its e_bar) once its e_bar has
        been below delta_l for ``promote_steps`` consecutive steps.
    (d) Otherwise, with j* = argmax posterior (eq. 5/6):
        case 1, e_bar^{j*} < delta_l: F^{j*} assimilates the sample;
        case 2, e_bar^{j*} > delta_u: a candidate is allocated with e_bar = e_bar^{j*} (as bad
        as the best existing model, so it must earn promotion) and assimilates the sample;
        case 3, otherwise: the sample is ignored and no predictor changes.

    j* is computed as argmin e_bar, which is the argmax of eq. 5 because the posterior is
    strictly decreasing in e_bar; working on e_bar avoids ties that exist only because the
    posterior rounded two different errors to the same probability. Ties go to the lowest
    index.

    Cap: the list never exceeds ``config.max_predictors``. In case 2 with a full list no
    candidate is allocated; the sample is ignored and reported as case "capped", with
    ``selected`` = j*. The situation is then misattributed to the closest existing one.

    Choosing ``promote_steps``: when a known situation returns, the predictor that fits it
    starts from e_bar ~ E (its error while the other situation held) and needs about
    ln(E / delta_l) / lambda steps to get below delta_l, while a candidate allocated at
    e_bar ~ delta_u needs ln(delta_u / delta_l) / lambda steps plus ``promote_steps``. Unless
    ``promote_steps`` exceeds about ln(E / delta_u) / lambda, the candidate wins and the
    returning situation gets a duplicate predictor instead of its old one.

    Args:
        config: recognizer parameters.
        n_features: dimension of phi.
        n_outputs: dimension of y.
    """

    def __init__(self, config: RecognizerConfig, n_features: int, n_outputs: int) -> None:
        if not isinstance(config, RecognizerConfig):
            raise TypeError(f"config must be a RecognizerConfig, got {type(config).__name__}")
        self._config = config
        self._n_features = _check_int("n_features", n_features, minimum=1)
        self._n_outputs = _check_int("n_outputs", n_outputs, minimum=1)
        # Every predictor's state [P; W^T] is one slot of a stack (`LinearPredictor` has the
        # layout): slots 0..p-1 the established predictors, slot p the candidate while one is
        # active (there is one only below the cap, so max_predictors slots suffice; the
        # stack doubles as predictors are allocated). A step (`kernels.recognizer_step`)
        # reads every slot's error and gain from the stack and writes the one that learns.
        self._blocks = np.zeros((min(config.max_predictors, 4), n_features + n_outputs, n_features))
        self._fresh = _fresh_block(self._n_features, self._n_outputs, config.ridge)
        self._n_samples = np.zeros(self._blocks.shape[0], dtype=np.int64)  # per slot
        self._n_est = 0
        self._candidate_on = False
        # The averaged errors of the established predictors: the last step's row, read-only
        # (a step makes a new one).
        self._avg_errors = _NO_ERRORS
        self._candidate_avg_error = 0.0
        self._candidate_streak = 0
        # The step kernel's parameters, in its order: read once (the config is frozen), not
        # six attribute lookups per step.
        self._kernel_params = (
            config.decay,
            config.delta_l,
            config.delta_u,
            config.max_predictors,
            config.promote_steps,
            config.sigma,
        )

    # -- read-only views -----------------------------------------------------------------------

    @property
    def config(self) -> RecognizerConfig:
        return self._config

    @property
    def n_features(self) -> int:
        return self._n_features

    @property
    def n_outputs(self) -> int:
        return self._n_outputs

    @property
    def n_situations(self) -> int:
        """Number of established predictors p (the candidate is not counted)."""
        return self._n_est

    @property
    def predictors(self) -> tuple[LinearPredictor, ...]:
        """Copies of the established predictors; changing them does not affect the recognizer."""
        return tuple(self._predictor(j) for j in range(self._n_est))

    @property
    def avg_errors(self) -> np.ndarray:
        """Averaged errors e_bar^j of the established predictors, shape (p,), read-only copy."""
        return _readonly(self._avg_errors.copy())

    @property
    def candidate_active(self) -> bool:
        return self._candidate_on

    @property
    def _candidate(self) -> LinearPredictor | None:
        """A copy of the active candidate predictor, or None (for Followers that read the
        candidate's own prediction before a step)."""
        return self._predictor(self._n_est) if self._candidate_on else None

    def _predictor(self, slot: int) -> LinearPredictor:
        return _from_block(
            self._blocks[slot].copy(), self._config.ridge, int(self._n_samples[slot])
        )

    # -- the algorithm -------------------------------------------------------------------------

    def step(self, phi: np.ndarray, y: np.ndarray) -> Recognition:
        """Process one sample: phi (n_features,) from (x_t, u_t), observed y_t (n_outputs,).

        Raises:
            ValueError: for a wrong shape or non-finite entries in phi or y, or if a
                prediction error or update overflows; the recognizer is then unchanged.
        """
        phi = _as_vector("phi", phi, self._n_features)
        y = _as_vector("y", y, self._n_outputs)
        return self._step(phi, y)

    def _step(self, phi: np.ndarray, y: Any) -> Recognition:
        """step() for a finite float64 phi (n_features,) and finite y (n_outputs floats, an
        array or a sequence), checked already."""
        n_est, was_candidate = self._n_est, self._candidate_on
        case, selected, new_n_est, candidate, cand_avg, cand_err, rows = self._advance(phi, y)
        return _recognition(
            rows,
            selected,
            CASES[case],
            candidate and not was_candidate,
            new_n_est > n_est,
            was_candidate and not candidate and new_n_est == n_est,
            new_n_est,
            cand_avg if candidate else math.nan,
            cand_err if was_candidate else math.nan,
        )

    def _step_lean(self, phi: np.ndarray, y: np.ndarray) -> tuple[int, np.ndarray, bool, bool]:
        """`_step` for a checked float64 phi and y, returning only what SSRL's Follower reads
        of its Recognition: (selected, posterior, allocated, dropped). The same step and state;
        it skips building the Recognition, once per control step."""
        n_est, was_candidate = self._n_est, self._candidate_on
        _, selected, new_n_est, candidate, _, _, rows = self._advance(phi, y)
        return (
            selected,
            rows[2],
            candidate and not was_candidate,
            was_candidate and not candidate and new_n_est == n_est,
        )

    def _advance(self, phi: np.ndarray, y: Any) -> tuple:
        """The step's arithmetic and state writes, shared by `_step` and `_step_lean`:
        (case, selected, n_est, candidate, candidate avg error, candidate error, rows)."""
        if type(y) is not np.ndarray or y.dtype != np.float64:
            y = np.asarray(y, dtype=np.float64)
        n_est = self._n_est
        if n_est >= self._blocks.shape[0]:  # slot n_est must exist for a new candidate
            self._grow()
        # The arithmetic, in the order of the cases of the class docstring, is one compiled
        # call (`kernels.recognizer_step`); it writes the state only where the step succeeds.
        code, case, selected, new_n_est, candidate, cand_avg, cand_err, streak, rows = (
            recognizer_step(
                self._blocks,
                self._n_samples,
                self._avg_errors,
                self._fresh,
                phi,
                y,
                n_est,
                self._candidate_on,
                self._candidate_avg_error,
                self._candidate_streak,
                *self._kernel_params,
            )
        )
        if code != OK:
            raise _overflowed(phi, y) if code == OVERFLOW else _rejected(phi, y)
        # One fresh array per step, never written again: the Recognition shares its rows
        # read-only with the recognizer.
        rows.setflags(write=False)
        self._n_est = new_n_est
        self._avg_errors = rows[1]
        self._candidate_on = candidate
        self._candidate_avg_error = cand_avg
        self._candidate_streak = streak
        return case, selected, new_n_est, candidate, cand_avg, cand_err, rows

    def _grow(self) -> None:
        """Doubles the slots of the stack (and of the sample counts beside it)."""
        self._blocks = np.concatenate([self._blocks, np.zeros_like(self._blocks)])
        self._n_samples = np.concatenate([self._n_samples, np.zeros_like(self._n_samples)])

    def infer(self, phi: np.ndarray, y: np.ndarray) -> Recognition:
        """One sample with nothing learned: the recognizer of a frozen Follower.

        Every established predictor's a-priori error (eq. 4) updates its averaged error
        e_bar^j, and the selected situation is argmin e_bar (eq. 5/6), as in `step`; but no
        predictor assimilates the sample, no candidate is allocated or promoted, and an active
        candidate (if training ended with one) is left as it was and not selected: the
        established situations are the whole of what was learned. -1 where there is none.

        Raises:
            ValueError: as `step` (the recognizer is then unchanged).
        """
        phi = _as_vector("phi", phi, self._n_features)
        y = _as_vector("y", y, self._n_outputs)
        n_est = self._n_est
        cfg = self._config
        code, selected, rows = recognizer_infer(
            self._blocks, self._avg_errors, phi, y, n_est, cfg.decay, cfg.sigma
        )
        if code != OK:
            raise _overflowed(phi, y)
        rows.flags.writeable = False
        self._avg_errors = rows[1]
        return Recognition(
            errors=rows[0],
            avg_errors=rows[1],
            posterior=rows[2],
            selected=selected,
            case="ignore",
            allocated=False,
            promoted=False,
            dropped=False,
            n_situations=n_est,
            candidate_avg_error=self._candidate_avg_error if self._candidate_on else math.nan,
        )

    # -- persistence ---------------------------------------------------------------------------

    def state_dict(self) -> StateDict:
        """Flat, pickle-free state; predictors are stored under "predictor.<j>.<key>" and the
        candidate, if active, under "candidate.<key>"."""
        d: StateDict = {"n_features": self._n_features, "n_outputs": self._n_outputs}
        for field in dataclasses.fields(RecognizerConfig):
            d[f"config.{field.name}"] = getattr(self._config, field.name)
        d["n_situations"] = self._n_est
        d["avg_errors"] = self._avg_errors.copy()
        for j in range(self._n_est):
            for key, value in self._predictor(j).state_dict().items():
                d[f"predictor.{j}.{key}"] = value
        d["candidate_active"] = self._candidate_on
        d["candidate_avg_error"] = self._candidate_avg_error
        d["candidate_streak"] = self._candidate_streak
        if self._candidate_on:
            for key, value in self._predictor(self._n_est).state_dict().items():
                d[f"candidate.{key}"] = value
        return d

    @classmethod
    def from_state_dict(cls, d: Mapping[str, Any]) -> SituationRecognizer:
        """Rebuild a recognizer that continues bit-for-bit like the one that was saved."""
        config = RecognizerConfig(
            **{
                f.name: _state_scalar(d, f"config.{f.name}")
                for f in dataclasses.fields(RecognizerConfig)
            }
        )
        new = cls(config, _state_scalar(d, "n_features"), _state_scalar(d, "n_outputs"))
        n_est = _check_int("n_situations", _state_scalar(d, "n_situations"), minimum=0)
        if n_est > config.max_predictors:
            raise ValueError(
                f"state dict has {n_est} predictors, above max_predictors={config.max_predictors}"
            )
        new._avg_errors = _state_array(d, "avg_errors", (n_est,))
        new._avg_errors.flags.writeable = False
        predictors = [new._load_predictor(d, f"predictor.{j}.") for j in range(n_est)]
        if bool(_state_scalar(d, "candidate_active")):
            if n_est >= config.max_predictors:
                raise ValueError(
                    f"state dict has a candidate beside {n_est} predictors, at "
                    f"max_predictors={config.max_predictors}"
                )
            predictors.append(new._load_predictor(d, "candidate."))
            new._candidate_on = True
            new._candidate_avg_error = _check_float(
                "candidate_avg_error", _state_scalar(d, "candidate_avg_error")
            )
            new._candidate_streak = _check_int(
                "candidate_streak", _state_scalar(d, "candidate_streak"), minimum=0
            )
        slots = max(new._blocks.shape[0], len(predictors))
        new._blocks = np.zeros((slots, *new._fresh.shape))
        for j, predictor in enumerate(predictors):
            new._blocks[j] = predictor._block
        new._n_samples = np.zeros(slots, dtype=np.int64)
        new._n_samples[: len(predictors)] = [p.n_samples for p in predictors]
        new._n_est = n_est
        return new

    def _load_predictor(self, d: Mapping[str, Any], prefix: str) -> LinearPredictor:
        sub = {key[len(prefix) :]: value for key, value in d.items() if key.startswith(prefix)}
        predictor = LinearPredictor.from_state_dict(sub)
        if (predictor.n_features, predictor.n_outputs) != (self._n_features, self._n_outputs):
            raise ValueError(
                f"state dict predictor {prefix!r} has shape ({predictor.n_features}, "
                f"{predictor.n_outputs}), expected ({self._n_features}, {self._n_outputs})"
            )
        if predictor.ridge != self._config.ridge:
            raise ValueError(
                f"state dict predictor {prefix!r} has ridge {predictor.ridge!r}, the config "
                f"{self._config.ridge!r}"
            )
        return predictor

    def __repr__(self) -> str:
        return (
            f"SituationRecognizer(n_situations={self.n_situations}, "
            f"candidate_active={self.candidate_active}, config={self._config!r})"
        )
