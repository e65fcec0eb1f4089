"""core.step driving the simulator, and the task life cycle (idle, arrived, blocked, failed)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from services.onboard import core
from services.sim.simulation import SimConfig, Simulation
from shared import messages as m
from shared.world import load_world


@pytest.fixture(scope="module")
def campus():
    return load_world("campus")


def task(goal, constraints=(), active=True, revision=1):
    return m.Task(task_id="t1", revision=revision, goal_place="place", goal_xy=list(goal),
                  constraints=list(constraints), active=active, stamp=0.0)


def sensor_inputs(sim, t):
    x, y, yaw = sim.robot_pose
    v, w = sim.robot_velocity
    return core.Inputs(now=t, scan=sim.laser_scan(stamp=t), odom=m.Odometry(x=x, y=y, yaw=yaw, v=v, w=w, stamp=t))


def drive(world, goal, steps, config=None, seed=0):
    """Run core.step at 10 Hz against the simulator (dt 0.05, two sim steps a cycle)."""
    sim = Simulation(world, seed, SimConfig(camera_enabled=False))
    st = core.make_state(world.static_occupancy, config)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(goal)))
    statuses, locals_ = [], []
    for _ in range(steps):
        t = sim.time
        st, _ = core.step(st, sensor_inputs(sim, t))
        st, out = core.step(st, core.Inputs(now=t, tick=True))
        statuses += [out.status] if out.status else []
        locals_ += [out.local_path] if out.local_path else []
        if st.mode in (m.State.ARRIVED, m.State.FAILED, m.State.BLOCKED):
            break
        sim.step(out.cmd.v, out.cmd.w)
        sim.step(out.cmd.v, out.cmd.w)
    return sim, st, statuses, locals_


def test_core_drives_the_simulator_to_a_nearby_place(campus):
    goal = campus.semantic["fountain"].xy
    sim, st, statuses, _ = drive(campus, goal, steps=400)
    assert st.mode == m.State.ARRIVED, statuses[-1]
    assert statuses[-1].state == m.State.ARRIVED and statuses[-1].task_id == "t1"
    assert math.dist(sim.robot_pose[:2], goal) <= 0.3 + 0.05
    assert sim.collisions == 0


def test_policy_controller_drops_scans_from_another_laser(campus):
    from services.onboard.control import POLICY_PATH

    if not POLICY_PATH.exists():
        pytest.skip("models/policy/policy.npz not trained yet")
    # a simulator with a 90 deg laser, the policy trained on another: the robot must not move
    from services.sim.laser import LaserConfig

    sim = Simulation(campus, 0, SimConfig(camera_enabled=False, laser=LaserConfig(fov=math.pi / 2)))
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="policy"))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["fountain"].xy)))
    for k in range(20):
        t = 0.1 * k
        st, out = core.step(st, sensor_inputs(sim, t))
        assert out.rejected and out.rejected[0] == "scan: its laser looks along 50% of the 512 beams the policy reads, -90 to 90 deg"
        st, out = core.step(st, core.Inputs(now=t, tick=True))
        assert (out.cmd.v, out.cmd.w) == (0.0, 0.0), st.reason
    assert not st.scans  # nothing the policy would misread reached it


@pytest.mark.parametrize("controller", ["policy", "pursuit"])
@pytest.mark.parametrize("zone", [False, True], ids=["", "in-a-zone"])
def test_the_controller_feeds_its_shield_every_scan_with_the_odometry_pose(campus, controller, zone):
    """The shield gets each scan as the laser took it: the zone drawn round a person for the policy
    would hide the person from it."""
    from services.onboard.control import POLICY_PATH
    from services.sim.laser import Laser, LaserConfig

    if controller == "policy" and not POLICY_PATH.exists():
        pytest.skip("models/policy/policy.npz not trained yet")
    laser = Laser(LaserConfig())
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller=controller))
    if zone:
        person = m.Constraint(id=0, phrase="keep away from people", object="people", label="person", radius=0.8)
        st, _ = core.step(st, core.Inputs(now=0.0, task=task((20.0, 25.0), [person])))
    robot = (20.0, 18.0, math.pi / 2)  # facing +y; a person walks across 3 m ahead at 1 m/s
    for k in range(12):
        t = 0.1 * k
        person = np.array([[18.5 + 1.0 * t, 21.0, 0.25]])
        scan = m.LaserScan(angle_min=laser.config.angle_min, angle_increment=laser.config.angle_increment,
                           range_max=6.0, ranges=laser.scan(robot, np.zeros((0, 4)), person), stamp=t)
        grounded = m.GroundedObjects(task_id="t1", frame_stamp=t, objects=[m.GroundedObject(
            constraint_id=0, label="person", x=18.5 + t, y=21.0, vx=1.0, radius=0.8, confidence=0.9, track_id=1)])
        st, out = core.step(st, core.Inputs(now=t, scan=scan, odom=m.Odometry(*robot, v=0.0, w=0.0, stamp=t),
                                            constraints=grounded if zone else None))
        assert not out.rejected
    if zone and controller == "policy":
        assert st.scans[-1].min() < 2.5  # the policy sees the zone, 2.2 m ahead, and its shield the person:
    tracks = st.controller.shield.tracks[0]
    k = np.argmin(np.hypot(*(tracks.pos - (18.5 + 1.1, 21.0)).T))
    assert np.hypot(*(tracks.pos[k] - (18.5 + 1.1, 21.0))) < 0.15  # in the odometry (here: map) frame
    assert np.hypot(*(tracks.vel[k] - (1.0, 0.0))) < 0.25


def test_a_laser_off_the_centre_is_read_where_it_sees(campus):
    """A laser 15 cm ahead and 5 cm to the left sees a wall 1.5 m ahead of the robot's centre: the
    navigator's scans (the policy's stack, the costmap's, the supervisor's) put it 1.5 m ahead, where
    read from the centre they would put it 15 cm further."""
    from services.sim.laser import Laser, LaserConfig

    mount = (0.15, 0.05, 0.0)
    robot, wall = (20.0, 18.0, 0.0), np.array([[21.5, 15.0, 21.5, 21.0]])
    ranges = Laser(LaserConfig(mount=mount)).scan(robot, wall, np.zeros((0, 3)))
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="pursuit"))
    st, _ = core.step(st, core.Inputs(now=0.0, odom=m.Odometry(*robot, stamp=0.0)))
    st, out = core.step(st, core.Inputs(now=0.0, scan=m.LaserScan(angle_min=-math.pi / 2, angle_increment=math.pi / 511,
                                                                  range_max=6.0, ranges=ranges, origin=list(mount),
                                                                  stamp=0.0)))
    assert not out.rejected
    seen = st.last_scan
    a = seen.angle_min + seen.angle_increment * np.arange(len(seen.ranges))
    ahead = np.abs(a) < 0.6
    assert seen.origin == [0.0, 0.0, 0.0] and np.array_equal(st.scans[-1], seen.ranges, equal_nan=True)
    assert np.allclose(seen.ranges[ahead] * np.cos(a[ahead]), 1.5, atol=0.01)
    assert np.median(ranges[ahead] * np.cos(a[ahead])) == pytest.approx(1.35, abs=0.01)  # as the laser reads it


@pytest.mark.parametrize("fov, beams, mount, walker", [
    (360, 720, (-0.05, 0.0, math.pi), (18.5, 16.0)),  # 2 m behind the robot
    (270, 1081, (0.1, 0.0, 0.0), (18.0, 17.5)),  # 0.5 m behind its line, to the left: at 105-120 deg
], ids=["360", "270"])
def test_the_policy_reads_a_wide_lidar_onto_its_beams_and_its_shield_sees_beyond_them(campus, fov, beams, mount, walker):
    """One lidar wider than the policy's 180 degrees, and no rear laser: the policy reads it on its
    own 512 beams over the front, and the shield sees what it sees beyond them: a person walking by
    behind the robot (360), or behind its line to the side (270), is tracked at their speed."""
    from services.onboard.control import POLICY_PATH
    from services.sim.laser import Laser, LaserConfig

    if not POLICY_PATH.exists():
        pytest.skip("models/policy/policy.npz not trained yet")
    config = LaserConfig(beams=beams, fov=math.radians(fov), mount=mount)
    lidar = Laser(config)
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="policy"))
    robot = (20.0, 18.0, math.pi / 2)  # facing +y; the person walks at 1 m/s along +x
    for k in range(12):
        t = 0.1 * k
        person = np.array([[walker[0] + 1.0 * t, walker[1], 0.25]])
        st, _ = core.step(st, core.Inputs(now=t, odom=m.Odometry(*robot, v=0.0, w=0.0, stamp=t)))
        st, out = core.step(st, core.Inputs(now=t, scan=m.LaserScan(
            angle_min=config.angle_min, angle_increment=config.angle_increment, range_max=6.0, stamp=t,
            ranges=lidar.scan(robot, np.zeros((0, 4)), person), origin=list(config.mount))))
        assert not out.rejected, out.rejected
        assert len(st.scans[-1]) == 512 and st.controller.shield.all_round
    tracks = st.controller.shield.tracks[0]
    now = (walker[0] + 1.1, walker[1])
    k = np.argmin(np.hypot(*(tracks.pos - now).T))
    assert np.hypot(*(tracks.pos[k] - now)) < 0.3 and np.hypot(*(tracks.vel[k] - (1.0, 0.0))) < 0.3


def test_a_rear_lidar_of_its_own_geometry_is_read_onto_the_beams_behind_the_policys(campus):
    """A rear lidar of 270 degrees and 1081 beams at the back, turned round, beside the policy's front
    laser: it is read onto the 510 beams that go on round the back, and the shield sees all round."""
    from services.onboard.control import POLICY_PATH
    from services.sim.laser import Laser, LaserConfig

    if not POLICY_PATH.exists():
        pytest.skip("models/policy/policy.npz not trained yet")
    front, back = LaserConfig(), LaserConfig(beams=1081, fov=math.radians(270), mount=(-0.15, 0.0, math.pi))
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="policy"))
    robot, walls = (20.0, 18.0, 0.0), np.array([[17.0, 15.0, 17.0, 21.0], [23.0, 15.0, 23.0, 21.0]])
    for k in range(3):
        t = 0.1 * k
        st, _ = core.step(st, core.Inputs(now=t, odom=m.Odometry(*robot, stamp=t)))
        for c, name in ((front, "scan"), (back, "rear_scan")):
            scan = m.LaserScan(angle_min=c.angle_min, angle_increment=c.angle_increment, range_max=6.0, stamp=t,
                               ranges=Laser(c).scan(robot, walls, np.zeros((0, 3))), origin=list(c.mount))
            st, out = core.step(st, core.Inputs(now=t, **{name: scan}))
            assert not out.rejected, out.rejected
    assert len(st.rear_scan.ranges) == 510 and st.controller.shield.all_round and st.observed_stamp == 0.2
    behind = st.rear_scan.angle_min + st.rear_scan.angle_increment * np.arange(510)
    assert st.rear_scan.ranges[np.argmin(np.abs(behind - math.pi))] == pytest.approx(3.0, abs=0.01)  # the wall behind


@pytest.mark.parametrize("controller", ["policy", "pursuit"])
def test_the_controller_pairs_a_rear_laser_with_the_front_one_and_sees_all_round(campus, controller):
    from services.onboard.control import POLICY_PATH
    from services.sim.laser import Laser, LaserConfig, rear_half

    if controller == "policy" and not POLICY_PATH.exists():
        pytest.skip("models/policy/policy.npz not trained yet")
    front, back = Laser(LaserConfig()), Laser(rear_half(LaserConfig()))
    rear_min = front.config.angle_max + front.config.angle_increment  # its beams, in the robot's frame
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller=controller))
    gap = m.LaserScan(angle_min=rear_min + 0.1, angle_increment=front.config.angle_increment, range_max=6.0,
                      ranges=np.full(510, 6.0, np.float32), stamp=0.0)
    st, out = core.step(st, core.Inputs(now=0.0, rear_scan=gap))  # before any front scan: nothing to check it by
    assert not out.rejected and st.controller.shield is None
    robot = (20.0, 18.0, math.pi / 2)  # facing +y; a person walks 2 m behind it at 1 m/s
    for k in range(12):
        t = 0.1 * k
        person = np.array([[18.5 + 1.0 * t, 16.0, 0.25]])
        scans = {"scan": m.LaserScan(angle_min=front.config.angle_min, angle_increment=front.config.angle_increment,
                                     range_max=6.0, ranges=front.scan(robot, np.zeros((0, 4)), person), stamp=t),
                 "rear_scan": m.LaserScan(angle_min=rear_min, angle_increment=front.config.angle_increment,
                                          range_max=6.0, stamp=t, ranges=back.scan(robot, np.zeros((0, 4)), person))}
        st, _ = core.step(st, core.Inputs(now=t, odom=m.Odometry(*robot, v=0.0, w=0.0, stamp=t)))
        for name in (("scan", "rear_scan") if k % 2 else ("rear_scan", "scan")):  # either may come first
            st, out = core.step(st, core.Inputs(now=t, **{name: scans[name]}))
            assert not out.rejected
        assert st.controller.shield.all_round and st.observed_stamp == t  # each pair observed once
    tracks = st.controller.shield.tracks[0]
    k = np.argmin(np.hypot(*(tracks.pos - (18.5 + 1.1, 16.0)).T))
    assert np.hypot(*(tracks.vel[k] - (1.0, 0.0))) < 0.25

    # a rear laser that leaves a gap: the policy's navigator reads it onto the beams behind its own,
    # the gap out of view; the pursuit's drops it with a reason. When the rear laser has been silent
    # for REAR_SCAN_TIMEOUT, the shield goes back to the front laser alone
    gap = m.LaserScan(angle_min=rear_min + 0.1, angle_increment=front.config.angle_increment, range_max=6.0,
                      ranges=np.full(510, 6.0, np.float32), stamp=1.2)
    st, out = core.step(st, core.Inputs(now=1.2, rear_scan=gap))
    if controller == "policy":
        assert not out.rejected and 0 < st.rear_blind.sum() <= round(0.1 / front.config.angle_increment) + 1
        assert st.rear_blind[:5].all() and not st.rear_blind[-5:].any()
    else:
        assert out.rejected and out.rejected[0].startswith("scan/rear: its 510 beams")
    last = 1.2 if controller == "policy" else 1.1
    for t, all_round in ((1.3, True), (last + core.REAR_SCAN_TIMEOUT + 0.05, False)):
        st, out = core.step(st, core.Inputs(now=t, scan=m.LaserScan(
            angle_min=front.config.angle_min, angle_increment=front.config.angle_increment, range_max=6.0,
            ranges=np.full(512, 6.0, np.float32), stamp=t)))
        assert not out.rejected and st.controller.shield.all_round == all_round  # 1.3: waits for its rear scan

    # a rear scan stamped far in the future counts as now: it does not hold the front scans back for ever
    t0 = 2.0
    future = m.LaserScan(angle_min=rear_min, angle_increment=front.config.angle_increment, range_max=6.0,
                         ranges=np.full(510, 6.0, np.float32), stamp=1e9)
    st, out = core.step(st, core.Inputs(now=t0, rear_scan=future))
    assert not out.rejected and st.rear_scan.stamp == t0
    t = t0 + core.REAR_SCAN_TIMEOUT + 0.05
    st, _ = core.step(st, core.Inputs(now=t, scan=m.LaserScan(
        angle_min=front.config.angle_min, angle_increment=front.config.angle_increment, range_max=6.0,
        ranges=np.full(512, 6.0, np.float32), stamp=t)))
    assert st.observed_stamp == t and not st.controller.shield.all_round


def watch(st, robot, people_at, grounded_at, seconds, t0=0.0, odometry=lambda t: None):
    """Feed the navigator `seconds` of scans at 10 Hz from a robot standing at `robot` (front laser
    only), with the circles (x, y, r) people_at(t) gives, and perception's word grounded_at(t): the
    person objects (x, y) it saw in that frame (none: it saw nobody). odometry(t): the pose and frame
    the odometry reports instead of the true pose in the map frame."""
    from services.sim.laser import Laser, LaserConfig

    laser = Laser(LaserConfig())
    out = None
    for k in range(int(round(seconds * 10))):
        t = t0 + 0.1 * k
        scan = m.LaserScan(angle_min=laser.config.angle_min, angle_increment=laser.config.angle_increment,
                           range_max=6.0, ranges=laser.scan(robot, np.zeros((0, 4)), np.array(people_at(t))),
                           stamp=t)
        objects = [m.GroundedObject(constraint_id=0, label="person", x=x, y=y, radius=0.8, confidence=0.9,
                                    track_id=j) for j, (x, y) in enumerate(grounded_at(t))]
        x, y, yaw, frame = odometry(t) or (*robot, "map")
        st, out = core.step(st, core.Inputs(now=t, scan=scan, odom=m.Odometry(x, y, yaw, v=0.0, w=0.0, frame=frame,
                                                                               stamp=t),
                                            constraints=m.GroundedObjects(task_id="t1", frame_stamp=t,
                                                                          objects=objects)))
        assert not out.rejected
        st, out = core.step(st, core.Inputs(now=t, tick=True))
    return st, out


@pytest.mark.parametrize("laser_zones", [True, False])
def test_a_person_the_camera_saw_keeps_a_zone_once_out_of_its_view(campus, laser_zones):
    """Perception grounds a person standing to the robot's left for half a second (the robot looked
    their way); then it sees nobody. The laser's track, named by that grounding, keeps the zone long
    after the camera's would be forgotten (3 s), and moves it with them. A second person the camera
    never saw gets none, and neither does the fire hydrant on the map that a misplaced grounding lay
    near."""
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="pursuit", laser_zones=laser_zones))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((23.8, 20.0), [PERSON])))
    robot = (23.8, 22.3, math.pi / 2)  # facing +y: the hydrant 2 m ahead, at (23.8, 24.3)

    def people(t):  # the one named steps away after 4 s, slowly: 0.5 m, a walk, only by 6.5 s
        named = (22.3 - 0.2 * max(t - 4.0, 0.0), 23.0, 0.22)
        return [named, (25.3, 22.8, 0.22), (23.8, 24.3, 0.15)]

    def camera(t):
        return [(22.3, 23.0), (23.8, 24.0)] if t < 0.5 else []

    st, out = watch(st, robot, people, camera, seconds=7.0)
    zones = st.costmap.layer("constraints").active()
    if not laser_zones:
        assert zones == [] and st.laser_discs == []
        return
    assert len(zones) == 1, zones
    (x, y, a), (d,) = zones[0], st.laser_discs
    assert math.dist((x, y), (22.3 - 0.2 * 2.9, 23.0)) < 0.2 and a == 0.8
    assert d.label == "person" and d.key[0] == 0 and str(d.key[1]).startswith("laser/")
    # a new task forgets every name: the camera has not grounded anyone for it (watch's frames are
    # for t1), and only the one who has walked is named again
    st, _ = core.step(st, core.Inputs(now=7.0, task=m.Task(task_id="t2", revision=1, goal_place="p",
                                                            goal_xy=[23.8, 20.0], constraints=[PERSON])))
    assert st.constraint_of_track == {} and st.laser_discs == []
    st, _ = watch(st, robot, people, lambda t: [], seconds=0.5, t0=7.1)
    (d,) = st.laser_discs
    assert math.dist((d.x, d.y), people(7.5)[0][:2]) < 0.3


def test_a_grounding_next_to_a_mapped_post_names_no_track(campus):
    """The laser's only track is the fire hydrant on the static map; a person grounded 0.3 m from it
    (perception placed someone badly) makes no laser zone round the hydrant."""
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="pursuit"))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((23.8, 20.0), [PERSON])))
    st, _ = watch(st, (23.8, 22.3, math.pi / 2), lambda t: [(23.8, 24.3, 0.15)], lambda t: [(23.8, 24.0)],
                  seconds=1.0)
    assert st.laser_discs == [] and st.constraint_of_track == {}
    assert len(st.controller.shield.settled()[0]) == 1  # the laser does track it


@pytest.mark.parametrize("what", ["a person walks past it", "the pose is corrected", "localisation comes up"])
def test_a_bin_off_the_map_never_walks_into_a_zone(campus, what):
    """An unmapped bin under "keep away from people", which the camera never grounds. Its track must
    not read as a walker when a person passing in front hides part of it, when localisation moves
    the pose by 0.25 m, or when the odometry goes from the odometry frame to the map frame."""
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="pursuit"))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((23.8, 20.0), [PERSON])))
    robot, bin_ = (23.8, 22.3, math.pi / 2), (23.8, 24.8, 0.2)
    passer = what == "a person walks past it"

    def people(t):  # walking +x between the bin and the robot, 0.5 m in front of the bin
        return [bin_] + ([(bin_[0] - 3.0 + 1.0 * t, bin_[1] - 0.5, 0.22)] if passer else [])

    def odometry(t):
        if what == "the pose is corrected":
            return (robot[0] + (0.25 if t < 2.0 else 0.0), robot[1], robot[2], "map")
        if what == "localisation comes up":
            return (robot[0] - 0.25, robot[1], robot[2], "odom") if t < 3.0 else (*robot, "map")
        return None

    st, _ = watch(st, robot, people, lambda t: [], seconds=8.0, odometry=odometry)
    ids, pos, _, walked = st.controller.shield.settled()
    on_bin = np.hypot(*(pos - bin_[:2]).T) < 0.3
    assert on_bin.any() and not walked[on_bin].any()  # the laser tracks it, and it has not walked
    assert not any(math.dist((d.x, d.y), bin_[:2]) < 0.5 for d in st.laser_discs)


def test_a_track_the_camera_sees_nobody_on_loses_its_name(campus):
    """Perception places a person standing beside an unmapped bin 0.3 m off, towards it, and the
    hand-off names the bin's track too. The person leaves; the camera, looking at the bin, sees
    nobody there: after `unname_after` frames the bin has no zone, and walking does not name it again."""
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="pursuit"))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((23.8, 20.0), [PERSON])))
    robot, bin_ = (23.8, 22.3, math.pi / 2), (23.8, 25.0, 0.2)  # the bin 2.7 m ahead, in the camera's view

    def person(t):  # 0.55 m right of the bin, leaves at 0.2 m/s from 2 s
        return bin_[0] + 0.55 + 0.2 * max(t - 2.0, 0.0), bin_[1]

    def camera(t):  # placed 0.3 m towards the bin at first, then where they are
        return [(person(t)[0] - (0.3 if t < 1.0 else 0.0), person(t)[1])]

    st, _ = watch(st, robot, lambda t: [bin_, (*person(t), 0.22)], camera, seconds=1.0)
    assert any(math.dist((d.x, d.y), bin_[:2]) < 0.3 for d in st.laser_discs)  # the grounding named the bin
    st, _ = watch(st, robot, lambda t: [bin_, (*person(t), 0.22)], camera, seconds=11.0, t0=1.0)
    assert [d for d in st.laser_discs if math.dist((d.x, d.y), bin_[:2]) < 0.3] == []
    assert any(math.dist((d.x, d.y), person(11.9)) < 0.3 for d in st.laser_discs)  # the person keeps theirs


def test_only_a_recent_camera_frame_names_tracks(campus):
    """A grounding perception sent 1 s before the scans it is matched with names no track: the track
    that is there now need not be who the camera saw."""
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="pursuit"))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((23.8, 20.0), [PERSON])))
    robot, stander = (23.8, 22.3, math.pi / 2), (22.3, 23.0, 0.22)
    st, _ = watch(st, robot, lambda t: [stander], lambda t: [], seconds=1.0)  # tracked, no grounding
    old = m.GroundedObject(constraint_id=0, label="person", x=stander[0], y=stander[1], radius=0.8, confidence=0.9,
                           track_id=7)
    st, _ = core.step(st, core.Inputs(now=1.0, constraints=m.GroundedObjects(task_id="t1", frame_stamp=0.0,
                                                                              objects=[old])))
    st, _ = core.step(st, core.Inputs(now=1.0, tick=True))
    assert st.constraint_of_track == {} and st.laser_discs == []


@pytest.mark.parametrize("label", ["person", "chair"])
def test_someone_walking_past_the_robot_has_a_zone_under_keep_away_from_people(campus, label):
    """A person walks past the robot's right side, where the camera does not look; another stands
    still on its left. Under "keep away from people" the laser's walker gets a zone, which moves with
    them; the one standing does not (the laser cannot tell a person standing from a post). Under a
    chair constraint a walker is no chair."""
    constraint = m.Constraint(id=0, phrase=f"avoid the {label}s", object=f"{label}s", label=label, radius=0.8)
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="pursuit"))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((23.8, 20.0), [constraint])))
    robot = (23.8, 22.3, math.pi / 2)
    st, out = watch(st, robot, lambda t: [(25.3, 21.8 + 1.0 * t, 0.22), (22.2, 22.6, 0.22)], lambda t: [],
                    seconds=2.0)
    zones = st.costmap.layer("constraints").active()
    if label == "chair":
        assert zones == []
        return
    assert len(zones) == 1, zones
    x, y, a = zones[0]
    assert math.dist((x, y), (25.3, 21.8 + 1.9)) < 0.3 and a == 0.8
    assert st.laser_discs[0].vy > 0.7  # drawn ahead along their walk, as a camera zone is


def _scan(ranges, t):
    """A scan from the default 180 deg, 512-beam laser (the policy's)."""
    return m.LaserScan(angle_min=-math.pi / 2, angle_increment=math.pi / 511, range_max=6.0,
                       ranges=np.asarray(ranges, np.float32), stamp=t)


def test_a_scan_that_comes_with_odometry_is_placed_at_its_pose(campus):
    """core.step handles the odometry of an Inputs before its scan: the shield tracks, and zones are
    drawn, from the pose the scan was taken at, not the one before."""
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="pursuit"))
    st, _ = core.step(st, core.Inputs(now=0.0, odom=m.Odometry(x=20.0, y=18.0, yaw=0.0, stamp=0.0)))
    st, _ = core.step(st, core.Inputs(now=0.1, scan=_scan(np.full(512, 6.0), 0.1),
                                      odom=m.Odometry(x=20.1, y=18.0, yaw=0.2, stamp=0.1)))
    np.testing.assert_allclose(st.controller.shield.tracks[0].pose, (20.1, 18.0, 0.2))


def test_the_policy_stacks_frames_as_far_apart_as_in_training(campus):
    """A laser faster than the policy's 10 Hz renews the newest frame rather than pushing one more."""
    from services.onboard.control import POLICY_PATH

    if not POLICY_PATH.exists():
        pytest.skip("models/policy/policy.npz not trained yet")
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="policy"))
    assert st.scans.maxlen == st.controller.policy.layout.frames == 3
    for k in range(6):  # 20 Hz, each scan's ranges its number + 1 (an all-zero scan is none)
        t = 0.05 * k
        st, _ = core.step(st, core.Inputs(now=t, scan=_scan(np.full(512, float(k + 1)), t)))
    assert [f[0] for f in st.scans] == [2.0, 4.0, 6.0]  # taken at 0.05, 0.15 and 0.25 s


def test_no_task_means_no_motion(campus):
    st = core.make_state(campus.static_occupancy)
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st, _ = core.step(st, sensor_inputs(sim, 0.0))
    st, out = core.step(st, core.Inputs(now=0.0, tick=True))
    assert (out.cmd.v, out.cmd.w) == (0.0, 0.0) and st.mode == m.State.IDLE


def test_cancelled_task_stops_the_robot(campus):
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["cafe"].xy)))
    for k in range(10):
        st, _ = core.step(st, sensor_inputs(sim, k * 0.1))
        st, out = core.step(st, core.Inputs(now=k * 0.1, tick=True))
        sim.step(out.cmd.v, out.cmd.w)
        sim.step(out.cmd.v, out.cmd.w)
    assert out.cmd.v > 0 or abs(out.cmd.w) > 0
    st, out = core.step(st, core.Inputs(now=1.0, task=task((0, 0), active=False, revision=2)))
    assert out.status.state == m.State.IDLE and out.status.reason == "task cancelled"
    st, _ = core.step(st, sensor_inputs(sim, 1.05))
    st, out = core.step(st, core.Inputs(now=1.05, tick=True))
    assert (out.cmd.v, out.cmd.w) == (0.0, 0.0)


def test_stale_scan_stops_the_robot(campus):
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["cafe"].xy)))
    st, _ = core.step(st, sensor_inputs(sim, 0.0))
    st, out = core.step(st, core.Inputs(now=2.0, tick=True))  # nothing new for 2 s
    assert (out.cmd.v, out.cmd.w) == (0.0, 0.0) and st.reason == "scan stale"


def test_the_robot_holds_while_the_localizer_says_it_is_lost(campus):
    """Its pose is fresh but the localizer says it is wrong: no motion, not even a turn, and the
    status says why; the localizer tracking again lets it drive on. A state it cannot read is
    dropped and counted, and changes nothing."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["cafe"].xy)))

    def tick(k, localization=None):
        state, _ = core.step(st, replace(sensor_inputs(sim, k * 0.1), localization=localization))
        return core.step(state, core.Inputs(now=k * 0.1, tick=True))

    lost = m.Localization(map_to_odom=[0.0, 0.0, 0.0], spread=0.05, see_through=0.46, state="lost")
    for k in range(5):
        st, out = tick(k, lost if k == 0 else None)
        assert (out.cmd.v, out.cmd.w) == (0.0, 0.0)
    assert "localizer lost (particles within 0.05 m, 46% of readings through walls)" in st.reason
    confused = m.Localization(map_to_odom=[0.0, 0.0, 0.0], spread=0.05, state="confused")
    st, bad = core.step(st, core.Inputs(now=0.5, localization=confused))
    assert "neither 'tracking' nor 'lost'" in bad.rejected[0]
    st, out = tick(5)
    assert (out.cmd.v, out.cmd.w) == (0.0, 0.0) and st.pose_lost  # still held
    moved = False
    for k in range(6, 16):
        st, out = tick(k, m.Localization(map_to_odom=[0.0, 0.0, 0.0], spread=0.05) if k == 6 else None)
        moved |= out.cmd.v > 0 or abs(out.cmd.w) > 0
        sim.step(out.cmd.v, out.cmd.w)
        sim.step(out.cmd.v, out.cmd.w)
    assert moved and not st.pose_lost


def test_a_lost_the_localizer_stopped_saying_holds_nothing(campus):
    """It says "lost" at every scan: one it has not said for a second (it stopped, or a driver that
    gives the map pose took over) does not hold the robot for ever."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["cafe"].xy)))
    lost = m.Localization(map_to_odom=[0.0, 0.0, 0.0], spread=0.05, see_through=0.46, state="lost")
    st, _ = core.step(st, core.Inputs(now=0.0, localization=lost))
    moved_at = None
    for k in range(25):
        st, _ = core.step(st, sensor_inputs(sim, k * 0.1))
        st, out = core.step(st, core.Inputs(now=k * 0.1, tick=True))
        if moved_at is None and (out.cmd.v > 0 or abs(out.cmd.w) > 0):
            moved_at = k * 0.1
        sim.step(out.cmd.v, out.cmd.w)
        sim.step(out.cmd.v, out.cmd.w)
    assert moved_at is not None and moved_at > core.LOCALIZATION_TIMEOUT


def test_goal_inside_an_obstacle_is_refused(campus):
    car = next(o for o in campus.objects if o.label == "car")
    sim, st, statuses, _ = drive(campus, car.pose[:2], steps=5)
    assert st.mode == m.State.FAILED and "inside an obstacle" in statuses[-1].reason


PERSON = m.Constraint(id=0, phrase="keep away from people", object="people", label="person")


def ticks(st, sim, k0: int, k1: int):
    """(state, outputs) of the control ticks k0 ... k1 - 1 at 10 Hz, each after a scan and odometry;
    the simulated robot does not move (there is no one to ground the constraints)."""
    for k in range(k0, k1):
        st, _ = core.step(st, sensor_inputs(sim, k * 0.1))
        st, out = core.step(st, core.Inputs(now=k * 0.1, tick=True))
        yield st, out


def test_missing_constraints_stop_then_block(campus):
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy, core.NavConfig(blocked_after=3.0))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["cafe"].xy, [PERSON])))
    reasons = []
    for st, out in ticks(st, sim, 0, 50):
        assert out.cmd.v == 0.0  # perception never answered: no driving blind
        reasons += [out.status.reason] if out.status else []
    assert "constraints stale: turning in place only" in reasons[0]
    assert st.mode == m.State.BLOCKED and "no progress" in st.reason


@pytest.mark.parametrize("unplaced", [0, 1])
def test_a_person_the_camera_sees_but_cannot_place_keeps_their_zone(campus, unplaced):
    """Frames that say "someone is there, with no depth to place them" are not "nobody there": the
    zone from the frame before stays (perception marks such frames `unplaced`; a review)."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["cafe"].xy, [PERSON])))
    near = m.GroundedObject(constraint_id=0, label="person", x=24.8, y=13.8, radius=0.8, confidence=0.9, track_id=1)
    for k, (st, out) in enumerate(ticks(st, sim, 0, 45)):
        frame = m.GroundedObjects(task_id="t1", frame_stamp=k * 0.1, objects=[near] if k == 0 else [],
                                  unplaced=0 if k == 0 else unplaced)
        st, _ = core.step(st, core.Inputs(now=k * 0.1, constraints=frame))
    zones = [d for d, _, _ in st.costmap.layer("constraints").live()]
    assert len(zones) == unplaced  # 4.4 s on: forgotten after 3 s of frames that saw no one


def test_a_task_failed_by_objects_perception_cannot_place_says_so(campus):
    """Perception talks all along, but every frame has someone it cannot place: the task fails, and
    the reason is not "no word from perception ... it is not running" (a review)."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy, core.NavConfig(perception_gone_after=8.0))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["cafe"].xy, [PERSON])))
    for k, (st, out) in enumerate(ticks(st, sim, 0, 100)):
        st, _ = core.step(st, core.Inputs(now=k * 0.1, constraints=m.GroundedObjects(
            task_id="t1", frame_stamp=k * 0.1, unplaced=1)))
    assert st.mode == m.State.FAILED and st.reason.startswith("perception has seen a constraint object it cannot place")


def test_perception_silent_for_long_fails_the_task_with_the_reason(campus):
    """Blocked, retry, navigating, blocked ... forever, with no final word for `snhi say` (an audit)."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy, core.NavConfig(perception_gone_after=8.0))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["cafe"].xy, [PERSON])))
    statuses = [out.status for st, out in ticks(st, sim, 0, 100) if out.status]
    assert statuses[-1].state == m.State.FAILED and statuses[-1].final
    assert statuses[-1].reason.startswith("no word from perception for 8 s")


def test_a_constraint_said_late_in_a_task_gives_perception_its_time(campus):
    """Perception's silence counted from the task's start: a follow-up constraint 30 s into a task
    failed it at once, "no word from perception" (a review)."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy, core.NavConfig(perception_gone_after=8.0))
    goal = campus.semantic["cafe"].xy
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(goal)))
    for st, _ in ticks(st, sim, 0, 100):  # 10 s with no constraint: nothing to hear from perception
        pass
    st, _ = core.step(st, core.Inputs(now=10.0, task=task(goal, [PERSON], revision=2)))
    for st, _ in ticks(st, sim, 100, 150):
        assert st.mode != m.State.FAILED, st.reason  # 5 s after the follow-up: still waiting on perception


@pytest.mark.parametrize("label", ["chair", "person"])
def test_local_plan_goes_around_a_constraint_disc(campus, label):
    """A standing chair's zone shapes both plans; a standing person's only the local one (they will
    move on: the route goes past, and the local plan keeps out of the zone)."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy)
    cons = m.Constraint(id=0, phrase=f"keep away from the {label}", object=label, label=label, radius=0.6)
    goal = (27.5, 13.8)  # straight ahead of the start: (24.0, 13.8), yaw 0
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(goal, [cons])))
    obj = m.GroundedObject(constraint_id=0, label=label, x=25.6, y=13.8, radius=0.6, confidence=0.9)
    st, _ = core.step(st, core.Inputs(now=0.0, constraints=m.GroundedObjects(task_id="t1", frame_stamp=0.0,
                                                                                  objects=[obj])))
    st, _ = core.step(st, sensor_inputs(sim, 0.0))
    st, out = core.step(st, core.Inputs(now=0.0, tick=True))
    assert out.global_path is not None and out.local_path is not None
    clear = lambda path: np.hypot(path[:, 0] - 25.6, path[:, 1] - 13.8).min() > 0.6  # noqa: E731
    assert clear(out.local_path.poses)
    assert clear(out.global_path.poses) == (label == "chair")
    # and the costmap has the disc as lethal
    rc = out.costmap.world_to_cell((25.6, 13.8))
    assert out.costmap.data[rc[0], rc[1]] == 254


def test_replans_when_a_constraint_blocks_the_path_or_the_robot_strays(campus):
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy, core.NavConfig(replan_interval=1.0))
    chairs = m.Constraint(id=0, phrase="avoid the chairs", object="chairs", label="chair", radius=0.6)
    goal = (30.0, 13.8)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(goal, [chairs])))
    st, _ = core.step(st, core.Inputs(now=0.0, constraints=m.GroundedObjects(task_id="t1", frame_stamp=0.0)))
    st, _ = core.step(st, sensor_inputs(sim, 0.0))
    st, out = core.step(st, core.Inputs(now=0.0, tick=True))
    first = out.global_path.poses
    assert np.abs(first[:, 1] - 13.8).max() < 0.3  # nothing in the way: straight
    # a chair is put on the route: the next cycle after the re-plan interval goes around
    obj = m.GroundedObject(constraint_id=0, label="chair", x=27.0, y=13.8, radius=0.6, confidence=0.9, track_id=1)
    st, _ = core.step(st, core.Inputs(now=1.5, constraints=m.GroundedObjects(task_id="t1", frame_stamp=1.5,
                                                                                  objects=[obj])))
    st, _ = core.step(st, sensor_inputs(sim, 1.5))
    st, out = core.step(st, core.Inputs(now=1.5, tick=True))
    assert out.global_path is not None and st.plans["blocked"] == 1
    assert np.hypot(out.global_path.poses[:, 0] - 27.0, out.global_path.poses[:, 1] - 13.8).min() > 0.6
    # the robot is carried 1.5 m off the path: re-planned from where it is
    sim.set_robot_pose((25.0, 12.0, 0.0))
    st, _ = core.step(st, core.Inputs(now=3.0, constraints=m.GroundedObjects(task_id="t1", frame_stamp=3.0,
                                                                                  objects=[obj])))
    st, _ = core.step(st, sensor_inputs(sim, 3.0))
    st, out = core.step(st, core.Inputs(now=3.0, tick=True))
    assert out.global_path is not None and st.plans["strayed"] == 1
    assert np.allclose(out.global_path.poses[0], (25.0, 12.0))


def test_a_person_standing_on_the_route_is_planned_round_only_once_the_robot_is_blocked(campus):
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy, core.NavConfig(replan_interval=1.0, blocked_after=3.0,
                                                                 blocked_retry=1.0))
    person = m.Constraint(id=0, phrase="avoid people", object="people", label="person", radius=0.6)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((30.0, 13.8), [person])))
    stander = m.GroundedObject(constraint_id=0, label="person", x=27.0, y=13.8, radius=0.6, confidence=0.9,
                               track_id=1)  # on the route, not moving
    through = lambda path: np.hypot(path[:, 0] - 27.0, path[:, 1] - 13.8).min() < 0.6  # noqa: E731
    st, out = _constraint_cycle(st, sim, 0.0, [stander])
    assert through(out.global_path.poses) and not through(out.local_path.poses)
    retried = None
    for k in range(1, 60):  # the odometry never changes: the robot waits at the zone's edge
        st, out = _constraint_cycle(st, sim, 0.1 * k, [stander])
        if out.global_path is not None and st.plans["retry"]:
            retried = out.global_path.poses
            break
    assert st.plans["blocked"] == 0  # the person never triggered a re-plan of their own
    assert retried is not None and not through(retried)  # blocked: the route now goes round them


def _constraint_cycle(st, sim, t, objects):
    st, _ = core.step(st, core.Inputs(now=t, constraints=m.GroundedObjects(task_id="t1", frame_stamp=t,
                                                                             objects=objects)))
    st, _ = core.step(st, sensor_inputs(sim, t))
    return core.step(st, core.Inputs(now=t, tick=True))


def test_the_policy_sees_zones_in_its_scans_but_none_at_its_body(campus):
    """The policy keeps out of zones it sees drawn into its scans; a zone edge at its body would
    stop it turning on the spot, so a zone is drawn no nearer than the controller's standoff."""
    from services.onboard.control import POLICY_PATH

    if not POLICY_PATH.exists():
        pytest.skip("models/policy/policy.npz not trained yet")
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))  # start (24.0, 13.8), yaw 0
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="policy"))
    standoff = st.controller.zone_standoff
    person = m.Constraint(id=0, phrase="keep away from people", object="people", label="person", radius=0.8)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((30.0, 13.8), [person])))
    d = 3.0 / math.sqrt(2)
    people = [m.GroundedObject(constraint_id=0, label="person", x=24.0 + x, y=13.8 + y, radius=0.8,
                               confidence=0.9, track_id=k) for k, (x, y) in enumerate([(1.1, 0.0), (d, d)])]
    for t in (0.0, 0.1):  # the first scan comes with the first odometry: zones are drawn from the next
        st, _ = _constraint_cycle(st, sim, t, people)
    seen, raw = st.scans[-1], sim.scan()
    lz = sim.laser
    angles = lz.angle_min + lz.angle_increment * np.arange(len(raw))
    ahead, left = np.argmin(np.abs(angles)), np.argmin(np.abs(angles - math.pi / 4))
    assert seen[ahead] == pytest.approx(min(raw[ahead], standoff), abs=0.02)  # its edge 0.3 m ahead: held off
    assert seen[left] == pytest.approx(min(raw[left], 3.0 - 0.8), abs=0.02)  # 3 m away: the whole zone


def test_walking_people_shape_the_local_plan_not_the_global_one(campus):
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy, core.NavConfig(replan_interval=1.0))
    person = m.Constraint(id=0, phrase="avoid people", object="people", label="person", radius=0.6)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((30.0, 13.8), [person])))
    st, out = _constraint_cycle(st, sim, 0.0, [])
    walker = m.GroundedObject(constraint_id=0, label="person", x=27.0, y=13.8, radius=0.6, confidence=0.9,
                              track_id=1, vx=0.0, vy=1.0)  # crossing the route
    st, out = _constraint_cycle(st, sim, 1.5, [walker])
    assert st.plans["blocked"] == 0 and out.global_path is None  # no re-plan for someone passing by
    assert np.hypot(out.local_path.poses[:, 0] - 27.0, out.local_path.poses[:, 1] - 13.8).min() > 0.6


def test_replanning_again_and_again_is_not_progress(campus):
    """A robot that never moves while the plan keeps changing must still end up 'blocked'."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy, core.NavConfig(replan_interval=1.0, blocked_after=6.0))
    thing = m.Constraint(id=0, phrase="avoid the chairs", object="chairs", label="chair", radius=0.6)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((30.0, 13.8), [thing])))
    st, out = _constraint_cycle(st, sim, 0.0, [])
    modes = []
    for k in range(1, 100):  # the odometry never changes: the robot is stuck
        t = 0.1 * k
        ahead = st.path[min(len(st.path) - 1, st.path_index + 15)] if st.path is not None else (27.0, 13.8)
        chair = m.GroundedObject(constraint_id=0, label="chair", x=float(ahead[0]), y=float(ahead[1]), radius=0.6,
                                 confidence=0.9, track_id=k)  # a new chair on whatever the path is now
        st, out = _constraint_cycle(st, sim, t, [chair])
        modes.append(st.mode)
    assert st.plans["blocked"] >= 3
    assert m.State.BLOCKED in modes


@pytest.mark.parametrize("controller", ["policy", "pursuit"])
def test_a_goal_inside_a_zone_is_reached_as_near_as_the_zone_allows(campus, controller):
    """Someone stands 0.2 m past the goal, 2 m ahead: the robot drives up to their zone, waits at its
    edge for zone_goal_wait, and says it arrived as near as its constraints allow."""
    from services.onboard.control import POLICY_PATH

    if controller == "policy" and not POLICY_PATH.exists():
        pytest.skip("models/policy/policy.npz not trained yet")
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))  # start (24.0, 13.8), yaw 0
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller=controller))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((26.0, 13.8), [PERSON])))
    stander = m.GroundedObject(constraint_id=0, label="person", x=26.2, y=13.8, radius=0.8, confidence=0.9,
                               track_id=1)
    arrived_at, reasons = None, set()
    for k in range(150):
        st, out = _constraint_cycle(st, sim, 0.1 * k, [stander])
        reasons |= {out.status.reason} if out.status else set()
        assert math.dist(sim.robot_pose[:2], (26.2, 13.8)) > 0.8 - 0.1  # never (much) inside the zone
        if st.mode == m.State.ARRIVED:
            arrived_at = 0.1 * k
            break
        assert st.near_since is None or 0.1 * k - st.near_since < 1.0  # zone_goal_wait
        sim.step(out.cmd.v, out.cmd.w)
        sim.step(out.cmd.v, out.cmd.w)
    assert arrived_at is not None and arrived_at < 6.0, st.reason  # the policy circled it for 10 s before within_reach
    assert st.reason == f"{core.NEAR_GOAL}: the goal is inside a zone round a person"
    assert "the goal is inside a zone round a person" in reasons  # said while it waited
    # no further from the goal than the zone's edge (0.6 m), the robot's radius and the arrive tolerance
    assert out.cmd.v == 0.0 and math.dist(sim.robot_pose[:2], (26.0, 13.8)) <= 0.6 + 0.18 + 0.3


def _drive_to_a_goal_by_someone(campus, person_at, radius=0.8, seconds=30.0, log=None):
    """The robot (pursuit) from the campus start to (26.0, 13.8), 2 m ahead, with perception
    grounding one person where person_at(t) = (x, y, vx, vy) puts them; returns the last state and
    how far from the goal it ended. log: a list to append each cycle's (reason, command) to."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))  # start (24.0, 13.8), yaw 0
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="pursuit"))
    constraint = replace(PERSON, radius=radius)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((26.0, 13.8), [constraint])))
    for k in range(int(seconds * 10)):
        x, y, vx, vy = person_at(0.1 * k)
        person = m.GroundedObject(constraint_id=0, label="person", x=x, y=y, vx=vx, vy=vy, radius=radius,
                                  confidence=0.9, track_id=1)
        st, out = _constraint_cycle(st, sim, 0.1 * k, [person])
        if log is not None:
            log.append((st.reason, (out.cmd.v, out.cmd.w)))
        if st.mode == m.State.ARRIVED:
            break
        sim.step(out.cmd.v, out.cmd.w)
        sim.step(out.cmd.v, out.cmd.w)
    return st, math.dist(sim.robot_pose[:2], (26.0, 13.8))


def test_a_goal_just_inside_a_wide_zone_is_reached_next_to_it(campus):
    """"Keep 2 m from people", someone 1.9 m past the goal: the goal lies 0.1 m inside the zone, so
    the robot goes on to about 0.1 m + its radius from it, not to the first place within 2 m."""
    st, left = _drive_to_a_goal_by_someone(campus, lambda t: (27.9, 13.8, 0.0, 0.0), radius=2.0)
    assert st.mode == m.State.ARRIVED and left <= 0.1 + 0.18 + 0.3, (st.reason, left)


def test_someone_walking_across_the_goal_is_waited_out(campus):
    """A person walks across the goal at 1 m/s while the robot comes up to it: their zone covers the
    goal for longer than zone_goal_wait, but a zone on the move is waited out, and the robot reaches
    the goal itself."""
    st, left = _drive_to_a_goal_by_someone(campus, lambda t: (26.4, 13.8 + 1.0 * (t - 3.0), 0.0, 1.0))
    assert st.mode == m.State.ARRIVED and st.reason == "within 0.3 m of the goal", st.reason


def test_a_goal_people_keep_walking_across_is_reached_at_their_zones_edge(campus):
    """One person after another walks across the goal (at 1 m/s, the next as the last one leaves):
    the goal is never free. The robot stands at the edge of their zones, waiting for a gap, and once
    it has come no nearer for zone_goal_wait_moving, it has arrived as near as they allow."""
    log = []
    st, left = _drive_to_a_goal_by_someone(campus, lambda t: (26.1, 13.8 - 0.75 + (1.0 * t) % 1.5, 0.0, 1.0),
                                           log=log)
    assert st.mode == m.State.ARRIVED and st.reason.startswith(core.NEAR_GOAL), st.reason
    assert left <= 0.8 + 0.3 + 0.1
    waited = [cmd for reason, cmd in log if reason.startswith("waiting for a gap")]
    assert len(waited) >= 20 and all(cmd == (0.0, 0.0) for cmd in waited)  # 2 s or more, standing


def _walkers_across(x, y, t, label="person", ids=(1,)):
    """People walking one after another at 1 m/s across (x, y), north-bound, 0.75 m apart in time."""
    return [m.GroundedObject(constraint_id=0, label=label, x=x, y=y - 0.75 + (t + 0.75 * j) % 1.5, vx=0.0, vy=1.0,
                             radius=0.8, confidence=0.9, track_id=i) for j, i in enumerate(ids)]


def test_no_waiting_for_a_gap_and_no_arrival_across_a_wall(campus):
    """1.2 m from a goal people walk across, but on the other side of a wall (the campus's at x = 27.1):
    the robot neither stands waiting for a gap nor says it has arrived (a review: the wall check
    read every blocked cell as free)."""
    assert not campus.static_occupancy.line_of_sight((26.55, 4.0), (27.75, 4.0))
    assert campus.static_occupancy.line_of_sight((24.0, 13.8), (26.0, 13.8))
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    sim.set_robot_pose((26.55, 4.0, 0.0))
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="pursuit"))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((27.75, 4.0), [PERSON])))
    for k in range(80):
        st, out = _constraint_cycle(st, sim, 0.1 * k, _walkers_across(27.45, 4.0, 0.1 * k, ids=(1, 2)))
        assert st.mode == m.State.NAVIGATING and not st.reason.startswith("waiting for a gap"), st.reason
        sim.step(out.cmd.v, out.cmd.w)
        sim.step(out.cmd.v, out.cmd.w)


def test_the_robot_does_not_wait_for_a_gap_inside_someone_elses_zone(campus):
    """Someone standing 0.55 m beside the robot, walkers across the goal ahead: it leaves the
    stander's zone before it stands to wait (a review: it stood inside it)."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    sim.set_robot_pose((24.95, 13.8, 0.0))
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="pursuit"))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((26.0, 13.8), [PERSON])))
    stander = m.GroundedObject(constraint_id=0, label="person", x=24.95, y=14.35, radius=0.8, confidence=0.9,
                               track_id=9)
    waited = 0
    for k in range(60):
        st, out = _constraint_cycle(st, sim, 0.1 * k, _walkers_across(26.1, 13.8, 0.1 * k, ids=(1, 2)) + [stander])
        if st.reason.startswith("waiting for a gap"):
            waited += 1
            assert math.dist(sim.robot_pose[:2], (24.95, 14.35)) >= 0.8
        if st.mode == m.State.ARRIVED:
            break
        sim.step(out.cmd.v, out.cmd.w)
        sim.step(out.cmd.v, out.cmd.w)
    assert waited > 0 and st.mode == m.State.ARRIVED


def test_short_gaps_between_walkers_do_not_start_the_wait_again(campus):
    """Walkers across the goal with a 0.3 s gap between them every 1.9 s: the robot arrives at their
    edge within seconds (a review: each gap restarted the held wait, and it took 52 s)."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="pursuit"))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((26.0, 13.8), [PERSON])))
    for k in range(300):
        t = 0.1 * k
        gap = t % 1.9 >= 1.6
        walker = m.GroundedObject(constraint_id=0, label="person", x=26.1, y=13.8 - 0.8 + t % 1.9, vx=0.0, vy=1.0,
                                  radius=0.8, confidence=0.9, track_id=1 + int(t // 1.9))
        st, out = _constraint_cycle(st, sim, t, [] if gap else [walker])
        if st.mode == m.State.ARRIVED:
            break
        sim.step(out.cmd.v, out.cmd.w)
        sim.step(out.cmd.v, out.cmd.w)
    assert st.mode == m.State.ARRIVED and t < 20.0, (t, st.reason)


def test_a_goal_a_zone_covers_only_for_a_moment_is_still_reached(campus):
    """The person over the goal steps aside before the robot has waited out zone_goal_wait: it
    drives on to the goal itself."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))
    st = core.make_state(campus.static_occupancy, core.NavConfig(controller="pursuit"))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((26.0, 13.8), [PERSON])))
    passer = m.GroundedObject(constraint_id=0, label="person", x=26.2, y=13.8, radius=0.8, confidence=0.9,
                              track_id=1)
    aside = replace(passer, y=15.6)
    stepped = False
    for k in range(300):
        stepped = stepped or st.near_since is not None
        st, out = _constraint_cycle(st, sim, 0.1 * k, [aside if stepped else passer])
        if st.mode == m.State.ARRIVED:
            break
        sim.step(out.cmd.v, out.cmd.w)
        sim.step(out.cmd.v, out.cmd.w)
    assert stepped and st.mode == m.State.ARRIVED and st.reason == "within 0.3 m of the goal"


def test_a_robot_inside_a_constraint_zone_drives_out(campus):
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False))  # start (24.0, 13.8), yaw 0
    st = core.make_state(campus.static_occupancy)
    person = m.Constraint(id=0, phrase="keep away from people", object="people", label="person", radius=0.8)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((30.0, 13.8), [person])))
    # someone stands 0.5 m to the robot's left: the robot is inside the zone
    near = m.GroundedObject(constraint_id=0, label="person", x=24.0, y=14.3, radius=0.8, confidence=0.9, track_id=1)
    st, out = _constraint_cycle(st, sim, 0.0, [near])
    local = out.local_path.poses
    assert len(local) >= 3 and st.reason != "local goal unreachable"
    assert np.hypot(local[-1, 0] - 24.0, local[-1, 1] - 14.3) > 0.8  # the plan leaves the zone
