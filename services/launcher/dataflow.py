"""deploy/dataflow.yaml: which nodes run where, read and checked in one place."""

from __future__ import annotations

import shlex
from dataclasses import dataclass
from pathlib import Path

import yaml

DEFAULT_DATAFLOW = Path("deploy/dataflow.yaml")


class DataflowError(ValueError):
    pass


@dataclass
class NodeSpec:
    id: str
    host: str
    cmd: list[str]
    zenoh: str  # config file for this node under the chosen profile


@dataclass
class Dataflow:
    robot: str
    nodes: list[NodeSpec]

    def for_host(self, host: str) -> list[NodeSpec]:
        return [n for n in self.nodes if host == "all" or n.host == host]


def load_dataflow(path: str | Path = DEFAULT_DATAFLOW, profile: str = "local") -> Dataflow:
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise DataflowError(f"{path}: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("nodes"), list):
        raise DataflowError(f"{path}: expected a mapping with a 'nodes' list")
    profiles = doc.get("profiles") or {}
    if profile not in profiles:
        raise DataflowError(f"{path}: no profile {profile!r} (have {sorted(profiles)})")
    configs = profiles[profile]
    nodes, seen = [], set()
    for i, n in enumerate(doc["nodes"]):
        where = f"{path}: node {i}"
        if not isinstance(n, dict) or not {"id", "host", "cmd"} <= n.keys():
            raise DataflowError(f"{where}: needs id, host and cmd")
        if n["id"] in seen:
            raise DataflowError(f"{where}: duplicate id {n['id']!r}")
        seen.add(n["id"])
        config_role = n.get("zenoh", n["host"])
        if config_role not in configs:
            raise DataflowError(f"{where} ({n['id']}): profile {profile!r} has no zenoh config for {config_role!r}")
        nodes.append(NodeSpec(n["id"], n["host"], shlex.split(n["cmd"]), configs[config_role]))
    return Dataflow(str(doc.get("robot", "tb1")), nodes)
