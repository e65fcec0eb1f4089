"""`snhi sim`: the simulator as a zenoh node, standing in for the Turtlebot driver on the robot's keys.

    snhi sim --world campus [--seed 0] [--fast] [--duration 60] [--rgbd-rate 5] ...

Out: scan (LaserScan), scan/rear (LaserScan: a second laser looking back, which the policy's shield
uses to see all round; --no-rear-laser: none), each with its laser's mount as its origin
(--laser-mount X Y: the front laser there, the rear one opposite; default the centre), odom (Odometry, the true pose; with --wheel-odometry
odom/wheel instead: the wheel odometry, which drifts, as a real base's driver has it, and
`snhi localize` gives the map pose), rgbd (RGBDFrame, with the pose odom gives),
sim/truth (SimTruth), sim/collision (Collision, one per event) and one Status at start. In: cmd_vel
(VelocityCommand), newest wins, with a stop watchdog like a real base's.

One fixed-step timer on the node's loop thread advances the simulation by `dt` and publishes each
stream when its period (in simulated time) has elapsed, so the rates are exact in simulated time and
the camera (which owns a GL context) is only ever touched from that thread. Modes:

- realtime (default): the number of steps taken follows the wall clock (steps owed = elapsed / dt),
  so timer jitter never accumulates into drift. A loop more than `MAX_CATCHUP` steps behind drops the
  backlog (counted in `loop.dropped_steps`) rather than spiral; simulated time then lags wall time
  by what was dropped.
- fast (`--fast`): step as fast as the CPU allows, in batches of at most `FAST_BATCH_S` wall seconds
  so cmd_vel is still read between them; nothing sleeps.

In both modes a message's stamp is `epoch + sim_time`, where epoch is the wall time at the start
(moved on by any dropped steps in realtime, so stamps stay on the wall clock). The cmd_vel watchdog
counts wall seconds since the last command in realtime mode and simulated seconds in fast mode.
`--duration` is simulated seconds in both modes.
"""

from __future__ import annotations

import argparse
import math
import signal
import threading
import time

import numpy as np

from services.sim.laser import add_laser_args, laser_from_args
from shared import images, keys, messages
from shared.runtime import Node, add_zenoh_args, config_from_args

MAX_CATCHUP = 5  # realtime: at most this many steps in one tick; a larger backlog is dropped
FAST_BATCH_S = 0.02  # fast: wall seconds of stepping between looks at the inbox


def add_args(parser: argparse.ArgumentParser) -> None:
    add_zenoh_args(parser)
    parser.add_argument("--world", default="campus",
                        help="campus, lab, or a world folder / world.yaml (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="same seed, same people (default %(default)s)")
    parser.add_argument("--dt", type=float, default=0.05, help="simulation step, s (default %(default)s)")
    parser.add_argument("--scan-rate", type=float, default=10.0, metavar="HZ", help="laser (default %(default)s)")
    parser.add_argument("--odom-rate", type=float, default=20.0, metavar="HZ", help="odometry (default %(default)s)")
    parser.add_argument("--rgbd-rate", type=float, default=5.0, metavar="HZ",
                        help="RGB-D camera; 0 disables the camera (default %(default)s)")
    parser.add_argument("--truth-rate", type=float, default=5.0, metavar="HZ",
                        help="ground truth on sim/truth; 0 disables it (default %(default)s)")
    parser.add_argument("--wheel-odometry", action="store_true",
                        help="publish drifting wheel odometry on odom/wheel (frame odom) instead of the true pose on "
                             "odom, as a real base does: run `snhi localize` for the map pose")
    parser.add_argument("--no-people", action="store_true", help="spawn no pedestrians")
    add_laser_args(parser)
    parser.add_argument("--no-rear-laser", dest="rear_laser", action="store_false",
                        help="no second laser looking back on scan/rear (it needs a 180-degree front laser; "
                             "the policy's shield uses it to see all round)")
    parser.add_argument("--cmd-timeout", type=float, default=0.5, metavar="S",
                        help="stop the robot when cmd_vel is older than this (default %(default)s)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after this many simulated seconds")
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument("--realtime", dest="fast", action="store_false",
                        help="advance with the wall clock (default)")
    timing.add_argument("--fast", dest="fast", action="store_true",
                        help="step as fast as possible; rates are in simulated time")
    parser.set_defaults(fast=False)


class _Stream:
    """One output published every `period` simulated seconds (the first on the first step)."""

    def __init__(self, name: str, rate: float, publish):
        self.name, self.publish = name, publish
        self.period = 1.0 / rate
        self.next = 0.0

    def due(self, t: float) -> bool:
        if t + 1e-9 < self.next:
            return False
        self.next += self.period
        if self.next <= t + 1e-9:  # a rate above 1/dt: publish once per step, never a burst
            self.next = t + self.period
        return True


class SimNode:
    """The simulation and its node; everything here runs on the node's loop thread."""

    def __init__(self, node: Node, sim, args: argparse.Namespace):
        self.node, self.sim, self.args = node, sim, args
        self.dt = sim.config.dt
        self.fast = bool(args.fast)
        self.cmd = (0.0, 0.0)
        self.cmd_at = -math.inf  # clock() when the newest command arrived
        self.frame_id = 0
        self.steps = 0
        self.reported_collisions = 0
        self.odom_topic = keys.ODOM_WHEEL if args.wheel_odometry else keys.ODOM
        self.pubs = {t: node.publisher(t) for t in (keys.SCAN, keys.SCAN_REAR, self.odom_topic, keys.RGBD,
                                                      keys.SIM_TRUTH, keys.SIM_COLLISION, keys.STATUS)}
        self.streams = [_Stream("odom", args.odom_rate, self.publish_odom) if args.odom_rate > 0 else None,
                        _Stream("scan", args.scan_rate, self.publish_scan) if args.scan_rate > 0 else None,
                        _Stream("rgbd", args.rgbd_rate, self.publish_rgbd) if args.rgbd_rate > 0 else None,
                        _Stream("sim/truth", args.truth_rate, self.publish_truth) if args.truth_rate > 0 else None]
        self.streams = [s for s in self.streams if s is not None]
        for s in self.streams:
            if s.period < self.dt - 1e-9:
                node.log.warning("rate above the step rate: published once per step", stream=s.name,
                                 rate=round(1 / s.period, 3), step_rate=round(1 / self.dt, 3))
        node.subscribe(keys.CMD_VEL, self.on_cmd, latest=True)
        self.clearance = sim.world.static_occupancy.distance_field()  # m to the nearest wall, for sim/carry
        node.subscribe(keys.SIM_CARRY, self.on_carry, name="sim/carry")
        self.t0 = self.epoch = self.wall0 = 0.0

    # -- time ------------------------------------------------------------------------------------
    def clock(self) -> float:
        """What the watchdog measures: wall seconds in realtime, simulated seconds in fast mode."""
        return self.sim.time if self.fast else time.monotonic()

    def stamp(self) -> float:
        return self.epoch + self.sim.time

    # -- input -----------------------------------------------------------------------------------
    def on_cmd(self, cmd: messages.VelocityCommand) -> None:
        # realtime: a command stamped further from now than the watchdog allows is a delayed or replayed
        # one, and moves nothing (in fast mode the simulated clock runs ahead of the sender's)
        if not self.fast and not abs(time.time() - cmd.stamp) <= self.args.cmd_timeout:
            self.node.counters.inc("cmd_vel.stale")
            self.node.warn_limited("stale", "velocity command stamped too far from now: ignored",
                                   age=round(time.time() - cmd.stamp, 3) if math.isfinite(cmd.stamp) else None)
            return
        if math.isfinite(cmd.v) and math.isfinite(cmd.w):
            self.cmd = (cmd.v, cmd.w)
        else:
            self.node.counters.inc("cmd_vel.nonfinite")
            self.node.warn_limited("nonfinite", "non-finite velocity command: stopping", v=cmd.v, w=cmd.w)
            self.cmd = (0.0, 0.0)
        self.cmd_at = self.clock()

    def on_carry(self, pose: messages.Odometry) -> None:
        """Lift the robot and set it down at a map pose, stopped: its wheels never turn, so its odometry
        does not see the move, as a robot a person carried off (what a localizer must notice)."""
        xy = np.array([pose.x, pose.y])
        if pose.frame != "map" or not all(math.isfinite(v) for v in (pose.x, pose.y, pose.yaw)):
            why = f"a pose on the map (frame 'map', finite) is needed, not {pose.frame!r}"
        elif not self.sim.world.static_occupancy.is_free(xy) \
                or self.clearance[tuple(self.sim.world.static_occupancy.world_to_cell(xy))] < self.sim.config.robot.radius:
            why = f"({pose.x:g}, {pose.y:g}) is not in free space of {self.sim.world.name}, a robot's radius from walls"
        else:
            self.sim.set_robot_pose((pose.x, pose.y, pose.yaw))
            self.cmd = (0.0, 0.0)  # set down stopped: the next command moves it again
            self.node.counters.inc("sim/carry.done")
            self.node.log.info("carried", to=[round(pose.x, 3), round(pose.y, 3), round(pose.yaw, 3)])
            return
        self.node.counters.inc("sim/carry.rejected")
        self.node.warn_limited("sim/carry.rejected", "not carried", error=why)

    def command(self) -> tuple[float, float]:
        """The command in force, after the watchdog."""
        if self.cmd != (0.0, 0.0) and self.clock() - self.cmd_at > self.args.cmd_timeout:
            self.cmd = (0.0, 0.0)
            self.node.counters.inc("cmd_vel.watchdog_stops")
            self.node.log.info("cmd_vel stale: stopping", sim_time=round(self.sim.time, 3),
                               timeout=self.args.cmd_timeout)
        return self.cmd

    # -- output ----------------------------------------------------------------------------------
    def _put(self, topic: keys.Topic, stream: str, msg) -> None:
        self.pubs[topic].put(msg)
        self.node.counters.arrived(stream, time.time())  # so `snhi status` shows publish rates

    def odometry(self) -> tuple[tuple[float, float, float], tuple[float, float], str]:
        """(pose, velocity, frame) as the driver knows them: the truth, or the wheels' odometry."""
        if self.odom_topic is keys.ODOM:
            return self.sim.robot_pose, self.sim.robot_velocity, "map"
        o = self.sim.odometry()
        return (o["x"], o["y"], o["yaw"]), (o["v"], o["w"]), "odom"

    def publish_odom(self) -> None:
        (x, y, yaw), (v, w), frame = self.odometry()
        self._put(self.odom_topic, self.odom_topic.suffix,
                  messages.Odometry(x=x, y=y, yaw=yaw, v=v, w=w, frame=frame, stamp=self.stamp()))

    def publish_scan(self) -> None:
        stamp = self.stamp()
        lasers = [(keys.SCAN, False)] + ([(keys.SCAN_REAR, True)] if self.args.rear_laser else [])
        for topic, rear in lasers:
            self._put(topic, topic.suffix, self.sim.laser_scan(rear=rear, stamp=stamp))

    def publish_rgbd(self) -> None:
        rgbd = self.sim.render_rgbd()
        self.frame_id += 1
        frame = images.encode_rgbd(rgbd, self.frame_id, self.stamp())
        pose, _, frame.pose_frame = self.odometry()  # the camera's driver knows what the base's knows
        frame.base_pose = [float(v) for v in pose]
        self._put(keys.RGBD, "rgbd", frame)

    def publish_truth(self) -> None:
        people = np.asarray(self.sim.people(), np.float32).reshape(-1, 5)
        self._put(keys.SIM_TRUTH, "sim/truth", messages.SimTruth(
            sim_time=float(self.sim.time), robot_pose=[float(v) for v in self.sim.robot_pose], people=people,
            collisions=self.sim.collisions, world=self.sim.world.name, stamp=self.stamp()))

    def publish_status(self, reason: str) -> None:
        self.pubs[keys.STATUS].put(messages.Status(node="sim", state=messages.State.IDLE, reason=reason))

    def on_collision(self, event: dict) -> None:
        x, y = (float(v) for v in np.asarray(event.get("position", (0.0, 0.0)), np.float64).ravel()[:2])
        msg = messages.Collision(sim_time=float(event.get("time", self.sim.time)), what=str(event["what"]),
                                 label=str(event.get("label", "")), x=x, y=y, stamp=self.stamp())
        self.pubs[keys.SIM_COLLISION].put(msg)
        self.node.counters.inc("collisions")
        self.node.log.warning("collision", what=msg.what, label=msg.label, id=str(event.get("id", "")),
                              x=round(x, 3), y=round(y, 3), sim_time=round(msg.sim_time, 3))

    # -- the loop --------------------------------------------------------------------------------
    def step(self) -> None:
        v, w = self.command()
        for event in self.sim.step(v, w):
            self.on_collision(event)
        self.steps += 1
        t = self.sim.time
        for s in self.streams:
            if s.due(t):
                try:
                    s.publish()
                except Exception as e:  # e.g. no GL for the camera: the other streams carry on
                    self.node.counters.inc(f"{s.name}.errors")
                    self.node.warn_limited(f"error:{s.name}", "publish failed", stream=s.name,
                                           error=f"{type(e).__name__}: {e}")
        if self.args.duration is not None and t >= self.args.duration - 1e-9:
            self.node.stop()

    def tick_realtime(self) -> None:
        owed = int((time.monotonic() - self.t0) / self.dt) - self.steps
        if owed > MAX_CATCHUP:
            dropped = owed - 1
            self.t0 += dropped * self.dt
            self.epoch += dropped * self.dt
            owed = 1
            self.node.counters.inc("loop.dropped_steps", dropped)
            self.node.warn_limited("behind", "loop behind real time: dropped steps", dropped=dropped)
        for _ in range(owed):
            if self.node.stopping:
                break
            self.step()

    def tick_fast(self) -> None:
        end = time.monotonic() + FAST_BATCH_S
        while not self.node.stopping and time.monotonic() < end:
            self.step()

    def start(self) -> None:
        self.wall0 = time.monotonic()
        self.epoch = time.time() - self.sim.time
        self.t0 = time.monotonic()  # steps are owed from here; the timer's first call is one dt later
        self.publish_status(f"simulating {self.sim.world.name}")
        if self.fast:
            self.node.every(1e-6, self.tick_fast)
        else:
            self.node.every(self.dt, self.tick_realtime)
        self.node.log.info("simulating", world=self.sim.world.name, mode="fast" if self.fast else "realtime",
                           dt=self.dt, people=len(self.sim.people()), camera=self.args.rgbd_rate > 0)

    def summary(self) -> dict:
        wall = time.monotonic() - self.wall0
        return {"sim_time": round(self.sim.time, 3), "wall_s": round(wall, 3), "steps": self.steps,
                "speedup": round(self.sim.time / wall, 2) if wall > 0 else None,
                "collisions": self.sim.collisions, "dropped_steps": self.node.counters.get("loop.dropped_steps"),
                "watchdog_stops": self.node.counters.get("cmd_vel.watchdog_stops")}


def run(args: argparse.Namespace) -> int:
    from services.sim import RobotConfig, Simulation, SimConfig  # sets MUJOCO_GL before MuJoCo loads

    if args.dt <= 0:
        raise SystemExit("--dt must be positive")
    if args.cmd_timeout <= 0:
        raise SystemExit("--cmd-timeout must be positive")
    try:
        laser = laser_from_args(args, RobotConfig().radius)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    args.rear_laser = args.rear_laser and args.laser_fov == 180.0  # it completes a 180-degree laser only
    # SIGINT/SIGTERM during start-up (loading the world, opening the session) still stop cleanly;
    # node.spin() installs the Node's own handlers. A background job inherits SIGINT ignored.
    early = {"stop": False, "node": None}

    def on_signal(*_):
        early["stop"] = True
        if early["node"] is not None:
            early["node"].request_stop()  # no lock in a signal handler

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, on_signal)
    sim = Simulation(args.world, seed=args.seed,
                     config=SimConfig(dt=args.dt, people=not args.no_people, camera_enabled=args.rgbd_rate > 0,
                                      laser=laser))
    try:
        node = Node("sim", args.robot, config_from_args(args), log_level=args.log_level)
        try:
            early["node"] = node
            sn = SimNode(node, sim, args)
            sn.start()
            if early["stop"]:
                node.stop()
            node.spin()
            node.log.info("finished", **sn.summary())
            sn.publish_status(f"stopped after {sim.time:.1f} s simulated")
        finally:
            node.close()
    finally:
        sim.close()
    return 0
