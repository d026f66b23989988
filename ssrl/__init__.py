"""Situation-Sensitive Reinforcement Learning: the Follower, its baselines and experiments.

Layers (each imports only from the layers below it):
  ssrl.leader, ssrl.learners, ssrl.followers -- pure numpy; they never import MuJoCo;
  ssrl.experiments -- the one place that wires a task (tasks/) to a Leader and a Follower;
  ssrl.cli -- the `ssrl` command, thin over the rest.

Importing ssrl sets nothing in the environment and loads no OpenGL library: off-screen
rendering chooses its backend when something first renders (`ssrl.engine.gl`).
"""

import warnings

# With MUJOCO_GL unset, dm_control's import tries GLFW first, and on a machine without a display
# GLFW warns that DISPLAY is missing. Rendering here never uses GLFW without a display, so that
# one message is noise, on every command; any other GLFW warning still shows.
warnings.filterwarnings(
    "ignore", message=r".*The DISPLAY environment variable is missing", module="glfw"
)

__version__ = "0.1.0"
