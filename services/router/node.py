"""The local zenoh router: the one process every peer connects to first (no zenohd is packaged)."""

from __future__ import annotations

import argparse

from shared.runtime import Node, add_zenoh_args, config_from_args
from shared.runtime.config import ROUTER_ENDPOINT


def add_args(parser: argparse.ArgumentParser) -> None:
    add_zenoh_args(parser)
    parser.set_defaults(mode="router")


def run(args: argparse.Namespace) -> int:
    if args.zenoh_config is None:  # the embedded default is a peer's: a router listens, connects nowhere
        args.listen, args.connect = args.listen or [ROUTER_ENDPOINT], args.connect or []
    with Node("router", args.robot, config_from_args(args), log_level=args.log_level) as node:
        node.spin()
    return 0
