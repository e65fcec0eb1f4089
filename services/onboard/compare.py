"""The whole-navigator evaluation: `core.step` driving the simulator, with and without constraints.

Like Hu et al.'s evaluation of planning with and without constraints (path length and time against
the number of constraints), but over many runs: the real navigator (`core.step`, 10 Hz control,
20 Hz simulation, people walking) goes from each world's robot start to the places in ROUTES, for
every seed (the seed changes the people), every controller and every constraint setting.

A constraint setting is `none` or COCO labels joined by `+` (`person`, `person+chair`). Each label
becomes one `m.Constraint` of the Task (radius a = `--radius`), and an **oracle perception stand-in**
grounds it: at 5 Hz, starting at once (the supervisor stops a constrained task that has had no
constraints message), it sends `m.GroundedObjects` in the map frame, exactly as the perception
service would, with every object of a constrained label within 5 m of the robot, within the camera's
60° field of view (±30° of its heading) and with a line of sight on the static map: people from the
simulator's ground truth (track id = their index), static objects from the world file (track id =
1000 + their index). Perception accuracy is measured separately, in the perception bench; this
measures what the navigator makes of correct groundings. With `none` the task has no constraints
and nothing is sent.

Per (controller, setting), over routes x seeds, and again per world:
  arrived % (within the navigator's arrive tolerance before `--max-seconds`, or (in brackets) as near
  as the constraints allow, the goal lying in a zone: core.NavConfig.zone_goal_wait); collisions (count, %
  of runs with any, [how many began while the robot was moving]); % of runs that stalled (the
  navigator's BLOCKED state: no progress for 20 s); global plans per run; mean time and path length
  (integrated robot motion) over the runs that reached the goal itself (not those at a zone's edge);
  the closest edge-to-edge approach to any person (robot radius from SimConfig): mean of the per-run
  minima (worst run); and, for every label set
  of the constrained settings (in every row, so the unconstrained runs show what the constraint
  changes): the % of time the robot centre is inside a zone (a disc of radius a around the centre
  of a ground-truth object of those labels: a "violation"; time-weighted over runs) and the mean
  over runs of the closest approach of the robot centre to such an object's centre; and the share of
  the zones the navigator carried on laser tracks (core.NavConfig.laser_zones) under a person
  constraint, cycle by cycle, that were within 0.5 m of a true person.
With `--poses localizer` the navigator drives on the localizer's pose instead of the truth, as in
`just up`: the filter (services/localizer/simulated.py) is fed the simulator's drifting wheel
odometry and both lasers at every control tick; while it is lost the navigator gets no pose; the
groundings are placed on its pose (moved by its error); the score stays on the truth, and the
tables add the pose error (median of the runs' medians, the worst) and the time lost.
A second table compares time and path length per setting on the same cases only (the (world, place,
seed) triples that reached the goal itself under every setting), which is the paper's comparison.

    python -m services.onboard.compare                                   # both worlds, 3 seeds, ~5 min
    python -m services.onboard.compare --seeds 1 --controllers pursuit --worlds lab --places laboratory
    python -m services.onboard.compare --constraints none person 'person+chair' --radius 1.0
    python -m services.onboard.compare --json eval.json --markdown eval.md
    python -m services.onboard.compare --worlds campus --places playground --controllers policy --policy runs/x/ckpt.pt
    python -m services.onboard.compare --controllers policy --poses truth localizer   # what localisation costs
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from collections import defaultdict
from dataclasses import asdict, dataclass, replace

import numpy as np

from services.onboard import core
from services.localizer.simulated import SimulatedLocalizer
from services.onboard.control import POLICY_PATH, PolicyController, PursuitController
from services.sim.laser import LaserConfig, add_laser_args, laser_from_args
from services.sim.render import CameraConfig
from services.sim.robot import RobotConfig, wrap
from services.sim.simulation import SimConfig, Simulation
from shared import messages as m
from shared.coco import LABELS
from shared.poses import compose, inverse
from shared.images import decode_rgbd, encode_rgbd
from shared.policy import Policy
from shared.world import OccupancyMap, World, load_world

ROUTES = {"campus": ["fountain", "cafe", "table area", "library", "playground", "bus stop"],
          "lab": ["laboratory", "restaurant", "lift", "hall"]}

SIM_STEPS_PER_TICK = 2  # 10 Hz control on the 20 Hz simulation
PERCEPTION_PERIOD = 0.2  # s: the stand-in's 5 Hz
VIEW_RANGE = 5.0  # m
VIEW_HALF_ANGLE = math.radians(CameraConfig().hfov_deg / 2)  # the simulator's camera, as perception sees
STATIC_TRACK_BASE = 1000  # static objects' track ids: 1000 + their index in world.objects
MOVING = 0.05  # m/s: a collision that begins while the robot drives faster is (also) the robot's doing
LASER_ZONE_GATE = 0.5  # m: a zone the laser carries is round a person if its centre is this near one


# -- constraint settings and tasks --------------------------------------------------------------


def parse_setting(setting: str) -> tuple[str, ...]:
    """'none' -> (); 'person+chair' -> ('person', 'chair'). Labels must be COCO labels."""
    if setting.strip().lower() == "none":
        return ()
    labels = tuple(s.strip() for s in setting.split("+"))
    bad = [s for s in labels if s not in LABELS]
    if bad:
        raise ValueError(f"constraint setting {setting!r}: {bad} not COCO labels (see shared/coco.py)")
    return labels


def make_task(place: str, goal_xy, labels: tuple[str, ...], radius: float) -> m.Task:
    constraints = [m.Constraint(id=i, phrase=f"keep away from the {label}", object=label, label=label,
                                radius=radius) for i, label in enumerate(labels)]
    return m.Task(task_id="eval", revision=1, goal_place=place, goal_xy=[float(v) for v in goal_xy],
                  constraints=constraints, instruction=f"go to the {place}", stamp=0.0)


# -- the oracle perception stand-in --------------------------------------------------------------


@dataclass(frozen=True)
class Thing:
    """Something a constraint label may refer to, as ground truth at one instant."""

    label: str
    track_id: int
    x: float
    y: float
    vx: float = 0.0
    vy: float = 0.0
    extent: float = 0.0  # its own radius (bounding circle): the part of the view line it fills


def in_view(pose, xy, max_range: float = VIEW_RANGE, half_angle: float = VIEW_HALF_ANGLE) -> np.ndarray:
    """(N,) bool: which points (N, 2) lie within max_range of the pose and ±half_angle of its heading."""
    d = np.asarray(xy, np.float64).reshape(-1, 2) - pose[:2]
    bearing = wrap(np.arctan2(d[:, 1], d[:, 0]) - pose[2])
    return (np.hypot(d[:, 0], d[:, 1]) <= max_range) & (np.abs(bearing) <= half_angle)


def static_things(world: World, labels) -> list[Thing]:
    return [Thing(o.label, STATIC_TRACK_BASE + i, o.pose[0], o.pose[1],
                  extent=o.size[0] if o.shape == "cylinder" else math.hypot(o.size[0], o.size[1]) / 2)
            for i, o in enumerate(world.objects) if o.label in labels]


def people_things(people: np.ndarray) -> list[Thing]:
    return [Thing("person", i, *map(float, p[:4]), extent=float(p[4])) for i, p in enumerate(people)]


def visible(things: list[Thing], pose, occupancy: OccupancyMap) -> list[Thing]:
    """The things the camera would see from `pose`: in view and not hidden by the static map."""
    if not things:
        return []
    ok = in_view(pose, [(t.x, t.y) for t in things])
    return [t for t, k in zip(things, ok) if k and occupancy.line_of_sight(pose, (t.x, t.y), t.extent)]


class OraclePerception:
    """Sends what a perfect perception service would: every 0.2 s, beginning with the first call."""

    def __init__(self, world: World, task: m.Task, period: float = PERCEPTION_PERIOD):
        self.world, self.task, self.period = world, task, period
        self.ids = {c.label: c.id for c in task.constraints}
        self.radius = {c.label: c.radius for c in task.constraints}
        self.statics = static_things(world, self.ids)
        self.next_time: float | None = None

    def poll(self, now: float, pose, people: np.ndarray) -> m.GroundedObjects | None:
        """A GroundedObjects when one is due at `now` (the first call always), else None."""
        if not self.ids or (self.next_time is not None and now < self.next_time - self.period / 4):
            return None  # (the slack absorbs the float drift of a clock summed from 0.05 s steps)
        self.next_time = (now if self.next_time is None else max(now, self.next_time)) + self.period
        things = self.statics + (people_things(people) if "person" in self.ids else [])
        seen = visible(things, pose, self.world.static_occupancy)
        objects = [m.GroundedObject(constraint_id=self.ids[t.label], label=t.label, x=t.x, y=t.y,
                                    radius=self.radius[t.label], confidence=1.0, track_id=t.track_id,
                                    vx=t.vx, vy=t.vy, size=2 * t.extent) for t in seen]
        return m.GroundedObjects(task_id=self.task.task_id, frame_stamp=now, objects=objects, stamp=now)


class DetectorPerception:
    """Sends what the perception service makes of the simulator's camera, every 0.2 s: each frame
    rendered, JPEG / PNG coded as `snhi sim` sends it, and run through the service's own pipeline (the
    learned Mask R-CNN, localisation, tracking, grounding). Unlike the service it takes no time: the
    grounding is there in the same step as the frame."""

    def __init__(self, sim: Simulation, task: m.Task, segmenter, period: float = PERCEPTION_PERIOD):
        from services.perception.pipeline import FramePipeline

        self.sim, self.task, self.period = sim, task, period
        self.pipeline = FramePipeline(segmenter)  # its own tracker: one run's tracks only
        self.next_time: float | None = None
        self.frames = 0

    def poll(self, now: float, pose, people) -> m.GroundedObjects | None:
        if not self.task.constraints or (self.next_time is not None and now < self.next_time - self.period / 4):
            return None
        self.next_time = (now if self.next_time is None else max(now, self.next_time)) + self.period
        self.frames += 1
        frame = encode_rgbd(self.sim.render_rgbd(), self.frames, now)
        color, depth = decode_rgbd(frame)
        found = self.pipeline.run(color, depth, (frame.fx, frame.fy, frame.cx, frame.cy), frame.camera_to_base,
                                  frame.base_pose, now, self.task.constraints)
        return m.GroundedObjects(task_id=self.task.task_id, frame_stamp=now, objects=found.constraints,
                                 unplaced=found.unplaced, stamp=now)


# -- what one run measures -----------------------------------------------------------------------


class Trace:
    """Accumulates one run's metrics, one sample per simulation step."""

    def __init__(self, world: World, zones: dict[str, tuple[str, ...]], radius: float | dict[str, float],
                 robot_radius: float):
        # one zone radius a for all, or one per zone (a recorded task's constraints each have their own)
        self.radius = radius if isinstance(radius, dict) else dict.fromkeys(zones, radius)
        self.robot_radius = robot_radius
        self.zones = zones  # name -> labels, e.g. {"person": ("person",)}
        self.statics = {name: np.array([(t.x, t.y) for t in static_things(world, labels)]).reshape(-1, 2)
                        for name, labels in zones.items()}
        self.last = None
        self.path_length = 0.0
        self.samples = 0
        self.person_clearance = math.inf
        self.inside = dict.fromkeys(zones, 0)
        self.inside_driving = dict.fromkeys(zones, 0)  # ... of those, samples with the robot driving
        self.closest = dict.fromkeys(zones, math.inf)

    def sample(self, pose, people: np.ndarray, driving: bool = False) -> None:
        """One instant: the robot's pose, every person (N, 5), and whether the robot drives (faster
        than MOVING): inside a zone standing, someone came to it; driving, it may have gone there."""
        xy = np.asarray(pose[:2], np.float64)
        if self.last is not None:
            self.path_length += float(np.hypot(*(xy - self.last)))
        self.last = xy
        self.samples += 1
        people = np.asarray(people, np.float64).reshape(-1, 5)
        d_people = np.hypot(*(people[:, :2] - xy).T)
        if len(people):
            edge = float((d_people - people[:, 4]).min()) - self.robot_radius
            self.person_clearance = min(self.person_clearance, edge)
        for name, labels in self.zones.items():
            d = np.hypot(*(self.statics[name] - xy).T)
            if "person" in labels:
                d = np.concatenate([d, d_people])
            nearest = float(d.min()) if len(d) else math.inf
            self.closest[name] = min(self.closest[name], nearest)
            self.inside[name] += nearest < self.radius[name]
            self.inside_driving[name] += nearest < self.radius[name] and driving

    def result(self) -> dict:
        n = max(self.samples, 1)
        return {"path_length": self.path_length, "person_clearance": _finite_or_none(self.person_clearance),
                "zones": {name: {"inside": self.inside[name] / n, "inside_driving": self.inside_driving[name] / n,
                                 "closest": _finite_or_none(self.closest[name])}
                          for name in self.zones}}


def _finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


# -- one run ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Episode:
    world: str
    place: str
    seed: int
    controller: str
    setting: str = "none"
    pose: str = "truth"  # what the navigator drives on: the simulator's true pose, or the localizer's


CONTROLLERS = ("policy", "pursuit", "pursuit-unshielded")
POSES = ("truth", "localizer")


def placed_from(grounded: m.GroundedObjects, shift) -> m.GroundedObjects:
    """The groundings as perception places them on the localizer's pose rather than the true one:
    what it sees is placed relative to the pose it has, so each object moves by `shift`, the
    localizer's pose composed with the inverse of the truth (its error, as a rigid motion)."""
    c, s = math.cos(shift[2]), math.sin(shift[2])
    grounded.objects = [replace(o, x=shift[0] + c * o.x - s * o.y, y=shift[1] + s * o.x + c * o.y,
                                vx=c * o.vx - s * o.vy, vy=s * o.vx + c * o.vy) for o in grounded.objects]
    return grounded


def make_controller(kind: str, policy: Policy | None):
    """A fresh controller for one run (its shield's tracks start empty), on the policy's weights as
    loaded once (policy_snapshot)."""
    if kind == "policy":
        return PolicyController(policy=policy)
    if kind in ("pursuit", "pursuit-unshielded"):
        return PursuitController(shield=kind == "pursuit")
    raise ValueError(f"controller {kind!r}: use one of {', '.join(CONTROLLERS)}")


def run_episode(world: World, ep: Episode, *, max_seconds: float = 90.0, radius: float = 0.8,
                zones: dict[str, tuple[str, ...]] | None = None, policy: Policy | None = None,
                segmenter=None, laser_zones: bool = True, laser: LaserConfig | None = None) -> dict:
    """Drive the navigator from the world's start to `ep.place`; returns the run's record. With a
    segmenter, the constraints are grounded by the perception pipeline on rendered frames instead of
    the oracle. laser_zones: the navigator's zones round the laser's tracks (NavConfig.laser_zones).
    With `ep.pose` "localizer" the navigator drives on the localizer's pose (its filter fed the
    drifting wheel odometry and both lasers, as `snhi localize` is; no pose while it is lost), and
    the groundings are placed on that pose; the score is still taken on the truth. laser: the robot's
    (its field of view, beams and mount, as `snhi sim`'s flags set them; a rear laser opposite a
    180-degree one); None: the one the policy was trained with, at the centre."""
    controller = make_controller(ep.controller, policy)
    if laser is None:  # the robot carries the laser the policy was trained with (pursuit: the default 180 deg one)
        laser = LaserConfig(fov=controller.policy.layout.fov) if isinstance(controller, PolicyController) else LaserConfig()
    labels = parse_setting(ep.setting)
    camera = segmenter is not None and bool(labels)
    sim = Simulation(world, ep.seed, SimConfig(camera_enabled=camera, laser=laser))
    zones = zones if zones is not None else ({ep.setting: labels} if labels else {})
    st = core.make_state(world.static_occupancy, core.NavConfig(controller=ep.controller, laser_zones=laser_zones),
                         controller=controller)
    goal = world.semantic[ep.place].xy
    task = make_task(ep.place, goal, labels, radius)
    eye = DetectorPerception(sim, task, segmenter) if camera else OraclePerception(world, task)
    trace = Trace(world, zones, radius, sim.config.robot.radius)
    trace.sample(sim.robot_pose, sim.people())
    # the shield sees all round with the second laser looking back
    rear_laser = controller.shield_config is not None and laser.fov == math.pi
    # the localizer reads the rear laser where `snhi sim` has one: behind a 180 deg front laser
    loc = SimulatedLocalizer(sim, seed=ep.seed) if ep.pose == "localizer" else None
    pose_errors, lost_s, found = [], 0.0, False
    st, _ = core.step(st, core.Inputs(now=0.0, task=task))
    modes = defaultdict(float)  # seconds spent in each navigator mode
    sent = [0, 0]  # constraints messages, objects in them
    carried = [0, 0]  # the navigator's zones round laser tracks (NavConfig.laser_zones), those round a true person
    moving_hits = 0  # collisions that began while the robot drove (not a person walking into it standing)
    while sim.time < max_seconds - 1e-9 and st.mode not in (m.State.ARRIVED, m.State.FAILED):
        t, (x, y, yaw), (v, w) = sim.time, sim.robot_pose, sim.robot_velocity
        scan = sim.laser_scan(stamp=t)
        rear = sim.laser_scan(rear=True, stamp=t) if rear_laser else None  # as `snhi sim` publishes it on scan/rear
        odom = m.Odometry(x=x, y=y, yaw=yaw, v=v, w=w, stamp=t)
        grounded = eye.poll(t, sim.robot_pose, sim.people())
        localization = None
        if loc is not None:
            loc.update()
            est, wheel = loc.pose(), sim.odometry()
            pose_errors.append(math.hypot(est[0] - x, est[1] - y))
            found |= not loc.lost  # lost from its first fix on (the first scans of a start are no loss)
            lost_s += SIM_STEPS_PER_TICK * sim.config.dt if loc.lost and found else 0.0
            odom = None if loc.lost else m.Odometry(x=est[0], y=est[1], yaw=est[2], v=wheel["v"], w=wheel["w"], stamp=t)
            localization = m.Localization(map_to_odom=list(loc.mcl.correction()), spread=loc.check.spread,
                                          see_through=loc.check.see_through, state="lost" if loc.lost else "tracking",
                                          stamp=t)
            if grounded is not None:  # perception places no frame while the robot is lost
                grounded = None if loc.lost else placed_from(grounded, compose(est, inverse((x, y, yaw))))
        if grounded is not None:
            sent[0], sent[1] = sent[0] + 1, sent[1] + len(grounded.objects)
        sensed = core.Inputs(now=t, scan=scan, rear_scan=rear, odom=odom, localization=localization,
                             constraints=grounded)
        st, _ = core.step(st, sensed)
        st, out = core.step(st, core.Inputs(now=t, tick=True))
        modes[st.mode.value] += SIM_STEPS_PER_TICK * sim.config.dt
        if st.laser_discs and "person" in labels:  # the column is about zones round people
            people = sim.people()
            carried[0] += len(st.laser_discs)
            carried[1] += sum(bool(len(people)) and bool(np.hypot(*(people[:, :2] - (d.x, d.y)).T).min()
                                                         < LASER_ZONE_GATE) for d in st.laser_discs)
        for _ in range(SIM_STEPS_PER_TICK):
            driving = abs(sim.robot_velocity[0]) > MOVING  # before the step: a hit stops the robot
            hits = sim.step(out.cmd.v, out.cmd.w)
            moving_hits += len(hits) if driving else 0
            trace.sample(sim.robot_pose, sim.people(), abs(sim.robot_velocity[0]) > MOVING)
    kinds = defaultdict(int)
    for e in sim.events:
        kinds[e["what"]] += 1
    arrived = st.mode == m.State.ARRIVED
    return {**asdict(ep), "arrived": arrived, "near": arrived and st.reason.startswith(core.NEAR_GOAL),
            "final": st.mode.value, "reason": st.reason,
            "time": round(sim.time, 6), "collisions": sim.collisions, "collisions_by_kind": dict(kinds),
            "collisions_moving": moving_hits,
            "left": math.dist(sim.robot_pose[:2], goal), "seconds_in": {k: round(v, 6) for k, v in modes.items()},
            "plans": dict(st.plans), "grounded": {"messages": sent[0], "objects": sent[1]},
            "laser_zones": {"cycles": carried[0], "on_a_person": carried[1]},
            "pose_error": {"median_m": float(np.median(pose_errors)), "max_m": max(pose_errors), "lost_s": lost_s}
            if pose_errors else None, **trace.result()}


# -- aggregation and tables ----------------------------------------------------------------------


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def summarise(runs: list[dict], zones) -> dict:
    arrived = [r for r in runs if r["arrived"]]
    reached = [r for r in arrived if not r["near"]]  # the goal itself: time and path compare like with like
    row = {"runs": len(runs), "arrived_pct": 100.0 * len(arrived) / len(runs),
           "near_pct": 100.0 * (len(arrived) - len(reached)) / len(runs),
           "collisions": sum(r["collisions"] for r in runs),
           "collisions_moving": sum(r["collisions_moving"] for r in runs),
           "collided_pct": 100.0 * sum(r["collisions"] > 0 for r in runs) / len(runs),
           "mean_time": _mean(r["time"] for r in reached), "mean_path": _mean(r["path_length"] for r in reached),
           "mean_person_clearance": _mean(r["person_clearance"] for r in runs),
           "min_person_clearance": min((r["person_clearance"] for r in runs if r["person_clearance"] is not None),
                                       default=None),
           "stalled_pct": 100.0 * sum(r["seconds_in"].get("blocked", 0) > 0 for r in runs) / len(runs),
           "mean_plans": _mean(sum(r["plans"].values()) for r in runs)}
    carried = [sum(r["laser_zones"][k] for r in runs) for k in ("cycles", "on_a_person")]
    row["laser_zones_on_people_pct"] = 100.0 * carried[1] / carried[0] if carried[0] else None
    localised = [r for r in runs if r.get("pose_error")]  # the runs on the localizer's pose
    row["pose_error_median"] = _mean(r["pose_error"]["median_m"] for r in localised)
    row["pose_error_max"] = max((r["pose_error"]["max_m"] for r in localised), default=None)
    row["lost_pct"] = (100.0 * sum(r["pose_error"]["lost_s"] for r in localised) / sum(r["time"] for r in localised)
                       if localised else None)
    weights = [r["time"] for r in runs]  # the zone time fraction, weighted by each run's length
    for name in zones:
        inside = [r["zones"][name]["inside"] for r in runs]
        row[f"inside_pct[{name}]"] = 100.0 * float(np.average(inside, weights=weights)) if sum(weights) else None
        row[f"closest[{name}]"] = _mean(r["zones"][name]["closest"] for r in runs)
    return row


def aggregate(runs: list[dict], keys: tuple[str, ...], zones) -> list[dict]:
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    return [{**dict(zip(keys, k)), **summarise(g, zones)} for k, g in groups.items()]


def paired_cost(runs: list[dict], settings) -> list[dict]:
    """The paper's comparison: per controller, mean time and path length per setting over the
    (world, place, seed) cases that reached the goal itself under every setting, so each setting drives the
    same cases to the same end."""
    rows = []
    for controller, pose in dict.fromkeys((r["controller"], r.get("pose", "truth")) for r in runs):
        cases: dict[tuple, dict[str, dict]] = {}
        for r in runs:
            if (r["controller"], r.get("pose", "truth")) == (controller, pose):
                cases.setdefault((r["world"], r["place"], r["seed"]), {})[r["setting"]] = r
        both = [c for c in cases.values() if all(s in c and c[s]["arrived"] and not c[s]["near"] for s in settings)]
        row = {"controller": controller, "pose": pose, "cases": len(both), "of": len(cases)}
        for s in settings:
            row[f"time[{s}]"] = _mean(c[s]["time"] for c in both)
            row[f"path[{s}]"] = _mean(c[s]["path_length"] for c in both)
        rows.append(row)
    return rows


def paired_table(rows: list[dict], settings) -> str:
    head = ["controller", "cases at the goal under every setting", *(f"time s: {s}" for s in settings),
            *(f"path m: {s}" for s in settings)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        who = r["controller"] + ("" if r["pose"] == "truth" else f" on the {r['pose']}'s pose")
        cells = [who, f"{r['cases']} of {r['of']}", *(_fmt(r[f"time[{s}]"]) for s in settings),
                 *(_fmt(r[f"path[{s}]"], 2) for s in settings)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _fmt(v, digits: int = 1) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def markdown_table(rows: list[dict], keys: tuple[str, ...], zones) -> str:
    head = [*keys, "runs", "arrived % (at a zone's edge)", "collisions (runs %) [robot moving]", "stalled runs %",
            "plans / run", "time s to the goal", "path m", "person clearance m: mean (min)"]
    for name in zones:
        head += [f"in {name} zone % time", f"closest to {name} m"]
    head += ["laser zones round a person %"]
    localised = any(r["pose_error_max"] is not None for r in rows)
    if localised:
        head += ["pose error m: median (max)", "lost % time"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        collisions = f"{r['collisions']} ({_fmt(r['collided_pct'], 0)}) [{r['collisions_moving']}]"
        clearance = f"{_fmt(r['mean_person_clearance'], 2)} ({_fmt(r['min_person_clearance'], 2)})"
        arrived = f"{_fmt(r['arrived_pct'], 0)} ({_fmt(r['near_pct'], 0)})"
        cells = [*(str(r[k]) for k in keys), str(r["runs"]), arrived, collisions,
                 _fmt(r["stalled_pct"], 0), _fmt(r["mean_plans"]), _fmt(r["mean_time"]), _fmt(r["mean_path"]),
                 clearance]
        for name in zones:
            cells += [_fmt(r[f"inside_pct[{name}]"], 2), _fmt(r[f"closest[{name}]"], 2)]
        cells += [_fmt(r["laser_zones_on_people_pct"])]
        if localised:
            cells += [f"{_fmt(r['pose_error_median'], 3)} ({_fmt(r['pose_error_max'], 2)})", _fmt(r["lost_pct"], 1)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# -- the whole evaluation ------------------------------------------------------------------------


def policy_snapshot(controllers, path=POLICY_PATH) -> Policy | None:
    """Load the policy once, so every run evaluates the same weights while training rewrites the file
    (an .npz, or a training checkpoint .pt, which needs torch)."""
    if "policy" not in controllers:
        return None
    from services.policy_eval.eval import load_policy  # the one loader of both kinds

    return load_policy(path)


def evaluate(routes: dict[str, list[str]], seeds, controllers, settings, *, max_seconds: float = 90.0,
             radius: float = 0.8, policy: Policy | None = None, segmenter=None, laser_zones: bool = True,
             poses=("truth",), laser: LaserConfig | None = None, log=None) -> dict:
    zones = {s: parse_setting(s) for s in settings if parse_setting(s)}
    worlds = {name: load_world(name) for name in routes}
    runs = []
    for name, places in routes.items():
        for place, seed, controller, pose, setting in itertools.product(places, seeds, controllers, poses, settings):
            t0 = time.perf_counter()
            ep = Episode(name, place, seed, controller, setting, pose)
            r = run_episode(worlds[name], ep, max_seconds=max_seconds, radius=radius, zones=zones, policy=policy,
                            segmenter=segmenter, laser_zones=laser_zones, laser=laser)
            runs.append(r)
            if log:
                on = "" if pose == "truth" else f" on the {pose}'s pose"
                print(f"{name}/{place} seed {seed} {controller} {setting}{on}: {r['final']} {r['time']:.1f} s, "
                      f"{r['collisions']} coll. ({time.perf_counter() - t0:.1f} s wall)", file=log, flush=True)
    keys = ("controller", "setting") if tuple(poses) == ("truth",) else ("controller", "pose", "setting")
    return {"settings": list(settings), "zones": zones, "keys": keys, "runs": runs,
            "summary": aggregate(runs, keys, zones),
            "paired": paired_cost(runs, settings),
            "by_world": aggregate(runs, ("world", *keys), zones)}


def report(result: dict, header: str) -> str:
    zones, keys = result["zones"], result["keys"]
    return "\n\n".join([
        header, markdown_table(result["summary"], keys, zones),
        "Time and path length on the same cases (those that reached the goal itself under every setting):",
        paired_table(result["paired"], result["settings"]),
        "Per world:", markdown_table(result["by_world"], ("world", *keys), zones)])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 (the seed changes the people)")
    p.add_argument("--controllers", nargs="+", default=["policy", "pursuit"], choices=CONTROLLERS,
                   help="pursuit-unshielded: pursuit without the laser shield, for comparison")
    p.add_argument("--constraints", nargs="+", default=["none,person"],
                   help="settings, comma-separated or as separate words: none, a COCO label, labels joined by +")
    p.add_argument("--radius", type=float, default=0.8, help="each constraint's a (m)")
    p.add_argument("--max-seconds", type=float, default=90.0, help="episode limit (simulated seconds)")
    p.add_argument("--worlds", nargs="+", default=list(ROUTES), choices=list(ROUTES))
    p.add_argument("--places", nargs="+", help="only these places of ROUTES")
    p.add_argument("--policy", default=str(POLICY_PATH), help="policy .npz (or a training checkpoint .pt)")
    p.add_argument("--perception", choices=["oracle", "light"], default="oracle",
                   help="who grounds the constraints: the oracle stand-in (default), or the perception pipeline "
                        "with the light Mask R-CNN on rendered camera frames (slow: about 0.1 s a frame)")
    p.add_argument("--no-laser-zones", dest="laser_zones", action="store_false",
                   help="zones only round what perception grounds, not carried on by the laser's tracks")
    p.add_argument("--poses", nargs="+", default=["truth"], choices=POSES,
                   help="what the navigator drives on: the simulator's true pose, and/or the localizer's from "
                        "drifting wheel odometry and the lasers (as `just up` runs it)")
    add_laser_args(p)
    p.add_argument("--json", help="write every run and both tables here")
    p.add_argument("--markdown", help="write the tables here")
    args = p.parse_args(argv)
    settings = [s.strip() for arg in args.constraints for s in arg.split(",") if s.strip()]
    try:
        for s in settings:
            parse_setting(s)
    except ValueError as e:
        p.error(str(e))
    routes = {w: [pl for pl in ROUTES[w] if not args.places or pl in args.places] for w in args.worlds}
    routes = {w: pls for w, pls in routes.items() if pls}
    if not routes:
        p.error("no route left: --places names none of ROUTES' places in --worlds")
    try:
        laser = laser_from_args(args, RobotConfig().radius)
    except ValueError as e:
        p.error(str(e))
    policy = policy_snapshot(args.controllers, args.policy)
    policy_step = policy.meta.get("step") if policy else None
    segmenter = None
    if args.perception == "light":  # torchvision before the first rendering Simulation (perception README)
        from services.perception.segmenter import load_segmenter

        segmenter = load_segmenter("light", threads=1)
    t0 = time.perf_counter()
    result = evaluate(routes, range(args.seeds), args.controllers, settings, max_seconds=args.max_seconds,
                      radius=args.radius, policy=policy, segmenter=segmenter,
                      laser_zones=args.laser_zones, poses=args.poses, laser=laser,
                      log=sys.stderr)
    header = (f"{len(result['runs'])} runs: {sum(map(len, routes.values()))} routes x {args.seeds} seeds x "
              f"{len(args.controllers)} controllers x " + ("" if args.poses == ["truth"] else f"{len(args.poses)} poses x ")
              + f"{len(settings)} constraint settings; a = {args.radius} m, "
              f"limit {args.max_seconds:g} s" + (f"; policy step {policy_step}" if policy else "")
              + f"; perception {args.perception}" + ("" if args.laser_zones else ", no laser zones")
              + ("" if laser == LaserConfig() else f"; laser {math.degrees(laser.fov):g} deg, {laser.beams} beams, at "
                                          f"({laser.mount[0]:g}, {laser.mount[1]:g}) m")
              + f"; {time.perf_counter() - t0:.0f} s wall")
    text = report(result, header)
    print(text)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(text + "\n")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "policy_step": policy_step, **result}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
