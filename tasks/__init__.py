"""dm_control tasks of the SSRL truck-pushing domain, in the suite's style.

Installed as ``ssrl.tasks``; importing it needs no learner::

    from ssrl import tasks
    env = tasks.load("truck", "push", task_kwargs={"goal": "right"})
    for domain, task in tasks.ALL_TASKS: ...

Each domain is one module here with its model under ``ssrl.models``: ``truck`` (Experiment 1's
arena) and ``checkpoints`` (Experiment 2's lattice past two pits).
"""

from __future__ import annotations

from collections.abc import Mapping

from dm_control.rl import control

from . import checkpoints, truck

#: Each domain module by name, as dm_control's suite keeps `_DOMAINS`.
DOMAINS = {"truck": truck, "checkpoints": checkpoints}

#: Every (domain, task) pair, as `dm_control.suite.ALL_TASKS`.
ALL_TASKS: tuple[tuple[str, str], ...] = tuple(
    (name, task) for name, module in DOMAINS.items() for task in module.SUITE
)


def load(
    domain_name: str,
    task_name: str,
    task_kwargs: Mapping | None = None,
    environment_kwargs: Mapping | None = None,
) -> control.Environment:
    """Returns the task `task_name` of domain `domain_name`, like `dm_control.suite.load`.

    `task_kwargs` are the task's own arguments (validated by the domain, which names any unknown
    key); `environment_kwargs` go to `dm_control.rl.control.Environment`.
    """
    if domain_name not in DOMAINS:
        raise ValueError(f"unknown domain {domain_name!r}; available: {sorted(DOMAINS)}")
    return DOMAINS[domain_name].load(task_name, task_kwargs, environment_kwargs)
