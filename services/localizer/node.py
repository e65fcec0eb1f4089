"""`snhi localize`: where the robot is on the map, from its wheel odometry and its lasers (Monte Carlo
localisation, services/localizer/mcl.py), for a base whose driver knows only its odometry.

    snhi localize --world campus [--initial-pose X Y YAW] [--lost-spread 0.5] [--lost-see-through 0.35]
                  [--relocate-after 3]

In:  odom/wheel (Odometry in frame "odom": it drifts), scan and scan/rear (LaserScan, newest only),
     initialpose (Odometry in frame "map": where the robot is, said by a person; the filter starts
     again round it).
Out: odom (Odometry in frame "map": every wheel odometry sample, corrected; what the navigator
     drives on), localization (Localization: the map -> odom correction and the particles' spread,
     after each filter update; what perception places a camera frame with), status (Status, when the
     robot is found or lost).

The filter starts round the world's robot start (or `--initial-pose`), known to 0.25 m; it tracks
the robot from there (it finds it again from 1.5 m or 0.5 rad off, not from 2-3 m). A robot lost for
`--relocate-after` seconds is searched for on the whole map (services/localizer/relocate.py, on a
thread of its own while the filter goes on), again every as many seconds while it stays lost: where
its scan fits one place, and no other alike, and a second search at least a second later finds the
same place, the filter starts again there and is judged as after a pose a person gives; where it
fits two places alike, or none, the status says so, and its pose on `initialpose` settles it. Each
front scan, with the rear one taken at the same time when there is one, is matched at the odometry
pose of its stamp (interpolated between the wheel samples round it). The robot is lost while the
particles spread over more than `--lost-spread`, or while the lasers see through the map's walls at
the pose (`--lost-see-through`, services/localizer/lost.py): nothing is published on `odom` then,
and the navigator, told so on `localization`, holds the robot still, and the status says why; the
filter searches meanwhile, weighing every scan with its particles wandering, and the robot goes on
once it has the pose again.
"""

from __future__ import annotations

import argparse
import bisect
import math
from collections import deque

import numpy as np

from services.localizer.lost import LostCheck, LostRule
from services.localizer.mcl import Mcl, MclConfig
from services.localizer.relocate import RELOCATE_AFTER, Relocation, Relocator
from shared import keys, messages
from shared.poses import compose
from shared.runtime import Node, add_zenoh_args, config_from_args
from shared.scans import rays
from shared.world import load_world

HISTORY_S = 5.0  # s of wheel odometry kept, to find the pose at a scan's stamp
MAX_GAP_S = 0.15  # s: a scan further than this from every wheel sample has no odometry pose
REAR_SYNC_S = 0.05  # s: a rear scan this close to the front one was taken with it
RESTART_S = 1.0  # s: wheel odometry this much older than the newest held comes from a driver started again


def add_args(parser: argparse.ArgumentParser) -> None:
    add_zenoh_args(parser)
    parser.add_argument("--world", default="campus", help="world whose static map to localise on (default %(default)s)")
    parser.add_argument("--initial-pose", type=float, nargs=3, metavar=("X", "Y", "YAW"),
                        help="where the robot starts on the map (default: the world's robot start)")
    parser.add_argument("--particles", type=int, default=MclConfig.particles, help="(default %(default)s)")
    parser.add_argument("--lost-spread", type=float, default=LostRule.spread, metavar="M",
                        help="particles spread over this are a robot lost: no pose is published (default %(default)s)")
    parser.add_argument("--lost-see-through", type=float, default=LostRule.see_through, metavar="SHARE",
                        help="so is a pose at which this share of the readings goes through the map's walls, on "
                             f"the mean of {LostRule.window} scans (1 s at 10 Hz; default %(default)s; 1: never; "
                             "raise it for a map that lacks doors left open)")
    parser.add_argument("--relocate-after", type=float, default=RELOCATE_AFTER, metavar="S",
                        help="search the whole map for a robot lost this long, and again as often while it stays "
                             "lost (default %(default)s; 0: never, only a pose given on initialpose finds it)")
    parser.add_argument("--seed", type=int, default=0, help="the filter's random stream (default %(default)s)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after this many seconds")


def _finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


class Localizer:
    """The filter and its node. Everything runs on the node's loop thread but the search of the
    whole map, which runs on its own (services/localizer/relocate.py, `Relocator`)."""

    def __init__(self, node: Node, mcl: Mcl, lost: LostRule = LostRule(), relocate_after: float = RELOCATE_AFTER):
        self.node, self.mcl, self.lost = node, mcl, LostCheck(lost)
        self.relocator = Relocator(mcl, relocate_after, lost, background=True)
        self.wheel: deque[tuple[float, tuple[float, float, float], tuple[float, float]]] = deque()
        # ^ (stamp, pose, (v, w)), oldest first
        self.rear: messages.LaserScan | None = None  # the newest rear scan
        self.pending: messages.LaserScan | None = None  # a front scan waiting for its rear one
        self.correction: tuple[float, float, float] | None = None  # map -> odom, once a scan has been matched
        self.pubs = {t: node.publisher(t) for t in (keys.ODOM, keys.LOCALIZATION, keys.STATUS)}
        node.subscribe(keys.ODOM_WHEEL, self.on_wheel, name="odom/wheel")
        node.subscribe(keys.SCAN, self.on_scan, latest=True, name="scan")
        node.subscribe(keys.SCAN_REAR, self.on_rear, latest=True, name="scan/rear")
        node.subscribe(keys.INITIAL_POSE, self.on_initial_pose, name="initialpose")

    @property
    def tracking(self) -> bool:
        return self.lost.tracking

    def reject(self, stream: str, why: str) -> None:
        self.node.counters.inc(f"{stream}.rejected")
        self.node.warn_limited(f"{stream}.rejected", "dropped an unusable sample", error=why)

    def restart(self, why: str) -> None:
        """The filter starts again: no pose until the scans fit it, and the status says so (whoever
        gave the pose waits for the answer after this one)."""
        self.lost.reset()
        self.pubs[keys.STATUS].put(messages.Status(node="localizer", state=messages.State.BLOCKED,
                                                   reason=f"{why}: matching the scans to it; no pose until they fit"))

    def refuse_pose(self, why: str) -> None:
        """Counted, and said on status (a person gave it, and waits for an answer); the state stays."""
        self.reject("initialpose", why)
        self.pubs[keys.STATUS].put(messages.Status(
            node="localizer", state=messages.State.IDLE if self.tracking else messages.State.BLOCKED,
            reason=f"initial pose refused: {why}"))

    def on_wheel(self, odom: messages.Odometry) -> None:
        if not _finite(odom.x, odom.y, odom.yaw, odom.v, odom.w, odom.stamp):
            return self.reject("odom/wheel", "pose, velocity and stamp must be finite numbers")
        if odom.frame == "map":  # a driver that knows the map pose needs no localizer: two poses would mix
            return self.reject("odom/wheel", "wheel odometry in frame 'map': publish it on odom, without snhi localize")
        if self.wheel and odom.stamp <= self.wheel[-1][0]:
            if self.wheel[-1][0] - odom.stamp <= RESTART_S:
                return self.reject("odom/wheel", "older than the odometry held (out of order)")
            # its clock went back by seconds: the driver started again, its odom frame with it
            self.node.log.warning("wheel odometry went back in time: the driver started again; the pose is "
                                  "found afresh from the next scans", by_s=round(self.wheel[-1][0] - odom.stamp, 3))
            self.wheel.clear()
            self.mcl.last_odom = None  # the particles stay where they are; no motion from the old frame
            self.correction, self.pending = None, None
            self.relocator.reset()
            self.restart("the wheel odometry started again (a driver restarted)")
        pose = (odom.x, odom.y, odom.yaw)
        self.wheel.append((odom.stamp, pose, (odom.v, odom.w)))
        while self.wheel[-1][0] - self.wheel[0][0] > HISTORY_S:
            self.wheel.popleft()
        if self.tracking:
            x, y, yaw = compose(self.correction, pose)
            self.pubs[keys.ODOM].put(messages.Odometry(x=x, y=y, yaw=yaw, v=odom.v, w=odom.w, frame="map",
                                                       stamp=odom.stamp))

    def on_initial_pose(self, pose: messages.Odometry) -> None:
        if pose.frame != "map" or not _finite(pose.x, pose.y, pose.yaw):
            return self.refuse_pose(f"a pose on the map (frame 'map', finite) is needed, not {pose.frame!r}")
        if not self.mcl.map.is_free(np.array([pose.x, pose.y])):
            return self.refuse_pose(f"({pose.x:g}, {pose.y:g}) is not in free space of the map")
        self.start_at((pose.x, pose.y, pose.yaw), f"initial pose ({pose.x:g}, {pose.y:g}, {pose.yaw:g})")
        self.node.log.info("initial pose", x=pose.x, y=pose.y, yaw=pose.yaw)

    def start_at(self, pose: tuple[float, float, float], why: str, sigma: tuple[float, float] | None = None) -> None:
        """The filter starts again round `pose` (a person's, or the search's, known to `sigma`, m and
        rad: default the initial pose's): no pose is published until the scans fit it."""
        self.mcl.reset(pose, *(sigma or (None, None)))
        self.correction = None  # matched afresh at the next scan
        self.relocator.reset()
        self.restart(why)
        # perception holds the last correction: told it is void, it places no frame until the next one
        self.pubs[keys.LOCALIZATION].put(messages.Localization(map_to_odom=[0.0, 0.0, 0.0], spread=math.inf,
                                                               state="lost", stamp=messages.now()))

    def on_search(self, answer: Relocation) -> None:
        """A search of the whole map: the filter starts again at its answer (two searches agreed), or
        the status says what it found and when it looks again (the robot holds meanwhile)."""
        checking = self.relocator.pending is not None
        self.node.counters.inc("relocate.found" if answer.pose else "relocate.checking" if checking
                               else "relocate.no_answer")
        (self.node.log.info if answer.pose or checking else self.node.log.warning)(
            "a search of the whole map", reason=answer.reason, took_s=round(answer.seconds, 2))
        if answer.pose is not None:
            return self.start_at(answer.pose, answer.reason, self.relocator.start_sigma)
        then = "" if checking else f"; searched again in {self.relocator.after:g} s, or give its pose on " \
                                   "initialpose (snhi pose X Y YAW)"
        self.pubs[keys.STATUS].put(messages.Status(node="localizer", state=messages.State.BLOCKED,
                                                   reason=f"lost: a search of the whole map: {answer.reason}{then}"))

    def on_scan(self, scan: messages.LaserScan) -> None:
        if problem := scan.problem():
            return self.reject("scan", problem)
        if self.pending is not None:  # its rear scan never came: it is matched alone
            self.match(self.pending, None)
        self.pending = None
        rear = self.rear
        if rear is None or rear.range_max != scan.range_max:  # no rear laser (or not one to score with it)
            return self.match(scan, None)
        if abs(rear.stamp - scan.stamp) <= REAR_SYNC_S:
            return self.match(scan, rear)
        self.pending = scan  # the rear scan of this instant is on its way: a driver sends one after the other

    def on_rear(self, scan: messages.LaserScan) -> None:
        if problem := scan.problem():
            return self.reject("scan/rear", problem)
        self.rear = scan
        front = self.pending
        if front is not None and abs(scan.stamp - front.stamp) <= REAR_SYNC_S:
            self.pending = None
            self.match(front, scan if scan.range_max == front.range_max else None)  # (one to score with it)

    def odometry_at(self, stamp: float) -> tuple[float, float, float] | None:
        """The wheel odometry pose at `stamp`: interpolated between the samples round it, or carried on
        from the newest at its velocity (a scan that came before its wheel sample); None where no
        sample is near enough."""
        stamps = [t for t, _, _ in self.wheel]
        i = bisect.bisect_left(stamps, stamp)
        if i < len(stamps) and stamps[i] == stamp:
            return self.wheel[i][1]
        if 0 < i < len(stamps):
            (t0, a, _), (t1, b, _) = self.wheel[i - 1], self.wheel[i]
            if t1 - t0 <= 2 * MAX_GAP_S:
                f = (stamp - t0) / (t1 - t0)
                turn = (b[2] - a[2] + math.pi) % (2 * math.pi) - math.pi
                return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * turn)
        if i == len(stamps) and stamps and stamp - stamps[-1] <= MAX_GAP_S:
            (x, y, yaw), (v, w) = self.wheel[-1][1], self.wheel[-1][2]
            dt = stamp - stamps[-1]
            return (x + v * dt * math.cos(yaw + 0.5 * w * dt), y + v * dt * math.sin(yaw + 0.5 * w * dt), yaw + w * dt)
        near = [j for j in (i - 1, i) if 0 <= j < len(stamps) and abs(stamps[j] - stamp) <= MAX_GAP_S]
        return self.wheel[near[0]][1] if near else None

    def match(self, scan: messages.LaserScan, rear: messages.LaserScan | None) -> None:
        """Weigh the filter on a front scan, with the rear one of the same instant when there is one."""
        odom = self.odometry_at(scan.stamp)
        if odom is None:
            self.node.counters.inc("scan.no_odometry")
            self.node.warn_limited("scan.no_odometry", "no wheel odometry near the scan's stamp: not matched",
                                   stamp=scan.stamp, held=len(self.wheel))
            return
        readings = rays(scan) if rear is None else rays(scan) + rays(rear)  # each from its laser's mount
        searching = self.correction is not None and not self.tracking  # held still: it searches at every scan
        if self.mcl.update(odom, readings, search=searching):
            self.node.counters.inc("updates")
            self.correction = self.mcl.correction()
        elif self.correction is None:
            return
        # judged at every scan, moved or not: a robot carried off with its wheels still is lost too
        pose = compose(self.correction, odom)
        changed = self.lost.judge(self.mcl.spread(), self.mcl.see_through(pose, readings))
        self.pubs[keys.LOCALIZATION].put(messages.Localization(
            map_to_odom=list(self.correction), spread=self.lost.spread, match=self.mcl.match,
            see_through=self.lost.see_through, state="tracking" if self.tracking else "lost", stamp=scan.stamp))
        if changed:
            reason = (f"localised at ({pose[0]:.2f}, {pose[1]:.2f}, {math.degrees(pose[2]):.0f} deg): " if self.tracking
                      else "lost: ") + self.lost.reason()
            if not self.tracking:
                reason += "; no pose is published, so the robot holds still"
                if self.relocator.after:
                    reason += f"; the whole map is searched for it after {self.relocator.after:g} s"
            self.pubs[keys.STATUS].put(messages.Status(node="localizer", state=messages.State.IDLE if self.tracking
                                                       else messages.State.BLOCKED, reason=reason))
            (self.node.log.info if self.tracking else self.node.log.warning)(
                "tracking" if self.tracking else "lost", reason=reason)
        if (answer := self.relocator.step(scan.stamp, self.tracking, readings, odom)) is not None:
            self.on_search(answer)


def run(args: argparse.Namespace) -> int:
    if args.particles < 10:
        raise ValueError("--particles must be at least 10")
    lost = LostRule(spread=args.lost_spread, see_through=args.lost_see_through)  # refuses bad limits, naming the flag
    world = load_world(args.world)
    start = tuple(args.initial_pose) if args.initial_pose else tuple(world.robot_start)
    if not world.static_occupancy.is_free(np.asarray(start[:2])):
        raise ValueError(f"the initial pose ({start[0]:g}, {start[1]:g}) is not in free space of {args.world}")
    mcl = Mcl(world.static_occupancy, MclConfig(particles=args.particles), seed=args.seed)
    mcl.reset(start)
    node = Node("localizer", args.robot, config_from_args(args), log_level=args.log_level)
    localizer = None
    try:
        localizer = Localizer(node, mcl, lost, args.relocate_after)
        node.log.info("localising", world=args.world, start=[round(v, 3) for v in start], particles=args.particles)
        node.spin(args.duration)
    finally:
        if localizer is not None:
            localizer.relocator.close()  # none begun any more
        node.close()
    return 0
