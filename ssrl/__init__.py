"""Situation-Sensitive Reinforcement Learning: the Follower, its baselines and experiments.

Layers (each imports only from the layers below it):
  ssrl.leader, ssrl.learners, ssrl.followers -- pure numpy; they never import MuJoCo;
  ssrl.experiments -- the one place that wires a task (tasks/) to a Leader and a Follower;
  ssrl.cli -- the `ssrl` command, thin over the rest.
"""

__version__ = "0.1.0"
