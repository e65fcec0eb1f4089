"""The replayer: publishes an MCAP log back onto zenoh, so any node runs unchanged on recorded input.

A split recording (all.mcap, all.1.mcap, ...) replays as one when its parts are given, in any order
(`all*.mcap`); naming only some of them is said. `--keys` picks which recorded keys to publish (leave out the ones the node under test produces,
as dora's `replay --replace` does); `--to-robot` moves a log onto another robot's keys. Payloads go
out exactly as recorded, unless `--restamp` moves their stamps to the time of the replay: a node
that judges its inputs by their age (the onboard safety supervisor stops on a scan older than
0.5 s) would otherwise find every recorded scan stale.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

from shared import keys, messages
from shared.mcaplog import Paths, ReadResult, key_matches, keys_of, label, notes, read_raw, recording
from shared.runtime import Node, add_zenoh_args, config_from_args


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", metavar="FILE",
                        help="MCAP log written by `snhi record` or the onboard node (a split one: its parts)")
    add_zenoh_args(parser)
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument("--rate", type=float, default=1.0, help="speed factor on recorded timing (default 1)")
    timing.add_argument("--fast", action="store_true", help="as fast as possible, in recorded order")
    parser.add_argument("--keys", nargs="+", metavar="PATTERN", help="only keys matching these shell patterns")
    parser.add_argument("--to-robot", metavar="NAME", help="publish snhi/<NAME>/... instead of the recorded robot")
    parser.add_argument("--restamp", action="store_true",
                        help="give each record the stamps of now, keeping its recorded age (scaled by --rate): "
                             "for a node that judges its inputs by their age, such as snhi onboard")
    parser.add_argument("--wait", type=float, default=1.0, metavar="S",
                        help="wait up to this long for subscribers to each key (default 1 s, in all)")


def retarget(key: str, robot: str | None) -> str:
    if robot is None:
        return key
    parts = key.split("/", 2)
    return f"{keys.robot_root(robot)}/{parts[2]}" if len(parts) == 3 and parts[0] == keys.ROOT else key


_STAMP_FIELDS = ("stamp", "frame_stamp")  # wall-clock times in a record (sim_time is the simulator's own)


def restamp(payload: bytes, log_time: float, now: float, rate: float = 1.0) -> bytes:
    """The payload with its stamps moved so that each is as old at `now` as it was when the sample
    was recorded (log_time), divided by rate. What is not a record (plain-text instructions, a
    malformed sample kept in the log) goes out unchanged."""
    try:
        msg = messages.decode(payload)
    except messages.DecodeError:
        return payload
    moved = {f: now - (log_time - getattr(msg, f)) / rate for f in _STAMP_FIELDS if hasattr(msg, f)}
    return messages.encode(dataclasses.replace(msg, **moved))


def mixed_keys(channels, live: set[tuple[str, str]], patterns=None, to_robot: str | None = None) -> list[str]:
    """The keys of the log's channels the replay would publish that a live node publishes as well, each
    with that node: replayed, they would mix with its own (a live robot could move on a recorded command)."""
    mixed = []
    for key in sorted(channels):
        topic = keys.topic_for_key(key)
        if topic is None or not key_matches(key, patterns):
            continue
        target = retarget(key, to_robot)
        robot = target.split("/")[1]
        if publishers := [p for p in topic.producers if (robot, p) in live]:
            mixed.append(f"{target} (live: {', '.join(publishers)})")
    return mixed


def replay(node: Node, paths: Paths, *, rate: float = 1.0, fast: bool = False, patterns=None,
           to_robot: str | None = None, wait: float = 0.0, restamped: bool = False) -> int:
    """Publish the file's samples; returns how many. Stops early if the node is stopping.
    Each new key first waits for a subscriber (a put before the subscription has reached this
    session is lost), until `wait` s after the start at the most."""
    if not fast and rate <= 0:
        raise ValueError("--rate must be positive (or use --fast)")
    publishers = {}
    result = ReadResult()
    deadline = time.monotonic() + wait
    sent, t0_log, t0_wall = 0, None, None
    for sample in read_raw(paths, patterns, result):
        if node.stopping:
            break
        key = retarget(sample.key, to_robot)
        pub = publishers.get(key)
        if pub is None:
            pub = publishers[key] = node.publisher(key, block=True)  # a replay loses nothing
            if not pub.wait_for_subscribers(max(0.0, deadline - time.monotonic())):
                node.log.warning("nothing subscribes to this key (yet): its samples may reach no one", key=key)
        if not fast:
            if t0_log is None:
                t0_log, t0_wall = sample.log_time, time.monotonic()
            due = t0_wall + (sample.log_time - t0_log) / rate
            while not node.stopping and (delay := due - time.monotonic()) > 0:
                time.sleep(min(delay, 0.1))  # Ctrl-C stops a replay waiting for a sample minutes away
            if node.stopping:
                break
        payload = sample.payload
        if restamped:
            payload = restamp(payload, sample.log_time, time.time(), 1.0 if fast else rate)
        pub.put(payload)
        sent += 1
    if result.truncated:
        node.log.warning("log ends early (truncated, or a chunk that does not read)", path=label(recording(paths)),
                         error=result.error)
    return sent


def run(args: argparse.Namespace) -> int:
    # before a session opens: a missing file, or one that is no MCAP, is said in one line
    channels = keys_of(args.files)
    for note in notes(args.files):
        print(f"snhi replay: {note}", file=sys.stderr)
    with Node("replay", args.robot, config_from_args(args), log_level=args.log_level) as node:
        node.handle_signals()
        mixed = mixed_keys(channels, node.live_nodes("*", wait=1.0), args.keys, args.to_robot)
        if mixed:
            print("snhi replay: nothing replayed: live nodes publish keys of this log, and the replay would mix "
                  "with them:\n  " + "\n  ".join(mixed) + "\nstop them (`just down`), or leave their keys out "
                  "with --keys", file=sys.stderr)
            return 1
        sent = replay(node, args.files, rate=args.rate, fast=args.fast, patterns=args.keys, to_robot=args.to_robot,
                      wait=args.wait, restamped=args.restamp)
        node.log.info("replayed", path=label(recording(args.files)), messages=sent)
        time.sleep(0.2)  # let the last samples leave before the session closes
    return 0
