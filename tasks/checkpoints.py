"""Experiment 2's arena (paper section 5.3, Fig. 9 bottom): checkpoints, a final goal, two cliffs.

The same cart as `tasks/truck.py` (its model, actuators, cameras and accessors) on a different
ground. The checkpoints are the lattice of nodes reachable from the start S = (0, 0) by the
three moves of Experiment 1, with exactly its offsets,

    up U = (0, 7),   upper_right UR = (7 cos 45 deg, 7 sin 45 deg),   right R = (7, 0),

kept while they lie in the box [0, 14] x [0, 7] and the final goal can still be reached from
them (which leaves only the U/R grid: UR has irrational coordinates). So at every checkpoint
the three candidate sub-goals sit where Experiment 1's goals sit relative to its start, and
the Follower's Exp1 Q-tables and predictors apply in the checkpoint's frame. The final goal
F = (14, 7) is three moves away by R+R+U, R+U+R and U+R+R. The move UR is never legal for the
Leader; it stays one of the Follower's three internal goals, so a Follower can believe in it.

Cliffs are real pits: the ground is a few coplanar boxes whose tops are at z = 0, leaving two
rectangular holes, with a dark red pit floor 0.8 m below. A cart that drives into one falls and
cannot climb out (the walls are 0.8 m, the wheels 0.15 m in radius). Pit A lies just past the
checkpoint (7, 0) in the direction "right", pit B just past (0, 7) in the direction "up": a
Leader that goes R then R drives into A, and a Follower that keeps pushing toward the previous
direction after the Leader turned at (7, 0) or (0, 7) pulls the cart into the pit.

The active goal is the Leader's current sub-goal, set with `set_subgoal(node)`. Reaching a
checkpoint that is not final does not end the episode: the task records it (`reached` becomes
the node) and the runner picks the next sub-goal while the cart keeps moving. The episode ends
(discount 0) on the final goal, in a cliff (cart centre below `CLIFF_DEPTH`, or its front
axle over a pit: from there it slides in whatever the agents do), on leaving the
arena, or when a sub-goal has not been reached within `segment_time_limit` s.
"""

from __future__ import annotations

import collections
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from dm_control.rl import control
from dm_control.suite import base
from dm_control.utils import containers

from ssrl.models import model_path
from ssrl.tasks import truck
from ssrl.tasks.conditions import NAMES as CONDITIONS
from ssrl.tasks.conditions import Conditions, ConditionState, edit_model

MOVES: dict[str, tuple[float, float]] = dict(truck.DEFAULT_GOALS)  # name -> (dx, dy), m
MOVE_NAMES = tuple(MOVES)  # ("up", "upper_right", "right")
START = (0.0, 0.0)
FINAL_GOAL = (14.0, 7.0)
LATTICE_BOX = ((0.0, 14.0), (0.0, 7.0))  # x and y ranges that keep a node in the lattice
# Pits as (x_min, x_max, y_min, y_max), m. The near edge is 2.5 m past the checkpoint, about 3 m
# past where the cart enters its 1 m radius and the Leader turns: a team that turns together
# clears it, also along the wide (~2.4 m radius) turns Exp1-trained Followers make; one whose
# Follower keeps pushing toward the previous direction for more than a few seconds (0.45
# m/s) does not. Each pit reaches 2 m to the side the turn goes, so a late, wide turn still
# ends in it.
PITS: dict[str, tuple[float, float, float, float]] = {
    "A": (9.5, 12.0, -1.5, 2.0),
    "B": (-1.5, 2.0, 9.5, 12.0),
}
PIT_DEPTH = 0.8  # m, the pit floor below the ground
# m: the cart centre below this is in a cliff. At -0.1 the front axle hangs over the edge; from
# there the cart slides in even at full reverse (measured), so it is already trapped.
CLIFF_DEPTH = -0.1
# m from C to the front axle: once that point is over a pit the front wheels are dropping and
# the cart slides in even at full reverse (measured from 2 cm past the edge), so it counts as in.
FRONT_AXLE = 0.5
ARENA = ((-3.0, 17.0), (-3.0, 13.0))  # leaving this rectangle ends the episode
SEGMENT_TIME_LIMIT = 20.0  # s per sub-goal: a segment starts up to 8 m from its sub-goal
MAX_MOVES = 3  # no path in the lattice is longer
GOAL_RADIUS = truck.GOAL_RADIUS
BODY_GEOMS = ("deck", "rear_axle_beam", "front_axle_beam")  # the cart's geoms that are no tyre
_NODE_DECIMALS = 6

SUITE = containers.TaggedTasks()


@dataclass(frozen=True)
class Lattice:
    """The checkpoint graph: nodes (positions), legal moves and where they lead."""

    nodes: tuple[tuple[float, float], ...]  # node 0 is the start
    final: int  # index of the final goal
    successors: tuple[tuple[int, ...], ...]  # [node][move] -> node index, -1 if masked

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    def legal(self, node: int) -> list[int]:
        """Moves (indices into MOVE_NAMES) that keep the cart on the lattice."""
        return [a for a, n in enumerate(self.successors[node]) if n >= 0]

    def nearest(self, position: Sequence[float]) -> int:
        d = [math.hypot(position[0] - x, position[1] - y) for x, y in self.nodes]
        return int(np.argmin(d))

    def pit_of(self, node: int) -> str | None:
        return pit_at(self.nodes[node])


def pit_at(point: Sequence[float]) -> str | None:
    for name, (x0, x1, y0, y1) in PITS.items():
        if x0 <= point[0] <= x1 and y0 <= point[1] <= y1:
            return name
    return None


def build_lattice(
    start: Sequence[float] = START,
    final: Sequence[float] = FINAL_GOAL,
    box: tuple[tuple[float, float], tuple[float, float]] = LATTICE_BOX,
) -> Lattice:
    """Breadth-first over the three moves from `start`, keeping nodes inside `box`."""
    (bx0, bx1), (by0, by1) = box
    eps = 1e-6

    def key(p):
        return (round(p[0], _NODE_DECIMALS), round(p[1], _NODE_DECIMALS))

    nodes = [key(start)]
    index = {nodes[0]: 0}
    succ: list[list[int]] = []
    i = 0
    while i < len(nodes):
        x, y = nodes[i]
        row = []
        final_here = math.hypot(x - final[0], y - final[1]) < eps
        for dx, dy in MOVES.values():
            p = key((x + dx, y + dy))
            inside = bx0 - eps <= p[0] <= bx1 + eps and by0 - eps <= p[1] <= by1 + eps
            if final_here or not inside:
                row.append(-1)  # the final goal ends the episode; outside the box is masked
                continue
            if p not in index:
                index[p] = len(nodes)
                nodes.append(p)
            row.append(index[p])
        succ.append(row)
        i += 1
    fk = key(final)
    if fk not in index:
        raise ValueError(f"final goal {tuple(final)} is not on the lattice")
    # Keep only checkpoints from which the final goal can still be reached: a dead end would
    # only teach the Leader that giving up costs less than a cliff.
    good = {index[fk]}
    grew = True
    while grew:
        grew = False
        for i, row in enumerate(succ):
            if i not in good and any(n in good for n in row):
                good.add(i)
                grew = True
    keep = [i for i in range(len(nodes)) if i in good]
    new = {old: k for k, old in enumerate(keep)}
    successors = tuple(tuple(new.get(n, -1) for n in succ[i]) for i in keep)
    return Lattice(tuple(nodes[i] for i in keep), new[index[fk]], successors)


def _ground_boxes(
    arena: tuple[tuple[float, float], tuple[float, float]], pits: Sequence[Sequence[float]]
) -> list[tuple[float, float, float, float]]:
    """Rectangles covering `arena` except the pits: vertical strips cut at every pit edge."""
    (ax0, ax1), (ay0, ay1) = arena
    xs = sorted({ax0, ax1, *(v for p in pits for v in p[:2] if ax0 < v < ax1)})
    out = []
    for x0, x1 in zip(xs, xs[1:], strict=False):
        xm = 0.5 * (x0 + x1)
        holes = sorted((p[2], p[3]) for p in pits if p[0] < xm < p[1])
        y = ay0
        for h0, h1 in holes:
            if h0 > y:
                out.append((x0, x1, y, h0))
            y = max(y, h1)
        if y < ay1:
            out.append((x0, x1, y, ay1))
    return out


def get_model_and_assets(
    lattice: Lattice | None = None, margin: float = 4.0, conditions: Conditions | None = None
) -> tuple[str, dict[str, bytes]]:
    """The truck model on pitted ground, with checkpoint, final-goal and pit markers;
    `conditions` as in `truck.get_model_and_assets`."""
    lattice = lattice or build_lattice()
    root = ET.parse(model_path("truck.xml")).getroot()
    edit_model(root, conditions or Conditions())
    worldbody = root.find("worldbody")
    # The body collides here (it never can on flat ground, so truck.xml leaves it out): a cart
    # in a pit rests on the pit's edge with its deck or axle instead of sinking through it.
    # Group 4 touches the ground (1) but never the wheels (2).
    for name in BODY_GEOMS:
        geom = worldbody.find(f".//geom[@name='{name}']")
        geom.set("contype", "4")
        geom.set("conaffinity", "1")
    plane = worldbody.find("geom[@name='ground']")
    friction = plane.get("friction")
    worldbody.remove(plane)
    asset = root.find("asset")
    ET.SubElement(asset, "material", name="pit", rgba="0.45 0.05 0.05 1")
    (ax0, ax1), (ay0, ay1) = ARENA
    ground = ((ax0 - margin, ax1 + margin), (ay0 - margin, ay1 + margin))
    # Half-thickness: deep enough that the cart never sees the box bottoms, no deeper than the
    # pit floor, so the walls of a pit are the box sides.
    h = PIT_DEPTH / 2
    insert_at = 1  # after the light, before the cameras and the cart
    for i, (x0, x1, y0, y1) in enumerate(_ground_boxes(ground, list(PITS.values()))):
        g = ET.Element(
            "geom",
            name=f"ground_{i}",
            type="box",
            pos=f"{(x0 + x1) / 2:.6g} {(y0 + y1) / 2:.6g} {-h:g}",
            size=f"{(x1 - x0) / 2:.6g} {(y1 - y0) / 2:.6g} {h:g}",
            material="ground",
            contype="1",
            conaffinity="1",
            friction=friction,
        )
        worldbody.insert(insert_at + i, g)
    half = max(ground[0][1] - ground[0][0], ground[1][1] - ground[1][0])
    worldbody.insert(
        insert_at,
        ET.Element(
            "geom",
            name="pit_floor",
            type="plane",
            pos=f"{(ax0 + ax1) / 2:g} {(ay0 + ay1) / 2:g} {-PIT_DEPTH:g}",
            size=f"{half:g} {half:g} 0.1",
            material="pit",
            contype="1",
            conaffinity="1",
            friction=friction,
        ),
    )
    for k, (x, y) in enumerate(lattice.nodes):
        final = k == lattice.final
        rgba = "0.95 0.75 0.1 0.5" if final else "0.3 0.75 0.35 0.35"
        ET.SubElement(
            worldbody,
            "site",
            name=f"checkpoint_{k}",
            type="cylinder",
            pos=f"{x:.6g} {y:.6g} 0.005",
            size=f"{GOAL_RADIUS:g} 0.005",
            rgba=rgba,
        )
    cx, cy = (ax0 + ax1) / 2, (ay0 + ay1) / 2
    ET.SubElement(
        worldbody,
        "camera",
        name="lattice_top",
        pos=f"{cx:g} {cy:g} 30",
        xyaxes="1 0 0 0 1 0",
        fovy="45",
    )
    return ET.tostring(root, encoding="unicode"), {}


class Physics(truck.Physics):
    """The cart's accessors plus its height, which says whether it fell into a pit."""

    def height(self) -> float:
        """Height in m of the cart centre C (on the ground: 0)."""
        return float(self._sensor("position")[2])


class Checkpoints(base.Task):
    """Push the cart through checkpoints to the final goal; both agents' actions in one 4-vector.

    The runner sets the Leader's sub-goal (`set_subgoal(node)`); `reached` is the node last
    reached (or None) and `status` says how the episode ended: "final_reached", "cliff",
    "left_arena", "time_limit" (a sub-goal not reached in time), "unstable".
    """

    def __init__(
        self,
        lattice: Lattice | None = None,
        kappa: float = truck.DEFAULT_KAPPA,
        position_noise: float = 0.1,
        heading_noise: float = 0.05,
        segment_time_limit: float = SEGMENT_TIME_LIMIT,
        random: np.random.RandomState | int | None = None,
        **conditions,
    ) -> None:
        """`conditions`: `tasks.conditions.Conditions` by keyword, as for `truck.Push`; the
        episode's time (release_after, the drop-out windows) counts from its start."""
        self.lattice = lattice or build_lattice()
        self.conditions = Conditions(**conditions)
        self._conditions = ConditionState(self.conditions)
        self._conditioned = self.conditions != Conditions()
        if not (math.isfinite(segment_time_limit) and segment_time_limit > 0):
            raise ValueError(f"segment_time_limit must be > 0, got {segment_time_limit!r}")
        self.kappa = float(kappa)
        self.position_noise = float(position_noise)
        self.heading_noise = float(heading_noise)
        self.segment_time_limit = float(segment_time_limit)
        self._node_xy = np.array(self.lattice.nodes)
        self.subgoal = 0
        self.reached: int | None = None
        self.status = "running"
        self._segment_start = 0.0
        self._time = 0.0
        super().__init__(random=random)

    def set_subgoal(self, node: int) -> None:
        """Makes `node` the Leader's active goal; its time limit starts now."""
        if not 0 <= node < self.lattice.n_nodes:
            raise ValueError(f"node {node!r} is not on the lattice ({self.lattice.n_nodes} nodes)")
        self.subgoal = int(node)
        self.reached = None
        self._segment_start = self._time
        self._conditions.new_goal()  # a segment: with release_clock "goal" the Leader shows it

    def initialize_episode(self, physics: Physics) -> None:
        r = self.random
        dx, dy = r.uniform(-self.position_noise, self.position_noise, size=2)
        dh = r.uniform(-self.heading_noise, self.heading_noise)
        sx, sy = self.lattice.nodes[0]
        physics.set_pose(sx + dx, sy + dy, truck.START_HEADING + dh)
        if self._conditioned:  # drawn after the start pose, so its draws stay the paper's
            self._conditions.begin(r, physics)
        self.status = "running"
        self.reached = None
        self._time = self._segment_start = physics.data.time
        super().initialize_episode(physics)

    def action_spec(self, physics: Physics):
        return truck.Push.action_spec(self, physics)

    def before_step(self, action: np.ndarray, physics: Physics) -> None:
        truck.Push.before_step(self, action, physics)

    def after_step(self, physics: Physics) -> None:
        self._time = physics.data.time
        truck.Push.after_step(self, physics)

    leader_holds = truck.Push.leader_holds
    cart_reading = truck.Push.cart_reading
    follower_reading = truck.Push.follower_reading

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        """Cart sensors only (what truck.Push reports, less the goals, plus the height)."""
        sd = physics._raw_data.sensordata
        sl = physics._slices
        a = sl["position"][0]
        fx, fy = sd[sl["forward"][0] : sl["forward"][0] + 2]
        h = math.atan2(fy, fx)
        obs = collections.OrderedDict()
        obs["position"] = sd[a : a + 2].copy()
        obs["height"] = sd[a + 2 : a + 3].copy()
        obs["heading"] = np.array([math.cos(h), math.sin(h)])
        obs["yaw_rate"] = sd[sl["gyro"][0] + 2 : sl["gyro"][0] + 3].copy()
        obs["steering_angle"] = sd[slice(*sl["steering_angle"])].copy()
        obs["wheel_speed"] = sd[slice(*sl["wheel_speed"])].copy()
        return obs

    def _subgoal_distance(self, physics: Physics) -> float:
        return physics.distance_to(self._node_xy[self.subgoal])

    def get_reward(self, physics: Physics) -> float:
        """Eq. 19 for the active sub-goal (the Leader's planner has its own reward)."""
        return truck.goal_reward(self._subgoal_distance(physics), self.kappa)

    def get_termination(self, physics: Physics) -> float | None:
        p = physics._sensor("position")
        if not np.isfinite(p).all():
            self.status = "unstable"
            return 0.0
        f = physics.heading_vector()
        front = (p[0] + FRONT_AXLE * f[0], p[1] + FRONT_AXLE * f[1])
        if p[2] < CLIFF_DEPTH or pit_at(front) is not None:
            self.status = "cliff"
            return 0.0
        (ax0, ax1), (ay0, ay1) = ARENA
        if not (ax0 < p[0] < ax1 and ay0 < p[1] < ay1):
            self.status = "left_arena"
            return 0.0
        if self._subgoal_distance(physics) < GOAL_RADIUS:
            self.reached = self.subgoal
            if self.subgoal == self.lattice.final:
                self.status = "final_reached"
                return 0.0
            return None  # a checkpoint: the runner picks the next sub-goal
        if self._time - self._segment_start >= self.segment_time_limit - 1e-9:
            self.status = "time_limit"
            return 0.0
        return None


def make_environment(
    random: np.random.RandomState | int | None = None,
    segment_time_limit: float = SEGMENT_TIME_LIMIT,
    environment_kwargs: dict | None = None,
    **task_kwargs,
) -> control.Environment:
    task = Checkpoints(random=random, segment_time_limit=segment_time_limit, **task_kwargs)
    physics = Physics.from_xml_string(
        *get_model_and_assets(task.lattice, conditions=task.conditions)
    )
    kwargs = dict(environment_kwargs or {})
    kwargs.setdefault("control_timestep", truck.CONTROL_TIMESTEP)
    # The task ends every episode itself; this only bounds a runner that never sets sub-goals.
    time_limit = MAX_MOVES * segment_time_limit + 1.0
    return control.Environment(physics, task, time_limit=time_limit, **kwargs)


@SUITE.add("paper")
def checkpoints(
    random: np.random.RandomState | int | None = None,
    segment_time_limit: float = SEGMENT_TIME_LIMIT,
    environment_kwargs: dict | None = None,
    **task_kwargs,
) -> control.Environment:
    """The paper's Experiment 2 arena: checkpoints, the final goal (14, 7), two cliffs."""
    return make_environment(random, segment_time_limit, environment_kwargs, **task_kwargs)


def load(
    task_name: str = "checkpoints",
    task_kwargs: dict | None = None,
    environment_kwargs: dict | None = None,
) -> control.Environment:
    """Returns a task of this domain by name, like `dm_control.suite.load`."""
    if task_name not in SUITE:
        raise ValueError(f"unknown checkpoints task {task_name!r}; available: {sorted(SUITE)}")
    kwargs = dict(task_kwargs or {})
    allowed = {"random", "segment_time_limit", "lattice", "kappa", "position_noise"}
    allowed.update(("heading_noise", *CONDITIONS))
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise ValueError(f"unknown task argument(s) {unknown}; accepted: {sorted(allowed)}")
    return SUITE[task_name](environment_kwargs=environment_kwargs, **kwargs)
