"""Situation-Sensitive Reinforcement Learning: the Follower, its baselines and experiments.

The rooms, each importing only from those before it (tests/test_import_graph.py): the task
(`ssrl.tasks`, `ssrl.models`), the learners, the Followers and the Leader, the engine, the
experiments, the studies, the tools and the command (`ssrl.cli`). ARCHITECTURE.md has the map.

Importing ssrl sets nothing in the environment and loads no OpenGL library: off-screen
rendering chooses its backend when something first renders (`ssrl.engine.gl`).
"""

import warnings
from pathlib import Path

# With MUJOCO_GL unset, dm_control's import tries GLFW first, and on a machine without a display
# GLFW warns that DISPLAY is missing. Rendering here never uses GLFW without a display, so that
# one message is noise, on every command; any other GLFW warning still shows.
warnings.filterwarnings(
    "ignore", message=r".*The DISPLAY environment variable is missing", module="glfw"
)

# The repository keeps the task in tasks/ and models/ beside ssrl/ (dm_control's layout); an
# install puts them under ssrl (package-dir). Run from a checkout (its root on sys.path, as
# `python -m` there does), ssrl.tasks and ssrl.models are found beside this folder. Only our
# own checkout qualifies: both folders and the task's files must be there, and an installed
# ssrl (which has ssrl/tasks) never looks.
_HERE = Path(__file__).resolve().parent
if not (_HERE / "tasks").is_dir() and all(
    (_HERE.parent / f).is_file() for f in ("tasks/truck.py", "models/truck.xml", "pyproject.toml")
):
    __path__.append(str(_HERE.parent))  # noqa: F821 (a package's own __path__)

__version__ = "0.1.0"
