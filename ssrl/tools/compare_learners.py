"""Are this checkout's learners statistically the same as another's? Before/after, two ways.

    python -m ssrl.tools.compare_learners --against ../before                # both parts
    python -m ssrl.tools.compare_learners --against ../before --seeds 0-4 --trials-per-phase 20

1. Fixed inputs: each checkout's recognizer, Q-table and Boltzmann selection are driven on
   the same synthetic stream (`_WORKER`), and every number they produce (prediction errors,
   averaged errors, posteriors, learned weights and inverse Gram matrices, Q values,
   action probabilities) is compared: the largest difference relative to the largest entry
   must stay below `TOLERANCE`; the discrete outcomes (the recognizer's case and selection,
   every sampled action) are counted as equal or not.
2. A small Experiment 1 (ssrl, single, oracle; one process) for a few seeds in each
   checkout: per Follower, the success rate of each seed's run, its mean over seeds with the
   95 % t-interval in both checkouts, and the paired differences' t-interval; the check is
   that this checkout's mean lies inside the other's interval and the paired interval holds 0.
   It also counts the trials whose rows (steps, outcome, return, final position) are equal.

The workers use only what every checkout of this project has (the learners' public classes,
`Exp1Config`, `run_exp1`, its trials.csv), so the other checkout can be any older commit.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
from pathlib import Path

from ssrl.config import parse_list

TOLERANCE = 1e-9  # relative to the largest entry: regrouped float arithmetic, rounding only
FOLLOWERS = ("ssrl", "single", "oracle")
T95 = {  # two-sided 95 % quantiles of Student's t, by degrees of freedom
    1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262,
    10: 2.228, 11: 2.201, 12: 2.179, 13: 2.160, 14: 2.145, 15: 2.131, 19: 2.093, 29: 2.045,
}  # fmt: skip

# Prints one JSON object: the numbers and discrete outcomes of the learners on a fixed stream.
_WORKER = r"""
import json
import numpy as np
from ssrl.learners import QTable, RecognizerConfig, SituationRecognizer

rng = np.random.default_rng(2026)
truths = rng.normal(0.0, 1.0, size=(4, 7, 1))
cfg = RecognizerConfig(sigma=0.1, delta_l=0.02, delta_u=0.2, decay=0.05, max_predictors=3,
                       promote_steps=20, ridge=0.01)
rec = SituationRecognizer(cfg, 7, 1)
out = {"errors": [], "avg": [], "posterior": [], "cases": []}
for t in range(3000):
    phi = rng.normal(0.0, 1.0, size=7)
    phi[-1] = 1.0
    y = truths[(t // 150) % 4].T @ phi + rng.normal(0.0, 0.05, size=1)
    r = rec.step(phi, y)
    out["errors"] += np.asarray(r.errors).tolist()
    out["avg"] += np.asarray(r.avg_errors).tolist()
    out["posterior"] += np.asarray(r.posterior).tolist()
    out["cases"].append([r.case, r.selected])
out["weights"] = [np.asarray(p.weights).ravel().tolist() for p in rec.predictors]
out["inverse_gram"] = [np.asarray(p.inverse_gram).ravel().tolist() for p in rec.predictors]
q = QTable(80, 10, lr=0.1, gamma=0.95, init=0.5)
draws, probs = np.random.default_rng(7), []
actions = []
for _ in range(5000):
    s, a, s2 = (int(v) for v in rng.integers(0, [80, 10, 80]))
    q.update(s, a, float(rng.normal()), s2, bool(rng.random() < 0.1))
    beta = float(rng.uniform(0, 8))
    probs += q.probabilities(s, beta).tolist()
    actions.append(q.boltzmann(s, beta, draws))
out["q"] = np.asarray(q.values).ravel().tolist()
out["probabilities"] = probs
out["actions"] = actions
print(json.dumps(out))
"""

# Runs a small Experiment 1 per seed; prints {seed: {follower: [trial rows]}} as JSON.
_EXP1 = r"""
import csv, json, sys, tempfile
from ssrl.experiments.exp1 import Exp1Config, run_exp1

seeds, tpp = [int(s) for s in sys.argv[1].split(",")], int(sys.argv[2])
keep = ("trial", "leader_goal", "follower_goal", "success", "steps", "return", "status",
        "final_x", "final_y")
result = {}
for seed in seeds:
    config = Exp1Config(seed=seed, trials_per_phase=tpp, checkpoint_every=10**6,
                        followers=("ssrl", "single", "oracle"))
    with tempfile.TemporaryDirectory() as d:
        run_exp1(config, d, workers=1, figures=False, quiet=True, fresh=True)
        with open(f"{d}/trials.csv") as f:
            rows = list(csv.DictReader(f))
    by = {}
    for r in rows:
        by.setdefault(r["follower"], []).append({k: r[k] for k in keep})
    result[seed] = by
print(json.dumps(result))
"""


def _run(code: str, root: str, *args: str) -> dict:
    env = {**os.environ, "PYTHONPATH": root}
    done = subprocess.run(
        [sys.executable, "-c", code, *args],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        raise RuntimeError(f"the worker on {root} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def fixed_inputs(here: str, other: str) -> list[str]:
    """Part 1's table rows; raises AssertionError where a difference exceeds TOLERANCE."""
    a, b = _run(_WORKER, here), _run(_WORKER, other)
    lines = ["| quantity | entries | largest difference / largest entry | within 1e-9 |"]
    lines.append("|---|---|---|---|")
    failed = []
    for key in ("errors", "avg", "posterior", "weights", "inverse_gram", "q", "probabilities"):
        x, y = _flat(a[key]), _flat(b[key])
        if len(x) != len(y):
            failed.append(f"{key}: {len(x)} against {len(y)} entries")
            lines.append(f"| {key} | {len(x)} vs {len(y)} | - | no |")
            continue
        scale = max((abs(v) for v in y), default=0.0) or 1.0
        diff = max((abs(p - q) for p, q in zip(x, y, strict=True)), default=0.0) / scale
        ok = diff <= TOLERANCE
        if not ok:
            failed.append(f"{key}: {diff:.2e}")
        lines.append(f"| {key} | {len(x)} | {diff:.1e} | {'yes' if ok else 'no'} |")
    for key in ("cases", "actions"):
        same = sum(p == q for p, q in zip(a[key], b[key], strict=True))
        lines.append(f"| {key} (discrete) | {len(a[key])} | equal: {same} of {len(b[key])} | |")
    if failed:
        raise AssertionError("learners differ beyond rounding: " + "; ".join(failed))
    return lines


def _flat(values) -> list[float]:
    out: list[float] = []
    for v in values:
        out += _flat(v) if isinstance(v, list) else [float(v)]
    return out


def _interval(xs: list[float]) -> tuple[float, float]:
    """Mean and half-width of the 95 % t-interval."""
    n = len(xs)
    mean = statistics.fmean(xs)
    if n < 2:
        return mean, math.inf
    dof = n - 1
    t = T95.get(dof) or T95[max(k for k in T95 if k <= dof)]
    return mean, t * statistics.stdev(xs) / math.sqrt(n)


def small_exp1(here: str, other: str, seeds: list[int], tpp: int) -> tuple[list[str], bool]:
    """Part 2's table rows and whether every check passed."""
    arg = ",".join(map(str, seeds))
    a, b = _run(_EXP1, here, arg, str(tpp)), _run(_EXP1, other, arg, str(tpp))
    lines = [
        "| follower | success, this (mean ± 95 % t) | success, other | paired difference "
        "| this mean inside other's interval | difference interval holds 0 | trials equal |",
        "|---|---|---|---|---|---|---|",
    ]
    all_ok = True
    for name in FOLLOWERS:
        sa = [statistics.fmean(int(r["success"]) for r in a[str(s)][name]) for s in seeds]
        sb = [statistics.fmean(int(r["success"]) for r in b[str(s)][name]) for s in seeds]
        ma, ha = _interval(sa)
        mb, hb = _interval(sb)
        md, hd = _interval([x - y for x, y in zip(sa, sb, strict=True)])
        inside = abs(ma - mb) <= hb
        zero = abs(md) <= hd
        all_ok &= inside and zero
        same = n_pairs = 0
        for s in seeds:
            rows_a, rows_b = a[str(s)][name], b[str(s)][name]
            same += sum(r == q for r, q in zip(rows_a, rows_b, strict=True))
            n_pairs += len(rows_b)
        lines.append(
            f"| {name} | {ma:.3f} ± {ha:.3f} | {mb:.3f} ± {hb:.3f} | {md:+.3f} ± {hd:.3f} "
            f"| {'yes' if inside else 'no'} | {'yes' if zero else 'no'} | {same} of {n_pairs} |"
        )
    return lines, all_ok


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", required=True, help="a checkout of the code before")
    ap.add_argument("--seeds", default="0-4", help="seeds of the small Exp1, e.g. 0-4 or 0,3")
    ap.add_argument("--trials-per-phase", type=int, default=20)
    ap.add_argument("--skip-exp1", action="store_true", help="part 1 only")
    args = ap.parse_args(argv)
    here = str(Path(__file__).resolve().parents[2])
    other = str(Path(args.against).resolve())
    print("Fixed inputs (this checkout against the other):")
    print("\n".join(fixed_inputs(here, other)))
    if args.skip_exp1:
        return
    seeds = list(parse_list(args.seeds, int, ranges=True))
    lines, ok = small_exp1(here, other, seeds, args.trials_per_phase)
    print(
        f"\nExperiment 1, {args.trials_per_phase} trials per phase, seeds {args.seeds}: success "
        "rate per seed's run"
    )
    print("\n".join(lines))
    if not ok:
        raise SystemExit("the small Experiment 1 differs beyond its t-intervals")


if __name__ == "__main__":
    main()
