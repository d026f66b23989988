"""The pieces of the run engine a play session is built on, imported in this one place."""

from ssrl.engine.experiment import follower_seed, trial_seed
from ssrl.engine.records import ChunkWriter, read_rows, read_steps, steps_folder
from ssrl.engine.runlock import RunLockedError, run_lock
from ssrl.engine.runs import RUN_FORMAT_VERSION, ensure_writable, read_csv_rows
from ssrl.engine.stepper import UNSTABLE, StepBuffer, Stepper
from ssrl.experiments.exp1 import TRIAL_COLUMNS
from ssrl.experiments.metrics import delay_stats, delays_until_correct
from ssrl.followers.registry import load_follower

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
    "load_follower",
    "read_csv_rows",
    "read_rows",
    "read_steps",
    "run_lock",
    "steps_folder",
    "trial_seed",
]
