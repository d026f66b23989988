"""The quick-start demo: the Leader with a copying, an idle and a straight-pushing partner."""

from __future__ import annotations

from ssrl.engine.rollout import run_trial
from ssrl.followers.scripted import ConstantFollower, CopyFollower
from ssrl.leader import PDLeader
from ssrl.tasks import truck


def run_demo(seed: int = 0, print_fn=print) -> list[dict]:
    """Drives to every default goal with three partners and prints one line per trial."""
    env = truck.load("push", task_kwargs={"random": seed})
    goals = env.task.goals
    leader = PDLeader(goals)
    partners = [
        CopyFollower(goals),
        ConstantFollower(0.0, 0.0, name="idle"),
        ConstantFollower(0.0, truck.MAX_WHEEL_SPEED, name="straight"),
    ]
    rows = []
    print_fn(f"{'partner':<10}{'goal':<13}{'result':<14}{'time (s)':>9}{'distance (m)':>14}")
    for follower in partners:
        for trial, goal in enumerate(goals):
            rec = run_trial(env, leader, follower, goal, trial=trial)
            distance = float(((rec.final_position - goals[goal]) ** 2).sum() ** 0.5)
            seconds = rec.steps * truck.CONTROL_TIMESTEP
            print_fn(
                f"{follower.name:<10}{goal:<13}{rec.status:<14}{seconds:>9.1f}{distance:>14.2f}"
            )
            rows.append(
                {
                    "partner": follower.name,
                    "goal": goal,
                    "status": rec.status,
                    "seconds": seconds,
                    "distance": distance,
                }
            )
    copy_ok = all(r["status"] == "goal_reached" for r in rows if r["partner"] == "copy")
    idle_ok = any(r["status"] != "goal_reached" for r in rows if r["partner"] == "idle")
    print_fn(
        f"\nLeader + copying Follower reaches every goal: {copy_ok}. "
        f"Leader alone (idle partner) misses some goal: {idle_ok}."
    )
    return rows
