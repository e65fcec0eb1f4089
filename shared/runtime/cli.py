"""The command-line flags every node shares: which robot, which zenoh config, log level."""

from __future__ import annotations

import argparse

import zenoh

from shared import keys
from shared.runtime.config import make_config


def add_zenoh_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    g = parser.add_argument_group("zenoh")
    g.add_argument("--robot", default=keys.DEFAULT_ROBOT, help="robot name in the keys (default %(default)s)")
    g.add_argument("--zenoh-config", metavar="FILE", help="JSON5 zenoh config (default: loopback peer)")
    g.add_argument("--mode", choices=["peer", "client", "router"], help="override the config's mode")
    g.add_argument("--connect", action="append", metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:0 (repeatable)")
    g.add_argument("--cfg", action="append", default=[], metavar="PATH:JSON5",
                   help="any zenoh config value, e.g. 'scouting/gossip/enabled:false'")
    g.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    return parser


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    overrides = []
    for item in args.cfg:
        path, sep, value = item.partition(":")
        if not sep:
            raise SystemExit(f"--cfg {item!r}: expected PATH:VALUE")
        overrides.append((path, value))
    return make_config(args.zenoh_config, mode=args.mode, connect=args.connect, listen=args.listen,
                       overrides=overrides)
