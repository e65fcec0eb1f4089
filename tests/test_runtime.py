"""The node runtime between real processes on loopback: messages, counters, liveliness, shutdown."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from shared import keys, messages
from tests.conftest import ROOT, output, snhi_cmd, spawn_logged, stop, wait_until


def test_two_processes_exchange_messages(router):
    echo = spawn_logged([sys.executable, "-m", "tests.support.echo_node", *router.args()])
    try:
        with router.node("tester") as node:
            got: list[bytes] = []
            node.session.declare_subscriber(keys.service("tb1", "test/pong"), lambda s: got.append(s.payload.to_bytes()))
            ping = node.session.declare_publisher(keys.service("tb1", "test/ping"))
            scan = messages.LaserScan(angle_min=-1.5, angle_increment=0.006, range_max=6.0,
                                      ranges=np.random.default_rng(0).random(512, dtype=np.float32))
            payload = messages.encode(scan)
            assert wait_until(lambda: (ping.put(payload), time.sleep(0.1), bool(got))[2], 15.0), output(echo)
            back = messages.decode(got[-1], messages.LaserScan)
            np.testing.assert_array_equal(back.ranges, scan.ranges)
    finally:
        stop(echo)


def test_malformed_samples_are_counted_and_dropped_and_the_node_keeps_going(router):
    with router.node("receiver") as rx, router.node("sender") as tx:
        got = []
        rx.subscribe(keys.ODOM, got.append)
        pub = tx.publisher(keys.ODOM)
        junk = tx.publisher(keys.ODOM.key("tb1"))
        assert pub.wait_for_subscribers(10.0) and junk.wait_for_subscribers(10.0)
        for payload in (b"\x00garbage", messages.encode(messages.VelocityCommand(v=1, w=0)), b""):
            junk.put(payload)
        pub.put(messages.Odometry(x=1.0, y=2.0, yaw=0.0))
        assert wait_until(lambda: (rx.spin_once(0.05), bool(got))[1])
        assert got[0].x == 1.0
        assert rx.counters.get("odom.malformed") == 3
        assert rx.counters.get("odom.received") == 4


def test_handler_errors_are_counted_not_fatal(router):
    with router.node("receiver") as rx, router.node("sender") as tx:
        seen = []

        def handler(cmd):
            seen.append(cmd)
            if len(seen) == 1:
                raise RuntimeError("bug in a handler")

        rx.subscribe(keys.CMD_VEL, handler)
        pub = tx.publisher(keys.CMD_VEL)
        assert pub.wait_for_subscribers(10.0)
        pub.put(messages.VelocityCommand(v=0.1, w=0.0))
        pub.put(messages.VelocityCommand(v=0.2, w=0.0))
        assert wait_until(lambda: (rx.spin_once(0.05), len(seen) == 2)[1])
        assert rx.counters.get("cmd_vel.errors") == 1


def test_latest_subscription_keeps_only_the_newest(router):
    with router.node("receiver") as rx, router.node("sender") as tx:
        got = []
        rx.subscribe(keys.ODOM, got.append, latest=True)
        pub = tx.publisher(keys.ODOM)
        assert pub.wait_for_subscribers(10.0)
        for i in range(20):
            pub.put(messages.Odometry(x=float(i), y=0.0, yaw=0.0))
        assert wait_until(lambda: rx.counters.get("odom.received") == 20)
        rx.spin_once(0.0)
        assert [o.x for o in got] == [19.0]
        assert rx.counters.get("odom.dropped") == 19


@pytest.mark.parametrize("drop_oldest", [False, True])
def test_a_full_queue_drops_the_newest_or_the_oldest_and_says_which(router, drop_oldest):
    with router.node("receiver") as rx, router.node("sender") as tx:
        got, dropped = [], []
        rx.subscribe(keys.ODOM, got.append, queue_size=5, drop_oldest=drop_oldest,
                     on_drop=lambda o: dropped.append(o.x))
        pub = tx.publisher(keys.ODOM)
        assert pub.wait_for_subscribers(10.0)
        for i in range(12):  # nothing is read while they arrive: the loop does not spin
            pub.put(messages.Odometry(x=float(i), y=0.0, yaw=0.0))
        assert wait_until(lambda: rx.counters.get("odom.received") == 12)
        rx.spin_once(0.0)
        kept = [7.0, 8.0, 9.0, 10.0, 11.0] if drop_oldest else [0.0, 1.0, 2.0, 3.0, 4.0]
        assert [o.x for o in got] == kept
        assert sorted(dropped) == sorted(set(map(float, range(12))) - set(kept))
        assert rx.counters.get("odom.dropped") == 7


def test_a_queue_holds_a_bounded_number_of_bytes(router, monkeypatch):
    """The recorder queues 100,000 samples: 600 samples of 1 MB, faster than it writes, took 500 MB."""
    from shared.runtime import node as runtime_node

    monkeypatch.setattr(runtime_node, "QUEUE_BYTES", 3 << 20)
    with router.node("receiver") as rx, router.node("sender") as tx:
        got = []
        rx.subscribe("snhi/tb1/junk", got.append, queue_size=100_000, name="junk")
        pub = tx.publisher("snhi/tb1/junk", block=True)  # the sender drops nothing: the receiver is tested
        assert pub.wait_for_subscribers(10.0)
        for i in range(10):  # nothing is read while they arrive
            pub.put(bytes([i]) * (1 << 20))
        assert wait_until(lambda: rx.counters.get("junk.received") == 10)
        rx.spin_once(0.0)
        assert [item[1][0] for item in got] == [0, 1, 2] and rx.counters.get("junk.dropped") == 7


def test_a_sample_over_the_message_size_is_dropped_and_the_link_stays_up(router):
    """zenoh's default would take up to 1 GiB; the configs cap a sample at MAX_MESSAGE_BYTES."""
    from shared.runtime.config import MAX_MESSAGE_BYTES

    with router.node("receiver") as rx, router.node("sender") as tx:
        got = []
        rx.subscribe("snhi/tb1/junk", got.append, name="junk")
        pub = tx.publisher("snhi/tb1/junk", block=True)  # the sender drops nothing: the receiver is tested
        assert pub.wait_for_subscribers(10.0)
        for payload in (b"a", b"b" * (MAX_MESSAGE_BYTES + 1), b"c"):
            pub.put(payload)
        assert wait_until(lambda: (rx.spin_once(0.05), len(got) == 2)[1])
        time.sleep(0.5)  # the big one, had it passed, would be in by now
        rx.spin_once(0.0)
        assert [item[1] for item in got] == [b"a", b"c"]


def test_a_timer_late_by_a_period_does_not_fire_twice_at_once(router):
    with router.node("timed") as node:
        calls = []

        def tick():
            calls.append(time.monotonic())
            if len(calls) == 1:
                time.sleep(0.25)  # a slow call: the next is due at once, the one after a period later
        node.every(0.1, tick)
        node.spin(0.8)
        gaps = [b - a for a, b in zip(calls[1:], calls[2:])]
        assert gaps and min(gaps) > 0.05, gaps


def test_timers_run_on_the_loop(router):
    with router.node("timed") as node:
        ticks = []
        node.every(0.05, lambda: ticks.append(threading.current_thread()))
        node.spin(0.5)
        assert 5 <= len(ticks) <= 11
        assert all(t is threading.current_thread() for t in ticks)


def _status(router, *extra) -> dict:
    out = subprocess.run(snhi_cmd("status", "--json", "--listen-for", "1.0", *router.args(), *extra),
                         cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_status_sees_live_nodes_with_counters_and_forgets_dead_ones(router, tmp_path):
    rec = router.spawn("record", "--out", str(tmp_path / "x.mcap"), "--name", "recorder")
    try:
        assert wait_until(lambda: "tb1/recorder" in _status(router)["nodes"], 20.0), output(rec)
        with router.node("sender") as tx:
            pub = tx.publisher(keys.ODOM)
            assert pub.wait_for_subscribers(10.0)
            for _ in range(5):
                pub.put(messages.Odometry(x=0.0, y=0.0, yaw=0.0))
            assert wait_until(lambda: _status(router)["nodes"]["tb1/recorder"]["counters"].get("recorded.received") == 5)
        rec.send_signal(signal.SIGKILL)
        rec.wait(10)
        assert wait_until(lambda: "tb1/recorder" not in _status(router)["nodes"], 20.0)
    finally:
        stop(rec)


def test_status_of_all_robots_keeps_each_robots_nodes_apart(router):
    """Each node's last Status comes with its stats, so `snhi status` shows it however long ago it
    was published (the navigator's heartbeat comes only every 2 s)."""
    with router.node("nlp", robot="tb1") as a, router.node("nlp", robot="tb2") as b:
        a.publisher(keys.STATUS).put(messages.Status(node="nlp", state=messages.State.IDLE, reason="tb1 is broken"))
        # as the navigator sends it: encoded once, for its log and for zenoh
        b.publisher(keys.STATUS).put(messages.encode(messages.Status(node="nlp", state=messages.State.IDLE,
                                                                     reason="tb2 ready")))
        nodes = {}

        def both_seen():
            nodes.update(_status(router, "--all-robots")["nodes"])
            return all("status" in nodes.get(k, {}) for k in ("tb1/nlp", "tb2/nlp"))

        assert wait_until(both_seen, 20.0)
        assert nodes["tb1/nlp"]["status"]["reason"] == "tb1 is broken"
        assert nodes["tb2/nlp"]["status"]["reason"] == "tb2 ready"
        assert 0 <= nodes["tb1/nlp"]["status"]["age"] < 60  # a last reply may be long past: status says how long


def test_a_burst_of_signals_still_shuts_a_node_down(router, tmp_path):
    """A router hung for good in CI after `up` was killed: its signal handler took the stop event's
    lock, and the next signal came while it held it. The handler now only sets a flag."""
    rec = router.spawn("record", "--out", str(tmp_path / "x.mcap"))
    assert wait_until(lambda: "recording" in output(rec), 20.0), output(rec)
    for _ in range(300):
        rec.send_signal(signal.SIGTERM)
    assert rec.wait(30) == 0, output(rec)
    assert [json.loads(line)["event"] for line in output(rec).splitlines() if line.startswith("{")][-1] == "stopped"


def test_sigterm_shuts_a_node_down_cleanly(router, tmp_path):
    rec = router.spawn("record", "--out", str(tmp_path / "x.mcap"))
    assert wait_until(lambda: "recording" in output(rec), 20.0), output(rec)
    assert stop(rec, signal.SIGTERM) == 0
    events = [json.loads(line)["event"] for line in output(rec).splitlines() if line.startswith("{")]
    assert events[-2:] == ["closed", "stopped"]
