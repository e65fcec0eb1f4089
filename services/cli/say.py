"""`snhi say "TEXT"`: publish an instruction, then print the task and status replies until the task
ends (arrived, failed, cancelled) or the timeout passes.

Exit codes: 0 acted on (arrived, or stopped as asked), 3 not acted on (the reply says why) or
cancelled by someone else's instruction, 1 no final reply in time or no navigator to drive the task,
2 no nlp node to say it to (nothing is published). A stop said while nlp is down goes to the navigator
directly."""

from __future__ import annotations

import argparse
import sys
import time
import uuid

from services.nlp import speech
from shared import keys, messages
from shared.runtime import Node, add_zenoh_args, config_from_args


NAVIGATOR_LOOK = 2.0  # s between looks for the onboard node's liveliness while a task of ours runs
NAVIGATOR_GRACE = 10.0  # s with no onboard node: give up rather than wait out the timeout


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("text", help='what to say, e.g. "go to the cafe and keep away from people"')
    add_zenoh_args(parser)
    parser.add_argument("--timeout", type=float, default=180.0, metavar="S",
                        help="give up after S seconds without a final reply (default 180: a drive across the campus)")
    parser.add_argument("--startup-wait", type=float, default=60.0, metavar="S",
                        help="wait this long for the nlp node to come up (it loads its models for about 20 s)")
    parser.add_argument("--no-wait", action="store_true", help="publish and exit")


def describe(msg) -> str:
    if isinstance(msg, messages.Task):
        cons = "; ".join(f"{c.label} ({c.object}, a={c.radius:g} m)" for c in msg.constraints) or "none"
        head = "cancelled" if not msg.active else f"goal {msg.goal_place} at ({msg.goal_xy[0]:.2f}, {msg.goal_xy[1]:.2f})"
        return f"task {msg.task_id} r{msg.revision}: {head}; constraints: {cons}"
    return f"{msg.node}: {msg.state.value}" + (f" ({msg.reason})" if msg.reason else "")


def stop_without_nlp(node: Node, ins: messages.Instruction, robot: str) -> int:
    """With no nlp node, a stop goes to the navigator as the cancel nlp would send ("stop" with no
    task known: whatever runs), so that the robot can be stopped while nlp is down."""
    idle: list[messages.Status] = []
    node.subscribe(keys.STATUS, lambda st: idle.append(st) if st.instruction_id == ins.id and st.node == "onboard"
                   and st.state == messages.State.IDLE else None)
    pub = node.publisher(keys.TASK)
    if not pub.wait_for_subscribers(3.0):
        print(f"no nlp and no navigator of robot {robot!r} is running: nothing to stop", file=sys.stderr)
        return 2
    time.sleep(0.3)  # our status subscription reaches the navigator too
    pub.put(messages.Task(task_id="", revision=0, goal_place="", goal_xy=[], active=False, instruction=ins.text,
                          instruction_id=ins.id))
    # said too, for an nlp that is up after all but was not seen in time: it cancels the task it holds,
    # which a later follow-up would otherwise revive (and the recorder logs what was said)
    node.publisher(keys.INSTRUCTION).put(ins)
    print(f"the nlp node of robot {robot!r} is not running: a stop was sent to the navigator directly", flush=True)
    end = time.monotonic() + 5.0
    while not idle and time.monotonic() < end:
        node.spin_once(0.1)
    if not idle:
        print("the navigator did not confirm the stop within 5 s", file=sys.stderr)
        return 1
    print(describe(idle[0]), flush=True)
    return 0


def run(args: argparse.Namespace) -> int:
    ins = messages.Instruction(text=args.text, source="snhi say", id=uuid.uuid4().hex[:12])
    with Node("say-" + ins.id[:6], args.robot, config_from_args(args), log_level="warning") as node:
        task_ids: set[str] = set()
        done: dict = {"final": None, "cancelled": None}
        last_said: dict[str, str] = {}  # per node: heartbeats repeat their status, print changes only
        # The task (from nlp) and the statuses (from onboard) come on different keys, from different
        # processes, so a status can overtake its task: keep it until we know whether the task is ours.
        early: dict[str, list[messages.Status]] = {}
        others: dict[str, str] = {}  # another instruction's task, said while ours runs -> that instruction

        def on_task(task: messages.Task) -> None:
            if task.instruction_id == ins.id:
                task_ids.add(task.task_id)
                print(describe(task), flush=True)
                for st in early.pop(task.task_id, []):
                    if st.instruction_id in ("", ins.id):  # not another's revision of it, still on its way
                        on_status(st)
            elif task.task_id in task_ids:  # our task, revised or cancelled by someone else ("hold on")
                print(f"{describe(task)} (said: {task.instruction!r})", flush=True)
                if not task.active:
                    done["cancelled"] = task.instruction
            elif task_ids:  # another task ("go to the garden"), or a stop sent past nlp: ours ends once the
                print(f"{describe(task)} (said: {task.instruction!r})", flush=True)  # navigator takes it
                others[task.task_id] = task.instruction
                for st in early.pop(task.task_id, []):
                    on_status(st)

        def on_status(st: messages.Status) -> None:
            if st.node == "onboard" and st.task_id in others:
                if st.state != messages.State.FAILED:  # it took the other task (one it dropped leaves ours running)
                    done["cancelled"] = others[st.task_id]
                return
            ours = st.node == "onboard" and st.task_id in task_ids  # the robot's state of our task, revised or not
            other_task = st.node == "onboard" and st.task_id and st.task_id not in task_ids  # may be kept: below
            if st.instruction_id and st.instruction_id != ins.id and not ours and not other_task:
                return  # a reply to someone else's instruction, even about our task ("go to the moon": refused)
            if st.instruction_id != ins.id and st.task_id not in task_ids:  # a task not known yet: ours, or another
                if st.task_id and len(early) < 64:
                    kept = early.setdefault(st.task_id, [])
                    kept[:] = kept[-7:] + [st]  # heartbeats repeat: the last few say enough
                return
            line = describe(st)
            if last_said.get(st.node) != line:
                last_said[st.node] = line
                print(line, flush=True)
            if st.final and st.state == messages.State.IDLE and st.instruction_id not in ("", ins.id):
                done["cancelled"] = "someone else's instruction"  # their stop: its idle may overtake nlp's cancel
            elif st.final:
                done["final"] = st

        # an instruction said before the nlp node is up is lost (other nodes, the recorder, may
        # already subscribe to it): wait for the nlp node's liveliness token, declared once it is ready
        def nlp_up(live):
            return (args.robot, "nlp") in live

        if not nlp_up(node.live_nodes(wait=1.0, until=nlp_up)):
            if speech.is_stop(args.text):  # a stop does not wait for the language model
                return stop_without_nlp(node, ins, args.robot)
            print(f"waiting up to {args.startup_wait:g} s for the nlp node of robot {args.robot!r} "
                  "(it loads its models for about 20 s after `just up`)", file=sys.stderr, flush=True)
            if not nlp_up(node.live_nodes(wait=args.startup_wait, until=nlp_up)):
                print(f"the nlp node of robot {args.robot!r} is not running: nothing was said "
                      "(`snhi status` lists the live nodes)", file=sys.stderr)
                return 2
        node.subscribe(keys.TASK, on_task)
        node.subscribe(keys.STATUS, on_status)
        pub = node.publisher(keys.INSTRUCTION)
        pub.wait_for_subscribers(3.0)
        time.sleep(0.3)  # our own task/status subscriptions reach the repliers too (declarations travel)
        pub.put(ins)
        print(f"said: {args.text!r} (instruction {ins.id})", flush=True)
        if args.no_wait:
            time.sleep(0.2)
            return 0
        end = time.monotonic() + args.timeout
        navigator_seen, next_look = time.monotonic(), time.monotonic() + NAVIGATOR_LOOK
        while done["final"] is None and done["cancelled"] is None and time.monotonic() < end:
            node.spin_once(0.1)
            if task_ids and time.monotonic() >= next_look:  # a task of ours: is anything there to drive it?
                if (args.robot, "onboard") in node.live_nodes(wait=0.3, until=lambda live: (args.robot, "onboard") in live):
                    navigator_seen = time.monotonic()
                elif time.monotonic() - navigator_seen > NAVIGATOR_GRACE:
                    print(f"no navigator (onboard) of robot {args.robot!r} has been alive for {NAVIGATOR_GRACE:g} s: "
                          "nothing drives the task (`snhi status` lists the live nodes)", file=sys.stderr)
                    return 1
                next_look = time.monotonic() + NAVIGATOR_LOOK
        if done["cancelled"] is not None:
            print(f"cancelled by another instruction: {done['cancelled']!r}", file=sys.stderr)
            return 3
        if done["final"] is None:
            print(f"no final reply within {args.timeout:g} s", file=sys.stderr)
            return 1
        # idle is the end of a task stopped as asked ("go to the cafe... no, stop!")
        return 0 if done["final"].state in (messages.State.ARRIVED, messages.State.IDLE) else 3
