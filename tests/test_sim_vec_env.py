"""check_env-style test of the vectorised RL environment."""

import numpy as np
import pytest

from services.sim.vec_env import VecEnv, VecEnvConfig


def _check_obs(obs, n):
    assert set(obs) == {"scan", "goal", "vel"}
    assert obs["scan"].shape == (n, 512) and obs["scan"].dtype == np.float32
    assert obs["goal"].shape == (n, 2) and obs["goal"].dtype == np.float32
    assert obs["vel"].shape == (n, 2) and obs["vel"].dtype == np.float32
    for v in obs.values():
        assert np.isfinite(v).all()
    assert (obs["scan"] >= 0).all() and (obs["scan"] <= 6.0).all()
    assert (np.abs(obs["goal"][:, 1]) <= np.pi + 1e-6).all()


@pytest.mark.parametrize("scenario,kw", [("random", {}), ("circle_crossing", {"people": 5}),
                                         ("circle_crossing", {"people": 10}), ("robots_circle", {}),
                                         ("lab", {}), ("playground", {"people": 6}), ("near_goals", {})])
def test_vec_env_api(scenario, kw):
    n = 8
    env = VecEnv(VecEnvConfig(scenario=scenario, num_robots=n, max_steps=40, **kw))
    obs = env.reset(seed=0)
    _check_obs(obs, n)
    rng = np.random.default_rng(0)
    finished = 0
    for _ in range(60):
        obs, rew, term, trunc, infos = env.step(rng.uniform([0, -1.8], [0.7, 1.8], (n, 2)))
        _check_obs(obs, n)
        assert rew.shape == (n,) and rew.dtype == np.float32 and np.isfinite(rew).all()
        assert term.dtype == bool and trunc.dtype == bool and len(infos) == n
        for i in np.nonzero(term | trunc)[0]:
            info = infos[i]
            finished += 1
            _check_obs({k: v[None] for k, v in info["terminal_observation"].items()}, 1)
            assert info["episode"]["l"] >= 1
            assert info["TimeLimit.truncated"] == bool(trunc[i])
            # auto-reset: the new episode starts at step 0
            assert env.steps[i] == 0
    assert finished > 0  # max_steps 40 forces truncations


def test_playground_children_wander_the_whole_arena_blind_to_the_robot():
    env = VecEnv(VecEnvConfig(scenario="playground", num_robots=4, people=6))  # people_see_robot: True
    assert len(env.scenes) == 2
    crowd = env.scenes[0].crowd
    assert crowd.n == 6 and not crowd.reacts.any()  # the campus's children: they never see the robot
    track = []
    for _ in range(300):
        env.step(np.zeros((4, 2)))
        track.append(crowd.pos.copy())
    track = np.array(track)
    assert (track.max(0) - track.min(0)).max(1).min() > 3.0  # every child has gone somewhere
    assert np.ptp(track[..., 0]) > 7.0 and np.ptp(track[..., 1]) > 7.0  # across the 10 m square
    assert np.linalg.norm(np.diff(track, axis=0), axis=-1).max() / env.config.dt > 0.9  # some run past the robot's 0.7 m/s


def test_near_goals_chain_the_next_goal_from_where_the_robot_arrived_still_moving():
    env = VecEnv(VecEnvConfig(scenario="near_goals", num_robots=3))
    obs = env.reset(seed=0)
    lo, hi = env.config.near_goal_range
    assert len(env.scenes) == 3 and not any(s.crowd.n for s in env.scenes)  # one robot alone in each
    assert ((obs["goal"][:, 0] >= lo - 1e-6) & (obs["goal"][:, 0] <= hi + 1e-6)).all()
    chained = 0
    for _ in range(300):
        g = obs["goal"]  # drive at the goal, turning on the move
        a = np.stack([np.full(3, 0.5), np.clip(3 * g[:, 1], -1.8, 1.8)], 1)
        poses = env.poses.copy()
        obs, rew, term, trunc, infos = env.step(a)
        for i in np.nonzero(term)[0]:
            if not infos[i]["is_success"]:
                continue
            chained += 1
            end = infos[i]["terminal_observation"]
            assert np.array_equal(obs["vel"][i], end["vel"]) and obs["vel"][i, 0] > 0.3  # still moving
            assert np.array_equal(obs["scan"][i], end["scan"])  # from the same place
            assert np.hypot(*(env.poses[i, :2] - poses[i, :2])) < 0.1  # it was not teleported
            assert lo - 1e-6 <= obs["goal"][i, 0] <= hi + 1e-6 and env.steps[i] == 0
    assert chained >= 6


def test_vec_env_deterministic():
    a = VecEnv(VecEnvConfig(scenario="circle_crossing", num_robots=2))
    b = VecEnv(VecEnvConfig(scenario="circle_crossing", num_robots=2))
    oa, ob = a.reset(seed=5), b.reset(seed=5)
    for _ in range(20):
        oa = a.step(np.full((2, 2), 0.3))[0]
        ob = b.step(np.full((2, 2), 0.3))[0]
    assert all(np.array_equal(oa[k], ob[k]) for k in oa)


def test_go_to_goal_reaches_goal_in_open_circle():
    env = VecEnv(VecEnvConfig(scenario="circle_crossing", num_robots=1, people=0))
    obs = env.reset(seed=0)
    for _ in range(200):
        g = obs["goal"]
        a = np.stack([np.clip(g[:, 0], 0, 0.7) * (np.abs(g[:, 1]) < 0.5), np.clip(2 * g[:, 1], -1.8, 1.8)], 1)
        obs, rew, term, trunc, infos = env.step(a)
        if term[0]:
            assert infos[0]["is_success"] and infos[0]["episode"]["r"] > 15
            return
    pytest.fail("did not arrive")


def pair_and_loner(gap: float, **shaping) -> VecEnv:
    """Three robots: 0 and 1 face each other `gap` m edge to edge, 2 stands alone 2.6 m away."""
    env = VecEnv(VecEnvConfig(scenario="robots_circle", num_robots=3, **shaping))
    env.reset(seed=0)
    scene = env.scenes[0]
    c, r = env.specs[0].center, env.config.robot.radius
    scene.set_robot(0, (c[0], c[1], 0.0))
    scene.set_robot(1, (c[0] + 2 * r + gap, c[1], np.pi))
    scene.set_robot(2, (c[0], c[1] + 3.0, 0.0))
    env.gap = env._approach_gap()  # the closing-in term's reference, after the teleports
    return env


def test_discomfort_penalises_a_robot_closer_than_the_comfort_distance():
    def rewards(weight):
        env = pair_and_loner(0.1, discomfort_weight=weight, discomfort_dist=0.3)
        gaps = env.agent_gaps()
        return gaps, env.step(np.zeros((3, 2)))[1]

    gaps, plain = rewards(0.0)
    assert np.allclose(gaps[:2], 0.1) and gaps[2] > 2.5
    _, penalised = rewards(2.0)
    assert np.allclose(plain - penalised, [0.4, 0.4, 0.0], atol=1e-5)


def test_closing_in_penalty_charges_the_shrinking_of_the_gap_not_the_gap():
    def run(weight):
        env = pair_and_loner(0.8, approach_weight=weight, approach_dist=1.0)
        gaps, rewards = [env.agent_gaps()], []
        for k in range(16):  # robot 1 drives at robot 0 for 4 steps, brakes (0.4 s), then everybody holds still
            rewards.append(env.step(np.array([[0, 0], [0.7 if k < 4 else 0.0, 0], [0, 0]]))[1])
            gaps.append(env.agent_gaps())
        return np.array(gaps), np.array(rewards)

    gaps, plain = run(0.0)
    _, penalised = run(3.0)
    extra = plain - penalised
    shrink = gaps[0, :2] - gaps[-1, :2]
    assert shrink.min() > 0.05  # they really closed in
    assert np.allclose(extra[:, :2].sum(0), 3.0 * shrink, atol=1e-4)  # both robots pay, whoever moved
    assert np.allclose(extra[:, 2], 0.0, atol=1e-6)  # the lone robot pays nothing
    assert np.allclose(gaps[12], gaps[-1]) and np.allclose(extra[12:], 0.0, atol=1e-6)  # close, not closing: free


def test_robots_circle_in_rounds_parks_a_finished_robot_until_all_are_done():
    env = VecEnv(VecEnvConfig(scenario="robots_circle", num_robots=4, circle_rounds=True, max_steps=150))
    obs = env.reset(seed=0)
    scene, slots = env.scenes[0], env.scenes[0].pose[:, :2].copy()
    finished = {}
    for t in range(160):
        g = obs["goal"]  # robot 0 drives straight at its goal, robot 2's slot; the others stand still
        a = np.zeros((4, 2))
        a[0] = np.clip(g[0, 0], 0, 0.7) * (abs(g[0, 1]) < 0.3), np.clip(2 * g[0, 1], -1.8, 1.8)
        parked, before = env.parked.copy(), scene.pose.copy()
        obs, rew, term, trunc, infos = env.step(a)
        assert not (term | trunc)[parked].any() and (rew[parked] == 0).all()  # a parked robot's episode is over
        for i in np.nonzero(term | trunc)[0]:
            finished[int(i)] = (t, "collision" if infos[i]["collided"] else "timeout" if trunc[i] else "success")
        if env.restarted.any():
            break
        assert np.allclose(scene.pose[parked], before[parked])  # parked robots stand still
        if env.parked[0]:  # out of the scene: robot 1 neither sees nor measures the parked ones
            seen = scene.scan(1, ~env.parked)
            away = scene.pose.copy()
            scene.pose[env.parked, :2] = 1e3
            assert np.array_equal(seen, scene.scan(1))
            scene.pose[:] = away
            assert env.agent_gaps()[1] == pytest.approx(np.hypot(*(away[1, :2] - away[3, :2])) - 0.36)
    # robot 0 ran into robot 2 at its goal; both waited while 1 and 3 ran out of time; then all restarted
    assert finished[0] == finished[2] and finished[0][1] == "collision"
    assert finished[1] == finished[3] == (149, "timeout")
    assert env.restarted.all() and not env.parked.any() and (env.steps == 0).all()
    assert np.allclose(scene.pose[:, :2], slots)


@pytest.mark.parametrize("people_see_robot", [False, True])
def test_crowd_forecast_is_where_people_go(people_see_robot):
    """With its own random stream a crowd's forecast is exactly its future: whatever the robots do
    when nobody sees them, and when people do see them, while the robots keep their velocity (0)."""
    env = VecEnv(VecEnvConfig(scenario="campus", num_robots=4, own_crowd_streams=True, people_see_robot=people_see_robot))
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    act = (lambda: rng.uniform([0.0, -1.0], [0.7, 1.0], (4, 2))) if not people_see_robot else (lambda: np.zeros((4, 2)))
    for _ in range(10):
        env.step(act())
    scene = env.scenes[0]
    future = scene.forecast(40)
    for k in range(40):
        env.step(act())
        np.testing.assert_allclose(scene.people()[:, :2], future[k], atol=1e-9)
    moved = np.linalg.norm(future[-1] - future[0], axis=1)
    assert (moved > 1.0).sum() > 5  # people did walk


def test_rear_scans_complete_the_front_ones_to_a_full_circle():
    """VecEnv.rear_scans: what a 360-degree laser at the same spacing sees behind the 180-degree one."""
    from services.sim.laser import cast
    from shared.shield import full_circle

    env = VecEnv(VecEnvConfig(scenario="circle_crossing", num_robots=2, people=10))
    obs = env.reset(seed=3)
    full = np.concatenate([obs["scan"], env.rear_scans()], 1)
    shield = env.shield(all_round=True)
    assert full.shape == (2, len(shield.angles)) and full_circle(shield.angles)
    scene, pose = env.scenes[0], env.poses[0]
    si, ci = scene._near(0, pose[:2])
    people = np.concatenate([scene.crowd.pos, scene.crowd.radius[:, None]], 1)
    direct = cast(pose[:2], pose[2], shield.angles, scene.statics.segments[si],
                  np.concatenate([scene.statics.circles[ci], people]), 6.0)
    assert np.allclose(direct, full[0], atol=1e-4)
    assert (full[0, 512:] < 6.0).any()  # someone is behind the robot: the test sees something
