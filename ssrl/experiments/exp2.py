"""Experiment 2 (paper section 5.3): the Leader plans a path through checkpoints past two cliffs.

The Leader learns, by tabular Q-learning over checkpoints (`ssrl.planner`), which of the three
Exp1 moves to take at each checkpoint; its PD controller then drives toward the chosen sub-goal.
The Follower is one trained in Experiment 1 and keeps learning; it is never told the Leader's
choice (except `oracle`, through the explicit channel).

`run_exp2(config, out)` runs every Follower with its own Leader (same seed, same start noise per
episode: common random numbers), one process per Follower, and writes a run folder:

  config.json            the Exp2Config that produced the run
  trials.csv             one row per (follower, episode)
  summary.json           per follower: success, learning curve, detection delay, false switches
  steps_<follower>.npz   per control step: cart path, situation, selected goal, Leader's move
  follower_<follower>.npz, planner_<follower>.npz   the Follower and the Leader at the end
  trajectories.png       cart paths over the lattice and the cliffs per Follower (Figs. 16-17)
  success.png            success over the Leader's learning episodes, all Followers (Fig. 18)

Segments. Each sub-goal is one Follower trial: the runner calls `begin_trial` when the Leader
picks a sub-goal (episode start or a checkpoint reached, the cart still moving) and `end_trial`
when the sub-goal is reached or the episode ends, so the Follower's eq. 11 credit and its
trial-relative predictor features refer to one sub-goal, as in Exp1. The Follower works in the
frame of the checkpoint it starts the segment at (the nearest lattice node: it knows where the
checkpoints are, never which move the Leader picked), so its three Exp1 goals are that
checkpoint + U, UR and R.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import time
import zlib
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ssrl import __version__
from ssrl.config import ConfigError, FollowerConfig, check_range, from_dict, to_dict
from ssrl.experiments.exp1 import trial_seed
from ssrl.experiments.metrics import delay_stats, detection_delays, situation_map
from ssrl.experiments.rollout import follower_observation
from ssrl.followers.base import FollowerObservation, TrialOutcome
from ssrl.followers.cusum import CusumConfig, CusumSSRLFollower
from ssrl.followers.mmrl import MMRLConfig, MMRLFollower
from ssrl.followers.modular import FOLLOWERS, FORMAT_VERSION
from ssrl.leader import PDLeader
from ssrl.planner import PlannerConfig, QPlanner
from ssrl.storage import atomic_savez, atomic_write_json, atomic_write_text, load_npz, read_json

ALL_FOLLOWERS = ("single", "ssrl", "ssrl-cusum", "mmrl", "oracle")
BASE_FILE = {  # the Exp1 file each Exp2 Follower starts from
    "single": "single",
    "ssrl": "ssrl",
    "oracle": "oracle",
    "ssrl-cusum": "ssrl",
    "mmrl": "ssrl",
}
MOVE_LETTERS = ("U", "UR", "R")
TRIAL_COLUMNS = (
    "follower",
    "episode",
    "success",
    "status",
    "steps",
    "moves",
    "nodes",
    "final_x",
    "final_y",
    "epsilon",
)


@dataclass(frozen=True)
class Exp2Config:
    """Experiment 2. `from_dir`: an Exp1 run folder holding follower_<name>.npz; None trains
    the Followers first with an Exp1 of `exp1_trials_per_phase` trials per goal."""

    seed: int = 0
    episodes: int = 300
    followers: tuple[str, ...] = ALL_FOLLOWERS
    from_dir: str | None = None
    exp1_trials_per_phase: int = 500
    segment_time_limit: float = 20.0
    block: int = 50  # episodes per point of the learning curve
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    cusum: CusumConfig = field(default_factory=CusumConfig)
    mmrl: MMRLConfig = field(default_factory=MMRLConfig)

    def __post_init__(self) -> None:
        o = type(self).__name__
        check_range(o, "seed", self.seed, 0, 2**32 - 1, integer=True)
        check_range(o, "episodes", self.episodes, 1, None, integer=True)
        check_range(o, "exp1_trials_per_phase", self.exp1_trials_per_phase, 1, None, integer=True)
        check_range(o, "segment_time_limit", self.segment_time_limit, 0, None, low_open=True)
        check_range(o, "block", self.block, 1, None, integer=True)
        object.__setattr__(self, "followers", tuple(self.followers))
        if not self.followers:
            raise ConfigError(f"{o}.followers is empty")
        for name in self.followers:
            if name not in ALL_FOLLOWERS:
                raise ConfigError(f"{o}.followers: unknown {name!r}; choose from {ALL_FOLLOWERS}")
        if len(set(self.followers)) != len(self.followers):
            raise ConfigError(f"{o}.followers lists a follower twice")


# -- Followers --------------------------------------------------------------------------------


def make_exp2_follower(kind: str, goals, config: FollowerConfig, seed=0):
    """Any Exp2 Follower by kind, untrained."""
    if kind == "ssrl-cusum":
        return CusumSSRLFollower(goals, config, seed)
    if kind == "mmrl":
        return MMRLFollower(goals, config, seed)
    if kind in FOLLOWERS:
        return FOLLOWERS[kind](goals, config, seed)
    raise ValueError(f"unknown follower kind {kind!r}")


def load_exp2_follower(path):
    """Reads any Follower written with `state_dict()` (ours, ssrl-cusum and mmrl included)."""
    d = load_npz(path)
    try:
        meta = json.loads(str(d["meta"]))
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{path}: follower format version {meta.get('format_version')!r}")
        config = from_dict(FollowerConfig, meta["config"])
        follower = make_exp2_follower(meta["kind"], meta["goals"], config)
        follower.load_state_dict(d)
    except (KeyError, TypeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a saved Follower ({type(e).__name__}: {e})") from None
    return follower


def follower_from_exp1(name: str, exp1_dir: str | os.PathLike, config: Exp2Config):
    """The Exp2 Follower `name`, built from an Exp1 run's trained Followers.

    ssrl-cusum and mmrl start from the trained ssrl (its predictors, Q-tables and switching
    network), so they differ from it only in how situations are recognised.
    """
    path = Path(exp1_dir) / f"follower_{BASE_FILE[name]}.npz"
    base = load_exp2_follower(path)
    if name == "ssrl-cusum":
        follower = CusumSSRLFollower.from_ssrl(base, config.cusum)
    elif name == "mmrl":
        follower = MMRLFollower.from_ssrl(base, config.mmrl)
    else:
        follower = base
    # Exp2's seed, not the saved stream: seeds must differ in the Follower's exploration too.
    follower.rng = np.random.default_rng(
        np.random.SeedSequence([config.seed, zlib.crc32(f"exp2:{name}".encode())])
    )
    return follower


class LatticeFollower:
    """Puts a Follower in the frame of the checkpoint each segment starts at.

    Exp1 Followers know goals at (0, 7), (4.95, 4.95) and (7, 0) from their start; shifting the
    cart's position by the segment's checkpoint makes those the checkpoint + U, UR, R.
    """

    def __init__(self, inner, nodes: Sequence[Sequence[float]]) -> None:
        self.inner = inner
        self.name = inner.name
        self.listens = bool(getattr(inner, "listens", False))
        self.nodes = np.asarray(nodes, dtype=np.float64)
        self._offset: np.ndarray | None = None

    def _shift(self, obs: FollowerObservation) -> FollowerObservation:
        if self._offset is None:
            d = np.hypot(*(self.nodes - obs.position).T)
            self._offset = self.nodes[int(np.argmin(d))].copy()
        return FollowerObservation(
            obs.position - self._offset, obs.heading, obs.yaw_rate, obs.step, obs.message
        )

    def begin_trial(self, trial: int) -> None:
        self._offset = None
        self.inner.begin_trial(trial)

    def act(self, obs: FollowerObservation) -> tuple[float, float]:
        return self.inner.act(self._shift(obs))

    def end_trial(self, obs: FollowerObservation, outcome: TrialOutcome) -> None:
        self.inner.end_trial(self._shift(obs), outcome)

    def info(self):
        return self.inner.info()


# -- one episode ------------------------------------------------------------------------------


@dataclass
class EpisodeRecord:
    success: bool
    status: str
    nodes: list[int]
    moves: list[int]
    path: np.ndarray  # (steps + 1, 2)
    situation: np.ndarray  # (steps,)
    goal: np.ndarray  # (steps,) the Follower's selected goal (index into MOVES)
    situation_goal: np.ndarray  # (steps,) the switching network's greedy goal of the situation
    leader_move: np.ndarray  # (steps,)
    segment: np.ndarray  # (steps,) segment number inside the episode


def run_episode(
    env, leader: PDLeader, follower: LatticeFollower, planner: QPlanner
) -> EpisodeRecord:
    """One episode: the Leader picks sub-goals until the final goal, a cliff or a failure."""
    from tasks.checkpoints import MOVE_NAMES

    task = env.task
    lattice = task.lattice
    goal_index = {g: i for i, g in enumerate(MOVE_NAMES)}
    timestep = env.reset()
    node = 0
    move = planner.choose(node)
    target = lattice.successors[node][move]
    task.set_subgoal(target)
    leader.reset()
    follower.begin_trial(0)
    nodes, moves = [node], [move]
    path = [np.array(timestep.observation["position"])]
    sit, goal, sgoal, lmove, seg = [], [], [], [], []
    network = getattr(getattr(follower, "inner", follower), "switching", None)
    step = 0
    status = None
    while True:
        message = MOVE_NAMES[move] if follower.listens else None
        obs = follower_observation(timestep, step, message)
        if timestep.last():
            break
        theta_f, omega_f = follower.act(obs)
        info = follower.info()
        j = int(info.get("situation", -1))
        sit.append(j)
        sgoal.append(
            network.greedy(j) if network is not None and 0 <= j < network.n_situations else -1
        )
        goal.append(goal_index.get(info.get("goal"), -1))
        lmove.append(move)
        seg.append(len(moves) - 1)
        theta_l, omega_l = leader.act(obs.position, obs.heading, str(target))
        timestep = env.step(np.array([theta_l, omega_l, theta_f, omega_f]))
        step += 1
        path.append(np.array(timestep.observation["position"]))
        if task.reached is not None and not timestep.last():
            # A checkpoint: the Follower's trial ends, the Leader picks the next sub-goal.
            obs = follower_observation(timestep, step, message)
            follower.end_trial(obs, TrialOutcome(True, step, "checkpoint"))
            node = target
            nodes.append(node)
            if not lattice.legal(node):
                planner.update(nodes[-2], move, "fail")
                status = "dead_end"
                break
            planner.update(nodes[-2], move, "checkpoint", node)
            move = planner.choose(node)
            target = lattice.successors[node][move]
            moves.append(move)
            task.set_subgoal(target)
            leader.reset()
            follower.begin_trial(0)
            step = 0
    if status is None:
        status = task.status if task.status != "running" else "time_limit"
        if status == "final_reached":
            nodes.append(target)
        outcome = {"final_reached": "final", "cliff": "cliff"}.get(status, "fail")
        planner.update(node, move, outcome)
        follower.end_trial(obs, TrialOutcome(status == "final_reached", step, status))
    planner.end_episode()
    return EpisodeRecord(
        success=status == "final_reached",
        status=status,
        nodes=nodes,
        moves=moves,
        path=np.array(path, dtype=np.float32),
        situation=np.array(sit, dtype=np.int16),
        goal=np.array(goal, dtype=np.int8),
        situation_goal=np.array(sgoal, dtype=np.int8),
        leader_move=np.array(lmove, dtype=np.int8),
        segment=np.array(seg, dtype=np.int8),
    )


def make_env(config: Exp2Config):
    from tasks import checkpoints

    return checkpoints.load(
        task_kwargs={"random": 0, "segment_time_limit": config.segment_time_limit}
    )


def planner_seed(seed: int) -> np.random.SeedSequence:
    # The same for every Follower: their Leaders explore alike until their experiences differ.
    return np.random.SeedSequence([seed, zlib.crc32(b"planner")])


def run_follower(
    config: Exp2Config, name: str, exp1_dir: str | os.PathLike, run_dir: str | os.PathLike
) -> None:
    """Runs all episodes with one Follower and writes its trials, steps and end state."""
    run_dir = Path(run_dir)
    env = make_env(config)
    lattice = env.task.lattice
    inner = follower_from_exp1(name, exp1_dir, config)
    follower = LatticeFollower(inner, lattice.nodes)
    leader = PDLeader(
        {str(i): xy for i, xy in enumerate(lattice.nodes)}, control_timestep=env.control_timestep()
    )
    planner = QPlanner(lattice.successors, lattice.final, config.planner, planner_seed(config.seed))
    rows = []
    keys = ("path", "situation", "goal", "situation_goal", "leader_move", "segment")
    steps: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    for ep in range(config.episodes):
        env.task.random.seed(trial_seed(config.seed, ep))
        epsilon = planner.epsilon
        rec = run_episode(env, leader, follower, planner)
        rows.append(
            {
                "follower": name,
                "episode": ep,
                "success": int(rec.success),
                "status": rec.status,
                "steps": len(rec.situation),
                "moves": "-".join(MOVE_LETTERS[m] for m in rec.moves),
                "nodes": "-".join(str(n) for n in rec.nodes),
                "final_x": float(rec.path[-1, 0]),
                "final_y": float(rec.path[-1, 1]),
                "epsilon": round(epsilon, 6),
            }
        )
        for k in keys:
            steps[k].append(getattr(rec, k))
    n = np.array([len(s) for s in steps["situation"]], np.int64)
    arrays = {
        "step_offsets": np.concatenate([[0], np.cumsum(n)]),
        "path_offsets": np.concatenate([[0], np.cumsum(n + 1)]),
    }
    arrays.update({k: np.concatenate(v) for k, v in steps.items()})
    label = name
    atomic_savez(run_dir / f"steps_{label}.npz", arrays)
    atomic_savez(run_dir / f"follower_{label}.npz", inner.state_dict())
    atomic_savez(run_dir / f"planner_{label}.npz", planner.state_dict())
    atomic_write_text(run_dir / f"trials_{label}.csv", _rows_csv(rows))


def _rows_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=TRIAL_COLUMNS, lineterminator="\n")
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


def read_trials(path: Path) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row = dict(r)
            row["episode"], row["success"], row["steps"] = (
                int(r["episode"]),
                int(r["success"]),
                int(r["steps"]),
            )
            out.setdefault(r["follower"], []).append(row)
    return out


# -- metrics ----------------------------------------------------------------------------------


def switch_metrics(steps: Mapping[str, np.ndarray], recognizes: bool) -> dict:
    """Detection delay and false switches of one Follower.

    A switch is a segment start where the Leader's move differs from the previous segment's.
    The Follower's belief is the goal its selected situation stands for: the switching
    network's greedy goal of that situation at that step (for a Follower without a
    recognizer, its selected goal). The delay is the control steps from the switch to the
    first step whose belief is the new move, inf if the segment ends first; median and p90 by
    `metrics.delay_stats` (None where that order statistic is an undetected switch). The
    `majority_` variants map each situation to the move under which it was selected most
    often instead (`metrics.situation_map`, as in Exp1); the `goal_` variants use the
    Follower's selected internal goal, which is what it acts on. A false switch is a change of the
    selected situation (selected goal) inside an episode that is not a detection (the first
    step with the right belief after a switch); the rate is per 100 control steps.
    """
    so = steps["step_offsets"]
    move = steps["leader_move"].astype(np.int64)
    seg = steps["segment"].astype(np.int64)
    chosen = (steps["situation"] if recognizes else steps["goal"]).astype(np.int64)
    belief = (steps["situation_goal"] if recognizes else steps["goal"]).astype(np.int64)
    n = len(move)
    episode = np.repeat(np.arange(len(so) - 1), np.diff(so))
    identity = {g: g for g in range(3)}
    majority = situation_map(chosen, move, chosen >= 0) if recognizes else identity
    seg_start = np.ones(n, bool)
    seg_start[1:] = (seg[1:] != seg[:-1]) | (episode[1:] != episode[:-1])
    starts = np.flatnonzero(seg_start)
    ends = np.append(starts[1:], n)
    selected = steps["goal"].astype(np.int64)
    delays, majority_delays, goal_delays, detections = [], [], [], 0
    for a, b in zip(starts, ends, strict=True):
        if seg[a] == 0 or move[a] == move[a - 1]:
            continue
        d = detection_delays(belief[a:b], move[a:b], episode[a:b], [0], identity)[0]
        delays.append(d)
        majority_delays.append(
            detection_delays(chosen[a:b], move[a:b], episode[a:b], [0], majority)[0]
        )
        goal_delays.append(
            detection_delays(selected[a:b], move[a:b], episode[a:b], [0], identity)[0]
        )
        if math.isfinite(d) and d > 0:
            detections += 1
    changed = np.zeros(n, bool)
    changed[1:] = (chosen[1:] != chosen[:-1]) & (episode[1:] == episode[:-1])
    false_changes = max(0, int(changed.sum()) - detections)
    stats, mstats, gstats = (delay_stats(x) for x in (delays, majority_delays, goal_delays))
    return {
        "detection_delay_median": stats["median"],
        "detection_delay_p90": stats["p90"],
        "n_switches": stats["n_switches"],
        "undetected_switches": stats["undetected"],
        "majority_delay_median": mstats["median"],
        "majority_delay_p90": mstats["p90"],
        "goal_delay_median": gstats["median"],
        "goal_delay_p90": gstats["p90"],
        "false_switch_rate": 100.0 * false_changes / max(n, 1),
        "situation_map": {MOVE_LETTERS[g]: int(s) for g, s in sorted(majority.items())},
    }


def summarize_exp2(
    config: Exp2Config, rows: Mapping[str, list[dict]], steps: Mapping[str, dict]
) -> dict:
    out = {
        "experiment": "exp2",
        "seed": config.seed,
        "episodes": config.episodes,
        "from_dir": config.from_dir,
        "detection_delay_definition": switch_metrics.__doc__.split("\n\n", 1)[1].strip(),
        "followers": {},
    }
    for name in config.followers:
        r = rows[name]
        succ = np.array([x["success"] for x in r], dtype=np.float64)
        blocks = [
            float(succ[i : i + config.block].mean()) for i in range(0, len(succ), config.block)
        ]
        statuses: dict[str, int] = {}
        for x in r:
            statuses[x["status"]] = statuses.get(x["status"], 0) + 1
        last = r[-min(100, len(r)) :]
        paths: dict[str, int] = {}
        for x in last:
            paths[x["moves"]] = paths.get(x["moves"], 0) + 1
        recognizes = name in ("ssrl", "ssrl-cusum", "mmrl")
        f = {
            "success_rate": float(succ.mean()),
            "success_last100": float(succ[-100:].mean()),
            "learning_curve": blocks,
            "status_counts": statuses,
            "paths_last100": dict(sorted(paths.items(), key=lambda kv: -kv[1])),
            "belief": "situation" if recognizes else "selected goal",
        }
        f.update(switch_metrics(steps[name], recognizes))
        out["followers"][name] = f
    return out


# -- figures ----------------------------------------------------------------------------------


def _draw_arena(ax) -> None:
    import matplotlib.patches as mpatches

    from tasks import checkpoints as cp

    lattice = cp.build_lattice()
    for x0, x1, y0, y1 in cp.PITS.values():
        ax.add_patch(mpatches.Rectangle((x0, y0), x1 - x0, y1 - y0, fc="darkred", alpha=0.7))
    for k, (x, y) in enumerate(lattice.nodes):
        final = k == lattice.final
        ax.add_patch(
            mpatches.Circle(
                (x, y), cp.GOAL_RADIUS, fill=final, fc="tab:orange", ec="0.4", alpha=0.5
            )
        )
    (ax0, ax1), (ay0, ay1) = cp.ARENA
    ax.set_xlim(ax0, ax1)
    ax.set_ylim(ay0, ay1)
    ax.set_aspect("equal")


def exp2_figures(run_dir: Path, config: Exp2Config, rows, steps, summary, last: int = 200) -> None:
    from ssrl.experiments.figures import _plt

    plt = _plt()
    from matplotlib.collections import LineCollection

    names = list(config.followers)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.6), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        st, r = steps[name], rows[name][-last:]
        po = st["path_offsets"]
        ok = [st["path"][po[x["episode"]] : po[x["episode"] + 1]] for x in r if x["success"]]
        bad = [st["path"][po[x["episode"]] : po[x["episode"] + 1]] for x in r if not x["success"]]
        _draw_arena(ax)
        ax.add_collection(LineCollection(bad, colors="0.45", linewidths=0.4, alpha=0.5))
        ax.add_collection(LineCollection(ok, colors="tab:red", linewidths=0.4, alpha=0.5))
        rate = np.mean([x["success"] for x in r])
        ax.set_title(f"{name}: last {len(r)} episodes, {rate:.0%} reach F", fontsize=8)
    fig.tight_layout()
    fig.savefig(run_dir / "trajectories.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for name in names:
        curve = summary["followers"][name]["learning_curve"]
        x = (np.arange(len(curve)) + 1) * config.block
        ax.plot(x, curve, marker="o", ms=3, label=name)
    ax.set_xlabel("Leader's learning episode")
    ax.set_ylabel(f"success per {config.block} episodes")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(run_dir / "success.png", dpi=120)
    plt.close(fig)


# -- the whole experiment ---------------------------------------------------------------------


def prepare_run_dir(run_dir: Path, config_json: dict, fresh: bool) -> bool:
    """Creates or reopens a run folder; True if it already holds this config's finished run."""
    run_dir.mkdir(parents=True, exist_ok=True)
    existing = run_dir / "config.json"
    config_json = json.loads(json.dumps(config_json))
    if fresh:
        for p in run_dir.iterdir():
            if p.is_file() and p.suffix in {".npz", ".csv", ".json", ".png"}:
                p.unlink()
    elif existing.exists():
        old = read_json(existing)
        if old.get("config") != config_json:
            raise ValueError(
                f"{run_dir} holds a run with a different config; use --fresh or another --out"
            )
    atomic_write_json(
        existing, {"experiment": "exp2", "ssrl_version": __version__, "config": config_json}
    )
    return False


def _worker(args) -> str:
    config_dict, name, exp1_dir, run_dir = args
    run_follower(from_dict(Exp2Config, config_dict), name, exp1_dir, run_dir)
    return name


def train_exp1(config: Exp2Config, run_dir: Path, workers: int | None) -> Path:
    """A (smaller) Experiment 1 for the Followers when no trained ones are given."""
    from ssrl.experiments.exp1 import Exp1Config, run_exp1

    base = tuple(dict.fromkeys(BASE_FILE[n] for n in config.followers))
    exp1_dir = run_dir / "exp1"
    cfg = Exp1Config(
        trials_per_phase=config.exp1_trials_per_phase, seed=config.seed, followers=base
    )
    run_exp1(cfg, exp1_dir, workers=workers, figures=False, quiet=True)
    return exp1_dir


def run_exp2(
    config: Exp2Config, out: str | os.PathLike, workers: int | None = None, fresh: bool = False
) -> dict:
    """Runs Experiment 2 into `out` and returns the summary. Followers already run (their
    trials_<name>.csv exists) are kept, so an interrupted run resumes per Follower."""
    run_dir = Path(out)
    prepare_run_dir(run_dir, to_dict(config), fresh)
    exp1_dir = Path(config.from_dir) if config.from_dir else train_exp1(config, run_dir, workers)
    todo = [n for n in config.followers if not (run_dir / f"trials_{n}.csv").exists()]
    workers = max(1, min(workers or os.cpu_count() or 1, max(1, len(todo))))
    t0 = time.time()
    if workers == 1:
        for name in todo:
            run_follower(config, name, exp1_dir, run_dir)
            print(f"{time.time() - t0:6.0f}s  {name} done", file=sys.stderr, flush=True)
    elif todo:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        args = [(to_dict(config), n, str(exp1_dir), str(run_dir)) for n in todo]
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            for name in pool.map(_worker, args):
                print(f"{time.time() - t0:6.0f}s  {name} done", file=sys.stderr, flush=True)
    return finish_exp2(run_dir, config)


def finish_exp2(run_dir: Path, config: Exp2Config, figures: bool = True) -> dict:
    header = ",".join(TRIAL_COLUMNS) + "\n"
    body = "".join((run_dir / f"trials_{n}.csv").read_text() for n in config.followers)
    atomic_write_text(run_dir / "trials.csv", header + body)
    rows = read_trials(run_dir / "trials.csv")
    steps = {n: load_npz(run_dir / f"steps_{n}.npz") for n in config.followers}
    summary = summarize_exp2(config, rows, steps)
    atomic_write_json(run_dir / "summary.json", summary)
    if figures:
        exp2_figures(run_dir, config, rows, steps, summary)
    return summary


def format_exp2_summary(summary: dict) -> str:
    lines = [
        f"{'follower':<11}{'success':>8}{'last100':>8}{'delay med':>10}{'delay p90':>10}"
        f"{'false/100':>10}  paths (last 100)"
    ]
    for name, f in summary["followers"].items():
        med, p90 = f["detection_delay_median"], f["detection_delay_p90"]
        top = ", ".join(f"{k}:{v}" for k, v in list(f["paths_last100"].items())[:3])
        lines.append(
            f"{name:<11}{f['success_rate']:>8.2f}{f['success_last100']:>8.2f}"
            f"{'-' if med is None else f'{med:g}':>10}{'-' if p90 is None else f'{p90:g}':>10}"
            f"{f['false_switch_rate']:>10.2f}  {top}"
        )
    return "\n".join(lines)


def aggregate(run_dirs: Sequence[str | os.PathLike]) -> dict:
    """Mean and standard deviation over runs (seeds) of each Follower's headline numbers."""
    keys = (
        "success_rate",
        "success_last100",
        "detection_delay_median",
        "detection_delay_p90",
        "false_switch_rate",
    )
    per: dict[str, dict[str, list[float]]] = {}
    for d in run_dirs:
        s = read_json(Path(d) / "summary.json")
        for name, f in s["followers"].items():
            for k in keys:
                v = f.get(k)
                per.setdefault(name, {}).setdefault(k, []).append(
                    float("nan") if v is None else float(v)
                )
    return {
        name: {
            k: {
                "mean": float(np.nanmean(v)) if np.isfinite(v).any() else None,
                "std": float(np.nanstd(v)) if np.isfinite(v).any() else None,
                "values": v,
            }
            for k, v in ks.items()
        }
        for name, ks in per.items()
    }


def exp2_main(
    from_dir: str | None,
    seed: int,
    out: str | None,
    episodes: int,
    followers: str,
    workers: int | None,
    fresh: bool,
) -> int:
    """`ssrl exp2`: runs Experiment 2 and prints its summary; returns the exit status."""
    names = tuple(f.strip() for f in followers.split(",") if f.strip())
    config = Exp2Config(seed=seed, episodes=episodes, followers=names, from_dir=from_dir)
    if from_dir is not None:
        missing = [
            BASE_FILE[n]
            for n in names
            if not (Path(from_dir) / f"follower_{BASE_FILE[n]}.npz").exists()
        ]
        if missing:
            raise FileNotFoundError(
                f"{from_dir}: no trained follower_{missing[0]}.npz (is that Exp1 run finished?)"
            )
    out = out or f"runs/exp2-seed{seed}"
    summary = run_exp2(config, out, workers=workers, fresh=fresh)
    print(f"run folder: {out}")
    print(format_exp2_summary(summary))
    return 0
