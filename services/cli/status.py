"""`snhi status`: who is alive (liveliness tokens), their counters (stats queryables), and the latest
Status each node published."""

from __future__ import annotations

import argparse
import json
import time

import zenoh

from shared import keys, messages
from shared.runtime import Node, add_zenoh_args, config_from_args


def add_args(parser: argparse.ArgumentParser) -> None:
    add_zenoh_args(parser)
    parser.add_argument("--all-robots", action="store_true", help="every robot on the network")
    parser.add_argument("--listen-for", type=float, default=1.0, metavar="S",
                        help="how long to gather replies and status messages (default 1 s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def gather(node: Node, robot: str, wait: float) -> dict:
    """{"nodes": {"<robot>/<node>": {...stats, "status": ...}}} for every live node.

    Liveliness comes from a subscriber with history (a one-shot liveliness get right after the
    session opens can miss tokens the router has not told it about yet)."""
    latest: dict[str, messages.Status] = {}  # "<robot>/<node>" -> its newest status
    alive: dict[str, dict] = {}

    def on_token(sample) -> None:
        _, r, _, name = str(sample.key_expr).split("/", 3)
        if sample.kind == zenoh.SampleKind.DELETE:
            alive.pop(f"{r}/{name}", None)
        elif name != node.name:
            alive[f"{r}/{name}"] = {"robot": r, "node": name}

    tokens = node.session.liveliness().declare_subscriber(keys.alive_all(robot), on_token, history=True)

    def on_status(item) -> None:
        key, payload, _ = item  # the key says whose status it is: two robots each have an "nlp"
        try:
            st = messages.decode(payload, messages.Status)
        except messages.DecodeError:
            return
        latest[f"{key.split('/')[1]}/{st.node}"] = st

    node.subscribe(keys.STATUS.key(robot) if robot != "*" else f"{keys.ROOT}/*/{keys.STATUS.suffix}", on_status)
    end = time.monotonic() + wait / 2
    while time.monotonic() < end:
        node.spin_once(0.05)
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
    node.spin_once(0.0)
    tokens.undeclare()
    for entry in alive.values():
        st = latest.get(f"{entry['robot']}/{entry['node']}")
        if st is not None:
            entry["status"] = {"state": st.state.value, "reason": st.reason, "task_id": st.task_id}
    return {"nodes": dict(sorted(alive.items()))}


def run(args: argparse.Namespace) -> int:
    robot = "*" if args.all_robots else args.robot
    with Node("status-cli", args.robot, config_from_args(args), log_level="warning") as node:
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
            line += f"  {state['state']}" + (f" ({state['reason']})" if state["reason"] else "")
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
