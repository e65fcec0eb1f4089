"""The laser safety shield (shared/shield.py): tracking from scans and odometry, and its veto."""

import numpy as np

from services.sim.laser import Laser, LaserConfig, rear_half
from services.sim.robot import RobotConfig, accelerate, integrate
from shared.shield import LaserShield, ShieldConfig, full_circle

LASER = Laser(LaserConfig())
REAR = Laser(rear_half(LaserConfig()))  # a second laser, turned round on its mount: with LASER, all round
ALL_ROUND = np.concatenate([LASER.angles, REAR.angles + np.pi])
NO_WALLS = np.zeros((0, 4))


def scan_all_round(pose, walls, circles):
    return np.concatenate([LASER.scan(pose, walls, circles), REAR.scan(pose, walls, circles)])


def drive(shield, robot_pose, robot_cmd, people, steps, pole=None):
    """Closed loop: robot and straight-walking people (x, y, vx, vy, r); returns the least edge gap.
    A shield whose angles go all round gets the rear laser's scan too."""
    rc = RobotConfig()
    pose, vel = np.array([robot_pose], float), np.zeros((1, 2))
    people = np.array(people, float)
    least = np.inf
    for _ in range(steps):
        circles = people[:, [0, 1, 4]] if pole is None else np.concatenate([people[:, [0, 1, 4]], [pole]])
        scan = (scan_all_round if shield.all_round else LASER.scan)(pose[0], NO_WALLS, circles)
        shield.observe(scan[None], pose)
        cmd = shield.filter(np.array([robot_cmd], float), vel)
        vel = accelerate(vel, cmd, rc, 0.1)
        pose = integrate(pose, vel, 0.1)
        people[:, :2] += people[:, 2:4] * 0.1
        least = min(least, float((np.hypot(*(people[:, :2] - pose[0, :2]).T) - people[:, 4] - rc.radius).min()))
    return least


def test_a_walking_person_is_tracked_and_a_pole_is_not_while_the_robot_drives():
    shield = LaserShield(1, LASER.angles)
    drive(shield, (0, 0, 0), (0.5, 0.3), [(4.0, -2.0, 0.0, 1.0, 0.25)], steps=15, pole=(3.0, 1.5, 0.1))
    t = shield.tracks[0]
    # tracks live in the odometry frame, which is the world frame here (the robot started at the origin)
    person = np.argmin(np.hypot(*(t.pos - (4.0, -0.5)).T))
    pole = np.argmin(np.hypot(*(t.pos - (3.0, 1.5)).T))
    assert np.hypot(*(t.pos[person] - (4.0, -0.5))) < 0.15
    assert np.hypot(*(t.vel[person] - (0.0, 1.0))) < 0.2
    assert np.hypot(*t.vel[pole]) < 0.1 < ShieldConfig().min_speed


def test_with_nothing_moving_the_policy_action_passes_unchanged():
    shield = LaserShield(1, LASER.angles)
    rng = np.random.default_rng(0)
    scan = LASER.scan((0, 0, 0), NO_WALLS, np.array([[1.0, 0.2, 0.3], [2.5, -1.0, 0.25]]))
    for _ in range(10):
        act = np.array([[rng.uniform(0, 0.7), rng.uniform(-1.8, 1.8)]])
        shield.observe(scan[None], np.zeros((1, 3)))
        assert np.array_equal(shield.filter(act, np.zeros((1, 2))), act)
    assert shield.interventions[0] == 0


def test_a_robot_waiting_in_a_runners_path_gets_out_of_the_way():
    runner = [(4.0, 0.05, -1.2, 0.0, 0.2)]  # a child running straight at the robot, blind to it
    plain = LaserShield(1, LASER.angles, ShieldConfig(min_speed=1e9))  # tracks nothing: the policy's action as is
    assert drive(plain, (0, 0, 0), (0.0, 0.0), runner, steps=40) < 0.0  # waiting: it is run into
    shield = LaserShield(1, LASER.angles, ShieldConfig())
    assert drive(shield, (0, 0, 0), (0.0, 0.0), runner, steps=40) > 0.0
    assert shield.interventions[0] > 0


def test_reset_forgets_a_robots_tracks():
    shield = LaserShield(2, LASER.angles)
    scan = LASER.scan((0, 0, 0), NO_WALLS, np.array([[1.0, 0.0, 0.25]]))
    shield.observe(np.stack([scan, scan]), np.zeros((2, 3)))
    shield.reset(np.array([True, False]))
    assert len(shield.tracks[0].pos) == 0 and len(shield.tracks[1].pos) == 1


def _oracle(now, future, radius):
    """The evaluation's OracleShield for one robot at the origin, facing +x, that sees nothing in its laser."""
    from services.policy_eval.eval import OracleShield

    shield = OracleShield(LaserShield(1, LASER.angles))
    shield.observe(np.full((1, len(LASER.angles)), LaserConfig().range_max), np.zeros((1, 3)))
    shield.truth[0] = np.array(now, float), np.array(future, float), np.array(radius, float)
    return shield


def test_the_oracle_shield_sees_a_runner_behind_the_robot():
    """A runner closing from behind is invisible to the 180-degree laser; the oracle diagnostic knows it."""
    times = LaserShield(1, LASER.angles).times
    now, vel = np.array([[-2.0, 0.0]]), np.array([[1.2, 0.0]])
    shield = _oracle(now, now[None] + vel[None] * times[:, None, None], [0.2])
    wait = np.zeros((1, 2))
    assert np.array_equal(LaserShield(1, LASER.angles).filter(wait, np.zeros((1, 2))), wait)
    assert not np.array_equal(shield.filter(wait, np.zeros((1, 2))), wait)


def test_the_oracle_shield_acts_on_a_future_that_constant_velocity_misses():
    """A person crossing the robot's path ahead: kept at their velocity they are gone before the robot
    gets there; in truth they stop in its path, and only the true future shows it."""
    t = LaserShield(1, LASER.angles).times[:, None, None]
    now, vel = np.array([[1.5, 1.0]]), np.array([[0.0, -1.0]])
    drive_on, moving = np.array([[0.5, 0.0]]), np.array([[0.5, 0.0]])
    crossing = now[None] + vel[None] * t
    stopping = now[None] + vel[None] * np.minimum(t, 1.0)  # stands at (1.5, 0) after 1 s
    assert np.array_equal(_oracle(now, crossing, [0.25]).filter(drive_on, moving), drive_on)
    assert not np.array_equal(_oracle(now, stopping, [0.25]).filter(drive_on, moving), drive_on)


def test_the_true_track_shield_acts_on_a_track_the_laser_shield_still_settles():
    """A runner first seen 3 m ahead: the laser shield waits for three scans and a velocity; the
    diagnostic that gives each track its person's true state acts on the first scan."""
    from services.policy_eval.eval import TrueTrackShield

    runner = np.array([[3.0, 0.0, -1.2, 0.0, 0.25]])
    scan = LASER.scan((0, 0, 0), NO_WALLS, runner[:, [0, 1, 4]])[None]
    wait = np.zeros((1, 2))
    laser = LaserShield(1, LASER.angles)
    true = TrueTrackShield(LaserShield(1, LASER.angles))
    true.people = [runner]
    for shield in (laser, true):
        shield.observe(scan, np.zeros((1, 3)))
    assert np.array_equal(laser.filter(wait, wait), wait)
    assert not np.array_equal(true.filter(wait, wait), wait)
    assert true.tracks[0].age[0] == 1  # the shield's own tracks are left as they were


def _walk_on_forecaster(k=2, h=25, length=11):
    """A Forecaster whose every path keeps walking at the last step's velocity (its weights built by hand)."""
    from shared.forecast import Forecaster

    w = np.zeros((k + k * h * 2, 2 * (length - 1)))
    for m in range(k):
        for s in range(h):
            for d in range(2):  # step s's offset is (s + 1) times minus the previous position's
                w[k + ((m * h + s) * 2 + d), 2 * (length - 2) + d] = -(s + 1)
    return Forecaster({"w0": w, "b0": np.zeros(len(w)), "n_layers": 1, "modes": k, "horizon": h,
                       "history": length, "dt": 0.1, "min_prob": 0.1})


def test_forecaster_frames_round_trip():
    """Histories in any place and heading come back as paths in the same frame."""
    fc = _walk_on_forecaster()
    t = np.arange(11) * 0.1
    for th, origin in ((0.0, (0, 0)), (2.0, (3.0, -1.0)), (-2.8, (-5.0, 4.0))):
        v = 0.8 * np.array([np.cos(th), np.sin(th)])
        hist = np.asarray(origin) + t[:, None] * v
        paths, prob = fc.predict(hist[None])
        expect = hist[-1] + np.arange(1, 26)[:, None] * 0.1 * v
        np.testing.assert_allclose(paths[0, 0], expect, atol=1e-5)
        np.testing.assert_allclose(prob, 0.5)


def test_a_shield_with_a_forecaster_gets_out_of_a_runners_way():
    runner = [(4.0, 0.05, -1.2, 0.0, 0.2)]
    shield = LaserShield(1, LASER.angles, ShieldConfig(), forecaster=_walk_on_forecaster())
    assert drive(shield, (0, 0, 0), (0.0, 0.0), runner, steps=40) > 0.0
    assert shield.interventions[0] > 0
    assert shield.tracks[0].hist.shape[1:] == (11, 2)


def test_a_person_who_walked_and_stopped_is_given_room_and_a_pole_is_not():
    """Someone who arrives and stops beside the robot's path may set off anywhere (hesitant_speed):
    the shield keeps the robot from brushing past them; a pole in the same place never walked, and
    the default shield leaves slow people to the policy."""
    stop, radius = np.array([1.2, 0.55]), 0.2
    pass_by = np.array([[0.5, 0.0]])  # straight ahead: 0.17 m edge to edge from the stopped person

    def replaced(cfg, walks):
        shield = LaserShield(1, LASER.angles, cfg)
        for k in range(25):  # 1.5 s walking to the stop at 1 m/s, then 1 s standing
            at = stop + (np.array([0.0, 1.0]) * max(0.0, 1.5 - k * 0.1) if walks else 0.0)
            shield.observe(LASER.scan((0, 0, 0), NO_WALLS, np.array([[*at, radius]]))[None], np.zeros((1, 3)))
        assert shield.tracks[0].walked.any() == walks
        return not np.array_equal(shield.filter(pass_by, np.zeros((1, 2))), pass_by)

    assert replaced(ShieldConfig(hesitant_speed=0.6), walks=True)
    assert not replaced(ShieldConfig(hesitant_speed=0.6), walks=False)
    assert not replaced(ShieldConfig(), walks=True)


def test_min_bulge_keeps_a_person_and_drops_a_flat_piece_of_wall():
    """A body bulges towards the laser; a short straight stretch of wall does not (ShieldConfig.min_bulge)."""
    wall = np.array([[2.0, -0.2, 2.0, 0.2]])  # 0.4 m of wall, narrow enough to pass for a person
    person = np.array([[2.0, 1.0, 0.25]])
    scan = LASER.scan((0, 0, 0), wall, person)
    centres = {b: LaserShield(1, LASER.angles, ShieldConfig(min_bulge=b)).clusters(scan)[1] for b in (0.0, 0.1)}
    assert len(centres[0.0]) == 2  # without the test both are candidates
    assert len(centres[0.1]) == 1 and np.hypot(*(centres[0.1][0] - (2.0, 1.0))) < 0.1


def test_a_rear_laser_completes_the_front_one_to_a_full_circle():
    assert full_circle(ALL_ROUND) and not full_circle(LASER.angles)
    assert not full_circle(np.concatenate([LASER.angles, REAR.angles[:-5] + np.pi]))  # a gap at the back
    assert np.allclose(np.diff(ALL_ROUND), LASER.config.angle_increment)
    shield = LaserShield(1, ALL_ROUND)
    assert shield.all_round and not LaserShield(1, LASER.angles).all_round


def test_an_all_round_shield_gets_out_of_the_way_of_a_runner_from_behind():
    """The campus' children catch the robot up from behind, outside a 180-degree laser."""
    runner = [(-3.0, 0.05, 1.4, 0.0, 0.2)]
    front = LaserShield(1, LASER.angles)
    assert drive(front, (0, 0, 0), (0.3, 0.0), runner, steps=50) < 0.0  # it never sees the child
    shield = LaserShield(1, ALL_ROUND)
    assert drive(shield, (0, 0, 0), (0.3, 0.0), runner, steps=50) > 0.0
    assert shield.interventions[0] > 0


def test_a_person_on_the_seam_of_an_all_round_scan_is_one_cluster():
    """The seam is at the robot's right, between the front laser's first beam and the rear's last."""
    person = np.array([[0.0, -1.5, 0.25]])
    shield = LaserShield(1, ALL_ROUND)
    _, centres, _, _ = shield.clusters(scan_all_round((0, 0, 0), NO_WALLS, person))
    assert len(centres) == 1 and np.hypot(*(centres[0] - (0.0, -1.5))) < 0.1


def test_with_the_static_map_a_piece_of_mapped_wall_is_no_person():
    """ShieldConfig.map_tolerance: returns on the map's walls make no person, whatever their shape."""
    wall = np.array([[2.0, -0.2, 2.0, 0.2]])  # a short mapped wall the bulge test cannot catch here
    person = np.array([[2.0, 1.0, 0.25]])
    scan = LASER.scan((0, 0, 0), wall, person)

    def wall_distance(xy):  # what the map knows: the distance to the wall segment
        y = np.clip(xy[:, 1], -0.2, 0.2)
        return np.hypot(xy[:, 0] - 2.0, xy[:, 1] - y)

    def people(cfg, static_map=None):
        shield = LaserShield(1, LASER.angles, cfg, static_map=static_map)
        shield.observe(scan[None], np.zeros((1, 3)))
        return shield.tracks[0].pos

    assert len(people(ShieldConfig(min_bulge=0.0))) == 2
    found = people(ShieldConfig(min_bulge=0.0, map_tolerance=0.1), [wall_distance])
    assert len(found) == 1 and np.hypot(*(found[0] - (2.0, 1.0))) < 0.1


def test_a_person_walking_past_where_the_robots_lasers_cannot_see_is_one_track_throughout():
    """Lasers 15 cm ahead of the centre and 15 cm behind it, the rear one turned round, leave a strip
    beside the robot that neither sees. A person walks past the robot's side. Told which beams are
    blind there (shared/scans.py `blind`), the shield coasts their track through the strip and
    picks it up again behind. Not told, it drops it as a person in view and gone, and starts a new
    one."""
    from shared import messages as m
    from shared.scans import blind, centred

    front = LaserConfig(mount=(0.15, 0.0, 0.0))
    lasers = [(Laser(c), c) for c in (front, rear_half(front))]

    def scans(person):
        out = [centred(s) for s in (m.LaserScan(angle_min=c.angle_min, angle_increment=c.angle_increment, range_max=6.0,
                                                ranges=laser.scan((0.0, 0.0, 0.0), NO_WALLS, np.array([person])),
                                                origin=list(c.mount)) for laser, c in lasers)]
        raw = [m.LaserScan(angle_min=c.angle_min, angle_increment=c.angle_increment, range_max=6.0,
                           ranges=np.ones(c.beams, np.float32), origin=list(c.mount)) for _, c in lasers]
        angles = np.concatenate([s.angle_min + s.angle_increment * np.arange(len(s.ranges)) for s in out])
        return angles, np.concatenate([s.ranges for s in out]), np.concatenate([blind(s) for s in raw])

    angles, _, unseen = scans((3.0, 0.0, 0.05))
    beside = np.abs(np.abs((angles + np.pi) % (2 * np.pi) - np.pi) - np.pi / 2) < 0.2
    assert unseen[beside].all() and not unseen[np.abs(angles) < 0.8].any()
    ids = {}
    for told in (True, False):
        shield = LaserShield(1, angles)
        for k in range(60):  # a leg (5 cm) from 0.9 m ahead to 0.9 m behind, 0.45 m to the left, at 0.3 m/s
            _, ranges, unseen = scans((0.9 - 0.03 * k, 0.45, 0.05))
            shield.observe(ranges[None], np.zeros((1, 3)), 0.1, blind=unseen[None] if told else None)
            if k in (5, 59):
                ids.setdefault(told, []).extend(shield.tracks[0].ids.tolist())
    assert len(ids[True]) == 2 and ids[True][0] == ids[True][1], ids  # the same track ahead and behind
    assert len(ids[False]) == 2 and ids[False][0] != ids[False][1], ids
