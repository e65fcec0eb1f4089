"""Robot kinematics, collisions, laser geometry, crowd determinism (no camera needed)."""

import math

import numpy as np
import pytest

from services.sim import SimConfig, Simulation
from services.sim.robot import RobotConfig, accelerate, clip_command, integrate
from services.sim.testworld import test_world as make_world

NO_PEOPLE = SimConfig(people=False, camera_enabled=False)


def test_commands_clipped_and_acceleration_limited():
    cfg = RobotConfig()
    assert np.allclose(clip_command([[5.0, 9.0], [-1.0, -9.0]], cfg), [[0.7, 1.8], [0.0, -1.8]])
    v = accelerate(np.zeros((1, 2)), [[5.0, 9.0]], cfg, 0.05)
    assert np.allclose(v, [[1.0 * 0.05, 3.0 * 0.05]])  # a_max * dt, alpha_max * dt


def test_non_finite_commands_stop_the_robot():
    assert clip_command([[np.nan, np.nan], [np.inf, -np.inf], [-np.inf, np.inf]], RobotConfig()).tolist() == [[0, 0]] * 3


def test_integrate_arc_and_straight():
    p = integrate(np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 0.0]]), 0.5)
    assert np.allclose(p, [[0.5, 0.0, 0.0]])
    # a full quarter circle of radius 1
    p = integrate(np.array([[0.0, 0.0, 0.0]]), np.array([[math.pi / 2, math.pi / 2]]), 1.0)
    assert np.allclose(p, [[1.0, 1.0, math.pi / 2]], atol=1e-9)


def test_simulation_respects_limits(tmp_path):
    sim = Simulation(make_world(tmp_path), config=NO_PEOPLE)
    sim.step(10.0, 10.0)
    v, w = sim.robot_velocity
    assert v == pytest.approx(0.05) and w == pytest.approx(0.15)
    for _ in range(60):
        sim.step(10.0, 0.0)
    assert sim.robot_velocity[0] == pytest.approx(0.7)
    assert sim.time == pytest.approx(61 * 0.05)


def test_drive_into_wall_stops_and_reports(tmp_path):
    # start 1 m left of the inner wall (its face at x = 6.0), facing it
    sim = Simulation(make_world(tmp_path, robot_start=(5.0, 2.0, 0.0)), config=NO_PEOPLE)
    events = []
    for _ in range(120):
        events += sim.step(0.7, 0.0)
    assert len(events) == 1 and sim.collisions == 1  # pushing on does not recount
    e = events[0]
    assert e["what"] == "wall" and e["label"] == "wall" and e["robot"] == 0 and e["time"] > 0
    x, y, _ = sim.robot_pose
    assert 6.0 - 0.18 - 0.04 < x <= 6.0 - 0.18 + 1e-9  # stopped without penetrating
    assert sim.robot_velocity == (0.0, 0.0)
    # turn away and leave, then hit again: a new event
    for _ in range(40):
        sim.step(0.0, 1.8)
    for _ in range(30):
        sim.step(0.5, 0.0)
    assert sim.robot_pose[0] < x


def test_collision_with_object_names_it(tmp_path):
    chair = {"id": "chair_a", "label": "chair", "pose": [4.0, 4.0, 0.0]}
    sim = Simulation(make_world(tmp_path, objects=[chair], robot_start=(2.5, 4.0, 0.0)), config=NO_PEOPLE)
    events = []
    for _ in range(200):
        events += sim.step(0.7, 0.0)
    assert [(e["what"], e["label"], e["id"]) for e in events] == [("object", "chair", "chair_a")]


def test_collision_with_person(tmp_path):
    group = {"name": "g", "count": 1, "spawn": [4.5, 3.9, 4.6, 4.1], "goals": [[4.55, 4.0]], "speed": 0.5,
             "react_to_robot": False}
    sim = Simulation(make_world(tmp_path, pedestrians=[group], robot_start=(2.5, 4.0, 0.0)),
                     config=SimConfig(camera_enabled=False))
    events = []
    for _ in range(200):
        events += sim.step(0.7, 0.0)
    assert events and events[0]["what"] == "person" and events[0]["label"] == "person"


def test_a_person_who_walks_into_the_robot_does_not_stop_it_turning(tmp_path):
    group = {"name": "kid", "count": 1, "spawn": [4.4, 3.9, 4.6, 4.1], "goals": [[1.0, 4.0]], "speed": [1.0, 1.0],
             "radius": 0.2, "react_to_robot": False}
    sim = Simulation(make_world(tmp_path, pedestrians=[group], robot_start=(3.0, 4.0, 0.0)),
                     config=SimConfig(camera_enabled=False))
    sim.set_people(np.array([[4.5, 4.0, -1.0, 0.0]]))
    events, overlapping_turns = [], 0
    for _ in range(40):
        yaw = sim.robot_pose[2]
        events += sim.step(0.0, 1.8)  # turn in place while the child walks through
        p = sim.people()[0]
        if math.hypot(p[0] - 3.0, p[1] - 4.0) < p[4] + 0.18:
            overlapping_turns += abs(sim.robot_pose[2] - yaw) > 0.01
            assert tuple(sim.robot_pose[:2]) == (3.0, 4.0)
    assert overlapping_turns > 3 and [e["what"] for e in events] == ["person"]


def test_laser_noise_changes_no_episode(tmp_path):
    """Noise has a stream of its own: how often the lasers are read changes neither the crowd nor the
    robots' next starts and goals."""
    from services.sim.laser import LaserConfig
    from services.sim.vec_env import VecEnv, VecEnvConfig

    def goals(noise, rear):
        env = VecEnv(VecEnvConfig(scenario="campus", num_robots=4, max_steps=30, route_lookahead=2.5,
                                  own_crowd_streams=True, laser=LaserConfig(noise_std=noise)))
        env.reset(seed=0)
        seen = []
        for _ in range(70):
            env.step(np.zeros((4, 2)))
            if rear:
                env.rear_scans()
            seen.append(env.goal.copy())
        return np.array(seen)

    base = goals(0.0, False)
    assert all(np.array_equal(goals(noise, rear), base) for noise, rear in ((0.0, True), (0.02, False), (0.02, True)))


def test_laser_wall_at_known_distance(tmp_path):
    sim = Simulation(make_world(tmp_path, robot_start=(3.0, 2.0, 0.0)), config=NO_PEOPLE)
    r = sim.scan()
    assert r.dtype == np.float32 and r.shape == (512,)
    lc = sim.laser
    assert lc.angle_min == pytest.approx(-math.pi / 2) and lc.range_max == 6.0
    angles = lc.angle_min + np.arange(512) * lc.angle_increment
    assert angles[-1] == pytest.approx(math.pi / 2)
    # beams near the heading hit the inner wall's face at x = 6.0 -> 3 / cos(angle)
    mid = np.abs(angles) < 0.3
    assert np.allclose(r[mid], 3.0 / np.cos(angles[mid]), atol=1e-4)
    # beam 0 looks right (-y): outer wall face at y = 0.2 -> 1.8 m
    assert r[0] == pytest.approx(1.8, abs=1e-4)
    # facing the open room: beyond 6 m returns range_max
    sim.set_robot_pose((1.0, 6.0, 0.0))
    assert sim.scan()[256] == pytest.approx(6.0)


def test_laser_sees_person_and_object(tmp_path):
    plant = {"id": "p", "label": "potted plant", "shape": "cylinder", "size": [0.3, 1.0], "pose": [4.0, 6.0, 0]}
    group = {"name": "g", "count": 1, "spawn": [3.9, 1.9, 4.1, 2.1], "goals": [[4.0, 2.0]], "radius": 0.25}
    sim = Simulation(make_world(tmp_path, objects=[plant], pedestrians=[group], robot_start=(2.0, 2.0, 0.0)),
                     config=SimConfig(camera_enabled=False))
    sim.set_people(np.array([[4.0, 2.0, 0.0, 0.0]]))
    r = sim.scan()
    lc = sim.laser
    angles = lc.angle_min + np.arange(512) * lc.angle_increment
    centre = np.argmin(np.abs(angles))
    # person of radius 0.25 centred 2 m ahead: nearest surface ~1.75 m
    assert r[centre] == pytest.approx(1.75, abs=0.01)
    sim.set_robot_pose((4.0, 4.0, math.pi / 2))  # plant 2 m ahead, radius 0.3
    sim.set_people(np.array([[8.0, 1.0, 0.0, 0.0]]))
    assert sim.scan()[centre] == pytest.approx(1.7, abs=0.01)


def test_people_deterministic_from_seed():
    cfg = SimConfig(camera_enabled=False)
    runs = []
    for seed in (3, 3, 4):
        sim = Simulation("lab", seed=seed, config=cfg)
        traj = []
        for _ in range(80):
            sim.step(0.3, 0.1)
            traj.append(sim.people())
        runs.append(np.stack(traj))
    assert runs[0].shape[1] >= 10
    assert np.array_equal(runs[0], runs[1])
    assert not np.allclose(runs[0], runs[2])
    # people actually walk, and reset(seed) replays the run
    assert np.linalg.norm(runs[0][-1, :, :2] - runs[0][0, :, :2], axis=1).max() > 1.0
    sim.reset(3)
    for _ in range(80):
        sim.step(0.3, 0.1)
    assert np.array_equal(sim.people(), runs[0][-1])


def test_people_reach_goals_and_avoid_walls():
    sim = Simulation("campus", seed=1, config=SimConfig(camera_enabled=False))
    crowd = sim._scene.crowd
    goals0 = crowd.goal.copy()
    for _ in range(600):  # 30 s
        sim.step(0.0, 0.0)
    changed = np.linalg.norm(crowd.goal - goals0, axis=1) > 0.3
    assert changed.mean() > 0.6  # most people reached a goal (or were re-routed) and picked a new one
    r = crowd.radius
    clear = sim.statics.clearance(crowd.pos)
    assert (clear > r - 0.1).all()  # ORCA keeps them out of walls and objects


def test_people_spawn_beside_robots_that_fill_their_spawn_region():
    """Robots standing in a small spawn region (the campus cafe, 2 x 1.5 m) push its people nearer
    than the usual keep-out, never onto the robots (a training run once stopped here)."""
    sim = Simulation("campus", seed=1, config=SimConfig(camera_enabled=False))
    crowd = sim._scene.crowd
    cafe = next(g for g in crowd.groups if g.name == "cafe_visitors")
    robots = np.array([[30.5, 22.25], [31.5, 22.25]])
    crowd.reset(np.random.default_rng(0), keep_out=robots, keep_out_dist=0.98)
    mine = crowd.group_of == crowd.groups.index(cafe)
    d = np.linalg.norm(crowd.pos[mine, None] - robots[None], axis=-1)
    assert mine.sum() == cafe.count and (d > 0.18 + crowd.radius[mine, None]).all()


def test_multi_robot_laser_and_collision(tmp_path):
    cfg = SimConfig(people=False, camera_enabled=False, robot_starts=((2.0, 2.0, 0.0), (4.0, 2.0, math.pi)))
    sim = Simulation(make_world(tmp_path), config=cfg)
    r = sim.scan(0)
    assert r[256] == pytest.approx(2.0 - 0.18, abs=0.01)  # sees the other robot
    events = []
    for _ in range(100):
        events += sim.step_all([[0.5, 0.0], [0.5, 0.0]])
    assert {e["what"] for e in events} == {"robot"} and sim.collisions == 2
