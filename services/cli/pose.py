"""`snhi pose X Y YAW`: tell the localizer where the robot is on the map (a robot carried elsewhere,
or switched on away from its start), then wait until it has the robot there.

    snhi pose 24.0 13.8 0.0            # metres and radians, in the map frame

It publishes on `initialpose` and prints the localizer's answer: "localised at ..." (exit 0; when the
lasers did not fit the pose given, but the localizer's search of the whole map found the robot
more than 0.5 m from it, that is said on stderr), the
pose refused (not in free space of its map: exit 3), or, when the lasers do not fit the map there
within --timeout (or no answer came), what the filter last said (exit 1). Exit 2: no localizer of
the robot is running.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time

from shared import keys, messages
from shared.runtime import Node, add_zenoh_args, config_from_args


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("x", type=float, help="m, map frame")
    parser.add_argument("y", type=float, help="m, map frame")
    parser.add_argument("yaw", type=float, help="rad, map frame (0: along +x)")
    add_zenoh_args(parser)
    parser.add_argument("--timeout", type=float, default=10.0, metavar="S",
                        help="how long to wait for the localizer to find the robot there (default %(default)s)")


def run(args: argparse.Namespace) -> int:
    if not all(math.isfinite(v) for v in (args.x, args.y, args.yaw)):
        raise ValueError("x, y and yaw must be finite numbers")
    with Node("pose-cli", args.robot, config_from_args(args), log_level="warning") as node:
        def localizer_up(live):
            return (args.robot, "localizer") in live

        if not localizer_up(node.live_nodes(wait=3.0, until=localizer_up)):
            print(f"no localizer of robot {args.robot!r} is running (`snhi status` lists the live nodes); "
                  "a robot whose driver gives its map pose needs none", file=sys.stderr)
            return 2
        answers: list[messages.Status] = []
        localizations: list[messages.Localization] = []
        node.subscribe(keys.STATUS, lambda s: answers.append(s) if s.node == "localizer" else None)
        node.subscribe(keys.LOCALIZATION, localizations.append)
        pub = node.publisher(keys.INITIAL_POSE)
        if not pub.wait_for_subscribers(3.0):
            print(f"the localizer of robot {args.robot!r} does not listen on initialpose", file=sys.stderr)
            return 2
        time.sleep(0.3)  # our subscriptions reach the localizer too (declarations travel)
        pub.put(messages.Odometry(x=args.x, y=args.y, yaw=args.yaw, frame="map"))
        # its statuses come in order: first its answer to this pose (matching it, or refused), then
        # "localised" once the scans fit; a status from before the answer is no answer to this pose
        acknowledged, searched, search_said = False, "", ""
        end = time.monotonic() + args.timeout
        while time.monotonic() < end:
            node.spin_once(0.1)
            for s in answers:
                if s.reason.startswith("initial pose refused"):
                    print(f"localizer: {s.reason}", file=sys.stderr)
                    return 3
                if s.reason.startswith("initial pose ("):
                    acknowledged = True
                    localizations.clear()  # what it said before is of the old pose
                elif acknowledged and s.reason.startswith("found on the whole map"):
                    searched = s.reason  # the lasers did not fit the pose given: its search found the robot
                elif acknowledged and s.reason.startswith("lost: a search of the whole map"):
                    search_said = s.reason.removeprefix("lost: ")
                elif acknowledged and s.state == messages.State.IDLE:
                    print(f"localizer: {s.reason}", flush=True)
                    at = re.search(r"at \((-?[\d.]+), (-?[\d.]+)", searched)
                    if at and math.dist((float(at[1]), float(at[2])), (args.x, args.y)) > 0.5:
                        print(f"localizer: not at the pose given, but {searched}", file=sys.stderr)
                    return 0
            answers.clear()
        if not acknowledged:
            print(f"the localizer did not answer the pose within {args.timeout:g} s", file=sys.stderr)
            return 1
        last = next((m for m in reversed(localizations) if math.isfinite(m.spread)), None)  # not the reset's void one
        how = (f"its particles within {last.spread:.2f} m, {100 * last.see_through:.0f}% of the readings through "
               "the map's walls" if last is not None else "no scan matched since (is the robot's laser running?)")
        print(f"the localizer did not find the robot at ({args.x:g}, {args.y:g}, {args.yaw:g}) within "
              f"{args.timeout:g} s: {how}; is the pose right?" + (f" Then {search_said}" if search_said else ""),
              file=sys.stderr)
        return 1
