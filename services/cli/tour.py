"""`snhi tour`: the whole live stack driven through a round of instructions, then scored.

It starts the dataflow (`snhi up`, its logs under --logs), waits until every node is up, says each
instruction in turn with `snhi say` (which waits for the task to end), stops the dataflow and scores
the recorded log against the simulator's truth (`snhi score`). Unlike `just eval-nav`, whose
perception is an oracle, this is the system as `just up` runs it: real processes on zenoh, the
learned phrase classifier, and the light Mask R-CNN on the simulator's camera. Each leg starts where
the last one ended, among people who kept walking.

    snhi tour                                    # the campus round: fountain, cafe, ... bus stop
    snhi tour --places cafe playground --rounds 3 --json runs/tour.json
    snhi tour --say "go to the {place}"          # without the constraint
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from services.cli.score import describe, score_log
from services.launcher.dataflow import DEFAULT_DATAFLOW, load_dataflow
from services.onboard.compare import ROUTES

READY_TIMEOUT = 180.0  # s for every node to come up (nlp and perception load their models)


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--places", nargs="+", default=ROUTES["campus"],
                        help="the places to go to, in order (default: %(default)s)")
    parser.add_argument("--say", default="go to the {place} and keep away from people",
                        help="what is said for each place (default %(default)r)")
    parser.add_argument("--rounds", type=int, default=1, help="how many times to go round (default %(default)s)")
    parser.add_argument("--timeout", type=float, default=120.0, metavar="S",
                        help="how long each leg may take (default %(default)s)")
    parser.add_argument("--dataflow", default=str(DEFAULT_DATAFLOW), help="dataflow file (default %(default)s)")
    parser.add_argument("--logs", default="runs/tour", help="parent folder of the run's logs (default %(default)s)")
    parser.add_argument("--json", metavar="FILE", help="also write the scores as JSON")


def _snhi(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


class Dataflow:
    """`snhi up` as a child process, its output kept, stopped as Ctrl-C would."""

    def __init__(self, dataflow: str, logs: str):
        self.proc = subprocess.Popen(_snhi("up", "--dataflow", dataflow, "--logs", logs), stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True)
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def wait_ready(self, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end and self.proc.poll() is None:
            if any("ready" in line for line in self.lines):
                return True
            time.sleep(0.2)
        return False

    def logdir(self) -> Path | None:
        found = [re.search(r"logs in (\S+)/", line) for line in self.lines]
        return next((Path(f.group(1)) for f in found if f), None)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(30.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def run(args: argparse.Namespace) -> int:
    said = [args.say.format(place=p) for _ in range(args.rounds) for p in args.places]
    spec = load_dataflow(args.dataflow)  # the local profile: `say` joins as the dataflow's own peers do
    peer = next(n.zenoh for n in spec.nodes if n.id != "router")
    flow = Dataflow(args.dataflow, args.logs)
    try:
        if not flow.wait_ready(READY_TIMEOUT):
            print("snhi tour: the dataflow did not come up:\n  " + "\n  ".join(flow.lines[-15:]), file=sys.stderr)
            return 1
        for k, text in enumerate(said, 1):
            print(f"[{k}/{len(said)}] {text}", flush=True)
            leg = subprocess.run(_snhi("say", text, "--timeout", f"{args.timeout:g}", "--robot", spec.robot,
                                       "--zenoh-config", peer), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 text=True)
            print("  " + "\n  ".join(leg.stdout.strip().splitlines()[-2:]) + f"  (exit {leg.returncode})", flush=True)
    finally:
        flow.stop()
    logdir = flow.logdir()
    if logdir is None:
        print("snhi tour: `snhi up` did not say where its logs are", file=sys.stderr)
        return 1
    score = score_log(sorted(logdir.glob("all*.mcap")))  # a tour of over an hour is recorded in parts
    print("\n".join(describe(score)))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(score, indent=2))
    return 0
