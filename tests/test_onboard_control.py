"""The safety supervisor's stops, one per reason, and the controllers."""

import math

import numpy as np
import pytest

from services.onboard.control import (POLICY_PATH, LaserGeometry, PursuitController, SafetySupervisor,
                                      SupervisorConfig, draw_discs, make_controller)

CLEAR = np.full(512, 6.0, np.float32)


def check(sup, now=10.0, **over):
    kw = dict(task_active=True, scan=CLEAR, scan_stamp=now, odom_stamp=now, has_constraints=False,
              constraints_stamp=None)
    kw.update(over)
    return sup.check(now, **kw)


def test_supervisor_lets_a_healthy_robot_drive():
    v = check(SafetySupervisor())
    assert v.ok and SafetySupervisor.apply(v, 0.5, 0.3) == (0.5, 0.3)


@pytest.mark.parametrize("over, reason, turn", [
    (dict(task_active=False), "no active task", False),
    (dict(scan_stamp=9.0), "scan stale", False),
    (dict(scan=None, scan_stamp=None), "no scan yet", False),
    (dict(odom_stamp=9.0), "odometry stale", False),
    (dict(odom_stamp=None), "no odometry yet", False),
    (dict(pose_lost="localizer lost"), "localizer lost", False),
    (dict(has_constraints=True, constraints_stamp=None), "constraints stale: turning in place only", True),
    (dict(has_constraints=True, constraints_stamp=2.0), "constraints stale: turning in place only", True),
])
def test_supervisor_stops(over, reason, turn):
    v = check(SafetySupervisor(), **over)
    assert v.scale == 0.0 and v.reason == reason and v.allow_turn == turn
    assert SafetySupervisor.apply(v, 0.5, 0.3) == (0.0, 0.3 if turn else 0.0)


def test_supervisor_looks_ahead_on_a_grid_that_runs_past_pi():
    """A laser seeing all round, turned round on its mount, reads from the centre on beams 0..2 pi:
    an obstacle 18 deg to the right (at 342 deg) is in front."""
    inc = 2 * math.pi / 720
    scan = np.full(720, 6.0, np.float32)
    scan[round(math.radians(342) / inc)] = 0.2
    assert check(SafetySupervisor(laser=LaserGeometry(0.0, inc, 6.0)), scan=scan).reason == "obstacle in front"


def test_supervisor_slows_first_when_constraints_go_stale():
    sup = SafetySupervisor(SupervisorConfig(constraints_slow_after=3.0, constraints_stop_after=6.0,
                                            slow_factor=0.4))
    assert check(sup, has_constraints=True, constraints_stamp=8.0).ok  # 2 s old: fine
    v = check(sup, has_constraints=True, constraints_stamp=6.0)  # 4 s old
    assert v.reason == "constraints stale: slowing" and SafetySupervisor.apply(v, 0.5, 0.1) == (0.2, 0.1)
    assert check(sup, has_constraints=False, constraints_stamp=None).ok  # no constraints: no need


def test_supervisor_stops_for_an_obstacle_in_front_only():
    scan = CLEAR.copy()
    scan[256] = 0.2  # straight ahead
    v = check(SafetySupervisor(), scan=scan)
    assert v.reason == "obstacle in front" and SafetySupervisor.apply(v, 0.5, 0.4) == (0.0, 0.4)
    side = CLEAR.copy()
    side[0] = 0.2  # to the right (-90°): no reason to stop
    assert check(SafetySupervisor(), scan=side).ok


def test_pursuit_turns_towards_the_goal_and_slows_for_obstacles():
    c = PursuitController()
    scans = np.stack([CLEAR] * 3)
    v, w = c.command(scans, (2.0, 0.0), (0.0, 0.0))
    assert v == pytest.approx(c.config.v_max) and w == 0.0
    v, w = c.command(scans, (0.0, 1.0), (0.0, 0.0))  # goal to the left: turn in place
    assert v == 0.0 and w > 0
    v, w = c.command(scans, (0.0, -1.0), (0.0, 0.0))
    assert v == 0.0 and w < 0
    blocked = scans.copy()
    blocked[-1, 250:262] = 0.4  # something 0.4 m ahead
    v, _ = c.command(blocked, (2.0, 0.0), (0.3, 0.0))
    assert v < 0.1


@pytest.mark.parametrize("shield", [False, True])
def test_pursuit_behind_its_shield_gives_way_to_a_person_crossing_ahead(shield):
    """A person walks at 1 m/s across the robot's path 1 m ahead, to be there when the robot is: the
    corridor ahead is clear until they are in it, so bare pursuit drives on at full speed; the
    shield sees them coming."""
    from services.sim.laser import Laser, LaserConfig

    laser = Laser(LaserConfig())
    geometry = LaserGeometry(laser.config.angle_min, laser.config.angle_increment, laser.config.range_max)
    c = PursuitController(shield=shield)
    robot, velocity, scans = (0.0, 0.0, 0.0), (0.5, 0.0), []
    for k in range(6):
        person = np.array([[1.0, -2.5 + 0.1 * k, 0.25]])  # from the right: on the path in 2 s, as the robot
        scans = (scans + [laser.scan(robot, np.zeros((0, 4)), person)])[-3:]
        c.observe_scan(scans[-1], geometry, robot, 0.1)
        v, w = c.command(np.stack([scans[0]] * (3 - len(scans)) + scans), (3.0, 0.0), velocity)
    if shield:
        assert c.shield.decision[0] in (2, 3) and (v < 0.3 or abs(w) > 0.3)
    else:
        # it tracks the person (the navigator's laser zones) and lets every action stand
        assert len(c.shield.settled()[0]) == 1 and v == pytest.approx(c.config.v_max) and w == 0.0


@pytest.mark.parametrize("coming", [False, True])
def test_a_robot_that_holds_still_steps_aside_for_someone_walking_into_it(coming):
    """`hold` (waiting for a gap by the goal) is standing still behind the shield: a person walking
    at the robot at 1 m/s from 2 m ahead would meet it within the shield's look-ahead, so it moves."""
    from services.sim.laser import Laser, LaserConfig

    laser = Laser(LaserConfig())
    geometry = LaserGeometry(laser.config.angle_min, laser.config.angle_increment, laser.config.range_max)
    c = PursuitController()
    robot, actions = (0.0, 0.0, 0.0), []
    for k in range(6):
        person = np.array([[2.1 - (0.1 * k if coming else 0.0), 0.0, 0.25]])
        c.observe_scan(laser.scan(robot, np.zeros((0, 4)), person), geometry, robot, 0.1)
        actions.append(c.hold((0.0, 0.0)))
    assert any(a != (0.0, 0.0) for a in actions) == coming, actions


def test_make_controller():
    assert isinstance(make_controller("pursuit"), PursuitController)
    with pytest.raises(ValueError):
        make_controller("teleop")


@pytest.mark.skipif(not POLICY_PATH.exists(), reason="models/policy/policy.npz not trained yet")
def test_policy_controller_gives_bounded_commands():
    c = make_controller("policy")
    v, w = c.command(np.stack([CLEAR] * 3), (2.0, 0.5), (0.0, 0.0))
    assert math.isfinite(v) and math.isfinite(w)


@pytest.mark.skipif(not POLICY_PATH.exists(), reason="models/policy/policy.npz not trained yet")
def test_policy_controller_reads_only_the_laser_it_was_trained_with():
    c = make_controller("policy")
    a = c.policy.layout.beam_angles()
    assert c.scan_problem(LaserGeometry(a[0], a[1] - a[0]), len(a)) is None
    problem = c.scan_problem(LaserGeometry(a[0] / 2, (a[1] - a[0]) / 2), len(a))  # half the field of view
    assert problem and problem.startswith(f"the policy expects {len(a)} beams over")
    # a laser that reaches 4 m reports its misses at 4 m: the policy would see walls all round
    problem = c.scan_problem(LaserGeometry(a[0], a[1] - a[0], range_max=4.0), len(a))
    assert problem == "the policy expects a laser that reaches 6 m, this one reaches 4 m"
    assert c.scan_problem(LaserGeometry(a[0], a[1] - a[0], range_max=8.0), len(a)) is None  # clipped to 6 m


def test_constraint_discs_drawn_into_the_scan():
    laser = LaserGeometry()  # 512 beams over 180 deg, beam 255/256 straight ahead
    ranges = np.full(512, 6.0, np.float32)
    pose = (1.0, 2.0, math.pi / 2)  # facing +y
    out = draw_discs(ranges, pose, laser, [(1.0, 4.0, 0.5)])  # a zone 2 m ahead, a = 0.5
    ahead = np.argmin(np.abs(laser.angles(512)))
    assert out[ahead] == pytest.approx(1.5, abs=0.01)
    assert out[0] == 6.0 and out[-1] == 6.0  # the beams to the sides miss it
    # half-width seen from 2 m: asin(0.5 / 2) either side of straight ahead
    hit = np.nonzero(out < 6.0)[0]
    assert laser.angles(512)[hit].max() == pytest.approx(math.asin(0.25), abs=laser.angle_increment)
    assert np.array_equal(draw_discs(ranges, pose, laser, [(1.0, 2.3, 0.5)]), ranges)  # the robot is inside it
    assert np.array_equal(draw_discs(ranges, pose, laser, [(1.0, 0.0, 0.5)]), ranges)  # behind the robot
    near = ranges.copy()
    near[ahead] = 0.7  # a real return nearer than the zone stays
    assert draw_discs(near, pose, laser, [(1.0, 4.0, 0.5)])[ahead] == pytest.approx(0.7)
    # with a standoff the zone's edge keeps that far from the robot, and a zone centred nearer goes
    assert draw_discs(ranges, pose, laser, [(1.0, 4.0, 0.5)], standoff=1.0)[ahead] == pytest.approx(1.5, abs=0.01)
    assert draw_discs(ranges, pose, laser, [(1.0, 4.0, 0.5)], standoff=1.8)[ahead] == pytest.approx(1.8, abs=0.01)
    assert np.array_equal(draw_discs(ranges, pose, laser, [(1.0, 4.0, 0.5)], standoff=2.1), ranges)
    broken = ranges.copy()
    broken[ahead] = np.nan  # a beam that read nothing usable still shows the zone
    assert draw_discs(broken, pose, laser, [(1.0, 4.0, 0.5)])[ahead] == pytest.approx(1.5, abs=0.01)
