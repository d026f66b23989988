"""Experiment 1 (paper section 5.2): the Leader switches goal every phase; the Follower keeps up.

`run_exp1(config, out)` trains each Follower from scratch over the Leader's goal schedule, one
Follower per process, and writes a run folder:

  config.json            the Exp1Config that produced the run
  trials.csv             one row per (follower, trial)
  summary.json           per follower and phase: success, recovery, purity, goal match
  steps_<follower>/      per control step: cart path, Follower action, situation, goal, P(j),
                         one chunk per checkpoint interval (`records.read_steps` reads them)
  follower_<follower>.npz  the trained Follower (loads without pickle; Experiment 2 reuses it)
  checkpoint_<follower>.npz  the Follower's resumable state, every `checkpoint_every` trials
  *.png                  figures after the paper's Figs. 10-14

Each trial's start-pose noise is seeded by (seed, trial), the same for every Follower (common
random numbers), and each Follower's own randomness by (seed, follower name)
(`engine.experiment.trial_seed`, `follower_seed`), so a run is reproducible bit for bit and a
resumed run equals an uninterrupted one.

Runs survive (README, "Reliability"): every file is written atomically; running the same command
on the same folder resumes from the last checkpoints; SIGINT/SIGTERM stop at the next trial
boundary after a checkpoint (`RunInterrupted`); one process at a time writes a run folder
(`runlock`); a physics fault ends one trial as "unstable", not the run. The machinery is the
engine's (`engine.experiment.Experiment` over `runs`, `parallel`, `stepper`, `records`); this
package holds what is Experiment 1's own, by job: `config` (the config and the plan of trials),
`run` (one trial's row and `Exp1`, which tells the engine how to summarise and draw a run),
`metrics` (the summary) and `figures`. Its public names are importable from here.
"""

from ssrl.engine.parallel import WorkerDied
from ssrl.engine.runs import (
    CHECKPOINT_FORMAT_VERSION,
    RUN_FORMAT_VERSION,
    CheckpointError,
    RunInterrupted,
)
from ssrl.experiments.exp1.config import (
    GOAL_ORDER,
    Exp1Config,
    TrialPlan,
    parse_schedule,
    plan_trials,
    switch_to_identify,
)
from ssrl.experiments.exp1.figures import exp1_figures
from ssrl.experiments.exp1.metrics import summarize_exp1, summarize_switching
from ssrl.experiments.exp1.run import (
    EXP1,
    FIGURES,
    ROW_TYPES,
    RUN_KIND,
    TRIAL_COLUMNS,
    Exp1,
    Exp1Member,
    finish_exp1,
    load_config,
    make_env,
    read_trials,
    run_exp1,
)

__all__ = [
    "CHECKPOINT_FORMAT_VERSION",
    "EXP1",
    "FIGURES",
    "GOAL_ORDER",
    "ROW_TYPES",
    "RUN_FORMAT_VERSION",
    "RUN_KIND",
    "TRIAL_COLUMNS",
    "CheckpointError",
    "Exp1",
    "Exp1Config",
    "Exp1Member",
    "RunInterrupted",
    "TrialPlan",
    "WorkerDied",
    "exp1_figures",
    "finish_exp1",
    "load_config",
    "make_env",
    "parse_schedule",
    "plan_trials",
    "read_trials",
    "run_exp1",
    "summarize_exp1",
    "summarize_switching",
    "switch_to_identify",
]
