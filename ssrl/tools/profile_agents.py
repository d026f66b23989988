"""What a Follower's decision costs per control step, timed the way an Exp1 trial calls it.

A Follower is driven as `run_trial` drives it in a recorded Experiment 1 trial: `begin_trial`,
then per control step `act` (which also learns from the previous step), `info()` and
`situation_posterior()` (what the run records), and `end_trial`. To time only the agents, each
Follower first plays a few real trials in the truck environment while its observations are
recorded; the timed rounds then replay that stream (the Follower keeps learning from it, as
the bench row of `ssrl bench` does). The Leader's PD law is timed on the same stream.

    python -m ssrl.tools.profile_agents                       # this checkout, us per decision
    python -m ssrl.tools.profile_agents --against ../other  # and another checkout, interleaved

`--against` runs one worker process per checkout and alternates their timed rounds, so both
see the same machine load; each worker records its stream with its own code.

It sits in the tools room beside `ssrl.tools.bench`, whose `followers` row times `replayer`
against raw physics; the environment is imported inside the functions that use it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from ssrl.engine.rollout import run_trial
from ssrl.followers.base import TrialOutcome
from ssrl.followers.registry import FOLLOWERS
from ssrl.leader import PDLeader
from ssrl.options import list_type, positive_int

PAPER_FOLLOWERS = ("ssrl", "single", "oracle")
ALL_FOLLOWERS = ("ssrl", "single", "oracle", "ssrl-cusum", "mmrl")

# The worker of `--against`: it uses only what every checkout of this project has (the
# registry, run_trial, the Leader and the truck task), so it runs an older checkout's code
# unchanged. Protocol: one line naming a Follower (or "leader") in, one line out: the seconds
# per control step of one replay of its stream.
_WORKER = r"""
import json, sys, time
try:  # the rooms' layout, installed as ssrl.tasks
    from ssrl.engine.rollout import run_trial
    from ssrl.tasks import truck
except ImportError:  # a checkout from before it
    from ssrl.experiments.rollout import run_trial
    from tasks import truck
from ssrl.followers.base import TrialOutcome
from ssrl.followers.registry import FOLLOWERS
from ssrl.leader import PDLeader

names = sys.argv[1].split(",")
n_trials, n_steps = int(sys.argv[2]), int(sys.argv[3])
env = truck.load("push", task_kwargs={"random": 0})
leader = PDLeader(env.task.goals)


class Recorder:
    def __init__(self, inner):
        self.inner, self.name, self.listens, self.obs = inner, inner.name, inner.listens, []

    def begin_trial(self, trial):
        self.inner.begin_trial(trial)

    def act(self, obs):
        self.obs.append(obs)
        return self.inner.act(obs)

    def end_trial(self, obs, outcome):
        self.inner.end_trial(obs, outcome)

    def info(self):
        return self.inner.info()

    def situation_posterior(self):
        return self.inner.situation_posterior()


goals = ["up", "upper_right", "right"]
runs = {}
for name in names:
    rec = Recorder(FOLLOWERS[name](env.task.goals, None, 0))
    for i in range(n_trials):
        run_trial(env, leader, rec, goals[i % 3], trial=i, record=True)
    stream = rec.obs[-n_steps:]
    f = rec.inner
    outcome = TrialOutcome(False, len(stream), "time_limit")

    def run(f=f, stream=stream, outcome=outcome):
        f.begin_trial(0)
        for o in stream:
            f.act(o)
            f.info()
            f.situation_posterior()
        f.end_trial(stream[-1], outcome)

    run()
    runs[name] = (run, len(stream))
goal = goals[0]
stream = rec.obs[-n_steps:]


def run_leader():
    leader.reset()
    for o in stream:
        leader.act(o.position, o.heading, goal)


runs["leader"] = (run_leader, len(stream))
print("ready", flush=True)
for line in sys.stdin:
    run, n = runs[line.strip()]
    t0 = time.perf_counter()
    run()
    print(json.dumps((time.perf_counter() - t0) / n), flush=True)
"""


class _Worker:
    """One `_WORKER` process on a checkout's code."""

    def __init__(self, root: Path, names: Sequence[str], n_trials: int, n_steps: int) -> None:
        env = dict(os.environ, PYTHONPATH=str(root))
        self.root = root
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _WORKER, ",".join(names), str(n_trials), str(n_steps)],
            cwd=root,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        if self.proc.stdout.readline().strip() != "ready":
            self.close()
            raise RuntimeError(f"the profiling worker on {root} failed to start")

    def time(self, name: str) -> float:
        """Seconds per control step of one replay of `name`'s stream."""
        self.proc.stdin.write(name + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the profiling worker on {self.root} died")
        return float(json.loads(line))

    def close(self) -> None:
        if self.proc.stdin:
            self.proc.stdin.close()
        self.proc.wait(timeout=60)


def decision_costs(
    roots: Sequence[str | os.PathLike],
    names: Sequence[str] = ALL_FOLLOWERS,
    rounds: int = 9,
    n_trials: int = 9,
    n_steps: int = 480,
) -> list[dict[str, float]]:
    """Median seconds per control step of each Follower's decision (and of the Leader, key
    "leader"), one dict per checkout in `roots`. Interleaved finely: each round times every
    Follower on every checkout in turn, so a change of machine load hits both alike."""
    workers = []
    keys = [*names, "leader"]
    try:
        for root in roots:
            workers.append(_Worker(Path(root).resolve(), names, n_trials, n_steps))
        samples: list[dict[str, list[float]]] = [{k: [] for k in keys} for _ in workers]
        for _ in range(rounds):
            for key in keys:
                for w, s in zip(workers, samples, strict=True):
                    s[key].append(w.time(key))
        return [{k: statistics.median(v) for k, v in s.items()} for s in samples]
    finally:
        for w in workers:
            w.close()


def replayer(name: str, n_trials: int, n_steps: int) -> tuple[Callable[[], None], int, object]:
    """A Follower `name` after `n_trials` real trials, and a function that replays its last
    `n_steps` observations through it as one trial; also the environment."""
    from ssrl.tasks import truck

    env = truck.load("push", task_kwargs={"random": 0})
    leader = PDLeader(env.task.goals)
    follower = FOLLOWERS[name](env.task.goals, None, 0)
    stream = []
    act = follower.act

    def recording_act(obs):
        stream.append(obs)
        return act(obs)

    follower.act = recording_act  # the instance attribute shadows the method while recording
    goals = ["up", "upper_right", "right"]
    for i in range(n_trials):
        run_trial(env, leader, follower, goals[i % 3], trial=i, record=True)
    del follower.act
    stream = stream[-n_steps:]
    outcome = TrialOutcome(False, len(stream), "time_limit")

    def run() -> None:
        follower.begin_trial(0)
        for o in stream:
            follower.act(o)
            follower.info()
            follower.situation_posterior()
        follower.end_trial(stream[-1], outcome)
        leader.reset()
        for o in stream:
            leader.act(o.position, o.heading, "up")

    return run, len(stream), env


def main(argv: Sequence[str] | None = None) -> None:

    parser = argparse.ArgumentParser(
        prog="python -m ssrl.tools.profile_agents", description=__doc__
    )
    parser.add_argument("--against", help="another checkout to time side by side with this one")
    parser.add_argument(
        "--followers",
        type=list_type(str),
        default=ALL_FOLLOWERS,
        help=f"comma list (default {','.join(ALL_FOLLOWERS)})",
    )
    parser.add_argument("--rounds", type=positive_int, default=9, help="rounds (default 9)")
    args = parser.parse_args(argv)
    here = Path(__file__).resolve().parents[1]
    roots = [here] + ([Path(args.against)] if args.against else [])
    names = list(args.followers)
    costs = decision_costs(roots, names, args.rounds)
    keys = [*names, "leader"]
    header = "| checkout | " + " | ".join(keys) + " | mean of ssrl, single, oracle |"
    print(header)
    print("|---" * (len(keys) + 2) + "|")
    for root, c in zip(roots, costs, strict=True):
        paper = [c[k] for k in PAPER_FOLLOWERS if k in c]
        mean = f"{statistics.fmean(paper) * 1e6:.1f}" if paper else "-"
        cells = " | ".join(f"{c[k] * 1e6:.1f}" for k in keys)
        print(f"| {root} | {cells} | {mean} |")
    if len(costs) == 2:
        cells = " | ".join(f"{costs[1][k] / costs[0][k]:.2f}x" for k in keys)
        print(f"| speed-up (other / this) | {cells} | |")
    print("us per control step, medians of interleaved rounds")


if __name__ == "__main__":
    main()
