"""The onboard navigator node: zenoh in and out around `core.step`, and an MCAP of all of it.

In:  task (Task), constraints (GroundedObjects), scan (LaserScan, newest only), odom (Odometry,
     newest only), localization (Localization, newest only: while the localizer says "lost", hold).
Out: cmd_vel (VelocityCommand, every tick), path/local (Path, every tick while navigating),
     path/global (Path, on each plan), costmap (Costmap, max-pooled to 0.1 m, 1 Hz),
     status (Status, on each change and every few seconds as a heartbeat).

Every sample it handles and every record it sends goes into one MCAP log, in the order it happened
(handlers and timers share one loop thread), so `replay_commands` can feed the inputs back through
`core.step` and compare the commands.
"""

from __future__ import annotations

import argparse
import functools
import time
from pathlib import Path

from services.onboard import core
from services.onboard.control import SupervisorConfig
from services.onboard.costmap import CostmapConfig
from services.onboard.planning import GlobalPlannerConfig
from shared import keys, messages
from shared.mcaplog import LogWriter, Paths, add_split_args, claim, log_parts, read_raw, split_options
from shared.runtime import Node, add_zenoh_args, config_from_args
from shared.world import load_world

INPUTS = {keys.TASK: "task", keys.CONSTRAINTS: "constraints", keys.SCAN: "scan", keys.SCAN_REAR: "rear_scan",
          keys.ODOM: "odom", keys.LOCALIZATION: "localization"}
MAX_INPUT_BYTES = 1 << 20  # each input is a few kB; decoding 13 MB would hold the control loop for seconds


def decode_input(topic: keys.Topic, payload: bytes) -> tuple[bytes, object]:
    """(the payload, to record, and its record). Runs on zenoh's thread, before a keep-newest
    subscription drops a sample: every malformed one is counted, and a huge one never reaches the loop."""
    if len(payload) > MAX_INPUT_BYTES:
        raise messages.DecodeError(f"{len(payload)} bytes, more than the {MAX_INPUT_BYTES} an input may have")
    return payload, messages.decode(payload, topic.type)


def add_args(parser: argparse.ArgumentParser) -> None:
    add_zenoh_args(parser)
    parser.add_argument("--world", default="campus", help="world whose static map to plan on (default %(default)s)")
    parser.add_argument("--record", metavar="FILE", help="MCAP of inputs and outputs (default logs/onboard/<time>.mcap; one that exists is refused)")
    parser.add_argument("--no-record", action="store_true", help="record nothing")
    add_split_args(parser)
    parser.add_argument("--rate", type=float, default=10.0, metavar="HZ", help="control rate (default %(default)s)")
    parser.add_argument("--costmap-rate", type=float, default=1.0, metavar="HZ", help="costmap publishing (default 1)")
    parser.add_argument("--heartbeat", type=float, default=2.0, metavar="S", help="status heartbeat period")
    parser.add_argument("--planner", choices=["rrtconnect", "rrtstar"], default="rrtconnect")
    parser.add_argument("--controller", choices=["policy", "pursuit", "auto"], default="policy",
                        help="the RL policy (default), pure pursuit of the A* path, or auto (the policy when "
                             "models/policy/policy.npz exists, else pursuit)")
    parser.add_argument("--no-laser-zones", dest="laser_zones", action="store_false",
                        help="zones only round what perception grounds, not carried on by the laser's tracks "
                             "(services/onboard/README.md)")
    parser.add_argument("--seed", type=int, default=1, help="OMPL seed (plans are deterministic given it)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after this many seconds")


def nav_config(args: argparse.Namespace) -> core.NavConfig:
    return core.NavConfig(costmap=CostmapConfig(), planner=GlobalPlannerConfig(planner=args.planner, seed=args.seed),
                          supervisor=SupervisorConfig(), controller=args.controller, laser_zones=args.laser_zones)


class Onboard:
    def __init__(self, node: Node, state: core.State, writer: LogWriter | None, costmap_factor: int = 2):
        self.node, self.state, self.writer = node, state, writer
        self.factor = costmap_factor
        self.pubs = {t: node.publisher(t) for t in (keys.CMD_VEL, keys.GLOBAL_PATH, keys.LOCAL_PATH,
                                                    keys.COSTMAP, keys.STATUS)}
        self.last_status: messages.Status | None = None
        self.last_grid = None
        for topic in INPUTS:
            node.subscribe(topic, functools.partial(self.on_input, topic), decode=functools.partial(decode_input, topic),
                           latest=topic in (keys.SCAN, keys.SCAN_REAR, keys.ODOM, keys.LOCALIZATION),
                           name=topic.suffix)

    def _record(self, key: str, payload: bytes, t: float) -> None:
        if self.writer is not None:
            try:
                self.writer.write(key, payload, log_time=t)
            except Exception as e:  # a log problem must never stop navigation
                self.node.counters.inc("record.errors")
                self.node.warn_limited("record", "could not record a sample", key=key, error=str(e))

    def send(self, topic: keys.Topic, msg, t: float) -> None:
        payload = messages.encode(msg)
        self._record(self.node.key(topic), payload, t)
        self.pubs[topic].put(payload)

    def on_input(self, topic: keys.Topic, item: tuple[bytes, object]) -> None:
        payload, msg = item
        key = self.node.key(topic)
        now = time.time()
        self._record(key, payload, now)  # before the step: replay must see an input even if it fails
        self.state, out = core.step(self.state, core.Inputs(now=now, **{INPUTS[topic]: msg}))
        for reason in out.rejected:
            self.node.counters.inc(f"{topic.suffix}.rejected")
            self.node.warn_limited(f"{topic.suffix}.rejected", "dropped an unusable sample", key=key, error=reason)
        self.publish(out, now)

    def tick(self) -> None:
        now = time.time()
        try:
            self.state, out = core.step(self.state, core.Inputs(now=now, tick=True))
        except Exception:
            self.send(keys.CMD_VEL, messages.VelocityCommand(v=0.0, w=0.0, stamp=now), now)  # fail stopped
            raise  # counted and logged by the node
        self.publish(out, now)
        self.last_grid = out.costmap  # None once the task ends: no old window re-sent as new
        if out.timing:
            self.node.counters.inc("cycle_ms_total", int(1e3 * sum(out.timing.values())))

    def publish(self, out: core.Outputs, now: float) -> None:
        # cmd_vel first: replay finds each control tick by its command
        for topic, msg in ((keys.CMD_VEL, out.cmd), (keys.LOCAL_PATH, out.local_path),
                           (keys.GLOBAL_PATH, out.global_path), (keys.STATUS, out.reply), (keys.STATUS, out.status)):
            if msg is not None:
                self.send(topic, msg, now)
        if out.status is not None:
            self.last_status = out.status
            self.node.log.info("status", state=out.status.state.value, reason=out.status.reason,
                               task=out.status.task_id)

    def publish_costmap(self) -> None:
        if self.last_grid is None:
            return
        g = self.last_grid.downsampled(self.factor)
        self.send(keys.COSTMAP, messages.Costmap(resolution=g.resolution, origin_x=g.origin[0], origin_y=g.origin[1],
                                                 data=g.data.copy(), frame="map", stamp=time.time()), time.time())

    def heartbeat(self) -> None:
        now = time.time()
        s = self.last_status or messages.Status(node=core.NODE, state=self.state.mode, reason=self.state.reason)
        self.send(keys.STATUS, messages.Status(node=s.node, state=s.state, reason=s.reason, task_id=s.task_id,
                                               instruction_id=s.instruction_id, stamp=now), now)

    def flush(self) -> None:
        if self.writer is not None:
            self.writer.flush()


def default_record_path() -> Path:
    return Path("logs/onboard") / time.strftime("%Y%m%d-%H%M%S.mcap")


def run(args: argparse.Namespace) -> int:
    world = load_world(args.world)
    state = core.make_state(world.static_occupancy, nav_config(args), places={p.name: p.xy for p in world.places})
    split = split_options(args)  # a bad option is said before a file or a session exists
    path = None if args.no_record else claim(Path(args.record) if args.record else default_record_path(),
                                             renumber=not args.record)
    node = Node("onboard", args.robot, config_from_args(args), log_level=args.log_level)
    writer = None
    if path is not None:
        metadata = {"robot": args.robot, "world": args.world, "planner": args.planner, "controller": args.controller,
                    "seed": args.seed, "laser_zones": args.laser_zones}
        try:
            writer = LogWriter(path, metadata=metadata, **split, on_part=log_parts(node.log))
        except Exception:
            node.close()  # its session's threads would keep the process up
            raise
    onboard = Onboard(node, state, writer)
    node.every(1.0 / args.rate, onboard.tick)
    node.every(1.0 / args.costmap_rate, onboard.publish_costmap)
    node.every(args.heartbeat, onboard.heartbeat)
    node.every(1.0, onboard.flush)
    node.log.info("navigating", world=args.world, record=str(path) if path else "off",
                  controller=type(state.controller).__name__)
    try:
        node.spin(args.duration)
    finally:
        if writer is not None:
            writer.close()
            node.log.info("closed", path=str(writer.path), parts=len(writer.parts), messages=writer.count)
        node.close()
    return 0


def replay_commands(path: Paths, state: core.State, robot: str = keys.DEFAULT_ROBOT):
    """Feed a recorded run's inputs through core.step in recorded order; at each recorded cmd_vel
    run the tick it came from (its stamp is the tick's time). Returns [(recorded, replayed)] commands."""
    inputs = {t.key(robot): (t, INPUTS[t]) for t in INPUTS}
    cmd_key = keys.CMD_VEL.key(robot)
    pairs = []
    for sample in read_raw(path):
        if sample.key in inputs:
            topic, field = inputs[sample.key]
            msg = messages.decode(sample.payload, topic.type)
            state, _ = core.step(state, core.Inputs(now=sample.log_time, **{field: msg}))
        elif sample.key == cmd_key:
            recorded = messages.decode(sample.payload, messages.VelocityCommand)
            state, out = core.step(state, core.Inputs(now=recorded.stamp, tick=True))
            pairs.append((recorded, out.cmd))
    return pairs
