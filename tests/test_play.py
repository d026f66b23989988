"""Play sessions without a browser: messages, recording, fluency, exact replay, bounded memory."""

from __future__ import annotations

import csv
import json
import math
import tracemalloc

import numpy as np
import pytest

from ssrl.config import ConfigError
from ssrl.play import fluency, protocol
from ssrl.play.engine import read_steps
from ssrl.play.replay import read_play_trials, replay_play_trial
from ssrl.play.session import (
    MAX_SPEED,
    MAX_STEER,
    PlayConfig,
    PlaySession,
    person_command,
)

# -- messages ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, words",
    [
        ("{not json", "not JSON"),
        ("NaN", "not JSON"),
        ("[1, 2]", "JSON object"),
        ('{"type": "jump"}', "unknown message type 'jump'"),
        ('{"type": "key", "key": "space", "down": true}', "unknown key 'space'"),
        ('{"type": "key", "key": "up", "down": 1}', "'down' must be true or false, got 1"),
        ('{"type": "key", "key": "up", "down": true, "seq": -1}', "'seq'"),
        ('{"type": "key", "key": "up", "down": true, "seq": 1.5}', "'seq'"),
        (
            '{"type": "stick", "steer": 1.5, "push": 0}',
            "'steer' must be a number in [-1, 1], got 1.5",
        ),
        ('{"type": "stick", "steer": "0", "push": 0}', "got '0'"),
        ('{"type": "stick", "steer": 0, "push": Infinity}', "not JSON"),
        ('{"type": "stick", "steer": 0}', "needs 'push'"),
        ('{"type": "start", "goal": "up"}', "no field(s) ['goal']"),
        ('{"type": "hello", "role": "admin"}', "unknown role 'admin'"),
    ],
)
def test_bad_messages_are_refused_with_what_is_wrong(text, words):
    with pytest.raises(protocol.ProtocolError) as e:
        protocol.parse_message(text)
    assert words in str(e.value)


def test_good_messages_and_size_limit():
    assert protocol.parse_message('{"type":"key","key":"left","down":true,"seq":3}') == (
        protocol.Key("left", True, 3)
    )
    assert protocol.parse_message('{"type":"stick","steer":-1,"push":0.5}') == protocol.Stick(
        -1.0, 0.5
    )
    assert protocol.parse_message('{"type":"start"}') == protocol.Start()
    big = json.dumps({"type": "start", "pad": "x" * protocol.MAX_MESSAGE_BYTES})
    with pytest.raises(protocol.ProtocolError, match="bytes; at most"):
        protocol.parse_message(big)
    with pytest.raises(protocol.ProtocolError, match="binary"):
        protocol.parse_message(b"{}")


def test_rate_limiter_refuses_a_flood_and_recovers():
    now = [0.0]
    rl = protocol.RateLimiter(rate=10, burst=5, clock=lambda: now[0])
    assert [rl.allow() for _ in range(7)] == [True] * 5 + [False] * 2
    now[0] += 0.35  # 3.5 tokens back
    assert [rl.allow() for _ in range(4)] == [True] * 3 + [False]
    assert rl.refused == 3


# -- the person's command ---------------------------------------------------------------


def test_person_command_from_keys_and_stick():
    assert person_command(0) == (0.0, 0.0)
    assert person_command(1 | 4) == (MAX_STEER, MAX_SPEED)  # left + up
    assert person_command(2 | 8) == (-MAX_STEER, -MAX_SPEED)  # right + down
    assert person_command(1 | 2) == (0.0, 0.0)  # both sides cancel
    assert person_command(0, (0.5, -1.0)) == (0.5 * MAX_STEER, -MAX_SPEED)
    assert person_command(4, (1.0, -1.0)) == (0.0, MAX_SPEED)  # held keys win


def test_config_is_checked():
    with pytest.raises(ConfigError, match="schedule"):
        PlayConfig(schedule="random")
    with pytest.raises(ConfigError, match="unknown follower"):
        PlayConfig(follower="no such")
    with pytest.raises(ConfigError, match="mid_trial_steps"):
        PlayConfig(schedule="mid", time_limit=2.0)


# -- sessions ---------------------------------------------------------------------------


def play(session: PlaySession, keys_at, trials: int = 1, stop_after: int | None = None):
    """Plays `trials` trials with held keys keys_at(trial, step); rows."""
    rows = []
    for _ in range(trials):
        session.start_trial()
        t = 0
        while True:
            keys = keys_at(session.trial, t)
            row = session.step(keys, person_command(keys))
            t += 1
            if row is not None:
                rows.append(row)
                break
            if stop_after is not None and t >= stop_after:
                return rows
    return rows


def zigzag(trial: int, t: int) -> int:
    return 4 | (1 if (t // 7 + trial) % 2 else 2)


def test_session_folder_replays_bit_for_bit(tmp_path):
    out = tmp_path / "session"
    s = PlaySession(PlayConfig(schedule="mid", time_limit=4.0, mid_trial_steps=(5, 20)), out)
    rows = play(s, zigzag, trials=3)
    s.close()
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == [
        "config.json",
        "follower_ssrl.npz",
        "steps_ssrl",
        "summary.json",
        "trials.csv",
    ]
    assert [r["trial"] for r in read_play_trials(out)] == [0, 1, 2]
    st = read_steps(out, "ssrl")
    for trial, row in enumerate(rows):
        a, b = st["step_offsets"][trial : trial + 2]
        # The person's commands are recorded as applied: theta_L follows the held keys.
        keys = st["keys"][a:b]
        want = np.where(keys & 1, MAX_STEER, 0.0) - np.where(keys & 2, MAX_STEER, 0.0)
        assert np.array_equal(st["leader_action"][a:b, 0], want)
        r = replay_play_trial(out, trial)
        assert r.steps == row["steps"]
        assert np.array_equal(r.path, r.recorded_path)  # every bit, float64
        assert r.path[-1].tolist() == [row["final_x"], row["final_y"]]
    # A replay that fed other commands would not match: the check can fail.
    with np.load(next((out / "steps_ssrl").iterdir())) as z:
        assert "step.leader_action" in z.files


def test_mid_trial_switch_changes_the_persons_goal_only(tmp_path):
    s = PlaySession(PlayConfig(schedule="mid", time_limit=3.0, mid_trial_steps=(5, 10)), tmp_path)
    row = play(s, lambda trial, t: 4)[0]
    s.close()
    st = read_steps(tmp_path, "ssrl")
    goals = st["leader_goal"]
    switch = row["switch_step"]
    assert goals[switch] != goals[switch - 1] and len(set(goals[:switch])) == 1
    assert row["first_goal"] != row["leader_goal"]


def test_free_play_ends_at_any_goal(tmp_path):
    s = PlaySession(PlayConfig(schedule="free", time_limit=30.0), tmp_path)
    # Straight ahead (+y) reaches "up", with no goal ever set for the person.
    row = play(s, lambda trial, t: 4)[0]
    s.close()
    assert row["status"] == "goal_reached" and row["leader_goal"] == "up"
    assert row["detection_delay"] == ""


def test_a_trial_ended_early_is_kept(tmp_path):
    s = PlaySession(PlayConfig(time_limit=5.0), tmp_path)
    play(s, zigzag, trials=1, stop_after=12)
    assert s.running
    row = s.end_trial("disconnected")
    assert row["status"] == "disconnected" and row["steps"] == 12
    # Already on disk, before the session closes.
    lines = list(csv.DictReader((tmp_path / "trials.csv").open()))
    assert lines[0]["status"] == "disconnected" and lines[0]["follower"] == "ssrl"
    r = replay_play_trial(tmp_path, 0)
    assert np.array_equal(r.path, r.recorded_path) and r.steps == 12
    s.close()


def test_close_mid_trial_writes_it_as_interrupted(tmp_path):
    s = PlaySession(PlayConfig(time_limit=5.0), tmp_path)
    play(s, zigzag, stop_after=5)
    s.close()
    assert read_play_trials(tmp_path)[0]["status"] == "interrupted"


def test_a_folder_with_files_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not empty"):
        PlaySession(PlayConfig(), tmp_path)
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_a_listening_follower_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="never sent to the Follower"):
        PlaySession(PlayConfig(follower="oracle"), tmp_path)


def test_nothing_is_written_outside_the_session_folder(tmp_path, monkeypatch):
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    s = PlaySession(PlayConfig(time_limit=2.0), tmp_path / "session")
    play(s, zigzag, trials=2)
    s.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cwd", "session"]
    assert list(work.iterdir()) == []


def test_memory_stays_bounded_over_many_trials(tmp_path):
    s = PlaySession(PlayConfig(follower="single", time_limit=8.0), tmp_path)
    play(s, zigzag, trials=3)  # warm: buffers, caches, the Follower's tables
    tracemalloc.start()
    play(s, zigzag, trials=3)
    first, _ = tracemalloc.get_traced_memory()
    play(s, zigzag, trials=20)
    second, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    s.close()
    assert s.writer.pending == 0 and s.buffer.capacity <= 81
    # Each trial keeps only its row (for the summary and trials.csv, about 2 kB); its 80
    # steps of records (over 6 kB as arrays) are on disk, not in memory.
    assert second - first < 20 * 4000, (first, second)


# -- fluency ------------------------------------------------------------------------------


def test_fluency_measures_against_hand_counts():
    arrays = {
        # person: push, push, idle, push; Follower: idle, push, push, push
        "leader_action": np.array([[0.5, 3.0], [0.5, 3.0], [0.0, 0.0], [-0.5, 3.0]]),
        "action": np.array([[0.5, 0.0], [-0.5, 3.0], [0.0, 3.0], [-0.5, 3.0]]),
        "goal": np.array([0, 0, 1, 1]),
        "leader_goal": np.array([0, 1, 1, 1]),
    }
    f = fluency.trial_fluency(arrays, 0.1, switch_step=1)
    assert f["disagreement"] == pytest.approx(0.25)
    assert f["push_disagreement"] == pytest.approx(1.5)
    assert (f["leader_push"], f["follower_push"], f["both_push"], f["neither_push"]) == (
        pytest.approx(0.1),
        pytest.approx(0.1),
        pytest.approx(0.2),
        0.0,
    )
    assert f["detection_delay"] == 1.0  # switch at step 1, the Follower's goal right at step 2
    arrays["goal"] = np.array([0, 0, 0, 0])
    assert math.isinf(fluency.trial_fluency(arrays, 0.1, switch_step=1)["detection_delay"])


def test_ssrl_report_reads_a_play_session(tmp_path):
    """A play session is a run folder the rest of the project reads: `ssrl report` tabulates it."""
    from ssrl.experiments.report import report

    s = PlaySession(PlayConfig(schedule="free", time_limit=30.0), tmp_path / "alice")
    play(s, lambda trial, t: 4)  # straight ahead reaches "up"
    s.close()
    printed = report([tmp_path / "alice"])
    row = next(line for line in printed.splitlines() if line.startswith("| alice |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[:4] == ["alice", "ssrl", "1", "1.00"]
    assert cells[-1] == "-"  # free play: no goal switch, so no detection delay
