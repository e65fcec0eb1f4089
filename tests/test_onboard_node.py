"""The node on zenoh against the simulator, its MCAP, and replay of that MCAP through core.step."""

import argparse
import threading
import time


from services.onboard import core, node as onboard_node
from services.sim.simulation import SimConfig, Simulation
from shared import keys, messages as m
from shared.mcaplog import summarize
from shared.world import load_world


def test_node_records_and_replays_to_the_same_commands(router, tmp_path):
    world = load_world("campus")
    args = argparse.Namespace(planner="rrtconnect", controller="pursuit", seed=3, laser_zones=True)
    record = tmp_path / "onboard.mcap"
    nav = router.node("onboard")
    writer = onboard_node.LogWriter(record)
    onboard = onboard_node.Onboard(nav, core.make_state(world.static_occupancy, onboard_node.nav_config(args)), writer)
    nav.every(0.1, onboard.tick)
    nav.every(0.5, onboard.publish_costmap)
    nav.every(1.0, onboard.heartbeat)
    spinner = threading.Thread(target=nav.spin, args=(8.0,), daemon=True)
    spinner.start()

    drv = router.node("driver")
    got = {"cmd": (0.0, 0.0), "status": [], "global": 0, "costmap": 0}
    drv.subscribe(keys.CMD_VEL, lambda c: got.__setitem__("cmd", (c.v, c.w)), latest=True)
    drv.subscribe(keys.STATUS, lambda s: got["status"].append(s))
    drv.subscribe(keys.GLOBAL_PATH, lambda p: got.__setitem__("global", got["global"] + 1))
    drv.subscribe(keys.COSTMAP, lambda c: got.__setitem__("costmap", got["costmap"] + 1))
    pubs = {t: drv.publisher(t) for t in (keys.TASK, keys.SCAN, keys.ODOM)}
    assert pubs[keys.TASK].wait_for_subscribers(10.0)
    sim = Simulation(world, 0, SimConfig(camera_enabled=False))
    pubs[keys.TASK].put(m.Task(task_id="t1", revision=1, goal_place="fountain",
                               goal_xy=list(world.semantic["fountain"].xy)))
    end = time.monotonic() + 4.0
    moved = False
    while time.monotonic() < end:  # a 20 Hz driver in wall time
        x, y, yaw = sim.robot_pose
        v, w = sim.robot_velocity
        now = time.time()
        pubs[keys.ODOM].put(m.Odometry(x=x, y=y, yaw=yaw, v=v, w=w, stamp=now))
        pubs[keys.SCAN].put(sim.laser_scan(stamp=now))
        drv.spin_once(0.0)
        sim.step(*got["cmd"])
        moved |= got["cmd"][0] > 0
        time.sleep(0.05)
    nav.stop()
    spinner.join(5.0)
    writer.close()
    drv.close()
    nav.close()

    assert moved and sim.collisions == 0
    assert got["global"] >= 1 and got["costmap"] >= 1
    assert any(s.state == m.State.NAVIGATING for s in got["status"])
    channels = summarize(record)["channels"]
    for t in (keys.TASK, keys.SCAN, keys.ODOM, keys.CMD_VEL, keys.STATUS, keys.GLOBAL_PATH, keys.LOCAL_PATH,
              keys.COSTMAP):
        assert channels[t.key("tb1")]["count"] >= 1, t.suffix

    # Replay the recorded inputs through a fresh core: the same commands, bit for bit.
    fresh = core.make_state(world.static_occupancy, onboard_node.nav_config(args))
    pairs = onboard_node.replay_commands(record, fresh)
    assert len(pairs) >= 20
    assert [(a.v, a.w) for a, _ in pairs] == [(b.v, b.w) for _, b in pairs]
    assert any(a.v > 0 for a, _ in pairs)


def test_every_malformed_or_oversized_input_is_counted_also_on_keep_newest_keys(router):
    """Decoded on zenoh's thread: a bad sample a newer one replaces is still counted, and one of
    13 MB never reaches the control loop (found in review)."""
    world = load_world("campus")
    args = argparse.Namespace(planner="rrtconnect", controller="pursuit", seed=3, laser_zones=True)
    with router.node("onboard") as nav, router.node("driver") as drv:
        onboard_node.Onboard(nav, core.make_state(world.static_occupancy, onboard_node.nav_config(args)), None)
        # block: a 13 MB sample may otherwise be dropped by zenoh's own queue (seen once in CI)
        pubs = {t: drv.publisher(t, block=True) for t in (keys.ODOM, keys.CONSTRAINTS)}
        assert all(p.wait_for_subscribers(10.0) for p in pubs.values())
        for _ in range(3):  # back to back: the keep-newest queue keeps only the last
            pubs[keys.ODOM].put(b"\x00 not msgpack")
        pubs[keys.CONSTRAINTS].put(b"\x00" * (onboard_node.MAX_INPUT_BYTES + 1))
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and nav.counters.get("odom.malformed") + nav.counters.get(
                "constraints.malformed") < 4:
            time.sleep(0.05)
        assert nav.counters.get("odom.malformed") == 3 and nav.counters.get("constraints.malformed") == 1
