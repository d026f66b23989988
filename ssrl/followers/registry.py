"""Followers by name: ours, or a user's given as ``"package.module:Factory"``.

A factory is called as ``Factory(goals, config, seed)`` with the Follower's internal goals
``{name: (x, y)}``, the run's `FollowerConfig` and a `numpy.random.SeedSequence`, and returns an
object implementing the `Follower` protocol. Names resolve by import, so they work the same in
the worker processes the experiments start.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from ssrl.config import ConfigError, FollowerConfig
from ssrl.followers.base import Follower
from ssrl.followers.bocpd import BocpdSSRLFollower
from ssrl.followers.cusum import CusumSSRLFollower
from ssrl.followers.fixed import FOLLOWERS as _FIXED
from ssrl.followers.ideal import IdealObserverFollower
from ssrl.followers.mmrl import MMRLFollower
from ssrl.followers.modular import FOLLOWERS as _MODULAR
from ssrl.followers.reactive import FOLLOWERS as _REACTIVE

# Ours, by name: the paper's method, its baseline in three readings and the oracle
# (`modular`), the detectors beyond it, the implicit upper bound, and the compliance
# baselines that know no goal (`reactive`), and a random and a fixed policy (`fixed`).
FOLLOWERS = {
    **_MODULAR,
    "ssrl-cusum": CusumSSRLFollower,
    "ssrl-bocpd": BocpdSSRLFollower,
    "mmrl": MMRLFollower,
    # The implicit upper bound; needs the physics predictor an experiment attaches.
    "ideal-observer": IdealObserverFollower,
    **_REACTIVE,
    **_FIXED,
}

FollowerFactory = Callable[
    [Mapping[str, Sequence[float]], FollowerConfig, np.random.SeedSequence], Follower
]
_SPEC = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


def check_follower_spec(spec: str) -> None:
    """Raises ConfigError unless `spec` names one of ours or looks like module:attribute."""
    if spec in FOLLOWERS:
        return
    if not isinstance(spec, str) or not _SPEC.match(spec):
        raise ConfigError(
            f"unknown follower {spec!r}; choose from {sorted(FOLLOWERS)} or give your own as "
            "'package.module:Factory'"
        )


def resolve_follower(spec: str) -> FollowerFactory:
    """The factory behind a follower name."""
    check_follower_spec(spec)
    if spec in FOLLOWERS:
        return FOLLOWERS[spec]
    module_name, attr = spec.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise ConfigError(f"follower {spec!r}: cannot import {module_name!r} ({e})") from None
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ConfigError(f"follower {spec!r}: {module_name} has no {attr!r}") from None


def build_follower(
    spec: str,
    goals: Mapping[str, Sequence[float]],
    config: FollowerConfig,
    seed: np.random.SeedSequence,
) -> Follower:
    follower = resolve_follower(spec)(goals, config, seed)
    missing = [m for m in ("begin_trial", "act", "end_trial", "info") if not hasattr(follower, m)]
    if missing:
        raise ConfigError(f"follower {spec!r} lacks the Follower protocol's {missing}")
    return follower


def file_label(spec: str) -> str:
    """A file-name-safe label for a follower name."""
    return re.sub(r"[^A-Za-z0-9_.-]", "-", spec)
