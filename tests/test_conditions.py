"""The task's conditions (`tasks.conditions`): validation, the defaults being the paper's task,
and each condition's physics against its equation."""

import math

import numpy as np
import pytest

from ssrl.tasks import checkpoints, conditions, truck
from ssrl.tasks.conditions import Conditions

STEERS = (-math.pi / 4, 0.0, math.pi / 8, math.pi / 4)


def settle(physics, action, seconds=3.0):
    physics.set_pose(0.0, 0.0, 0.0)
    physics.set_control(np.asarray(action, dtype=float))
    physics.step(round(seconds / physics.timestep()))


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("authority", 1.5),
        ("authority", -0.1),
        ("authority", math.nan),
        ("release_after", -1.0),
        ("release_clock", "segment"),
        ("release_clock", None),
        ("leader_duty", 0.0),
        ("leader_duty", 1.2),
        ("dropout_window", 0.0),
        ("yaw_rate_noise", -0.1),
        ("heading_reading_noise", math.inf),
        ("position_reading_noise", "0.1"),
        ("leader_delay", 1.5),
        ("leader_delay", -1),
        ("leader_delay", True),
    ],
)
def test_bad_values_are_refused_by_name(key, value):
    with pytest.raises(ValueError, match=key):
        truck.load("push", task_kwargs={key: value})
    with pytest.raises(ValueError, match=key):
        checkpoints.load(task_kwargs={key: value})


def test_unknown_keys_are_still_refused():
    with pytest.raises(ValueError, match="authoritee"):
        truck.load("push", task_kwargs={"authoritee": 0.5})


def test_defaults_leave_the_model_and_the_draws_alone():
    """The defaults, given or not, build the paper's model (same compiled gains, groups and
    XML) and draw nothing beyond the start pose, so a default run is the paper's bit for bit
    (also checked against the commit before the conditions: same trajectories, hashed)."""
    plain = truck.get_model_and_assets()[0]
    assert truck.get_model_and_assets(conditions=Conditions())[0] == plain
    env = truck.load("push", task_kwargs={"random": 4, **conditions.Conditions().__dict__})
    ref = truck.load("push", task_kwargs={"random": 4})
    assert not env.task._conditioned
    for e in (env, ref):
        e.reset()
        for i in range(30):
            e.step([0.3 * math.sin(i), 3.0, -0.1, 2.0])
    np.testing.assert_array_equal(env.physics.data.qpos, ref.physics.data.qpos)
    assert env.task.random.randint(10**9) == ref.task.random.randint(10**9)


@pytest.mark.parametrize("k", [0.0, 0.2, 0.8, 1.0])
def test_authority_weights_the_combination(k):
    """theta -> K theta_L + (1 - K) theta_F and omega -> K omega_L + (1 - K) omega_F, with the
    same tolerances as the averaging test (1e-3 rad, 1e-2 rad/s), and the pair's total
    stiffness and damping unchanged."""
    physics = truck.Physics.from_xml_string(
        *truck.get_model_and_assets(conditions=Conditions(authority=k))
    )
    base = truck.Physics.from_xml_string(*truck.get_model_and_assets())
    for p in (physics, base):
        p.totals = (
            p.model.actuator_gainprm[:, 0].reshape(2, 2).sum(0),
            p.model.actuator_biasprm[:, 2].reshape(2, 2).sum(0),
        )
    np.testing.assert_allclose(physics.totals, base.totals, rtol=1e-12)
    worst_steer = worst_speed = 0.0
    for tl in STEERS:
        for tf in STEERS:
            for wl, wf in ((3.0, 0.0), (1.5, 3.0), (0.0, 3.0)):
                settle(physics, [tl, wl, tf, wf])
                worst_steer = max(
                    worst_steer, abs(physics.steering_angle() - (k * tl + (1 - k) * tf))
                )
                worst_speed = max(worst_speed, abs(physics.wheel_speed() - (k * wl + (1 - k) * wf)))
    assert worst_steer < 1e-3
    assert worst_speed < 1e-2


def _run(env, action, steps):
    """Steps `env` with a constant action; per step (Leader holds, actuator forces)."""
    out = []
    for _ in range(steps):
        env.step(action)
        out.append((env.task.leader_holds, env.physics.data.actuator_force.copy()))
    return out


@pytest.mark.parametrize("load", [truck.load, checkpoints.load])
def test_show_and_release_leaves_the_follower_alone(load):
    """After T s the Leader's servos give exactly zero force (they are switched off, not told
    zero: a zero command would hold the tiller at 0 and halve the Follower's angle) and the
    cart settles at the Follower's targets alone: theta = theta_F, omega = omega_F."""
    kwargs = {"random": 0, "release_after": 1.0}
    env = load("push", task_kwargs=kwargs) if load is truck.load else load(task_kwargs=kwargs)
    env.reset()
    theta_l, theta_f, omega_f = 0.6, -0.3, 2.0
    rows = _run(env, [theta_l, 0.0, theta_f, omega_f], 80)
    held = [r for r in rows[:10]]
    assert all(h for h, _ in held) and all(np.abs(f[:2]).max() > 0.1 for _, f in held[:-1])
    released = rows[10:]
    assert not any(h for h, _ in released)
    for _, force in released:
        assert force[0] == 0.0 and force[1] == 0.0
    assert env.physics.steering_angle() == pytest.approx(theta_f, abs=1e-3)
    assert env.physics.wheel_speed() == pytest.approx(omega_f, abs=1e-2)
    # The next trial starts held again.
    env.reset()
    assert _run(env, [theta_l, 0.0, theta_f, omega_f], 1)[0][0]


def test_goal_clock_shows_each_new_goal_then_releases():
    """With release_clock "goal" the Leader takes the handle again whenever its goal changes
    (an Exp2 segment, an Exp1 mid-trial switch) and lets go T s later; the episode clock
    lets go once. Setting the goal it already has restarts nothing."""
    per = round(1.0 / truck.CONTROL_TIMESTEP)  # T = 1 s in control steps
    for clock in ("episode", "goal"):
        env = truck.load(
            "push", task_kwargs={"random": 0, "release_after": 1.0, "release_clock": clock}
        )
        env.reset()
        holds = [h for h, _ in _run(env, [0.3, 3.0, 0.0, 3.0], 15)]
        env.task.set_goal(env.task.goal)  # the same goal: not new
        holds += [h for h, _ in _run(env, [0.3, 3.0, 0.0, 3.0], 5)]
        env.task.set_goal("right")
        holds += [h for h, _ in _run(env, [0.3, 3.0, 0.0, 3.0], 15)]
        expected = [True] * per + [False] * (20 - per)
        expected += ([True] * per if clock == "goal" else [False] * per) + [False] * (15 - per)
        assert holds == expected, clock
    env = checkpoints.load(task_kwargs={"random": 0, "release_after": 0.5, "release_clock": "goal"})
    env.reset()
    env.task.set_subgoal(1)
    first = [h for h, _ in _run(env, [0.0, 2.0, 0.0, 2.0], 8)]
    env.task.set_subgoal(2)  # every segment is a new goal, and is shown
    second = [h for h, _ in _run(env, [0.0, 2.0, 0.0, 2.0], 8)]
    assert first == second == [True] * 5 + [False] * 3


def test_goal_clock_is_the_episode_clock_without_mid_trial_switches():
    """Goals that change only between trials give the same run under either clock, bit for
    bit: an Exp1 trained under one may meet an Exp2 under the other."""
    paths = []
    for clock in ("episode", "goal"):
        env = truck.load(
            "push", task_kwargs={"random": 3, "release_after": 0.7, "release_clock": clock}
        )
        path = []
        for goal in ("up", "right", "right", "upper_right"):
            env.task.set_goal(goal)
            env.reset()
            for i in range(20):
                env.step([0.4, 3.0, 0.1 * math.sin(i), 2.5])
                path.append(env.physics.data.qpos.copy())
        paths.append(np.array(path))
    np.testing.assert_array_equal(*paths)


def test_dropouts_follow_the_duty_cycle_and_the_trial_seed():
    duty, window = 0.4, 0.5
    env = truck.load(
        "push", task_kwargs={"random": 0, "leader_duty": duty, "dropout_window": window}
    )
    per_step = round(window / truck.CONTROL_TIMESTEP)
    schedules = {}
    for seed in (11, 12, 11):
        env.task.random.seed(seed)
        env.reset()
        rows = _run(env, [0.4, 3.0, 0.0, 3.0], 100)
        holds = np.array([h for h, _ in rows])
        for h, force in rows:
            assert (force[:2] == 0.0).all() != h  # no force exactly when released
        # Constant within each window.
        assert (holds.reshape(-1, per_step) == holds[::per_step, None]).all()
        schedules.setdefault(seed, []).append(holds)
    np.testing.assert_array_equal(*schedules[11])  # the same trial seed, the same drop-outs
    assert not np.array_equal(schedules[11][0], schedules[12][0])
    # The fraction of windows held, over many trials: binomial, 4 sd.
    fractions = []
    for seed in range(200):
        env.task.random.seed(seed)
        env.reset()
        state = env.task._conditions
        fractions += [state.holding(i * window) for i in range(20)]
    n = len(fractions)
    assert abs(np.mean(fractions) - duty) < 4 * math.sqrt(duty * (1 - duty) / n)


def test_sensor_noise_statistics_and_seeding():
    """The Follower's reading minus the true one: mean 0 and the stated sd per channel (4000
    readings: 4 standard errors on the mean, 6 % on the sd), the same per trial seed; the
    Leader's, the reward's and the observation's state stays the true one."""
    levels = {k: 10 * v for k, v in conditions.TYPICAL_NOISE.items()}
    env = truck.load("push", task_kwargs={"random": 0, **levels})
    diffs, first = [], {}
    for seed in range(40):
        env.task.random.seed(seed % 20)
        env.reset()
        trial = []
        for i in range(100):
            true = env.task.cart_reading(env.physics)
            seen = env.task.follower_reading(env.physics)
            assert seen == env.task.follower_reading(env.physics)  # one draw per step
            obs = env.task.get_observation(env.physics)
            assert obs["position"][0] == true[0]
            h_true, h_seen = math.atan2(true[3], true[2]), math.atan2(seen[3], seen[2])
            trial.append(
                (
                    seen[0] - true[0],
                    seen[1] - true[1],
                    truck.wrap_angle(h_seen - h_true),
                    seen[4] - true[4],
                )
            )
            env.step([0.5 * math.sin(i / 7), 3.0, 0.0, 3.0])
        if seed % 20 in first:
            np.testing.assert_array_equal(first[seed % 20], trial)
        else:
            first[seed % 20] = trial
        diffs += trial
    d = np.array(diffs)
    sd = np.array(
        [
            levels["position_reading_noise"],
            levels["position_reading_noise"],
            levels["heading_reading_noise"],
            levels["yaw_rate_noise"],
        ]
    )
    n = len(d)
    assert (np.abs(d.mean(0)) < 4 * sd / math.sqrt(n)).all()
    np.testing.assert_allclose(d.std(0), sd, rtol=0.06)
    # Independent readings: no correlation from one step to the next.
    lag = [np.corrcoef(d[:-1, j], d[1:, j])[0, 1] for j in range(4)]
    assert np.abs(lag).max() < 0.06


def test_leader_delay_shifts_the_leaders_command():
    env = truck.load("push", task_kwargs={"random": 0, "leader_delay": 3})
    env.reset()
    sent = []
    for i in range(10):
        a = [0.1 * i, 3.0, -0.2, 1.0]
        env.step(a)
        sent.append(a)
        ctrl = env.physics.data.ctrl
        expected = sent[i - 3][:2] if i >= 3 else [0.0, 0.0]
        np.testing.assert_allclose(ctrl[:2], expected)
        np.testing.assert_allclose(ctrl[2:], a[2:])  # the Follower's own is never late


def test_stepper_gives_the_follower_the_noisy_view_and_the_leader_the_truth():
    from ssrl.engine.stepper import Stepper
    from ssrl.leader import PDLeader

    env = truck.load("push", task_kwargs={"random": 0, "position_reading_noise": 0.5})
    stepper = Stepper(env, PDLeader(truck.DEFAULT_GOALS))
    assert stepper.noisy and stepper.lean
    stepper.reset()
    twin = PDLeader(truck.DEFAULT_GOALS)
    twin.reset()
    for t in range(5):
        true = env.task.cart_reading(env.physics)
        obs = stepper.observe(t)
        assert obs.position[0] != true[0]  # the Follower's view is the noisy one
        assert obs.position[0] == env.task.follower_reading(env.physics)[0]
        expected = twin.act(true[:2], math.atan2(true[3], true[2]), "up")
        stepper.step(obs, "up", (0.0, 3.0))
        np.testing.assert_allclose(env.physics.data.ctrl[:2], expected)  # by the true pose


def test_experiment_configs_take_checked_task_kwargs(tmp_path):
    from ssrl.config import ConfigError, from_dict, to_dict
    from ssrl.experiments.exp1 import Exp1Config, make_env, run_exp1
    from ssrl.experiments.exp2 import Exp2Config
    from ssrl.storage import read_json

    assert Exp1Config().task_kwargs == {} and Exp2Config().task_kwargs == {}
    for cls in (Exp1Config, Exp2Config):
        with pytest.raises(ConfigError, match=r"task_kwargs.*authority"):
            cls(task_kwargs={"authority": 2.0})
        with pytest.raises(ConfigError, match=r"task_kwargs.*'goal'"):
            cls(task_kwargs={"goal": "up"})  # the experiment sets its goals itself
    # An old config (no task_kwargs) loads as the paper's task.
    old = to_dict(Exp1Config())
    del old["task_kwargs"]
    assert from_dict(Exp1Config, old) == Exp1Config()
    config = Exp1Config(
        schedule=("up",),
        trials_per_phase=2,
        followers=("reactive",),
        task_kwargs={"release_after": 0.0},
    )
    assert make_env(config).task.conditions.release_after == 0.0
    run_exp1(config, tmp_path / "run", workers=1, figures=False, quiet=True)
    written = read_json(tmp_path / "run" / "config.json")["config"]
    assert written["task_kwargs"] == {"release_after": 0.0}
    assert from_dict(Exp1Config, written) == config
