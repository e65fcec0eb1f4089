"""The navigator as one pure function: `step(state, inputs) -> (state, outputs)`.

No zenoh and no clock: `inputs.now` is the time. A message input only updates the state; a tick
(`inputs.tick`, 10 Hz from the node) runs one control cycle:

  costmap (static + constraint discs + laser + inflation) around the robot
  -> global RRT plan when needed (new task revision, strayed, blocked by a constraint)
  -> intermediate goal `lookahead` m along the global path -> A* on the costmap
  -> next A* waypoint in the robot frame -> controller -> safety supervisor -> cmd_vel

Given the same inputs in the same order the outputs are the same (OMPL is seeded per plan), which
is what the replay test checks.
"""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from services.onboard import planning
from services.onboard.control import (Controller, LaserGeometry, SafetySupervisor, SupervisorConfig,
                                      draw_discs, make_controller)
from services.onboard.costmap import CostmapConfig, Disc, Grid, LayeredCostmap, forgotten
from services.onboard.planning import GlobalPlanner, GlobalPlannerConfig
from shared import messages as m
from shared.scans import blind, centred, coverage
from shared.world import OccupancyMap

NODE = "onboard"
NEAR_GOAL = "as near as the constraints allow"  # an arrival's reason where the goal lay in a zone (zone_goal_wait)
NEAR_PROGRESS = 0.1  # m: coming no nearer than this to a goal inside a zone is being held back


@dataclass
class NavConfig:
    costmap: CostmapConfig = field(default_factory=CostmapConfig)
    planner: GlobalPlannerConfig = field(default_factory=GlobalPlannerConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    controller: str = "policy"  # policy | pursuit | auto (docs/system_eval.md compares them)
    lookahead: float = 2.5  # m along the global path: the A* goal
    waypoint_distance: float | None = None  # m along the A* path: the controller's goal (None: its own)
    astar_weight: float = 3.0  # how much inflation cost A* pays (0: shortest path)
    astar_downsample: int = 2  # A* runs on 0.1 m cells (max-pooled): fast enough in Python
    arrive_tolerance: float = 0.3  # m
    # A goal inside a constraint zone (people standing about it) cannot be reached while keeping
    # away: having waited this long outside their zones, as near as the local plan gets to the goal,
    # the robot has arrived as near as its constraints allow (_zone_over_the_goal) ...
    zone_goal_wait: float = 1.0  # s
    # ... or having come no nearer for this long within their radius of it: one person crossing the
    # goal has passed by then (2 s at 0.8 m/s for a zone 0.8 m each side), a stream walking through has not
    zone_goal_wait_moving: float = 3.0  # s
    # Within this much of the edge of the zones of people walking across the goal, the robot stands
    # and waits for a gap: chasing the free cell nearest the goal, which moves with them, kept it
    # among them (the cafe's door, thirty-fourth session)
    zone_wait_margin: float = 0.3  # m
    stray_distance: float = 1.0  # m from the global path: re-plan
    replan_interval: float = 2.0  # s: at most one re-plan (stray / blocked) this often
    progress_distance: float = 0.25  # m of remaining path that counts as progress
    blocked_after: float = 20.0  # s without progress: blocked
    blocked_retry: float = 5.0  # s: then plan again
    perception_gone_after: float = 30.0  # s without perception's word on a task with constraints: failed
    global_disc_speed: float = 0.3  # m/s: constraint objects slower than this shape the global plan
    # ... except these labels' objects: a person standing now walks on later, so the route goes past
    # their zones and the local plan waits at the edge; only the re-plan after "blocked" avoids them
    global_skip_labels: tuple[str, ...] = ("person",)
    # Zones the laser carries on where the camera (60 degrees) does not look: a track of the
    # controller's laser shield (all round with a rear laser) is named by the constraint object the
    # camera grounded on it, and keeps that object's zone while it is tracked; one that walks is a
    # person. Without this, most of the time spent in people's zones was with people beside or
    # behind the robot (thirty-first session, docs/system_eval.md).
    laser_zones: bool = True
    handoff_gate: float = 0.5  # m from a camera object (at its frame's time) to the track it names
    handoff_max_age: float = 0.5  # s: only a camera frame this recent names tracks (older ones are far back)
    # a named track the camera looks at in this many frames running, with no object of its label on it,
    # loses its name: the camera's word outweighs a hand-off or a walk that was noise (a bin, a pole)
    unname_after: int = 5  # 1 s at perception's 5 Hz: a detector seldom misses someone five frames running
    camera_view: tuple[float, float] = (math.radians(50), 4.0)  # the field of view and range counted as looked at
    walkers_label: str | None = "person"  # what a track that walked is taken for (None: only named tracks)
    map_clearance: float = 0.1  # m: a track centred nearer than this to the static map is part of it


@dataclass
class Inputs:
    now: float
    task: m.Task | None = None
    constraints: m.GroundedObjects | None = None
    scan: m.LaserScan | None = None
    rear_scan: m.LaserScan | None = None
    odom: m.Odometry | None = None
    localization: m.Localization | None = None
    tick: bool = False


@dataclass
class Outputs:
    cmd: m.VelocityCommand | None = None
    global_path: m.Path | None = None
    local_path: m.Path | None = None
    status: m.Status | None = None
    reply: m.Status | None = None  # to the sender of a dropped task: not the robot's state, no heartbeat repeats it
    costmap: Grid | None = None  # the full-resolution local costmap of this cycle (the node downsamples)
    timing: dict[str, float] = field(default_factory=dict)  # seconds per stage of this cycle
    rejected: list[str] = field(default_factory=list)  # why (part of) an input was dropped: the node counts it


@dataclass
class State:
    config: NavConfig
    costmap: LayeredCostmap
    planner: GlobalPlanner
    controller: Controller
    supervisor: SafetySupervisor
    task: m.Task | None = None
    mode: m.State = m.State.IDLE
    reason: str = "no task"
    plan_for: tuple | None = None  # (task_id, revision) of the current plan
    path: np.ndarray | None = None  # (N, 2) dense global path
    goal: tuple[float, float] | None = None  # the goal used (snapped out of an obstacle)
    path_index: int = 0
    need_plan: bool = False
    last_plan: float = -math.inf
    # the controller's last frames (the policy's: as many as it was trained with), about FRAME_PERIOD apart
    scans: collections.deque = field(default_factory=lambda: collections.deque(maxlen=3))
    frame_stamp: float | None = None  # when the newest frame began
    scan_stamp: float | None = None
    last_scan: m.LaserScan | None = None  # its geometry, for the obstacle layer
    scan_pose: tuple | None = None  # the odometry pose it was taken at
    rear_scan: m.LaserScan | None = None  # the newest from a laser looking back, if the robot has one
    rear_blind: np.ndarray | None = None  # its beams that cannot see next to the robot (shared/scans.py)
    rear_from_lidar: bool = False  # ... read from a lidar that sees round the back (no rear laser heard)
    # the newest front scan (ranges, geometry, odometry pose, stamp, its frame, blind beams) the shield has not had
    unobserved: tuple | None = None
    observed_stamp: float | None = None  # the stamp of the last one it had
    odom: m.Odometry | None = None
    pose_lost: str = ""  # why the localizer says it has lost the robot: its pose is not to drive on ...
    pose_lost_at: float = -math.inf  # ... said then (it says so at every scan; a silent localizer holds nothing)
    camera_discs: dict = field(default_factory=dict)  # (constraint_id, track_id or index) -> Disc, from perception
    constraint_of_track: dict = field(default_factory=dict)  # laser track id -> its constraint's id (None: disowned)
    tracks_of: object = None  # the shield those track ids belong to (a new one numbers its tracks afresh)
    unconfirmed: dict = field(default_factory=dict)  # named track id -> camera frames in a row that saw nothing on it
    named_from: float | None = None  # the camera frame (constraints_stamp) the names were last checked against
    laser_discs: list = field(default_factory=list)  # this cycle's zones round the named laser tracks
    fed_pose: tuple | None = None  # (frame, x, y, stamp) of the last odometry pose the shield tracked in
    constraints_stamp: float | None = None
    unplaced_at: float | None = None  # when perception last said it saw a constraint object it could not place
    task_since: float = 0.0  # when the task, or its set of constraints, came: perception's silence counts from there
    best_remaining: float | None = None  # None: measure from the next cycle (after a new plan)
    near_since: float | None = None  # since when the robot has waited at the edge of a zone over the goal
    held_since: float | None = None  # since when it has come no nearer, within reach of a goal inside zones
    held_best: float = math.inf  # ... and its least distance to the goal since then
    covered_at: float | None = None  # when a zone last lay over the goal ...
    covered_by: tuple = (0.0, "")  # ... and the (radius, label) of the largest then
    progress_time: float = 0.0
    blocked_since: float = 0.0
    sent_status: tuple | None = None
    cycles: int = 0
    plans: collections.Counter = field(default_factory=collections.Counter)  # why each plan was made
    # the ids of the tasks the robot has left (replaced or cancelled): a late copy of one starts nothing
    left_tasks: collections.OrderedDict = field(default_factory=collections.OrderedDict)
    # this map's places (name -> xy), where the node knows them: a goal named for another map is refused
    places: dict | None = None


def make_state(occupancy: OccupancyMap, config: NavConfig | None = None,
               controller: Controller | None = None, places: dict | None = None) -> State:
    config = config or NavConfig()
    if config.costmap.constraint_hold < config.supervisor.constraints_stop_after:
        raise ValueError(f"constraint_hold ({config.costmap.constraint_hold} s) must be at least constraints_stop_after "
                         f"({config.supervisor.constraints_stop_after} s): the robot would drive on with its zones gone")
    controller = controller or make_controller(config.controller)
    return State(config, LayeredCostmap(config.costmap, occupancy), GlobalPlanner(occupancy, config.planner),
                 controller, SafetySupervisor(config.supervisor),
                 scans=collections.deque(maxlen=getattr(controller, "frames", 3)), places=places)


# -- inputs ------------------------------------------------------------------------------------


def _finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


PLACE_TOLERANCE = 1.0  # m between a task's goal and the place of that name on this map
LEFT_TASKS_KEPT = 256


def _place_problem(s: State, task: m.Task) -> str | None:
    """A goal named for a place this map does not have there: nlp runs on another map."""
    if s.places is None or not task.active or not task.goal_place:
        return None  # no places known, a cancel, or a goal by coordinates alone
    xy = s.places.get(task.goal_place)
    if xy is None:
        return (f"task: the goal {task.goal_place!r} is no place of this robot's map (its places: "
                f"{', '.join(sorted(s.places))}): is nlp running another map?")
    if math.hypot(task.goal_xy[0] - xy[0], task.goal_xy[1] - xy[1]) > PLACE_TOLERANCE:
        return (f"task: the goal {task.goal_place!r} is at ({xy[0]:.1f}, {xy[1]:.1f}) on this robot's map, not at "
                f"({task.goal_xy[0]:.3g}, {task.goal_xy[1]:.3g}): is nlp running another map?")
    return None


def _on_task(s: State, task: m.Task, now: float) -> str | None:
    """Returns why the task was dropped, if it was: one the robot cannot act on (a goal of NaN) leaves
    the current task running, like any other unusable sample."""
    if (problem := task.problem() or _place_problem(s, task)) is not None:
        return problem
    if s.task is not None and task.task_id == s.task.task_id and task.revision < s.task.revision:
        return None  # a late copy of an older revision (a replay, a re-send): the newer one stands
    if task.task_id in s.left_tasks and (s.task is None or task.task_id != s.task.task_id):
        return None  # a late copy of a task the robot has left: after "stop", or a newer task, it stays left
    if s.task is None or task.task_id != s.task.task_id:
        if s.task is not None and s.task.task_id:  # "" is nlp's cancel of whatever runs: never left behind
            s.left_tasks[s.task.task_id] = None
            while len(s.left_tasks) > LEFT_TASKS_KEPT:
                s.left_tasks.popitem(last=False)
        # A new task: nothing perception said about the old one counts (constraint ids restart at 0).
        s.camera_discs, s.constraints_stamp, s.task_since = {}, None, now
        s.constraint_of_track, s.unconfirmed = {}, {}
    elif {c.id for c in task.constraints} != {c.id for c in s.task.constraints}:
        s.task_since = now  # constraints said in a follow-up: perception's silence counts from now
    s.task = task
    if not task.active:
        s.mode, s.reason, s.path, s.plan_for = m.State.IDLE, "task cancelled", None, None
        return None
    if s.plan_for != (task.task_id, task.revision):
        s.mode, s.reason, s.need_plan = m.State.PLANNING, "new task revision", True
        s.camera_discs = {k: d for k, d in s.camera_discs.items() if k[0] in {c.id for c in task.constraints}}
        s.laser_discs = []  # made afresh by the next cycle, for this revision's constraints
    return None


MAX_OBJECT_COORD = 1e5  # m from the map origin: far beyond any map, far below the costmap's overflow
MAX_OBJECT_SPEED = 20.0  # m/s
MAX_OBJECT_RADIUS = m.Task.MAX_RADIUS  # m
MAX_OBJECTS = 500  # in one frame: the detectors keep at most 100 detections
MAX_ZONES = 2 * MAX_OBJECTS  # kept over frames: the newest, where a sender floods ever new track ids
LATE = 1.0  # s: a sample at most this much older than the one held came late, and is dropped; one much
# older is a clock that stepped back or a sender that restarted, and starts afresh


def _late(held: float | None, stamp: float) -> bool:
    return held is not None and 0.0 < held - stamp <= LATE
# s: a "lost" the localizer has not said again for this long holds nothing (it says it at every scan; one
# that stopped, or a driver that gives the map pose itself instead, must not hold the robot for ever)
LOCALIZATION_TIMEOUT = 1.0
MAX_ODOM_SPEED, MAX_ODOM_TURN = 20.0, 50.0  # m/s, rad/s: beyond any ground robot, odometry that says more is broken


def _on_constraints(s: State, msg: m.GroundedObjects, now: float) -> str | None:
    """Returns why (part of) the message was dropped, if it was.

    Only a message about the current task with every object usable and placed counts as perception's
    fresh word (the supervisor's "constraints fresh"): one with a rejected object, or with an object
    seen but not placed (`unplaced`), may hide a person. Its objects are drawn, and the zones of the
    frames before it are kept; the camera's word that a laser track is no one waits for a whole frame."""
    if s.task is None or msg.task_id != s.task.task_id:
        return None  # perception still answering an older task (or a message for no task at all)
    if msg.frame != "map":
        return f"constraints: in the frame {msg.frame!r}; the planner works in 'map' only"
    if not _finite(msg.frame_stamp):
        return "constraints: frame_stamp is not a finite number"
    if len(msg.objects) > MAX_OBJECTS:
        return f"constraints: {len(msg.objects)} objects in one frame, more than {MAX_OBJECTS}"
    stamp = min(msg.frame_stamp, now)  # a stamp from the future counts as now (or it would never expire)
    if _late(s.constraints_stamp, stamp):
        return "constraints: a frame older than the one held (out of order): its people were somewhere else"
    bad = 0
    for i, o in enumerate(msg.objects):
        if not (_finite(o.x, o.y, o.vx, o.vy, o.radius) and 0 < o.radius <= MAX_OBJECT_RADIUS
                and max(abs(o.x), abs(o.y)) <= MAX_OBJECT_COORD and math.hypot(o.vx, o.vy) <= MAX_OBJECT_SPEED):
            bad += 1  # one inf, or 1e18, overflows the costmap's cells and empties it; one nan breaks the plan
            continue
        key = (o.constraint_id, o.track_id if o.track_id >= 0 else f"{msg.frame_stamp}/{i}")  # untracked: this frame's
        held = s.camera_discs.get(key)
        if held is None or not _late(held.stamp, stamp):
            s.camera_discs[key] = Disc(o.x, o.y, o.radius, stamp, o.vx, o.vy, o.label, key)
    if msg.unplaced:
        s.unplaced_at = now
    if not bad and not msg.unplaced:
        s.constraints_stamp = stamp
    _forget_old_discs(s, now)
    problems = [f"{bad} object(s) without a position within {MAX_OBJECT_COORD:.0f} m, a speed up to "
                f"{MAX_OBJECT_SPEED:.0f} m/s and a radius in (0, {MAX_OBJECT_RADIUS:.0f}] m"] if bad else []
    if len(s.camera_discs) > MAX_ZONES:  # never from perception, whose objects are tracked; a flood would stall the loop
        newest = sorted(s.camera_discs.items(), key=lambda kd: kd[1].stamp)[-MAX_ZONES:]
        problems.append(f"{len(s.camera_discs) - MAX_ZONES} zone(s) over the {MAX_ZONES} kept, the oldest, forgotten")
        s.camera_discs = dict(newest)
    return "constraints: " + "; ".join(problems) if problems else None


def _forget_old_discs(s: State, now: float) -> None:
    """Drop what the constraint layer no longer draws, so the state does not grow without bound."""
    cfg = s.config.costmap
    s.camera_discs = {k: d for k, d in s.camera_discs.items()
               if not forgotten(d, now, s.constraints_stamp, cfg.constraint_timeout, cfg.constraint_hold)}


FRAME_PERIOD = 0.1  # s between the scans the policy stacks, as in its training (VecEnvConfig.dt)
MIN_COVERAGE = 0.98  # of the policy's beams a laser must look along (one turned a degree misses a few)


def _on_scan(s: State, scan: m.LaserScan, now: float) -> str | None:
    """Returns why the scan was dropped, if it was."""
    problem = scan.problem()
    if problem:
        return problem
    # As from the robot's centre, wherever the laser sits; for the RL policy on the beams it was
    # trained on, from whatever laser looks along them (a 270 or 360 deg lidar, a mount turned a little)
    grid = getattr(s.controller, "beam_grid", None)
    if grid is not None and (share := coverage(scan, grid)) < MIN_COVERAGE:
        return (f"scan: its laser looks along {share:.0%} of the {grid[2]} beams the policy reads, "
                f"{math.degrees(grid[0]):.0f} to {math.degrees(grid[0] + grid[1] * (grid[2] - 1)):.0f} deg")
    unseen = blind(scan, grid)  # the beams that cannot see next to the robot, from a laser off the centre
    raw, scan = scan, centred(scan, grid)
    ranges = np.asarray(scan.ranges, np.float32)
    laser = LaserGeometry(scan.angle_min, scan.angle_increment, scan.range_max)
    check = getattr(s.controller, "scan_problem", None)  # the RL policy reads only the laser it was trained with
    mismatch = check(laser, len(ranges)) if check else None
    if mismatch:
        return f"scan: {mismatch}"
    stamp = min(scan.stamp, now)  # a stamp from the future counts as now: staleness still shows
    if _late(s.scan_stamp, stamp):
        return "scan: older than the scan held (out of order)"
    if s.scans and len(s.scans[-1]) != len(ranges):
        s.scans.clear()  # a different laser layout: do not stack it with the old one
    layer = s.costmap.layer("constraints")
    seen = ranges
    if getattr(s.controller, "zones_in_scan", False) and layer is not None and s.odom is not None:
        # Each scan shows the zones where they were when it was taken, so the stack of three
        # still shows how they move.
        layer.set(list(s.camera_discs.values()) + s.laser_discs, now, s.constraints_stamp)
        seen = draw_discs(ranges, (s.odom.x, s.odom.y, s.odom.yaw), laser, layer.active(),
                          standoff=getattr(s.controller, "zone_standoff", 0.0))
    if s.scans and s.frame_stamp is not None and 0.0 <= stamp - s.frame_stamp < 0.75 * FRAME_PERIOD:
        s.scans[-1] = seen  # a faster laser: the newest frame is renewed, and the frames stay as far apart
    else:
        s.scans.append(seen)
        s.frame_stamp = stamp
    if grid is not None:
        _rear_from_lidar(s, raw, grid, stamp)
    if s.odom is not None:
        # the shield reads the real scan: a zone drawn round a person hides their body, and its
        # arc is too wide to track, so it would not see the people it most has to avoid
        s.unobserved = (ranges, laser, (s.odom.x, s.odom.y, s.odom.yaw), stamp, s.odom.frame, unseen)
        _feed_shield(s)
    s.scan_stamp = stamp
    s.supervisor.laser = laser
    if hasattr(s.controller, "laser"):
        s.controller.laser = laser
    s.last_scan = scan
    s.scan_pose = (s.odom.x, s.odom.y, s.odom.yaw) if s.odom is not None else None
    return None


def _behind(grid) -> tuple[float, float, int]:
    """The beams that go on round the back from the policy's last one, at its spacing: what the
    shield reads from a rear laser (or a lidar wider than the policy's beams)."""
    a0, inc, beams = grid
    return a0 + inc * beams, inc, round(2 * math.pi / inc) - beams


def _read_behind(scan: m.LaserScan, grid) -> tuple[m.LaserScan, np.ndarray]:
    """`scan` read onto the beams behind the policy's, and which of them it cannot see along (the
    ones it does not look along, and any it cannot see next to the robot): out of view."""
    rear = centred(scan, _behind(grid))
    unseen = blind(scan, _behind(grid))
    return rear, np.isnan(rear.ranges) | (False if unseen is None else unseen)


def _rear_from_lidar(s: State, raw: m.LaserScan, grid, stamp: float) -> None:
    """A lidar wider than the policy's beams (270, 360 deg) sees beyond them: what it sees round the
    back is the shield's, as a rear laser's scan would be, unless the robot has a rear laser of its
    own."""
    own = s.rear_scan is not None and not s.rear_from_lidar and stamp - s.rear_scan.stamp < REAR_SCAN_TIMEOUT
    if own or coverage(raw, _behind(grid)) == 0.0:
        return
    rear, s.rear_blind = _read_behind(raw, grid)
    s.rear_scan, s.rear_from_lidar = replace(rear, stamp=stamp), True


REAR_SCAN_SKEW = 0.06  # s: a rear scan further than this from a front one's stamp was not taken with it
REAR_SCAN_TIMEOUT = 0.5  # s without a rear scan: the robot has none (any more), the shield sees the front only
POSE_JUMP = 0.3  # m a pose may move between two scans beyond what the robot's speed explains: more, and tracks restart


def _on_rear_scan(s: State, scan: m.LaserScan, now: float) -> str | None:
    """A laser looking back: paired with the front scan of its stamp, whichever of the two comes first."""
    problem = scan.problem()
    if problem:
        return problem.replace("scan:", "scan/rear:", 1)
    check = getattr(s.controller, "rear_scan_problem", None)  # only the controller's shield uses it
    if check is None:
        return None  # accepted and unused
    grid = getattr(s.controller, "beam_grid", None)
    if grid is None:
        unseen, scan = blind(scan), centred(scan)
    elif coverage(scan, _behind(grid)) == 0.0:
        return "scan/rear: its laser looks along none of the beams behind the policy's"
    else:  # read onto the beams that go on round the back from the policy's, whatever laser it is
        scan, unseen = _read_behind(scan, grid)
    mismatch = check(LaserGeometry(scan.angle_min, scan.angle_increment, scan.range_max), len(scan.ranges))
    if mismatch:
        return f"scan/rear: {mismatch}"
    s.rear_scan = replace(scan, stamp=min(scan.stamp, now))  # a stamp from the future counts as now
    s.rear_blind, s.rear_from_lidar = unseen, False
    _feed_shield(s)
    return None


def _feed_shield(s: State) -> None:
    """The controller's shield tracks movers scan by scan: give it the newest front scan, with the rear
    scan of the same stamp where the robot has a rear laser (it may arrive before or after)."""
    observe = getattr(s.controller, "observe_scan", None)
    if observe is None or s.unobserved is None:
        return
    ranges, laser, pose, stamp, frame, unseen = s.unobserved
    rear = s.rear_scan
    paired = rear is not None and abs(rear.stamp - stamp) <= REAR_SCAN_SKEW
    if not paired and rear is not None and 0.0 <= stamp - rear.stamp < REAR_SCAN_TIMEOUT:
        return  # its rear scan is on the way (a newer front scan would take this one's place)
    dt = stamp - s.observed_stamp if s.observed_stamp is not None else 0.1
    shield = getattr(s.controller, "shield", None)
    if shield is not None and s.fed_pose is not None:
        # The shield tracks in the frame of the poses it is given: a pose that jumps (localisation
        # corrected it, or came up and left the odometry frame) would move every track with it.
        was, x, y, _ = s.fed_pose
        if frame != was or math.hypot(pose[0] - x, pose[1] - y) > abs(s.odom.v) * max(dt, 0.0) + POSE_JUMP:
            shield.reset()
    s.fed_pose = (frame, pose[0], pose[1], stamp)
    observe(ranges, laser, pose, float(np.clip(dt, 0.02, 0.5)), rear if paired else None, blind=unseen,
            rear_blind=s.rear_blind if paired else None)
    s.unobserved, s.observed_stamp = None, stamp


# -- the control cycle ---------------------------------------------------------------------------


def _laser_zones(s: State, pose) -> list[Disc]:
    """Zones round the laser tracks that are constraint objects (`NavConfig.laser_zones`). A track
    is named by the nearest object of a recent camera frame within the hand-off gate, or, once it
    has walked, by the constraint on `walkers_label`. Its zone follows it while the shield tracks
    it, in view of the camera or not, until the camera looks at it `unname_after` frames running
    and sees no such object there. Zones are stamped with the scan the tracks are from."""
    cfg, shield = s.config, getattr(s.controller, "shield", None)
    if not (cfg.laser_zones and shield is not None and s.task is not None and s.task.constraints
            and s.observed_stamp is not None):
        return []
    if shield is not s.tracks_of:  # remade for another laser layout (a rear laser came or went)
        s.constraint_of_track, s.unconfirmed, s.tracks_of = {}, {}, shield
    ids, pos, vel, walked = shield.settled()
    names = s.constraint_of_track = {i: c for i, c in s.constraint_of_track.items() if i in ids}  # lost for good
    s.unconfirmed = {i: n for i, n in s.unconfirmed.items() if i in names}
    off_map = s.planner.map.is_free(pos, cfg.map_clearance)  # a mapped pole or table leg is no one
    ids, pos, vel, walked = ids[off_map], pos[off_map], vel[off_map], walked[off_map]
    if not len(ids):
        return []
    scanned = s.observed_stamp
    constraints = {c.id: c for c in s.task.constraints}
    new_frame = s.constraints_stamp is not None and s.constraints_stamp != s.named_from
    if new_frame and scanned - s.constraints_stamp <= cfg.handoff_max_age:
        s.named_from = s.constraints_stamp
        back = pos - vel * max(scanned - s.constraints_stamp, 0.0)  # where each track was when the camera saw it
        seen = [d for d in s.camera_discs.values() if d.stamp == s.constraints_stamp]
        for d in seen:
            gap = np.hypot(back[:, 0] - d.x, back[:, 1] - d.y)
            k = int(np.argmin(gap))
            if gap[k] <= cfg.handoff_gate and names.get(int(ids[k])) is None:
                names[int(ids[k])] = d.key[0]
        _unname_what_the_camera_sees_not(s, pose, ids, back, seen)
    walker = next((c.id for c in s.task.constraints if c.label == cfg.walkers_label), None)
    if walker is not None:
        for i in ids[walked]:
            names.setdefault(int(i), walker)  # not one the camera disowned (None)
    zones = []
    for i, (x, y), (vx, vy) in zip(ids, pos, vel):
        c = constraints.get(names.get(int(i)))
        if c is not None:
            zones.append(Disc(float(x), float(y), c.radius, scanned, float(vx), float(vy), c.label,
                              (c.id, f"laser/{i}")))
    return zones


def _unname_what_the_camera_sees_not(s: State, pose, ids, back, seen: list[Disc]) -> None:
    """A named track in the camera's view (`camera_view`) at its frame's time, with no object of
    its constraint's label within the hand-off gate, is one frame further from being disowned: its
    name becomes None, and only the camera names it again."""
    cfg = s.config
    fov, reach = cfg.camera_view
    labels = {c.id: c.label for c in s.task.constraints}
    for i, (x, y) in zip(ids, back):
        i = int(i)
        if s.constraint_of_track.get(i) is None:
            continue
        bearing = math.atan2(y - pose[1], x - pose[0]) - pose[2]
        in_view = abs(math.remainder(bearing, math.tau)) < fov / 2 and math.hypot(x - pose[0], y - pose[1]) < reach
        confirmed = any(d.label == labels.get(s.constraint_of_track[i]) and math.hypot(d.x - x, d.y - y)
                        <= cfg.handoff_gate for d in seen)
        s.unconfirmed[i] = s.unconfirmed.get(i, 0) + 1 if in_view and not confirmed else 0
        if s.unconfirmed[i] >= cfg.unname_after:
            s.constraint_of_track[i] = None


def _zone_over_the_goal(s: State, pose, remaining: float, nearest, now: float) -> tuple[str | None, bool, bool]:
    """The label of a zone over the goal (None: none is), whether the robot has arrived as near as
    the zones allow, and whether it should stand and wait. It has arrived in one of two ways:
    - at the edge: someone stands over the goal (slower than `global_disc_speed`), and the robot,
      outside their zones, has no more path left to the goal (`remaining`) than from `nearest` (where
      the local plan to the goal ends, the free cell nearest it; None while the local goal is not
      the goal yet) plus the arrive tolerance, for `zone_goal_wait`;
    - held: within reach of the goal (the zones' radius + the tolerance + `zone_wait_margin`, in a
      straight line with nothing of the map between), it has come no `NEAR_PROGRESS` nearer for
      `zone_goal_wait_moving`: people walking through keep the goal covered (one crossing it has
      gone by then), or keep the robot from the nearest free cell.
    It waits where it is while only walkers cover the goal, it is within reach, and it stands
    outside their zones, at most `zone_wait_margin` from the edge of one, and in no zone of someone
    standing: a gap lets it on, a stream holds it until it has arrived."""
    cfg = s.config
    layer = s.costmap.layer("constraints")
    live = layer.live() if layer is not None else []
    over = [(d, x, y) for d, x, y in live if math.dist(s.goal, (x, y)) < d.radius]
    staying = [(d, x, y) for d, x, y in over if math.hypot(d.vx, d.vy) <= cfg.global_disc_speed]
    at_edge = (bool(staying) and nearest is not None and all(math.dist(pose[:2], (x, y)) >= d.radius
                                                             for d, x, y in staying)
               and remaining <= math.dist(nearest, s.goal) + cfg.arrive_tolerance)
    s.near_since = (s.near_since if s.near_since is not None else now) if at_edge else None
    if over:
        s.covered_at, s.covered_by = now, max((d.radius, d.label) for d, _, _ in over)
    # a gap between walkers shorter than zone_goal_wait does not start the held wait again
    covered = s.covered_at is not None and now - s.covered_at <= cfg.zone_goal_wait
    reach = math.dist(pose[:2], s.goal)
    within = (covered and reach <= s.covered_by[0] + cfg.arrive_tolerance + cfg.zone_wait_margin
              and s.planner.map.line_of_sight(pose[:2], s.goal))
    if not within:
        s.held_since, s.held_best = None, math.inf
    elif reach < s.held_best - NEAR_PROGRESS:
        s.held_since, s.held_best = now, reach
    waited = (s.near_since is not None and now - s.near_since >= cfg.zone_goal_wait
              or s.held_since is not None and now - s.held_since >= cfg.zone_goal_wait_moving)
    edge = min(math.dist(pose[:2], (x, y)) - d.radius for d, x, y in over) if over else math.inf
    # not in the zone of someone standing, which would not pass by itself (a walker's does)
    clear = all(math.dist(pose[:2], (x, y)) >= d.radius for d, x, y in live
                if math.hypot(d.vx, d.vy) <= cfg.global_disc_speed)
    wait = within and bool(over) and not staying and clear and 0.0 <= edge <= cfg.zone_wait_margin
    return (over[0][0].label if over else s.covered_by[1] if waited else None), waited, wait


def _status(s: State, now: float) -> m.Status | None:
    # the instruction too: a second "stop" with no task known is answered like the first
    key = (s.mode, s.reason, s.task.task_id if s.task else "", s.task.instruction_id if s.task else "")
    if key == s.sent_status:
        return None
    s.sent_status = key
    return m.Status(node=NODE, state=s.mode, reason=s.reason, task_id=key[2], instruction_id=key[3], stamp=now)


def _global_discs(s: State, blocked: bool = False) -> list[tuple[float, float, float]]:
    """The constraint discs the global plan avoids: objects that stay put, and people only once the
    robot is blocked. Walking people are left to the local plan, and so are standing people until
    then: planning the whole route round where someone is now sends the robot on detours that the
    next person undoes (a person in a doorway closes it for a moment only)."""
    layer = s.costmap.layer("constraints")
    if layer is None:
        return []
    skip = () if blocked else s.config.global_skip_labels
    return layer.active(max_speed=s.config.global_disc_speed, skip_labels=skip)


def _plan(s: State, now: float, pose, out: Outputs, why: str) -> None:
    discs = _global_discs(s, blocked=why == "retry")
    goal = tuple(s.task.goal_xy[:2])
    result = s.planner.plan(pose[:2], goal, discs)
    if result.path is None and discs:  # e.g. the goal lies in a constraint zone: the local plan copes
        result = s.planner.plan(pose[:2], goal)
    s.last_plan, s.need_plan = now, False
    s.near_since, s.held_since, s.held_best = None, None, math.inf  # a new path: the waits start again
    s.covered_at = None
    s.plans[why] += 1
    s.plan_for = (s.task.task_id, s.task.revision)
    if result.path is None:
        refused = result.goal is None
        s.path = None
        s.mode = m.State.FAILED if refused else m.State.BLOCKED
        s.reason, s.blocked_since = result.reason, now
        return
    s.path, s.goal, s.path_index = result.path, result.goal, 0
    s.mode, s.reason = m.State.NAVIGATING, ""
    # Progress is measured along the new path from the next cycle on. Only a new task or a retry
    # after "blocked" restarts the clock: re-planning again and again is not progress.
    s.best_remaining = None
    if why in ("new task", "retry"):
        s.progress_time = now
    out.global_path = m.Path(poses=result.path.astype(np.float32), kind="global", stamp=now)
    out.timing["plan"] = result.seconds


def _path_blocked(s: State, discs) -> bool:
    """A constraint disc (grown by the planner's clearance) covers the path ahead."""
    if not discs or s.path is None:
        return False
    ahead = s.path[s.path_index:]
    clearance = s.config.planner.clearance
    for x, y, a in discs:
        hit = (np.hypot(ahead[:, 0] - x, ahead[:, 1] - y) < a + clearance * 0.5).any()
        # A goal inside a disc cannot be planned around: do not re-plan forever for that one.
        if hit and math.hypot(s.goal[0] - x, s.goal[1] - y) > a + clearance:
            return True
    return False


def _local_goal(s: State, grid: Grid, pose) -> np.ndarray:
    """The global path's pose `lookahead` m ahead, pulled back until it lies inside the window."""
    j = planning.point_ahead(s.path, s.path_index, s.config.lookahead)
    half = grid.shape[0] * grid.resolution / 2 - 2 * grid.resolution
    while j > s.path_index and (abs(s.path[j, 0] - pose[0]) > half or abs(s.path[j, 1] - pose[1]) > half):
        j -= 1
    return s.path[j]


def _cycle(s: State, now: float, out: Outputs) -> tuple[float, float]:
    cfg = s.config
    if s.task is None or not s.task.active or s.mode in (m.State.IDLE, m.State.ARRIVED, m.State.FAILED):
        s.laser_discs = []  # nor drawn into the policy's scans
        return 0.0, 0.0
    if s.odom is None:
        s.reason = "waiting for odometry"
        return 0.0, 0.0
    if s.odom.frame != "map":
        s.reason = f"odometry is in {s.odom.frame!r}: a map-frame pose (localisation) is needed"
        return 0.0, 0.0
    heard = max(s.constraints_stamp if s.constraints_stamp is not None else -math.inf, s.task_since)
    if s.task.constraints and now - heard > cfg.perception_gone_after:  # a final word, not blocked forever
        unplaced = s.unplaced_at is not None and s.unplaced_at > heard  # it talks, but cannot place what it sees
        s.mode, s.reason = m.State.FAILED, (
            f"perception has seen a constraint object it cannot place for {cfg.perception_gone_after:.0f} s "
            "(no depth under it: nearer than its camera's range?); say the instruction again" if unplaced else
            f"no word from perception for {cfg.perception_gone_after:.0f} s: "
            "it is not running, or sees nothing; say the instruction again")
        return 0.0, 0.0
    pose = (s.odom.x, s.odom.y, s.odom.yaw)
    t0 = time.perf_counter()
    layer = s.costmap.layer("constraints")
    if layer is not None:
        _forget_old_discs(s, now)
        s.laser_discs = _laser_zones(s, pose)
        layer.set(list(s.camera_discs.values()) + s.laser_discs, now, s.constraints_stamp)
    obstacles = s.costmap.layer("obstacles")
    scan = s.last_scan
    if obstacles is not None and scan is not None:  # its returns where they were seen from, not the tick's pose
        obstacles.set_scan(s.scan_pose or pose, scan.ranges, scan.angle_min, scan.angle_increment, scan.range_max,
                           scan.range_min)
    grid = s.costmap.update(pose)
    out.costmap = grid
    out.timing["costmap"] = time.perf_counter() - t0
    discs = _global_discs(s)

    if s.mode == m.State.BLOCKED:
        if now - s.blocked_since < cfg.blocked_retry:
            return 0.0, 0.0
        s.need_plan = True
    if s.need_plan or s.path is None:
        _plan(s, now, pose, out, "retry" if s.mode == m.State.BLOCKED else "new task")
        if s.path is None:
            return 0.0, 0.0

    if math.hypot(pose[0] - s.goal[0], pose[1] - s.goal[1]) <= cfg.arrive_tolerance:
        s.mode, s.reason = m.State.ARRIVED, f"within {cfg.arrive_tolerance} m of the goal"
        return 0.0, 0.0
    s.path_index = planning.project(s.path, pose[:2], s.path_index, window=int(3.0 / cfg.planner.spacing))
    off = math.hypot(*(s.path[s.path_index] - pose[:2]))
    if now - s.last_plan >= cfg.replan_interval and (off > cfg.stray_distance or _path_blocked(s, discs)):
        _plan(s, now, pose, out, "strayed" if off > cfg.stray_distance else "blocked")
        if s.path is None:
            return 0.0, 0.0

    # Local plan: A* from the robot's cell to the intermediate goal's cell.
    t1 = time.perf_counter()
    target = _local_goal(s, grid, pose)
    # 1 m beyond robot and goal: not enough room to go round a 0.8 m zone straight ahead at once, but the
    # window moves with the robot, which gets round. A wider one (always, or where this finds no way)
    # sent the policy on detours among the playground's children (eval-nav: 10 collisions in 130 runs, not 6).
    local, reached = planning.local_plan(grid, pose[:2], target, weight=cfg.astar_weight,
                                         downsample=cfg.astar_downsample,
                                         inscribed_radius=cfg.costmap.inscribed_radius)
    out.local_path = m.Path(poses=local.astype(np.float32), kind="local", stamp=now)
    out.timing["astar"] = time.perf_counter() - t1
    remaining = planning.remaining_length(s.path, s.path_index) + off
    nearest = local[-1] if np.array_equal(target, s.path[-1]) else None  # the local goal is the goal
    covered, waited, wait = _zone_over_the_goal(s, pose, remaining, nearest, now)
    if waited:
        s.mode, s.reason = m.State.ARRIVED, f"{NEAR_GOAL}: the goal is inside a zone round a {covered}"
        return 0.0, 0.0
    if wait:  # standing, but not in the way of someone coming at it
        s.reason = f"waiting for a gap: the goal is inside the zone of a {covered} walking across it"
        return s.controller.hold((s.odom.v, s.odom.w))

    # The controller's goal: the A* pose waypoint_distance ahead, in the robot frame.
    t2 = time.perf_counter()
    k = planning.point_ahead(local, 0, cfg.waypoint_distance or s.controller.waypoint_distance)
    dx, dy = local[k] - pose[:2]
    c, sn = math.cos(pose[2]), math.sin(pose[2])
    goal_robot = (c * dx + sn * dy, -sn * dx + c * dy)
    if len(local) < 2 or not s.scans:
        v, w = 0.0, 0.0  # boxed in: nowhere cheaper to go (or no scan yet to steer by)
    else:
        scans = np.stack(list(s.scans))
        while len(scans) < s.scans.maxlen:  # the first cycles repeat the oldest scan
            scans = np.vstack([scans[:1], scans])
        v, w = s.controller.command(scans, goal_robot, (s.odom.v, s.odom.w))
    out.timing["control"] = time.perf_counter() - t2

    # Progress along the global path; none for too long is "blocked".
    if s.best_remaining is None:
        s.best_remaining = remaining
    elif remaining < s.best_remaining - cfg.progress_distance:
        s.best_remaining, s.progress_time = remaining, now
    if now - s.progress_time > cfg.blocked_after:
        s.mode, s.blocked_since = m.State.BLOCKED, now
        s.reason = f"no progress for {cfg.blocked_after:.0f} s" + (f" ({s.reason})" if s.reason else "")
        return 0.0, 0.0
    # what holds it back: a zone over the goal says more than the local goal A* cannot reach inside it
    s.reason = (f"the goal is inside a zone round a {covered}" if covered
                else "" if reached else "local goal unreachable")
    return v, w


def _on_localization(s: State, loc: m.Localization, now: float) -> str | None:
    """The localizer's state: while it says it has lost the robot, the robot holds still, at once,
    instead of driving on its last pose until that is stale (the pose it gave just before it knew
    was already wrong: a robot carried off)."""
    if loc.state not in ("tracking", "lost"):
        return f"localization: state {loc.state!r} is neither 'tracking' nor 'lost'"
    s.pose_lost_at = now
    if loc.state == "tracking":
        s.pose_lost = ""
    elif math.isfinite(loc.spread) and math.isfinite(loc.see_through):
        s.pose_lost = (f"localizer lost (particles within {loc.spread:.2f} m, {100 * loc.see_through:.0f}% of "
                       "readings through walls): holding until it has the pose again")
    else:
        s.pose_lost = "localizer lost: holding until it has the pose again"
    return None


def step(s: State, inputs: Inputs) -> tuple[State, Outputs]:
    out = Outputs()
    task_problem = _on_task(s, inputs.task, inputs.now) if inputs.task is not None else None
    if task_problem:
        out.rejected.append(task_problem)
        running = s.task is not None and s.task.active
        same = running and inputs.task.task_id == s.task.task_id  # a bad copy of the running task: that one goes on
        out.reply = m.Status(node=NODE, state=m.State.FAILED,
                             reason=f"dropped: {task_problem}" + ("; the current task goes on" if running else ""),
                             task_id="" if same else inputs.task.task_id, instruction_id=inputs.task.instruction_id,
                             stamp=inputs.now)
    if inputs.constraints is not None:
        out.rejected.append(_on_constraints(s, inputs.constraints, inputs.now))
    if inputs.odom is not None:  # first: scans that come with it were taken at its pose
        odom = inputs.odom
        if not _finite(odom.x, odom.y, odom.yaw, odom.v, odom.w, odom.stamp):
            out.rejected.append("odom: pose, velocity and stamp must be finite numbers")
        elif max(abs(odom.x), abs(odom.y)) > MAX_OBJECT_COORD:  # 1e18 m: no cell of any grid, planning fails
            out.rejected.append(f"odom: a pose more than {MAX_OBJECT_COORD:.0f} m from the map origin")
        elif abs(odom.v) > MAX_ODOM_SPEED or abs(odom.w) > MAX_ODOM_TURN:  # fed to the policy as it is
            out.rejected.append(f"odom: a velocity beyond any robot's ({MAX_ODOM_SPEED:.0f} m/s, "
                                f"{MAX_ODOM_TURN:.0f} rad/s)")
        elif _late(s.odom.stamp if s.odom else None, min(odom.stamp, inputs.now)):
            out.rejected.append("odom: older than the pose held (out of order)")
        else:
            odom.stamp = min(odom.stamp, inputs.now)
            s.odom = odom
    if inputs.localization is not None:
        out.rejected.append(_on_localization(s, inputs.localization, inputs.now))
    if inputs.rear_scan is not None:
        out.rejected.append(_on_rear_scan(s, inputs.rear_scan, inputs.now))
    if inputs.scan is not None:
        out.rejected.append(_on_scan(s, inputs.scan, inputs.now))
    out.rejected = [r for r in out.rejected if r]
    if inputs.tick:
        now = inputs.now
        s.cycles += 1
        v, w = _cycle(s, now, out)
        has_constraints = bool(s.task and s.task.constraints)
        verdict = s.supervisor.check(
            now, task_active=bool(s.task and s.task.active and s.mode == m.State.NAVIGATING),
            scan=np.asarray(s.last_scan.ranges, np.float32) if s.last_scan else None, scan_stamp=s.scan_stamp,
            odom_stamp=s.odom.stamp if s.odom else None,
            has_constraints=has_constraints, constraints_stamp=s.constraints_stamp,
            pose_lost=s.pose_lost if now - s.pose_lost_at <= LOCALIZATION_TIMEOUT else "")
        v, w = SafetySupervisor.apply(verdict, v, w)
        if s.mode == m.State.NAVIGATING and verdict.reason and (not s.reason or verdict.scale < 1.0):
            s.reason = verdict.reason  # what holds the robot back, over the planner's "local goal unreachable"
        out.cmd = m.VelocityCommand(v=float(v), w=float(w), stamp=now)
        out.status = _status(s, now)
    elif inputs.task is not None and not task_problem:
        out.status = _status(s, inputs.now)  # answer a task (or a cancel) at once
    return s, out
