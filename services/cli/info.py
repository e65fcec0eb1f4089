"""`snhi info FILE`: what an MCAP log holds."""

from __future__ import annotations

import argparse
import json
import time

from shared.mcaplog import summarize


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    s = summarize(args.file, check=True)  # a file that is not MCAP raises NotMcapError: one line, exit 2
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    start = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(s["start"])) if s["start"] else "-"
    print(f"{s['path']}: {s['messages']} messages, {s['duration']:.2f} s from {start}")
    if s["truncated"]:
        print(f"  truncated or corrupt: read up to the first chunk that is cut short or does not read ({s['error']})")
    width = max((len(k) for k in s["channels"]), default=0)
    for key, ch in s["channels"].items():
        rate = ch["count"] / s["duration"] if s["duration"] > 0 else 0.0
        bad = f"  {ch['undecodable']} not decodable as {ch['type']}" if ch["undecodable"] else ""
        print(f"  {key:<{width}}  {ch['type']:<16} {ch['count']:>8}  {rate:8.1f} Hz{bad}")
    return 0
