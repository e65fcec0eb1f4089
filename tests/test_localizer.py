"""The localizer: drifting wheel odometry in the simulator, the particle filter that takes the drift
out, and the `snhi localize` node between a simulator that knows only its wheels and the navigator."""

from __future__ import annotations

import math
import subprocess
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from services.localizer.evaluate import drive, step_towards
from services.localizer.lost import LostCheck, LostRule
from services.localizer.mcl import Mcl, MclConfig
from services.localizer.node import Localizer
from services.localizer.relocate import Relocation
from services.sim.laser import LaserConfig
from services.sim.odometry import WheelNoise, WheelOdometry
from services.sim.routes import RouteMap
from services.sim.simulation import SimConfig, Simulation
from shared import keys, messages
from shared.poses import compose, inverse
from shared.scans import Rays, rays
from shared.world import load_world
from tests.conftest import ROOT, drive_to_fountain, output, send_to_fountain, snhi_cmd, stop, wait_arrived, wait_until

STRONG_DRIFT = WheelNoise(scale_v=0.06, scale_w=0.15, noise_v=0.15, noise_w=0.15, noise_w_per_m=0.03)


def test_poses_compose_and_invert():
    a, b = (1.0, 2.0, 0.5), (0.3, -0.4, 2.0)
    assert np.allclose(compose(a, inverse(a)), (0, 0, 0), atol=1e-12)
    x, y, yaw = compose(a, b)
    assert np.allclose(compose(inverse(a), (x, y, yaw)), b, atol=1e-12)
    assert np.isclose(compose((0, 0, math.pi / 2), (1, 0, 0))[1], 1.0)  # a step forward, turned left, goes +y


def test_wheel_odometry_is_exact_without_noise_and_drifts_with_it():
    path = [(1.0 + 0.05 * i, 2.0 + 0.01 * i, 0.1 + 0.02 * i) for i in range(200)]
    exact = WheelOdometry(path[0], WheelNoise(0, 0, 0, 0, 0))
    noisy = WheelOdometry(path[0], WheelNoise(), seed=3)
    for p in path[1:]:
        exact.update(p), noisy.update(p)
    truth_in_odom = compose(inverse(path[0]), path[-1])  # the odom frame is the map frame at the start
    assert np.allclose(exact.pose, truth_in_odom, atol=1e-9)
    assert math.dist(noisy.pose[:2], truth_in_odom[:2]) > 0.01


def test_the_simulations_odometry_is_its_own_random_stream():
    """Reading odometry, or its noise, changes nothing of the run: the people walk the same."""
    runs = []
    for wheel in (WheelNoise(), STRONG_DRIFT):
        sim = Simulation("campus", seed=4, config=SimConfig(camera_enabled=False, wheel=wheel))
        for _ in range(40):
            sim.step(0.4, 0.3)
            sim.odometry()
        runs.append((sim.robot_pose, sim.people().copy(), sim.odometry()))
        sim.close()
    assert runs[0][0] == runs[1][0] and np.array_equal(runs[0][1], runs[1][1])
    assert runs[0][2]["x"] != runs[1][2]["x"]


def test_the_filter_holds_the_pose_where_dead_reckoning_drifts_metres():
    """Three campus places among the people, with three times the default drift: dead reckoning ends
    metres off (5.3 m), the filter stays within a few decimetres the whole way."""
    r = drive("campus", ["fountain", "cafe", "library"], seed=3, wheel=STRONG_DRIFT)
    assert r["scans"] > 500 and r["collisions"] == 0
    assert r["dead_reckoning"]["max_m"] > 2.0, r
    assert r["localizer"]["median_m"] < 0.15 and r["localizer"]["max_m"] < 0.5, r  # 0.11, 0.37 when written
    assert r["localizer"]["heading_max_deg"] < 12.0, r  # 9.4


def _scan_at_start(sim: Simulation) -> Rays:
    """Both lasers' readings now, as rays in base_link."""
    return rays(sim.laser_scan()) + rays(sim.laser_scan(rear=True))


def test_readings_see_through_the_maps_walls_at_a_wrong_pose_not_at_the_true_one():
    """People shorten readings and never lengthen them: a crowd round the robot leaves the share
    through walls at the true pose near zero; the same scan set at poses metres off, or turned,
    goes through the walls the map has there."""
    sim = Simulation("campus", seed=0, config=SimConfig(camera_enabled=False, people=False))
    readings = _scan_at_start(sim)
    mcl = Mcl(sim.world.static_occupancy)
    x, y, yaw = truth = sim.robot_pose
    assert mcl.see_through(truth, readings) < 0.05
    crowd = np.where(np.arange(len(readings)) % 3 == 0, np.minimum(readings.range, 0.8), readings.range)  # a third hit people
    assert mcl.see_through(truth, replace(readings, range=crowd)) < 0.05
    for wrong in ((x - 2.0, y, yaw), (x, y + 2.0, yaw), (x, y, yaw + 0.8)):
        if sim.world.static_occupancy.is_free(np.array(wrong[:2])):
            assert mcl.see_through(wrong, readings) > 0.35, wrong
    nothing = replace(readings, range=np.full(len(readings), np.nan))  # no readings at all: it cannot tell
    assert mcl.see_through(truth, nothing) is None
    sim.close()


def test_lasers_off_the_centre_are_scored_from_where_they_sit():
    """Lasers at two opposite corners (15 cm ahead, 5 cm left; and opposite, looking back): the filter
    scores each reading from its laser's mount and settles on the true pose; read as if from the
    centre, the same scans pull it centimetres off, and see through the map's walls more."""
    for seed in range(2):
        sim = Simulation("campus", seed=seed, config=SimConfig(camera_enabled=False, people=False,
                                                               laser=LaserConfig(mount=(0.15, 0.05, 0.0))))
        truth, scans = sim.robot_pose, [sim.laser_scan(), sim.laser_scan(rear=True)]
        errors, through = [], []
        for origin in ("mount", "centre"):
            if origin == "centre":
                scans = [replace(s, origin=[0.0, 0.0, s.origin[2]]) for s in scans]  # turned round still
            readings = rays(scans[0]) + rays(scans[1])
            mcl = Mcl(sim.world.static_occupancy, seed=seed)
            mcl.reset(truth, sigma_xy=0.3, sigma_yaw=0.1)
            for _ in range(40):
                mcl.update((0.0, 0.0, 0.0), readings, search=True)
            errors.append(math.dist(mcl.estimate()[:2], truth[:2]))
            through.append(mcl.see_through(truth, readings))
        assert errors[0] < 0.05 and errors[1] > 0.06, errors  # 0.02-0.03 and 0.08 when written
        assert through[0] < 0.08 < through[1], through  # 0.04 and 0.14
        sim.close()


def test_lost_and_found_have_a_margin_between_them():
    """A spread over its limit is lost, within it found (a spread settles anywhere up to it on a
    right pose); the see-through share is found only well under its lost limit, so a share near
    it does not flap. A single scan past a corner (see-through high once) loses nothing, a second
    of them does; scans in open space (None) tell nothing either way. After a reset it waits for
    three scans that can tell, or ten of any (open space must not hold the robot for ever)."""
    check = LostCheck(LostRule(spread=0.5, see_through=0.35, window=10))
    assert [check.judge(0.1, 0.0) for _ in range(3)] == [False, False, True] and check.tracking
    assert [check.judge(s, 0.0) for s in (0.45, 0.55, 0.45)] == [False, True, True] and check.tracking
    assert not check.judge(0.1, 1.0) and check.tracking  # one scan: the mean of the window stays low
    for _ in range(10):
        check.judge(0.1, 0.6)
    assert not check.tracking and "initialpose" in check.reason()
    shares = [0.3] * 10  # the mean falls to 0.3: under the lost limit, over the found one (0.245)
    assert not any(check.judge(0.1, x) for x in shares) and not check.tracking
    for _ in range(10):
        check.judge(0.1, None)  # open space: the window keeps what the last walls said
    assert not check.tracking
    assert any(check.judge(0.1, 0.1) for _ in range(10)) and check.tracking
    check.reset()
    assert not check.tracking and not check.shares
    assert not any(check.judge(0.1, None) for _ in range(9)) and check.judge(0.1, None) and check.tracking
    off = LostCheck(LostRule(see_through=1.0))  # the check off: a map it does not fit still finds the robot
    assert [off.judge(0.1, 0.9) for _ in range(3)] == [False, False, True]
    with pytest.raises(ValueError, match="--lost-see-through"):
        LostRule(see_through=0.0)
    with pytest.raises(ValueError, match="--lost-spread"):
        LostRule(spread=-1.0)


def _localizer(router, relocate_after: float = 3.0):
    """A Localizer on a real node, with the campus map, started at the world's start."""
    world = load_world("campus")
    node = router.node("localizer")
    mcl = Mcl(world.static_occupancy, seed=0)
    mcl.reset(world.robot_start)
    return node, Localizer(node, mcl, relocate_after=relocate_after)


def test_the_node_drops_bad_odometry_and_scans_and_counts_them(router):
    node, loc = _localizer(router)
    with node:
        loc.on_wheel(messages.Odometry(x=float("nan"), y=0.0, yaw=0.0, frame="odom", stamp=1.0))
        loc.on_wheel(messages.Odometry(x=0.0, y=0.0, yaw=0.0, frame="map", stamp=1.0))  # a driver's map pose
        loc.on_wheel(messages.Odometry(x=0.0, y=0.0, yaw=0.0, frame="odom", stamp=2.0))
        loc.on_wheel(messages.Odometry(x=0.0, y=0.0, yaw=0.0, frame="odom", stamp=1.5))  # out of order
        assert node.counters.get("odom/wheel.rejected") == 3 and len(loc.wheel) == 1
        loc.on_scan(messages.LaserScan(angle_min=0.0, angle_increment=0.01, range_max=6.0,
                                       ranges=np.full(10, np.nan, np.float32), stamp=2.0))
        assert node.counters.get("scan.rejected") == 1
        loc.on_scan(messages.LaserScan(angle_min=0.0, angle_increment=0.01, range_max=6.0,
                                       ranges=np.full(10, 3.0, np.float32), stamp=9.0))  # no odometry near it
        assert node.counters.get("scan.no_odometry") == 1 and loc.correction is None


def test_odometry_between_samples_is_interpolated(router):
    node, loc = _localizer(router)
    with node:
        loc.on_wheel(messages.Odometry(x=0.0, y=0.0, yaw=3.1, frame="odom", stamp=1.0))
        loc.on_wheel(messages.Odometry(x=1.0, y=0.5, yaw=-3.1, frame="odom", stamp=1.1))
        x, y, yaw = loc.odometry_at(1.05)
        assert (x, y) == pytest.approx((0.5, 0.25)) and abs(abs(yaw) - math.pi) < 1e-6  # across +-pi, not through 0
        assert loc.odometry_at(1.2) == (1.0, 0.5, -3.1) and loc.odometry_at(2.0) is None  # standing: held
        # a scan stamped after the newest wheel sample (its callback ran first): carried on at its velocity
        loc.on_wheel(messages.Odometry(x=2.0, y=0.0, yaw=0.0, v=0.5, w=0.0, frame="odom", stamp=1.3))
        assert loc.odometry_at(1.4) == pytest.approx((2.05, 0.0, 0.0))


def test_the_rear_scan_sent_after_its_front_one_is_matched_with_it(router):
    """A driver sends the front scan, then the rear one of the same instant: the front waits for it,
    and the filter weighs both together; a robot with no rear laser is matched on the front at once."""
    node, loc = _localizer(router)
    weighed = []
    update = loc.mcl.update
    loc.mcl.update = lambda odom, ranges, *a, **k: (weighed.append(len(ranges)), update(odom, ranges, *a, **k))[1]
    scan = lambda n, stamp: messages.LaserScan(angle_min=-1.5, angle_increment=0.01, range_max=6.0,  # noqa: E731
                                               ranges=np.full(n, 2.0, np.float32), stamp=stamp)
    with node:
        loc.on_wheel(messages.Odometry(x=0.0, y=0.0, yaw=0.0, frame="odom", stamp=1.0))
        loc.on_scan(scan(300, 1.0))
        assert weighed == [300]  # no rear laser heard yet: nothing to wait for
        loc.on_rear(scan(200, 1.0))
        loc.on_wheel(messages.Odometry(x=0.1, y=0.0, yaw=0.0, frame="odom", stamp=1.1))
        loc.on_scan(scan(300, 1.1))
        assert weighed == [300] and loc.pending is not None  # waits for its rear scan
        loc.on_rear(scan(200, 1.1))
        assert weighed == [300, 500] and loc.pending is None
        loc.on_wheel(messages.Odometry(x=0.2, y=0.0, yaw=0.0, frame="odom", stamp=1.2))
        loc.on_scan(scan(300, 1.2))  # its rear scan never comes: matched alone when the next front one does
        loc.on_wheel(messages.Odometry(x=0.3, y=0.0, yaw=0.0, frame="odom", stamp=1.3))
        loc.on_scan(scan(300, 1.3))
        assert weighed == [300, 500, 300]


def test_a_lost_filter_standing_still_finds_the_pose_again():
    """Particles spread over a metre round a robot that stands still: without searching, they stay
    so (no motion, no update); searching, they gather on the pose again, scan after scan."""
    sim = Simulation("campus", seed=0, config=SimConfig(camera_enabled=False, people=False))
    readings = _scan_at_start(sim)
    truth = sim.robot_pose
    mcl = Mcl(sim.world.static_occupancy, seed=1)
    mcl.reset(truth, sigma_xy=0.8, sigma_yaw=0.3)
    assert mcl.update((0.0, 0.0, 0.0), readings)  # the first is always weighed
    assert mcl.spread() > 0.5
    assert not mcl.update((0.0, 0.0, 0.0), readings)  # not moved: nothing
    for _ in range(40):
        mcl.update((0.0, 0.0, 0.0), readings, search=True)
    x, y, yaw = mcl.estimate()
    assert mcl.spread() < 0.2 and math.hypot(x - truth[0], y - truth[1]) < 0.15
    assert abs((yaw - truth[2] + math.pi) % (2 * math.pi) - math.pi) < 0.1
    sim.close()


def test_a_lost_filter_searches_no_further_than_its_reach():
    """The robot carried 4 m, its filter searching where it lost it: scan after scan, led by readings
    that fit nothing round there, its particles climb away; they stop at `search_reach` (2 m) from
    where the search began. Left to wander, they went further still."""
    sim = Simulation("campus", seed=0, config=SimConfig(camera_enabled=False, people=False))
    readings = _scan_at_start(sim)
    x, y, yaw = sim.robot_pose
    furthest = {}
    for reach in (MclConfig.search_reach, math.inf):
        mcl = Mcl(sim.world.static_occupancy, MclConfig(search_reach=reach), seed=1)
        mcl.reset((x + 4.0, y, yaw), sigma_xy=0.1, sigma_yaw=0.05)
        mcl.update((0.0, 0.0, 0.0), readings)
        start = np.array(mcl.estimate()[:2])
        for _ in range(300):  # 30 s at 10 Hz
            mcl.update((0.0, 0.0, 0.0), readings, search=True)
        furthest[reach] = float(np.hypot(*(mcl.particles[:, :2] - start).T).max())
    assert furthest[MclConfig.search_reach] <= MclConfig.search_reach + 1e-6 < furthest[math.inf], furthest
    sim.close()


def test_a_lost_filter_driven_on_keeps_its_reach_round_the_robot():
    """Not held (driven by hand while lost): the search's reach moves with the odometry, so the
    filter follows the robot 4 m on instead of being held back where it began."""
    sim = Simulation("campus", seed=0, config=SimConfig(camera_enabled=False, people=False))
    occ = sim.world.static_occupancy
    field = RouteMap(occ.distance_field(), occ.resolution, occ.origin, clearance=0.35).field(
        np.asarray(sim.world.places[0].xy, np.float64))
    mcl = Mcl(occ, seed=0)
    mcl.reset(sim.robot_pose, 0.05, 0.02)
    start = np.array(sim.robot_pose[:2])
    for _ in range(100):  # 10 s at 10 Hz, searching all the while
        for _ in range(2):
            step_towards(sim, field)
        o = sim.odometry()
        mcl.update((o["x"], o["y"], o["yaw"]), _scan_at_start(sim), search=True)
    assert math.dist(sim.robot_pose[:2], start) > 3.0
    assert math.dist(mcl.estimate()[:2], sim.robot_pose[:2]) < 0.15
    sim.close()


def test_a_driver_started_again_is_localised_afresh(router):
    """Its wheel odometry starts again at zero with an earlier clock: the history and the correction
    are dropped (no pose until a scan matches), and the filter goes on from where the robot was."""
    node, loc = _localizer(router)
    sim = Simulation("campus", seed=0, config=SimConfig(camera_enabled=False, people=False))
    with node:
        _feed(sim, loc, 3.0)
        assert loc.tracking
        o = sim.odometry()
        origin = (o["x"], o["y"], o["yaw"])
        clock = -sim.time  # the new driver's clock starts at 0
        loc.on_wheel(messages.Odometry(x=0.0, y=0.0, yaw=0.0, frame="odom", stamp=sim.time + clock + 0.01))
        assert not loc.tracking and loc.correction is None and len(loc.wheel) == 1
        _feed(sim, loc, 3.0, clock=clock, odom_origin=origin)
        assert loc.tracking
        o = sim.odometry()
        here = compose(loc.correction, compose(inverse(origin), (o["x"], o["y"], o["yaw"])))
        assert math.dist(here[:2], sim.robot_pose[:2]) < 0.15
    sim.close()


def _feed(sim: Simulation, loc: Localizer, seconds: float, cmd=(0.3, 0.2), clock=0.0, odom_origin=(0.0, 0.0, 0.0)):
    """Drive the simulation and hand the node what a driver publishes, in its order: wheel odometry,
    the front scan, the rear one. A driver started again has its own clock (`clock` added to the
    simulation's) and odom frame (`odom_origin`: where it started, in the simulation's)."""
    for _ in range(round(seconds / sim.config.dt)):
        sim.step(*cmd)
        o = sim.odometry()
        x, y, yaw = compose(inverse(odom_origin), (o["x"], o["y"], o["yaw"]))
        stamp = sim.time + clock
        loc.on_wheel(messages.Odometry(x=x, y=y, yaw=yaw, v=o["v"], w=o["w"], frame="odom", stamp=stamp))
        if round(sim.time / sim.config.dt) % 2 == 0:
            loc.on_scan(sim.laser_scan(stamp=stamp))
            loc.on_rear(sim.laser_scan(rear=True, stamp=stamp))


def _feed_until(sim: Simulation, loc: Localizer, done, cmd, within: float = 30.0) -> bool:
    """`_feed` a tenth of a second at a time, as fast as the clock goes, until `done()`, for at most
    `within` s: the search of the whole map runs on its own thread, in wall time, as the scans come."""
    start = time.monotonic()
    while not done():
        if time.monotonic() - start > within:
            return False
        t0 = time.monotonic()
        _feed(sim, loc, 0.1, cmd=cmd)
        time.sleep(max(0.0, 0.1 - (time.monotonic() - t0)))
    return True


def _map_pose(loc: Localizer, sim: Simulation):
    o = sim.odometry()
    return compose(loc.correction, (o["x"], o["y"], o["yaw"]))


def test_a_kidnapped_robot_is_lost_and_found_again_from_the_pose_a_person_gives(router):
    """Carried 4 m away, the robot is where the filter no longer looks, and its particles stay
    together: the filter is sure and wrong. Its lasers then see through the map's walls at the
    pose, so it says it is lost and publishes no pose; a pose said on `initialpose` starts the
    filter again there, and it tracks the robot on (the search of the whole map off, so that it is
    the person's pose that finds it)."""
    node, loc = _localizer(router, relocate_after=0.0)
    sim = Simulation("campus", seed=0, config=SimConfig(camera_enabled=False, people=False))
    with router.node("watch") as watch, node:
        statuses, odom = [], []
        watch.subscribe(keys.STATUS, statuses.append)
        watch.subscribe(keys.ODOM, odom.append)
        _feed(sim, loc, 3.0)
        assert loc.tracking and math.dist(_map_pose(loc, sim)[:2], sim.robot_pose[:2]) < 0.15
        assert loc.lost.see_through < 0.1, loc.lost.reason()
        x, y, yaw = sim.robot_pose
        sim.set_robot_pose((x - 4.0, y, yaw))
        _feed(sim, loc, 2.0)
        assert math.dist(_map_pose(loc, sim)[:2], sim.robot_pose[:2]) > 2.0
        assert loc.mcl.spread() < 0.35  # not spread: spread alone (lost over 0.5 m) would not say it
        assert not loc.tracking and loc.lost.see_through > 0.35
        assert wait_until(lambda: (watch.spin_once(0.05), any("through walls" in s.reason for s in statuses))[1], 5.0)
        lost = [s for s in statuses if s.node == "localizer" and s.state == messages.State.BLOCKED]
        assert lost and "initialpose" in lost[-1].reason, [s.reason for s in statuses]
        time.sleep(0.3)
        watch.spin_once(0.05)
        odom.clear()
        _feed(sim, loc, 1.0)  # lost: the wheels' samples go out no more
        time.sleep(0.3)
        watch.spin_once(0.05)
        assert not odom
        loc.on_initial_pose(messages.Odometry(x=x, y=y, yaw=0.0, frame="odom"))  # not a map pose: refused
        assert node.counters.get("initialpose.rejected") == 1
        x, y, yaw = sim.robot_pose
        loc.on_initial_pose(messages.Odometry(x=x + 0.2, y=y - 0.1, yaw=yaw + 0.05, frame="map"))
        assert not loc.tracking and loc.correction is None  # nothing is published until a scan matches
        _feed(sim, loc, 4.0)
        assert loc.tracking and math.dist(_map_pose(loc, sim)[:2], sim.robot_pose[:2]) < 0.15
    sim.close()


def test_a_kidnapped_robot_is_found_by_a_search_of_the_whole_map(router):
    """Carried 4 m with nobody to say where, and held there (as the navigator holds a lost robot):
    lost at once; `relocate_after` seconds later the search of the whole map finds a place, a
    second search on a later scan finds the same, and the filter starts again there; once the scans
    fit it the robot is tracked on as it drives, its status saying where it was found."""
    node, loc = _localizer(router)
    sim = Simulation("campus", seed=0, config=SimConfig(camera_enabled=False, people=False))
    with router.node("watch") as watch, node:
        statuses = []
        watch.subscribe(keys.STATUS, statuses.append)
        _feed(sim, loc, 3.0)
        assert loc.tracking
        x, y, yaw = sim.robot_pose
        sim.set_robot_pose((x - 4.0, y, yaw))
        held = (0.0, 0.0)
        _feed(sim, loc, 2.5, cmd=held)
        assert not loc.tracking and node.counters.get("relocate.checking") == 0  # lost, and not searched for yet
        assert _feed_until(sim, loc, lambda: node.counters.get("relocate.found") == 1, cmd=held)
        assert node.counters.get("relocate.checking") == 1 and node.counters.get("relocate.no_answer") == 0
        _feed(sim, loc, 0.5, cmd=held)  # three scans to fit where it was found
        assert loc.tracking and math.dist(_map_pose(loc, sim)[:2], sim.robot_pose[:2]) < 0.3
        _feed(sim, loc, 1.0)  # settling on it
        assert loc.tracking and math.dist(_map_pose(loc, sim)[:2], sim.robot_pose[:2]) < 0.15
        said = lambda start: [s for s in statuses if s.reason.startswith(start)]  # noqa: E731
        assert wait_until(lambda: (watch.spin_once(0.05), bool(said("localised at")) and
                                   said("localised at")[-1] is statuses[-1] and len(said("localised at")) == 2)[1], 5.0)
        reasons = [s.reason for s in statuses]
        checked, found = said("lost: a search of the whole map: found"), said("found on the whole map")
        assert checked and found and "as on a scan" in found[0].reason, reasons
        assert statuses.index(checked[0]) < statuses.index(found[0]) < statuses.index(said("localised at")[-1])
    sim.close()


class _Held:
    """Stands in for the search of the whole map: it answers `pose` only once let go."""

    def __init__(self, config, pose):
        self.config, self.pose, self.go = config, pose, threading.Event()

    def find(self, _rays) -> Relocation:
        self.go.wait(20.0)
        return Relocation(self.pose, None, None, "found on the whole map (held till let go)")


def test_the_filter_goes_on_while_the_map_is_searched_and_a_pose_given_meanwhile_is_taken(router):
    """The search runs beside the filter: while it is under way every scan is still matched and
    judged, and a pose a person gives is taken at once; the search's answer, come after it, is not
    heard (it would start the filter again at a place nobody asked for)."""
    node, loc = _localizer(router)
    sim = Simulation("campus", seed=0, config=SimConfig(camera_enabled=False, people=False))
    with router.node("watch") as watch, node:
        judged = []
        watch.subscribe(keys.LOCALIZATION, judged.append)
        _feed(sim, loc, 3.0)
        x, y, yaw = sim.robot_pose
        sim.set_robot_pose((x - 4.0, y, yaw))
        held = _Held(loc.relocator.search.config, (x + 10.0, y, yaw))
        loc.relocator.search = held
        _feed(sim, loc, 3.5, cmd=(0.0, 0.0))
        assert not loc.tracking and loc.relocator.running is not None  # lost 3 s: the search is under way
        since = sim.time
        _feed(sim, loc, 1.0, cmd=(0.0, 0.0))  # ten scans, the search still held
        meanwhile = lambda: [j for j in judged if j.stamp > since + 1e-6]  # noqa: E731
        assert wait_until(lambda: (watch.spin_once(0.05), len(meanwhile()) == 10)[1], 5.0)
        assert all(j.state == "lost" for j in meanwhile()) and node.counters.get("relocate.checking") == 0
        loc.on_initial_pose(messages.Odometry(x=sim.robot_pose[0], y=sim.robot_pose[1], yaw=sim.robot_pose[2],
                                              frame="map"))
        held.go.set()
        _feed(sim, loc, 2.0, cmd=(0.0, 0.0))
        assert loc.tracking and math.dist(_map_pose(loc, sim)[:2], sim.robot_pose[:2]) < 0.15
        assert node.counters.get("relocate.checking") == 0 and node.counters.get("relocate.found") == 0
    sim.close()


def test_the_navigator_arrives_on_the_localizers_pose(router, tmp_path):
    """A simulator that publishes only its wheels' drifting odometry, `snhi localize`, and the
    navigator, as real processes, the robot's lasers at two opposite corners (15 cm ahead and 5 cm
    to the left, and opposite): the robot reaches the fountain, where the truth says it is, and the
    localizer's map pose followed the truth on the way."""
    procs = [router.spawn("sim", "--world", "campus", "--rgbd-rate", "0", "--wheel-odometry", "--laser-mount", "0.15", "0.05"),
             router.spawn("localize", "--world", "campus"),
             router.spawn("onboard", "--world", "campus", "--no-record")]
    try:
        with router.node("e2e") as node:
            statuses, truth, odom, wheel = [], [], [], []
            node.subscribe(keys.STATUS, statuses.append)
            node.subscribe(keys.SIM_TRUTH, truth.append)
            node.subscribe(keys.ODOM, odom.append)
            node.subscribe(keys.ODOM_WHEEL, wheel.append, latest=True)
            spin = lambda: node.spin_once(0.05)  # noqa: E731
            assert wait_until(lambda: (spin(), bool(odom))[1], 60.0), output(procs[1])
            assert all(o.frame == "map" for o in odom) and wheel and wheel[-1].frame == "odom"
            fountain = drive_to_fountain(node, statuses, lambda: output(procs[2]) + output(procs[1]))
            time.sleep(0.5)
            spin()
            x, y, _ = truth[-1].robot_pose
            assert math.hypot(x - fountain[0], y - fountain[1]) < 0.6
            assert truth[-1].collisions == 0
            # the localizer's pose against the truth at the same stamps (both come from the sim's clock)
            by_stamp = {round(o.stamp, 3): o for o in odom}
            errors = [math.hypot(o.x - t.robot_pose[0], o.y - t.robot_pose[1]) for t in truth
                      if (o := by_stamp.get(round(t.stamp, 3))) is not None]
            assert len(errors) > 20 and max(errors) < 0.3, errors
    finally:
        for p in reversed(procs):
            stop(p)


def test_a_robot_carried_off_holds_still_until_a_person_gives_its_pose(router):
    """Real processes: the simulator (wheel odometry only), `snhi localize` (not searching the whole
    map) and the navigator. The robot, carried 3 m on `sim/carry`, is said lost and no pose goes
    out; sent to the fountain meanwhile it does not move. `snhi pose` with a pose off the map is
    refused, with one where the lasers do not fit it is not found; with its pose, it is found and
    the robot drives on there."""
    procs = [router.spawn("sim", "--world", "campus", "--rgbd-rate", "0", "--wheel-odometry", "--no-people"),
             router.spawn("localize", "--world", "campus", "--relocate-after", "0"),
             router.spawn("onboard", "--world", "campus", "--no-record")]
    diagnose = lambda: output(procs[2]) + output(procs[1]) + output(procs[0])  # noqa: E731
    try:
        with router.node("e2e") as node:
            statuses, truth, odom = [], [], []
            node.subscribe(keys.STATUS, statuses.append)
            node.subscribe(keys.SIM_TRUTH, truth.append)
            node.subscribe(keys.ODOM, odom.append)
            spin = lambda: node.spin_once(0.05)  # noqa: E731
            assert wait_until(lambda: (spin(), bool(odom) and bool(truth))[1], 60.0), diagnose()
            x, y, yaw = truth[-1].robot_pose
            carry = node.publisher(keys.SIM_CARRY)
            assert carry.wait_for_subscribers(10.0), diagnose()
            carry.put(messages.Odometry(x=x - 3.0, y=y, yaw=yaw, frame="map"))
            lost = lambda: any(s.node == "localizer" and s.state == messages.State.BLOCKED  # noqa: E731
                               and "through walls" in s.reason for s in statuses)
            assert wait_until(lambda: (spin(), lost())[1], 10.0), diagnose()
            send_to_fountain(node, diagnose)
            time.sleep(0.5)
            spin()
            odom.clear()
            held = truth[-1].robot_pose
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                spin()
            moved = math.dist(truth[-1].robot_pose[:2], held[:2])
            assert not odom and moved < 0.05, (len(odom), moved)
            reasons = [(s.node, s.state, s.reason) for s in statuses]
            assert math.dist(held[:2], (x - 3.0, y)) < 0.05, reasons  # not even on the pose it had just before
            assert any(s.node == "onboard" and s.reason.startswith("localizer lost") for s in statuses), reasons
            def pose(*xyyaw, timeout="10"):
                return subprocess.run(snhi_cmd("pose", *map(str, xyyaw), "--timeout", timeout, *router.args()),
                                      cwd=ROOT, capture_output=True, text=True, timeout=60)

            refused = pose(-500.0, 0.0, 0.0)
            assert refused.returncode == 3 and "not in free space" in refused.stderr, refused
            wrong = pose(x + 4.0, y, yaw, timeout="3")  # free space, but not where the robot is
            assert wrong.returncode == 1 and "through the map's walls" in wrong.stderr, wrong
            found = pose(held[0] + 0.1, held[1] - 0.1, held[2])
            assert found.returncode == 0 and "localised at" in found.stdout, (found, diagnose())
            wait_arrived(node, statuses, diagnose)
            fountain = load_world("campus").semantic["fountain"].xy
            time.sleep(0.5)
            spin()
            assert math.dist(truth[-1].robot_pose[:2], fountain) < 0.6
            assert any(s.node == "localizer" and s.state == messages.State.IDLE for s in statuses)
    finally:
        for p in reversed(procs):
            stop(p)


def test_a_robot_carried_off_finds_itself_and_drives_on(router):
    """Real processes, the localizer searching the whole map (its default): the robot, carried 3 m
    among the campus's people while sent to the fountain, holds still while lost, is found where
    it was set down, and drives on to the fountain. There, a wrong pose given with `snhi pose` is
    put right by the search: the robot is found where it stands, and the command says so."""
    procs = [router.spawn("sim", "--world", "campus", "--rgbd-rate", "0", "--wheel-odometry"),
             router.spawn("localize", "--world", "campus"),
             router.spawn("onboard", "--world", "campus", "--no-record")]
    diagnose = lambda: output(procs[2]) + output(procs[1]) + output(procs[0])  # noqa: E731
    try:
        with router.node("e2e") as node:
            statuses, truth = [], []
            node.subscribe(keys.STATUS, statuses.append)
            node.subscribe(keys.SIM_TRUTH, truth.append)
            spin = lambda: node.spin_once(0.05)  # noqa: E731
            assert wait_until(lambda: (spin(), any(s.node == "localizer" and s.state == messages.State.IDLE
                                                   for s in statuses) and bool(truth))[1], 60.0), diagnose()
            x, y, yaw = truth[-1].robot_pose
            carry = node.publisher(keys.SIM_CARRY)
            assert carry.wait_for_subscribers(10.0), diagnose()
            carry.put(messages.Odometry(x=x - 3.0, y=y, yaw=yaw, frame="map"))
            localizer = lambda start: [s for s in statuses  # noqa: E731
                                       if s.node == "localizer" and s.reason.startswith(start)]
            assert wait_until(lambda: (spin(), bool(localizer("lost")))[1], 10.0), diagnose()
            send_to_fountain(node, diagnose)
            assert wait_until(lambda: (spin(), bool(localizer("found on the whole map")))[1], 15.0), diagnose()
            held = truth[-1].robot_pose  # it drives on only once the scans fit the pose found
            assert math.dist(held[:2], (x - 3.0, y)) < 0.05, diagnose()  # held still while lost
            wait_arrived(node, statuses, diagnose)
            time.sleep(0.5)
            spin()
            here = truth[-1].robot_pose
            assert math.dist(here[:2], load_world("campus").semantic["fountain"].xy) < 0.6
            wrong = subprocess.run(snhi_cmd("pose", str(x + 4.0), str(y), str(yaw), "--timeout", "20", *router.args()),
                                   cwd=ROOT, capture_output=True, text=True, timeout=60)
            assert wrong.returncode == 0 and "not at the pose given, but found on the whole map" in wrong.stderr, wrong
            x, y = (float(v) for v in wrong.stdout.split("localised at (")[1].split(",")[:2])
            assert math.dist((x, y), here[:2]) < 0.3, (wrong.stdout, here)
    finally:
        for p in reversed(procs):
            stop(p)
