"""One Experiment 2 episode: the Leader picks sub-goals through the checkpoints until the final
goal, a cliff or a failure, each sub-goal one Follower trial."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssrl.engine.stepper import UNSTABLE, Stepper
from ssrl.followers.base import TrialOutcome
from ssrl.followers.lattice import LatticeFollower
from ssrl.planner import FrozenPlanner, QPlanner
from ssrl.tasks.checkpoints import MOVE_NAMES, MOVES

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
    stepper: Stepper,
    follower: LatticeFollower,
    planner: QPlanner | FrozenPlanner,
    probe=None,
) -> EpisodeResult:
    """One episode: the Leader picks sub-goals until the final goal, a cliff or a failure.

    The per-step records go to the stepper's buffer (`STEP_COLUMNS`). A physics fault ends the
    episode as "unstable"; the Leader's planner learns nothing from that segment. With a
    `probe` (`identifiability.SwitchProbe`), each segment whose move differs from the previous
    one forks the physics from its start until the previous move's Leader command (toward the
    new checkpoint + that move's offset) would change the next observation; the run itself is
    unchanged.
    """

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
            probe.before_step(stepper, obs, action)
        if not stepper.step(obs, str(target), action):
            status = UNSTABLE
            break
        hit = probe is not None and probe.after_step(stepper)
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
