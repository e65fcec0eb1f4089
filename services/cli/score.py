"""`snhi score LOG`: what a recorded run of the simulator did, task by task, against its ground truth.

A log recorded with the simulator (`just up` records every key to logs/<time>/all.mcap) holds what
every node said and also the simulator's truth (`sim/truth`, `sim/collision`), which no navigation
node reads. This command puts the two side by side, for each task nlp started:

- the outcome: the navigator's final status (arrived, failed with its reason, cancelled, or none
  before the log ends), how long it took, the path driven and how far from the goal it ended;
- collisions, by what was hit, and how many began with the robot driving;
- for each constraint, the share of the task's time the robot's centre spent inside a zone of
  radius a round a true object of its label (a person anywhere, seen or not: a "violation", as
  `snhi eval-nav` measures it with an oracle perception), how much of it with the robot driving
  (standing, someone came to it), and the closest it came;
- perception against the truth, for the constraint labels: in each camera frame it grounded, the
  true objects it could have seen (within 5 m, in the camera's field of view and with a line of sight
  on the static map, as `eval-nav`'s oracle sends them), how many it placed within 0.5 m, one to one
  (recall), how many of its objects within 5 m lie within 0.5 m of a true one, seen by that measure
  or not (precision: a person half in view, or seen over a low table, is one; a zone round nobody is
  not), how many were a second grounding of one object, how far off the found ones were (the
  published track, which the costmap draws), and its latency from the camera frame to the grounding
  on the network;
- the pose the navigator drove on (`odom`, the localizer's in `just up`) against the truth at the
  same stamps.

    snhi score logs/latest/all*.mcap             # a table per task (all.mcap, and its parts after an hour)
    snhi score run.mcap --json > score.json      # the same as JSON
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from bisect import bisect_left
from collections import Counter, defaultdict
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from services.onboard.compare import (MOVING, VIEW_RANGE, Thing, Trace, people_things, static_things,
                                      visible)
from services.sim.robot import RobotConfig, wrap
from shared import keys
from shared import messages as m
from shared.mcaplog import Paths, ReadResult, label, notes, read_messages, recording
from shared.world import World, load_world

MATCH_GATE = 0.5  # m: a grounded object this near a true one of its label found it
READ = [keys.TASK, keys.STATUS, keys.CONSTRAINTS, keys.DETECTIONS, keys.RGBD, keys.ODOM, keys.SIM_TRUTH,
        keys.SIM_COLLISION]


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", metavar="FILE",
                        help="an MCAP log recorded with the simulator running (a split one: its parts, in any order)")
    parser.add_argument("--world", help="the simulated world (default: the one the simulator said it ran)")
    parser.add_argument("--robot", help="the robot whose keys to read (default: the only one in the log)")
    parser.add_argument("--json", action="store_true", help="print the scores as JSON")


@dataclass
class Record:
    """One logged message: when the recorder got it (one clock for every node) and what it was."""

    t: float
    msg: object


@dataclass
class Log:
    """A log's messages by topic, in the order they were recorded."""

    robot: str
    by_topic: dict[keys.Topic, list[Record]] = field(default_factory=lambda: defaultdict(list))
    camera: dict[float, float] = field(default_factory=dict)  # a camera frame's stamp -> when it was on the network
    undecodable: int = 0
    truncated: bool = False

    def __getitem__(self, topic: keys.Topic) -> list[Record]:
        return self.by_topic[topic]

    def between(self, topic: keys.Topic, t0: float, t1: float) -> list[Record]:
        return [r for r in self.by_topic[topic] if t0 <= r.t <= t1]


def read_log(paths: Paths, robot: str | None = None) -> Log:
    path, result = label(recording(paths)), ReadResult()
    logs: dict[str, Log] = {}
    for s in read_messages(paths, [f"{keys.ROOT}/*/{t.suffix}" for t in READ], result):
        topic, name = keys.topic_for_key(s.key), s.key.split("/")[1]
        log = logs.setdefault(name, Log(name))
        if topic is keys.RGBD:  # only when each frame was sent: the images stay out of memory
            log.camera[s.message.stamp] = s.log_time
        elif topic is not None:
            log.by_topic[topic].append(Record(s.log_time, s.message))
    if robot is None and len(logs) > 1:
        raise ValueError(f"{path} holds robots {', '.join(sorted(logs))}: say which with --robot")
    log = logs.get(robot) if robot is not None else next(iter(logs.values()), None)
    if log is None:
        raise ValueError(f"{path}: nothing of robot {robot!r} in the log" if robot else f"{path}: no snhi messages")
    log.undecodable, log.truncated = len(result.undecodable), result.truncated
    for records in log.by_topic.values():
        records.sort(key=lambda r: r.t)
    return log


def simulated_world(log: Log) -> str | None:
    """The world the simulator ran, as its truth says (or its first status, "simulating campus", in a
    log recorded before the truth said it)."""
    named = [r.msg.world for r in log[keys.SIM_TRUTH] if r.msg.world]
    said = [r.msg.reason for r in log[keys.STATUS] if r.msg.node == "sim" and r.msg.reason.startswith("simulating ")]
    return named[0] if named else said[0].split(" ", 1)[1] if said else None


# -- the ground truth at any instant -------------------------------------------------------------


class Truth:
    """The simulator's truth, interpolated between its samples (5 Hz) on the simulator's clock, the
    clock camera frames are stamped with."""

    def __init__(self, records: list[Record]):
        self.samples = sorted((r.msg for r in records), key=lambda s: s.stamp)
        self.stamps = [s.stamp for s in self.samples]

    def at(self, stamp: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(robot pose (3,), people (N, 5)) at `stamp`, or None outside the samples."""
        if not self.samples or not self.stamps[0] <= stamp <= self.stamps[-1]:
            return None
        k = bisect_left(self.stamps, stamp)
        b = self.samples[k]
        a = self.samples[max(k - 1, 0)]
        pa, pb = np.asarray(a.robot_pose, np.float64), np.asarray(b.robot_pose, np.float64)
        span = b.stamp - a.stamp
        f = (stamp - a.stamp) / span if span > 0 else 1.0
        pose = pa + f * np.array([pb[0] - pa[0], pb[1] - pa[1], wrap(pb[2] - pa[2])])
        people_a, people_b = np.asarray(a.people, np.float64), np.asarray(b.people, np.float64)
        people = people_a + f * (people_b - people_a) if people_a.shape == people_b.shape else people_b
        return pose, people


# -- one task ------------------------------------------------------------------------------------


def task_windows(log: Log) -> list[dict]:
    """Each task nlp started: its first and last revision, and when and how it ended."""
    tasks: dict[str, dict] = {}
    ends = []  # (time, task id or "" for whatever runs, outcome, reason, revision), in the order they came
    for r in log[keys.TASK]:
        t = r.msg
        if t.active and t.task_id not in tasks:
            tasks[t.task_id] = {"first": t, "last": t, "start": r.t, "end": None, "outcome": None, "reason": ""}
        elif t.task_id in tasks or not t.task_id:  # a revision; "": a stop sent past nlp, or by a restarted one
            ends.append((r.t, t.task_id, None if t.active else "cancelled", f"cancelled by {t.instruction!r}", t))
    stops = [(r.t, r.msg.task_id) for r in log[keys.TASK] if not r.msg.active]
    for r in log[keys.STATUS]:
        st = r.msg
        if st.node == "onboard" and st.final and st.task_id in tasks:
            if st.state == m.State.IDLE and any(abs(t - r.t) < 1.0 and i in (st.task_id, "") for t, i in stops):
                continue  # the stop it obeyed says how the task ended, whichever reached the recorder first
            ends.append((r.t, st.task_id, st.state.value, st.reason, None))
    for t, task_id, outcome, reason, revision in sorted(ends, key=lambda e: e[0]):
        begun = [w for w in tasks.values() if w["start"] <= t]
        for w in ([tasks[task_id]] if task_id else [max(begun, key=lambda w: w["start"])] if begun else []):
            if w["end"] is not None or t < w["start"]:
                continue  # over already (a stop after the arrival cancels nothing), or not begun
            if revision is not None and task_id:
                w["last"] = revision
            if outcome is not None:
                w["end"], w["outcome"], w["reason"] = t, outcome, reason
    ordered = sorted(tasks.values(), key=lambda w: w["start"])
    last_t = max((recs[-1].t for recs in log.by_topic.values() if recs), default=0.0)
    for w, after in zip(ordered, ordered[1:] + [None]):
        if w["end"] is None:  # replaced by the next task before it ended, or the log stopped first
            w["end"] = after["start"] if after is not None else last_t
            w["outcome"] = "replaced" if after is not None else "unfinished"
    return ordered


def score_task(log: Log, truth: Truth, world: World, w: dict, robot_radius: float) -> dict:
    task: m.Task = w["last"]
    t0, t1 = w["start"], w["end"]
    radius = {c.label: c.radius for c in task.constraints if c.label}
    zones = {label: (label,) for label in radius}
    trace = Trace(world, zones, radius, robot_radius)
    odom = log.between(keys.ODOM, t0 - 1.0, t1)
    odom_t = [r.t for r in odom]

    def driving_at(t: float) -> bool:
        k = bisect_left(odom_t, t) - 1
        return k >= 0 and abs(odom[k].msg.v) > MOVING

    samples = log.between(keys.SIM_TRUTH, t0, t1)
    for r in samples:
        trace.sample(r.msg.robot_pose, r.msg.people, driving_at(r.t))

    hits = log.between(keys.SIM_COLLISION, t0, t1)
    by_kind: dict[str, int] = defaultdict(int)
    for r in hits:
        by_kind[r.msg.what] += 1
    end_pose = samples[-1].msg.robot_pose if samples else None
    traced = trace.result()
    pose_errors = [math.hypot(r.msg.x - at[0][0], r.msg.y - at[0][1]) for r in odom
                   if r.t >= t0 and r.msg.frame == "map" and (at := truth.at(r.msg.stamp)) is not None]
    return {
        "task_id": task.task_id, "instruction": w["first"].instruction, "goal": task.goal_place,
        "constraints": [{"label": c.label, "object": c.object, "radius": c.radius} for c in task.constraints],
        "outcome": w["outcome"], "reason": w["reason"], "seconds": round(t1 - t0, 3),
        "path_length": round(traced["path_length"], 3),
        "left": round(math.dist(end_pose[:2], task.goal_xy), 3) if end_pose is not None else None,
        "collisions": len(hits), "collisions_by_kind": dict(by_kind),
        "collisions_moving": sum(driving_at(r.t) for r in hits),
        "person_clearance": traced["person_clearance"],
        "zones": traced["zones"], "truth_samples": len(samples),
        "perception": score_perception(log, truth, world, task, t0, t1) if radius else None,
        "pose_error": _spread(pose_errors),
    }


def _spread(errors: list[float]) -> dict | None:
    if not errors:
        return None
    return {"samples": len(errors), "median": round(float(np.median(errors)), 4),
            "p95": round(float(np.percentile(errors, 95)), 4), "max": round(float(np.max(errors)), 4)}


def score_perception(log: Log, truth: Truth, world: World, task: m.Task, t0: float, t1: float) -> dict:
    """How perception's groundings of the task's labels compare with what was there to see."""
    labels = {c.label for c in task.constraints if c.label}
    frames: dict[float, dict] = {}  # frame stamp -> {(label, track id): object}, and when it was published
    for topic in (keys.CONSTRAINTS, keys.DETECTIONS):
        for r in log.between(topic, t0, t1):
            if r.msg.task_id != task.task_id:
                continue
            f = frames.setdefault(r.msg.frame_stamp, {"objects": {}, "t": r.t})
            f["t"] = max(f["t"], r.t)
            for o in r.msg.objects:
                if o.label in labels:
                    f["objects"][(o.label, o.track_id)] = o
    statics = static_things(world, labels)
    visible_n = found = placed = near_n = near_found = twice = 0
    errors, latencies = [], []
    first = min((f["t"] for f in frames.values()), default=None)
    for stamp, f in sorted(frames.items()):
        if stamp in log.camera:
            latencies.append(f["t"] - log.camera[stamp])
        at = truth.at(stamp)
        if at is None:
            continue
        pose, people = at
        things = statics + (people_things(people) if "person" in labels else [])
        seen = visible(things, pose, world.static_occupancy)
        objects = list(f["objects"].values())
        near = {j for j, o in enumerate(objects) if math.dist((o.x, o.y), pose[:2]) <= VIEW_RANGE}
        pairs = _matches(seen, objects)
        visible_n, found, placed = visible_n + len(seen), found + len(pairs), placed + len(objects)
        owner = [_nearest(things, o) for o in objects]  # the true object each grounding is of, if any
        near_n += len(near)
        near_found += sum(owner[j] is not None for j in near)
        twice += sum(n - 1 for n in Counter(k for k in owner if k is not None).values())
        errors += [d for _, _, d in pairs]
    q = (lambda v, p: round(float(np.percentile(v, p)), 3) if v else None)  # noqa: E731
    return {"frames": len(frames), "first_after": round(first - t0, 3) if first is not None else None,
            "visible": visible_n, "found": found, "recall": round(found / visible_n, 3) if visible_n else None,
            "objects": placed, "objects_near": near_n, "precision": round(near_found / near_n, 3) if near_n else None,
            "duplicates": twice,
            "error_median": q(errors, 50), "error_p90": q(errors, 90),
            "latency_median": q(latencies, 50), "latency_p90": q(latencies, 90)}


def _nearest(things: list[Thing], o: m.GroundedObject) -> int | None:
    """The index of the true object of its label within MATCH_GATE of a grounding, nearest first."""
    d = [(math.dist((t.x, t.y), (o.x, o.y)), k) for k, t in enumerate(things) if t.label == o.label]
    best = min(d, default=None)
    return best[1] if best is not None and best[0] <= MATCH_GATE else None


def _matches(truths: list[Thing], objects: list[m.GroundedObject]) -> list[tuple[int, int, float]]:
    """(truth index, object index, distance) of one-to-one pairs of the same label within MATCH_GATE."""
    if not truths or not objects:
        return []
    cost = np.array([[math.dist((t.x, t.y), (o.x, o.y)) if t.label == o.label else 1e6 for o in objects]
                     for t in truths])
    rows, cols = linear_sum_assignment(cost)
    return [(i, j, float(cost[i, j])) for i, j in zip(rows, cols) if cost[i, j] <= MATCH_GATE]


def score_log(paths: Paths, world: str | None = None, robot: str | None = None) -> dict:
    path, log = label(recording(paths)), read_log(paths, robot)
    name = world or simulated_world(log)
    if not log[keys.SIM_TRUTH]:
        raise ValueError(f"{path}: no sim/truth in the log: it was not recorded with the simulator running")
    if name is None:
        raise ValueError(f"{path}: neither the simulator's truth nor its status says which world ran; give --world")
    w, truth = load_world(name), Truth(log[keys.SIM_TRUTH])  # the truth interpolated, built once for every task
    tasks = [score_task(log, truth, w, win, RobotConfig().radius) for win in task_windows(log)]
    return {"files": [str(f) for f in recording(paths)], "robot": log.robot, "world": name, "undecodable": log.undecodable,
            "truncated": log.truncated, "tasks": tasks, "all": pooled(tasks)}


def pooled(tasks: list[dict]) -> dict:
    """The tasks together: outcomes counted, zone time weighted by each task's length, perception's
    counts summed."""
    outcomes: dict[str, int] = defaultdict(int)
    for t in tasks:
        outcomes[t["outcome"]] += 1
    zone_time: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0])  # label -> [time inside, time]
    for t in tasks:
        for label, z in t["zones"].items():
            zone_time[label][0] += z["inside"] * t["seconds"]
            zone_time[label][1] += t["seconds"]
    seen = [t["perception"] for t in tasks if t["perception"]]
    total = {k: sum(p[k] for p in seen) for k in ("visible", "found")}
    arrived = [t for t in tasks if t["outcome"] == "arrived"]
    return {"tasks": len(tasks), "outcomes": dict(outcomes),
            "mean_seconds_arrived": round(float(np.mean([t["seconds"] for t in arrived])), 3) if arrived else None,
            "collisions": sum(t["collisions"] for t in tasks),
            "collisions_moving": sum(t["collisions_moving"] for t in tasks),
            "zones_inside": {label: round(inside / span, 4) if span else None
                             for label, (inside, span) in zone_time.items()},
            "perception_recall": round(total["found"] / total["visible"], 3) if total["visible"] else None,
            "pose_error_max": max((t["pose_error"]["max"] for t in tasks if t["pose_error"]), default=None)}


# -- printing ------------------------------------------------------------------------------------


def _fmt(v, unit: str = "", digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f}{unit}"


def describe(score: dict) -> list[str]:
    lines = [f"{label(score['files'])}: robot {score['robot']}, world {score['world']}, {len(score['tasks'])} task(s)"
             + (" (the log is cut short)" if score["truncated"] else "")]
    for t in score["tasks"]:
        lines.append(f"task {t['task_id']}: {t['instruction']!r}")
        lines.append(f"  outcome {t['outcome']}" + (f" ({t['reason']})" if t["reason"] else "")
                     + f" after {t['seconds']:.1f} s; path {t['path_length']:.2f} m, {_fmt(t['left'], ' m')} from "
                     f"the {t['goal']}")
        kinds = ", ".join(f"{n} {k}" for k, n in sorted(t["collisions_by_kind"].items()))
        lines.append(f"  collisions {t['collisions']}" + (f" ({kinds}; {t['collisions_moving']} with the robot "
                                                            "driving)" if t["collisions"] else "")
                     + f"; closest person edge {_fmt(t['person_clearance'], ' m')}")
        for c in t["constraints"]:
            z = t["zones"].get(c["label"])
            if z is not None:
                lines.append(f"  zone {c['label']} (a = {c['radius']:g} m): inside {100 * z['inside']:.1f}% of the "
                             f"time ({100 * z['inside_driving']:.1f}% driving), closest {_fmt(z['closest'], ' m')}")
        p = t["perception"]
        if p is not None:
            lines.append(f"  perception: {p['frames']} frames, the first {_fmt(p['first_after'], ' s')} after the "
                         f"task; found {p['found']} of {p['visible']} visible (recall {_fmt(p['recall'])}), "
                         f"precision {_fmt(p['precision'])}, {p['duplicates']} found twice; error median {_fmt(p['error_median'], ' m')}, "
                         f"p90 {_fmt(p['error_p90'], ' m')}; latency median {_fmt(p['latency_median'], ' s')}, "
                         f"p90 {_fmt(p['latency_p90'], ' s')}")
        if (e := t["pose_error"]) is not None:
            lines.append(f"  the pose it drove on against the truth: median {e['median']:.3f} m, p95 {e['p95']:.3f} m, "
                         f"max {e['max']:.3f} m")
    a = score["all"]
    if a["tasks"] > 1:
        outcomes = ", ".join(f"{n} {k}" for k, n in sorted(a["outcomes"].items()))
        zones = ", ".join(f"{label} {100 * v:.1f}%" for label, v in a["zones_inside"].items() if v is not None)
        lines.append(f"all {a['tasks']} tasks: {outcomes}; arrived in {_fmt(a['mean_seconds_arrived'], ' s', 1)} on "
                     f"average; {a['collisions']} collision(s), {a['collisions_moving']} driving; time inside zones: "
                     f"{zones or '-'}; perception recall {_fmt(a['perception_recall'])}; pose error at most "
                     f"{_fmt(a['pose_error_max'], ' m', 3)}")
    return lines


def run(args: argparse.Namespace) -> int:
    for note in notes(args.files):
        print(f"snhi score: {note}", file=sys.stderr)
    score = score_log(args.files, args.world, args.robot)
    print(json.dumps(score, indent=2) if args.json else "\n".join(describe(score)))
    return 0
