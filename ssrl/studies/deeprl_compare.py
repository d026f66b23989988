"""The deep-RL comparison under a task condition, over training seeds.

`ssrl.studies.deeprl` trains and evaluates one RecurrentPPO policy; this module compares
several (one per training seed) with the Exp1 Followers, three ways:

1. **Success on the same trials.** Each policy, trained with `--seed S`, plays the switching
   blocks of seed S of an Exp1 sweep under the same condition (`ssrl deeprl evaluate`); the
   sweep's committed `sweep.json` gives every other Follower's success on those trials.
2. **Sample efficiency on the same schedule.** RecurrentPPO trains at k = 1: a new Leader goal
   every episode, never the previous one. An Exp1 run whose schedule is one trial and then a
   k = 1 block (learning is on in every block) gives the Exp1 learners that schedule from their
   first trial. Both curves are success over the last 100 episodes against env steps of
   experience (the decisions taken; RecurrentPPO's summed over its envs). Env steps to a
   target count to a *crossing that stays*: the first point of the curve from which it never
   falls below the target again, so a transient peak does not count. A curve that ends below
   the target has none within its budget, and the budget is reported beside it.
3. **A probe of the policy's state.** Does the LSTM's state encode the Leader's goal? At each
   of a few times into a trial, a multinomial logistic regression (L2-regularised, features
   standardised on the training folds) is fitted from the actor LSTM's (h, c) to the Leader's
   goal and scored by 5-fold cross-validation over trials. The same probe on the Follower's
   current sensor reading is the control: where the state decodes the goal better than the
   current reading, the policy holds information about the goal that the present does not
   show. Chance is the share of the commonest goal.

    ssrl deeprl-compare probe --policy runs/rppo-release-k1-s0 --seed 0 --schedule 1,2,3 \\
        --switch-every 1,10 --trials-per-k 150 --task-kwargs '{"release_after": 2.0}' \\
        --out runs/probe-rppo-release-s0
    ssrl deeprl-compare summarize --seeds 0,1,2 --eval runs/eval-rppo-release-s0 ... \\
        --curve runs/rppo-release-k1-s0 ... --probe runs/probe-rppo-release-s0 ... \\
        --scratch runs/sweep-exp1-release-k1-scratch \\
        --sweep docs/results/sweep-exp1-release/sweep.json ... \\
        --out docs/results/deeprl-release.json
    ssrl deeprl-compare table --summary docs/results/deeprl-release.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from ssrl.engine.experiment import trial_seed
from ssrl.engine.rollout import run_trial
from ssrl.experiments.exp1 import GOAL_ORDER, Exp1Config, make_env
from ssrl.experiments.metrics import t_interval
from ssrl.experiments.report import code_line
from ssrl.followers.policy import PolicyFollower, resolve_policy, sensor_vector
from ssrl.leader import PDLeader
from ssrl.options import add_options, list_type, options_of
from ssrl.provenance import commit_of, portable_path, stamp
from ssrl.storage import atomic_write_json, read_json
from ssrl.studies.deeprl import (
    SUCCESS_WINDOW,
    block_trials,
    exp1_curve,
    read_curve,
    steps_to_success,
)

TARGETS = (0.5, 0.9)  # the moving success each learner's env steps are counted to
PROBE_STEPS = (1, 5, 10, 15, 20, 25, 30, 40, 60, 80, 120)  # decisions into a trial (0.1 s each)
PROBE_FOLDS = 5
PROBE_L2 = 1e-2


# -- sample efficiency ---------------------------------------------------------------------


def crossing_that_stays(
    env_steps: Sequence[float], success_rate: Sequence[float], target: float
) -> int | None:
    """The first env-step count from which `success_rate` stays >= `target` to the end of
    the curve; None if its last point is below the target (or the curve is empty)."""
    x = np.asarray(env_steps, dtype=np.float64)
    y = np.asarray(success_rate, dtype=np.float64)
    if x.shape != y.shape:
        raise ValueError(f"env_steps has {x.size} points and success_rate {y.size}")
    below = np.flatnonzero(y < target)
    if y.size == 0 or (below.size and below[-1] == y.size - 1):
        return None
    first = 0 if below.size == 0 else int(below[-1]) + 1
    return int(x[first])


def curve_entry(env_steps: np.ndarray, success_rate: np.ndarray, targets=TARGETS) -> dict:
    """Steps to each target (staying and first), the final moving success and the budget."""
    return {
        "env_steps": int(env_steps[-1]) if len(env_steps) else 0,
        "final_success": float(success_rate[-1]) if len(success_rate) else None,
        "steps_to": {f"{t}": crossing_that_stays(env_steps, success_rate, t) for t in targets},
        "first_crossing": {f"{t}": steps_to_success(env_steps, success_rate, t) for t in targets},
    }


# -- the probe -----------------------------------------------------------------------------


class RecordingPolicy(PolicyFollower):
    """A PolicyFollower that keeps, per decision of the current trial, the raw sensor vector
    it read and the actor LSTM's (h, c) after that reading."""

    def __init__(self, run_dir: str | os.PathLike, env_steps: int | None = None) -> None:
        super().__init__(run_dir, env_steps)
        self.sensors: list[np.ndarray] = []
        self.states: list[np.ndarray] = []

    def begin_trial(self, trial: int) -> None:
        super().begin_trial(trial)
        self.sensors, self.states = [], []

    def act(self, obs):
        raw = sensor_vector(obs)
        action = super().act(obs)
        h, c = self.state
        self.sensors.append(np.asarray(raw, dtype=np.float64))
        self.states.append(np.concatenate([np.ravel(h), np.ravel(c)]).astype(np.float64))
        return action


def record(
    policy: str | os.PathLike, exp1_config: Exp1Config, blocks: Sequence[str]
) -> dict[str, np.ndarray]:
    """Runs the policy on the trials of `blocks` (as `deeprl.evaluate` does: the same start
    poses and Leader goals as `ssrl exp1`) and returns, padded to the longest trial with NaN,
    `states` (trials, steps, 2H), `sensors` (trials, steps, 5), `goal` (trials,: index into
    GOAL_ORDER of the Leader's goal), `length`, `success` and `trial` (its index in the run)."""
    plans = block_trials(exp1_config, blocks)
    follower = RecordingPolicy(policy)
    env = make_env(exp1_config)
    leader = PDLeader(env.task.goals, control_timestep=env.control_timestep())
    states, sensors, goals, lengths, successes, trials = [], [], [], [], [], []
    for trial, plan in plans:
        if plan.switch is not None:
            raise ValueError(f"trial {trial} switches goal inside it; probe blocks without one")
        env.task.random.seed(trial_seed(exp1_config.seed, trial))
        rec = run_trial(env, leader, follower, plan.goal, trial=trial)
        states.append(np.array(follower.states))
        sensors.append(np.array(follower.sensors))
        goals.append(GOAL_ORDER.index(plan.goal))
        lengths.append(len(follower.states))
        successes.append(int(rec.success))
        trials.append(trial)
    longest = max(lengths)

    def pad(seqs):
        out = np.full((len(seqs), longest, seqs[0].shape[1]), np.nan)
        for i, s in enumerate(seqs):
            out[i, : len(s)] = s
        return out

    return {
        "states": pad(states),
        "sensors": pad(sensors),
        "goal": np.array(goals),
        "length": np.array(lengths),
        "success": np.array(successes),
        "trial": np.array(trials),
    }


def fit_softmax(x: np.ndarray, y: np.ndarray, n_classes: int, l2: float = PROBE_L2):
    """Multinomial logistic regression: (W, b) minimising the mean cross-entropy plus
    l2 / 2 * |W|^2 (b unpenalised), by L-BFGS with the exact gradient."""
    from scipy.optimize import minimize

    n, d = x.shape
    onehot = np.eye(n_classes)[y]

    def loss(theta):
        w = theta[: d * n_classes].reshape(d, n_classes)
        b = theta[d * n_classes :]
        z = x @ w + b
        z -= z.max(axis=1, keepdims=True)
        logp = z - np.log(np.exp(z).sum(axis=1, keepdims=True))
        p = np.exp(logp)
        value = -(onehot * logp).sum() / n + 0.5 * l2 * (w * w).sum()
        g = (p - onehot) / n
        grad_w = x.T @ g + l2 * w
        return value, np.concatenate([grad_w.ravel(), g.sum(axis=0)])

    theta0 = np.zeros(d * n_classes + n_classes)
    res = minimize(loss, theta0, jac=True, method="L-BFGS-B", options={"maxiter": 500})
    return res.x[: d * n_classes].reshape(d, n_classes), res.x[d * n_classes :]


def cv_accuracy(
    x: np.ndarray,
    y: np.ndarray,
    n_classes: int,
    folds: int = PROBE_FOLDS,
    seed: int = 0,
    l2: float = PROBE_L2,
) -> float:
    """Cross-validated accuracy of `fit_softmax` (one sample per trial, so the folds split
    trials): features standardised with each training fold's mean and std."""
    n = len(y)
    if n < folds:
        raise ValueError(f"{n} samples are too few for {folds} folds")
    order = np.random.default_rng(seed).permutation(n)
    correct = 0
    for fold in np.array_split(order, folds):
        train = np.setdiff1d(order, fold)
        mean, std = x[train].mean(axis=0), x[train].std(axis=0)
        std = np.where(std > 1e-12, std, 1.0)
        w, b = fit_softmax((x[train] - mean) / std, y[train], n_classes, l2)
        pred = np.argmax(((x[fold] - mean) / std) @ w + b, axis=1)
        correct += int((pred == y[fold]).sum())
    return correct / n


def probe(
    recorded: Mapping[str, np.ndarray], steps: Sequence[int] = PROBE_STEPS, seed: int = 0
) -> dict[str, Any]:
    """At each of `steps` (decisions into the trial, 1 = the first), the cross-validated
    accuracy of decoding the Leader's goal from the LSTM state and, as the control, from the
    current sensor reading, over the trials still running then; with chance and n."""
    goal = np.asarray(recorded["goal"])
    n_classes = len(GOAL_ORDER)
    rows = []
    for step in steps:
        alive = np.asarray(recorded["length"]) >= step
        y = goal[alive]
        entry: dict[str, Any] = {"step": int(step), "n": int(alive.sum())}
        if entry["n"] < PROBE_FOLDS or len(set(y.tolist())) < 2:
            entry.update(lstm=None, sensors=None, chance=None)
        else:
            counts = np.bincount(y, minlength=n_classes)
            entry["chance"] = float(counts.max() / counts.sum())
            for name in ("states", "sensors"):
                x = np.asarray(recorded[name])[alive, step - 1]
                acc = cv_accuracy(x, y, n_classes, seed=seed)
                entry["lstm" if name == "states" else "sensors"] = acc
        rows.append(entry)
    return {"folds": PROBE_FOLDS, "l2": PROBE_L2, "by_step": rows}


# -- the comparison ------------------------------------------------------------------------


def _sweep_values(sweep_files: Sequence[str | os.PathLike], seeds: Sequence[int]) -> dict:
    """{follower: {"k=1": [per seed], "k=10": [...]}} from committed sweep.json files (the
    first file that has a Follower wins), with each file's commit and their code line."""
    out: dict[str, Any] = {"files": [], "followers": {}}
    loaded = []
    for path in sweep_files:
        data = read_json(path)
        loaded.append(data)
        out["files"].append({"file": Path(path).as_posix(), "commit": commit_of(data)})
        for name, entry in data["followers"].items():
            if name in out["followers"]:
                continue
            blocks = {}
            for e in entry.get("switching", []):
                values = e["success_rate"]["values"]
                blocks[f"k={e['k']}"] = [values.get(str(s)) for s in seeds]
            out["followers"][name] = blocks
    out["code"] = code_line(loaded)
    return out


def _trials_csv(scratch: Path, seed: int) -> Path:
    return scratch / f"seed{seed}" / "trials.csv"


def compare(
    seeds: Sequence[int],
    evals: Sequence[str | os.PathLike],
    curves: Sequence[str | os.PathLike],
    probes: Sequence[str | os.PathLike],
    scratch: str | os.PathLike | None,
    scratch_followers: Sequence[str],
    sweep_files: Sequence[str | os.PathLike],
    targets: Sequence[float] = TARGETS,
) -> dict[str, Any]:
    """The comparison as JSON (module docstring). `evals`, `curves` and `probes` are one
    folder per training seed, in the order of `seeds`: `deeprl evaluate`, `deeprl train` and
    `deeprl probe` outputs. `scratch` is the Exp1 sweep on RecurrentPPO's schedule."""
    for what, folders in (("evals", evals), ("curves", curves), ("probes", probes)):
        if len(folders) != len(seeds):
            raise ValueError(f"{len(seeds)} seeds but {len(folders)} {what}")
    rppo: dict[str, Any] = {"success": {}, "by_goal": [], "trained_env_steps": []}
    for folder in evals:
        s = read_json(Path(folder) / "summary.json")
        rppo["trained_env_steps"].append(s["env_steps"])
        for block, b in s["blocks"].items():
            rppo["success"].setdefault(block, []).append(b["success_rate"])
        rppo["by_goal"].append({k: b["by_goal"] for k, b in s["blocks"].items()})
    rppo["curve"] = []
    for folder in curves:
        rows = read_curve(Path(folder) / "curve.csv")
        x = np.array([r["env_steps"] for r in rows])
        y = np.array([r["success_rate"] for r in rows])
        entry = curve_entry(x, y, targets)
        entry["wall_s"] = rows[-1]["wall_s"] if rows else 0.0
        state = Path(folder) / "state.json"
        entry["commits"] = read_json(state).get("commits", []) if state.exists() else []
        rppo["curve"].append(entry)
    rppo["probe"] = [read_json(Path(folder) / "probe.json")["probe"] for folder in probes]
    same: dict[str, Any] = {}
    same_code = ""
    if scratch is not None:
        sweep_json = Path(scratch) / "sweep.json"
        same_code = code_line([read_json(sweep_json)]) if sweep_json.exists() else ""
        for name in scratch_followers:
            same[name] = [
                curve_entry(*exp1_curve(_trials_csv(Path(scratch), s), name), targets)
                for s in seeds
            ]
    return {
        "seeds": list(seeds),
        "targets": [float(t) for t in targets],
        "window": SUCCESS_WINDOW,
        "rppo": rppo,
        "same_schedule": same,
        "same_schedule_code": same_code,
        "sweep": _sweep_values(sweep_files, seeds),
    }


# -- tables --------------------------------------------------------------------------------


def _ci(values: Sequence[float | None], fmt: str = ".2f") -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "—"
    s = t_interval(vals)
    if s["ci_low"] is None:
        return format(s["mean"], fmt)
    return f"{s['mean']:{fmt}} [{s['ci_low']:{fmt}}, {s['ci_high']:{fmt}}]"


def _each(values: Sequence[float | None], fmt: str = ".2f") -> str:
    return ", ".join("—" if v is None else format(v, fmt) for v in values)


def _steps(entries: Sequence[Mapping[str, Any]], target: float) -> str:
    cells = []
    for e in entries:
        n = e["steps_to"][f"{target}"]
        cells.append(f"not in {e['env_steps']:,}" if n is None else f"{n:,}")
    return "; ".join(cells)


def table(summary: Mapping[str, Any]) -> str:
    """The comparison's three Markdown tables from a `compare` JSON."""
    seeds = summary["seeds"]
    span = ", ".join(str(s) for s in seeds)
    rppo = summary["rppo"]
    lines = [
        f"Success on the same trials (the switching blocks of seeds {span}; RecurrentPPO: the "
        "policy trained with that seed), mean [95 % Student-t interval] over seeds, then each "
        "seed's:",
        "",
        "| follower | success, k = 1 | success, k = 10 | per seed, k = 1 |",
        "|---|---|---|---|",
    ]
    k1, k10 = rppo["success"].get("k=1", []), rppo["success"].get("k=10", [])
    lines.append(f"| RecurrentPPO | {_ci(k1)} | {_ci(k10)} | {_each(k1)} |")
    for name, blocks in summary["sweep"]["followers"].items():
        a, b = blocks.get("k=1", []), blocks.get("k=10", [])
        lines.append(f"| `{name}` | {_ci(a)} | {_ci(b)} | {_each(a)} |")
    lines.append("")
    lines.append(f"Other Followers (their sweep.json): {summary['sweep']['code'] or 'no commit'}")
    budgets = sorted(set(rppo["trained_env_steps"]))
    lines.append(f"RecurrentPPO trained to {', '.join(f'{n:,}' for n in budgets)} env steps.")
    lines += [
        "",
        "Sample efficiency on RecurrentPPO's schedule (a new goal every trial from the first): "
        f"env steps until the success over the last {summary['window']} trials reaches the "
        "target and stays there (a crossing that stays), per seed; the final moving success "
        "as mean [interval]:",
        "",
        "| follower | "
        + " | ".join(f"env steps to {t} and staying" for t in summary["targets"])
        + " | final success |",
        "|---|" + "---|" * len(summary["targets"]) + "---|",
    ]
    rows = [("RecurrentPPO", rppo["curve"])]
    trained_by = sorted({c[:7] for e in rppo["curve"] for c in e.get("commits", [])})
    rows += [(f"`{n}`", e) for n, e in summary["same_schedule"].items()]
    for label, entries in rows:
        cells = [_steps(entries, t) for t in summary["targets"]]
        final = _ci([e["final_success"] for e in entries])
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {final} |")
    lines.append("")
    lines.append(
        "RecurrentPPO's training: "
        + (
            f"commits {', '.join(trained_by)}."
            if trained_by
            else "no commit recorded (state.json)."
        )
        + f" The Exp1 learners' run: {summary.get('same_schedule_code') or 'no sweep.json'}"
    )
    lines += [
        "",
        "Probe of RecurrentPPO's state: cross-validated accuracy of decoding the Leader's goal "
        "from the actor LSTM's (h, c), and from the current sensor reading, at each time into "
        "the trial, mean [interval] over the policies:",
        "",
        "| time (s) | from the LSTM state | from the current sensors | chance | trials |",
        "|---|---|---|---|---|",
    ]
    probes = rppo["probe"]
    if probes:
        for i, row in enumerate(probes[0]["by_step"]):
            cells = [[p["by_step"][i][key] for p in probes] for key in ("lstm", "sensors")]
            chance = [p["by_step"][i]["chance"] for p in probes]
            n = [p["by_step"][i]["n"] for p in probes]
            lines.append(
                f"| {row['step'] / 10:.1f} | {_ci(cells[0])} | {_ci(cells[1])} | "
                f"{_ci(chance)} | {min(n)}-{max(n)} |"
            )
    return "\n".join(lines)


# -- command line --------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ssrl deeprl-compare", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    text = "decode the Leader's goal from a policy's LSTM state and from its sensors"
    pr = sub.add_parser("probe", help=text, description=text)
    pr.add_argument("--policy", required=True, help="training run folder or policy_<N>.npz")
    pr.add_argument("--out", required=True, help="folder for probe.json")
    pr.add_argument(
        "--blocks",
        type=list_type(str),
        default=["k=1", "k=10"],
        help="the switching blocks whose trials are probed (default k=1,k=10)",
    )
    fields = ("seed", "schedule", "trials_per_phase", "switch_every", "trials_per_k")
    add_options(pr, Exp1Config, (*fields, "task_kwargs"))
    text = "the comparison JSON over training seeds, and its tables"
    c = sub.add_parser("summarize", help=text, description=text)
    c.add_argument("--seeds", type=list_type(int), required=True, help="e.g. 0,1,2")
    for name, what in (
        ("eval", "`ssrl deeprl evaluate` outputs"),
        ("curve", "`ssrl deeprl train` run folders"),
        ("probe", "`probe` outputs"),
    ):
        c.add_argument(f"--{name}", nargs="+", required=True, help=f"{what}, one per seed")
    c.add_argument("--scratch", help="the Exp1 sweep on RecurrentPPO's schedule (seed<N>/)")
    c.add_argument(
        "--scratch-followers",
        type=list_type(str),
        default=["oracle", "ssrl"],
        help="its Followers to compare (default oracle,ssrl)",
    )
    c.add_argument("--sweep", nargs="+", required=True, help="sweep.json files, same trials")
    c.add_argument("--out", required=True, help="e.g. docs/results/deeprl-release.json")
    text = "print the comparison's tables from its JSON"
    t = sub.add_parser("table", help=text, description=text)
    t.add_argument("--summary", required=True, help="the summarize output")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "probe":
        (options,) = options_of(args)
        config = options.build(args, followers=("ssrl",))
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        recorded = record(args.policy, config, args.blocks)
        result = {
            "policy": str(args.policy),
            "env_steps": resolve_policy(args.policy)[1],
            "exp1_config": json.loads(json.dumps(asdict(config))),
            "blocks": list(args.blocks),
            "success": float(np.mean(recorded["success"])),
            "probe": probe(recorded, seed=config.seed),
        }
        atomic_write_json(out / "probe.json", stamp(result, out, paths=("policy",)))
        print(json.dumps(result["probe"]["by_step"], indent=1))
    elif args.command == "summarize":
        summary = compare(
            args.seeds,
            args.eval,
            args.curve,
            args.probe,
            args.scratch,
            args.scratch_followers,
            args.sweep,
        )
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        for entry in summary["sweep"]["files"]:
            entry["file"] = portable_path(entry["file"], out.parent)
        atomic_write_json(out, stamp(summary, out.parent))
        print(table(summary))
    elif args.command == "table":
        print(table(read_json(args.summary)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
