"""`ssrl identifiability`: the tolerance study, the probe's cost, the ideal observer against
the oracle at k = 1, 3, 10 (`--compare`, `--summary`), and a run's flags after the fact
(`--replay`, `posthoc`); `identifiability` holds the machinery."""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ssrl.engine.experiment import trial_seed
from ssrl.engine.identifiability import (
    SENSED,
    TOLERANCE,
    SwitchProbe,
    attach_physics,
)
from ssrl.engine.rollout import play_trial, record_columns, run_trial
from ssrl.engine.stepper import StepBuffer, Stepper
from ssrl.experiments.detection import detect
from ssrl.experiments.exp1 import GOAL_ORDER, Exp1Config, make_env
from ssrl.experiments.exp2 import told_oracle_from
from ssrl.experiments.metrics import (
    delay_stats,
    identifiability_entry,
)
from ssrl.experiments.report import mean_sd
from ssrl.followers.ideal import IdealObserverFollower
from ssrl.followers.registry import load_follower
from ssrl.followers.scripted import ConstantFollower, CopyFollower
from ssrl.leader import GoalSchedule, PDLeader
from ssrl.options import list_type
from ssrl.play.session import source_commit
from ssrl.provenance import stamp
from ssrl.storage import atomic_write_json, read_json
from ssrl.studies.posthoc import identify_run


def _study_trial(env, old, new, partner, switch_step, probe, seed):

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

    from ssrl.tasks import truck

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


COMPARED = ("oracle", "ideal-observer", "ssrl")


def _block_seed(seed: int, k: int) -> list[int]:
    # k = 1 keeps the seed of the first k = 1 comparison, so its goals are those it had.
    return [seed, zlib.crc32(b"ident-k1")] if k == 1 else [seed, zlib.crc32(b"ident-k"), k]


def compare_block(
    exp1_dir, k: int = 1, trials: int = 100, seed: int = 0, paired: bool = True
) -> dict:
    """A block of `trials` trials in which the Leader picks a new random goal every k trials
    (learning on), played by `oracle` and `ideal-observer`, both acting with copies of the
    trained SSRL's Q-tables of `exp1_dir` (as in Exp2), and by a copy of that SSRL itself.

    `paired`: the three draw their actions from one random stream (common random numbers,
    seeded by (seed, k)), so that where two hold the same goal and Q-values they act alike and
    a difference in success is the goal's, not the dice's; unpaired, each has its own stream
    (seeded by its name), as before.

    Per Follower: success, goal delay (median, p90) and false switches per 100 steps by the one
    rule of every table (`experiments.detection`: the belief is the goal pursued),
    identifiability and excess delays. Trial 0 only sets the goal before the block; the
    Followers play 1..trials."""
    from pathlib import Path

    trained = load_follower(Path(exp1_dir) / "follower_ssrl.npz")
    schedule = GoalSchedule.every(
        k, GOAL_ORDER, trials + 1, np.random.default_rng(_block_seed(seed, k))
    )
    out = {}
    for name in COMPARED:
        config = Exp1Config()
        env = make_env(config)
        goal_index = {g: i for i, g in enumerate(env.task.goals)}
        if name == "oracle":
            follower = told_oracle_from(trained)
        elif name == "ideal-observer":
            follower = IdealObserverFollower.from_trained(trained)
            attach_physics(follower, env)
        else:
            follower = load_follower(Path(exp1_dir) / "follower_ssrl.npz")
        stream = zlib.crc32(b"ident-actions") if paired else zlib.crc32(name.encode())
        follower.rng = np.random.default_rng([seed, stream] + ([k] if paired else []))
        capacity = round(config.time_limit / env.control_timestep()) + 1
        buffer = StepBuffer(**record_columns(config.follower.max_predictors + 1), capacity=capacity)
        stepper = Stepper(
            env, PDLeader(env.task.goals, control_timestep=env.control_timestep()), buffer
        )
        probe = SwitchProbe(env)
        success, parts = [], []
        for t in range(1, trials + 1):
            env.task.random.seed(trial_seed(seed, t))
            old = schedule[t - 1]
            r = play_trial(
                stepper,
                follower,
                schedule[t],
                t,
                goal_index=goal_index,
                probe=probe,
                identify=(0, old) if old != schedule[t] else None,
            )
            success.append(r.success)
            v = buffer.view()
            parts.append(
                {c: v[c].copy() for c in ("situation", "goal", "leader_goal", "identified")}
            )
        st = {c: np.concatenate([p[c] for p in parts]) for c in parts[0]}
        step_trial = np.repeat(np.arange(trials), [len(p["goal"]) for p in parts])
        lg = st["leader_goal"].astype(np.int64)
        before = np.concatenate([[goal_index[schedule[0]]], lg[:-1]])
        switch_steps = np.flatnonzero(lg != before).tolist()
        # The one rule of every table (`detection`): the belief is the goal pursued.
        found = detect(st["goal"].astype(np.int64), lg, switch_steps)
        delays = found.delays
        d = delay_stats(delays)
        ident = identifiability_entry(st["identified"], step_trial, switch_steps, False, delays)
        out[name] = {
            "success": float(np.mean(success)),
            "goal_delay_median": d["median"],
            "goal_delay_p90": d["p90"],
            "identifiability_delay_median": ident["identifiability_delay_median"],
            "identifiability_delay_p90": ident["identifiability_delay_p90"],
            "excess_delay_median": ident["excess_delay_median"],
            "excess_delay_p90": ident["excess_delay_p90"],
            "false_switch_rate": found.false_switch_rate,
            "n_switches": d["n_switches"],
            "undetected_switches": d["undetected"],
            "unidentifiable_switches": ident["unidentifiable_switches"],
            "steps": int(len(lg)),
        }
    return out


def compare_blocks(
    exp1_dir, ks: Sequence[int] = (1,), trials: int = 100, seed: int = 0, paired: bool = True
) -> dict:
    """`compare_block` for each k: the JSON that `--json` writes."""
    return {
        "exp1_dir": str(exp1_dir),
        "seed": seed,
        "trials": trials,
        "paired": paired,
        "followers": list(COMPARED),
        "blocks": {str(k): compare_block(exp1_dir, k, trials, seed, paired) for k in ks},
    }


COLUMNS = (
    ("success", "success", 2),
    ("goal_delay_median", "goal delay median", 1),
    ("goal_delay_p90", "goal delay p90", 1),
    ("identifiability_delay_median", "identifiability median", 1),
    ("identifiability_delay_p90", "identifiability p90", 1),
    ("excess_delay_median", "excess median", 1),
    ("excess_delay_p90", "excess p90", 1),
    ("false_switch_rate", "false switches / 100 steps", 2),
)


def format_compare(r: dict) -> str:
    """One seed's comparison as a plain table."""
    lines = [
        f"seed {r['seed']}, {r['trials']} trials per k, learning on, Q-tables: "
        f"{r['exp1_dir']} ssrl",
        "k    follower        " + "  ".join(label for _, label, _ in COLUMNS),
    ]
    for k, block in r["blocks"].items():
        for name, v in block.items():
            cells = [
                "never" if v[key] is None else f"{v[key]:.{digits}f}".rjust(len(label))
                for key, label, digits in COLUMNS
            ]
            lines.append(f"{k:<4} {name:<15} " + "  ".join(cells))
    return "\n".join(lines)


def summary_table(results: Sequence[dict]) -> str:
    """The README's table over seeds: per k and Follower, each measure as mean ± sample sd
    [95 % Student-t interval] (per-seed values, in the order given), `report`'s style."""

    seeds = [r["seed"] for r in results]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a seed is given twice: {seeds}")
    ks = list(results[0]["blocks"])
    for r in results:
        if list(r["blocks"]) != ks or r["trials"] != results[0]["trials"]:
            raise ValueError("the files compare different blocks (k or trials)")
    lines = [
        f"Ideal observer against oracle, seeds ({', '.join(map(str, seeds))}), "
        f"{results[0]['trials']} trials per k: mean ± sample sd [95 % t interval] (per-seed "
        "values); delays in decision steps.",
        "",
        "| k | follower | " + " | ".join(label for _, label, _ in COLUMNS) + " |",
        "|---|---|" + "---|" * len(COLUMNS),
    ]
    for k in ks:
        for name in results[0]["blocks"][k]:
            cells = [
                mean_sd([r["blocks"][k][name][key] for r in results], digits)
                for key, _, digits in COLUMNS
            ]
            lines.append(f"| {k} | `{name}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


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
        help="instead: blocks of a new goal every k trials with the trained SSRL of "
        "EXP1_DIR's Q-tables, oracle against ideal-observer (and that SSRL)",
    )
    parser.add_argument(
        "--k",
        default=(1,),
        type=list_type(int),
        metavar="K[,K...]",
        help="--compare's k, a comma list (default 1)",
    )
    parser.add_argument(
        "--json", metavar="FILE", help="write the numbers here (--compare, or the tolerance study)"
    )
    parser.add_argument(
        "--tolerance-summary",
        metavar="FILE",
        help="instead: the tolerance study's table from the JSON its --json wrote",
    )
    parser.add_argument(
        "--summary",
        nargs="+",
        metavar="FILE",
        help="instead: the markdown table over seeds of --compare's --json files",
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
    parser.add_argument(
        "--unpaired",
        action="store_true",
        help="--compare: each Follower its own random stream (default: common random numbers)",
    )
    args = parser.parse_args(argv)
    if args.replay:
        import time

        t0 = time.perf_counter()
        identify_run(args.replay, figures=not args.no_figures)
        print(f"{args.replay}: done in {time.perf_counter() - t0:.1f} s")
        return 0
    if args.summary:
        print(summary_table([read_json(p) for p in args.summary]))
        return 0
    if args.compare:
        r = compare_blocks(args.compare, list(args.k), args.trials, args.seed, not args.unpaired)
        if args.json:
            atomic_write_json(args.json, stamp(r, Path(args.json).parent, paths=("exp1_dir",)))
        print(format_compare(r))
        return 0
    if args.tolerance_summary:
        print(format_tolerance(read_json(args.tolerance_summary)))
        return 0
    r = tolerance_study(range(args.seeds))
    if args.json:
        import sys

        record = {k: v for k, v in r.items() if not k.startswith("seconds_")}
        record["delays"] = {f"{scale:g}": d for scale, d in r["delays"].items()}
        record["seeds"] = args.seeds
        record["commit"] = source_commit()
        record["dirty"] = _source_dirty()
        record["command"] = "ssrl identifiability " + " ".join(
            sys.argv[1:] if argv is None else argv
        )
        atomic_write_json(args.json, record)
    print(
        f"tolerance {dict(zip(SENSED, TOLERANCE.tolist(), strict=True))}; {r['cases']} switches "
        "(every ordered goal pair, at a trial's start and at step 40, copying and straight partner)"
    )
    print(format_tolerance(r))
    a, b = r["seconds_without_probe"], r["seconds_with_probe"]
    n = 3 * r["cases"]
    print(
        f"cost: {n} trials take {a:.2f} s without the probe, {b:.2f} s with it "
        f"(+{100 * (b - a) / a:.1f} %; {r['forks'] / n:.1f} forked control steps per switch)"
    )
    return 0


CODE_PATHS = ("ssrl", "tasks", "models", "pyproject.toml")


def _source_dirty() -> bool | None:
    """Whether the code (ssrl/, tasks/, models/, pyproject.toml) has uncommitted changes; None
    outside a git checkout. Edits to docs or tests do not change what the study computes."""
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--", *CODE_PATHS],
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return bool(out.stdout.strip()) if out.returncode == 0 else None


def format_tolerance(r: dict) -> str:
    """The tolerance study's table: per tolerance scale, the delays' median, p90 and max, the
    switches never identified, and how many have the same delay as at the tolerance itself.
    `r` is `tolerance_study`'s result or the JSON that `--json` wrote from it."""

    delays = {float(scale): d for scale, d in r["delays"].items()}
    if 1.0 not in delays:
        raise ValueError(f"the tolerance study has no scale 1 to compare with: {sorted(delays)}")
    base = delays[1.0]
    lines = ["scale  median  p90  max  never  same delay as at tol"]
    for scale, d in delays.items():
        vals = [np.inf if x is None else float(x) for x in d]
        st = delay_stats(vals)
        fin = [v for v in vals if np.isfinite(v)]
        same = sum(x == y for x, y in zip(d, base, strict=True))
        lines.append(
            f"{scale:>5g}  {st['median']}  {st['p90']}  {max(fin) if fin else None}  "
            f"{st['undetected']:5d}  {same}/{len(d)}"
        )
    return "\n".join(lines)
