"""Typed, validated configs that travel config -> experiment -> follower -> module.

Every config is a frozen dataclass whose `__post_init__` checks each field and names the field,
the value and the allowed range on failure. `from_dict` refuses unknown keys, so a typo in a
config file is an error instead of a silently ignored setting. Configs are written as JSON next
to the results they produced.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A config field has a bad value or a config file has an unknown key."""


def check_range(
    owner: str,
    name: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    integer: bool = False,
) -> None:
    """Raises ConfigError unless `low (<|<=) value (<|<=) high` and value is a finite number.

    Every message names the field, the value and the allowed range.
    """
    lo = "-inf" if low is None else _fmt(low)
    hi = "inf" if high is None else _fmt(high)
    left = "(" if low_open or low is None else "["
    right = ")" if high_open or high is None else "]"
    interval = f"{left}{lo}, {hi}{right}"
    kind = int if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kind):
        raise ConfigError(
            f"{owner}.{name} must be {'an integer' if integer else 'a number'} in {interval}, "
            f"got {value!r}"
        )
    if not math.isfinite(value):
        raise ConfigError(f"{owner}.{name} must be finite, in {interval}, got {value!r}")
    lo_ok = low is None or (value > low if low_open else value >= low)
    hi_ok = high is None or (value < high if high_open else value <= high)
    if not (lo_ok and hi_ok):
        raise ConfigError(f"{owner}.{name} = {value!r} is outside the allowed range {interval}")


def _fmt(bound: float) -> str:
    # Integers exactly (2**32 - 1, not 4.29497e+09); floats short.
    return str(bound) if isinstance(bound, int) else f"{bound:g}"


def check_task_kwargs(owner: str, value: Any) -> dict[str, Any]:
    """The task conditions an experiment passes to its task (`tasks.conditions`), checked: a
    mapping of condition names to valid values, returned as a plain dict. The experiment
    sets the task's seed, goals and time limits itself, so only conditions are accepted."""
    from ssrl.tasks.conditions import NAMES, Conditions

    if not isinstance(value, Mapping):
        raise ConfigError(f"{owner}.task_kwargs must be a mapping, got {value!r}")
    unknown = sorted(set(value) - set(NAMES))
    if unknown:
        raise ConfigError(
            f"{owner}.task_kwargs: unknown key(s) {unknown}; the task conditions are {list(NAMES)}"
        )
    try:
        Conditions(**value)
    except ValueError as e:
        raise ConfigError(f"{owner}.task_kwargs: {e}") from None
    return dict(value)


_RANGE = re.compile(r"(\d+)\s*-\s*(\d+)", flags=re.ASCII)


def parse_list(
    text: str, kind: type = str, *, ranges: bool = False, limit: int | None = None
) -> tuple:
    """A comma list: ``'ssrl, single'`` -> ``('ssrl', 'single')``; with `kind` int
    ``'1,3'`` -> ``(1, 3)``, and with `ranges` ``'0-3,8'`` -> ``(0, 1, 2, 3, 8)``.

    Blanks around items are dropped, as are empty items. Raises ConfigError naming the text
    and the bad item: an empty list, an item that is no `kind`, a backwards range, or more
    than `limit` items (checked before a range is expanded).
    """
    if not isinstance(text, str):
        raise ConfigError(f"expected a comma list, got {text!r}")
    items: list = []
    for raw in text.split(","):
        item = raw.strip()
        if not item:
            continue
        if kind is str:
            items.append(item)
            continue
        m = _RANGE.fullmatch(item) if ranges else None
        if m is not None:
            lo, hi = int(m[1]), int(m[2])
            if hi < lo:
                raise ConfigError(f"range {item!r} in {text!r} runs backwards; write {hi}-{lo}")
            if limit is not None and len(items) + hi - lo + 1 > limit:
                raise ConfigError(f"{text!r} names more than {limit} items")
            items.extend(range(lo, hi + 1))
            continue
        try:
            items.append(kind(item))
        except ValueError:
            what = "integers" + (" and ranges like 0-3" if ranges else "")
            raise ConfigError(f"bad item {item!r} in {text!r}; expected {what}") from None
    if not items:
        raise ConfigError(f"empty list {text!r}")
    if limit is not None and len(items) > limit:
        raise ConfigError(f"{text!r} names more than {limit} items")
    return tuple(items)


def to_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (nested) config dataclass; tuples become lists."""
    return dataclasses.asdict(config)


def from_dict(cls: type[T], data: Mapping[str, Any]) -> T:
    """Builds `cls` from a mapping, refusing unknown keys and converting nested configs."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{cls.__name__} expects a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"unknown key(s) {unknown} for {cls.__name__}; known: {sorted(fields)}")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in data.items():
        kwargs[name] = _convert(hints[name], value, f"{cls.__name__}.{name}")
    return cls(**kwargs)


def _convert(hint: Any, value: Any, where: str) -> Any:
    if dataclasses.is_dataclass(hint) and isinstance(value, Mapping):
        return from_dict(hint, value)
    origin = typing.get_origin(hint)
    if origin is tuple and isinstance(value, list | tuple):
        args = typing.get_args(hint)
        inner = args[0] if args else Any
        return tuple(_convert(inner, v, where) for v in value)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(hint):
            if arg is type(None) and value is None:
                return None
            if dataclasses.is_dataclass(arg) and isinstance(value, Mapping):
                return from_dict(arg, value)
        return value
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


@dataclass(frozen=True)
class FollowerConfig:
    """Every parameter of the Follower's learners. The paper gives no values: all are ours.

    Chosen on this project's MuJoCo cart (see README, "Choosing the parameters"); the same
    values serve `ssrl`, `single`, `single-given`, `single-told` and `oracle`, which differ only
    in structure.
    """

    # Situation recognizer (section 4.1, eqs. 4-6).
    sigma: float = 0.05
    """Eq. 5 temperature, (rad/s)^2, > 0. Averaged errors of the right and a wrong predictor
    differ by ~0.03 (rad/s)^2 on this cart; 0.05 makes that a posterior ratio of e^6."""
    delta_l: float = 0.012
    """Lower error threshold, (rad/s)^2, 0 < delta_l < delta_u. A predictor's own averaged
    error is 0.003-0.008 on its situation and >= 0.034 on another's; the thresholds sit
    between, apart enough to avoid churn."""
    delta_u: float = 0.03
    """Upper error threshold, (rad/s)^2, > delta_l: above it a sample is no known situation's."""
    decay: float = 1.0 / 30.0
    """Exponential averaging rate of the errors, per control step, in (0, 1]: a ~30-step (3 s)
    memory, carried across trials so a trial starts in the previous trial's situation."""
    max_predictors: int = 8
    """Most predictors (situations), 1-64; a sample that would allocate past it is ignored."""
    promote_steps: int = 150
    """Control steps, >= 1, a candidate must stay below delta_l to join the list (5 averaging
    time constants), so a decaying old predictor can claim it first."""
    ridge: float = 1e-2
    """The ridge regression's lambda on features of order 1, > 0."""

    # Q-learning (section 4.2, eqs. 7-9).
    q_lr: float = 0.1
    """Q-learning rate alpha, in (0, 1]."""
    gamma: float = 0.95
    """Discount per control step, in [0, 1): a 20-step (2 s) horizon, a quarter of a trial."""
    beta: float = 200.0
    """Boltzmann inverse temperature, per unit of Q, >= 0."""
    q_init: float = 0.0
    """Initial Q value: optimistic, as the shaped reward is negative outside the goal radius."""
    kappa: float = 0.1
    """Eq. 19 slope of the shaped reward outside the goal radius, > 0."""
    rho_max: float = 8.0
    """Distance range of the state bins, m, > 0: [0, rho_max] in n_rho bins, beyond in the last."""
    n_rho: int = 10
    """Distance bins of the Q-table state, 1-1000."""
    n_alpha: int = 8
    """Bearing bins of the Q-table state, 2-1000."""

    # Goal-switching network (section 4.3, eqs. 10-11).
    switch_lr: float = 0.1
    """Learning rate nu, in (0, 1]: a ~10-trial memory of each (situation, goal) pair's reward."""
    switch_beta: float = 20.0
    """Inverse temperature B, >= 0: w is a progress fraction in [.., 1]; 0.2 apart is e^4."""
    switch_init: float = 1.0
    """Initial weight w: optimistic, as q_init is, so an untried goal looks as good as a reached
    one (R = 1) and every goal is tried in a new situation. With 0, the first goal tried that
    makes any progress (R > 0) locks out the untried ones at B = 20."""

    def __post_init__(self) -> None:
        o = type(self).__name__
        check_range(o, "sigma", self.sigma, 0, None, low_open=True)
        check_range(o, "delta_l", self.delta_l, 0, None, low_open=True)
        check_range(o, "delta_u", self.delta_u, 0, None, low_open=True)
        if not self.delta_l < self.delta_u:
            raise ConfigError(
                f"{o}.delta_l = {self.delta_l!r} must be < delta_u = {self.delta_u!r} (allowed: "
                f"0 < {o}.delta_l < {o}.delta_u)"
            )
        check_range(o, "decay", self.decay, 0, 1, low_open=True)
        check_range(o, "max_predictors", self.max_predictors, 1, 64, integer=True)
        check_range(o, "promote_steps", self.promote_steps, 1, None, integer=True)
        check_range(o, "ridge", self.ridge, 0, None, low_open=True)
        check_range(o, "q_lr", self.q_lr, 0, 1, low_open=True)
        check_range(o, "gamma", self.gamma, 0, 1, high_open=True)
        check_range(o, "beta", self.beta, 0, None)
        check_range(o, "q_init", self.q_init)
        check_range(o, "kappa", self.kappa, 0, None, low_open=True)
        check_range(o, "rho_max", self.rho_max, 0, None, low_open=True)
        check_range(o, "n_rho", self.n_rho, 1, 1000, integer=True)
        check_range(o, "n_alpha", self.n_alpha, 2, 1000, integer=True)
        check_range(o, "switch_lr", self.switch_lr, 0, 1, low_open=True)
        check_range(o, "switch_beta", self.switch_beta, 0, None)
        check_range(o, "switch_init", self.switch_init)
