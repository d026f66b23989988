"""`ssrl calibrate`: the measurement behind the recognizer's thresholds.

For each Leader goal, the Leader drives with a Follower that mostly follows it and sometimes
acts at random (so the data cover the actions a learning Follower takes). A ridge predictor
of the yaw rate is fitted per goal on the SSRL features, and each goal's predictor is scored on
every goal's data. The diagonal (a predictor on its own situation) and the off-diagonal (on
another's) bracket the thresholds delta_l < delta_u and set the scale of sigma.
"""

from __future__ import annotations

import numpy as np

from ssrl.engine.stepper import follower_observation
from ssrl.followers.modular import predictor_features
from ssrl.leader import PDLeader
from ssrl.learners.qlearning import FOLLOWER_ACTIONS


def collect(env, goal: str, trials: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(features, next yaw rate) from `trials` trials toward `goal`."""
    leader = PDLeader(env.task.goals)
    partner = PDLeader(env.task.goals)
    phis, ys = [], []
    for trial in range(trials):
        env.task.set_goal(goal)
        env.task.random.seed(trial)
        ts = env.reset()
        leader.reset()
        partner.reset()
        explore = (0.1, 0.3, 1.0)[trial % 3]  # share of random actions in this trial
        origin = None
        previous = None
        step = 0
        while not ts.last():
            obs = follower_observation(ts, step, None)
            origin = obs.position.copy() if origin is None else origin
            if previous is not None:
                phis.append(previous)
                ys.append(obs.yaw_rate)
            theta_l, omega_l = leader.act(obs.position, obs.heading, goal)
            if rng.random() < explore:
                action = FOLLOWER_ACTIONS[rng.integers(len(FOLLOWER_ACTIONS))]
            else:  # the nearest discrete action to the Leader's own command, pushing
                theta_c, _ = partner.act(obs.position, obs.heading, goal)
                steer = FOLLOWER_ACTIONS[np.argmin(np.abs(FOLLOWER_ACTIONS[:, 0] - theta_c)), 0]
                action = np.array([steer, 3.0])
            previous = predictor_features(obs.position, obs.heading, origin, action)
            ts = env.step(np.array([theta_l, omega_l, action[0], action[1]]))
            step += 1
    return np.array(phis), np.array(ys)


def error_matrix(
    trials: int = 30, seed: int = 0, ridge: float = 1e-2
) -> tuple[list[str], np.ndarray]:
    """Mean squared yaw-rate error ((rad/s)^2) of goal i's predictor on goal j's data."""
    from ssrl.tasks import truck

    env = truck.load("push", task_kwargs={"random": seed})
    rng = np.random.default_rng(seed)
    goals = list(env.task.goals)
    data = {g: collect(env, g, trials, rng) for g in goals}
    weights = {}
    for g, (X, y) in data.items():
        weights[g] = np.linalg.solve(X.T @ X + ridge * np.eye(X.shape[1]), X.T @ y)
    m = np.array(
        [[np.mean((data[j][0] @ weights[i] - data[j][1]) ** 2) for j in goals] for i in goals]
    )
    return goals, m


def calibrate_main(trials: int = 30, seed: int = 0) -> int:
    goals, m = error_matrix(trials, seed)
    print(f"mean squared yaw-rate error, (rad/s)^2; {trials} trials per goal, seed {seed}")
    print("predictor \\ data " + "".join(f"{g:>13}" for g in goals))
    for i, g in enumerate(goals):
        print(f"{g:<17}" + "".join(f"{v:>13.4f}" for v in m[i]))
    own = np.diag(m)
    other = m[~np.eye(len(goals), dtype=bool)]
    print(f"own situation: max {own.max():.4f}; another's: min {other.min():.4f}")
    print(
        "delta_l and delta_u belong between these; sigma sets the posterior's contrast "
        f"exp(gap / (2 sigma^2)) = exp({(other.min() - own.max()) / 2:.4f} / sigma^2)"
    )
    return 0
