"""`ssrl-bocpd`: SSRL whose situation selection is Bayesian online change-point detection.

A learned detector with no knowledge of the Leader's law: it reads only the predictors'
a-priori errors, as SSRL's recognizer does. The model (`ssrl.learners.bocpd`): the Leader's
intention is piecewise constant; in each segment one situation's predictor is right and its
yaw-rate residual is Gaussian, y - F_k(phi) ~ N(0, s^2); segments end with a constant hazard
H per control step. The scale s is shared by the situations and fitted online: s^2 is the
exponential average (rate `scale_rate`) of the selected situation's a-priori squared error,
never below `sigma_min`^2. Optionally (`outlier` > 0) the residual is a two-component mixture
with a broad outlier component of `outlier_scale` s, which caps one step's evidence.

The run-length posterior P(r) and, per run length, the posterior of the situation given the
samples since that change are updated exactly (log space, run lengths truncated at `max_run`).
The selection moves to the situation with the highest posterior P(k) = sum_r P(r) P(k | r)
once that exceeds `threshold`, so after a change point the situation that best explains the
samples since the change is selected.

Everything else is SSRL's, as in `ssrl-cusum`: the recognizer allocates, promotes and drops
predictors by its hypothesis tests and chooses which predictor assimilates a sample; an active
candidate predictor is one more alternative (index n, kept on promotion).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from ssrl.config import FollowerConfig
from ssrl.followers.modular import SSRLFollower, predictor_features, prefixed, recognize
from ssrl.learners.bocpd import RunLengthPosterior, robust_log_lik


@dataclass(frozen=True)
class BocpdConfig:
    """BOCPD parameters (ours).

    hazard: prior probability of a change point per control step; 1/100 (a Leader that
    changes its mind about once a trial of 100-160 steps).
    threshold: P(k) the selection needs to move to situation k; 0.7 (measured on the k = 1
    block of runs/exp1-switch-seed0 by `ssrl detect-sweep`: median delay 7 steps at 0.33 false
    switches per 100 steps, against 5 steps at 1.7 for 0.5).
    max_run: run lengths kept (truncation); 200 steps, longer than a trial.
    sigma_init: s before any fit, (rad/s); the recognizer's 0.05.
    sigma_min: floor of the fitted s, (rad/s).
    scale_rate: rate of the exponential average that fits s^2.
    outlier, outlier_scale: weight and relative width of the broad residual component.
    """

    hazard: float = 0.01
    threshold: float = 0.7
    max_run: int = 200
    sigma_init: float = 0.05
    sigma_min: float = 0.03
    scale_rate: float = 0.01
    outlier: float = 0.0
    outlier_scale: float = 10.0

    def __post_init__(self) -> None:
        for name in ("hazard", "threshold", "sigma_init", "sigma_min", "scale_rate", "outlier"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"BocpdConfig.{name} must be finite and >= 0, got {v!r}")
        if not 0.0 < self.hazard < 1.0:
            raise ValueError(f"BocpdConfig.hazard must be in (0, 1), got {self.hazard!r}")
        if not 0.0 <= self.threshold < 1.0:
            raise ValueError(f"BocpdConfig.threshold must be in [0, 1), got {self.threshold!r}")
        if not (isinstance(self.max_run, int) and self.max_run >= 2):
            raise ValueError(f"BocpdConfig.max_run must be an integer >= 2: {self.max_run!r}")
        if self.sigma_init <= 0 or self.sigma_min <= 0 or not 0 < self.scale_rate <= 1:
            raise ValueError(f"BocpdConfig: need sigma_init, sigma_min > 0, rate in (0, 1]: {self}")
        if not 0 <= self.outlier < 1 or self.outlier_scale < 1:
            raise ValueError(f"BocpdConfig: need outlier in [0, 1), outlier_scale >= 1: {self}")


class BocpdDetector:
    """The detector alone: per step the errors of the alternatives in, the selection out."""

    def __init__(self, config: BocpdConfig | None = None) -> None:
        self.config = config or BocpdConfig()
        c = self.config
        self.posterior = RunLengthPosterior(c.hazard, c.max_run)
        self.scale2 = c.sigma_init**2
        self.n_alarms = 0

    def step(self, errors: Sequence[float], current: int) -> int:
        """Feeds one step's errors (one per alternative) and returns the selected index;
        `current` is the selection so far (-1: none)."""
        c = self.config
        e = np.asarray(errors, dtype=np.float64)
        if e.size == 0:
            return current
        scale = math.sqrt(max(self.scale2, c.sigma_min**2))
        self.posterior.update(robust_log_lik(e, scale, c.outlier, c.outlier_scale))
        p = self.posterior.model_posterior()
        k = int(np.argmax(p))
        j = current if 0 <= current < e.size else k
        if k != j and p[k] > c.threshold:
            j = k
            self.n_alarms += 1
        # The scale: the residual of the situation now selected.
        self.scale2 += c.scale_rate * (float(e[j]) - self.scale2)
        return j

    def state_dict(self) -> dict[str, np.ndarray]:
        out = {f"run.{k}": v for k, v in self.posterior.state_dict().items()}
        out["config"] = np.array(json.dumps(asdict(self.config)))
        out["scale2"] = np.array(self.scale2)
        out["n_alarms"] = np.array(self.n_alarms)
        return out

    def load_state_dict(self, d: Mapping[str, np.ndarray]) -> None:
        self.config = BocpdConfig(**json.loads(str(d["config"])))
        self.posterior = RunLengthPosterior.from_state_dict(prefixed(d, "run."))
        self.scale2 = float(d["scale2"])
        self.n_alarms = int(d["n_alarms"])


class BocpdSSRLFollower(SSRLFollower):
    """SSRL with BOCPD situation selection (see the module docstring)."""

    name = "ssrl-bocpd"
    freezable = False  # its detector learns its own predictors in every step

    def __init__(
        self,
        goals: Mapping[str, Sequence[float]],
        config: FollowerConfig | None = None,
        seed: int | np.random.SeedSequence = 0,
        bocpd: BocpdConfig | None = None,
    ) -> None:
        super().__init__(goals, config, seed)
        self.detector = BocpdDetector(bocpd)

    @property
    def bocpd(self) -> BocpdConfig:
        return self.detector.config

    @property
    def n_alarms(self) -> int:
        return self.detector.n_alarms

    @classmethod
    def from_ssrl(cls, ssrl: SSRLFollower, bocpd: BocpdConfig | None = None) -> BocpdSSRLFollower:
        """Starts from a trained SSRL Follower: its predictors, Q-tables and network."""
        new = cls(ssrl.goals, ssrl.config, 0, bocpd)
        SSRLFollower.load_state_dict(new, ssrl.state_dict())
        return new

    def _observe_dynamics(self, prev_pos, prev_heading, prev_action, obs) -> None:
        phi = predictor_features(prev_pos, prev_heading, self._origin, prev_action)
        y = np.array([float(obs.yaw_rate)])
        rec_ = self.recognizer
        rec = recognize(rec_, phi, y)
        # The candidate's a-priori error on this sample, before the recognizer let it learn it.
        cand_err = None if math.isnan(rec.candidate_error) else rec.candidate_error
        if rec.dropped:
            self.switching.remove_last_situation()
        if rec.allocated:
            self.switching.add_situation()
        errors = rec.errors.tolist()
        if rec_.candidate_active:
            errors.append(float(y @ y) if rec.allocated or cand_err is None else cand_err)
        j = self.detector.step(errors, self.situation)
        p = self.detector.posterior.model_posterior()
        self._posterior = p[: rec.n_situations] if rec.n_situations else rec.posterior
        self._situation_changed = j != self.situation
        self.situation = j

    def state_dict(self) -> dict[str, np.ndarray]:
        out = super().state_dict()
        for k, v in self.detector.state_dict().items():
            out[f"bocpd.{k}"] = v
        return out

    def load_state_dict(self, d: Mapping[str, np.ndarray]) -> None:
        super().load_state_dict(d)
        self.detector.load_state_dict(prefixed(d, "bocpd."))
