"""A noise-aware detection floor (`ssrl noise-floor`): how early an observer with the Follower's
own sensor could detect the Leader's switches, at a fixed false-alarm rate.

The identifiability delay (`engine.identifiability`) is the **full-state, noise-free** bound: it
forks the whole simulator state and compares one step under the old goal's command with the
real step at 1e-3 rad/s, so a median of 1 step says only that the command changed. This floor
keeps the exact models and takes away the exact sensor:

* **Models**: per control step, the reading the Follower would sense next under each goal g,
  one step of forked physics from the run's state with the Follower's recorded action and the
  command of a PD Leader toward g with the real Leader's derivative memory (the ideal observer's
  predictor, `followers.ideal` with `engine.identifiability`). Under the Leader's true goal this
  is the real step, bit for bit.
* **Sensor model** (stated): the Follower senses the yaw rate only, with additive independent
  Gaussian noise of `SIGMA` = 0.06 rad/s per control step, the RMS residual of SSRL's trained
  yaw-rate predictors; y_t = (real yaw rate after step t) + sigma * e_t.
* **Observer**: Page's CUSUM with these true models. Holding belief c, it keeps for every other
  goal j the statistic S_j = max(0, S_j + log N(y; mu_j, sigma) - log N(y; mu_c, sigma)) and
  moves to the j whose S_j first reaches the threshold h (all S then restart at 0); its belief at
  decision step t is what it holds after the readings of steps before t, so a delay is at least 1
  step, as the identifiability delay is.
* **The floor**: the delays (`experiments.detection`, the rule of every table) at the smallest h
  on a grid whose false-switch rate, averaged over `reps` noise draws, is at most `MAX_FALSE`
  = 0.5 per 100 steps.

It is an open-loop replay of the recorded trials (the path is the recorded Follower's), like
`ssrl detect-sweep`, and a floor for this sensor only: a Follower sensing more (position,
heading) could do better, one with worse models than the true ones worse.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ssrl.engine.identifiability import (
    PhysicsFork,
    excess_delays,
    identifiability_delays,
    sense_timestep,
    shadow_leader,
)
from ssrl.engine.records import with_identified
from ssrl.engine.replay import RunData, replay_trial
from ssrl.experiments.detection import detect
from ssrl.experiments.exp1 import EXP1, make_env
from ssrl.experiments.metrics import delay_stats, t_interval
from ssrl.followers.registry import file_label
from ssrl.provenance import stamp
from ssrl.storage import atomic_write_json, read_json
from ssrl.studies.detect_sweep import block_trials, identifiability_floor

SIGMA = 0.06  # rad/s: the trained predictors' RMS yaw-rate residual
MAX_FALSE = 0.5  # false switches per 100 control steps
THRESHOLDS = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0, 15.0, 20.0)  # nats
YAW_RATE = 3  # index of the yaw rate in the sensed (x, y, heading, yaw rate)


def cusum_beliefs(
    predicted: np.ndarray,
    observed: np.ndarray,
    start: int,
    sigma: float,
    threshold: float,
) -> np.ndarray:
    """The CUSUM observer's belief per decision step, for each row of noisy readings.

    `predicted` (steps, K): the mean reading of each step's outcome under each goal;
    `observed` (reps, steps): the noisy readings; `start`: the belief before the first reading.
    Returns (reps, steps) goal indices: entry t is the belief after the readings of steps < t."""
    pred = np.asarray(predicted, np.float64)
    y = np.atleast_2d(np.asarray(observed, np.float64))
    if pred.ndim != 2 or y.shape[1] != pred.shape[0]:
        raise ValueError(f"predicted {pred.shape} and observed {y.shape} do not match")
    if not sigma > 0:
        raise ValueError(f"sigma must be > 0, got {sigma!r}")
    if not threshold > 0:
        raise ValueError(f"threshold must be > 0, got {threshold!r}")
    reps, n = y.shape
    k = pred.shape[1]
    if not 0 <= start < k:
        raise ValueError(f"start must be a goal index in [0, {k}), got {start!r}")
    rows = np.arange(reps)
    belief = np.full(reps, start, np.int64)
    s = np.zeros((reps, k))
    out = np.empty((reps, n), np.int64)
    for t in range(n):
        out[:, t] = belief
        ll = -0.5 * ((y[:, t, None] - pred[t][None, :]) / sigma) ** 2  # (reps, K)
        s = np.maximum(0.0, s + ll - ll[rows, belief][:, None])
        s[rows, belief] = 0.0
        top = np.argmax(s, axis=1)
        alarm = s[rows, top] >= threshold
        belief = np.where(alarm, top, belief)
        s[alarm] = 0.0
    return out


def floor(
    predicted: np.ndarray,
    real: np.ndarray,
    truth: np.ndarray,
    switch_steps: Sequence[int],
    sigma: float = SIGMA,
    thresholds: Sequence[float] = THRESHOLDS,
    reps: int = 20,
    seed: int = 0,
    max_false: float = MAX_FALSE,
) -> dict:
    """The CUSUM's delays at each threshold and the floor: the smallest threshold whose mean
    false-switch rate is <= `max_false` per 100 steps. `real`: the noise-free reading of each
    step's outcome; `truth`: the Leader's goal per step; `switch_steps`: its switches."""

    truth = np.asarray(truth, np.int64)
    real = np.asarray(real, np.float64)
    noise = np.random.default_rng(seed).standard_normal((reps, real.size))
    observed = real[None, :] + sigma * noise
    rows = []
    for h in sorted(float(x) for x in thresholds):
        beliefs = cusum_beliefs(predicted, observed, int(truth[0]), sigma, h)
        found = [detect(b, truth, switch_steps) for b in beliefs]
        stats = delay_stats([d for f in found for d in f.delays])
        rows.append(
            {
                "threshold": h,
                "delay_median": stats["median"],
                "delay_p90": stats["p90"],
                "undetected_share": stats["undetected"] / max(stats["n_switches"], 1),
                "false_switch_rate": float(np.mean([f.false_switch_rate for f in found])),
            }
        )
    ok = [r for r in rows if r["false_switch_rate"] <= max_false]
    per_switch = None
    if ok:  # per switch, the median over the noise draws of the floor's delay
        beliefs = cusum_beliefs(predicted, observed, int(truth[0]), sigma, ok[0]["threshold"])
        d = np.array([detect(b, truth, switch_steps).delays for b in beliefs])
        per_switch = [float(x) for x in np.sort(d, axis=0)[(reps - 1) // 2]] if d.size else []
    return {
        "sigma": sigma,
        "reps": reps,
        "seed": seed,
        "max_false_per_100": max_false,
        "switches": len(switch_steps),
        "steps": int(truth.size),
        "thresholds": rows,
        "floor": ok[0] if ok else None,
        "floor_per_switch": per_switch,
    }


class GoalPredictions:
    """A probe for `replay.replay_trial` (its `start`/`before_step`/`after_step`/`stop`):
    per step the sensed reading after it under each goal's Leader command (the real Leader's
    derivative memory), and the real one."""

    def __init__(self, env) -> None:

        self.fork = PhysicsFork(env)
        self.goals = list(env.task.goals.values())
        self.leader = None
        self.predicted: list[np.ndarray] = []
        self.real: list[np.ndarray] = []

    @property
    def active(self) -> bool:
        return self.leader is not None

    def start(self, leader, old_goal) -> None:
        self.leader = leader

    def stop(self) -> None:
        self.leader = None

    def before_step(self, stepper, obs, follower_action) -> None:
        """`SwitchProbe.before_step`'s protocol: the shadows steer by what the real Leader
        steers by, `stepper.leader_pose(obs)`."""
        pose = stepper.leader_pose(obs)
        row = []
        for xy in self.goals:
            tl, wl = shadow_leader(self.leader, xy).act(*pose, "old")
            p = self.fork.predict((tl, wl, *follower_action))
            row.append(np.full(4, np.nan) if p is None else p)
        self.predicted.append(np.array(row))

    def after_step(self, stepper) -> bool:

        self.real.append(sense_timestep(stepper.timestep))
        return False


def block_predictions(
    run_dir: str | Path, follower: str = "ssrl", block: str = "k=1", trials: int | None = None
) -> dict[str, np.ndarray]:
    """Replays a finished Exp1 run's block trials (first `trials` of them) with
    `GoalPredictions`: per step the predicted and real sensed readings and the Leader's goal."""

    run = RunData(run_dir, EXP1)
    chosen = block_trials(run, follower, block)[:trials]
    env = make_env(run.config)
    probe = GoalPredictions(env)
    st = run.steps(follower)
    goals = []
    any_goal = next(iter(env.task.goals))  # the probe forks toward every goal, whatever this
    for t in chosen:
        n_before = len(probe.real)
        rep = replay_trial(run, follower, t, env=env, probe=probe, identify=(0, any_goal))
        if len(probe.predicted) > len(probe.real):  # a faulted last step: no outcome to read
            probe.predicted.pop()
        a = int(st["step_offsets"][t])
        goals.append(st["leader_goal"][a : a + len(probe.real) - n_before])
        del rep
    a = int(st["step_offsets"][chosen[0]])
    b = int(st["step_offsets"][chosen[-1] + 1])
    return {
        "predicted": np.array(probe.predicted),
        "real": np.array(probe.real),
        "leader_goal": np.concatenate(goals).astype(np.int64),
        "trials": np.array(chosen),
        "records": np.array([a, b]),  # the replayed steps' range in the Follower's records
    }


def noise_floor(
    run_dir: str | Path,
    follower: str = "ssrl",
    block: str = "k=1",
    trials: int | None = None,
    sigma: float = SIGMA,
    reps: int = 20,
    seed: int = 0,
) -> dict:
    """`floor` on the yaw rate of a run's replayed block, with the block's median
    identifiability delay (the full-state, noise-free bound) beside it."""

    data = block_predictions(run_dir, follower, block, trials)
    lg = data["leader_goal"]
    switch_steps = (np.flatnonzero(lg[1:] != lg[:-1]) + 1).tolist()
    predicted = data["predicted"][:, :, YAW_RATE]
    if not np.all(np.isfinite(predicted)):
        bad = int(np.sum(~np.isfinite(predicted).all(axis=1)))
        raise ValueError(f"{run_dir}: the forked physics faulted on {bad} steps")
    out = floor(predicted, data["real"][:, YAW_RATE], lg, switch_steps, sigma, reps=reps, seed=seed)
    out.update(
        {
            "from": str(run_dir),
            "follower": follower,
            "block": block,
            "trials": int(len(data["trials"])),
            "sensor": f"yaw rate + N(0, {sigma:g}^2) rad/s per control step",
            "definition": __doc__.split("\n\n", 1)[1].strip(),
            "full_state_noise_free_median": identifiability_floor(Path(run_dir), follower, block),
        }
    )
    out["excess"] = _excess(run_dir, follower, data, switch_steps, out["floor_per_switch"])
    # The real reading is the prediction under the Leader's goal (the fork reproduces the step).
    out["model_check_max_abs"] = float(
        np.max(np.abs(predicted[np.arange(lg.size), lg] - data["real"][:, YAW_RATE]))
    )
    return out


def _excess(run_dir, follower: str, data: Mapping, switch_steps, floor_delays) -> dict | None:
    """The replayed Follower's own detection delays on the same steps (the one rule, on its
    recorded goal) against both bounds, per switch: detection minus the noise-aware floor's
    delay, and minus the full-state, noise-free identifiability delay (its recorded flags)."""

    a, b = (int(x) for x in data["records"])
    lg = data["leader_goal"]
    if b - a != lg.size or floor_delays is None:
        return None  # a faulted trial shortened the replay, or no threshold met the rate

    recorded = RunData(run_dir, EXP1).steps(follower)
    st = with_identified(Path(run_dir), file_label(follower), recorded)
    found = detect(st["goal"][a:b].astype(np.int64), lg, switch_steps)
    out = {"detection": delay_stats(found.delays), "false_switch_rate": found.false_switch_rate}
    out["excess_over_noise_aware"] = delay_stats(excess_delays(found.delays, floor_delays))
    if "identified" in st:
        ends = switch_steps[1:] + [lg.size]
        ident = identifiability_delays(st["identified"][a:b], None, switch_steps, ends)
        out["excess_over_full_state"] = delay_stats(excess_delays(found.delays, ident))
    return out


def format_floor(r: Mapping) -> str:
    f = r["floor"]
    head = (
        f"{r['from']} {r['follower']} {r['block']}: {r['trials']} trials, {r['switches']} "
        f"switches, {r['sensor']}, {r['reps']} noise draws"
    )
    lines = [head, "threshold  delay median  p90  undetected  false/100"]
    for x in r["thresholds"]:
        med = "never" if x["delay_median"] is None else f"{x['delay_median']:.0f}"
        p90 = "never" if x["delay_p90"] is None else f"{x['delay_p90']:.0f}"
        lines.append(
            f"{x['threshold']:9g}  {med:>12}  {p90:>3}  {x['undetected_share']:10.3f}  "
            f"{x['false_switch_rate']:9.2f}"
        )
    lines.append(
        f"noise-aware floor (<= {r['max_false_per_100']} false / 100 steps): "
        + (
            "none on the grid"
            if f is None
            else f"median {f['delay_median']}, p90 {f['delay_p90']} at threshold {f['threshold']:g}"
        )
        + f"; full-state, noise-free bound: median {r['full_state_noise_free_median']}"
    )
    e = r.get("excess")
    if e:
        full = e.get("excess_over_full_state", {})
        lines.append(
            f"{r['follower']}: detection median {e['detection']['median']}, p90 "
            f"{e['detection']['p90']} ({e['false_switch_rate']:.2f} false / 100); excess "
            f"median over the noise-aware floor {e['excess_over_noise_aware']['median']}, over "
            f"the full-state bound {full.get('median')}"
        )
    return "\n".join(lines)


def _cell(x: float | None, digits: int = 0) -> str:
    return "never" if x is None else f"{x:.{digits}f}"


def summary_table(results: Sequence[Mapping]) -> str:
    """One row per saved floor (`--json`, one run each, say each seed of a sweep): the
    noise-aware floor and the full-state, noise-free bound beside the replayed Follower's own
    detection, then the floor's median and undetected share over the runs (mean [95 %
    t-interval])."""
    if not results:
        raise ValueError("--summary takes one or more saved floors (--json files)")
    r0 = results[0]
    lines = [
        f"Detection floors of the {r0['block']} block, {r0['sensor']}, at <= "
        f"{r0['max_false_per_100']} false switches / 100 steps ({r0['reps']} noise draws), "
        f"beside the replayed Follower's own detection; delays in control steps.",
        "",
        "| run | trials | switches | floor: median | p90 | undetected | false / 100 "
        "| full-state, noise-free: median | Follower | its detection: median | undetected "
        "| false / 100 |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    medians, shares = [], []
    for r in results:
        f = r["floor"] or {}
        e = r.get("excess") or {}
        d = e.get("detection", {})
        undetected = f"{d['undetected']} of {d['n_switches']}" if d else "-"
        lines.append(
            f"| {Path(r['from']).name} | {r['trials']} | {r['switches']} "
            f"| {_cell(f.get('delay_median'))} | {_cell(f.get('delay_p90'))} "
            f"| {_cell(f.get('undetected_share'), 2)} | {_cell(f.get('false_switch_rate'), 2)} "
            f"| {_cell(r['full_state_noise_free_median'])} | `{r['follower']}` "
            f"| {_cell(d.get('median')) if d else '-'} | {undetected} "
            f"| {_cell(e.get('false_switch_rate'), 2) if e else '-'} |"
        )
        medians.append(f.get("delay_median"))
        shares.append(f.get("undetected_share"))
    for what, values, digits in (("median", medians, 1), ("undetected share", shares, 2)):
        t = t_interval(values)
        if t["ci_low"] is not None:
            lines.append(
                f"\nThe floor's {what} over the {t['n']} runs: {t['mean']:.{digits}f} "
                f"[{t['ci_low']:.{digits}f}, {t['ci_high']:.{digits}f}]."
            )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="ssrl noise-floor", description=__doc__.split("\n")[0])
    p.add_argument(
        "--summary",
        nargs="+",
        metavar="FILE",
        help="print the table of saved floors (--json files) and run nothing",
    )
    p.add_argument("--from", dest="run", help="a finished Exp1 run folder")
    p.add_argument("--follower", default="ssrl", help="whose recorded path (default ssrl)")
    p.add_argument("--block", default="k=1", help="which block (default k=1)")
    p.add_argument("--trials", type=int, default=None, help="the block's first N trials only")
    p.add_argument("--sigma", type=float, default=SIGMA, help=f"rad/s (default {SIGMA})")
    p.add_argument("--reps", type=int, default=20, help="noise draws (default 20)")
    p.add_argument("--json", metavar="FILE", help="write the result here")
    args = p.parse_args(argv)
    if args.summary:
        print(summary_table([read_json(f) for f in args.summary]))
        return 0
    if args.run is None:
        p.error("--from RUN is required (or --summary FILE...)")
    r = noise_floor(args.run, args.follower, args.block, args.trials, args.sigma, args.reps)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(args.json, stamp(r, Path(args.json).parent, paths=("from",)))
    print(format_floor(r))
    return 0
