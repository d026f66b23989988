"""Pure-numpy learners of Situation-Sensitive Reinforcement Learning (paper section 4).

- :mod:`~ssrl.learners.predictors`: locally linear state predictors F^j (eq. 4).
- :mod:`~ssrl.learners.recognizer`: situation recognition by hypothesis tests (eqs. 4-6).
- :mod:`~ssrl.learners.qlearning`: state discretisation and Q-learning (eqs. 7-9).
- :mod:`~ssrl.learners.switching`: the goal-switching network (eqs. 10-11).

Nothing here imports MuJoCo or dm_control.
"""

from ssrl.learners.predictors import LinearPredictor, StateDict
from ssrl.learners.qlearning import (
    FOLLOWER_ACTIONS,
    FOLLOWER_DRIVE,
    FOLLOWER_STEER,
    QTable,
    StateDiscretizer,
)
from ssrl.learners.recognizer import (
    Recognition,
    RecognizerConfig,
    SituationRecognizer,
    posterior,
)
from ssrl.learners.switching import GoalSwitchingNetwork

__all__ = [
    "FOLLOWER_ACTIONS",
    "FOLLOWER_DRIVE",
    "FOLLOWER_STEER",
    "GoalSwitchingNetwork",
    "LinearPredictor",
    "QTable",
    "Recognition",
    "RecognizerConfig",
    "SituationRecognizer",
    "StateDict",
    "StateDiscretizer",
    "posterior",
]
