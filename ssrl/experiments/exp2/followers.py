"""Experiment 2's Followers, built from an Experiment 1 run's trained ones."""

from __future__ import annotations

import os
import zlib
from pathlib import Path

import numpy as np

from ssrl.config import FollowerConfig
from ssrl.experiments.exp1 import EXP1
from ssrl.experiments.exp2.config import EXP2_FOLLOWERS, Exp2Config, base_file
from ssrl.followers.bocpd import BocpdSSRLFollower
from ssrl.followers.cusum import CusumSSRLFollower
from ssrl.followers.ideal import IdealObserverFollower
from ssrl.followers.mmrl import MMRLFollower
from ssrl.followers.modular import ModularFollower, OracleFollower
from ssrl.followers.registry import FOLLOWERS, build_follower, load_follower
from ssrl.storage import load_npz
from ssrl.tasks import truck


def told_oracle_from(trained: ModularFollower) -> OracleFollower:
    """An oracle that acts with a copy of `trained`'s Q-tables (it learns on its own from
    there): the explicit-communication bound of a Follower trained like `trained`."""
    oracle = OracleFollower(trained.goals, trained.config, 0)
    oracle.q = trained.copied_q_tables(oracle.name)
    return oracle


def _exp1_follower_config(exp1_dir: Path) -> FollowerConfig:
    """The FollowerConfig the Exp1 run used (the default where the folder has no config)."""
    if not (exp1_dir / "config.json").exists():
        return FollowerConfig()
    return EXP1.load_config(exp1_dir).follower


def _modular(name: str) -> bool:
    """One of ours saved in the modular learners' format (`load_follower` reads it)."""
    if name in EXP2_FOLLOWERS:
        return True
    return name in FOLLOWERS and issubclass(FOLLOWERS[name], ModularFollower)


def stateless(name: str) -> bool:
    """One of ours that keeps no state (`straight`): an Exp1 run saves no file for it."""
    return name in FOLLOWERS and not hasattr(FOLLOWERS[name], "state_dict")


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
    seed = np.random.SeedSequence([config.seed, zlib.crc32(f"exp2:{name}".encode())])
    # A user's Follower, or one of ours that is not a modular learner (the reactive ones,
    # random, straight): built as Exp1 built it, then given the state it saved there, where
    # it keeps any (`straight` keeps none, so Exp1 wrote no file for it).
    if not _modular(name):
        follower = build_follower(name, truck.DEFAULT_GOALS, _exp1_follower_config(exp1_dir), seed)
        if hasattr(follower, "load_state_dict"):
            follower.load_state_dict(load_npz(path))
        return follower
    base = load_follower(path)
    if name == "ssrl-cusum":
        follower = CusumSSRLFollower.from_ssrl(base, config.cusum)
    elif name == "ssrl-bocpd":
        follower = BocpdSSRLFollower.from_ssrl(base, config.bocpd)
    elif name == "mmrl":
        follower = MMRLFollower.from_ssrl(base, config.mmrl)
    elif name == "oracle":
        follower = told_oracle_from(base)
    elif name in ("ideal-observer", "ideal-observer-own"):  # SSRL's tables, or its own
        follower = IdealObserverFollower.from_trained(base)
    else:
        follower = base
    # Exp2's seed, not the saved stream: seeds must differ in the Follower's exploration too.
    follower.rng = np.random.default_rng(seed)
    return follower
