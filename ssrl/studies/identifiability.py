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
    paired_success,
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


READINGS = {
    "learning": "learning on, one action stream per block (common random numbers at its start)",
    "learning-unpaired": "learning on, each Follower its own action stream",
    "frozen": "frozen (nothing learned), common random numbers per trial",
}
# The paired differences of every table: (Follower, the one it is compared with).
PAIRS = (("ideal-observer", "oracle"), ("ssrl", "oracle"))


def reading_of(paired: bool, frozen: bool) -> str:
    """The name of a comparison's reading (a key of `READINGS`)."""
    if frozen and not paired:
        raise ValueError("frozen draws common random numbers per trial: it has no unpaired reading")
    return "frozen" if frozen else "learning" if paired else "learning-unpaired"


def _trial_streams(seed: int, trial: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The frozen reading's draws of one trial, the same for every Follower: its actions
    (Boltzmann, eq. 9), and apart from them SSRL's goal switch (eq. 10), so that the goal draws
    only `ssrl` makes do not shift its action draws against the others'."""
    return (
        np.random.default_rng([seed, zlib.crc32(b"ident-frozen-actions"), trial]),
        np.random.default_rng([seed, zlib.crc32(b"ident-frozen-goals"), trial]),
    )


def compare_block(
    exp1_dir,
    k: int = 1,
    trials: int = 100,
    seed: int = 0,
    paired: bool = True,
    frozen: bool = False,
) -> dict:
    """A block of `trials` trials in which the Leader picks a new random goal every k trials,
    played by `oracle` and `ideal-observer`, both acting with copies of the trained SSRL's
    Q-tables of `exp1_dir` (as in Exp2), and by a copy of that SSRL itself.

    Learning on (`frozen` False): each keeps learning from its own trials. `paired`: the three
    draw their actions from one random stream (common random numbers, seeded by (seed, k)), so
    that where two hold the same goal and Q-values they act alike and a difference in success
    is the goal's, not the dice's; unpaired, each has its own stream (seeded by its name).

    `frozen`: nothing is learned (`ModularFollower.freeze`: Q-tables, switching network, SSRL's
    predictors), and each trial's action draws come from a stream seeded by (seed, trial), the
    same for every Follower (SSRL's goal draws from another one, `_trial_streams`): a trial in
    which a Follower's belief is the told goal at every step is then played exactly as the
    oracle plays it, and only a wrong belief can make their outcomes differ.

    Per Follower: success, goal delay (median, p90) and false switches per 100 steps by the one
    rule of every table (`experiments.detection`: the belief is the goal pursued),
    identifiability and excess delays, and per trial (`per_trial`) its success and the steps at
    which its belief (the goal it pursued) was not the Leader's. Trial 0 only sets the goal
    before the block; the Followers play 1..trials."""
    reading_of(paired, frozen)  # refuses frozen and unpaired
    if not isinstance(trials, int) or isinstance(trials, bool) or trials < 1:
        raise ValueError(f"trials must be an int >= 1, got {trials!r}")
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
        if frozen:
            follower.freeze()
        else:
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
            if frozen:
                follower.rng, follower.goal_rng = _trial_streams(seed, t)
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
            "per_trial": {
                "success": [int(x) for x in success],
                "wrong_belief_steps": [
                    int(np.count_nonzero(p["goal"] != p["leader_goal"])) for p in parts
                ],
                "steps": [len(p["goal"]) for p in parts],
            },
        }
        if frozen:
            _check_unchanged(follower, trained, name)
    return out


def _check_unchanged(follower, trained, name: str) -> None:
    """A frozen Follower's Q-tables after its block must be the trained ones, bit for bit."""
    for i, (q, q0) in enumerate(zip(follower.q, trained.q, strict=True)):
        if not np.array_equal(q.values, q0.values):
            raise RuntimeError(f"frozen {name}: Q-table {i} changed during its block")


def paired_difference(a: dict, b: dict) -> dict:
    """Follower a's success minus b's, trial by trial (two `per_trial` records of one block):
    mean, sample std and 95 % Student-t interval over trials (`t_interval`), the trials in
    which they differ (a better, b better), split by whether a's belief was ever not the
    Leader's goal in the trial (`wrong_belief_steps` > 0)."""
    core = paired_success(a["success"], b["success"])
    differ = np.asarray(a["success"]) != np.asarray(b["success"])
    wrong = np.asarray(a["wrong_belief_steps"]) > 0
    return {
        **{k: core[k] for k in ("mean", "std", "ci_low", "ci_high", "n")},
        **{k: core[k] for k in ("differ", "a_better", "b_better")},
        "belief_wrong_trials": int(wrong.sum()),
        "differ_belief_wrong": int((differ & wrong).sum()),
        "belief_never_wrong_trials": int((~wrong).sum()),
        "differ_belief_never_wrong": int((differ & ~wrong).sum()),
    }


def block_differences(block: dict) -> dict:
    """`paired_difference` of each of `PAIRS` in one block: {"a - b": ...}."""
    return {
        f"{a} - {b}": paired_difference(block[a]["per_trial"], block[b]["per_trial"])
        for a, b in PAIRS
    }


def compare_blocks(
    exp1_dir,
    ks: Sequence[int] = (1,),
    trials: int = 100,
    seed: int = 0,
    paired: bool = True,
    frozen: bool = False,
) -> dict:
    """`compare_block` for each k, and the paired differences of each block: the JSON that
    `--json` writes."""
    reading = reading_of(paired, frozen)
    for k in ks:
        if not isinstance(k, int) or isinstance(k, bool) or k < 1:
            raise ValueError(f"k must be an int >= 1, got {k!r}")
    blocks = {str(k): compare_block(exp1_dir, k, trials, seed, paired, frozen) for k in ks}
    return {
        "exp1_dir": str(exp1_dir),
        "seed": seed,
        "trials": trials,
        "paired": paired,
        "reading": reading,
        "reading_text": READINGS[reading],
        "followers": list(COMPARED),
        "blocks": blocks,
        "differences": {k: block_differences(b) for k, b in blocks.items()},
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
    """One seed's comparison as a plain table, then its paired differences."""
    reading = r.get("reading", "learning" if r.get("paired", True) else "learning-unpaired")
    lines = [
        f"seed {r['seed']}, {r['trials']} trials per k, {READINGS[reading]}, Q-tables: "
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
    for k, diffs in r.get("differences", {}).items():
        for pair, e in diffs.items():
            lines.append(f"k {k}, {pair}: {_difference_cell(e)}; {_counts_cell(e)}")
    return "\n".join(lines)


def _difference_cell(e: dict) -> str:
    """mean ± sample sd [95 % t interval] of one paired difference, over trials."""
    if e["std"] is None:
        return f"{e['mean']:.3f}"
    return f"{e['mean']:.3f} ± {e['std']:.3f} [{e['ci_low']:.3f}, {e['ci_high']:.3f}]"


def _counts_cell(e: dict) -> str:
    return (
        f"{e['differ']} differ ({e['a_better']} +, {e['b_better']} -); belief ever wrong in "
        f"{e['belief_wrong_trials']}, of them {e['differ_belief_wrong']} differ; never wrong in "
        f"{e['belief_never_wrong_trials']}, of them {e['differ_belief_never_wrong']} differ"
    )


def paired_table(results: Sequence[dict]) -> str:
    """The paired differences over seeds (`--paired-summary`): per reading, k and pair
    (`PAIRS`), one row per seed (mean ± sample sd over its trials [95 % t interval], in the
    order given) and one over seeds (the seeds' means: mean ± sample sd [95 % t interval] (per-
    seed values), `report`'s style), with the trials in which the two differ, split by whether
    the first one's belief was ever wrong in the trial, and the two Followers' success (in the
    row over seeds, the seeds' mean)."""
    if not results:
        raise ValueError("no --compare JSON given")
    readings: dict[str, list[dict]] = {}
    for r in results:
        if "differences" not in r:
            raise ValueError(
                f"seed {r.get('seed')!r}: the file has no per-trial records (made before "
                "--compare recorded them); re-run --compare"
            )
        readings.setdefault(r["reading"], []).append(r)
    first = results[0]
    ks = list(first["blocks"])
    for r in results:
        if list(r["blocks"]) != ks or r["trials"] != first["trials"]:
            raise ValueError(
                f"the files compare different blocks: k {list(r['blocks'])} and {ks}, trials "
                f"{r['trials']} and {first['trials']}"
            )
    seeds = [r["seed"] for r in readings[first["reading"]]]
    for reading, rs in readings.items():
        these = [r["seed"] for r in rs]
        if sorted(these) != sorted(set(these)):
            raise ValueError(f"reading {reading!r}: a seed is given twice: {these}")
        if sorted(these) != sorted(seeds):
            raise ValueError(f"the readings have different seeds: {these} and {seeds}")
    lines = [
        f"Paired differences in success, seeds ({', '.join(map(str, seeds))}), "
        f"{first['trials']} trials per k: per seed, mean ± sample sd over trials [95 % t "
        "interval]; over seeds, mean ± sample sd of the seeds' means [95 % t interval] (per-"
        "seed values). Differ: trials in which the two differ (+: the first succeeds alone). "
        "Success: each one's share of the trials (over seeds, their mean). "
        "Belief: the first one's, ever not the Leader's goal in the trial.",
        "",
        "| reading | k | difference | seed | mean difference | differ (+ / −) "
        "| belief ever wrong: trials, differ | belief never wrong: trials, differ "
        "| success: first, second |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for reading, rs in readings.items():
        rs = sorted(rs, key=lambda r: seeds.index(r["seed"]))
        for k in ks:
            for pair in rs[0]["differences"][k]:
                es = [r["differences"][k][pair] for r in rs]
                a, b = pair.split(" - ")
                success = [(r["blocks"][k][a]["success"], r["blocks"][k][b]["success"]) for r in rs]
                for r, e, (sa, sb) in zip(rs, es, success, strict=True):
                    lines.append(
                        f"| {reading} | {k} | {pair} | {r['seed']} | {_difference_cell(e)} | "
                        + _count_cells(e)
                        + f" | {sa:.2f}, {sb:.2f} |"
                    )
                total = {
                    key: sum(e[key] for e in es)
                    for key in (
                        "differ",
                        "a_better",
                        "b_better",
                        "belief_wrong_trials",
                        "differ_belief_wrong",
                        "belief_never_wrong_trials",
                        "differ_belief_never_wrong",
                    )
                }
                lines.append(
                    f"| {reading} | {k} | {pair} | all | {mean_sd([e['mean'] for e in es], 3)} | "
                    + _count_cells(total)
                    + f" | {np.mean([x[0] for x in success]):.2f}, "
                    + f"{np.mean([x[1] for x in success]):.2f} |"
                )
    return "\n".join(lines)


def _count_cells(e: dict) -> str:
    return (
        f"{e['differ']} ({e['a_better']} / {e['b_better']}) | "
        f"{e['belief_wrong_trials']}, {e['differ_belief_wrong']} | "
        f"{e['belief_never_wrong_trials']}, {e['differ_belief_never_wrong']}"
    )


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
        "--paired-summary",
        nargs="+",
        metavar="FILE",
        help="instead: the markdown table over seeds of the paired differences in success "
        "(ideal-observer and ssrl minus oracle) of --compare's --json files",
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
    parser.add_argument(
        "--frozen",
        action="store_true",
        help="--compare: nothing learned (Q-tables, switching network, SSRL's predictors) "
        "and each trial's action draws seeded by (seed, trial), the same for every Follower "
        "(default: learning on)",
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
    if args.paired_summary:
        print(paired_table([read_json(p) for p in args.paired_summary]))
        return 0
    if args.frozen and args.unpaired:
        parser.error("--frozen draws common random numbers per trial: it has no --unpaired")
    if args.compare:
        r = compare_blocks(
            args.compare, list(args.k), args.trials, args.seed, not args.unpaired, args.frozen
        )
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
