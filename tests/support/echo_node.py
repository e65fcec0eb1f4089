"""A node that sends back whatever arrives on snhi/<robot>/test/ping on snhi/<robot>/test/pong.
Used by the transport tests and the latency benchmark as the far end of a round trip."""

from __future__ import annotations

import argparse

from shared import keys
from shared.runtime import Node, add_zenoh_args, config_from_args


def main() -> None:
    args = add_zenoh_args(argparse.ArgumentParser()).parse_args()
    node = Node("echo", args.robot, config_from_args(args), log_level=args.log_level)
    pong = node.session.declare_publisher(keys.service(args.robot, "test/pong"), express=True)
    # Answer on zenoh's thread: this measures the transport, not the node's event loop.
    sub = node.session.declare_subscriber(keys.service(args.robot, "test/ping"), lambda s: pong.put(s.payload))
    node.spin()
    sub.undeclare()
    node.close()


if __name__ == "__main__":
    main()
