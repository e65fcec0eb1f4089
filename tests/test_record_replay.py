"""MCAP recording and replay between real processes, and a recorder killed mid-file."""

from __future__ import annotations

import signal
import subprocess
import time

import numpy as np

from shared import keys, mcaplog, messages
from tests.conftest import ROOT, output, snhi_cmd, stop, wait_until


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
