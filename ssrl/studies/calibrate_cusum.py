"""`ssrl calibrate cusum --from RUN`: the CUSUM's noise model from a trained Follower's data.

`ssrl-cusum` scores, per step, the log-likelihood ratio log L_k - log L_j between an
alternative predictor k and the current situation's j. Wald's (Lorden's) bound promises at least
e^threshold steps between false alarms per alternative, but only if that ratio is the true one
(E_0[e^LLR] = 1 under no change) and its increments are i.i.d. This module measures both
premises on the trained predictors of an Experiment 1 run:

1. Fit: the run's trained ssrl plays, as ssrl-cusum with the default model, `trials` held-out
   trials under each fixed Leader goal (start poses seeded apart from the run's). Per goal, the
   in-control predictor is the situation with the smallest mean squared a-priori yaw-rate error
   (the observation has one dimension, the yaw rate, so sigma is one number). From its signed
   residuals: the Gaussian sigma (RMS), the AR(1) coefficient (lag-1 regression within trials)
   and a Student-t (nu, scale) of the AR(1)-whitened residuals (maximum likelihood).
2. Measure: for the old model and each fitted one, fresh copies of the trained ssrl play other
   held-out trials under each fixed goal. A false alarm is an alarm at a step whose current
   situation was the goal's in-control one; the measured mean run between false alarms is those
   steps over those alarms. Beside it: E_0[e^LLR] per alternative (1 for a true ratio), and the
   i.i.d. run length of the same increments resampled with replacement (what the run would be
   with the dependence removed).

Nothing here changes a Follower's default: the fitted models are printed as CusumConfig fields,
to be put into an Exp2 config file's "cusum" mapping.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ssrl.engine.experiment import trial_seed
from ssrl.engine.rollout import run_trial
from ssrl.experiments.exp1 import load_config, make_env
from ssrl.followers.cusum import CusumConfig, CusumSSRLFollower
from ssrl.followers.modular import predictor_features
from ssrl.followers.registry import load_follower
from ssrl.leader import PDLeader
from ssrl.storage import atomic_write_text

FIT_SEED_OFFSET = 1_000_000  # trial seeds of the fit set: (run seed, offset + goal * 10^4 + t)
MEASURE_SEED_OFFSET = 2_000_000  # and of the measurement set
IID_STEPS = 200_000  # length of the i.i.d. resampled run


class _Recording(CusumSSRLFollower):
    """ssrl-cusum that logs, per step: the situation before the test, the a-priori signed
    residuals of the established predictors, and whether the test alarmed."""

    def _observe_dynamics(self, prev_pos, prev_heading, prev_action, obs) -> None:
        phi = predictor_features(prev_pos, prev_heading, self._origin, prev_action)
        y = float(obs.yaw_rate)
        r = np.array([y - float(p.predict(phi)[0]) for p in self.recognizer.predictors])
        before, alarms = self.situation, self.n_alarms
        super()._observe_dynamics(prev_pos, prev_heading, prev_action, obs)
        self.log.append((before, r, self.n_alarms - alarms))


@dataclass
class GoalData:
    """One goal's held-out trials: per trial, the logged steps."""

    goal: str
    trials: list[list[tuple[int, np.ndarray, int]]]

    def residuals(self, n: int) -> list[np.ndarray]:
        """Per trial, (steps, n) residuals of the first n predictors."""
        return [np.array([s[1][:n] for s in tr]).reshape(-1, n) for tr in self.trials]

    @property
    def n_predictors(self) -> int:
        return min(len(s[1]) for tr in self.trials for s in tr)


def play(run_dir, cusum: CusumConfig, trials: int, seed_offset: int) -> list[GoalData]:
    """`trials` trials per fixed Leader goal, each goal with a fresh copy of the run's trained
    ssrl as ssrl-cusum under `cusum` (it keeps learning across the goal's trials, as in a run)."""

    run_dir = Path(run_dir)
    config = load_config(run_dir)
    env = make_env(config)
    leader = PDLeader(env.task.goals, control_timestep=env.control_timestep())
    out = []
    for gi, goal in enumerate(env.task.goals):
        f = _Recording.from_ssrl(load_follower(run_dir / "follower_ssrl.npz"), cusum)
        f.log = []
        logs = []
        for t in range(trials):
            env.task.random.seed(trial_seed(config.seed, seed_offset + 10_000 * gi + t))
            start = len(f.log)
            run_trial(env, leader, f, goal, t)
            logs.append(f.log[start:])
        out.append(GoalData(goal, logs))
    return out


def in_control_situation(data: GoalData) -> int:
    """The established situation whose predictor explains this goal's data best."""
    n = data.n_predictors
    r = np.concatenate(data.residuals(n))
    return int(np.argmin(np.mean(r * r, axis=0)))


# -- the fit ----------------------------------------------------------------------------------


def fit_ar1(series: list[np.ndarray]) -> float:
    """Pooled lag-1 regression coefficient of r_t on r_{t-1} within each series, in [0, 1)."""
    num = sum(float(a[1:] @ a[:-1]) for a in series)
    den = sum(float(a[:-1] @ a[:-1]) for a in series)
    return float(min(max(num / den, 0.0), 0.99)) if den > 0 else 0.0


def fit_sigma(r: np.ndarray) -> float:
    """Maximum-likelihood sigma of zero-mean Gaussian residuals (their RMS)."""
    return float(np.sqrt(np.mean(np.square(r))))


def fit_student_t(r: np.ndarray) -> tuple[float, float]:
    """Maximum-likelihood (nu, scale) of a zero-centred Student-t."""
    from scipy import stats

    nu, _, scale = stats.t.fit(np.asarray(r, dtype=np.float64), floc=0.0)
    return float(nu), float(scale)


def fit_models(data: list[GoalData], base: CusumConfig) -> dict[str, CusumConfig]:
    """The noise models fitted to the in-control residuals, pooled over goals."""
    series = []
    for d in data:
        m = in_control_situation(d)
        series += [r[:, m] for r in d.residuals(d.n_predictors) if len(r)]
    pooled = np.concatenate(series)
    phi = fit_ar1(series)
    white = np.concatenate([s[1:] - phi * s[:-1] for s in series if len(s) > 1])
    nu, scale = fit_student_t(pooled)
    nu_w, scale_w = fit_student_t(white)
    keep = {"drift": base.drift, "threshold": base.threshold}
    return {
        "gaussian, sigma fitted": CusumConfig(sigma=fit_sigma(pooled), **keep),
        "student-t": CusumConfig(sigma=scale, noise="student-t", nu=nu, **keep),
        "student-t + AR(1)": CusumConfig(
            sigma=scale_w, noise="student-t", nu=nu_w, ar1=phi, **keep
        ),
    }


# -- the bound and the measurement ------------------------------------------------------------


def increments(r: np.ndarray, m: int, model: CusumConfig) -> np.ndarray:
    """(steps, alternatives) LLR log L_k - log L_m of one trial's residuals r (steps, n) under
    `model`, its AR(1) whitening started at the trial's first step (as the Follower does)."""
    if r.shape[0] == 0:
        return np.zeros((0, r.shape[1] - 1))
    prev = np.vstack([np.zeros((1, r.shape[1])), r[:-1]])
    log_l = model.log_likelihood(r - model.ar1 * prev)
    llr = log_l - log_l[:, m : m + 1]
    return np.delete(llr, m, axis=1)


def cusum_alarms(z: np.ndarray, threshold: float, drift: float) -> int:
    """Alarms of Page's CUSUM over increment rows z (steps, alternatives), each alarm resetting
    every S to 0 (the Follower's test with the current situation held fixed)."""
    s = np.zeros(z.shape[1])
    alarms = 0
    for row in z:
        s = np.maximum(0.0, s + row - drift)
        if s.max() > threshold:
            alarms += 1
            s[:] = 0.0
    return alarms


def iid_arl(
    z: np.ndarray, threshold: float, drift: float, steps: int, rng: np.random.Generator
) -> float:
    """Mean run between alarms of the CUSUM on `steps` rows of z drawn i.i.d. with replacement:
    the run length these increments give with their time dependence removed (inf: no alarm in
    `steps`)."""
    rows = z[rng.integers(len(z), size=steps)]
    alarms = cusum_alarms(rows, threshold, drift)
    return steps / alarms if alarms else math.inf


def wald_bound(threshold: float) -> float:
    """Lorden's bound on the mean run to a false alarm of one alternative's CUSUM when the
    increments are i.i.d. true log-likelihood ratios: e^threshold (a drift only lengthens it)."""
    return math.exp(threshold)


def poisson_interval(exposure: float, events: int) -> tuple[float, float]:
    """95 % interval of exposure / rate for `events` Poisson events in `exposure` steps."""
    from scipy import stats

    lo = stats.chi2.ppf(0.025, 2 * events) / 2 if events else 0.0
    hi = stats.chi2.ppf(0.975, 2 * events + 2) / 2
    return exposure / hi, (exposure / lo if lo > 0 else math.inf)


def measure(run_dir, model: CusumConfig, trials: int, situations: dict[str, int], seed: int = 0):
    """The model's false alarms under no change, online, and its increments' premises."""
    data = play(run_dir, model, trials, MEASURE_SEED_OFFSET)
    exposure = alarms = 0
    zs = []
    for d in data:
        m = situations[d.goal]
        for tr in d.trials:
            exposure += sum(1 for s in tr if s[0] == m)
            alarms += sum(s[2] for s in tr if s[0] == m)
        zs += [increments(r, m, model) for r in d.residuals(d.n_predictors)]
    z = np.concatenate(zs)
    rng = np.random.default_rng(seed)
    measured = exposure / alarms if alarms else math.inf
    lo, hi = poisson_interval(exposure, alarms)
    with np.errstate(over="ignore"):
        e_lr = np.mean(np.exp(z), axis=0)
    return {
        "in_control_steps": exposure,
        "false_alarms": alarms,
        "measured_arl": measured,
        "measured_arl_95": [lo, hi],
        "alternatives": int(z.shape[1]),
        "mean_exp_llr": [float(v) for v in e_lr],
        "iid_arl": iid_arl(z, model.threshold, model.drift, IID_STEPS, rng),
        "wald_bound": wald_bound(model.threshold),
    }


def calibrate_cusum(run_dir, trials: int = 100, seed: int = 0) -> dict:
    """Fit on one held-out set, measure every model on another; a JSON-ready summary."""
    run_dir = Path(run_dir)
    old = CusumConfig()
    fit_data = play(run_dir, old, trials, FIT_SEED_OFFSET)
    situations = {d.goal: in_control_situation(d) for d in fit_data}
    models = {"old (gaussian, sigma 0.05)": old, **fit_models(fit_data, old)}
    rows = {}
    for name, model in models.items():
        rows[name] = {"config": asdict(model), **measure(run_dir, model, trials, situations, seed)}
    return {
        "run": run_dir.name,
        "trials_per_goal": trials,
        "in_control_situation": situations,
        "models": rows,
    }


def _fmt(v: float | None, beyond: int | None = None) -> str:
    if v is None or math.isinf(v):
        return f">{beyond}" if beyond else "inf"
    return f"{v:.0f}"


def _finite(x):
    """JSON-ready: infinities as null."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return None if isinstance(x, float) and math.isinf(x) else x


def format_summary(summary: dict) -> str:
    lines = [
        f"ssrl-cusum under no change: {summary['run']}'s trained ssrl, "
        f"{summary['trials_per_goal']} held-out trials per fixed goal (fit and measurement "
        "sets apart); runs in steps",
        f"{'model':<28}{'sigma':>8}{'nu':>6}{'ar1':>6}{'bound e^h':>11}{'E0[e^LLR]':>11}"
        f"{'iid run':>9}{'measured':>10}{'95 %':>14}{'alarms':>8}{'measured/bound':>16}",
    ]
    for name, r in summary["models"].items():
        c = r["config"]
        bound, meas = r["wald_bound"], r["measured_arl"]
        lo, hi = r["measured_arl_95"]
        ratio = "inf" if meas is None else f"{meas / bound:.2f}"
        lines.append(
            f"{name:<28}{c['sigma']:>8.4f}{c['nu']:>6.2f}{c['ar1']:>6.2f}{bound:>11.0f}"
            f"{max(r['mean_exp_llr']):>11.3g}{_fmt(r['iid_arl'], IID_STEPS):>9}{_fmt(meas):>10}"
            f"{_fmt(lo) + '-' + _fmt(hi):>14}{r['false_alarms']:>8}{ratio:>16}"
        )
    lines.append(
        "bound e^h: Wald's/Lorden's, per alternative, if the model were the true density and\n"
        "the increments i.i.d.; E0[e^LLR]: the largest over alternatives (1 for a true ratio);\n"
        f"iid run: the same increments resampled i.i.d. ({IID_STEPS} steps); measured: mean\n"
        "steps between false alarms under no change, online, with its 95 % Poisson interval"
    )
    return "\n".join(lines)


def calibrate_cusum_main(run_dir, trials: int = 100, seed: int = 0, out=None) -> int:
    summary = _finite(calibrate_cusum(run_dir, trials, seed))
    print(format_summary(summary))
    if out is not None:
        atomic_write_text(Path(out), json.dumps(summary, indent=1) + "\n")
    return 0
