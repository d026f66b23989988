"""The pieces of the run engine a play session is built on, imported in this one place."""

from ssrl.engine.records import ChunkWriter, read_rows, read_steps, steps_folder
from ssrl.engine.runlock import RunLockedError, run_lock
from ssrl.engine.runs import RUN_FORMAT_VERSION, ensure_writable, read_csv_rows
from ssrl.engine.stepper import UNSTABLE, StepBuffer, Stepper
from ssrl.experiments.exp1 import TRIAL_COLUMNS, follower_seed, trial_seed
from ssrl.experiments.exp2 import load_exp2_follower
from ssrl.experiments.metrics import delay_stats, delays_until_correct

__all__ = [
    "RUN_FORMAT_VERSION",
    "TRIAL_COLUMNS",
    "UNSTABLE",
    "ChunkWriter",
    "RunLockedError",
    "StepBuffer",
    "Stepper",
    "delay_stats",
    "delays_until_correct",
    "ensure_writable",
    "follower_seed",
    "load_exp2_follower",
    "read_csv_rows",
    "read_rows",
    "read_steps",
    "run_lock",
    "steps_folder",
    "trial_seed",
]
