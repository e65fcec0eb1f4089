"""`snhi down`: stop a running `snhi up` (it then stops its nodes in order)."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import time

from services.launcher.up import PIDFILE, is_ours, read_state


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--timeout", type=float, default=15.0, help="seconds to wait (default %(default)s)")


def _signal(pid: int, sig: int, group: bool = False) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):  # it ended since we looked
        os.killpg(pid, sig) if group else os.kill(pid, sig)


def run(args: argparse.Namespace) -> int:
    if not PIDFILE.exists():
        print("snhi down: nothing is running (no run/up.json)")
        return 0
    state = read_state()
    if state is None:  # an `up` killed while it wrote the file: whatever it started died with it (PDEATHSIG)
        PIDFILE.unlink()
        print("snhi down: run/up.json did not read; removed it, stopped nothing")
        return 0
    launcher, children = state["pid"], list(state["children"].values())
    # a `snhi up` killed with SIGKILL leaves its file; its nodes died with it (PDEATHSIG) and their
    # pids may since belong to anyone: signal none of them
    if not is_ours(launcher, state):
        PIDFILE.unlink()
        ours = [p for p in children if is_ours(p, state)]
        print(f"snhi down: run/up.json was stale (pid {launcher} is no snhi up); removed it, stopped nothing"
              + (f" (pids {ours} still run snhi)" if ours else ""))
        return 0
    _signal(launcher, signal.SIGTERM)
    pids = [launcher, *children]
    end = time.monotonic() + args.timeout
    while time.monotonic() < end and any(is_ours(p, state) for p in pids):
        time.sleep(0.1)
    left = [p for p in pids if is_ours(p, state)]
    for pid in left:  # each node leads its own process group: what it forked goes with it
        _signal(pid, signal.SIGKILL, group=pid != launcher)
    PIDFILE.unlink(missing_ok=True)
    print("snhi down: stopped" + (f" (killed {left})" if left else ""))
    return 0
