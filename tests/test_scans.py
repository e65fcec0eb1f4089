"""A laser off the robot's centre: its scans read in base_link (shared/scans.py), in the simulator's
worlds and on scenes drawn by hand."""

from __future__ import annotations

import math
from dataclasses import replace

import msgpack
import numpy as np
import pytest

from services.sim.laser import Laser, LaserConfig, rear_half
from services.sim.simulation import SimConfig, Simulation
from shared import messages as m
from shared.scans import blind, centred, coverage, rays


def _scan(ranges, origin, angle_min=-math.pi / 2, angle_increment=math.pi / 511, range_max=6.0) -> m.LaserScan:
    return m.LaserScan(angle_min=angle_min, angle_increment=angle_increment, range_max=range_max,
                       ranges=np.asarray(ranges, np.float32), origin=list(origin), stamp=0.0)


def _same_scene(laser: LaserConfig, seed):
    """Two simulations of one campus scene, the robot somewhere among the people: one with `laser`,
    one with the default laser at the centre."""
    mounted = Simulation("campus", seed=seed, config=SimConfig(camera_enabled=False, laser=laser))
    central = Simulation("campus", seed=seed, config=SimConfig(camera_enabled=False))
    rng = np.random.default_rng(seed)
    for _ in range(60):
        mounted.step(0.5, rng.normal(0.0, 0.6))
    central._scene.pose[0] = mounted.robot_pose
    central._scene.crowd.pos[:] = mounted._scene.crowd.pos
    return mounted, central


@pytest.mark.parametrize("mount", [(0.15, 0.0, 0.0), (0.12, 0.08, 0.0), (-0.1, 0.0, 0.0)])
def test_a_scan_from_a_laser_off_the_centre_reads_as_one_from_the_centre(mount):
    """The campus among its people, both lasers: the centred scan of a laser 10-15 cm off the centre
    is what a laser at the centre reads, within 5 cm on nearly every beam it has a reading for, and
    it puts almost nothing further away than it is. Read as if from the centre, the same scans are
    5 cm off on most beams."""
    off, farther, ignored, beams = 0, 0, 0, 0
    for seed in range(6):
        mounted, central = _same_scene(LaserConfig(mount=mount), seed)
        for rear in (False, True):
            scan, truth = mounted.laser_scan(rear=rear), centred(central.laser_scan(rear=rear))
            got = centred(scan)
            assert got.origin == [0.0, 0.0, 0.0] and got.angle_min == pytest.approx(truth.angle_min)
            ok = ~np.isnan(got.ranges) & (truth.ranges < truth.range_max - 0.1)  # what the centre sees
            error = got.ranges[ok] - truth.ranges[ok]
            beams += ok.sum()
            off += np.sum(np.abs(error) > 0.05)
            farther += np.sum(error > 0.05)
            ignored += np.sum(np.abs(scan.ranges[ok] - truth.ranges[ok]) > 0.05)
            assert np.mean(np.isnan(got.ranges)) < 0.05  # only the wedge beside a laser ahead of the centre
        mounted.close(), central.close()
    assert beams > 1000
    # further than it is: a beam at the edge of a thing, by a beam's width
    assert off / beams < 0.04 and farther / beams < 0.004, (off / beams, farther / beams)
    assert ignored / beams > 0.3, ignored / beams


@pytest.mark.parametrize("laser", [LaserConfig(beams=1081, fov=math.radians(270), mount=(0.1, 0.0, 0.0)),
                                   LaserConfig(beams=720, fov=2 * math.pi, mount=(-0.05, 0.0, math.pi)),
                                   LaserConfig(mount=(0.1, 0.0, math.radians(0.5)))], ids=["270", "360", "turned"])
def test_a_lidar_is_read_onto_the_beams_a_reader_was_built_for(laser):
    """The policy reads 512 beams over the front 180 degrees. A 270-degree lidar of 1081 beams, a
    360-degree one of 720 turned round behind the centre, or the policy's own laser turned half a
    degree on its mount, read onto those beams, give what the policy's laser at the centre reads."""
    grid = (-math.pi / 2, math.pi / 511, 512)
    off, farther, beams = 0, 0, 0
    for seed in range(4):
        mounted, central = _same_scene(laser, seed)
        scan, truth = mounted.laser_scan(), central.laser_scan().ranges
        assert coverage(scan, grid) > 0.99
        got = centred(scan, grid)
        assert (got.angle_min, got.angle_increment, len(got.ranges)) == pytest.approx(grid)
        ok = ~np.isnan(got.ranges) & (truth < 5.9)
        error = got.ranges[ok] - truth[ok]
        beams, off, farther = beams + ok.sum(), off + np.sum(np.abs(error) > 0.05), farther + np.sum(error > 0.05)
        mounted.close(), central.close()
    assert off / beams < 0.06 and farther / beams < 0.02, (off / beams, farther / beams)
    narrow = _scan(np.ones(256), (0.0, 0.0, 0.0), angle_min=-math.pi / 4, angle_increment=math.pi / 2 / 255)
    assert coverage(narrow, grid) == pytest.approx(0.5, abs=0.01)


def test_a_wall_seen_at_a_slant_shows_no_holes():
    """A laser 15 cm ahead, a wall 0.4 m to the robot's left: seen from the centre the wall's points
    lie further apart than the beams, and the beams between them are the wall, not free space."""
    laser = Laser(LaserConfig(mount=(0.15, 0.0, 0.0)))
    wall = np.array([[-3.0, 0.4, 6.0, 0.4]])
    got = centred(_scan(laser.scan((0.0, 0.0, 0.0), wall, np.zeros((0, 3))), (0.15, 0.0, 0.0)))
    a = got.angle_min + got.angle_increment * np.arange(len(got.ranges))
    # the laser's last beam (90 deg) meets the wall at (0.15, 0.4): 69 deg from the centre
    seen = (a > math.radians(12)) & (a < math.radians(69))
    assert np.all(np.isfinite(got.ranges[seen]))
    assert np.allclose(got.ranges[seen], 0.4 / np.sin(a[seen]), atol=0.01)
    assert np.all(np.isnan(got.ranges[a > math.radians(70)]))  # behind the laser: not seen, not free


def test_a_gap_behind_a_near_edge_reads_near_not_free():
    """A post beside the robot hides part of the wall behind it from a laser ahead of the centre; the
    beams of the centre that look into that shadow read the post's distance, not the wall's."""
    mount = (0.15, 0.0, 0.0)
    laser = Laser(LaserConfig(mount=mount))
    wall, post = np.array([[4.0, -6.0, 4.0, 6.0]]), np.array([[1.0, 0.6, 0.1]])
    got = centred(_scan(laser.scan((0.0, 0.0, 0.0), wall, post), mount))
    truth = Laser(LaserConfig()).scan((0.0, 0.0, 0.0), wall, post)
    assert np.nanmax(got.ranges - truth) < 0.05  # nothing reads further than it is


def test_a_laser_that_sees_all_round_is_centred_across_its_seam():
    """A 360-degree lidar off the centre, turned round on its mount (its seam straight ahead), in a
    room with a post near the robot: every beam of the centre reads what a lidar at the centre reads,
    the one across the seam too, and none is blind."""
    room = np.array([[-2.0, -2.0, 3.0, -2.0], [3.0, -2.0, 3.0, 2.5], [3.0, 2.5, -2.0, 2.5], [-2.0, 2.5, -2.0, -2.0]])
    post = np.array([[0.3, -0.35, 0.06]])
    config = LaserConfig(beams=720, fov=2 * math.pi, mount=(-0.1, 0.05, math.pi))
    scan = _scan(Laser(config).scan((0.0, 0.0, 0.0), room, post), config.mount, angle_min=config.angle_min,
                 angle_increment=config.angle_increment)
    got = centred(scan)
    truth = Laser(replace(config, mount=(0.0, 0.0, 0.0))).scan((0.0, 0.0, got.angle_min - config.angle_min), room, post)
    assert not np.isnan(got.ranges).any() and not blind(scan).any()
    assert np.mean(np.abs(got.ranges - truth) < 0.02) > 0.97 and np.all(got.ranges - truth < 0.05)


def test_a_laser_only_turned_keeps_its_readings_on_turned_angles():
    ranges = np.linspace(1.0, 5.0, 510).astype(np.float32)
    got = centred(_scan(ranges, (0.0, 0.0, math.pi), angle_min=-math.pi / 2 + 0.01))
    assert got.angle_min == pytest.approx(math.pi / 2 + 0.01) and got.origin == [0.0, 0.0, 0.0]
    assert np.array_equal(got.ranges, ranges)
    still = _scan(ranges, (0.0, 0.0, 0.0))
    assert centred(still) is still


def test_a_laser_whose_beams_go_clockwise_is_centred_on_its_own_beams():
    laser = Laser(LaserConfig(mount=(0.15, 0.05, 0.0)))
    ranges = laser.scan((0.0, 0.0, 0.0), np.array([[1.0, -3.0, 1.0, 3.0]]), np.array([[0.5, 0.6, 0.1]]))
    ccw = centred(_scan(ranges, (0.15, 0.05, 0.0)))
    cw = centred(_scan(ranges[::-1], (0.15, 0.05, 0.0), angle_min=math.pi / 2, angle_increment=-math.pi / 511))
    assert cw.angle_min == pytest.approx(math.pi / 2) and cw.angle_increment == pytest.approx(-math.pi / 511)
    assert np.array_equal(cw.ranges[::-1], ccw.ranges, equal_nan=True)
    unseen = blind(_scan(ranges[::-1], (0.15, 0.05, 0.0), angle_min=math.pi / 2, angle_increment=-math.pi / 511))
    assert np.array_equal(unseen[::-1], blind(_scan(ranges, (0.15, 0.05, 0.0)))) and unseen.any()


def test_beams_no_reading_reaches_are_no_measurement():
    """A laser 15 cm ahead cannot see beside the robot: the centre's beams there are NaN (no
    measurement), not free space; a no-return stays no return."""
    got = centred(_scan(np.full(512, 6.0), (0.15, 0.0, 0.0)))
    a = got.angle_min + got.angle_increment * np.arange(512)
    assert np.all(np.isnan(got.ranges[np.abs(a) > math.radians(89)]))
    assert np.all(got.ranges[np.abs(a) < math.radians(80)] == 6.0)


def test_beside_a_laser_ahead_of_the_centre_the_beams_of_the_centre_are_blind():
    """A 180-degree laser 15 cm ahead sees nothing behind its own line: a beam of the centre that
    crosses more than 10 cm of that strip beyond the laser's distance from the centre (0.15 m)
    before it comes into view is blind; the beams ahead, and all of a laser at the centre, are not."""
    ones = np.ones(512)
    unseen = blind(_scan(ones, (0.15, 0.0, 0.0)))
    a = -math.pi / 2 + math.pi / 511 * np.arange(512)
    edge = math.acos(0.15 / 0.25)  # the beam that comes into view 0.25 m from the centre
    assert unseen[np.abs(a) > edge + 0.02].all() and not unseen[np.abs(a) < edge - 0.02].any()
    assert blind(_scan(ones, (0.0, 0.0, math.pi))) is None


def test_too_close_to_measure_reads_at_the_laser_not_free():
    """REP-117's -inf: something at the laser. Off the centre it reads as near as at the centre."""
    ranges = np.full(512, 3.0, np.float32)
    ranges[250:262] = -np.inf
    got = centred(_scan(ranges, (0.15, 0.0, 0.0)))
    assert np.nanmin(got.ranges[245:267]) < 0.2 and not np.isnan(got.ranges[250:262]).any()


def test_rays_start_at_the_laser_and_head_by_its_mount():
    scan = _scan([1.0, np.nan, 0.0, 9.0], (0.2, -0.1, math.pi), angle_min=0.0, angle_increment=0.5)
    r = rays(scan)
    assert np.allclose(r.x, 0.2) and np.allclose(r.y, -0.1)
    assert np.allclose(r.heading, math.pi + np.array([0.0, 0.5, 1.0, 1.5]))
    assert r.range[0] == 1.0 and np.isnan(r.range[1]) and np.isnan(r.range[2]) and r.range[3] == 6.0
    both = r + rays(_scan([2.0], (0.0, 0.0, 0.0)))
    assert len(both) == 5 and both.range[-1] == 2.0
    with pytest.raises(ValueError, match="range_max"):
        r + rays(_scan([2.0], (0.0, 0.0, 0.0), range_max=10.0))


def test_the_simulators_lasers_cast_from_their_mounts():
    """A wall 2 m ahead: a laser 0.1 m ahead reads 1.9 m; the rear one sits opposite (0.1 m behind),
    turned round, and its scan says so."""
    wall = np.array([[2.0, -5.0, 2.0, 5.0], [-2.0, -5.0, -2.0, 5.0]])
    front, back = LaserConfig(mount=(0.1, 0.0, 0.0)), rear_half(LaserConfig(mount=(0.1, 0.0, 0.0)))
    assert back.mount == pytest.approx((-0.1, 0.0, math.pi))
    ahead = Laser(front).scan((0.0, 0.0, 0.0), wall, np.zeros((0, 3)))
    behind = Laser(back).scan((0.0, 0.0, 0.0), wall, np.zeros((0, 3)))
    assert ahead[len(ahead) // 2] == pytest.approx(1.9, abs=1e-3)
    assert behind[len(behind) // 2] == pytest.approx(1.9, abs=1e-3)
    sim = Simulation("lab", config=SimConfig(camera_enabled=False, laser=front))
    assert sim.laser_scan().origin == [0.1, 0.0, 0.0]
    assert sim.laser_scan(rear=True).origin == pytest.approx([-0.1, 0.0, math.pi])
    sim.close()


def test_a_scan_says_where_its_laser_sits_and_a_bad_mount_is_refused():
    scan = _scan(np.ones(4), (0.15, 0.05, 0.1))
    back = m.decode(m.encode(scan), m.LaserScan)
    assert back.origin == pytest.approx([0.15, 0.05, 0.1]) and back.problem() is None
    body = m.encode(_scan(np.ones(4), (0.0, 0.0, 0.0)))
    old = msgpack.unpackb(body)
    del old["origin"]  # a log recorded before scans had an origin (version 1): its laser is at the centre
    assert m.decode(msgpack.packb({**old, "_v": 1}), m.LaserScan).origin == [0.0, 0.0, 0.0]
    with pytest.raises(m.DecodeError, match="schema version"):
        m.decode(msgpack.packb({**old, "_v": 3}))
    for bad in ([0.1, 0.0], [math.nan, 0.0, 0.0], [3.0, 0.0, 0.0]):
        assert "origin" in _scan(np.ones(4), bad).problem()
