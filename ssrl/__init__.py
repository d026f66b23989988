"""Situation-Sensitive Reinforcement Learning: the Follower, its baselines and experiments.

Layers (each imports only from the layers below it):
  ssrl.leader, ssrl.learners, ssrl.followers -- pure numpy; they never import MuJoCo;
  ssrl.experiments -- the one place that wires a task (tasks/) to a Leader and a Follower;
  ssrl.cli -- the `ssrl` command, thin over the rest.
"""

from ssrl._mujoco_gl import default_headless_backend

# Before anything imports MuJoCo's renderer: on a machine without a display, off-screen
# rendering must go through EGL (only an unset MUJOCO_GL is filled in; a user's choice wins).
default_headless_backend()

__version__ = "0.1.0"
