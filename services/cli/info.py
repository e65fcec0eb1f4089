"""`snhi info FILE...`: what an MCAP log holds (a split one: its parts, given in any order)."""

from __future__ import annotations

import argparse
import json
import sys
import time

from shared.mcaplog import notes, summarize


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", metavar="FILE", help="an MCAP log, or the parts of a split one")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def _when(t: float | None) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t)) if t is not None else "-"


def run(args: argparse.Namespace) -> int:
    s = summarize(args.files, check=True)  # a file that is not MCAP raises NotMcapError: one line, exit 2
    for note in notes(args.files):
        print(f"snhi info: {note}", file=sys.stderr)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    parts = f" and {len(s['parts']) - 1} file(s) after it" if len(s["parts"]) > 1 else ""
    print(f"{s['path']}{parts}: {s['messages']} messages, {s['duration']:.2f} s from {_when(s['start'])}")
    if parts:
        for part in s["parts"]:
            print(f"  part {part['part']:>3}  {part['path']}: {part['messages']} messages from {_when(part['start'])}")
    if s["truncated"]:
        print(f"  truncated or corrupt: read up to the first chunk that is cut short or does not read ({s['error']})")
    width = max((len(k) for k in s["channels"]), default=0)
    for key, ch in s["channels"].items():
        rate = ch["count"] / s["duration"] if s["duration"] > 0 else 0.0
        bad = f"  {ch['undecodable']} not decodable as {ch['type']}" if ch["undecodable"] else ""
        print(f"  {key:<{width}}  {ch['type']:<16} {ch['count']:>8}  {rate:8.1f} Hz{bad}")
    return 0
