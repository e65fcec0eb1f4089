"""`snhi down`: stop a running `snhi up` (it then stops its nodes in order)."""

from __future__ import annotations

import argparse
import json
import os
import signal
import time

from services.launcher.up import PIDFILE, is_alive


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--timeout", type=float, default=15.0, help="seconds to wait (default %(default)s)")


def run(args: argparse.Namespace) -> int:
    if not PIDFILE.exists():
        print("snhi down: nothing is running (no run/up.json)")
        return 0
    state = json.loads(PIDFILE.read_text())
    pids = [state["pid"]] if is_alive(state["pid"]) else list(state["children"].values())  # launcher gone: its nodes
    for pid in pids:
        if is_alive(pid):
            os.kill(pid, signal.SIGTERM)
    end = time.monotonic() + args.timeout
    while time.monotonic() < end and any(is_alive(p) for p in [state["pid"], *state["children"].values()]):
        time.sleep(0.1)
    left = [p for p in [state["pid"], *state["children"].values()] if is_alive(p)]
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    PIDFILE.unlink(missing_ok=True)
    print("snhi down: stopped" + (f" (killed {left})" if left else ""))
    return 0
