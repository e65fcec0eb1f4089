"""MCAP recording and replay between real processes, and a recorder killed mid-file."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import msgpack
import numpy as np
import pytest

from shared import keys, mcaplog, messages
from tests.conftest import ROOT, output, snhi_cmd, spawn_logged, stop, wait_until


def _traffic(n: int) -> list[tuple[str, bytes]]:
    """A mix of keys and record types, plus a plain-text instruction as `zenoh put` sends it."""
    rng = np.random.default_rng(1)
    out = [(keys.INSTRUCTION.key("tb1"), b"go to the cafe")]
    for i in range(n):
        out.append((keys.ODOM.key("tb1"), messages.encode(messages.Odometry(x=float(i), y=0.0, yaw=0.1))))
        out.append((keys.SCAN.key("tb1"), messages.encode(messages.LaserScan(
            angle_min=-1.57, angle_increment=0.006, range_max=6.0, ranges=rng.random(512, dtype=np.float32)))))
        if i % 10 == 0:
            out.append((keys.CMD_VEL.key("tb1"), messages.encode(messages.VelocityCommand(v=0.2, w=0.0))))
    return out


def _record(router, path, *extra):
    proc = router.spawn("record", "--out", str(path), *extra)
    assert wait_until(lambda: "recording" in output(proc), 20.0), output(proc)
    time.sleep(0.5)  # its subscription reaches the router
    return proc


def _publish(node, traffic, pause=0.0):
    pubs = {}
    for key, payload in traffic:
        if key not in pubs:
            pubs[key] = node.publisher(key)
            assert pubs[key].wait_for_subscribers(10.0), f"nobody subscribes to {key}"
        pubs[key].put(payload)
        if pause:
            time.sleep(pause)


def _recorded(path, n: int, timeout: float = 10.0) -> None:
    """Wait until the recorder has flushed n messages to disk (it flushes a chunk every second)."""
    wait_until(lambda: sum(1 for _ in mcaplog.read_raw(path)) >= n, timeout)


def test_record_then_replay_gives_identical_payloads_in_order(router, tmp_path):
    first, second = tmp_path / "first.mcap", tmp_path / "second.mcap"
    traffic = _traffic(60)
    rec = _record(router, first)
    with router.node("source") as src:
        time.sleep(0.3)
        _publish(src, traffic, pause=0.002)
        _recorded(first, len(traffic))
    assert stop(rec) == 0
    recorded = [(s.key, s.payload) for s in mcaplog.read_raw(first)]
    assert recorded == traffic

    rec2 = _record(router, second)
    replay = subprocess.run(snhi_cmd("replay", str(first), "--fast", "--wait", "5", *router.args()),
                            cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert replay.returncode == 0, replay.stderr
    _recorded(second, len(traffic))
    stop(rec2)
    assert [(s.key, s.payload) for s in mcaplog.read_raw(second)] == traffic

    decoded = list(mcaplog.read_messages(first))
    assert isinstance(decoded[0].message, messages.Instruction) and decoded[0].message.text == "go to the cafe"
    assert isinstance(decoded[1].message, messages.Odometry)
    info = mcaplog.summarize(first)
    assert info["channels"][keys.SCAN.key("tb1")] == {"count": 60, "type": "LaserScan"}
    assert not info["truncated"]


def test_replay_keeps_recorded_timing_and_filters_keys(router, tmp_path):
    path = tmp_path / "timed.mcap"
    with mcaplog.LogWriter(path) as w:
        for i in range(5):  # 0.2 s apart
            w.write(keys.ODOM.key("tb1"), messages.encode(messages.Odometry(x=float(i), y=0.0, yaw=0.0)), log_time=100 + 0.2 * i)
            w.write(keys.SCAN.key("tb1"), messages.encode(messages.VelocityCommand(v=0.0, w=0.0)), log_time=100 + 0.2 * i)
    with router.node("listener", robot="tb9") as node:
        got = []
        node.subscribe(keys.all_keys("tb9"), lambda item: got.append(item))
        proc = router.spawn("replay", str(path), "--rate", "2", "--keys", "*/odom", "--to-robot", "tb9", "--wait", "5")
        assert wait_until(lambda: (node.spin_once(0.02), len(got) == 5)[1], 30.0), output(proc)
        assert proc.wait(20) == 0
    assert {k for k, _, _ in got} == {"snhi/tb9/odom"}
    span = got[-1][2] - got[0][2]
    assert 0.3 < span < 0.8  # 0.8 s recorded at rate 2 is 0.4 s


def test_replay_refuses_keys_a_live_node_publishes(router, tmp_path):
    """Replayed into a running dataflow, a log's cmd_vel would drive the robot beside the live
    navigator's: nothing goes out, and the reply names the key and its node."""
    path = tmp_path / "run.mcap"
    with mcaplog.LogWriter(path) as w:
        w.write(keys.CMD_VEL.key("tb1"), messages.encode(messages.VelocityCommand(v=0.3, w=0.0)), log_time=100.0)
        w.write(keys.ODOM.key("tb1"), messages.encode(messages.Odometry(x=0.0, y=0.0, yaw=0.0)), log_time=100.1)
    with router.node("onboard"), router.node("listener") as node:
        got = []
        node.subscribe(keys.all_keys("tb1"), got.append)
        refused = subprocess.run(snhi_cmd("replay", str(path), "--fast", *router.args()),
                                 cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert refused.returncode == 1
        assert "snhi/tb1/cmd_vel (live: onboard)" in refused.stderr
        assert "odom" not in refused.stderr  # no live node publishes it
        node.spin_once(0.3)
        assert got == []
        rest = subprocess.run(snhi_cmd("replay", str(path), "--fast", "--keys", "*/odom", "--wait", "5", *router.args()),
                              cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert rest.returncode == 0, rest.stderr
        assert wait_until(lambda: (node.spin_once(0.05), len(got) == 1)[1])
    assert got[0][0] == keys.ODOM.key("tb1")


def test_recorder_killed_with_sigkill_leaves_a_readable_file(router, tmp_path):
    path = tmp_path / "killed.mcap"
    rec = _record(router, path, "--flush-every", "0.3")
    sent = []
    with router.node("source") as src:
        pub = src.publisher(keys.ODOM)
        assert pub.wait_for_subscribers(10.0)
        for i in range(150):  # 1.5 s at 100 Hz
            msg = messages.encode(messages.Odometry(x=float(i), y=0.0, yaw=0.0))
            pub.put(msg)
            sent.append(msg)
            time.sleep(0.01)
        rec.send_signal(signal.SIGKILL)
        rec.wait(10)
    result = mcaplog.ReadResult()
    got = [s.payload for s in mcaplog.read_raw(path, result=result)]
    assert result.truncated  # no footer: the file was cut short
    assert len(got) >= 50  # everything up to the last flushed chunk
    assert got == sent[:len(got)]  # whole and in order
    info = subprocess.run(snhi_cmd("info", str(path)), cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert info.returncode == 0 and "truncated" in info.stdout


def test_restamp_moves_stamps_to_now_and_keeps_their_age():
    from services.replay.node import restamp
    frame = messages.GroundedObjects(task_id="t1", frame_stamp=999.5, stamp=999.8)
    moved = messages.decode(restamp(messages.encode(frame), log_time=1000.0, now=5000.0, rate=2.0))
    assert moved.frame_stamp == pytest.approx(5000.0 - 0.25) and moved.stamp == pytest.approx(5000.0 - 0.1)  # halved
    for payload in (b"go to the cafe", b"\x81\xa2_t\xa3Bad"):  # plain text, a malformed record: unchanged
        assert restamp(payload, 1000.0, 5000.0) == payload


def _version_1(scan: bytes) -> bytes:
    """A scan as recorded before scans said where their laser sits (LaserScan version 1)."""
    body = msgpack.unpackb(scan)
    del body["origin"]
    return msgpack.packb({**body, "_v": 1})


def _old_drive_log(path, seconds: float = 5.0):
    """A robot standing at the campus start with a task to the fountain, recorded an hour ago at 20 Hz,
    its scans of the version before they had an origin."""
    from services.sim.simulation import SimConfig, Simulation
    from shared.world import load_world
    world = load_world("campus")
    sim = Simulation(world, 0, SimConfig(camera_enabled=False))
    x, y, yaw = sim.robot_pose
    t0 = time.time() - 3600.0
    task = messages.Task(task_id="t1", revision=1, goal_place="fountain", goal_xy=list(world.semantic["fountain"].xy),
                         stamp=t0)
    with mcaplog.LogWriter(path) as w:
        w.write(keys.TASK.key("tb1"), messages.encode(task), log_time=t0)
        for i in range(int(seconds * 20)):
            t = t0 + 0.05 * (i + 1)
            w.write(keys.ODOM.key("tb1"), messages.encode(messages.Odometry(x=x, y=y, yaw=yaw, stamp=t)), log_time=t)
            w.write(keys.SCAN.key("tb1"), _version_1(messages.encode(sim.laser_scan(stamp=t))), log_time=t)


def test_a_restamped_replay_re_drives_the_navigator_and_a_plain_one_finds_its_scans_stale(router, tmp_path):
    """README: with a router and `snhi onboard`, replaying scan, odom and task re-drives the navigator.
    It needs --restamp: the supervisor judges a scan by its stamp, and a recorded one is old."""
    log = tmp_path / "old.mcap"
    _old_drive_log(log)
    onboard = router.spawn("onboard", "--world", "campus", "--controller", "pursuit", "--no-record")
    try:
        with router.node("watcher") as node:
            cmds, states = [], []
            node.subscribe(keys.CMD_VEL, lambda c: cmds.append((c.v, c.w)))
            node.subscribe(keys.STATUS, lambda s: states.append(s.reason))
            assert wait_until(lambda: (node.spin_once(0.05), bool(states))[1], 60.0), output(onboard)
            for extra, moves in (([], False), (["--restamp"], True)):
                cmds.clear()
                states.clear()
                replay = router.spawn("replay", str(log), "--keys", "*/scan", "*/odom", "*/task", "--wait", "5", *extra)
                wait_until(lambda: (node.spin_once(0.05), replay.poll() is not None)[1], 60.0)
                assert replay.returncode == 0, output(replay)
                assert cmds, output(onboard)
                assert any(v > 0 or w != 0 for v, w in cmds) == moves, (extra, states[-5:])  # it may turn first
                if not moves:
                    assert any("scan stale" in d for d in states), states[-5:]
    finally:
        stop(onboard)


def test_read_messages_passes_over_a_malformed_sample_and_dates_plain_text(tmp_path):
    path = tmp_path / "mixed.mcap"
    with mcaplog.LogWriter(path) as w:
        w.write(keys.INSTRUCTION.key("tb1"), b"go to the cafe", log_time=100.0)
        w.write(keys.INSTRUCTION.key("tb1"), b"\xff\xfe not text", log_time=101.0)
        w.write(keys.ODOM.key("tb1"), messages.encode(messages.Odometry(x=1.0, y=0.0, yaw=0.0, stamp=102.0)), log_time=102.0)
    result = mcaplog.ReadResult()
    got = list(mcaplog.read_messages(path, result=result))
    assert [type(g.message).__name__ for g in got] == ["Instruction", "Odometry"]
    assert got[0].message.text == "go to the cafe" and got[0].message.stamp == 100.0
    assert [k for k, _ in result.undecodable] == [keys.INSTRUCTION.key("tb1")]


def test_a_recorder_of_ones_own_is_told_apart_from_the_dataflows_in_status(router, tmp_path):
    """README: a recorder of your own beside `just up`'s. The dataflow's is named by its id, which
    `snhi up` passes in the environment; any other gets a name of its own."""
    env = {**os.environ, "SNHI_NODE_ID": "recorder"}
    dataflows = spawn_logged(snhi_cmd("record", "--out", str(tmp_path / "all.mcap"), *router.args()), env=env)
    mine = router.spawn("record", "--out", str(tmp_path / "mine.mcap"))
    named = router.spawn("record", "--out", str(tmp_path / "named.mcap"), "--name", "night-shift")
    want = {"tb1/recorder", f"tb1/recorder-{mine.pid}", "tb1/night-shift"}

    def nodes() -> set[str]:
        out = subprocess.run(snhi_cmd("status", "--json", *router.args()), cwd=ROOT, capture_output=True, text=True,
                             timeout=30)
        return set(json.loads(out.stdout)["nodes"]) if out.returncode == 0 else set()
    try:
        assert wait_until(lambda: want <= nodes(), 30.0, 0.5), (nodes(), output(mine))
    finally:
        for proc in (dataflows, mine, named):
            assert stop(proc) == 0, output(proc)


def test_two_recorders_never_share_a_file(tmp_path):
    """Two started in the same second wrote the same <time>.mcap, the second truncating the first."""
    from shared.mcaplog import claim

    first = claim(tmp_path / "20261224-120000.mcap", renumber=True)
    second = claim(tmp_path / "20261224-120000.mcap", renumber=True)
    assert (first.name, second.name) == ("20261224-120000.mcap", "20261224-120000-2.mcap")
    assert not first.stat().st_mode & 0o111  # a log, not a program
    with pytest.raises(ValueError, match="exists"):  # an --out given twice: the first recording stays
        claim(first, renumber=False)


def test_ctrl_c_while_a_long_log_is_read_ends_the_replay_in_one_line(monkeypatch, capsys):
    """The log is read before the replay's session and its Ctrl-C handler are up: that Ctrl-C was a traceback."""
    from services import cli
    from services.replay import node as replay_node

    def interrupted(path):
        raise KeyboardInterrupt

    monkeypatch.setattr(replay_node, "keys_of", interrupted)
    assert cli.main(["replay", "long.mcap"]) == 130
    assert capsys.readouterr().err == "snhi replay: interrupted\n"
