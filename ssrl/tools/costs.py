"""What the run engine's bookkeeping costs: the `checkpoint` bench row, and a profile of where
an Experiment 1 run's time goes (physics, the Follower, recording, checkpoints, files).

`bench_checkpoint` runs one Follower's Experiment 1 of ~4000 trials and times every checkpoint
write (its new step-record chunk plus the Follower's state): the writes around trial 4000
against those around trial 400 of the same run. With chunked step records a checkpoint writes
only what is new, so the ratio should stay near 1 (target <= 1.5); a checkpoint that rewrote
the whole history would grow with the run.
"""

from __future__ import annotations

import statistics
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from ssrl.engine import runs
from ssrl.engine.timing import BenchRow
from ssrl.experiments import exp1
from ssrl.followers.registry import file_label

if TYPE_CHECKING:
    from ssrl.engine.timing import BenchRow


def checkpoint_times(
    trials: int = 4000, every: int = 100, time_limit: float = 2.0, follower: str = "ssrl"
) -> dict[int, float]:
    """Seconds each checkpoint of one Follower's Experiment 1 took, by trials done.

    `time_limit` shortens every trial (2 s: 20 control steps instead of 160) so that ~4000
    trials run in about a minute; a chunk then holds fewer steps than at the paper's scale,
    the same at trial 400 as at trial 4000, which is what the row compares.
    """

    per_phase = -(-trials // 3)
    config = exp1.Exp1Config(
        trials_per_phase=per_phase,
        checkpoint_every=every,
        time_limit=time_limit,
        followers=(follower,),
    )
    times: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as d:
        run_dir = Path(d)
        exp1.EXP1.prepare_run_dir(run_dir, config, fresh=False)
        runs.run_member(
            exp1.Exp1Member(config, follower),
            follower,
            file_label(follower),
            run_dir,
            config.n_trials,
            every,
            exp1.EXP1.checkpoint_meta(config, run_dir),
            exp1.TRIAL_COLUMNS,
            on_checkpoint=lambda done, s: times.__setitem__(done, s),
        )
    return times


def bench_checkpoint(trials: int = 4000, every: int = 100) -> BenchRow:
    """The `checkpoint` row: median checkpoint write at trials ~4000 against ~400, one run."""

    times = checkpoint_times(trials, every)
    # Five checkpoints around each point.
    early = [t for n, t in times.items() if abs(n - trials // 10) <= 2 * every]
    late = [t for n, t in times.items() if trials - 5 * every < n <= trials]
    m_early, m_late = statistics.median(early) * 1e3, statistics.median(late) * 1e3
    return BenchRow(
        name=f"checkpoint write at trial ~{trials} vs ~{trials // 10} (one run, chunked records)",
        unit="ms",
        measured=m_late,
        baseline=m_early,
        ratio=m_late / m_early,
        target="<= 1.5",
    )
