"""A user's Follower, given by name, runs in Experiment 1 beside ours (examples/)."""

import csv
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from ssrl.config import FollowerConfig
from ssrl.experiments.exp1 import Exp1Config, run_exp1
from ssrl.followers.base import Follower, FollowerObservation
from ssrl.tasks import truck

ROOT = Path(__file__).resolve().parents[1]
SPEC = "examples.custom_follower:make"


@pytest.fixture
def examples_importable(monkeypatch):
    # examples/ is a folder of the checkout, not a package of the install: its parent goes on
    # sys.path (appended, so the installed ssrl still wins), and `examples` imports as a
    # namespace package.
    monkeypatch.setattr(sys, "path", [*sys.path, str(ROOT)])


def test_custom_follower_runs_beside_ssrl(examples_importable, tmp_path):
    config = Exp1Config(followers=("ssrl", SPEC), trials_per_phase=2)
    summary = run_exp1(config, tmp_path, workers=1, figures=False, quiet=True)
    ours = summary["followers"][SPEC]
    assert [p["leader_goal"] for p in ours["phases"]] == ["up", "upper_right", "right"]
    assert [p["trials"] for p in ours["phases"]] == [2, 2, 2]
    assert "situation_purity" not in ours  # it recognises no situations
    assert "ssrl" in summary["followers"]
    with open(tmp_path / "trials.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["follower"] == SPEC]
    assert len(rows) == 6
    assert {r["follower_goal"] for r in rows} <= set(truck.DEFAULT_GOALS)  # info()["goal"]
    # Steering toward the goal ahead while pushing: the cart reaches "up" from the start.
    assert [int(r["success"]) for r in rows[:2]] == [1, 1]


def test_custom_follower_steers_toward_the_goal_most_nearly_ahead(examples_importable):
    from examples.custom_follower import make

    f = make(truck.DEFAULT_GOALS, FollowerConfig(), np.random.SeedSequence(0))
    assert isinstance(f, Follower)

    def act(heading: float, position=(0.0, 0.0)) -> tuple[float, float]:
        obs = FollowerObservation(np.array(position), heading, 0.0, step=0)
        return f.act(obs)

    steer, speed = act(math.pi / 2)  # facing "up"
    assert f.info()["goal"] == "up" and steer == pytest.approx(0.0) and speed == 3.0
    act(0.1)  # nearly facing "right"
    assert f.info()["goal"] == "right"
    steer, _ = act(math.pi / 4 + 0.2)  # a little left of "upper_right": steer right
    assert f.info()["goal"] == "upper_right" and steer == pytest.approx(-0.2)
    steer, _ = act(-math.pi / 2)  # facing away: full lock toward the nearest bearing
    assert abs(steer) == pytest.approx(math.pi / 4)
