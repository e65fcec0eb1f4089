"""The nlp service: instructions in (text or msgpack), Task revisions and Status replies out; a
queryable snhi/<robot>/nlp/parse that answers the full parse of a text without changing the task, and
snhi/<robot>/nlp/task that answers the task it holds (for a perception node that starts mid-task).
Before it takes a constraint it asks perception's snhi/<robot>/perception/labels what the camera's
model can detect, and leaves out (and names, in its reply) a constraint on anything else."""

from __future__ import annotations

import argparse
import json
import uuid

from services.nlp.embed import shared_embedder
from services.nlp.parser import Parser, TaskBook, load_places
from shared import coco, keys, messages
from shared.runtime import Node, add_zenoh_args, config_from_args

QUEUE = 100  # instructions waiting to be read
DETECTOR_WAIT = 0.5  # s for perception's label list (on loopback it answers in a few ms; slower, nothing is checked)


def add_args(parser: argparse.ArgumentParser) -> None:
    add_zenoh_args(parser)
    parser.add_argument("--map", default="campus",
                        help="semantic map: a world name (campus, lab) or a places JSON file (default campus)")


def run(args: argparse.Namespace) -> int:
    places = load_places(args.map)
    parser = Parser(places, shared_embedder())
    parser.parse("go to the " + places[0]["name"])  # warm up: the first call loads kernels
    book = TaskBook()
    node = Node("nlp", args.robot, config_from_args(args), log_level=args.log_level)
    task_pub, status_pub = node.publisher(keys.TASK), node.publisher(keys.STATUS)

    def detector() -> messages.DetectorInfo | None:
        """What perception can detect; None when no perception answers (nothing is checked: onboard
        fails a constrained task that perception never speaks of). Asked afresh each time: perception
        may have restarted with another model."""
        for answer in node.session.get(keys.service(args.robot, "perception/labels"), timeout=DETECTOR_WAIT):
            if answer.ok:
                try:
                    info = messages.decode(answer.ok.payload.to_bytes(), messages.DetectorInfo)
                except messages.DecodeError as e:
                    info, error = None, str(e)
                else:  # a model that detects nothing is no model: every constraint would go
                    error = "" if set(info.labels) & set(coco.LABELS) else f"no COCO label in {info.labels[:5]!r}"
                if error:
                    node.counters.inc("detector.malformed")
                    node.warn_limited("detector.malformed", "perception's label list dropped", error=error)
                    continue
                return info
        return None

    def reply(state: messages.State, reason: str, instruction_id: str = "") -> None:
        status_pub.put(messages.Status(node="nlp", state=state, reason=reason, instruction_id=instruction_id))

    def on_instruction(payload: bytes) -> None:
        try:
            ins = messages.decode_instruction(payload)
        except messages.DecodeError as e:
            node.counters.inc("instruction.malformed")
            reply(messages.State.FAILED, f"malformed instruction dropped: {e}")
            return
        ins.id = ins.id or uuid.uuid4().hex[:12]
        reply(messages.State.PARSING, f"parsing {ins.text[:80]!r}", ins.id)
        parse = parser.parse(ins.text)
        asks = parse.kind in ("task", "followup") and any(c.label for c in parse.constraints)  # a stop waits for no one
        task, status = book.apply(parse, ins, detector() if asks else None)
        if task is not None:
            task_pub.put(task)
        status_pub.put(status)
        node.log.info("instruction", text=ins.text[:200], kind=parse.kind, reason=status.reason,
                      task=task.task_id if task else None, revision=task.revision if task else None)

    def on_parse_query(payload: bytes | None) -> messages.ParseResult:
        if not payload:
            raise ValueError("send the instruction text (or an Instruction record) as the query payload")
        parse = parser.parse(messages.decode_instruction(payload).text)
        return messages.ParseResult(text=parse.text, result_json=json.dumps(parse.to_json()))  # a long text cut short

    def on_dropped(payload: bytes) -> None:  # on zenoh's thread: a reply only
        try:
            ins = messages.decode_instruction(payload)
        except messages.DecodeError:
            return  # counted as malformed had it been read; the drop is counted already
        reply(messages.State.FAILED, f"dropped {ins.text[:80]!r}: over {QUEUE} instructions were waiting, and the oldest "
                                     "go so that the newest (a stop, maybe) is read", ins.id)

    # decoded in the handler, to reply; when too many wait, the oldest go: the newest may be "stop"
    node.subscribe(keys.INSTRUCTION, on_instruction, decode=lambda b: b, queue_size=QUEUE, drop_oldest=True,
                   on_drop=on_dropped)

    def on_task_query(_payload: bytes | None) -> messages.Task:  # a restarted perception asks (zenoh's thread)
        if book.task is None:
            raise LookupError("no task has been said yet")
        return book.task

    node.queryable(keys.service(args.robot, "nlp/parse"), on_parse_query)
    node.queryable(keys.service(args.robot, "nlp/task"), on_task_query)
    # A put right after the session opens is lost until the router has told it of the subscribers
    # (seen in CI: a listener that subscribed first never got "ready"); give them a moment.
    status_pub.wait_for_subscribers(3.0)
    reply(messages.State.IDLE, f"ready: {len(places)} places")
    # after "ready": a subscriber of our own would count as one for the wait above, and the put be lost
    node.subscribe(keys.STATUS, book.navigator_said)  # a task that arrived takes no follow-up
    node.log.info("ready", places=len(places))
    try:
        node.spin()
    finally:
        node.close()
    return 0
