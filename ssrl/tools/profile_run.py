"""A whole Experiment 1 run per control step against its physics, this checkout against another.

    python -m ssrl.tools.profile_run --against ../main              # 11 rounds, 10 trials per phase
    python -m ssrl.tools.profile_run --against ../main --rounds 5 --trials-per-phase 20

Each checkout gets one worker process (its own code on its PYTHONPATH). A round asks each
worker, in alternating order, for one `run_exp1` of the three paper Followers (one process,
no figures) followed by raw `mj_step` for the same number of control steps, so both checkouts
see the same machine load. It prints each side's medians, its ratio to the physics and the
median per-round ratio of their run times. The worker uses only what every checkout of this
project has (`run_exp1`, `Exp1Config`, `ssrl.tools.bench.raw_physics`), so it runs an older
checkout's code unchanged. The `exp1` row of `ssrl bench` is one checkout's side of this.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

_WORKER = r"""
import csv, json, sys, tempfile, time
from ssrl.experiments.exp1 import Exp1Config, run_exp1
try:  # the rooms' layout, installed as ssrl.tasks
    from ssrl.tools.bench import raw_physics
    from ssrl.tasks import truck
except ImportError:  # a checkout from before it
    from ssrl.bench import raw_physics
    from tasks import truck

config = Exp1Config(trials_per_phase=int(sys.argv[1]), checkpoint_every=10**6)
raw, _ = raw_physics(truck.load("push"))


def one():
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        run_exp1(config, d, workers=1, figures=False, quiet=True, fresh=True)
        t1 = time.perf_counter()
        with open(f"{d}/trials.csv") as f:
            n = sum(int(r["steps"]) for r in csv.DictReader(f))
    t2 = time.perf_counter()
    raw(n)
    t3 = time.perf_counter()
    return (t1 - t0) / n * 1e6, (t3 - t2) / n * 1e6


one()  # warm-up
print("ready", flush=True)
for _ in sys.stdin:
    print(json.dumps(one()), flush=True)
"""


def compare(roots: dict[str, str], rounds: int, trials_per_phase: int) -> dict[str, list]:
    """{label: [(run us per step, physics us per step), ...]}, one entry per round."""
    procs = {
        label: subprocess.Popen(
            [sys.executable, "-c", _WORKER, str(trials_per_phase)],
            cwd=root,
            env={**os.environ, "PYTHONPATH": root},
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for label, root in roots.items()
    }
    try:
        for label, p in procs.items():
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError(f"the worker of {label} did not start")
        out: dict[str, list] = {label: [] for label in roots}
        labels = list(roots)
        for i in range(rounds):
            for label in labels if i % 2 == 0 else labels[::-1]:
                procs[label].stdin.write("go\n")
                procs[label].stdin.flush()
                out[label].append(tuple(json.loads(procs[label].stdout.readline())))
        return out
    finally:
        for p in procs.values():
            p.stdin.close()
            p.wait()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", required=True, help="another checkout of this project")
    ap.add_argument("--rounds", type=int, default=11)
    ap.add_argument("--trials-per-phase", type=int, default=10)
    args = ap.parse_args(argv)
    here = str(Path(__file__).resolve().parents[1])
    roots = {"this": here, "other": str(Path(args.against).resolve())}
    res = compare(roots, args.rounds, args.trials_per_phase)
    print("| checkout | run per control step | physics | ratio | median per-round ratio |")
    print("|---|---|---|---|---|")
    for label, rows in res.items():
        run = statistics.median(r[0] for r in rows)
        phys = statistics.median(r[1] for r in rows)
        per_round = statistics.median(r[0] / r[1] for r in rows)
        print(
            f"| {roots[label]} | {run:.1f} us | {phys:.1f} us | {run / phys:.2f} "
            f"| {per_round:.2f} |"
        )
    ratio = statistics.median(a[0] / b[0] for a, b in zip(res["this"], res["other"], strict=True))
    print(f"this / other, run time per control step, median of rounds: {ratio:.3f}")


if __name__ == "__main__":
    main()
