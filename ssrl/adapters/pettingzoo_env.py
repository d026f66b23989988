"""A two-agent PettingZoo ``ParallelEnv`` of the truck task (``pip install 'ssrl[pettingzoo]'``).

Agents ``leader`` and ``follower`` each send ``(steering rad, wheel speed rad/s)`` every 0.1 s
and both get the task's team reward (paper eq. 19 for the Leader's goal). The Leader's goal is
chosen per episode (drawn from the task's goals with the seeded generator, fixed by ``goal=``,
or ``reset(options={"goal": ...})``) and only the Leader is told it:

* ``follower`` observes its sensors, ``[x, y, cos h, sin h, yaw_rate]``;
* ``leader`` observes the same, then its goal's distance (m) and bearing (rad) from the cart,
  then a one-hot of its goal over `goal_names` (the PD Leader needs only the first part:
  `ssrl.leader.PDLeader.act(position, heading, goal)`).

Both agents end together: ``terminations`` when the goal is reached or the cart leaves the
arena, ``truncations`` at the time limit; after that step `agents` is empty. ``infos`` hold the
episode's ``status``; only the leader's also holds ``leader_goal``.

Spaces are float32 Boxes; ``normalize_actions=True`` gives both agents actions in [-1, 1],
scaled onto the task's ranges as in `ssrl.adapters.gymnasium_env`. Rendering opens its
off-screen renderer at the first `render()`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

try:
    from pettingzoo import ParallelEnv
except ImportError as e:  # the optional extra
    raise ImportError(
        "ssrl.adapters.pettingzoo_env needs PettingZoo: pip install 'ssrl[pettingzoo]'"
    ) from e

from gymnasium import spaces  # PettingZoo depends on Gymnasium

from ssrl.adapters.gymnasium_env import (
    STEER_DRIVE_HIGH,
    agent_box,
    choose_goal,
    close_seat,
    goal_distance_bound,
    open_seat,
    render_frame,
    sensor_space,
    sensor_vector,
    steer_drive_space,
    task_observation_boxes,
    to_task_units,
    unit_box,
)
from ssrl.tasks import truck

AGENTS = ("leader", "follower")


class TruckParallelEnv(ParallelEnv):
    """The Leader and the Follower as two PettingZoo agents.

    Args:
      goal: the Leader's goal every episode; None draws one per episode.
      time_limit: seconds per episode (160 steps at the default 16 s).
      render_mode: None or "rgb_array" (camera `camera`).
      normalize_actions: both agents' actions in [-1, 1], scaled onto the task's ranges.
      **task_kwargs: the task's arena arguments (goals, kappa, start pose, noise, arena size).
    """

    metadata = {
        "name": "ssrl_truck_push_v0",
        "render_modes": ["rgb_array"],
        "render_fps": round(1 / truck.CONTROL_TIMESTEP),
        "is_parallelizable": True,
    }

    def __init__(
        self,
        goal: str | None = None,
        time_limit: float = truck.DEFAULT_TIME_LIMIT,
        render_mode: str | None = None,
        camera: str = "top_down",
        normalize_actions: bool = False,
        **task_kwargs: Any,
    ) -> None:
        open_seat(self, goal, time_limit, render_mode, camera, task_kwargs, normalize_actions)
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        self._rng = np.random.default_rng()
        k = len(self.goal_names)
        far = goal_distance_bound(self.task)
        sensors = sensor_space(self.task.arena_half_size)
        self.observation_spaces = {
            "follower": sensors,
            "leader": agent_box(
                (*sensors.low, 0.0, -math.pi, *([0.0] * k)),
                (*sensors.high, far, math.pi, *([1.0] * k)),
            ),
        }
        self._high = STEER_DRIVE_HIGH
        self.action_spaces = {
            a: unit_box(2) if normalize_actions else steer_drive_space() for a in AGENTS
        }
        boxes = list(task_observation_boxes(self.task).values())
        self.state_space = agent_box(
            np.concatenate([b.low for b in boxes]), np.concatenate([b.high for b in boxes])
        )

    # The same space object on every call (the API test checks): seeding a space then sticks.
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            for agent in AGENTS:  # so that sampled actions repeat with the seed too
                self.action_spaces[agent].seed(int(self._rng.integers(2**31)))
        self.leader_goal = choose_goal(self._rng, self.goal_names, self.fixed_goal, options)
        self.task.set_goal(self.leader_goal)
        self.task.random.seed(int(self._rng.integers(2**32)))
        self._timestep = self._env.reset()
        self.agents = list(AGENTS)
        return self._observations(), self._infos("running")

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("the episode has ended (or never began): call reset() first")
        missing = [a for a in AGENTS if a not in actions]
        if missing:
            raise ValueError(f"no action for {missing}; both agents act every step")
        try:
            lead, follow = (
                to_task_units(actions[a], self._high, self.normalize_actions) for a in AGENTS
            )
        except ValueError:
            raise ValueError("each agent's action is (steering, wheel speed), shape (2,)") from None
        ts = self._env.step(np.concatenate([lead, follow]))
        self._timestep = ts
        terminated = bool(ts.last() and ts.discount == 0.0)
        truncated = bool(ts.last() and not terminated)
        reward = float(ts.reward)
        obs = self._observations()
        infos = self._infos("time_limit" if truncated else self.task.status)
        rewards = dict.fromkeys(AGENTS, reward)
        terminations = dict.fromkeys(AGENTS, terminated)
        truncations = dict.fromkeys(AGENTS, truncated)
        if terminated or truncated:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _observations(self) -> dict[str, np.ndarray]:
        o = self._timestep.observation
        sensors = sensor_vector(o)
        g = self.goal_names.index(self.leader_goal)
        one_hot = np.zeros(len(self.goal_names))
        one_hot[g] = 1.0
        leader = np.concatenate(
            [sensors, [o["goal_distance"][g], o["goal_bearing"][g]], one_hot]
        ).astype(np.float32)
        return {"leader": leader, "follower": sensors}

    def _infos(self, status: str) -> dict[str, dict]:
        return {
            "leader": {"status": status, "leader_goal": self.leader_goal},
            "follower": {"status": status},
        }

    def state(self) -> np.ndarray:
        """The whole task observation, flattened in the task's key order (`state_space`)."""
        o = self._timestep.observation
        return np.concatenate([np.ravel(v) for v in o.values()]).astype(np.float32)

    def render(self) -> np.ndarray | None:
        return render_frame(self)

    def close(self) -> None:
        close_seat(self)


def parallel_env(**kwargs: Any) -> TruckParallelEnv:
    """PettingZoo's conventional constructor name."""
    return TruckParallelEnv(**kwargs)
