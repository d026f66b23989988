"""Experiment 2 (paper section 5.3): the Leader plans a path through checkpoints past two cliffs.

The Leader learns, by tabular Q-learning over checkpoints (`ssrl.planner`), which of the three
Exp1 moves to take at each checkpoint; its PD controller then drives toward the chosen sub-goal.
The Follower is one trained in Experiment 1 and keeps learning; it is never told the Leader's
choice (except `oracle`, `oracle-own` and `single-told`, through the explicit channel).

`run_exp2(config, out)` runs every Follower with its own Leader (same seed, same start noise per
episode: common random numbers), one process per Follower, and writes a run folder:

  config.json            the Exp2Config that produced the run
  trials.csv             one row per (follower, episode)
  summary.json           per follower: success, learning curve, detection delay, false switches
  steps_<follower>/      per control step: cart path, situation, selected goal, Leader's move,
                         one chunk per checkpoint interval (`records.read_steps` reads them)
  checkpoint_<follower>.npz  the Follower's and its Leader's state, every `checkpoint_every`
                         episodes
  follower_<follower>.npz, planner_<follower>.npz   the Follower and the Leader at the end
  trajectories.png       cart paths over the lattice and the cliffs per Follower (Figs. 16-17)
  success.png            success over the Leader's learning episodes, all Followers (Fig. 18)
  exp1/                  the Experiment 1 run that trained the Followers, when no --from is given

The run engine is Experiment 1's (`runs`, `parallel`, `progress`, `stepper`, `records`): a run
lock, a versioned config.json checked on resume, checkpoints, resume to identical files, a
clean stop at an episode boundary on SIGINT/SIGTERM, and a physics fault ending the episode
with status "unstable" (counted in the summary as `unstable_episodes`).

Segments. Each sub-goal is one Follower trial: the runner calls `begin_trial` when the Leader
picks a sub-goal (episode start or a checkpoint reached, the cart still moving) and `end_trial`
when the sub-goal is reached or the episode ends, so the Follower's eq. 11 credit and its
trial-relative predictor features refer to one sub-goal, as in Exp1. The Follower works in the
frame of the checkpoint it starts the segment at (`followers.lattice.LatticeFollower`), so its
three Exp1 goals are that checkpoint + U, UR and R.
"""

from __future__ import annotations

import json
import math
import os
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ssrl.config import (
    ConfigError,
    FollowerConfig,
    check_range,
    check_task_kwargs,
    from_dict,
    parse_list,
    to_dict,
)
from ssrl.engine import records, runs
from ssrl.engine.identifiability import SwitchProbe, attach_physics
from ssrl.engine.parallel import StopRequest, run_members
from ssrl.engine.progress import Progress
from ssrl.engine.runlock import follower_lock, run_lock
from ssrl.engine.runs import RunInterrupted, json_ready
from ssrl.engine.stepper import UNSTABLE, StepBuffer, Stepper
from ssrl.experiments.detection import DEFINITION as DETECTION_DEFINITION
from ssrl.experiments.detection import detect
from ssrl.experiments.exp1 import trial_seed
from ssrl.experiments.metrics import (
    SITUATION_USE_SHARE,
    delay_stats,
    normalized_mutual_information,
    situation_map,
    situations_used,
)
from ssrl.followers.base import TrialOutcome
from ssrl.followers.bocpd import BocpdConfig, BocpdSSRLFollower
from ssrl.followers.cusum import CusumConfig, CusumSSRLFollower
from ssrl.followers.ideal import IdealObserverFollower
from ssrl.followers.lattice import LatticeFollower
from ssrl.followers.mmrl import MMRLConfig, MMRLFollower
from ssrl.followers.modular import FORMAT_VERSION, OracleFollower, _ModularFollower
from ssrl.followers.registry import FOLLOWERS, build_follower, check_follower_spec, file_label
from ssrl.leader import PDLeader
from ssrl.planner import PlannerConfig, QPlanner
from ssrl.provenance import portable_path, resolve_path, stamp
from ssrl.storage import (
    atomic_savez,
    atomic_write_json,
    load_npz,
    remove_stale_temporaries,
)

__all__ = ["Exp2Config", "LatticeFollower", "finish_exp2", "run_exp2", "summarize_exp2"]

ALL_FOLLOWERS = (
    "single",
    "single-given",
    "single-told",
    "ssrl",
    "ssrl-cusum",
    "mmrl",
    "oracle",
    "oracle-own",
)
BASE_FILE = {  # the Exp1 file each of our Exp2 Followers starts from
    "single": "single",
    # The baseline's other two readings, each from its own Exp1 run. single-given keeps the
    # goal it was given there (the Exp1 schedule's first, "up" by default: the move U) and is
    # never given another: see `follower_from_exp1`.
    "single-given": "single-given",
    "single-told": "single-told",  # told the Leader's move, as the oracle is
    "ssrl": "ssrl",
    # The upper bound: the trained SSRL's Q-tables, told the Leader's move. It differs from
    # the implicit Followers only in being told.
    "oracle": "ssrl",
    "oracle-own": "oracle",  # the oracle of its own Exp1 run, kept for comparison
    "ssrl-cusum": "ssrl",
    "ssrl-bocpd": "ssrl",
    "mmrl": "ssrl",
    # The implicit bound: the exact posterior over moves from the physics, acting with a copy
    # of the trained SSRL's Q-tables as `oracle` does (followers.ideal).
    "ideal-observer": "ssrl",
}
# Names only Experiment 2 knows, and the kind of Follower each is.
EXP2_FOLLOWERS = {"oracle-own": "oracle"}
RECOGNIZERS = ("ssrl", "ssrl-cusum", "ssrl-bocpd", "mmrl")  # ours that recognise situations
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


def base_file(name: str) -> str:
    """The Exp1 Follower an Exp2 Follower starts from: ours by BASE_FILE, a user's its own."""
    return BASE_FILE.get(name, file_label(name))


@dataclass(frozen=True)
class Exp2Config:
    """Experiment 2. `from_dir`: an Exp1 run folder holding follower_<name>.npz; None trains
    the Followers first with an Exp1 of `exp1_trials_per_phase` trials per goal.
    `followers`: ours (ALL_FOLLOWERS) or a user's as "package.module:factory"."""

    seed: int = 0
    """Seeds the start poses, the Leader's planner and the Followers, 0 to 2^32 - 1."""
    episodes: int = 300
    """The Leader's learning episodes per Follower, >= 1."""
    followers: tuple[str, ...] = ALL_FOLLOWERS
    """The Followers: ours (ALL_FOLLOWERS) or a user's as package.module:factory."""
    from_dir: str | None = None
    """A finished Exp1 run folder with the trained follower_*.npz; None: train them first, with
    an Exp1 of exp1_trials_per_phase trials per phase, into <out>/exp1."""
    exp1_trials_per_phase: int = 500
    """Trials per phase of the Exp1 that trains the Followers when from_dir is None, >= 1."""
    segment_time_limit: float = 20.0
    """Seconds allowed for each segment (one move between nodes) of an episode, > 0."""
    block: int = 50
    """Episodes per point of the learning curve, >= 1."""
    checkpoint_every: int = 20
    """Episodes between resumable checkpoints, >= 1."""
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    """The Leader's Q-learning planner."""
    cusum: CusumConfig = field(default_factory=CusumConfig)
    """The CUSUM detector of ssrl-cusum."""
    bocpd: BocpdConfig = field(default_factory=BocpdConfig)
    """The change-point detector of ssrl-bocpd."""
    mmrl: MMRLConfig = field(default_factory=MMRLConfig)
    """The mixture of modules of mmrl."""
    task_kwargs: dict[str, Any] = field(default_factory=dict)
    """The task's conditions (tasks.conditions), for the arena and for the Exp1 this run trains
    first, as a JSON object; empty: the paper's task."""

    def __post_init__(self) -> None:
        o = type(self).__name__
        object.__setattr__(self, "task_kwargs", check_task_kwargs(o, self.task_kwargs))
        check_range(o, "seed", self.seed, 0, 2**32 - 1, integer=True)
        check_range(o, "episodes", self.episodes, 1, None, integer=True)
        check_range(o, "exp1_trials_per_phase", self.exp1_trials_per_phase, 1, None, integer=True)
        check_range(o, "segment_time_limit", self.segment_time_limit, 0, None, low_open=True)
        check_range(o, "block", self.block, 1, None, integer=True)
        check_range(o, "checkpoint_every", self.checkpoint_every, 1, None, integer=True)
        if isinstance(self.followers, str) or not isinstance(self.followers, Sequence):
            raise ConfigError(
                f"{o}.followers must be a sequence of follower names, got {self.followers!r}"
            )
        object.__setattr__(self, "followers", tuple(self.followers))
        if not self.followers:
            raise ConfigError(f"{o}.followers is empty")
        for name in self.followers:
            if name in EXP2_FOLLOWERS:
                continue
            try:
                check_follower_spec(name)
            except ConfigError as e:
                raise ConfigError(f"{o}.followers: {e}") from None
        if len(set(self.followers)) != len(self.followers):
            raise ConfigError(f"{o}.followers lists a follower twice: {list(self.followers)}")
        for name, cls in (
            ("planner", PlannerConfig),
            ("cusum", CusumConfig),
            ("bocpd", BocpdConfig),
            ("mmrl", MMRLConfig),
        ):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(
                    f"{o}.{name} must be a {cls.__name__} (a mapping of its fields in a file), "
                    f"got {getattr(self, name)!r}"
                )
        if self.from_dir is not None and not isinstance(self.from_dir, str):
            raise ConfigError(f"{o}.from_dir must be a folder name, got {self.from_dir!r}")


# -- Followers --------------------------------------------------------------------------------


def make_exp2_follower(kind: str, goals, config: FollowerConfig, seed=0):
    """Any of our Followers by kind, untrained."""
    if kind not in FOLLOWERS:
        raise ValueError(f"unknown follower kind {kind!r}; ours are {sorted(FOLLOWERS)}")
    return FOLLOWERS[kind](goals, config, seed)


def load_exp2_follower(path):
    """Reads any of our Followers written with `state_dict()` (ssrl-cusum and mmrl included)."""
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


def told_oracle_from(trained: _ModularFollower) -> OracleFollower:
    """An oracle that acts with a copy of `trained`'s Q-tables (it learns on its own from
    there): the explicit-communication bound of a Follower trained like `trained`."""
    oracle = OracleFollower(trained.goals, trained.config, 0)
    oracle.q = trained.copied_q_tables(oracle.name)
    return oracle


def _exp1_follower_config(exp1_dir: Path) -> FollowerConfig:
    """The FollowerConfig the Exp1 run used (the default where the folder has no config)."""
    if not (exp1_dir / "config.json").exists():
        return FollowerConfig()
    from ssrl.experiments.exp1 import load_config

    return load_config(exp1_dir).follower


def follower_from_exp1(name: str, exp1_dir: str | os.PathLike, config: Exp2Config):
    """The Exp2 Follower `name`, built from an Exp1 run's trained Followers.

    ssrl-cusum and mmrl start from the trained ssrl (its predictors, Q-tables and switching
    network), so they differ from it only in how situations are recognised. `single-given`
    keeps the internal goal it was given in Experiment 1 (saved in its file: the Exp1
    schedule's first goal, "up" by default, so it always pushes toward the move U), for
    three reasons: its one Q-table was learned toward that goal only; a goal fixed by the
    experimenter for the whole run is what "explicitly given" means in Exp1 too, while a goal
    taken from the Leader's moves (its first move of each episode, say) would tell it part of
    the Leader's plan, a partial oracle; and U is a move every legal path holds once (U-R-R,
    R-U-R, R-R-U), where UR would be a goal the Leader never picks. A user's Follower
    ("package.module:factory", resolved by `followers.registry`) is built by its factory with
    the Exp1 goals and loads its Exp1 state with `load_state_dict`, where it has one.
    """
    exp1_dir = Path(exp1_dir)
    path = exp1_dir / f"follower_{base_file(name)}.npz"
    rng = np.random.default_rng(
        np.random.SeedSequence([config.seed, zlib.crc32(f"exp2:{name}".encode())])
    )
    if name not in FOLLOWERS and name not in EXP2_FOLLOWERS:
        from tasks import truck

        seed = np.random.SeedSequence([config.seed, zlib.crc32(f"exp2:{name}".encode())])
        follower = build_follower(name, truck.DEFAULT_GOALS, _exp1_follower_config(exp1_dir), seed)
        if hasattr(follower, "load_state_dict"):
            follower.load_state_dict(load_npz(path))
        return follower
    base = load_exp2_follower(path)
    if name == "ssrl-cusum":
        follower = CusumSSRLFollower.from_ssrl(base, config.cusum)
    elif name == "ssrl-bocpd":
        follower = BocpdSSRLFollower.from_ssrl(base, config.bocpd)
    elif name == "mmrl":
        follower = MMRLFollower.from_ssrl(base, config.mmrl)
    elif name == "oracle":
        follower = told_oracle_from(base)
    elif name == "ideal-observer":
        follower = IdealObserverFollower.from_trained(base)
    else:
        follower = base
    # Exp2's seed, not the saved stream: seeds must differ in the Follower's exploration too.
    follower.rng = rng
    return follower


# -- one episode ------------------------------------------------------------------------------

STEP_COLUMNS = {
    "situation": ("i2", 0),
    "goal": ("i1", 0),  # the Follower's selected goal (index into MOVES)
    "situation_goal": ("i1", 0),  # the switching network's greedy goal of the situation
    "leader_move": ("i1", 0),
    "segment": ("i1", 0),  # segment number inside the episode
    # 1 at the step whose next observation first told the Leader's previous move from its new
    # one after a switch (`identifiability`), else 0.
    "identified": ("i1", 0),
}


@dataclass
class EpisodeResult:
    success: bool
    status: str
    nodes: list[int]
    moves: list[int]
    steps: int
    final_position: np.ndarray
    fault: str | None = None


def run_episode(
    stepper: Stepper, follower: LatticeFollower, planner: QPlanner, probe=None
) -> EpisodeResult:
    """One episode: the Leader picks sub-goals until the final goal, a cliff or a failure.

    The per-step records go to the stepper's buffer (`STEP_COLUMNS`). A physics fault ends the
    episode as "unstable"; the Leader's planner learns nothing from that segment. With a
    `probe` (`identifiability.SwitchProbe`), each segment whose move differs from the previous
    one forks the physics from its start until the previous move's Leader command (toward the
    new checkpoint + that move's offset) would change the next observation; the run itself is
    unchanged.
    """
    from tasks.checkpoints import MOVE_NAMES, MOVES

    task = stepper.env.task
    lattice = task.lattice
    goal_index = {g: i for i, g in enumerate(MOVE_NAMES)}
    node = 0
    if not stepper.reset():
        # No valid first observation: neither agent is involved in this episode.
        planner.end_episode()
        start = np.array(lattice.nodes[node], np.float64)
        if stepper.buffer is not None:
            stepper.buffer.start(start)
        return EpisodeResult(False, UNSTABLE, [node], [], 0, start, stepper.fault)
    move = planner.choose(node)
    target = lattice.successors[node][move]
    task.set_subgoal(target)
    nodes, moves = [node], [move]
    buf = stepper.buffer
    if buf is None:
        raise ValueError("run_episode records into the stepper's buffer: give it one")
    follower.begin_trial(0)
    network = getattr(getattr(follower, "inner", follower), "switching", None)
    lists = buf.lists
    situations, situation_goals, goals = (lists[k] for k in ("situation", "situation_goal", "goal"))
    leader_moves, segments = lists["leader_move"], lists["segment"]
    flags = lists.get("identified")
    step = 0  # control steps inside the segment
    status = None
    while True:
        message = MOVE_NAMES[move] if follower.listens else None
        obs = stepper.observe(step, message)
        if stepper.last():
            break
        action = follower.act(obs)
        info = follower.info()
        t = stepper.steps
        buf.reserve(t)
        j = int(info.get("situation", -1))
        situations[t] = j
        situation_goals[t] = (
            network.greedy(j) if network is not None and 0 <= j < network.n_situations else -1
        )
        goals[t] = goal_index.get(info.get("goal"), -1)
        leader_moves[t] = move
        segments[t] = len(moves) - 1
        if probe is not None:
            probe.before_step(obs, action)
        if not stepper.step(obs, str(target), action):
            status = UNSTABLE
            break
        hit = probe is not None and probe.after_step(stepper.timestep)
        if flags is not None:
            flags[t] = int(hit)
        step += 1
        if task.reached is not None and not stepper.last():
            # A checkpoint: the Follower's trial ends, the Leader picks the next sub-goal.
            obs = stepper.observe(step, message)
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
            stepper.leader.reset()
            if probe is not None:
                probe.stop()
                if move != moves[-2]:
                    dx, dy = MOVES[MOVE_NAMES[moves[-2]]]
                    x, y = lattice.nodes[node]
                    probe.start(stepper.leader, (x + dx, y + dy))
            follower.begin_trial(0)
            step = 0
    if status == UNSTABLE:
        # The fault says nothing about the Leader's move: no update of its plan from it.
        follower.end_trial(obs, TrialOutcome(False, step, UNSTABLE))
    elif status is None:
        status = task.status if task.status != "running" else "time_limit"
        if status == "final_reached":
            nodes.append(target)
        outcome = {"final_reached": "final", "cliff": "cliff"}.get(status, "fail")
        planner.update(node, move, outcome)
        follower.end_trial(obs, TrialOutcome(status == "final_reached", step, status))
    planner.end_episode()
    if probe is not None:
        probe.stop()
    buf.steps = stepper.steps
    return EpisodeResult(
        success=status == "final_reached",
        status=status,
        nodes=nodes,
        moves=moves,
        steps=stepper.steps,
        final_position=stepper.position,
        fault=stepper.fault,
    )


def make_env(config: Exp2Config):
    from tasks import checkpoints

    return checkpoints.load(
        task_kwargs={
            "random": 0,
            "segment_time_limit": config.segment_time_limit,
            **config.task_kwargs,
        }
    )


def planner_seed(seed: int) -> np.random.SeedSequence:
    # The same for every Follower: their Leaders explore alike until their experiences differ.
    return np.random.SeedSequence([seed, zlib.crc32(b"planner")])


# -- one Follower's run -----------------------------------------------------------------------


class Exp2Member:
    """One Follower and its Leader over all episodes (`runs.Member`)."""

    def __init__(self, config: Exp2Config, name: str, exp1_dir: str | os.PathLike) -> None:
        self.config, self.name = config, name
        self.env = make_env(config)
        lattice = self.env.task.lattice
        self.inner = follower_from_exp1(name, exp1_dir, config)
        self.follower = LatticeFollower(self.inner, lattice.nodes)
        attach_physics(self.inner, self.env)  # the ideal observer's predictor
        leader = PDLeader(
            {str(i): xy for i, xy in enumerate(lattice.nodes)},
            control_timestep=self.env.control_timestep(),
        )
        self.planner = QPlanner(
            lattice.successors, lattice.final, config.planner, planner_seed(config.seed)
        )
        self.buffer = StepBuffer(STEP_COLUMNS, capacity=1024)
        self.stepper = Stepper(self.env, leader, self.buffer)
        self.probe = SwitchProbe(self.env)  # identifiability of each switch

    def state_dict(self) -> dict[str, np.ndarray] | None:
        if not hasattr(self.inner, "state_dict"):
            return None
        out = {f"follower.{k}": v for k, v in self.inner.state_dict().items()}
        out.update({f"planner.{k}": v for k, v in self.planner.state_dict().items()})
        return out

    def load_state_dict(self, state) -> None:
        def part(prefix: str) -> dict:
            return {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}

        self.inner.load_state_dict(part("follower."))
        self.planner = QPlanner.from_state_dict(part("planner."))

    def run_trial(self, episode: int) -> tuple[dict, dict[str, np.ndarray]]:
        self.env.task.random.seed(trial_seed(self.config.seed, episode))
        epsilon = self.planner.epsilon
        rec = run_episode(self.stepper, self.follower, self.planner, self.probe)
        arrays = self.buffer.view()
        arrays["path"] = arrays["path"].astype(np.float32)
        final = arrays["path"][-1]
        row = {
            "episode": episode,
            "success": int(rec.success),
            "status": rec.status,
            "steps": rec.steps,
            "moves": "-".join(MOVE_LETTERS[m] for m in rec.moves),
            "nodes": "-".join(str(n) for n in rec.nodes),
            "final_x": float(final[0]),
            "final_y": float(final[1]),
            "epsilon": round(epsilon, 6),
        }
        return row, arrays

    def finish(self, run_dir: Path, label: str) -> None:
        if hasattr(self.inner, "state_dict"):
            atomic_savez(run_dir / f"follower_{label}.npz", self.inner.state_dict())
        atomic_savez(run_dir / f"planner_{label}.npz", self.planner.state_dict())


def checkpoint_meta(config: Exp2Config) -> dict:
    config_json = json_ready(to_dict(config))
    return {"experiment": "exp2", "n_trials": config.episodes, "config": config_json}


def run_follower(
    config: Exp2Config,
    name: str,
    exp1_dir: str | os.PathLike,
    run_dir: str | os.PathLike,
    progress=None,
    stop_after: int | None = None,
    stop=None,
) -> None:
    """Runs all episodes with one Follower, checkpointing every `checkpoint_every` episodes
    and resuming from the last checkpoint; writes its trials, steps and end state."""
    runs.run_member(
        Exp2Member(config, name, exp1_dir),
        name,
        file_label(name),
        Path(run_dir),
        config.episodes,
        config.checkpoint_every,
        checkpoint_meta(config),
        TRIAL_COLUMNS,
        progress,
        stop_after,
        stop,
        unit="episode",
    )


def read_trials(path: Path) -> dict[str, list[dict]]:
    return runs.read_csv_rows(Path(path), {"episode": int, "success": int, "steps": int})


# -- metrics ----------------------------------------------------------------------------------


# summary.json's situation_definition. Purity here needs no fitted map: the belief is already
# a goal (the switching network's), so it is scored against the move directly.
SITUATION_DEFINITION = (
    "Followers with a recognizer only (null or absent for the others), over every decision "
    "step: situation_purity, the share of steps whose belief (the goal the Follower pursues, "
    "ssrl.experiments.detection) is the Leader's move; situation_nmi, the normalized mutual "
    "information 2 I(situation; move) / (H + H) of the selected situation with the Leader's "
    "move; situations_used_per_move, per move the "
    f"distinct situations selected on >= {SITUATION_USE_SHARE:.0%} of the steps under it "
    "(steps with no situation left out)"
)


def switch_metrics(steps: Mapping[str, np.ndarray], recognizes: bool) -> dict:
    """Detection delay and false switches of one Follower, and for one with a recognizer the
    ground truth of its situations (`SITUATION_DEFINITION`; None, or absent, for the others).

    A switch is a segment start where the Leader's move differs from the previous segment's;
    its window is its segment. Detections and false switches follow the one rule of every
    table (`ssrl.experiments.detection`, its `DEFINITION`): the belief is the goal the Follower
    pursues at the step (its selected goal), a detection the first step from which it stays
    on the new move for `detection.HOLD_STEPS` steps or to the segment's end, a false switch a
    change of it inside an episode to a move the Leader is not making. Median and p90 by
    `metrics.delay_stats` (None where that order statistic is an undetected switch). Where the
    records hold the `identified` flag, the identifiability and excess delays are given per
    switch as in Exp1 (`metrics.IDENTIFIABILITY_DEFINITION`; window: the segment).
    """
    so = steps["step_offsets"]
    move = steps["leader_move"].astype(np.int64)
    seg = steps["segment"].astype(np.int64)
    chosen = (steps["situation"] if recognizes else steps["goal"]).astype(np.int64)
    belief = steps["goal"].astype(np.int64)
    n = len(move)
    episode = np.repeat(np.arange(len(so) - 1), np.diff(so))
    majority = situation_map(chosen, move, chosen >= 0) if recognizes else {g: g for g in range(3)}
    seg_start = np.ones(n, bool)
    seg_start[1:] = (seg[1:] != seg[:-1]) | (episode[1:] != episode[:-1])
    starts = np.flatnonzero(seg_start)
    ends = np.append(starts[1:], n)
    switches = [
        (int(a), int(b))
        for a, b in zip(starts, ends, strict=True)
        if seg[a] != 0 and move[a] != move[a - 1]
    ]
    continues = np.zeros(n, bool)
    continues[1:] = episode[1:] == episode[:-1]
    found = detect(
        belief, move, [a for a, _ in switches], [b for _, b in switches], continues=continues
    )
    delays = found.delays
    flags = steps.get("identified")
    ident = []
    if flags is not None:
        for a, b in switches:
            hit = np.flatnonzero(flags[a:b])
            ident.append(float(hit[0]) + 1.0 if hit.size else math.inf)
    stats = delay_stats(delays)
    # Keys only some Followers or records have: absent, not null, where they do not apply.
    extra: dict = {}
    if recognizes:
        extra["situations_used_per_move"] = {
            MOVE_LETTERS[int(g)]: situations_used(chosen[move == g]) for g in np.unique(move)
        }
    if flags is not None:
        istats = delay_stats(ident)
        excess = delay_stats(
            [d - i for d, i in zip(delays, ident, strict=True) if math.isfinite(i)]
        )
        extra |= {
            "identifiability_delay_median": istats["median"],
            "identifiability_delay_p90": istats["p90"],
            "unidentifiable_switches": istats["undetected"],
            "excess_delay_median": excess["median"],
            "excess_delay_p90": excess["p90"],
        }
    return {
        "detection_delay_median": stats["median"],
        "detection_delay_p90": stats["p90"],
        "n_switches": stats["n_switches"],
        "undetected_switches": stats["undetected"],
        "false_switch_rate": found.false_switch_rate,
        # Ground truth beside the fitted map: the belief scored against the move, and the NMI
        # of the chosen situation (goal) with it, which no map fitted to these steps flatters.
        "situation_purity": float(np.mean(belief == move)) if recognizes and n else None,
        "situation_nmi": normalized_mutual_information(chosen, move) if recognizes else None,
        "situation_map": {MOVE_LETTERS[g]: int(s) for g, s in sorted(majority.items())},
    } | extra


def summarize_exp2(
    config: Exp2Config, rows: Mapping[str, list[dict]], steps: Mapping[str, dict]
) -> dict:
    out = {
        "experiment": "exp2",
        "seed": config.seed,
        "episodes": config.episodes,
        "from_dir": config.from_dir,
        "detection_delay_definition": DETECTION_DEFINITION,
        "situation_definition": SITUATION_DEFINITION,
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
        recognizes = name in RECOGNIZERS
        f = {
            "success_rate": float(succ.mean()),
            "success_last100": float(succ[-100:].mean()),
            "learning_curve": blocks,
            "status_counts": statuses,
            # Episodes a physics fault ended (stepper.UNSTABLE): counted, never hidden.
            "unstable_episodes": statuses.get(UNSTABLE, 0),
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


def run_kind() -> runs.RunKind:
    """What an Experiment 2 run writes into its folder: all that --fresh may delete."""
    from ssrl.experiments.exp1 import RUN_KIND as EXP1

    return runs.RunKind(
        "exp2",
        files=(
            r"config\.json",
            r"trials\.csv",
            r"summary\.json",
            r"trials_.+\.csv",
            r"follower_.+\.npz",
            r"planner_.+\.npz",
            r"checkpoint_.+\.npz",
            r"trajectories\.png",
            r"success\.png",
        ),
        folders=(r"steps_.+",),
        subruns={"exp1": EXP1},  # the Exp1 run that trained the Followers (no --from)
    )


def _finished(run_dir: Path, config: Exp2Config) -> bool:
    return (run_dir / "summary.json").exists() and all(
        (run_dir / f"trials_{file_label(n)}.csv").exists() for n in config.followers
    )


def _check_config(data: dict, path: Path) -> None:
    try:
        from_dict(Exp2Config, data)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def load_config(run_dir: str | os.PathLike) -> Exp2Config:
    """The Exp2Config of a run folder, checked field by field (errors name the file); its
    `from_dir`, stored relative to the run folder (older folders: absolute), resolved."""
    path = Path(run_dir) / "config.json"
    data = runs.read_run_json(path, "exp2")
    try:
        config = from_dict(Exp2Config, data["config"])
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
    if config.from_dir is None:
        return config
    return replace(config, from_dir=str(resolve_path(config.from_dir, run_dir)))


def stored_config(config_json: dict, run_dir: Path) -> dict:
    """An Exp2 config as its run folder stores it: `from_dir` relative to the folder, so that
    the folder names no absolute path and a stored absolute one compares equal."""
    from_dir = config_json.get("from_dir")
    if from_dir is None:
        return config_json
    return {**config_json, "from_dir": portable_path(resolve_path(from_dir, run_dir), run_dir)}


def prepare_run_dir(run_dir: Path, config: Exp2Config, fresh: bool) -> bool:
    """Creates or reopens a run folder; True if it already holds this config's finished run."""
    run_dir = Path(run_dir)
    config = replace(config, from_dir=config.from_dir and str(Path(config.from_dir).resolve()))
    return runs.prepare_run_dir(
        run_dir,
        "exp2",
        stored_config(to_dict(config), run_dir),
        fresh,
        lambda data: _check_config(data, run_dir / "config.json"),
        run_kind(),
        lambda d: _finished(d, config),
        # A folder written before the CUSUM's noise fields existed holds them at their defaults.
        lambda data: stored_config(to_dict(from_dict(Exp2Config, data)), run_dir),
    )


def _member_job(config_dict: dict, name: str, run_dir: str, report, stop) -> None:
    config = from_dict(Exp2Config, config_dict)
    run_follower(config, name, _exp1_dir(config, Path(run_dir)), run_dir, report, stop=stop)


def _exp1_dir(config: Exp2Config, run_dir: Path) -> Path:
    return Path(config.from_dir) if config.from_dir else run_dir / "exp1"


def train_exp1(config: Exp2Config, run_dir: Path, workers: int | None, quiet: bool) -> Path:
    """A (smaller) Experiment 1 for the Followers when no trained ones are given."""
    from ssrl.experiments.exp1 import Exp1Config, run_exp1

    # Ours start from one of Exp1's three; a user's Follower is trained under its own name.
    base = tuple(dict.fromkeys(BASE_FILE.get(n, n) for n in config.followers))
    exp1_dir = run_dir / "exp1"
    cfg = Exp1Config(
        trials_per_phase=config.exp1_trials_per_phase,
        seed=config.seed,
        followers=base,
        task_kwargs=config.task_kwargs,
    )
    run_exp1(cfg, exp1_dir, workers=workers, figures=False, quiet=quiet)
    return exp1_dir


def check_from_dir(config: Exp2Config) -> None:
    """Refuses, before any work, an Exp1 folder that lacks a trained Follower we need."""
    if config.from_dir is None:
        return
    from_dir = Path(config.from_dir)
    for n in config.followers:
        if n not in FOLLOWERS and n not in EXP2_FOLLOWERS:
            continue  # a user's Follower: its factory says whether it needs a file
        if not (from_dir / f"follower_{base_file(n)}.npz").exists():
            raise FileNotFoundError(
                f"{from_dir}: no trained follower_{base_file(n)}.npz (is that Exp1 run finished?)"
            )


def run_exp2(
    config: Exp2Config,
    out: str | os.PathLike,
    workers: int | None = None,
    fresh: bool = False,
    figures: bool = True,
    quiet: bool = False,
) -> dict:
    """Runs Experiment 2 into `out` (resuming what is there) and returns the summary.

    As `run_exp1`: holds the run folder's lock (a second process is refused, naming the
    holder); SIGINT/SIGTERM stop every Follower at its next episode boundary after a
    checkpoint and raise `RunInterrupted`; calling again resumes to the same files.
    """
    if not isinstance(config, Exp2Config):
        raise TypeError(f"config must be an Exp2Config, got {type(config).__name__}")
    if workers is not None:
        check_range("run_exp2", "workers", workers, 1, None, integer=True)
    check_from_dir(config)
    run_dir = Path(out)
    runs.ensure_writable(run_dir)
    with run_lock(run_dir).acquire():
        names = list(config.followers)
        for name in names:
            follower_lock(run_dir, file_label(name)).acquire(wait=runs.FOLLOWER_LOCK_WAIT).release()
        finished = prepare_run_dir(run_dir, config, fresh)
        remove_stale_temporaries(run_dir)  # safe: no one else writes here now
        if config.from_dir is None:
            train_exp1(config, run_dir, workers, quiet)
        if not finished:
            workers = max(1, min(workers or os.cpu_count() or 1, len(names)))
            progress = None if quiet else Progress(names)
            with StopRequest(announce=not quiet, unit="episode").installed() as stop:
                run_members(
                    _member_job,
                    to_dict(config),
                    names,
                    run_dir,
                    config.episodes,
                    workers,
                    progress.update if progress else None,
                    stop,
                    lambda signum, saved: _interrupted(run_dir, config, signum, saved),
                )
        return finish_exp2(run_dir, config, figures)


def _interrupted(
    run_dir: Path, config: Exp2Config, signum: int, saved: dict[str, tuple[int, int]]
) -> RunInterrupted:
    total = config.episodes
    parts = []
    for name in config.followers:
        default = (runs.checkpoint_trials(run_dir, file_label(name)), total)
        done, _ = saved.get(name, default)
        state = "finished" if done == total else f"{done}/{total} episodes saved"
        parts.append(f"{name} {state}")
    return RunInterrupted(
        f"stopped by {runs.signal_name(signum)}: {', '.join(parts)}. Run the same command on "
        f"{run_dir} again to resume from there (--fresh starts over)",
        signum,
        saved,
    )


def finish_exp2(run_dir: Path, config: Exp2Config, figures: bool = True) -> dict:
    """Writes trials.csv, summary.json and the figures from the per-Follower files."""
    run_dir = Path(run_dir)
    with run_lock(run_dir).acquire():
        labels = {n: file_label(n) for n in config.followers}
        unfinished = [n for n, lb in labels.items() if not (run_dir / f"trials_{lb}.csv").exists()]
        if unfinished:
            raise ValueError(
                f"{run_dir}: the run is not finished ({', '.join(unfinished)}); run `ssrl exp2` "
                "with the same options and --out again to resume it"
            )
        runs.write_trials_csv(run_dir, labels.values(), TRIAL_COLUMNS)
        rows = read_trials(run_dir / "trials.csv")
        steps = {n: records.read_steps(run_dir, lb) for n, lb in labels.items()}
        summary = summarize_exp2(config, rows, steps)
        stamp(summary, run_dir, paths=("from_dir",), run_folder=True)
        atomic_write_json(run_dir / "summary.json", summary)
        if figures:
            exp2_figures(run_dir, config, rows, steps, summary)
        return summary


def format_exp2_summary(summary: dict) -> str:
    lines = [
        f"{'follower':<13}{'success':>8}{'last100':>8}{'delay med':>10}{'delay p90':>10}"
        f"{'false/100':>10}  paths (last 100)"
    ]
    for name, f in summary["followers"].items():
        med, p90 = f["detection_delay_median"], f["detection_delay_p90"]
        top = ", ".join(f"{k}:{v}" for k, v in list(f["paths_last100"].items())[:3])
        lines.append(
            f"{name:<13}{f['success_rate']:>8.2f}{f['success_last100']:>8.2f}"
            f"{'-' if med is None else f'{med:g}':>10}{'-' if p90 is None else f'{p90:g}':>10}"
            f"{f['false_switch_rate']:>10.2f}  {top}"
        )
    return "\n".join(lines)


def exp2_main(
    from_dir: str | None,
    seed: int,
    out: str | None,
    episodes: int,
    followers: str,
    workers: int | None,
    fresh: bool,
    checkpoint_every: int = Exp2Config.checkpoint_every,
    quiet: bool = False,
    task_kwargs: dict | None = None,
) -> int:
    """`ssrl exp2`: runs Experiment 2 and prints its summary; returns the exit status."""
    names = parse_list(followers)
    config = Exp2Config(
        seed=seed,
        episodes=episodes,
        followers=names,
        from_dir=from_dir,
        checkpoint_every=checkpoint_every,
        task_kwargs=task_kwargs or {},
    )
    out = out or f"runs/exp2-seed{seed}"
    summary = run_exp2(config, out, workers=workers, fresh=fresh, quiet=quiet)
    print(f"run folder: {out}")
    print(format_exp2_summary(summary))
    return 0
