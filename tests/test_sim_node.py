"""`snhi sim` as a real process on loopback: cmd_vel in, odometry / scan / RGB-D / truth out, the
stop watchdog, fast mode; and the RGB-D wire encoding of shared/images.py."""

from __future__ import annotations

import json
import math
import subprocess
import time
from types import SimpleNamespace

import numpy as np
import pytest

from shared import images, keys, messages
from shared.scans import centred
from services.sim.testworld import write_test_world
from tests.conftest import output, snhi_cmd, stop, wait_until

PEOPLE = [{"name": "walkers", "count": 2, "spawn": [7.0, 5.5, 9.5, 7.5], "goal_region": [7.0, 5.5, 9.5, 7.5],
           "speed": [0.3, 0.5], "radius": 0.25}]


@pytest.fixture
def world(tmp_path):
    # robot at (2, 4) facing +x with 4 m of free floor ahead; two people far away in the corner
    return str(write_test_world(tmp_path / "world", pedestrians=PEOPLE))


def pump(node, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        node.spin_once(0.02)


def events(proc) -> list[dict]:
    return [json.loads(line) for line in output(proc).splitlines() if line.startswith("{")]


def sim_stats(node) -> dict:
    for reply in node.session.get(keys.stats("tb1", "sim"), timeout=2.0):
        if reply.ok:
            return messages.decode(reply.ok.payload.to_bytes(), messages.NodeStats).counters
    return {}


def test_images_round_trip():
    rng = np.random.default_rng(0)
    h, w = 48, 64
    yy, xx = np.mgrid[0:h, 0:w]
    color = np.stack([xx * 4, yy * 5, np.full_like(xx, 200)], axis=-1).astype(np.uint8)  # smooth: JPEG-friendly
    depth = rng.uniform(0.1, 10.0, (h, w)).astype(np.float32)
    depth[:5] = 0.0
    depth[5, 0], depth[5, 1], depth[5, 2] = np.nan, np.inf, -1.0
    rgbd = SimpleNamespace(color=color, depth=depth, intrinsics=(50.0, 50.0, 31.5, 23.5),
                           camera_to_base=np.eye(4), robot_pose=(1.0, 2.0, 0.5))
    frame = images.encode_rgbd(rgbd, frame_id=3, stamp=123.0)
    frame = messages.decode(messages.encode(frame), messages.RGBDFrame)  # through the wire codec
    assert (frame.width, frame.height, frame.frame_id, frame.stamp) == (w, h, 3, 123.0)
    assert frame.base_pose == [1.0, 2.0, 0.5] and frame.depth_scale == 0.001
    back_color, back_depth = images.decode_rgbd(frame)
    assert back_color.shape == (h, w, 3) and back_color.dtype == np.uint8
    assert np.abs(back_color.astype(int) - color).mean() < 3  # RGB order kept (a BGR swap would be ~100)
    assert back_depth.shape == (h, w) and back_depth.dtype == np.float32
    valid = np.isfinite(depth) & (depth > 0)
    assert np.abs(back_depth[valid] - depth[valid]).max() <= 0.0005 + 1e-6
    assert (back_depth[~valid] == 0).all()
    with pytest.raises(ValueError):
        images.decode_color(b"not a jpeg")
    with pytest.raises(ValueError):
        images.decode_rgbd(messages.RGBDFrame(**{**frame.__dict__, "width": w + 1}))


@pytest.mark.parametrize("ext, shape", [(".png", (37, 53)), (".jpg", (41, 29, 3)), (".jpg", (480, 640, 3))])
def test_image_headers_give_their_size_without_decoding(ext, shape):
    import cv2

    data = cv2.imencode(ext, np.zeros(shape, np.uint16 if ext == ".png" else np.uint8))[1].tobytes()
    assert images.declared_size(data) == shape[:2]
    assert images.declared_size(data[:10]) is None and images.declared_size(b"not an image at all") is None


def test_sim_drives_publishes_and_stops_on_stale_commands(router, world):
    sim = router.spawn("sim", "--world", world, "--rgbd-rate", "2", "--truth-rate", "5", "--cmd-timeout", "0.5")
    try:
        with router.node("driver") as node:
            got = {"odom": [], "scan": [], "rear": [], "rgbd": [], "truth": [], "status": []}
            node.subscribe(keys.ODOM, lambda m: got["odom"].append((time.monotonic(), m)))
            node.subscribe(keys.SCAN, lambda m: got["scan"].append((time.monotonic(), m)))
            node.subscribe(keys.SCAN_REAR, lambda m: got["rear"].append(m))
            node.subscribe(keys.RGBD, lambda m: got["rgbd"].append(m))
            node.subscribe(keys.SIM_TRUTH, lambda m: got["truth"].append(m))
            node.subscribe(keys.STATUS, lambda m: got["status"].append(m))
            cmd = node.publisher(keys.CMD_VEL)
            assert wait_until(lambda: (node.spin_once(0.05), bool(got["odom"]))[1], 20.0), output(sim)
            start = got["odom"][-1][1]
            assert start.frame == "map" and abs(start.v) < 1e-9

            # drive: 0.3 m/s for 1.5 s, commands at 10 Hz
            t_scan0 = time.monotonic()
            n_scan0 = len(got["scan"])
            for _ in range(15):
                cmd.put(messages.VelocityCommand(v=0.3, w=0.0))
                pump(node, 0.1)
            moving = got["odom"][-1][1]
            assert moving.v == pytest.approx(0.3, abs=1e-6), output(sim)
            assert abs(moving.stamp - time.time()) < 0.5  # realtime: stamps on the wall clock
            forward = (moving.x - start.x) * math.cos(start.yaw) + (moving.y - start.y) * math.sin(start.yaw)
            assert forward > 0.25, (start, moving)
            rate = (len(got["scan"]) - n_scan0) / (time.monotonic() - t_scan0)
            assert 7.0 <= rate <= 13.0, rate
            scan = got["scan"][-1][1]
            assert scan.ranges.shape == (512,) and scan.ranges.dtype == np.float32 and scan.frame == "base_link"
            assert scan.angle_min == pytest.approx(-math.pi / 2) and scan.range_max == pytest.approx(6.0)
            # the laser looking back, turned round on its mount, goes on round from the front one's
            # last beam, taken at the same time (its scan may come after the front one's: each key has
            # its own subscription thread)
            assert scan.origin == [0.0, 0.0, 0.0]
            rears = {r.stamp: r for r in got["rear"]}
            rear = rears[next(s.stamp for _, s in reversed(got["scan"]) if s.stamp in rears)]
            assert rear.ranges.shape == (510,) and rear.frame == "base_link"
            assert rear.origin == pytest.approx([0.0, 0.0, math.pi])
            assert rear.angle_increment == pytest.approx(scan.angle_increment)
            assert centred(rear).angle_min == pytest.approx(math.pi / 2 + scan.angle_increment)

            # stop sending: the watchdog stops the base within cmd-timeout + deceleration (0.3 s) + slack
            t_last = time.monotonic()
            assert wait_until(lambda: (node.spin_once(0.02), got["odom"][-1][1].v == 0.0)[1], 3.0)
            assert time.monotonic() - t_last < 0.5 + 0.3 + 0.6

            # a non-finite command stops the robot too, and both are counted
            cmd.put(messages.VelocityCommand(v=0.3, w=0.0))
            pump(node, 0.3)
            cmd.put(messages.VelocityCommand(v=float("nan"), w=0.0))
            pump(node, 0.4)
            # a command stamped an hour ago (delayed, or replayed) moves nothing, and is counted
            for _ in range(5):
                cmd.put(messages.VelocityCommand(v=0.3, w=0.0, stamp=time.time() - 3600.0))
                pump(node, 0.1)
            assert got["odom"][-1][1].v == 0.0
            counters = sim_stats(node)
            assert counters.get("cmd_vel.watchdog_stops", 0) >= 1, counters
            assert counters.get("cmd_vel.nonfinite", 0) == 1, counters
            assert counters.get("cmd_vel.stale", 0) >= 1, counters  # latest=True may drop some unread
            # keeping up is what the scan rate above checks; one stall on a busy machine (the first camera
            # frame on a cold one: 5 steps in one CI run) may drop a backlog once, never seconds of it
            assert counters.get("scan.sent", 0) > 10 and counters.get("loop.dropped_steps", 0) <= 10, counters

            assert wait_until(lambda: (node.spin_once(0.05), bool(got["rgbd"]))[1], 5.0)
            frame = got["rgbd"][-1]
            color, depth = images.decode_rgbd(frame)
            assert color.shape == (240, 320, 3) and depth.shape == (240, 320)
            assert (frame.width, frame.height, frame.cx) == (320, 240, pytest.approx(159.5))
            assert frame.camera_to_base.shape == (4, 4) and len(frame.base_pose) == 3
            assert ((depth == 0) | ((depth >= 0.1) & (depth <= 10.0))).all()
            assert (depth > 0).mean() > 0.5  # a room: floor and walls everywhere

            truth = got["truth"][-1]
            assert truth.people.shape == (2, 5) and truth.people.dtype == np.float32
            assert truth.collisions == 0 and truth.sim_time > 1.0
            assert truth.robot_pose[0] > 2.25
        assert stop(sim) == 0
        assert [e["event"] for e in events(sim)][-2:] == ["finished", "stopped"]
    finally:
        stop(sim)


def test_fast_mode_runs_faster_than_real_time(router, world):
    with router.node("watcher") as node:
        truth = []
        node.subscribe(keys.SIM_TRUTH, lambda m: truth.append((time.monotonic(), m.sim_time, m.stamp)),
                       queue_size=100_000)
        pump(node, 0.3)
        t0 = time.monotonic()
        sim = router.spawn("sim", "--world", world, "--fast", "--duration", "60", "--rgbd-rate", "0")
        try:
            assert wait_until(lambda: (node.spin_once(0.02), sim.poll() is not None)[1], 30.0), output(sim)
            pump(node, 0.3)
        finally:
            stop(sim)
    wall = time.monotonic() - t0
    assert sim.returncode == 0, output(sim)
    finished = next(e for e in events(sim) if e["event"] == "finished")
    assert finished["sim_time"] == pytest.approx(60.0)
    assert wall < 30 and finished["speedup"] > 3, finished
    # what a subscriber sees: simulated time runs ahead of the wall clock, and stamps follow sim time
    assert len(truth) >= 2, output(sim)
    (w0, s0, st0), (w1, s1, st1) = truth[0], truth[-1]
    assert s1 - s0 > 2 * (w1 - w0)
    assert st1 - st0 == pytest.approx(s1 - s0, abs=1e-3)


def test_the_lasers_mount_is_the_scans_origin_and_one_off_the_robot_is_refused(router, world):
    with router.node("watcher") as node:
        got = {"scan": [], "rear": []}
        node.subscribe(keys.SCAN, got["scan"].append)
        node.subscribe(keys.SCAN_REAR, got["rear"].append)
        pump(node, 0.3)
        sim = router.spawn("sim", "--world", world, "--laser-mount", "0.15", "0.05", "--duration", "1", "--rgbd-rate", "0")
        try:
            assert wait_until(lambda: (node.spin_once(0.02), got["scan"] and got["rear"])[1], 20.0), output(sim)
        finally:
            stop(sim)
    assert got["scan"][-1].origin == pytest.approx([0.15, 0.05, 0.0])
    assert got["rear"][-1].origin == pytest.approx([-0.15, -0.05, math.pi])  # opposite, turned round
    off = subprocess.run(snhi_cmd("sim", "--world", world, "--laser-mount", "0.3", "0"), capture_output=True, text=True,
                         timeout=60)
    assert off.returncode != 0 and "within its radius" in off.stderr, off.stderr
