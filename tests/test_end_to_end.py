"""The whole local dataflow on loopback: simulator, nlp and onboard as real processes. An instruction
goes in as text; the robot must reach the place without a collision, and must not move on one it
did not understand."""

from __future__ import annotations

import math
import time

import pytest

from shared import keys, messages
from shared.world import load_world
from tests.conftest import drive_to_fountain, output, stop, wait_until


@pytest.fixture
def dataflow(router, tmp_path):
    procs = [router.spawn("sim", "--world", "campus", "--rgbd-rate", "0"),
             router.spawn("nlp", "--map", "campus"),
             router.spawn("onboard", "--world", "campus", "--record", str(tmp_path / "onboard.mcap"))]
    yield procs
    for p in reversed(procs):
        stop(p)


def test_an_instruction_drives_the_robot_to_the_place(router, dataflow):
    sim, nlp, onboard = dataflow
    with router.node("e2e") as node:
        statuses, truth, odom = [], [], []
        node.subscribe(keys.STATUS, statuses.append)
        node.subscribe(keys.SIM_TRUTH, truth.append, latest=True)
        node.subscribe(keys.ODOM, odom.append, latest=True)
        spin = lambda: node.spin_once(0.05)  # noqa: E731
        assert wait_until(lambda: (spin(), any(s.node == "nlp" and s.reason.startswith("ready") for s in statuses))[1],
                          120.0), output(nlp)
        assert wait_until(lambda: (spin(), bool(odom))[1], 30.0), output(sim)
        pub = node.publisher(keys.INSTRUCTION)
        assert pub.wait_for_subscribers(10.0)
        time.sleep(0.5)

        start = odom[-1]
        pub.put(b"go to the moon")  # not a place of the campus: refused, and the robot stays put
        assert wait_until(lambda: (spin(), any(s.state == messages.State.FAILED for s in statuses))[1], 30.0)
        time.sleep(2.0)
        spin()
        assert math.hypot(odom[-1].x - start.x, odom[-1].y - start.y) < 0.05

        pub.put(b"robot, please go to the fountain")
        arrived = lambda: any(s.node == "onboard" and s.state == messages.State.ARRIVED for s in statuses)  # noqa: E731
        assert wait_until(lambda: (spin(), arrived())[1], 120.0), output(onboard)
        fountain = load_world("campus").semantic["fountain"].xy
        assert math.hypot(odom[-1].x - fountain[0], odom[-1].y - fountain[1]) < 0.5
        assert truth and truth[-1].collisions == 0


def test_a_constraint_waits_for_perception_then_arrives(router, tmp_path):
    """ "keep away from people": onboard will not drive until perception grounds the constraint,
    then reaches the place with the people it sees in its costmap; `snhi score` reads the recorded
    run back as the task it was."""
    from services.cli.score import score_log

    log = tmp_path / "all.mcap"
    procs = [router.spawn("record", "--out", str(log)),
             router.spawn("sim", "--world", "campus", "--rgbd-rate", "3"),
             router.spawn("nlp", "--map", "campus"),
             router.spawn("perception"),
             router.spawn("onboard", "--world", "campus", "--no-record")]
    try:
        with router.node("e2e") as node:
            statuses, constraints, truth = [], [], []
            node.subscribe(keys.STATUS, statuses.append)
            node.subscribe(keys.CONSTRAINTS, constraints.append)
            node.subscribe(keys.SIM_TRUTH, truth.append, latest=True)
            spin = lambda: node.spin_once(0.05)  # noqa: E731
            assert wait_until(lambda: (spin(), any(s.node == "nlp" and s.reason.startswith("ready")
                                                   for s in statuses))[1], 120.0), output(procs[2])
            pub = node.publisher(keys.INSTRUCTION)
            assert pub.wait_for_subscribers(10.0)
            time.sleep(0.5)
            pub.put(b"go to the fountain and keep away from people")
            arrived = lambda: any(s.node == "onboard" and s.state == messages.State.ARRIVED for s in statuses)  # noqa: E731
            assert wait_until(lambda: (spin(), arrived())[1], 180.0), output(procs[3]) + output(procs[4])
            assert constraints, "perception never answered the task"
            assert truth and truth[-1].collisions == 0
            time.sleep(0.5)  # the last replies reach the recorder
    finally:
        for p in reversed(procs):
            stop(p)
    score = score_log(str(log))
    assert score["world"] == "campus" and [t["outcome"] for t in score["tasks"]] == ["arrived"], score
    task = score["tasks"][0]
    assert task["collisions"] == 0 and task["path_length"] > 1.0 and [c["label"] for c in task["constraints"]] == ["person"]
    assert task["perception"]["frames"] > 0


def test_the_policy_navigator_reads_the_rear_laser_and_arrives(router):
    """The RL policy behind its shield, as real processes: the simulator's rear laser (scan/rear) is
    paired with each front scan and none of it is dropped."""
    from services.onboard.control import POLICY_PATH

    if not POLICY_PATH.exists():
        pytest.skip("models/policy/policy.npz not trained yet")
    procs = [router.spawn("sim", "--world", "campus", "--rgbd-rate", "0"),
             router.spawn("onboard", "--world", "campus", "--controller", "policy", "--no-record")]
    try:
        with router.node("e2e") as node:
            statuses, truth = [], []
            node.subscribe(keys.STATUS, statuses.append)
            node.subscribe(keys.SIM_TRUTH, truth.append, latest=True)
            drive_to_fountain(node, statuses, lambda: output(procs[1]))
            counters = {}
            for reply in node.session.get(keys.stats("tb1", "onboard"), timeout=2.0):
                if reply.ok:
                    counters = messages.decode(reply.ok.payload.to_bytes(), messages.NodeStats).counters
            assert counters.get("scan/rear.received", 0) > 50, counters
            assert counters.get("scan/rear.rejected", 0) == 0 and counters.get("scan.rejected", 0) == 0, counters
            assert truth and truth[-1].collisions == 0
    finally:
        for p in reversed(procs):
            stop(p)
