"""The one detection rule on hand-built belief sequences whose answers are known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ssrl.experiments.detection import HOLD_STEPS, detect


def seq(*parts: tuple[int, int]) -> np.ndarray:
    """(goal, steps) runs -> one per-step array."""
    return np.concatenate([np.full(n, g) for g, n in parts])


def test_a_clean_detection_and_no_false_switch():
    truth = seq((0, 20), (1, 30))
    belief = seq((0, 25), (1, 25))
    d = detect(belief, truth, [20], hold=10)
    assert d.delays == [5.0] and d.detection_steps == [25] and d.false_switches == 0


def test_a_blip_to_the_new_goal_is_no_detection_but_one_false_switch():
    truth = seq((0, 20), (1, 40))
    belief = seq((0, 22), (1, 1), (0, 7), (1, 30))  # touches goal 1 at 22, holds it from 30
    d = detect(belief, truth, [20], hold=10)
    assert d.delays == [10.0]
    # 22: to the right goal (not false), 23: back to goal 0, which the Leader left: one false
    # switch; 30: the detection.
    assert d.false_switches == 1
    # The one-step rule of old would have called step 22 the detection (delay 2).
    assert detect(belief, truth, [20], hold=1).delays == [2.0]


def test_a_wrong_excursion_counts_once():
    truth = np.zeros(40, int)
    belief = seq((0, 10), (2, 3), (0, 27))
    d = detect(belief, truth, [])
    assert d.false_switches == 1 and d.delays == []
    assert d.false_switch_rate == pytest.approx(100 / 40)


def test_a_change_of_situation_keeping_the_goal_is_no_false_switch():
    # Two situations that both stand for goal 0 give the same belief: nothing changes.
    situation = seq((3, 10), (5, 10))
    goal_of = {3: 0, 5: 0}
    belief = np.array([goal_of[s] for s in situation])
    assert detect(belief, np.zeros(20, int), []).false_switches == 0


def test_holding_until_the_window_ends_counts_when_the_window_is_short():
    truth = seq((0, 10), (1, 4), (2, 20))
    belief = seq((0, 11), (1, 3), (2, 20))  # goal 1 from step 11 to the next switch at 14
    d = detect(belief, truth, [10, 14], hold=10)
    assert d.delays == [1.0, 0.0]
    assert d.false_switches == 0


def test_never_detected_when_the_belief_does_not_hold_in_the_window():
    truth = seq((0, 10), (1, 30))
    belief = seq((0, 15), (1, 5), (0, 20))  # 5 steps on goal 1, then back: no detection
    d = detect(belief, truth, [10], hold=10)
    assert d.delays == [math.inf] and d.detection_steps == [None]
    assert d.false_switches == 1  # the fall-back to goal 0


def test_a_trial_end_closes_a_mid_trial_window():
    truth = seq((0, 10), (1, 10), (2, 20))
    belief = seq((0, 15), (1, 5), (2, 20))
    # Window of the switch at 10 ends with its trial at 20: 5 steps to the end hold.
    d = detect(belief, truth, [10], window_ends=[20], hold=10)
    assert d.delays == [5.0]


def test_changes_across_episode_boundaries_are_not_counted_when_told():
    truth = np.zeros(20, int)
    belief = seq((0, 10), (2, 10))
    cont = np.ones(20, bool)
    cont[10] = False  # a new episode starts at 10
    assert detect(belief, truth, [], continues=cont).false_switches == 0
    assert detect(belief, truth, []).false_switches == 1


def test_chance_flicker_gets_no_early_detections():
    rng = np.random.default_rng(0)
    truth = np.concatenate([np.zeros(50, int), np.ones(2000, int)])
    belief = rng.integers(0, 3, truth.size)
    one_step = detect(belief, truth, [50], hold=1).delays[0]
    held = detect(belief, truth, [50], hold=HOLD_STEPS).delays[0]
    assert one_step <= 3  # a one-step rule detects by chance at once
    assert held == math.inf or held > 100  # ten steps on one goal by chance: 5e-5 per step


def test_bad_input_is_refused_by_name():
    with pytest.raises(ValueError, match="differ in length"):
        detect([0, 1], [0], [])
    with pytest.raises(ValueError, match="switch_steps"):
        detect([0, 1], [0, 1], [5])
    with pytest.raises(ValueError, match="hold"):
        detect([0, 1], [0, 1], [1], hold=0)
    with pytest.raises(ValueError, match="goal indices"):
        detect([0.5, 1.0], [0, 1], [])
    with pytest.raises(ValueError, match="window"):
        detect([0, 1, 1], [0, 1, 1], [1], window_ends=[1])
