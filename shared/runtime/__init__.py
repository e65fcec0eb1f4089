"""The node runtime: zenoh config, the Node base class, shared flags, structured logs."""

from shared.runtime.cli import add_zenoh_args, config_from_args
from shared.runtime.config import ROUTER_ENDPOINT, make_config, router_config
from shared.runtime.log import Log
from shared.runtime.node import Node, Publisher

__all__ = ["Node", "Publisher", "Log", "make_config", "router_config", "ROUTER_ENDPOINT",
           "add_zenoh_args", "config_from_args"]
