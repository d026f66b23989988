"""Experiment 2 (paper section 5.3): the Leader plans a path through checkpoints past two cliffs.

The Leader learns, by tabular Q-learning over checkpoints (`ssrl.planner`), which of the three
Exp1 moves to take at each checkpoint; its PD controller then drives toward the chosen sub-goal.
The Follower is one trained in Experiment 1 and keeps learning; it is never told the Leader's
choice (except `oracle`, `oracle-own` and `single-told`, through the explicit channel).

`run_exp2(config, out)` runs every Follower with its own Leader (same seed, same start noise per
episode: common random numbers), one process per Follower, and writes a run folder:

  config.json            the Exp2Config that produced the run
  trials.csv             one row per (follower, episode)
  summary.json           per follower: success, learning curve, detection delay, false switches
  steps_<follower>/      per control step: cart path, situation, selected goal, Leader's move,
                         one chunk per checkpoint interval (`records.read_steps` reads them)
  checkpoint_<follower>.npz  the Follower's and its Leader's state, every `checkpoint_every`
                         episodes
  follower_<follower>.npz, planner_<follower>.npz   the Follower and the Leader at the end
  trajectories.png       cart paths over the lattice and the cliffs per Follower (Figs. 16-17)
  success.png            success over the Leader's learning episodes, all Followers (Fig. 18)
  exp1/                  the Experiment 1 run that trained the Followers, when no --from is given

The package holds, by job: `config` (the config and the Followers' names), `followers` (built
from the Exp1 run), `episode` (one episode), `run` (`Exp2`, the run), `metrics` (the summary)
and `figures`; its public names are importable from here.

The run lifecycle is the engine's, as for Experiment 1 (`engine.experiment.Experiment`): a run
lock, a versioned config.json checked on resume, checkpoints, resume to identical files, a
clean stop at an episode boundary on SIGINT/SIGTERM, and a physics fault ending the episode
with status "unstable" (counted in the summary as `unstable_episodes`).

Segments. Each sub-goal is one Follower trial: the runner calls `begin_trial` when the Leader
picks a sub-goal (episode start or a checkpoint reached, the cart still moving) and `end_trial`
when the sub-goal is reached or the episode ends, so the Follower's eq. 11 credit and its
trial-relative predictor features refer to one sub-goal, as in Exp1. The Follower works in the
frame of the checkpoint it starts the segment at (`followers.lattice.LatticeFollower`), so its
three Exp1 goals are that checkpoint + U, UR and R.
"""

from ssrl.experiments.exp2.config import (
    ALL_FOLLOWERS,
    BASE_FILE,
    EXP2_FOLLOWERS,
    MOVE_LETTERS,
    RECOGNIZERS,
    Exp2Config,
    base_file,
)
from ssrl.experiments.exp2.episode import (
    STEP_COLUMNS,
    EpisodeResult,
    run_episode,
)
from ssrl.experiments.exp2.figures import (
    exp2_figures,
)
from ssrl.experiments.exp2.followers import (
    follower_from_exp1,
    told_oracle_from,
)
from ssrl.experiments.exp2.metrics import (
    SITUATION_DEFINITION,
    summarize_exp2,
    switch_metrics,
)
from ssrl.experiments.exp2.run import (
    EXP2,
    TRIAL_COLUMNS,
    Exp2,
    Exp2Member,
    check_from_dir,
    exp2_main,
    finish_exp2,
    format_exp2_summary,
    load_config,
    make_env,
    planner_seed,
    read_trials,
    run_exp2,
    train_exp1,
    trained_alike,
)
from ssrl.followers.lattice import LatticeFollower

__all__ = [
    "ALL_FOLLOWERS",
    "BASE_FILE",
    "EXP2",
    "EXP2_FOLLOWERS",
    "EpisodeResult",
    "Exp2",
    "Exp2Config",
    "Exp2Member",
    "LatticeFollower",
    "MOVE_LETTERS",
    "RECOGNIZERS",
    "SITUATION_DEFINITION",
    "STEP_COLUMNS",
    "TRIAL_COLUMNS",
    "base_file",
    "check_from_dir",
    "exp2_figures",
    "exp2_main",
    "finish_exp2",
    "follower_from_exp1",
    "format_exp2_summary",
    "load_config",
    "make_env",
    "planner_seed",
    "read_trials",
    "run_episode",
    "run_exp2",
    "summarize_exp2",
    "switch_metrics",
    "told_oracle_from",
    "train_exp1",
    "trained_alike",
]
