"""The replayer: publishes an MCAP log back onto zenoh, so any node runs unchanged on recorded input.

`--keys` picks which recorded keys to publish (leave out the ones the node under test produces,
as dora's `replay --replace` does); `--robot` moves a log onto another robot's keys.
"""

from __future__ import annotations

import argparse
import time

from shared import keys
from shared.mcaplog import ReadResult, read_raw
from shared.runtime import Node, add_zenoh_args, config_from_args


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="MCAP file written by `snhi record` or the onboard node")
    add_zenoh_args(parser)
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument("--rate", type=float, default=1.0, help="speed factor on recorded timing (default 1)")
    timing.add_argument("--fast", action="store_true", help="as fast as possible, in recorded order")
    parser.add_argument("--keys", nargs="+", metavar="PATTERN", help="only keys matching these shell patterns")
    parser.add_argument("--to-robot", metavar="NAME", help="publish snhi/<NAME>/... instead of the recorded robot")
    parser.add_argument("--wait", type=float, default=1.0, metavar="S",
                        help="let subscribers connect this long before the first sample (default 1 s)")


def retarget(key: str, robot: str | None) -> str:
    if robot is None:
        return key
    parts = key.split("/", 2)
    return f"{keys.robot_root(robot)}/{parts[2]}" if len(parts) == 3 and parts[0] == keys.ROOT else key


def replay(node: Node, path: str, *, rate: float = 1.0, fast: bool = False, patterns=None,
           to_robot: str | None = None) -> int:
    """Publish the file's samples; returns how many. Stops early if the node is stopping."""
    if not fast and rate <= 0:
        raise ValueError("--rate must be positive (or use --fast)")
    publishers = {}
    result = ReadResult()
    sent, t0_log, t0_wall = 0, None, time.monotonic()
    for sample in read_raw(path, patterns, result):
        if node.stopping:
            break
        if not fast:
            t0_log = sample.log_time if t0_log is None else t0_log
            delay = t0_wall + (sample.log_time - t0_log) / rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        key = retarget(sample.key, to_robot)
        pub = publishers.get(key)
        if pub is None:
            pub = publishers[key] = node.publisher(key)
        pub.put(sample.payload)
        sent += 1
    if result.truncated:
        node.log.warning("log ends early (truncated)", path=path, error=result.error)
    return sent


def run(args: argparse.Namespace) -> int:
    with Node("replay", args.robot, config_from_args(args), log_level=args.log_level) as node:
        node.handle_signals()
        time.sleep(args.wait)
        sent = replay(node, args.file, rate=args.rate, fast=args.fast, patterns=args.keys, to_robot=args.to_robot)
        node.log.info("replayed", path=args.file, messages=sent)
        time.sleep(0.2)  # let the last samples leave before the session closes
    return 0
