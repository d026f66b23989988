"""`ssrl identifiability`: the tolerance study, the probe's cost, and the ideal observer
against the oracle at k = 1 (`identifiability` holds the machinery)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ssrl.experiments.identifiability import (
    SENSED,
    TOLERANCE,
    SwitchProbe,
    attach_physics,
)
from ssrl.leader import PDLeader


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
    parser.add_argument(
        "--replay",
        metavar="RUN",
        help="instead: replay a finished Exp1 run made before the probe, write its "
        "identified_<follower>.npz and re-write summary.json with the identifiability fields",
    )
    parser.add_argument(
        "--no-figures", action="store_true", help="--replay: leave the figures as they are"
    )
    parser.add_argument("--trials", type=int, default=100, help="trials of --compare's block")
    parser.add_argument("--seed", type=int, default=0, help="--compare's seed (default 0)")
    args = parser.parse_args(argv)
    if args.replay:
        import time

        from ssrl.experiments.posthoc import identify_run

        t0 = time.perf_counter()
        identify_run(args.replay, figures=not args.no_figures)
        print(f"{args.replay}: done in {time.perf_counter() - t0:.1f} s")
        return 0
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
