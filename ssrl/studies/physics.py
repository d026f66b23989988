"""The physics timestep and contact study, guarded by the fidelity tests.

Each `Setup` names every simulation option the study varies -- the physics timestep, the
integrator, the solver's iterations and tolerance, the friction cone, which geoms collide, and
`<flag>` switches -- and `apply_setup` writes all of them into a model's XML explicitly, so a
set-up builds the same model whatever `models/truck.xml` holds today. `OLD` is the set-up the
model had before this study (5 ms, every body geom touching the ground) and stays reproducible
after the default changed.

For every set-up the study measures the cost of a simulated second (bare `mj_step`, interleaved
round by round with `OLD`, medians) and each fidelity test's measured error, with the same
inputs and the same tolerances as the tests in tests/test_truck_physics.py,
tests/test_truck_task.py and tests/test_checkpoints_task.py:

    ssrl physics-study            # the whole study (~5-10 min, 2 cores)
    ssrl physics-study --quick    # 2,000 instead of 100,000 random steps

The control interval is fixed at `truck.CONTROL_TIMESTEP` (0.1 s) throughout. `CHOSEN` is the
set-up `models/truck.xml` now has (a test checks that they compile to the same model), and
`bench_physics_per_second()` is its `ssrl bench` row against `OLD`.
"""

from __future__ import annotations

import argparse
import itertools
import math
import platform
import statistics
import sys
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np
from dm_control.rl import control

from ssrl.engine.rollout import run_trial
from ssrl.engine.timing import side_by_side
from ssrl.followers.scripted import ConstantFollower, CopyFollower
from ssrl.leader import PDLeader
from ssrl.tasks import checkpoints as cp
from ssrl.tasks import truck

#: Geoms of the cart's body that are not tyres: whether they collide is a study option.
BODY_GEOMS = cp.BODY_GEOMS
TYRE_GEOMS = ("rear_left_tyre", "rear_right_tyre", "front_left_tyre", "front_right_tyre")

# The fidelity tests' tolerances, copied from the tests named beside each (unchanged there).
TOL_STEER = 1e-3  # rad, test_combination_rule_is_the_average / test_one_agent_alone_gets_half
TOL_SPEED = 1e-2  # rad/s, same tests
TOL_YAW_REL, TOL_YAW_ABS = 0.01, 1e-4  # test_yaw_rate_follows_the_bicycle_model (+ Exp2's)
TOL_SLIP_REL = 0.01  # same test, no slip
TOL_LEVEL = 1e-3  # m, test_straight_run_across_seams_stays_level and Exp2's bicycle test
TOL_SEAM_HEADING = 0.01  # rad, test_straight_run_across_seams_stays_level
TOL_SERVO = 0.05  # of the step, test_servo_step_responses_match_the_converged_simulation
SERVO_REFERENCE_TIMESTEP = 0.001  # s: the converged simulation the servo test compares with


@dataclass(frozen=True)
class Setup:
    """Every simulation option the study varies; `apply_setup` writes all of them."""

    name: str
    """The set-up's name in the study's tables."""
    timestep: float = 0.005
    """Physics timestep, s; must divide truck.CONTROL_TIMESTEP."""
    integrator: str = "implicitfast"
    """MuJoCo's integrator (Euler, implicit, implicitfast, RK4)."""
    cone: str = "pyramidal"
    """MuJoCo's friction cone: pyramidal or elliptic."""
    solver: str = "Newton"
    """MuJoCo's constraint solver: PGS, CG or Newton."""
    iterations: int = 100
    """Most solver iterations per step."""
    ls_iterations: int = 50
    """Most line-search iterations per solver iteration."""
    tolerance: float = 1e-8
    """Solver tolerance for early termination."""
    noslip_iterations: int = 0
    """Iterations of the no-slip solver after the main one (0: off)."""
    body_contact: bool = True
    """Deck and axle beams collide with the ground (tyres always do)."""
    arena_body_contact: bool | None = None
    """Body contact in Experiment 2's arena (None: as body_contact): a cart in a pit may rest on
    a pit edge with its deck or axle."""
    disable: tuple[str, ...] = ()
    """MuJoCo's <flag NAME="disable"/> switches."""

    def __post_init__(self) -> None:
        n = truck.CONTROL_TIMESTEP / self.timestep
        if not (self.timestep > 0 and abs(n - round(n)) < 1e-9):
            raise ValueError(
                f"timestep {self.timestep!r} must divide the control interval "
                f"{truck.CONTROL_TIMESTEP} s into whole physics steps"
            )
        known = {f.name.removeprefix("mjDSBL_").lower() for f in _DISABLE_BITS}
        bad = sorted(set(self.disable) - known)
        if bad:
            raise ValueError(f"unknown <flag> switch(es) {bad}; known: {sorted(known)}")

    @property
    def substeps(self) -> int:
        return round(truck.CONTROL_TIMESTEP / self.timestep)


_DISABLE_BITS = [
    getattr(mujoco.mjtDisableBit, n)
    for n in mujoco.mjtDisableBit.__members__
    if n not in ("mjNDISABLE",)
]

#: The model as it was before this study: 5 ms, implicitfast, every body geom colliding.
OLD = Setup("old: 5 ms, body contact")


def apply_setup(xml: str, setup: Setup, arena: bool = False) -> str:
    """Returns `xml` (the truck model, any arena) with every option of `setup` written in.

    `arena`: the model is Experiment 2's pitted arena (it uses `setup.arena_body_contact`).
    """
    root = ET.fromstring(xml)
    option = root.find("option")
    if option is None:
        option = ET.Element("option")
        root.insert(1, option)
    option.attrib.update(
        timestep=f"{setup.timestep:g}",
        integrator=setup.integrator,
        cone=setup.cone,
        solver=setup.solver,
        iterations=str(setup.iterations),
        ls_iterations=str(setup.ls_iterations),
        tolerance=f"{setup.tolerance:g}",
        noslip_iterations=str(setup.noslip_iterations),
    )
    for flag in option.findall("flag"):
        option.remove(flag)
    if setup.disable:
        ET.SubElement(option, "flag", {name: "disable" for name in setup.disable})
    contact = setup.body_contact
    if arena and setup.arena_body_contact is not None:
        contact = setup.arena_body_contact
    found = set()
    for geom in root.iter("geom"):
        name = geom.get("name")
        if name in BODY_GEOMS:
            # Group 4 touches the ground (1) but never the wheels (2), as in the old model.
            geom.set("contype", "4" if contact else "0")
            geom.set("conaffinity", "1" if contact else "0")
            found.add(name)
    missing = sorted(set(BODY_GEOMS) - found)
    if missing:
        raise ValueError(f"the model has no geom(s) {missing}: is it the truck model?")
    return ET.tostring(root, encoding="unicode")


def push_env(setup: Setup, time_limit: float = truck.DEFAULT_TIME_LIMIT, **task_kwargs):
    """`truck.load("push", ...)` with the model built for `setup`."""
    task = truck.Push(**task_kwargs)
    xml, assets = truck.get_model_and_assets(task.goals, task.arena_half_size)
    physics = truck.Physics.from_xml_string(apply_setup(xml, setup), assets)
    return control.Environment(
        physics, task, time_limit=time_limit, control_timestep=truck.CONTROL_TIMESTEP
    )


def arena_env(setup: Setup, **task_kwargs):
    """`checkpoints.load(...)` with the model built for `setup`."""
    task = cp.Checkpoints(**task_kwargs)
    xml, assets = cp.get_model_and_assets(task.lattice)
    physics = cp.Physics.from_xml_string(apply_setup(xml, setup, arena=True), assets)
    return control.Environment(
        physics,
        task,
        time_limit=cp.MAX_MOVES * task.segment_time_limit + 1.0,
        control_timestep=truck.CONTROL_TIMESTEP,
    )


def push_physics(setup: Setup) -> truck.Physics:
    return truck.Physics.from_xml_string(apply_setup(truck.get_model_and_assets()[0], setup))


# --- Cost -----------------------------------------------------------------------------------


_ACTION = (0.2, 3.0, 0.2, 3.0)  # the bench rows' typical control step


def _physics_runner(setup: Setup, seconds: float, arena: bool = False) -> Callable[[], None]:
    """Bare mj_step of the push model (`arena`: Experiment 2's model) for `seconds` simulated
    seconds, from a reset."""
    if arena:
        xml = apply_setup(cp.get_model_and_assets()[0], setup, arena=True)
        model = mujoco.MjModel.from_xml_string(xml)
    else:
        model = push_physics(setup).model.ptr
    data = mujoco.MjData(model)
    steps = round(seconds / truck.CONTROL_TIMESTEP)
    n_sub = setup.substeps

    def run() -> None:
        mujoco.mj_resetData(model, data)
        data.qpos[2] = truck.WHEEL_RADIUS
        data.ctrl[:] = _ACTION
        for _ in range(steps):
            mujoco.mj_step(model, data, n_sub)

    return run


def cost_per_second(
    setups: Sequence[Setup], seconds: float = 20.0, rounds: int = 9, arena: bool = False
) -> dict[str, float]:
    """Median cost in ms of one simulated second for each set-up, all interleaved round by
    round (so every set-up sees the same machine load)."""
    runs = {s.name: _physics_runner(s, seconds, arena) for s in setups}
    times: dict[str, list[float]] = {name: [] for name in runs}
    for run in runs.values():
        run()  # warm-up
    for _ in range(rounds):
        for name, run in runs.items():
            t0 = time.perf_counter()
            run()
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) / seconds * 1e3 for name, t in times.items()}


# --- Fidelity checks: the tests' inputs and tolerances, returning the measured errors ---------


@dataclass
class Check:
    name: str
    passed: bool
    measured: str  # the measured error(s), in words with units


def _settle(physics: truck.Physics, action, seconds: float = 3.0) -> None:
    physics.set_pose(0.0, 0.0, 0.0)
    physics.set_control(np.asarray(action, dtype=float))
    physics.step(round(seconds / physics.timestep()))


def check_averaging(setup: Setup) -> Check:
    """tests/test_truck_physics.py: test_combination_rule_is_the_average and
    test_one_agent_alone_gets_half."""
    physics = push_physics(setup)
    steers = (-math.pi / 4, -math.pi / 8, 0.0, math.pi / 8, math.pi / 4)
    speeds = {(0.0, 0.0), (3.0, 0.0), (1.5, 3.0), (3.0, 3.0)}
    worst_steer = worst_speed = 0.0
    cases = [
        (tl, wl, tf, wf)
        for (tl, tf), (wl, wf) in itertools.product(itertools.product(steers, steers), speeds)
    ]
    cases += [(math.pi / 4, 3.0, 0.0, 0.0), (0.0, 0.0, -math.pi / 4, 3.0)]
    for tl, wl, tf, wf in cases:
        _settle(physics, [tl, wl, tf, wf])
        worst_steer = max(worst_steer, abs(physics.steering_angle() - 0.5 * (tl + tf)))
        worst_speed = max(worst_speed, abs(physics.wheel_speed() - 0.5 * (wl + wf)))
    return Check(
        "averaging over the input grid",
        worst_steer < TOL_STEER and worst_speed < TOL_SPEED,
        f"steer {worst_steer:.1e} rad (< {TOL_STEER:g}), speed {worst_speed:.1e} rad/s "
        f"(< {TOL_SPEED:g})",
    )


def _bicycle_errors(physics, predicted_yaw: float) -> float:
    """|Omega - predicted| in units of the test's allowed error (pass: <= 1)."""
    allowed = max(TOL_YAW_REL * abs(predicted_yaw), TOL_YAW_ABS)
    return abs(physics.yaw_rate() - predicted_yaw) / allowed


def check_bicycle(setup: Setup) -> Check:
    """tests/test_truck_physics.py: test_yaw_rate_follows_the_bicycle_model (yaw and no slip)."""
    physics = push_physics(setup)
    worst_yaw = worst_slip = 0.0
    worst_yaw_rel = 0.0
    for theta in (-math.pi / 4, -0.3, -math.pi / 8, 0.1, math.pi / 8, math.pi / 4):
        for omega in (1.5, 3.0):
            _settle(physics, [theta, omega, theta, omega], seconds=4.0)
            predicted = (
                truck.WHEEL_RADIUS
                * physics.wheel_speed()
                * math.tan(physics.steering_angle())
                / truck.WHEELBASE
            )
            worst_yaw = max(worst_yaw, _bicycle_errors(physics, predicted))
            worst_yaw_rel = max(worst_yaw_rel, abs(physics.yaw_rate() / predicted - 1))
            beta = math.atan(math.tan(physics.steering_angle()) / 2)
            v = np.linalg.norm(physics.named.data.sensordata["velocimeter"][:2]) * math.cos(beta)
            rear = truck.WHEEL_RADIUS * physics.wheel_speed()
            worst_slip = max(worst_slip, abs(v / rear - 1))
    return Check(
        "yaw rate r w tan(theta)/L and no slip",
        worst_yaw <= 1 and worst_slip <= TOL_SLIP_REL,
        f"yaw {100 * worst_yaw_rel:.3f} % (< 1 %), slip {100 * worst_slip:.3f} % (< 1 %)",
    )


def check_leader_needs_follower(setup: Setup, seeds: Sequence[int] = (0, 1, 2)) -> Check:
    """tests/test_truck_physics.py: test_leader_needs_the_follower."""

    alone_ok = together_ok = n = 0
    closest_alone, slowest_together = math.inf, 0
    for seed in seeds:
        env = push_env(setup, random=seed)
        leader = PDLeader(env.task.goals, control_timestep=env.control_timestep())
        for goal in env.task.goals:
            n += 1
            alone = run_trial(env, leader, ConstantFollower(0.0, 0.0), goal)
            alone_ok += alone.status == "time_limit"
            closest_alone = min(
                closest_alone,
                float(np.hypot(*np.subtract(alone.final_position, env.task.goals[goal]))),
            )
            together = run_trial(env, leader, CopyFollower(env.task.goals), goal)
            together_ok += together.status == "goal_reached"
            slowest_together = max(slowest_together, together.steps)
    return Check(
        "Leader alone misses, with a copying partner reaches",
        alone_ok == n and together_ok == n,
        f"alone missed {alone_ok}/{n} (ends >= {closest_alone:.2f} m from the goal), "
        f"together reached {together_ok}/{n} (<= {slowest_together} of 160 steps)",
    )


def check_determinism(setup: Setup) -> Check:
    """tests/test_truck_physics.py: test_same_seed_same_trajectory_bit_for_bit."""

    def trajectory(seed: int) -> bytes:
        env = push_env(setup, random=seed)
        env.reset()
        rng = np.random.default_rng(123)
        spec = env.action_spec()
        states = []
        for _ in range(300):
            env.step(rng.uniform(spec.minimum, spec.maximum))
            states.append(env.physics.data.qpos.copy())
        return np.array(states).tobytes()

    a = trajectory(7)
    same, differs = a == trajectory(7), a != trajectory(8)
    return Check(
        "determinism",
        same and differs,
        f"same seed identical: {same}, other seed differs: {differs}",
    )


def check_long_run(setup: Setup, steps: int = 100_000) -> Check:
    """tests/test_truck_physics.py: test_long_random_run_is_finite_and_warning_free, and how
    often a geom other than a tyre touched anything (checked once per control step)."""
    env = push_env(setup, random=0)
    spec = env.action_spec()
    rng = np.random.default_rng(0)
    actions = rng.uniform(spec.minimum, spec.maximum, size=(steps, 4))
    model = env.physics.model.ptr
    tyres = {model.geom(n).id for n in TYRE_GEOMS}
    ground = model.geom("ground").id
    warnings = np.zeros_like(env.physics.data.warning.number)
    finite, other_contacts = True, 0
    ts = env.reset()
    data = env.physics.data.ptr
    for a in actions:
        ts = env.step(a)
        finite &= all(np.isfinite(v).all() for v in ts.observation.values())
        for c in data.contact[: data.ncon]:
            if {int(c.geom1), int(c.geom2)} - tyres != {ground}:
                other_contacts += 1
        if ts.last():
            warnings += env.physics.data.warning.number
            ts = env.reset()
    warnings += env.physics.data.warning.number
    named = {mujoco.mjtWarning(i).name: int(w) for i, w in enumerate(warnings) if w}
    return Check(
        f"{steps:,} random control steps",
        finite and not named,
        f"finite: {finite}, warnings: {named or 'none'}, non-tyre contacts: {other_contacts}",
    )


def step_responses(physics: truck.Physics, seconds: float = 1.0) -> dict[str, np.ndarray]:
    """The steering and wheel-speed servos' step responses seen at every control step.

    From rest, both agents step their targets at once: steering 0 -> pi/8 (speed 0), and,
    separately, wheel speed 0 -> 3 rad/s (steering 0). Returns the angle and the speed at
    t = 0.1, 0.2, ... `seconds` as fractions of the step.
    """
    n_sub = round(truck.CONTROL_TIMESTEP / physics.timestep())
    out = {}
    for name, action, read, size in (
        ("steer", (math.pi / 8, 0.0, math.pi / 8, 0.0), physics.steering_angle, math.pi / 8),
        ("drive", (0.0, 3.0, 0.0, 3.0), physics.wheel_speed, 3.0),
    ):
        physics.set_pose(0.0, 0.0, 0.0)
        physics.step(round(1.0 / physics.timestep()))  # settle onto the tyres
        physics.set_control(np.asarray(action))
        samples = []
        for _ in range(round(seconds / truck.CONTROL_TIMESTEP)):
            physics.step(n_sub)
            samples.append(read() / size)
        out[name] = np.array(samples)
    return out


def servo_step_responses(setup: Setup, seconds: float = 1.0) -> dict[str, np.ndarray]:
    """`step_responses` of the model built with `setup`."""
    return step_responses(push_physics(setup), seconds)


def settling_time(response: np.ndarray, band: float = 0.02) -> float:
    """First control instant (s) after which the response stays within `band` of 1."""
    outside = np.flatnonzero(np.abs(response - 1.0) > band)
    k = 0 if outside.size == 0 else int(outside[-1]) + 1
    return (k + 1) * truck.CONTROL_TIMESTEP if k < response.size else math.inf


def check_servos(setup: Setup) -> Check:
    """tests/test_truck_physics.py: test_servo_step_responses_match_the_converged_simulation."""
    reference = servo_step_responses(replace(setup, timestep=SERVO_REFERENCE_TIMESTEP), 2.0)
    got = servo_step_responses(setup, 2.0)
    dev = {k: float(np.max(np.abs(got[k] - reference[k]))) for k in got}
    settle = {k: settling_time(got[k]) for k in got}
    same_settling = all(settle[k] == settling_time(reference[k]) for k in got)
    return Check(
        "servo step responses",
        max(dev.values()) <= TOL_SERVO and same_settling,
        f"vs 1 ms: steer {100 * dev['steer']:.2f} %, drive {100 * dev['drive']:.2f} % of the "
        f"step (<= {100 * TOL_SERVO:g} %); 2 % settling: steer {settle['steer']:.1f} s, "
        f"drive {settle['drive']:.1f} s (converged: same: {same_settling}); overshoot steer "
        f"{100 * (got['steer'].max() - 1):.0f} %",
    )


def _run_raw(physics, action, seconds: float) -> None:
    physics.set_control(np.asarray(action, dtype=np.float64))
    for _ in range(round(seconds / physics.model.opt.timestep)):
        physics.step()


def drive_path(env, moves, lag=0):
    """The Leader with a partner copying a PD controller toward the Leader's sub-goal, or toward
    the previous one for `lag` control steps after each switch (None: forever). Returns the
    task's status, the checkpoints reached and the path (tests/test_checkpoints_task.py too)."""

    task, lattice = env.task, env.task.lattice
    goals = {str(i): xy for i, xy in enumerate(lattice.nodes)}
    leader, partner = PDLeader(goals), PDLeader(goals)
    ts = env.reset()
    node, k, since, previous = 0, 0, 0, None
    task.set_subgoal(lattice.successors[0][moves[0]])
    reached, positions = [], []
    while not ts.last():
        o = ts.observation
        h = math.atan2(o["heading"][1], o["heading"][0])
        th, om = leader.act(o["position"], h, str(task.subgoal))
        late = previous is not None and (lag is None or since < lag)
        tf, of = partner.act(o["position"], h, str(previous if late else task.subgoal))
        ts = env.step([th, om, tf, of])
        since += 1
        positions.append(ts.observation["position"].copy())
        if task.reached is not None and not ts.last():
            previous = task.reached + 0
            d = np.subtract(lattice.nodes[previous], lattice.nodes[node])
            goals["late"] = tuple(np.add(lattice.nodes[previous], d))
            partner = PDLeader(goals)
            previous = "late"
            node, k, since = task.reached, k + 1, 0
            reached.append(node)
            task.set_subgoal(lattice.successors[node][moves[k]])
    return task.status, reached, np.array(positions)


def check_pits(setup: Setup) -> Check:
    """tests/test_checkpoints_task.py: test_pit_traps_the_cart, the three episode tests
    (checkpoints, R+R into the cliff, a Follower that never notices the turn)."""
    env = arena_env(setup, random=0)
    physics = env.physics
    physics.set_pose(6.0, 0.0, 0.0)
    _run_raw(physics, [0.0, 3.0, 0.0, 3.0], 8.0)
    heights = [physics.height()]
    for steer in (0.0, 0.7, -0.7):
        _run_raw(physics, [steer, -3.0, steer, -3.0], 5.0)
        heights.append(physics.height())
    x0, x1, y0, y1 = cp.PITS["A"]
    x, y = physics.position()
    trapped = max(heights) < cp.CLIFF_DEPTH and x0 - 0.8 < x < x1 and y0 < y < y1
    lattice = env.task.lattice
    status, reached, _ = drive_path(env, [0, 2, 2])
    urr = status == "final_reached" and [lattice.nodes[n] for n in reached] == [
        (0.0, 7.0),
        (7.0, 7.0),
    ]
    status, reached, pos = drive_path(env, [2, 2, 0])
    rr = (
        status == "cliff"
        and reached == [lattice.nodes.index((7.0, 0.0))]
        and (cp.pit_at(pos[-1]) == "A" or pos[-1][0] > cp.PITS["A"][0] - 0.8)
    )
    pulled = True
    for moves in ([0, 2, 2], [2, 0, 2]):
        status, reached, pos = drive_path(env, moves, lag=None)
        x, y = pos[-1]
        side = (x > 7.5 and y < 2.5) if moves[0] == 2 else (y > 7.5 and x < 2.5)
        pulled &= status == "cliff" and len(reached) == 1 and side
        pulled &= drive_path(env, moves, lag=0)[0] == "final_reached"
    return Check(
        "Exp2 pits trap; episodes",
        trapped and urr and rr and pulled,
        f"trapped: {trapped} (highest {max(heights):.2f} m < {cp.CLIFF_DEPTH}), U+R+R final: "
        f"{urr}, R+R cliff: {rr}, never-noticing partner pulled in: {pulled}",
    )


def check_arena_ground(setup: Setup) -> Check:
    """tests/test_checkpoints_task.py: test_flat_ground_follows_the_bicycle_model and
    test_straight_run_across_seams_stays_level."""
    env = arena_env(setup, random=0)
    physics = env.physics
    worst_yaw = worst_height = 0.0
    for theta in (0.2, -0.5):
        physics.set_pose(7.0, 4.0, 0.0)
        _run_raw(physics, [theta, 3.0, theta, 3.0], 4.0)
        predicted = truck.WHEEL_RADIUS * physics.wheel_speed() * math.tan(physics.steering_angle())
        worst_yaw = max(worst_yaw, _bicycle_errors(physics, predicted / truck.WHEELBASE))
        worst_height = max(worst_height, abs(physics.height()))
    physics.set_pose(5.0, 4.0, 0.0)
    _run_raw(physics, [0.0, 3.0, 0.0, 3.0], 14.0)
    far = physics.position()[0] > 10.5
    worst_height = max(worst_height, abs(physics.height()))
    heading = abs(physics.heading())
    return Check(
        "Exp2 flat boxes: bicycle, seams",
        worst_yaw <= 1 and worst_height < TOL_LEVEL and heading < TOL_SEAM_HEADING and far,
        f"yaw error {worst_yaw:.2f} of allowed, height {1e3 * worst_height:.2f} mm "
        f"(< 1 mm), heading after seams {heading:.1e} rad (< 0.01)",
    )


def fidelity(setup: Setup, long_steps: int = 100_000) -> list[Check]:
    """Every fidelity check of the study for one set-up."""
    return [
        check_averaging(setup),
        check_bicycle(setup),
        check_leader_needs_follower(setup),
        check_determinism(setup),
        check_long_run(setup, long_steps),
        check_servos(setup),
        check_pits(setup),
        check_arena_ground(setup),
    ]


# --- The study ------------------------------------------------------------------------------

#: The set-up the model now has: the cheapest that passes every check (see BENCHMARKS.md).
#: On flat ground only the tyres collide (the body never touches it: 0 contacts in 100,000
#: random steps); in Experiment 2's arena the body keeps its contact, so a cart in a pit rests
#: on the pit's edge instead of sinking through it.
CHOSEN = Setup(
    "new: 10 ms, tyres-only contact, elliptic cone",
    timestep=0.01,
    body_contact=False,
    arena_body_contact=True,
    cone="elliptic",
)

SETUPS: tuple[Setup, ...] = (
    OLD,
    Setup("5 ms, tyres-only contact", body_contact=False),
    Setup("10 ms, body contact", timestep=0.01),
    Setup("10 ms, tyres-only contact", timestep=0.01, body_contact=False),
    Setup("20 ms, body contact", timestep=0.02),
    Setup("20 ms, tyres-only contact", timestep=0.02, body_contact=False),
    Setup(
        "10 ms, tyres-only, tolerance 1e-6, 20 iterations",
        timestep=0.01,
        body_contact=False,
        tolerance=1e-6,
        iterations=20,
        ls_iterations=10,
    ),
    Setup("10 ms, tyres-only, Euler", timestep=0.01, body_contact=False, integrator="Euler"),
    Setup("10 ms, tyres-only, elliptic cone", timestep=0.01, body_contact=False, cone="elliptic"),
    Setup(
        "10 ms, tyres-only, skip unused work",
        timestep=0.01,
        body_contact=False,
        disable=("equality", "frictionloss", "midphase"),
    ),
    CHOSEN,
    replace(CHOSEN, name="20 ms, as new", timestep=0.02),
)


@dataclass
class StudyRow:
    setup: Setup
    cost_ms: float  # ms per simulated second, Experiment 1's model
    arena_cost_ms: float  # the same in Experiment 2's arena
    checks: list[Check] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)


def run_study(
    setups: Sequence[Setup] = SETUPS, long_steps: int = 100_000, rounds: int = 9, out=None
) -> list[StudyRow]:
    """Times every set-up against `OLD` and runs every fidelity check on it, printing each."""
    out = out or sys.stdout
    timed = [OLD, *(s for s in setups if s != OLD)]  # every cost is also given against OLD's
    costs = cost_per_second(timed, rounds=rounds)
    arena_costs = cost_per_second(timed, rounds=rounds, arena=True)
    rows = []
    for s in setups:
        row = StudyRow(s, costs[s.name], arena_costs[s.name], fidelity(s, long_steps))
        rows.append(row)
        print(
            f"{s.name}: {row.cost_ms:.3f} ms per simulated second "
            f"({costs[OLD.name] / row.cost_ms:.2f}x cheaper than old; Exp2 arena "
            f"{row.arena_cost_ms:.3f} ms, {arena_costs[OLD.name] / row.arena_cost_ms:.2f}x), "
            f"{'passes all' if row.passed else 'FAILS'}",
            file=out,
            flush=True,
        )
        for c in row.checks:
            print(f"    {'ok  ' if c.passed else 'FAIL'} {c.name}: {c.measured}", file=out)
    return rows


def machine() -> str:
    import os

    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, MuJoCo {mujoco.__version__}"
    )


def bench_physics_per_second(seconds: float = 20.0, rounds: int = 9):
    """`ssrl bench` row: one simulated second of bare mj_step, chosen set-up against `OLD`,
    interleaved round by round (the ratio is the speed-up the set-up buys)."""

    new, old = _physics_runner(CHOSEN, seconds), _physics_runner(OLD, seconds)
    return side_by_side(
        f"physics per simulated second: {CHOSEN.name} vs {OLD.name}",
        new,
        old,
        seconds,
        rounds,
        "ms",
        "<= 0.5",
        scale=1e3,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ssrl physics-study", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--quick", action="store_true", help="2,000 random control steps instead of 100,000"
    )
    parser.add_argument(
        "--only", nargs="+", metavar="INDEX", type=int, help="run only these set-ups (indices)"
    )
    parser.add_argument(
        "--rounds", type=int, default=9, help="timing rounds (medians over rounds; default 9)"
    )
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    setups = list(SETUPS)
    if args.only:
        bad = [i for i in args.only if not 0 <= i < len(SETUPS)]
        if bad:
            parser.error(f"set-up index(es) {bad} out of range 0..{len(SETUPS) - 1}")
        setups = [OLD] + [SETUPS[i] for i in args.only if SETUPS[i] is not OLD]
    print(f"machine: {machine()}")
    for i, s in enumerate(SETUPS):
        if s in setups:
            print(f"[{i}] {s}")
    rows = run_study(setups, long_steps=2_000 if args.quick else 100_000, rounds=args.rounds)
    old = rows[0] if rows[0].setup == OLD else None
    print("\n| set-up | ms per simulated second (Exp1) | vs old | Exp2 arena | vs old | all pass |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        vs = f"{r.cost_ms / old.cost_ms:.2f}" if old else "-"
        vs_arena = f"{r.arena_cost_ms / old.arena_cost_ms:.2f}" if old else "-"
        failed = ", ".join(c.name for c in r.checks if not c.passed)
        print(
            f"| {r.setup.name} | {r.cost_ms:.3f} | {vs} | {r.arena_cost_ms:.3f} | {vs_arena} "
            f"| {'no: ' + failed if failed else 'yes'} |"
        )
    passing = [r for r in rows if r.passed]
    if passing:
        best = min(passing, key=lambda r: r.cost_ms)
        print(f"cheapest passing set-up: {best.setup.name} ({best.cost_ms:.3f} ms/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
