"""`ssrl-cusum`: SSRL whose situation selection is a sequential change-point test (CUSUM).

SSRL (section 4.1) selects the situation with the smallest exponentially averaged prediction
error, so a change of the Leader's intention is noticed only once the old predictor's average
has decayed past the new one's: about a time constant (30 steps, 3 s) after the switch, which is
the delay the paper blames for Experiment 2's 40 % ceiling. Page's CUSUM on the per-step
log-likelihood ratio detects the same change in a few steps at a bounded false-alarm rate.

With log L_k = -e_k / (2 sigma^2) for the a-priori per-step error e_k of predictor k, and j the
current situation, each alternative k accumulates

    S_k <- max(0, S_k + (e_j - e_k) / (2 sigma^2) - drift)

and the selection moves to argmax_k S_k once it exceeds `threshold` (then every S is reset).
The drift absorbs the per-step error noise of a correct predictor, so S_k stays near 0 while j
is right; for a log-likelihood ratio with no drift Wald's bound gives a mean run of at least
e^threshold steps between false alarms, and the drift only lengthens it.

Everything else is SSRL's: the recognizer still allocates, promotes and drops predictors by
its hypothesis tests and chooses which predictor assimilates a sample. A candidate predictor
(a possible new situation) is one more alternative of the test, so the selection moves to it
only once it explains the data better than the current situation, and an established
situation that returns is taken back within a few steps instead of after SSRL's averaged error
has decayed below delta_l.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from ssrl.config import FollowerConfig
from ssrl.followers.modular import SSRLFollower, predictor_features, recognize

NOISE_MODELS = ("gaussian", "student-t")


@dataclass(frozen=True)
class CusumConfig:
    """CUSUM parameters (ours).

    sigma: the per-step error scale of log L = -e / (2 sigma^2); 0.05 (rad/s), the recognizer's,
    puts a wrong predictor's extra error (>= 0.03 (rad/s)^2) at about 6 nats per step.
    drift: nats subtracted per step; 1.0 is about the LLR a correct predictor's noise produces
    against a close alternative in one step, so S does not creep up while j is right.
    threshold: nats. Under the noise model with i.i.d. residuals Wald's (Lorden's) bound would
    give at least e^threshold steps between false alarms per alternative; the trained
    predictors' residuals are neither Gaussian at sigma = 0.05 nor independent, and
    `ssrl calibrate cusum` measures how far the real rate is from the bound.
    noise: the residual density behind log L. "gaussian" (the default, the model above) or
    "student-t": log L = -(nu + 1) / 2 * log(1 + r^2 / (nu sigma^2)), sigma its scale.
    nu: the Student-t degrees of freedom (> 0; only read when noise is "student-t").
    ar1: AR(1) whitening, 0 <= ar1 < 1: each predictor's residual r_t enters the density as
    r_t - ar1 * r_{t-1} (its previous residual in the trial). 0, the default, is no whitening.
    The defaults are the CUSUM of the committed results; `ssrl calibrate cusum` fits sigma,
    nu and ar1 from a trained run's residuals and prints them as a CusumConfig.
    """

    sigma: float = 0.05
    drift: float = 1.0
    threshold: float = 8.0
    noise: str = "gaussian"
    nu: float = 0.0
    ar1: float = 0.0

    def __post_init__(self) -> None:
        for name in ("sigma", "drift", "threshold", "nu", "ar1"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"CusumConfig.{name} must be finite and >= 0, got {v!r}")
        if self.sigma <= 0:
            raise ValueError("CusumConfig.sigma must be > 0")
        if self.noise not in NOISE_MODELS:
            raise ValueError(f"CusumConfig.noise must be one of {NOISE_MODELS}, got {self.noise!r}")
        if self.noise == "student-t" and self.nu <= 0:
            raise ValueError("CusumConfig.nu must be > 0 for noise 'student-t'")
        if self.ar1 >= 1:
            raise ValueError(f"CusumConfig.ar1 must be < 1, got {self.ar1!r}")

    @property
    def plain(self) -> bool:
        """The original model: Gaussian, no whitening (the exact arithmetic of the results)."""
        return self.noise == "gaussian" and self.ar1 == 0.0

    def log_likelihood(self, r: np.ndarray) -> np.ndarray:
        """log L of (whitened) residuals r under the noise model, up to a shared constant."""
        r2 = np.square(np.asarray(r, dtype=np.float64))
        if self.noise == "gaussian":
            return -r2 / (2.0 * self.sigma * self.sigma)
        return -0.5 * (self.nu + 1.0) * np.log1p(r2 / (self.nu * self.sigma * self.sigma))


class CusumSSRLFollower(SSRLFollower):
    """SSRL with CUSUM situation selection (see the module docstring)."""

    name = "ssrl-cusum"
    freezable = False  # its detector learns its own predictors in every step

    def __init__(
        self,
        goals: Mapping[str, Sequence[float]],
        config: FollowerConfig | None = None,
        seed: int | np.random.SeedSequence = 0,
        cusum: CusumConfig | None = None,
    ) -> None:
        super().__init__(goals, config, seed)
        self.cusum = cusum or CusumConfig()
        self._stat = np.zeros(0)  # S_k, one per established situation
        self.n_alarms = 0
        self._prev_residual = np.zeros(0)  # r_{t-1} per alternative, for ar1 whitening

    @classmethod
    def from_ssrl(cls, ssrl: SSRLFollower, cusum: CusumConfig | None = None) -> CusumSSRLFollower:
        """Starts from a trained SSRL Follower: its predictors, Q-tables and network."""
        new = cls(ssrl.goals, ssrl.config, 0, cusum)
        SSRLFollower.load_state_dict(new, ssrl.state_dict())
        new._stat = np.zeros(new.recognizer.n_situations)
        return new

    def _reset_trial_state(self) -> None:
        super()._reset_trial_state()
        self._prev_residual = np.zeros(0)

    def _observe_dynamics(self, prev_pos, prev_heading, prev_action, obs) -> None:
        phi = predictor_features(prev_pos, prev_heading, self._origin, prev_action)
        y = np.array([float(obs.yaw_rate)])
        rec_ = self.recognizer
        if not self.cusum.plain:
            # The residuals' signs, a priori (the errors below are their squares).
            signs = [float(np.sign(y[0] - p.predict(phi)[0])) for p in rec_.predictors]
            if rec_._candidate is not None:
                signs.append(float(np.sign(y[0] - rec_._candidate.predict(phi)[0])))
        rec = recognize(rec_, phi, y)
        # The candidate's a-priori error on this sample, before the recognizer let it learn it.
        cand_err = None if math.isnan(rec.candidate_error) else rec.candidate_error
        self._posterior = rec.posterior
        if rec.dropped:
            self.switching.remove_last_situation()
        if rec.allocated:
            self.switching.add_situation()
        errors = rec.errors.tolist()
        if rec_.candidate_active:
            # A candidate allocated on this sample had weights 0: its a-priori error is |y|^2.
            errors.append(float(y @ y) if rec.allocated or cand_err is None else cand_err)
        # Alternatives: the established situations, then the candidate (index n) if any. Its
        # index survives promotion, so only allocation and dropping change the layout.
        size = len(errors)
        if self._stat.size != size:
            stat = np.zeros(size)
            k = min(size, self._stat.size)
            stat[:k] = self._stat[:k]
            self._stat = stat
        j = self.situation if 0 <= self.situation < size else rec.selected
        if size:
            c = self.cusum
            if c.plain:
                # S_k + LLR_k on Python floats, the same operations in the same order as the
                # array form; `0.0 if v <= 0.0 else v` is np.maximum(0.0, v) (NaN kept, -0 -> 0).
                scale, drift, e_j = 2.0 * c.sigma * c.sigma, c.drift, float(errors[j])
                stat = []
                for s_k, e_k in zip(self._stat.tolist(), errors, strict=True):
                    v = s_k + ((e_j - e_k) / scale - drift)
                    stat.append(0.0 if v <= 0.0 else v)
            else:
                stat = self._fitted_step(errors, signs, y, j, size).tolist()
            self._stat = np.array(stat)
            self._stat[j] = 0.0
            k = int(np.argmax(self._stat))
            if self._stat[k] > c.threshold:
                j = k
                self._stat[:] = 0.0
                self.n_alarms += 1
        self._situation_changed = j != self.situation
        self.situation = j

    def _fitted_step(self, errors, signs, y, j: int, size: int) -> np.ndarray:
        """max(0, S_k + log L_k - log L_j - drift) under the configured noise model."""
        c = self.cusum
        # A new alternative (a candidate allocated on this sample) has weights 0: residual y.
        sign = np.array([signs[k] if k < len(signs) else np.sign(y[0]) for k in range(size)])
        r = sign * np.sqrt(np.asarray(errors, dtype=np.float64))
        prev = np.zeros(size)
        k = min(size, self._prev_residual.size)
        prev[:k] = self._prev_residual[:k]
        self._prev_residual = r
        log_l = c.log_likelihood(r - c.ar1 * prev)
        return np.maximum(0.0, self._stat + (log_l - log_l[j]) - c.drift)

    def state_dict(self) -> dict[str, np.ndarray]:
        out = super().state_dict()
        out["cusum.config"] = np.array(json.dumps(asdict(self.cusum)))
        out["cusum.stat"] = self._stat.copy()
        out["cusum.n_alarms"] = np.array(self.n_alarms)
        return out

    def load_state_dict(self, d: Mapping[str, np.ndarray]) -> None:
        super().load_state_dict(d)
        self.cusum = CusumConfig(**json.loads(str(d["cusum.config"])))
        self._stat = np.array(d["cusum.stat"], dtype=np.float64)
        self.n_alarms = int(d["cusum.n_alarms"])
