"""`snhi`: one command for every node and tool. Each subcommand's module is imported only when used,
so `snhi status` does not pay for torch."""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
import traceback
from pathlib import Path

import zenoh

# name -> (module with add_args(parser) and run(args), or "module:prefix" for add_<prefix>_args and
# run_<prefix>, one-line help)
COMMANDS = {
    "up": ("services.launcher.up", "start the dataflow of deploy/dataflow.yaml (what `just up` runs)"),
    "down": ("services.launcher.down", "stop what `snhi up` started"),
    "router": ("services.router.node", "run the local zenoh router"),
    "record": ("services.recorder.node", "record snhi/<robot>/** (--all-robots: snhi/**) to an MCAP file"),
    "replay": ("services.replay.node", "publish an MCAP log back onto zenoh"),
    "info": ("services.cli.info", "channels, counts and time span of an MCAP log"),
    "score": ("services.cli.score", "score a log recorded with the simulator against its truth, task by task"),
    "sim": ("services.sim.node", "the simulator on the robot's keys (scan, odom, rgbd out; cmd_vel in)"),
    "nlp": ("services.nlp.node", "the nlp service: instruction -> grounded Task"),
    "parse": ("services.nlp.cli:parse", "parse an instruction against a semantic map (prints JSON)"),
    "classify": ("services.nlp.cli:classify", "classify phrases from stdin (prints JSON lines)"),
    "perception": ("services.perception.node", "the perception service: Mask R-CNN + depth -> grounded constraints"),
    "eval-policy": ("services.policy_eval.eval", "fixed-seed evaluation of the RL policy against two baselines"),
    "localize": ("services.localizer.node", "the localizer: wheel odometry + laser -> the robot's pose on the map"),
    "pose": ("services.cli.pose", "tell the localizer where the robot is on the map, and wait until it has it"),
    "onboard": ("services.onboard.node", "the onboard navigator: costmap, RRT + A*, controller, safety; records to MCAP"),
    "say": ("services.cli.say", "send an instruction and print the replies"),
    "tour": ("services.cli.tour", "start the dataflow, say a round of instructions, score the log"),
    "status": ("services.cli.status", "which nodes are alive, their counters, the robot's state"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: snhi COMMAND [options]   (snhi COMMAND --help for its options)", "", "commands:"]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in COMMANDS.items()]
    return "\n".join(lines)


def run_command(name: str, argv: list[str] | None = None) -> int:
    target, help_ = COMMANDS[name]
    module_name, _, prefix = target.partition(":")
    module = importlib.import_module(module_name)
    add_args, run = (getattr(module, f"add_{prefix}_args"), getattr(module, f"run_{prefix}")) if prefix \
        else (module.add_args, module.run)
    parser = argparse.ArgumentParser(prog=f"snhi {name}", description=help_)
    add_args(parser)
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return run(args) or 0
    except FileNotFoundError as e:  # a path given on the command line, most often: say which
        print(f"snhi {name}: " + (f"{e.strerror}: {e.filename}" if e.filename else str(e)), file=sys.stderr)
        return 2
    # the user's mistakes, told in one line: a bad argument or setting (ValueError, as every module
    # here raises them; shared.world.WorldError and services.launcher.dataflow.DataflowError are
    # ValueErrors too), with where it was raised, in case it is a bug after all
    except ValueError as e:
        if os.environ.get("SNHI_DEBUG"):
            raise  # SNHI_DEBUG=1: the whole traceback, for a ValueError that is a bug after all
        frame = traceback.extract_tb(e.__traceback__)[-1]
        print(f"snhi {name}: {e} ({Path(frame.filename).name}:{frame.lineno})", file=sys.stderr)
        return 2
    except zenoh.ZError as e:  # a session that does not open: nothing listens there, or the address is in use
        print(f"snhi {name}: {_without_source_location(str(e))}", file=sys.stderr)
        return 2


def _without_source_location(message: str) -> str:
    """zenoh's errors end with the Rust source line that raised them ("... at /root/.cargo/...rs:447.")."""
    return re.sub(r"\s+at \S+\.rs:\d+\.?$", "", message)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    if argv[0] not in COMMANDS:
        print(f"snhi: unknown command {argv[0]!r}\n\n{usage()}", file=sys.stderr)
        return 2
    try:
        return run_command(argv[0], argv[1:])
    except KeyboardInterrupt:  # Ctrl-C before a command's own handler is up (importing, reading a long log)
        print(f"snhi {argv[0]}: interrupted", file=sys.stderr)
        return 130
