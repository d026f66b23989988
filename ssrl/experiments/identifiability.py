"""How early any observer could tell that the Leader changed its goal (issue 15).

After a switch, at each control step, the run's physics is forked: a second MjData receives a
copy of the whole state (`mujoco.mj_copyData`: qpos, qvel, act, time, warm start, controls),
the next control step is simulated there with the Follower's actual action and the *old*
goal's Leader command, and what the Follower would sense next (`sense_observation`: x, y, heading,
yaw rate, exactly what `stepper.follower_observation` gives it) is compared with what the run
itself senses after its real step, which is the same simulation under the *new* goal's command
(a fork with the new command reproduces the real step bit for bit; tested). The run's own MjData
is never written, so the trajectory and every record stay bit-identical.

The first step t* whose next observations differ by more than `TOLERANCE` in any quantity is
the earliest step after which an observer that knows the Leader's controller exactly could
tell. The **identifiability delay** is counted as the detection delay is, in decision steps
from the switch: t* - switch + 1, the first decision made on an observation that tells the goals
apart (so a non-guessing Follower's detection delay is >= it; t* - switch is one less).

The old goal's command comes from a shadow of the Leader: a `PDLeader` toward the old goal
whose derivative memory is the real Leader's at the switch (a mid-trial switch), or empty (a
switch at a trial or segment start, where the Leader resets), fed the same poses as the run.

Tolerance (absolute, per quantity): 1e-4 m in x and y, 1e-4 rad in heading, 1e-3 rad/s in yaw
rate. The physics' own integration error over one control step (the 10 ms model against a 1 ms
simulation from the same state and controls, on the Leader's trajectories with a copying
Follower, all three goals) is 5e-6 m / 1e-6 rad / 5e-6 rad/s at the median and 1.4e-5 m /
2.3e-5 rad / 1.1e-4 rad/s at the 90th percentile (up to 1e-3 m, 7e-4 rad, 6e-3 rad/s in the
servo transients); the tolerance sits about ten times above the 90th percentile, so a
difference above it is not the integrator's, and 1e-3 rad/s (0.06 deg/s) is a good MEMS
gyro's resolution. `ssrl identifiability` reports the delays at tol/10, tol and 10 tol.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import mujoco
import numpy as np

from ssrl.leader import PDLeader

# x (m), y (m), heading (rad), yaw rate (rad/s): the order of `sense`.
SENSED = ("x", "y", "heading", "yaw_rate")
TOLERANCE = np.array([1e-4, 1e-4, 1e-4, 1e-3])


def sense_observation(o) -> np.ndarray:
    """(x, y, heading, yaw rate) of a task observation, as `follower_observation` reads it."""
    c, s = o["heading"]
    return np.array([o["position"][0], o["position"][1], math.atan2(s, c), o["yaw_rate"][0]])


def sense_timestep(timestep) -> np.ndarray:
    """The same four numbers from a timestep."""
    return sense_observation(timestep.observation)


def differs(a: np.ndarray, b: np.ndarray, tolerance: np.ndarray = TOLERANCE) -> bool:
    """True if two sensed vectors differ by more than `tolerance` in any quantity (the heading
    difference wrapped to [-pi, pi))."""
    d = np.abs(a - b)
    d[2] = abs((a[2] - b[2] + math.pi) % (2 * math.pi) - math.pi)
    return bool(np.any(d > tolerance))


class PhysicsFork:
    """A second MjData of the run's model: `predict` simulates one control step from the run's
    current state without touching it."""

    def __init__(self, env) -> None:
        self.env = env
        self.physics = env.physics
        self.copy = env.physics.copy(share_model=True)
        self.n_sub = round(env.control_timestep() / env.physics.timestep())
        self.calls = 0

    def predict(self, action: Sequence[float]) -> np.ndarray | None:
        """What the Follower would sense after one control step with the full 4-vector
        `action` from the run's present state; None if the fork's physics faulted."""
        from ssrl.experiments.stepper import PHYSICS_FAULTS

        self.calls += 1
        src, dst = self.physics._raw_data, self.copy._raw_data
        mujoco.mj_copyData(dst, self.physics._raw_model, src)
        try:
            self.env.task.before_step(np.asarray(action, np.float64), self.copy)
            self.copy.step(self.n_sub)
        except PHYSICS_FAULTS:
            return None
        # The task's own observation of the fork: the same arithmetic as the run's.
        out = sense_observation(self.env.task.get_observation(self.copy))
        return out if np.all(np.isfinite(out)) else None

    def predict_many(
        self, leader_commands: Sequence[tuple[float, float]], follower_action: Sequence[float]
    ) -> list[np.ndarray | None]:
        """`predict` for each Leader command with the one Follower action."""
        tf, wf = follower_action
        return [self.predict((tl, wl, tf, wf)) for tl, wl in leader_commands]


def observation_predictor(env):
    """The ideal observer's predictor (`followers.ideal.Predictor`): for each Leader command
    with the Follower's action, one control step forked from the run's present state, as
    (dx, dy, dheading, yaw rate) from the present reading (so it holds in any frame the
    Follower's positions are shifted to)."""
    fork = PhysicsFork(env)

    def predict(commands, follower_action):
        now = sense_observation(env.task.get_observation(env.physics))
        out = []
        for p in fork.predict_many(commands, follower_action):
            if p is not None:
                dh = (p[2] - now[2] + math.pi) % (2 * math.pi) - math.pi
                p = np.array([p[0] - now[0], p[1] - now[1], dh, p[3]])
            out.append(p)
        return out

    predict.fork = fork
    return predict


def attach_physics(follower, env) -> None:
    """Gives a Follower that asks for it (the ideal observer) its predictor of the physics."""
    attach = getattr(follower, "attach_predictor", None)
    if attach is not None:
        attach(observation_predictor(env))


def shadow_leader(leader: PDLeader, old_goal: Sequence[float]) -> PDLeader:
    """A Leader toward `old_goal` (x, y) with `leader`'s gains and derivative memory."""
    shadow = PDLeader({"old": old_goal}, leader.gains, leader.dt)
    shadow._previous_error = copy.copy(leader._previous_error)
    return shadow


class SwitchProbe:
    """Forks the physics at each step after a switch until the old goal's Leader command would
    make the next observation differ (then it stops forking: the cost ends at identification).

    Use: `start(leader, old_xy)` at the switch step before the real Leader acts; per step
    `before_step(obs, follower_action)` before the real step and `after_step(timestep)` after
    it (True at t*, once); `stop()` at the end of the switch's window.
    """

    def __init__(self, env, tolerance: np.ndarray = TOLERANCE) -> None:
        self.fork = PhysicsFork(env)
        self.tolerance = np.asarray(tolerance, np.float64)
        self.shadow: PDLeader | None = None
        self.predicted: np.ndarray | None = None

    @property
    def active(self) -> bool:
        return self.shadow is not None

    def start(self, leader: PDLeader, old_goal: Sequence[float]) -> None:
        self.shadow = shadow_leader(leader, old_goal)

    def stop(self) -> None:
        self.shadow, self.predicted = None, None

    def before_step(self, obs, follower_action: Sequence[float]) -> None:
        if self.shadow is None:
            return
        tl, wl = self.shadow.act(obs.position, obs.heading, "old")
        self.predicted = self.fork.predict((tl, wl, *follower_action))

    def after_step(self, timestep) -> bool:
        """True if this step's next observation tells the old goal from the new (once)."""
        if self.shadow is None:
            return False
        p = self.predicted
        hit = p is None or differs(sense_timestep(timestep), p, self.tolerance)
        if hit:
            self.stop()
        return hit


def identifiability_delays(
    identified: np.ndarray, step_trial: np.ndarray, switch_steps: Sequence[int], ends: Sequence[int]
) -> list[float]:
    """Per switch (flat step s, window end e): t* - s + 1 for the first flagged step t* in
    [s, e), inf if none. `identified` is the per-step flag the runs record."""
    out = []
    for s, e in zip(switch_steps, ends, strict=True):
        hit = np.flatnonzero(identified[s:e])
        out.append(float(hit[0]) + 1.0 if hit.size else float("inf"))
    return out


def excess_delays(detection: Sequence[float], identifiability: Sequence[float]) -> list[float]:
    """Detection minus identifiability delay, per switch that is identifiable at all (an
    undetected one stays inf, 'never' in `metrics.delay_stats`)."""
    return [d - i for d, i in zip(detection, identifiability, strict=True) if math.isfinite(i)]


# -- `ssrl identifiability`: the tolerance study and the probe's cost ------------------------


def _study_trial(env, old, new, partner, switch_step, probe, seed):
    from ssrl.experiments.rollout import run_trial
    from ssrl.followers.scripted import ConstantFollower, CopyFollower

    env.task.random.seed(seed)
    follower = CopyFollower(env.task.goals) if partner == "copy" else ConstantFollower(0.0, 3.0)
    leader = PDLeader(env.task.goals, control_timestep=env.control_timestep())
    switch = None if switch_step == 0 else (switch_step, new)
    r = run_trial(
        env,
        leader,
        follower,
        new if switch is None else old,
        switch=switch,
        probe=probe,
        identify=(switch_step, old),
    )
    return None if r.identified_step is None else r.identified_step - switch_step + 1


def tolerance_study(
    seeds: Sequence[int] = (0, 1, 2, 3, 4), scales: Sequence[float] = (0.1, 1.0, 10.0)
) -> dict:
    """Identifiability delays of every ordered pair of default goals, at a trial's start (as
    in Exp1's k-blocks) and mid-trial (step 40), with a copying and a straight-pushing partner,
    at `TOLERANCE` times each scale; and the probe's cost (the same trials without it)."""
    import time

    from tasks import truck

    env = truck.load("push", task_kwargs={"random": 0})
    goals = list(truck.DEFAULT_GOALS)
    cases = [
        (old, new, partner, at, seed)
        for old in goals
        for new in goals
        if old != new
        for partner in ("copy", "straight")
        for at in (0, 40)
        for seed in seeds
    ]
    out: dict = {"cases": len(cases), "delays": {}}
    for scale in scales:
        probe = SwitchProbe(env, TOLERANCE * scale)
        out["delays"][scale] = [_study_trial(env, *c[:4], probe, c[4]) for c in cases]
    # The cost, as a run pays it: one probe per environment, forking only until identified.
    probe = SwitchProbe(env)
    times = {True: 0.0, False: 0.0}
    for _ in range(3):
        for c in cases:
            for p in (None, probe):
                t0 = time.perf_counter()
                _study_trial(env, *c[:4], p, c[4])
                times[p is not None] += time.perf_counter() - t0
    out["forks"] = probe.fork.calls
    out["seconds_without_probe"], out["seconds_with_probe"] = times[False], times[True]
    return out


def compare_at_k1(exp1_dir, trials: int = 100, seed: int = 0) -> dict:
    """A k = 1 block (a new random goal every trial, learning on) played by `oracle` and
    `ideal-observer`, both acting with copies of the trained SSRL's Q-tables of `exp1_dir`
    (as in Exp2), and by that SSRL itself: success and detection/identifiability delays."""
    import zlib
    from pathlib import Path

    from ssrl.experiments.exp1 import GOAL_ORDER, Exp1Config, make_env, trial_seed
    from ssrl.experiments.exp2 import load_exp2_follower, told_oracle_from
    from ssrl.experiments.rollout import play_trial
    from ssrl.experiments.stepper import Stepper
    from ssrl.followers.ideal import IdealObserverFollower
    from ssrl.leader import GoalSchedule

    trained = load_exp2_follower(Path(exp1_dir) / "follower_ssrl.npz")
    rng = np.random.default_rng([seed, zlib.crc32(b"ident-k1")])
    schedule = GoalSchedule.every(1, GOAL_ORDER, trials + 1, rng)
    out = {}
    for name in ("oracle", "ideal-observer", "ssrl"):
        env = make_env(Exp1Config())
        base = load_exp2_follower(Path(exp1_dir) / "follower_ssrl.npz")
        if name == "oracle":
            follower = told_oracle_from(trained)
        elif name == "ideal-observer":
            follower = IdealObserverFollower.from_trained(trained)
            attach_physics(follower, env)
        else:
            follower = base
        follower.rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
        stepper = Stepper(env, PDLeader(env.task.goals, control_timestep=env.control_timestep()))
        probe = SwitchProbe(env)
        success, detect, ident = [], [], []
        for t in range(1, trials + 1):
            env.task.random.seed(trial_seed(seed, t))
            goals = []

            def note(step, info, action, current, goals=goals):
                goals.append(info.get("goal"))

            r = play_trial(
                stepper,
                follower,
                schedule[t],
                t,
                on_decision=note,
                probe=probe,
                identify=(0, schedule[t - 1]),
            )
            success.append(r.success)
            ident.append(math.inf if r.identified_step is None else r.identified_step + 1.0)
            if name == "ssrl":
                continue  # its belief is its situation's goal: see the runs' summaries
            hit = [i for i, g in enumerate(goals) if g == schedule[t]]
            detect.append(float(hit[0]) if hit else math.inf)
        out[name] = {"success": float(np.mean(success)), "ident": ident, "detect": detect}
    return out


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(
        prog="ssrl identifiability",
        description="identifiability delays of the Leader's switches at tol/10, tol, 10 tol",
    )
    parser.add_argument("--seeds", type=int, default=5, help="start-pose seeds (default 5)")
    parser.add_argument(
        "--compare",
        metavar="EXP1_DIR",
        help="instead: a k = 1 block with the trained SSRL of EXP1_DIR's Q-tables, oracle "
        "against ideal-observer (and that SSRL)",
    )
    parser.add_argument("--trials", type=int, default=100, help="trials of --compare's block")
    parser.add_argument("--seed", type=int, default=0, help="--compare's seed (default 0)")
    args = parser.parse_args(argv)
    if args.compare:
        from ssrl.experiments.metrics import delay_stats

        r = compare_at_k1(args.compare, args.trials, args.seed)
        print(
            f"k = 1, {args.trials} trials, seed {args.seed}, learning on, Q-tables: "
            f"{args.compare} ssrl"
        )
        print("follower        success  goal-delay median  p90  identifiable median  p90")
        for name, v in r.items():
            d = delay_stats(v["detect"]) if v["detect"] else {"median": "-", "p90": "-"}
            i = delay_stats(v["ident"])
            print(
                f"{name:<15} {v['success']:7.2f}  {d['median']!s:>17}  {d['p90']!s:>3}  "
                f"{i['median']!s:>19}  {i['p90']!s:>3}"
            )
        return 0
    r = tolerance_study(range(args.seeds))
    print(
        f"tolerance {dict(zip(SENSED, TOLERANCE.tolist(), strict=True))}; {r['cases']} switches "
        "(every ordered goal pair, at a trial's start and at step 40, copying and straight partner)"
    )
    from ssrl.experiments.metrics import delay_stats

    print("scale  median  p90  max  never  same delay as at tol")
    base = r["delays"][1.0]
    for scale, d in r["delays"].items():
        vals = [np.inf if x is None else float(x) for x in d]
        st = delay_stats(vals)
        fin = [v for v in vals if np.isfinite(v)]
        same = sum(x == y for x, y in zip(d, base, strict=True))
        print(
            f"{scale:>5g}  {st['median']}  {st['p90']}  {max(fin) if fin else None}  "
            f"{st['undetected']:5d}  {same}/{len(d)}"
        )
    a, b = r["seconds_without_probe"], r["seconds_with_probe"]
    n = 3 * r["cases"]
    print(
        f"cost: {n} trials take {a:.2f} s without the probe, {b:.2f} s with it "
        f"(+{100 * (b - a) / a:.1f} %; {r['forks'] / n:.1f} forked control steps per switch)"
    )
    return 0
