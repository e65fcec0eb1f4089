"""Zenoh configuration: the embedded loopback default, JSON5 files from deploy/, and flag overrides.

The local dataflow is one router (`snhi router`, tcp/127.0.0.1:7447) and every node a peer that
connects to it and listens on a loopback port of its own, so peers then talk to each other
directly. Multicast scouting is off everywhere: nothing here announces itself on a real network.
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

ROUTER_PORT = 7447
ROUTER_ENDPOINT = f"tcp/127.0.0.1:{ROUTER_PORT}"
# a larger sample is dropped on arrival and the link stays up: the largest frame perception takes
# (4096 x 4096 RGB-D) is about 18 MiB, and zenoh's own default (1 GiB) lets one bad sender fill a node's
# memory. The deploy/zenoh files say the same.
MAX_MESSAGE_BYTES = 64 << 20


def _set(conf: zenoh.Config, path: str, value) -> None:
    conf.insert_json5(path, json.dumps(value))


def make_config(
    file: str | Path | None = None,
    *,
    mode: str | None = None,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    overrides: list[tuple[str, str]] = (),
) -> zenoh.Config:
    """A zenoh.Config from a JSON5 file (or the embedded default), then the given overrides.

    Without a file: a peer that connects to the local router and listens on loopback only.
    `overrides` are (config path, JSON5 value) pairs, as zenoh's own `--cfg PATH:VALUE`.
    """
    if file is not None:
        path = Path(file)
        if not path.is_file():
            raise FileNotFoundError(f"zenoh config {path} does not exist")
        conf = zenoh.Config.from_file(str(path))
    else:
        conf = zenoh.Config()
        _set(conf, "mode", "peer")
        _set(conf, "scouting/multicast/enabled", False)
        _set(conf, "connect/endpoints", [ROUTER_ENDPOINT])
        _set(conf, "listen/endpoints", ["tcp/127.0.0.1:0"])
        _set(conf, "transport/link/rx/max_message_size", MAX_MESSAGE_BYTES)
    if mode is not None:
        _set(conf, "mode", mode)
    if connect is not None:
        _set(conf, "connect/endpoints", connect)
    if listen is not None:
        _set(conf, "listen/endpoints", listen)
    for key, value in overrides:
        conf.insert_json5(key, value)
    return conf


def router_config(endpoint: str = ROUTER_ENDPOINT) -> zenoh.Config:
    """The local router: listens on one loopback endpoint, connects nowhere."""
    return make_config(mode="router", connect=[], listen=[endpoint])
