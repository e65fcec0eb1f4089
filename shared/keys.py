"""Every zenoh key expression snhi uses, as a function of the robot's name, next to its message.

No other file spells out a key. Robots share one zenoh network by having different names:
`snhi/tb1/scan` and `snhi/tb2/scan` never mix.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from shared import messages as m

ROOT = "snhi"
DEFAULT_ROBOT = "tb1"
_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


@dataclass(frozen=True)
class Topic:
    """A published key: its suffix under snhi/<robot>/, the record it carries, and the nodes that
    publish it (a replay onto a key that a live node publishes would mix the two)."""

    suffix: str
    type: type
    doc: str
    producers: tuple[str, ...] = ()

    def key(self, robot: str) -> str:
        return f"{robot_root(robot)}/{self.suffix}"


def robot_root(robot: str) -> str:
    if not _NAME.match(robot):
        raise ValueError(f"robot name {robot!r}: use letters, digits, '_' or '-'")
    return f"{ROOT}/{robot}"


# The dataflow's topics. Instruction also accepts plain UTF-8 text; people say it, no node publishes it.
INSTRUCTION = Topic("instruction", m.Instruction, "what a person said")
TASK = Topic("task", m.Task, "nlp: the grounded goal and constraint list", ("nlp",))
CONSTRAINTS = Topic("constraints", m.GroundedObjects, "perception: constraint objects in the map", ("perception",))
DETECTIONS = Topic("detections", m.GroundedObjects, "perception: every detection, for display", ("perception",))
SCAN = Topic("scan", m.LaserScan, "driver: 2-D laser (its mount on the robot in origin)", ("sim",))
SCAN_REAR = Topic("scan/rear", m.LaserScan, "driver: a second laser looking back (optional: the shield sees all round)",
                  ("sim",))
ODOM = Topic("odom", m.Odometry, "driver or localizer: pose in the map and velocity", ("sim", "localizer"))
ODOM_WHEEL = Topic("odom/wheel", m.Odometry, "driver: wheel odometry, frame odom (it drifts)", ("sim",))
LOCALIZATION = Topic("localization", m.Localization, "localizer: the map -> odom correction", ("localizer",))
# Like the instruction, said by a person (or a tool), published by no node: where the robot is, to re-seed the localizer.
INITIAL_POSE = Topic("initialpose", m.Odometry, "a person: the robot's pose on the map (frame map)")
RGBD = Topic("rgbd", m.RGBDFrame, "driver: colour + depth camera", ("sim",))
CMD_VEL = Topic("cmd_vel", m.VelocityCommand, "onboard: velocity command to the base", ("onboard",))
STATUS = Topic("status", m.Status, "every node: state changes with a reason", ("nlp", "onboard", "sim"))
GLOBAL_PATH = Topic("path/global", m.Path, "onboard: RRT plan on the static map", ("onboard",))
LOCAL_PATH = Topic("path/local", m.Path, "onboard: A* plan on the local costmap", ("onboard",))
COSTMAP = Topic("costmap", m.Costmap, "onboard: downsampled local costmap", ("onboard",))
# Ground truth from the simulator, read only by evaluation.
SIM_TRUTH = Topic("sim/truth", m.SimTruth, "simulator: true robot pose, people, collision count", ("sim",))
SIM_COLLISION = Topic("sim/collision", m.Collision, "simulator: one event per collision", ("sim",))
# Said by a tester, published by no node: the simulated robot lifted and set down elsewhere (a kidnap).
SIM_CARRY = Topic("sim/carry", m.Odometry, "a tester: carry the simulated robot to this map pose, its wheels still")

TOPICS = [
    INSTRUCTION, TASK, CONSTRAINTS, DETECTIONS, SCAN, SCAN_REAR, ODOM, ODOM_WHEEL, LOCALIZATION, INITIAL_POSE, RGBD, CMD_VEL, STATUS,
    GLOBAL_PATH, LOCAL_PATH, COSTMAP, SIM_TRUTH, SIM_COLLISION, SIM_CARRY,
]


def topic_for_key(key: str) -> Topic | None:
    """The Topic a concrete key belongs to (snhi/<robot>/<suffix>), or None."""
    parts = key.split("/", 2)
    if len(parts) < 3 or parts[0] != ROOT:
        return None
    return next((t for t in TOPICS if t.suffix == parts[2]), None)


def all_keys(robot: str = "*") -> str:
    """Everything under one robot (or all robots): what the recorder subscribes to."""
    return f"{ROOT}/{robot}/**" if robot != "*" else f"{ROOT}/**"


# Node plumbing: liveliness tokens and stats queryables, one per node.
def alive(robot: str, node: str) -> str:
    return f"{robot_root(robot)}/alive/{node}"


def alive_all(robot: str = "*") -> str:
    return f"{ROOT}/{robot}/alive/*"


def stats(robot: str, node: str) -> str:
    return f"{robot_root(robot)}/stats/{node}"


def stats_all(robot: str = "*") -> str:
    return f"{ROOT}/{robot}/stats/*"


def service(robot: str, name: str) -> str:
    """A request/reply queryable such as snhi/<robot>/nlp/parse."""
    return f"{robot_root(robot)}/{name}"
