"""The perception service: RGB-D frames + the active Task -> constraint objects in the map.

    snhi perception [--model light|resnet50] [--weights PATH] [--score 0.5] [--threads 2]

In:  rgbd (RGBDFrame, latest=True: always the newest frame; older ones are dropped and counted,
     never queued), task (Task), localization (Localization, newest only: a frame whose base_pose is
     in the wheel odometry's frame is placed in the map with its map -> odom correction).
Out: constraints (GroundedObjects: the detections that ground the active task's constraints, in the
     map frame, with track ids and velocities), detections (GroundedObjects: every other detection,
     constraint_id -1, radius 0, for display).
Queryable: snhi/<robot>/perception/labels answers a DetectorInfo: the model and the COCO names it can
     detect. nlp asks before it accepts a constraint: the light model has learnt 15 of the 80.

With no task, an inactive task or a task without constraints, nothing is published on constraints
(the planner keeps no constraint discs); with a constrained task, every processed frame publishes
one GroundedObjects, possibly with an empty list ("none seen in this frame").

Bad input never stops the node; each is counted and logged (at most once a second per kind):
`rgbd.corrupt` (an image that does not decode), `rgbd.size_mismatch` (colour/depth not the frame's
size), `rgbd.too_large` (a frame or image header saying more than shared.images.MAX_PIXELS pixels,
refused before decoding), `rgbd.bad_size` (a side under 16 px, or one over 8 times the other),
`rgbd.bad_intrinsics` (fx or fy not within 1..1e5 px, cx or cy far outside the image, or not finite),
`rgbd.bad_pose` (camera_to_base no rigid transform, base_pose short, or either not finite, not real
or beyond 1e5 m), `rgbd.bad_depth_scale` (not within 1e-6..1 m a unit), `rgbd.bad_stamp` (not finite,
more than 1 s ahead of this host's clock or more than 10 s old), `rgbd.unlocalised` (a base_pose in
frame "odom" while no localizer says it is tracking the robot), `rgbd.bad_pose_frame` (a base_pose
neither in "map" nor in "odom"), `localization.rejected` (a correction that is not 3 finite numbers),
`rgbd.not_newer` (no newer than the
newest frame processed, by less than 1 s), `task.rejected` (a task no node can act on: the current
task stands), `task.empty` (a task with no constraints), `task.undetectable` (a task with a
constraint label the model cannot detect: nlp had no answer from this node when it took it).
Counters also hold `frames.processed`, `latency_ms.total` (decode to publish), `age_ms.total` (frame
stamp to publish), `detections.total`, `detections.no_depth`, `detections.too_far`,
`detections.same_object`, and the stats rates include `processed` (frames/s).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from shared import keys, messages
from shared.images import ImageTooLarge, decode_rgbd
from shared.poses import compose
from shared.runtime import Node, add_zenoh_args, config_from_args

from .pipeline import FramePipeline
from .tracking import Tracker

# s a frame's stamp may be ahead of this host's clock: two hosts' clocks agree better than this, and
# a frame from further ahead would send the tracker's clock forward and reset every track
FUTURE_STAMP_S = 1.0
MAX_FRAME_AGE_S = 10.0  # an older frame says nothing of where people are now (the navigator stops after 6 s)
MAX_DEPTH_SCALE = 1.0  # m per depth unit (1 mm is usual)
MIN_DEPTH_SCALE = 1e-6  # ... and below a micrometre it is a mistake (in float32 it may round to 0: "nobody there")
MIN_SIDE, MAX_ASPECT = 16, 8  # px, and width / height either way: a 4096 x 1 frame crashed the model's resize
MIN_FOCAL, MAX_FOCAL = 1.0, 1e5  # px: fx = 1e-300 put objects 1e301 m away
MAX_POSE = 1e5  # m from the map origin, as onboard accepts


def _pose_problem(camera_to_base, base_pose) -> str | None:
    """Why the frame's poses are unusable (None: they are usable). An all-zero transform (one never
    set) put every object at the robot itself, a lethal disc; a scaled one multiplied distances."""
    try:
        cam, base = np.asarray(camera_to_base), np.asarray(base_pose[:3])
    except (TypeError, ValueError):  # an array of strings, say
        return "not numbers"
    if cam.dtype.kind not in "fiu" or base.dtype.kind not in "fiu":
        return f"not real numbers ({cam.dtype}, {base.dtype})"
    cam, base = cam.astype(np.float64), base.astype(np.float64)
    if cam.size != 16 or base.size < 3 or not np.isfinite(cam).all() or not np.isfinite(base).all():
        return "camera_to_base is not 4 x 4, or base_pose not (x, y, yaw), or not finite"
    cam = cam.reshape(4, 4)
    rot = cam[:3, :3]
    if not (np.allclose(cam[3], [0, 0, 0, 1], atol=1e-6) and np.allclose(rot.T @ rot, np.eye(3), atol=1e-3)
            and np.linalg.det(rot) > 0):
        return "camera_to_base is no rigid transform (a rotation and a translation)"
    if max(abs(base[0]), abs(base[1]), *np.abs(cam[:3, 3])) > MAX_POSE:
        return f"a position beyond {MAX_POSE:g} m"
    return None


def add_args(parser: argparse.ArgumentParser) -> None:
    add_zenoh_args(parser)
    parser.add_argument("--model", default="light", choices=["light", "resnet50"],
                        help="light: the project's MobileNetV3 Mask R-CNN (default); resnet50: the paper's, "
                             "needs models/perception/maskrcnn_resnet50_fpn_coco.pth")
    parser.add_argument("--weights", help="weights file (default: the model's file under models/perception/)")
    parser.add_argument("--score", type=float, default=0.5, help="detection score threshold (default 0.5)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--max-range", type=float, default=8.0, help="ignore detections farther than this (m)")
    parser.add_argument("--gate", type=float, default=1.0, help="tracking association gate (m)")
    parser.add_argument("--track-timeout", type=float, default=2.0, help="drop a track unseen this long (s)")
    parser.add_argument("--embed-fallback", action="store_true",
                        help="ground constraints whose label is not a COCO label by embedding similarity")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after this many seconds")


class Perception:
    """The service's logic on a Node: handlers for task and rgbd; testable without zenoh traffic."""

    def __init__(self, node: Node, segmenter, tracker: Tracker | None = None, *, max_range: float = 8.0,
                 similarity=None):
        self.node = node
        self.pipeline = FramePipeline(segmenter, tracker, max_range=max_range, similarity=similarity)
        self.task: messages.Task | None = None
        self.pub_constraints = node.publisher(keys.CONSTRAINTS)
        self.pub_detections = node.publisher(keys.DETECTIONS)
        self._lat: list[float] = []
        self._newest: float | None = None  # the stamp of the newest frame processed
        self.localization: messages.Localization | None = None
        node.subscribe(keys.TASK, self.on_task)
        node.subscribe(keys.LOCALIZATION, self.on_localization, latest=True)
        node.subscribe(keys.RGBD, self.on_rgbd, latest=True)
        node.queryable(keys.service(node.robot, "perception/labels"), lambda _payload: self.detector())
        node.every(10.0, self.report)

    def detector(self) -> messages.DetectorInfo:
        seg = self.pipeline.seg
        return messages.DetectorInfo(model=seg.name, labels=sorted(seg.labels))

    def recover_task(self, timeout: float = 2.0, tries: int = 5, pause: float = 0.5) -> None:
        """Ask nlp for the task it holds: a perception started (or restarted) while the robot is on a
        task would otherwise ground nothing until the next instruction, and the robot would wait.
        A query sent before the router has told this fresh session where nlp's queryable is gets no
        reply at all (seen in CI), so it is asked again, `tries` times, until nlp answers."""
        for attempt in range(tries):
            replies = list(self.node.session.get(keys.service(self.node.robot, "nlp/task"), timeout=timeout))
            for reply in replies:
                if reply.ok:
                    try:
                        task = messages.decode(reply.ok.payload.to_bytes(), messages.Task)
                    except messages.DecodeError as e:
                        return self.drop("task.malformed", error=str(e))
                    self.node.log.info("task recovered from nlp", task_id=task.task_id, revision=task.revision)
                    return self.on_task(task)
            if replies:
                return  # nlp answered that it holds none (a task said meanwhile waits in the queue)
            if attempt < tries - 1:
                time.sleep(pause)

    def drop(self, what: str, **fields) -> None:
        self.node.counters.inc(what)
        self.node.warn_limited(what, "dropped", reason=what, **fields)

    def on_task(self, task: messages.Task) -> None:
        if (problem := task.problem()) is not None:  # dropped: the task we have stands
            return self.drop("task.rejected", task_id=task.task_id, problem=problem)
        if not task.active:
            self.task = None
            self.node.log.info("task cancelled", task_id=task.task_id)
            return
        if not task.constraints:
            self.node.counters.inc("task.empty")
            self.node.log.info("task without constraints: publishing none", task_id=task.task_id)
        self.task = task
        self.node.log.info("task", task_id=task.task_id, revision=task.revision,
                           constraints=[(c.id, c.label, c.radius) for c in task.constraints])
        if blind := sorted({c.label for c in task.constraints} - self.pipeline.seg.labels):
            self.node.counters.inc("task.undetectable")  # grounded all the same: nothing will match them
            self.node.warn_limited("task.undetectable", "the model cannot detect these constraint objects",
                                   task_id=task.task_id, labels=blind, model=self.pipeline.seg.name)

    def on_localization(self, loc: messages.Localization) -> None:
        try:
            usable = len(loc.map_to_odom) == 3 and np.isfinite(np.asarray(loc.map_to_odom, np.float64)).all()
        except (TypeError, ValueError):
            usable = False
        if not usable:
            return self.drop("localization.rejected", map_to_odom=repr(loc.map_to_odom)[:80])
        self.localization = loc

    def map_pose(self, frame: messages.RGBDFrame) -> list[float] | None:
        """The robot's pose in the map when the frame was taken (None: it cannot be placed)."""
        if frame.pose_frame == "map":
            return list(frame.base_pose[:3])
        if frame.pose_frame != "odom":
            return self.drop("rgbd.bad_pose_frame", frame=frame.pose_frame[:40])
        loc = self.localization
        if loc is None or loc.state != "tracking":  # no localizer, or it has lost the robot
            return self.drop("rgbd.unlocalised", state=loc.state if loc else "no localizer heard")
        return list(compose(loc.map_to_odom, frame.base_pose[:3]))

    def on_rgbd(self, frame: messages.RGBDFrame) -> None:
        t0 = time.time()
        w, h = frame.width, frame.height
        if min(w, h) < MIN_SIDE or max(w, h) > MAX_ASPECT * min(w, h):  # the model's resize would give 0 px
            return self.drop("rgbd.bad_size", width=w, height=h)
        if not (np.isfinite([frame.fx, frame.fy, frame.cx, frame.cy]).all()
                and MIN_FOCAL <= frame.fx <= MAX_FOCAL and MIN_FOCAL <= frame.fy <= MAX_FOCAL
                and -w <= frame.cx <= 2 * w and -h <= frame.cy <= 2 * h):
            return self.drop("rgbd.bad_intrinsics", fx=frame.fx, fy=frame.fy, cx=frame.cx, cy=frame.cy)
        if (problem := _pose_problem(frame.camera_to_base, frame.base_pose)) is not None:
            return self.drop("rgbd.bad_pose", problem=problem)
        cam = np.asarray(frame.camera_to_base, np.float64).reshape(4, 4)
        if (base_pose := self.map_pose(frame)) is None:
            return
        if not (np.isfinite(frame.depth_scale) and MIN_DEPTH_SCALE <= frame.depth_scale <= MAX_DEPTH_SCALE):
            return self.drop("rgbd.bad_depth_scale", depth_scale=frame.depth_scale)  # or every depth reads 0: "nobody"
        age = time.time() - frame.stamp
        if not (np.isfinite(frame.stamp) and -FUTURE_STAMP_S <= age <= MAX_FRAME_AGE_S):
            return self.drop("rgbd.bad_stamp", stamp=frame.stamp)
        # re-sent, or overtaken on the way (its objects would start second tracks); a second or more
        # back is a clock set back or a camera restarted, which the tracker starts afresh for
        if self._newest is not None and self._newest - 1.0 <= frame.stamp <= self._newest:
            return self.drop("rgbd.not_newer", stamp=frame.stamp, newest=self._newest)
        try:
            color, depth = decode_rgbd(frame)
        except ImageTooLarge as e:
            return self.drop("rgbd.too_large", error=str(e))
        except ValueError as e:
            kind = "rgbd.size_mismatch" if "the frame says" in str(e) else "rgbd.corrupt"
            return self.drop(kind, error=str(e))
        task = self.task
        constraints = task.constraints if task is not None else []
        self._newest = frame.stamp
        found = self.pipeline.run(color, depth, (frame.fx, frame.fy, frame.cx, frame.cy), cam, base_pose,
                                  frame.stamp, constraints)
        for what, n in found.counts.items():
            self.node.counters.inc(what, n)
        task_id = task.task_id if task is not None else ""
        if constraints:
            self.pub_constraints.put(messages.GroundedObjects(task_id=task_id, frame_stamp=frame.stamp,
                                                              objects=found.constraints, unplaced=found.unplaced))
        self.pub_detections.put(messages.GroundedObjects(task_id=task_id, frame_stamp=frame.stamp,
                                                         objects=found.others))
        t1 = time.time()
        self.node.counters.inc("frames.processed")
        self.node.counters.arrived("processed", t1)
        self.node.counters.inc("latency_ms.total", int(round((t1 - t0) * 1000)))
        self.node.counters.inc("age_ms.total", int(round(max(0.0, t1 - frame.stamp) * 1000)))
        self._lat.append(t1 - t0)

    def report(self) -> None:
        if not self._lat:
            return
        lat = np.array(self._lat) * 1000
        self._lat = []
        _, rates = self.node.counters.snapshot()
        self.node.log.info("perception", fps=rates.get("processed", 0.0), frames=len(lat),
                           latency_ms_median=round(float(np.median(lat)), 1),
                           latency_ms_p90=round(float(np.percentile(lat, 90)), 1),
                           dropped=self.node.counters.get("rgbd.dropped"))


def run(args: argparse.Namespace) -> int:
    from .segmenter import WeightsError, load_segmenter

    try:
        seg = load_segmenter(args.model, args.weights, score_threshold=args.score, threads=args.threads)
    except WeightsError as e:
        print(f"snhi perception: {e}", file=sys.stderr)
        return 2
    similarity = None
    if args.embed_fallback:
        from services.nlp.embed import shared_embedder

        similarity = shared_embedder().similarity
    node = Node("perception", args.robot, config_from_args(args), log_level=args.log_level)
    try:
        perception = Perception(node, seg, Tracker(gate=args.gate, timeout=args.track_timeout),
                                max_range=args.max_range, similarity=similarity)
        perception.recover_task()
        node.log.info("ready", model=seg.name, iteration=seg.meta.get("iteration"))
        node.spin(args.duration)
    finally:
        node.close()
    return 0
