"""The ground-truth situation metrics: NMI with the Leader's goal and situations in use."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ssrl.experiments.metrics import normalized_mutual_information, situations_used


def test_nmi_is_one_for_a_relabelling_and_zero_for_independent_labels():
    goal = np.array([0, 0, 1, 1, 2, 2])
    assert normalized_mutual_information(goal, goal) == pytest.approx(1.0)
    assert normalized_mutual_information(goal, np.array([5, 5, 3, 3, 9, 9])) == pytest.approx(1.0)
    # Every situation equally often under every goal: no information.
    a = np.repeat([0, 1], 4)
    b = np.tile([0, 1], 4)
    assert normalized_mutual_information(a, b) == pytest.approx(0.0, abs=1e-12)


def test_nmi_against_the_formula_by_hand():
    a = np.array([0, 0, 1, 1])
    b = np.array([0, 1, 1, 1])
    # p(a, b): (0,0) 1/4, (0,1) 1/4, (1,1) 1/2; p(a) = 1/2, 1/2; p(b) = 1/4, 3/4.
    mi = 0.25 * math.log(0.25 / (0.5 * 0.25))
    mi += 0.25 * math.log(0.25 / (0.5 * 0.75))
    mi += 0.5 * math.log(0.5 / (0.5 * 0.75))
    h = math.log(2) - (0.25 * math.log(0.25) + 0.75 * math.log(0.75))
    assert normalized_mutual_information(a, b) == pytest.approx(2 * mi / h, rel=1e-12)


def test_two_goals_sharing_one_situation_score_low_nmi_though_purity_would_be_high():
    # Goals 0 and 1 both in situation 0, goal 2 in situation 1: a majority map gives every
    # step its goal's most frequent situation (purity 1.0); NMI sees the lost distinction.
    goal = np.repeat([0, 1, 2], 100)
    situation = np.repeat([0, 0, 1], 100)
    assert normalized_mutual_information(situation, goal) < 0.75


def test_nmi_is_none_without_variation_and_refuses_mismatched_labelings():
    assert normalized_mutual_information(np.zeros(5), np.zeros(5)) is None
    assert normalized_mutual_information(np.zeros(0), np.zeros(0)) is None
    with pytest.raises(ValueError, match="one length"):
        normalized_mutual_information(np.zeros(3), np.zeros(4))


def test_situations_used_ignores_blips_below_the_share():
    assert situations_used(np.array([0] * 99 + [1])) == 2  # 1 % is in use
    assert situations_used(np.array([0] * 201 + [1])) == 1  # under 0.5 % is a blip
    assert situations_used(np.array([-1, -1, 2, 2])) == 1  # unassigned steps left out
    assert situations_used(np.array([], dtype=np.int64)) == 0
