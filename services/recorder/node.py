"""The recorder node: every sample under snhi/<robot>/** (`--all-robots`: snhi/**) into an MCAP file,
flushed every second, going on in a new part each hour (shared/mcaplog.py says how a log is split)."""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from services.launcher.up import NODE_ID_ENV
from shared import keys
from shared.mcaplog import LogWriter, add_split_args, claim, key_matches, log_parts, split_options
from shared.runtime import Node, add_zenoh_args, config_from_args


def add_args(parser: argparse.ArgumentParser) -> None:
    add_zenoh_args(parser)
    parser.add_argument("--out", help="MCAP file to write (default logs/records/<time>.mcap)")
    parser.add_argument("--keys", nargs="+", metavar="PATTERN",
                        help="only keys matching these shell patterns, e.g. 'snhi/*/scan'")
    parser.add_argument("--all-robots", action="store_true", help="record snhi/** rather than this robot's keys")
    parser.add_argument("--flush-every", type=float, default=1.0, metavar="S",
                        help="close a chunk at least this often: the most a crash can lose (default 1 s)")
    add_split_args(parser)
    parser.add_argument("--duration", type=float, metavar="S", help="stop after this many seconds")
    parser.add_argument("--name", help="its name in `snhi status` (default recorder-<pid>, apart from the "
                                       "dataflow's recorder, which `snhi up` names by its id)")


def run(args: argparse.Namespace) -> int:
    split = split_options(args)  # a bad option is said before a file or a session exists
    out = claim(Path(args.out) if args.out else Path("logs/records") / time.strftime("%Y%m%d-%H%M%S.mcap"),
                renumber=not args.out)
    # the dataflow's recorder is named by its id; another one, a user's own, must not share its keys
    name = args.name or os.environ.get(NODE_ID_ENV) or f"recorder-{os.getpid()}"
    node = Node(name, args.robot, config_from_args(args), log_level=args.log_level)
    try:
        writer = LogWriter(out, metadata={"robot": args.robot, "started": time.time()}, **split,
                           on_part=log_parts(node.log))
    except Exception:
        node.close()  # its session's threads would keep the process up, recording nothing
        raise

    def on_sample(item) -> None:
        key, payload, received = item
        if key_matches(key, args.keys):
            writer.write(key, payload, log_time=received)

    node.subscribe(keys.all_keys("*" if args.all_robots else args.robot), on_sample, queue_size=100_000,
                   name="recorded")
    node.every(args.flush_every, writer.flush)
    node.log.info("recording", path=str(out))
    try:
        node.spin(args.duration)
        node.spin_once(0.0)  # what already arrived still goes in the file
    finally:
        writer.close()
        node.log.info("closed", path=str(writer.path), parts=len(writer.parts), messages=writer.count,
                      received=node.counters.get("recorded.received"), dropped=node.counters.get("recorded.dropped"),
                      errors=node.counters.get("recorded.errors"))
        node.close()
    return 0
