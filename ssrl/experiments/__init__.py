"""Experiments: the trial loop that wires a task, a Leader and a Follower, and the paper's
Experiments built on it. The only layer that imports both the physics and the learners."""
