"""`snhi status`: who is alive (liveliness tokens), their counters and the latest Status each node
published (stats queryables)."""

from __future__ import annotations

import argparse
import json
import sys
import time

from shared import keys, messages
from shared.runtime import Node, add_zenoh_args, config_from_args


def add_args(parser: argparse.ArgumentParser) -> None:
    add_zenoh_args(parser)
    parser.add_argument("--all-robots", action="store_true", help="every robot on the network")
    parser.add_argument("--listen-for", type=float, default=1.0, metavar="S",
                        help="how long to gather the nodes and their replies (default 1 s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def gather(node: Node, robot: str, wait: float) -> dict:
    """{"nodes": {"<robot>/<node>": {...stats, "status": ...}}} for every live node: who is alive
    from the liveliness tokens, then each one's counters and last Status from its stats queryable."""
    alive = {f"{r}/{name}": {"robot": r, "node": name} for r, name in node.live_nodes(robot, wait / 2)}
    for reply in node.session.get(keys.stats_all(robot), timeout=wait / 2):
        if not reply.ok:
            continue
        try:
            st = messages.decode(reply.ok.payload.to_bytes(), messages.NodeStats)
        except messages.DecodeError:
            continue
        entry = alive.get(f"{st.robot}/{st.node}")
        if entry is not None:
            entry.update(pid=st.pid, uptime=round(st.uptime, 1), counters=st.counters, rates=st.rates)
            if st.status is not None:
                entry["status"] = {"state": st.status.state.value, "reason": st.status.reason,
                                   "task_id": st.status.task_id, "age": round(max(0.0, time.time() - st.status.stamp), 1)}
    return {"nodes": dict(sorted(alive.items()))}


def run(args: argparse.Namespace) -> int:
    robot = "*" if args.all_robots else args.robot
    config = config_from_args(args)
    with Node("status-cli", args.robot, config, log_level="warning") as node:
        # a peer's session opens even when it reaches no one (a client's raises instead)
        if not node.session.info.routers_zid() and not node.session.info.peers_zid():
            endpoints = ", ".join(json.loads(config.get_json("connect/endpoints"))) or "none configured"
            print(f"snhi status: cannot reach the zenoh router at {endpoints} (is `just up` running?)",
                  file=sys.stderr)
            return 1
        report = gather(node, robot, args.listen_for)
    if args.json:
        print(json.dumps(report))
        return 0
    if not report["nodes"]:
        print(f"no snhi node is alive for robot {robot!r} (is `just up` running?)")
        return 1
    for name, e in report["nodes"].items():
        state = e.get("status", {})
        line = f"{name:<24} pid {e.get('pid', '?'):<7} up {e.get('uptime', 0):>7.1f} s"
        if state:
            # nlp's is its last reply, which may be long past: "planning" then is no planner stuck
            line += f"  {state['state']}" + (f" ({state['reason']})" if state["reason"] else "") + f", {state['age']:g} s ago"
        print(line)
        streams: dict[str, list[str]] = {}
        for name_, value in sorted(e.get("counters", {}).items()):
            stream, _, what = name_.rpartition(".")
            if not stream.startswith("stats/"):
                streams.setdefault(stream or what, []).append(f"{what} {value}" if stream else str(value))
        for stream, parts in streams.items():
            rate = e.get("rates", {}).get(stream)
            print(f"    {stream:<22} " + ", ".join(parts) + (f", {rate:g} Hz" if rate else ""))
    return 0
