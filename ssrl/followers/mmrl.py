"""`mmrl`: multiple model-based RL after Doya, Samejima, Katagiri and Kawato (2002).

A fixed number M of modules, each a locally linear predictor of the yaw rate on SSRL's
features. Instead of SSRL's hard hypothesis tests, every module gets a soft responsibility

    lambda_i(t) ∝ lambda_i(t-1)^alpha exp(-e_i(t) / (2 sigma^2))

(Doya et al.'s temporally smoothed soft-max, alpha their "temporal continuity" prior), and
every predictor learns every sample weighted by its responsibility: weighted recursive least
squares, implemented as an ordinary update on sqrt(lambda_i) phi and sqrt(lambda_i) y. No
module is ever allocated or dropped.

The controllers stay this project's: one Q-table per internal goal and a goal-switching
network from module (situation) to goal, as in SSRL, with the most responsible module as the
selected situation. So the comparison with SSRL isolates how situations are represented and
recognised.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from ssrl.config import FollowerConfig
from ssrl.followers.modular import (
    N_FEATURES,
    ModularFollower,
    SSRLFollower,
    predictor_features,
    prefixed,
    progress,
)
from ssrl.learners.kernels import mmrl_step
from ssrl.learners.predictors import LinearPredictor, _from_block, _rejected


@dataclass(frozen=True)
class MMRLConfig:
    """MMRL parameters (ours).

    n_modules: M, fixed; 3, one per Exp1 intention.
    sigma: responsibility scale of the per-step error, (rad/s); 0.1 (twice the recognizer's,
    since one step's error is noisier than an average) makes a 0.03 (rad/s)^2 error gap 1.5
    nats per step.
    alpha: temporal continuity in [0, 1]; 0.8 carries evidence over ~5 steps.
    floor: least responsibility, so a module that lost never becomes unrecoverable.
    min_weight: responsibilities below this skip the predictor update (saves time, no effect).
    init_scale: std of the random initial weights of modules not taken from a trained SSRL,
    which breaks the symmetry between identical fresh modules.
    """

    n_modules: int = 3
    sigma: float = 0.1
    alpha: float = 0.8
    floor: float = 1e-4
    min_weight: float = 1e-3
    init_scale: float = 0.1

    def __post_init__(self) -> None:
        if not (isinstance(self.n_modules, int) and 1 <= self.n_modules <= 64):
            raise ValueError(f"MMRLConfig.n_modules must be an integer in [1, 64]: {self}")
        for name in ("sigma", "alpha", "floor", "min_weight", "init_scale"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"MMRLConfig.{name} must be finite and >= 0, got {v!r}")
        if self.sigma <= 0 or self.alpha > 1 or self.floor >= 1.0 / self.n_modules:
            raise ValueError(f"MMRLConfig: need sigma > 0, alpha <= 1, floor < 1/M: {self}")


class MMRLFollower(ModularFollower):
    """Doya et al.'s MMRL recognition behind this project's Q-tables and switching network."""

    name = "mmrl"
    freezable = False  # its detector learns its own predictors in every step
    recognizes_situations = True

    def __init__(
        self,
        goals: Mapping[str, Sequence[float]],
        config: FollowerConfig | None = None,
        seed: int | np.random.SeedSequence = 0,
        mmrl: MMRLConfig | None = None,
    ) -> None:
        super().__init__(goals, config, seed)
        self.mmrl = mmrl or MMRLConfig()
        m = self.mmrl.n_modules
        c = self.config
        modules = [LinearPredictor(N_FEATURES, 1, c.ridge) for _ in range(m)]
        init_rng = np.random.default_rng([0, m])
        for p in modules:
            p._weights = init_rng.normal(0.0, self.mmrl.init_scale, size=(N_FEATURES, 1))
        self._set_modules(modules)
        self.responsibility = np.full(m, 1.0 / m)
        self.switching = self._new_switching(m)
        self._situation_changed = False

    @classmethod
    def from_ssrl(cls, ssrl: SSRLFollower, mmrl: MMRLConfig | None = None) -> MMRLFollower:
        """Starts from a trained SSRL: its Q-tables, and its M most-used predictors with their
        rows of the switching network (fresh modules where it has fewer)."""
        new = cls(ssrl.goals, ssrl.config, 0, mmrl)
        new.q = [type(q).from_state_dict(q.state_dict()) for q in ssrl.q]
        preds = ssrl.recognizer.predictors
        order = sorted(range(len(preds)), key=lambda j: -preds[j].n_samples)
        keep = sorted(order[: new.mmrl.n_modules])
        w = np.array(ssrl.switching.weights)
        modules = new.modules
        for i, j in enumerate(keep):
            modules[i] = preds[j]
            new.switching._weights[i] = w[j]
        new._set_modules(modules)
        return new

    @property
    def modules(self) -> list[LinearPredictor]:
        """Copies of the modules' predictors; changing them does not change the Follower."""
        return [
            _from_block(self._blocks[i].copy(), self.config.ridge, int(n))
            for i, n in enumerate(self._n_samples.tolist())
        ]

    def _set_modules(self, modules: Sequence[LinearPredictor]) -> None:
        """The modules' states, stacked as one array (M, d + 1, d) of blocks [P; W^T]."""
        self._blocks = np.array([p._block for p in modules])
        self._n_samples = np.array([p.n_samples for p in modules], dtype=np.int64)

    def info(self) -> dict[str, float | int | str]:
        return {
            "situation": self.situation,
            "goal": self.goal_names[self.goal],
            "n_situations": self._blocks.shape[0],
        }

    def situation_posterior(self) -> np.ndarray:
        return self.responsibility.copy()

    def _observe_dynamics(self, prev_pos, prev_heading, prev_action, obs) -> None:
        cfg = self.mmrl
        phi = predictor_features(prev_pos, prev_heading, self._origin, prev_action)
        y = np.array([float(obs.yaw_rate)])
        # The responsibilities and the weighted RLS of every module (the sample counts
        # lambda_i times: an ordinary update on sqrt(lambda_i) phi and sqrt(lambda_i) y, for
        # the modules above min_weight) in one compiled call.
        ok, blocks, counts, r, selected = mmrl_step(
            self._blocks,
            self._n_samples,
            self.responsibility,
            phi,
            y,
            cfg.alpha,
            cfg.sigma,
            cfg.floor,
            cfg.min_weight,
        )
        if not ok:  # nothing was learned: an update would have made a module non-finite
            raise _rejected(phi, y)
        self._blocks, self._n_samples, self.responsibility = blocks, counts, r
        self._situation_changed = selected != self.situation
        self.situation = selected

    def _update_goal(self, obs) -> None:
        if self._situation_changed:
            self._select_goal(obs)

    def _select_goal(self, obs) -> None:
        if self.situation < 0:
            self.situation = int(np.argmax(self.responsibility))
        self._set_goal(self.switching.select(self.situation, self.rng), obs.position)

    def _end_of_trial_credit(self, m: int, d_end: float) -> None:

        if self.situation >= 0:
            self.switching.update(self.situation, m, progress(self._goal_start_distance, d_end))

    def state_dict(self) -> dict[str, np.ndarray]:
        out = super().state_dict()
        out["mmrl.config"] = np.array(json.dumps(asdict(self.mmrl)))
        for i, p in enumerate(self.modules):
            for k, v in p.state_dict().items():
                out[f"module{i}.{k}"] = np.asarray(v)
        out["responsibility"] = self.responsibility.copy()
        return out

    def load_state_dict(self, d: Mapping[str, np.ndarray]) -> None:
        super().load_state_dict(d)
        self.mmrl = MMRLConfig(**json.loads(str(d["mmrl.config"])))
        self._set_modules(
            [
                LinearPredictor.from_state_dict(prefixed(d, f"module{i}."))
                for i in range(self.mmrl.n_modules)
            ]
        )
        self.responsibility = np.array(d["responsibility"], dtype=np.float64)
