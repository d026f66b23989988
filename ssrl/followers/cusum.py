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
from ssrl.followers.modular import SSRLFollower, _recognize, predictor_features


@dataclass(frozen=True)
class CusumConfig:
    """CUSUM parameters (ours).

    sigma: the per-step error scale of log L = -e / (2 sigma^2); 0.05 (rad/s), the recognizer's,
    puts a wrong predictor's extra error (>= 0.03 (rad/s)^2) at about 6 nats per step.
    drift: nats subtracted per step; 1.0 is about the LLR a correct predictor's noise produces
    against a close alternative in one step, so S does not creep up while j is right.
    threshold: nats; 8 means a false alarm roughly every e^8 ~ 3000 steps at worst under the
    model, and detection about two steps after a clear change.
    """

    sigma: float = 0.05
    drift: float = 1.0
    threshold: float = 8.0

    def __post_init__(self) -> None:
        for name in ("sigma", "drift", "threshold"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"CusumConfig.{name} must be finite and >= 0, got {v!r}")
        if self.sigma <= 0:
            raise ValueError("CusumConfig.sigma must be > 0")


class CusumSSRLFollower(SSRLFollower):
    """SSRL with CUSUM situation selection (see the module docstring)."""

    name = "ssrl-cusum"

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

    @classmethod
    def from_ssrl(cls, ssrl: SSRLFollower, cusum: CusumConfig | None = None) -> CusumSSRLFollower:
        """Starts from a trained SSRL Follower: its predictors, Q-tables and network."""
        goals = dict(zip(ssrl.goal_names, ssrl.goal_xy.tolist(), strict=True))
        new = cls(goals, ssrl.config, 0, cusum)
        SSRLFollower.load_state_dict(new, ssrl.state_dict())
        new._stat = np.zeros(new.recognizer.n_situations)
        return new

    def _observe_dynamics(self, prev_pos, prev_heading, prev_action, obs) -> None:
        phi = predictor_features(prev_pos, prev_heading, self._origin, prev_action)
        y = np.array([float(obs.yaw_rate)])
        rec_ = self.recognizer
        # The candidate's a-priori error on this sample, before the recognizer lets it learn it.
        old_candidate = rec_._candidate
        cand_err = old_candidate._error(phi, y) if old_candidate is not None else None
        rec = _recognize(rec_, phi, y)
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
            # S_k + LLR_k on Python floats, the same operations in the same order as the
            # array form; `0.0 if v <= 0.0 else v` is np.maximum(0.0, v) (NaN kept, -0 -> 0).
            scale, drift, e_j = 2.0 * c.sigma * c.sigma, c.drift, float(errors[j])
            stat = []
            for s_k, e_k in zip(self._stat.tolist(), errors, strict=True):
                v = s_k + ((e_j - e_k) / scale - drift)
                stat.append(0.0 if v <= 0.0 else v)
            self._stat = np.array(stat)
            self._stat[j] = 0.0
            k = int(np.argmax(self._stat))
            if self._stat[k] > c.threshold:
                j = k
                self._stat[:] = 0.0
                self.n_alarms += 1
        self._situation_changed = j != self.situation
        self.situation = j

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
