"""The Leader's planner of Experiment 2 (paper section 5.3, Fig. 15): tabular Q-learning.

State: the checkpoint the cart is at (a lattice node); action: the next move, one of the three
Exp1 directions; a move that would leave the lattice is masked. The Leader learns only from
what its moves led to: reward `final_reward` on the final goal, `cliff_reward` in a cliff,
`fail_reward` when a move ends the episode otherwise (a sub-goal not reached in time, the arena
left, or a dead end with no legal move), and `step_reward` for every move. Pure numpy.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

OUTCOMES = ("checkpoint", "final", "cliff", "fail")


@dataclass(frozen=True)
class PlannerConfig:
    """Q-learning parameters of the Leader (ours: the paper gives none).

    epsilon decays as epsilon0 / (1 + episode / epsilon_decay), floored at epsilon_min: early
    episodes try every move, late ones mostly exploit, so the team's success late in a run is
    not capped by exploration.
    """

    lr: float = 0.1
    gamma: float = 0.95
    final_reward: float = 10.0
    cliff_reward: float = -10.0
    fail_reward: float = -1.0
    step_reward: float = 0.0
    epsilon0: float = 0.5
    epsilon_decay: float = 50.0
    epsilon_min: float = 0.02
    q_init: float = 0.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (isinstance(value, int | float) and math.isfinite(value)):
                raise ValueError(f"PlannerConfig.{name} must be a finite number, got {value!r}")
        if not 0 < self.lr <= 1:
            raise ValueError(f"PlannerConfig.lr must be in (0, 1], got {self.lr!r}")
        if not 0 <= self.gamma <= 1:
            raise ValueError(f"PlannerConfig.gamma must be in [0, 1], got {self.gamma!r}")
        for name in ("epsilon0", "epsilon_min"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"PlannerConfig.{name} must be in [0, 1]")
        if self.epsilon_decay <= 0:
            raise ValueError("PlannerConfig.epsilon_decay must be > 0")


class QPlanner:
    """Epsilon-greedy tabular Q-learning over (node, move), with masked illegal moves.

    Args:
        successors: [node][move] -> next node, or -1 where the move leaves the lattice.
        final: the final goal's node (terminal).
        config: learning parameters.
        seed: seed of the exploration.
    """

    def __init__(
        self,
        successors: Sequence[Sequence[int]],
        final: int,
        config: PlannerConfig | None = None,
        seed: int | np.random.SeedSequence = 0,
    ) -> None:
        self.successors = np.array(successors, dtype=np.int64)
        if self.successors.ndim != 2 or self.successors.size == 0:
            raise ValueError("successors must be a non-empty (n_nodes, n_moves) table")
        self.final = int(final)
        self.config = config or PlannerConfig()
        self.mask = self.successors >= 0
        self.q = np.where(self.mask, self.config.q_init, -np.inf)
        self.rng = np.random.default_rng(seed)
        self.episode = 0

    @property
    def epsilon(self) -> float:
        c = self.config
        return max(c.epsilon_min, c.epsilon0 / (1.0 + self.episode / c.epsilon_decay))

    def legal(self, node: int) -> np.ndarray:
        return np.flatnonzero(self.mask[node])

    def greedy(self, node: int) -> int | None:
        """The best legal move at `node` (ties to the lowest index); None at a dead end."""
        legal = self.legal(node)
        if legal.size == 0:
            return None
        return int(legal[np.argmax(self.q[node, legal])])

    def choose(self, node: int, explore: bool = True) -> int | None:
        """Epsilon-greedy move at `node`; None where no move is legal (a dead end)."""
        legal = self.legal(node)
        if legal.size == 0:
            return None
        if explore and self.rng.random() < self.epsilon:
            return int(legal[self.rng.integers(legal.size)])
        best = self.q[node, legal]
        ties = legal[best == best.max()]
        return int(ties[self.rng.integers(ties.size)]) if explore else int(ties[0])

    def value(self, node: int) -> float:
        """max_a Q(node, a) over legal moves; 0 where there is none (a terminal node)."""
        legal = self.legal(node)
        return float(self.q[node, legal].max()) if legal.size else 0.0

    def reward(self, outcome: str) -> float:
        c = self.config
        extra = {"final": c.final_reward, "cliff": c.cliff_reward, "fail": c.fail_reward}
        if outcome not in OUTCOMES:
            raise ValueError(f"unknown outcome {outcome!r}; one of {OUTCOMES}")
        return c.step_reward + extra.get(outcome, 0.0)

    def update(self, node: int, move: int, outcome: str, next_node: int | None = None) -> float:
        """One Q-learning step for `move` taken at `node`; returns the TD error.

        outcome "checkpoint": the move reached `next_node` and the episode goes on (a dead
        end there is followed by a separate "fail" update for it, or reached as terminal);
        any other outcome ends the episode.
        """
        if not self.mask[node, move]:
            raise ValueError(f"move {move} is masked at node {node}")
        r = self.reward(outcome)
        target = r
        if outcome == "checkpoint":
            if next_node is None:
                raise ValueError("a checkpoint outcome needs next_node")
            target += self.config.gamma * self.value(next_node)
        td = target - self.q[node, move]
        self.q[node, move] += self.config.lr * td
        return float(td)

    def end_episode(self) -> None:
        self.episode += 1

    def greedy_path(self, start: int = 0, max_moves: int = 16) -> list[int]:
        """Nodes visited by the greedy policy from `start` (stops at a terminal or dead end)."""
        path = [start]
        node = start
        for _ in range(max_moves):
            if node == self.final:
                break
            move = self.greedy(node)
            if move is None:
                break
            node = int(self.successors[node, move])
            path.append(node)
        return path

    # -- saving: arrays plus a JSON header, no pickle ---------------------------------------
    def state_dict(self) -> dict[str, np.ndarray]:
        meta = {
            "final": self.final,
            "config": asdict(self.config),
            "episode": self.episode,
            "rng": self.rng.bit_generator.state,
        }
        return {
            "meta": np.array(json.dumps(meta)),
            "successors": self.successors.copy(),
            "q": self.q.copy(),
        }

    @classmethod
    def from_state_dict(cls, d: Mapping[str, np.ndarray]) -> QPlanner:
        meta = json.loads(str(d["meta"]))
        new = cls(np.asarray(d["successors"]), meta["final"], PlannerConfig(**meta["config"]))
        new.q = np.array(d["q"], dtype=np.float64)
        new.episode = int(meta["episode"])
        new.rng.bit_generator.state = meta["rng"]
        return new


class FrozenPlanner:
    """A trained planner's policy that learns nothing: greedy, or epsilon-greedy at a fixed
    `epsilon`, its draws from a stream set per episode (`start_episode`).

    The evaluation of Experiment 2 plays every Follower with one such Leader: with the same Q
    table and the same per-episode seed, two Followers whose teams reach the same checkpoints
    are given the same moves (common random numbers). Greedy ties go to the lowest move index,
    not to a draw, so a greedy plan is a function of the table alone. It has QPlanner's
    `choose`, `update`, `end_episode` and `epsilon`, so `exp2.run_episode` plays it as it is;
    `update` and `end_episode` change nothing.
    """

    def __init__(self, planner: QPlanner, epsilon: float = 0.0) -> None:
        if not (isinstance(epsilon, int | float) and 0 <= epsilon <= 1):
            raise ValueError(f"FrozenPlanner epsilon must be in [0, 1], got {epsilon!r}")
        self.successors = planner.successors.copy()
        self.final = planner.final
        self.mask = planner.mask.copy()
        self.q = planner.q.copy()  # a copy: the trained planner may go on learning elsewhere
        self._epsilon = float(epsilon)
        self.rng = np.random.default_rng(0)

    @property
    def epsilon(self) -> float:
        return self._epsilon

    def start_episode(self, seed: int | np.random.SeedSequence) -> None:
        """The episode's exploration stream: the same seed gives the same draws."""
        self.rng = np.random.default_rng(seed)

    def legal(self, node: int) -> np.ndarray:
        return np.flatnonzero(self.mask[node])

    def choose(self, node: int, explore: bool = True) -> int | None:
        """The greedy move at `node` (ties to the lowest index), or with probability epsilon a
        uniformly drawn legal one; None where no move is legal."""
        legal = self.legal(node)
        if legal.size == 0:
            return None
        # One uniform draw per decision whatever epsilon is, so the stream's position depends
        # only on how many moves the episode has had.
        u = self.rng.random()
        if explore and u < self._epsilon:
            return int(legal[self.rng.integers(legal.size)])
        return int(legal[np.argmax(self.q[node, legal])])

    def greedy_path(self, start: int = 0, max_moves: int = 16) -> list[int]:
        """Nodes visited by the greedy policy from `start` (stops at a terminal or dead end)."""
        path, node = [start], start
        for _ in range(max_moves):
            legal = self.legal(node)
            if node == self.final or legal.size == 0:
                break
            node = int(self.successors[node, legal[np.argmax(self.q[node, legal])]])
            path.append(node)
        return path

    def update(self, node: int, move: int, outcome: str, next_node: int | None = None) -> float:
        """Learns nothing (frozen); the TD error is not computed: 0."""
        if not self.mask[node, move]:
            raise ValueError(f"move {move} is masked at node {node}")
        return 0.0

    def end_episode(self) -> None:
        """Nothing: a frozen planner's epsilon does not decay."""


def simulate_perfect(
    planner: QPlanner,
    pits: Sequence[int],
    episodes: int,
    max_moves: int = 16,
) -> list[bool]:
    """Trains `planner` on the lattice alone, every move executed perfectly; `pits` are nodes
    that count as cliffs. Returns per-episode success. For tests and sanity checks."""
    pits = set(int(p) for p in pits)
    out = []
    for _ in range(episodes):
        node, ok = 0, False
        for _ in range(max_moves):
            move = planner.choose(node)
            if move is None:
                break
            nxt = int(planner.successors[node, move])
            if nxt in pits:
                planner.update(node, move, "cliff")
                break
            if nxt == planner.final:
                planner.update(node, move, "final")
                ok = True
                break
            if planner.legal(nxt).size == 0:
                planner.update(node, move, "fail")
                break
            planner.update(node, move, "checkpoint", nxt)
            node = nxt
        planner.end_episode()
        out.append(ok)
    return out
