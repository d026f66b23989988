"""Bayesian online change-point detection (Adams & MacKay 2007) over K competing predictors.

The data are, per step, the a-priori squared errors e_k of K predictors of the same output.
The model of a segment (a stretch between change points): one unknown predictor k is right
throughout it, with prior pi_k uniform, and the residual of the right predictor is Gaussian,

    y - F_k(phi) ~ N(0, s^2),   so   log p(e | k) = -e_k / (2 s^2) - log(s) - log(2 pi) / 2.

The scale s is shared by the predictors and supplied by the caller (the Follower fits it
online). The change points follow a constant hazard H. With r the run length (steps of the
current segment, this one included) and, per run length, w_r(k) = P(k | the r steps of the
segment), one step is

    pred_r      = sum_k w_r(k) p(e | k)                      (predictive of the run)
    P(r+1)     ∝ P(r) (1 - H) pred_r                          (growth)
    P(1)       ∝ H sum_r P(r) pred_0,   pred_0 = sum_k pi_k p(e | k)   (change point)
    w_{r+1}(k) = w_r(k) p(e | k) / pred_r,   w_1(k) = pi_k p(e | k) / pred_0

Everything is in log space. The posterior is truncated at `max_run` run lengths: the mass of
the longest run is merged into the one below it, keeping the shorter run's w (a window of
`max_run` steps for the oldest hypothesis). The current predictor's posterior is the marginal
P(k) = sum_r P(r) w_r(k). Unlike Adams & MacKay's convention (a change point at t puts x_t in
the old segment), a change at t here makes x_t the first sample of the new segment, so a clear
change shows in P(k) on the step it happens.
"""

from __future__ import annotations

import math

import numpy as np

_LOG_2PI_HALF = 0.5 * math.log(2.0 * math.pi)


def _lse(a: np.ndarray, axis: int | None = None) -> np.ndarray:
    """log sum exp along `axis`, stable; -inf where everything is -inf."""
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return out.squeeze(axis) if axis is not None else out.reshape(())


class RunLengthPosterior:
    """The run-length posterior of BOCPD with a K-way mixture segment model (module doc)."""

    def __init__(self, hazard: float, max_run: int = 200) -> None:
        if not (0.0 < hazard < 1.0):
            raise ValueError(f"hazard must be in (0, 1), got {hazard!r}")
        if not (isinstance(max_run, int) and max_run >= 2):
            raise ValueError(f"max_run must be an integer >= 2, got {max_run!r}")
        self.hazard = float(hazard)
        self.max_run = max_run
        self.log_run = np.zeros(0)  # log P(r), r = 1..len; empty before the first step
        self.log_w = np.zeros((0, 0))  # (runs, K): log P(k | the run's samples)

    @property
    def n_models(self) -> int:
        return self.log_w.shape[1]

    def resize(self, k: int) -> None:
        """Sets the number of predictors to `k`: new ones (appended) get the prior share
        1/k in every run, existing ones are scaled down to make room; removed ones (the last)
        are dropped and the rest renormalized."""
        old = self.n_models
        if k == old:
            return
        if self.log_run.size == 0 or old == 0:
            self.log_w = np.full((self.log_run.size, k), -math.log(k) if k else 0.0)
        elif k > old:
            new = np.full((self.log_w.shape[0], k - old), -math.log(k))
            self.log_w = np.concatenate([self.log_w + math.log(old / k), new], axis=1)
        else:
            w = self.log_w[:, :k]
            self.log_w = w - _lse(w, axis=1)[:, None] if k else w

    def update(self, log_lik: np.ndarray) -> None:
        """One step with log p(e | k) for each of the K predictors."""
        ll = np.asarray(log_lik, dtype=np.float64)
        k = ll.size
        if k != self.n_models:
            self.resize(k)
        if k == 0:
            return
        log_prior = -math.log(k)
        log_pred0 = float(_lse(log_prior + ll))
        w1 = log_prior + ll - log_pred0
        if self.log_run.size == 0:
            self.log_run = np.zeros(1)
            self.log_w = w1[None, :]
            return
        joint = self.log_w + ll  # (runs, K)
        log_pred = _lse(joint, axis=1)
        grow = self.log_run + log_pred + math.log1p(-self.hazard)
        cp = math.log(self.hazard) + log_pred0  # sum_r P(r) = 1
        log_run = np.concatenate([[cp], grow])
        log_w = np.concatenate([w1[None, :], joint - log_pred[:, None]], axis=0)
        if log_run.size > self.max_run:
            log_run[-2] = float(_lse(log_run[-2:]))
            log_run, log_w = log_run[:-1], log_w[:-1]
        self.log_run = log_run - float(_lse(log_run))
        self.log_w = log_w

    def run_length(self) -> np.ndarray:
        """P(r) for r = 1..len."""
        return np.exp(self.log_run)

    def model_posterior(self) -> np.ndarray:
        """P(k) = sum_r P(r) P(k | run r), the posterior of the current segment's predictor."""
        if self.log_run.size == 0:
            k = self.n_models
            return np.full(k, 1.0 / k) if k else np.zeros(0)
        p = np.exp(_lse(self.log_run[:, None] + self.log_w, axis=0))
        return p / p.sum()

    def change_probability(self, within: int) -> float:
        """P(r <= within): a change point in the last `within` steps."""
        return float(np.exp(self.log_run[:within]).sum())

    def state_dict(self) -> dict[str, np.ndarray]:
        return {
            "hazard": np.array(self.hazard),
            "max_run": np.array(self.max_run),
            "log_run": self.log_run.copy(),
            "log_w": self.log_w.copy(),
        }

    @classmethod
    def from_state_dict(cls, d) -> RunLengthPosterior:
        new = cls(float(d["hazard"]), int(d["max_run"]))
        new.log_run = np.array(d["log_run"], dtype=np.float64).reshape(-1)
        new.log_w = np.array(d["log_w"], dtype=np.float64).reshape(new.log_run.size, -1)
        return new


def gaussian_log_lik(errors: np.ndarray, scale: float) -> np.ndarray:
    """log N(residual; 0, scale^2) from squared residuals `errors`."""
    e = np.asarray(errors, dtype=np.float64)
    return -e / (2.0 * scale * scale) - math.log(scale) - _LOG_2PI_HALF


def robust_log_lik(errors: np.ndarray, scale: float, outlier: float, outlier_scale: float):
    """log of the mixture (1 - outlier) N(0, scale^2) + outlier N(0, (outlier_scale scale)^2)
    of the residual; outlier = 0 is `gaussian_log_lik`. The broad component bounds how much one
    step's spike can say against a predictor."""
    base = gaussian_log_lik(errors, scale)
    if outlier <= 0.0:
        return base
    wide = gaussian_log_lik(errors, scale * outlier_scale)
    return np.logaddexp(math.log1p(-outlier) + base, math.log(outlier) + wide)
