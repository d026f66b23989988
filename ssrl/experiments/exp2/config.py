"""Experiment 2's config and its Followers' names: which Exp1 Follower each starts from."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ssrl.config import ConfigError, check_range, check_task_kwargs
from ssrl.followers.bocpd import BocpdConfig
from ssrl.followers.cusum import CusumConfig
from ssrl.followers.mmrl import MMRLConfig
from ssrl.followers.registry import check_follower_list, file_label
from ssrl.planner import PlannerConfig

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
    # The same observer acting with the tables it learned in its own Exp1 run, as oracle-own
    # does: the implicit bound where the trained SSRL's tables cannot drive (under show and
    # release, a Follower must learn to drive alone, and SSRL's do not at the paper's scale).
    "ideal-observer-own": "ideal-observer",
}


# Names only Experiment 2 knows, and the kind of Follower each is.
EXP2_FOLLOWERS = {"oracle-own": "oracle", "ideal-observer-own": "ideal-observer"}


RECOGNIZERS = ("ssrl", "ssrl-cusum", "ssrl-bocpd", "mmrl")  # ours that recognise situations


MOVE_LETTERS = ("U", "UR", "R")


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
        followers = check_follower_list(o, self.followers, also=EXP2_FOLLOWERS)
        object.__setattr__(self, "followers", followers)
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
