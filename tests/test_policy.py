"""The RL collision-avoidance policy: observations, reward, numpy/torch equivalence, a tiny training
run, the committed policy file, and the evaluation's controllers (fast: a few seconds each)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from services.sim.vec_env import VecEnv, VecEnvConfig, long2018_reward
from shared.policy import ObservationBuilder, ObsLayout, Policy, goal_in_robot_frame, within_reach

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "models" / "policy" / "policy.npz"


def test_scan_normalisation():
    lay = ObsLayout()
    s = lay.normalise_scan([0.0, 3.0, 6.0, 9.0, np.inf, np.nan, -1.0])
    np.testing.assert_allclose(s, [-0.5, 0.0, 0.5, 0.5, 0.5, 0.5, -0.5])
    assert s.dtype == np.float32


def test_goal_and_velocity_features():
    lay = ObsLayout()
    o = lay.other([[10.0, math.pi / 2], [100.0, -math.pi]], [[0.7, -1.8], [0.35, 0.9]])
    np.testing.assert_allclose(o, [[2.0, 0.5, 1.0, -1.0], [lay.goal_clip, -1.0, 0.5, 0.5]], rtol=1e-6)


def test_goal_frame():
    # robot at (1, 1) facing +y: a goal 2 m ahead is at angle 0, one 1 m to its left (-x) at +pi/2
    g = goal_in_robot_frame([[1, 1, math.pi / 2], [1, 1, math.pi / 2]], [[1, 3], [0, 1]])
    np.testing.assert_allclose(g, [[2.0, 0.0], [1.0, math.pi / 2]], atol=1e-6)
    env = VecEnv(VecEnvConfig(scenario="random", num_robots=4))
    obs = env.reset(seed=3)
    np.testing.assert_allclose(obs["goal"], goal_in_robot_frame(env.poses, env.goal), atol=1e-5)


def test_frame_stacking():
    b = ObservationBuilder(2)
    scans = [np.full((2, 512), v, np.float32) for v in (0.0, 1.5, 3.0, 6.0)]
    goal, vel = np.zeros((2, 2)), np.zeros((2, 2))
    x = b.reset(scans[0], goal, vel)
    assert x["scan"].shape == (2, 3, 512) and x["other"].shape == (2, 4)
    assert (x["scan"] == -0.5).all()  # the first scan fills the whole stack
    x = b.step(scans[1], goal, vel)
    np.testing.assert_allclose(x["scan"][:, :, 0], [[-0.5, -0.5, -0.25]] * 2)
    x = b.step(scans[2], goal, vel)
    np.testing.assert_allclose(x["scan"][:, :, 0], [[-0.5, -0.25, 0.0]] * 2)  # oldest first
    peek = b.peek(scans[3], goal, vel)
    np.testing.assert_allclose(peek["scan"][:, :, 0], [[-0.25, 0.0, 0.5]] * 2)
    x = b.step(scans[3], goal, vel, done=np.array([False, True]))  # robot 1 starts a new episode
    np.testing.assert_allclose(x["scan"][:, :, 0], [[-0.25, 0.0, 0.5], [0.5, 0.5, 0.5]])
    x["scan"][:] = 9  # a returned observation is a copy
    assert (b.stack <= 0.5).all()


def test_reward_terms():
    prev, dist = np.array([2.0, 2.0, 2.0, 2.0]), np.array([1.9, 2.1, 0.2, 1.9])
    arrived = np.array([False, False, True, False])
    collided = np.array([False, False, False, True])
    r = long2018_reward(prev, dist, arrived, collided, np.array([0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(r, [0.25, -0.25, 15.0, -15.0])
    r = long2018_reward(prev[:2], dist[:2], arrived[:2], collided[:2], np.array([0.7, 1.0]))
    np.testing.assert_allclose(r, [0.25, -0.25 - 0.1])  # the rotation penalty only above 0.7 rad/s


def _torch_model(seed=0):
    torch = pytest.importorskip("torch")
    from models.policy.train_ppo import ActorCritic

    torch.manual_seed(seed)
    m = ActorCritic(ObsLayout())
    with torch.no_grad():  # larger than the initial weights so that both heads move off their centre
        for p in m.parameters():
            if p.dim() > 1:
                p.normal_(0, 0.05)
    return m


def _inputs(n=6, seed=1):
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.5, 0.5, (n, 3, 512)).astype(np.float32), rng.normal(0, 1, (n, 4)).astype(np.float32)


def test_numpy_matches_torch(tmp_path):
    torch = pytest.importorskip("torch")
    from models.policy.train_ppo import export_policy

    m = _torch_model()
    export_policy(m, tmp_path / "p.npz", {"note": "test"})
    pol = Policy.load(tmp_path / "p.npz")
    scan, other = _inputs()
    with torch.no_grad():
        ref = m.act_mean(torch.from_numpy(scan), torch.from_numpy(other)).numpy()
    got = pol.mean(scan, other)
    np.testing.assert_allclose(got, ref, atol=1e-5)
    assert np.ptp(got[:, 0]) > 1e-3 and np.ptp(got[:, 1]) > 1e-3  # the check is not vacuous
    v, w = pol.predict({"scan": scan[0], "other": other[0]})  # one robot, unbatched, slowed near its goal
    lay = pol.layout
    want = within_reach(ref[:1], other[:1, 0] * lay.goal_scale, other[:1, 1] * math.pi, lay.w_max)[0]
    assert abs(v - want[0]) < 1e-5 and abs(w - want[1]) < 1e-5
    assert pol.meta["note"] == "test" and pol.meta["layers"]["fc1.weight"] == [256, 32 * 126]


def test_layout_fov_round_trips_and_checks_the_laser(tmp_path):
    from services.sim.laser import LaserConfig

    for fov in (math.pi, 2 * math.pi):
        lay, laser = ObsLayout(fov=fov), LaserConfig(fov=fov)
        np.testing.assert_allclose(lay.beam_angles(), laser.angles(), atol=1e-12)  # the sim's laser is the policy's
        assert lay.scan_problem(laser.angle_min, laser.angle_increment, laser.beams) is None
    wide = LaserConfig(fov=2 * math.pi)
    assert "512 beams over 180 deg" in ObsLayout().scan_problem(wide.angle_min, wide.angle_increment, 512)
    assert ObsLayout().scan_problem(-math.pi / 2, math.pi / 255, 256) is not None
    pol = Policy({k: v.copy() for k, v in Policy.load(COMMITTED).p.items()}, ObsLayout(fov=2 * math.pi))
    pol.save(tmp_path / "wide.npz")
    assert Policy.load(tmp_path / "wide.npz").layout.fov == 2 * math.pi
    assert Policy.load(COMMITTED).layout.fov == math.pi  # older npz files have no fov: Long et al.'s 180 deg


def test_widening_the_laser_keeps_what_the_policy_saw():
    torch = pytest.importorskip("torch")
    from models.policy.train_ppo import widen_fov

    m = _torch_model()
    sd = {k: v.clone() for k, v in m.state_dict().items()}
    same = widen_fov(sd, ObsLayout(), math.pi)
    assert torch.equal(same["trunk.fc1.weight"], sd["trunk.fc1.weight"])  # no change, no-op
    wide = widen_fov(sd, ObsLayout(fov=2 * math.pi), math.pi)["trunk.fc1.weight"].reshape(256, 32, 126)
    old = sd["trunk.fc1.weight"].reshape(256, 32, 126)
    # conv2 position j looks along beam 4j + 4: 2.86 deg a step over 360 deg, 1.43 deg over 180 deg
    assert float(wide[:, :, :31].abs().max()) == 0 and float(wide[:, :, 96:].abs().max()) == 0  # behind: unseen
    # position 63 (beam 256 of the full circle) looks straight ahead, as beam 255.5 of the half one,
    # i.e. old position 62.875; fewer positions now cover an object: weights x 2
    expect = 2 * (old[:, :, 62] * 0.125 + old[:, :, 63] * 0.875)
    torch.testing.assert_close(wide[:, :, 63], expect)


def test_policy_module_needs_no_torch():
    import subprocess
    import sys

    code = ("import sys; import shared.policy, services.policy_eval.eval; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=60)


def test_short_training_run(tmp_path):
    pytest.importorskip("torch")
    from models.policy.train_ppo import Args, latest_checkpoint, train

    args = Args(stage1="random:4", stage2="circle_crossing5-blind:2,random:2", total_steps=256, stage1_steps=128,
                n_steps=32, epochs=2, minibatch=64, run_dir=str(tmp_path / "run"), export=str(tmp_path / "p.npz"),
                curves=str(tmp_path / "c.png"), max_episode_steps=20)
    out = train(args, log=lambda s: None)
    assert out["state"]["step"] == 256 and out["state"]["stage"] == 2
    pol = Policy.load(tmp_path / "p.npz")
    assert pol.meta["step"] == 256
    assert (tmp_path / "c.png").stat().st_size > 0
    scan, other = _inputs(3)
    a = pol.mean(scan, other)
    assert np.isfinite(a).all() and (a[:, 0] >= 0).all() and (a[:, 0] <= 0.7).all() and (np.abs(a[:, 1]) <= 1.8).all()
    # resume continues from the checkpoint
    ck = latest_checkpoint(args.run_dir)
    args.resume, args.total_steps = True, 384
    out = train(args, log=lambda s: None)
    assert out["state"]["step"] == 384 and latest_checkpoint(args.run_dir) != ck
    assert out["state"]["update"] >= 3


def test_parked_robots_steps_are_left_out_of_the_update(tmp_path):
    """Robots circle in rounds: a robot that is done waits parked, and PPO learns only from the others."""
    torch = pytest.importorskip("torch")
    from models.policy.train_ppo import ActorCritic, Args, MixEnv, RunningStd, _loop

    args = Args(stage1_steps=0, total_steps=1, n_steps=32, epochs=1, minibatch=64, max_episode_steps=400,
                circle_rounds=True, checkpoint_every=1e9)
    layout = ObsLayout()
    env = MixEnv("robots_circle:4", seed=0, max_steps=400, options={"circle_rounds": True})
    o = env.reset()
    env.envs[0]._park([0, 1])  # two robots done at once; the other two take far longer than 32 steps
    builder = ObservationBuilder(env.num_envs, layout)
    obs = builder.reset(o["scan"], o["goal"], o["vel"])
    model = ActorCritic(layout)
    state = {"step": 0, "update": 0, "seconds": 0.0, "history": [], "stage": 2, "ret_rms": RunningStd().state()}
    _loop(args, model, torch.optim.Adam(model.parameters()), state, RunningStd(), lambda stage: (env, builder, obs),
          lambda s: None, np.random.default_rng(0))
    assert state["step"] == 32 * 4  # every robot-step counts as experience gathered...
    assert env.parked[:2].all() and not env.parked[2:].any()
    assert state["learnt_frac"] == 0.5  # ...but only the two driving robots' are learnt from


def test_minibatches_cover_the_batch_once_without_a_tiny_remainder():
    from models.policy.train_ppo import minibatches

    for n in (1, 1000, 1025, 8193, 8704):
        mbs = minibatches(n, 1024, np.random.default_rng(0))
        assert sorted(int(i) for mb in mbs for i in mb) == list(range(n))
        assert min(len(mb) for mb in mbs) >= min(n, 682)  # at least 2/3 of the size asked for


def test_scene_mix_names_each_scene_by_its_crowd():
    from models.policy.train_ppo import MixEnv, parse_mix

    assert parse_mix("playground6:16,circle_crossing10-blind:4,campus") == [
        ("playground", 16, 6, False), ("circle_crossing", 4, 10, True), ("campus", 16, 5, False)]
    env = MixEnv("playground6:2,circle_crossing10-blind:1", seed=0, max_steps=50)
    # --anchor-free names scenes by these labels
    assert env.labels == ["playground6", "playground6", "circle_crossing10-blind"]
    assert env.envs[0].scenes[0].crowd.n == 6 and env.envs[1].scenes[0].crowd.n == 10


def test_anchor_holds_the_policy_to_a_reference_except_on_free_scenes():
    """--anchor: the behaviour-cloning term pulls the action means towards a frozen checkpoint's on
    the scenes it holds, and leaves the scenes in --anchor-free alone."""
    torch = pytest.importorskip("torch")
    from models.policy.train_ppo import ActorCritic, Args, MixEnv, RunningStd, _loop

    layout = ObsLayout()
    scan, other = (torch.from_numpy(x) for x in _inputs(16))

    def gap_after(anchor_free: str) -> tuple[float, float]:
        torch.manual_seed(0)
        model = ActorCritic(layout)
        anchor = ActorCritic(layout)
        anchor.load_state_dict(model.state_dict())
        with torch.no_grad():
            anchor.mu.bias += torch.tensor([0.8, -0.8])  # the reference drives differently everywhere

        def gap() -> float:
            with torch.no_grad():
                d = (model.act_mean(scan, other) - anchor.act_mean(scan, other)) / (torch.exp(anchor.log_std) * anchor.scale)
            return float((d ** 2).sum(1).mean())

        before = gap()
        args = Args(stage1_steps=0, total_steps=4 * 32 * 4, n_steps=32, epochs=2, minibatch=64, max_episode_steps=50,
                    anchor_coef=20.0, anchor_free=anchor_free, checkpoint_every=1e9)
        env = MixEnv("random:4", seed=0, max_steps=50)
        o = env.reset()
        builder = ObservationBuilder(env.num_envs, layout)
        obs = builder.reset(o["scan"], o["goal"], o["vel"])
        state = {"step": 0, "update": 0, "seconds": 0.0, "history": [], "stage": 2, "ret_rms": RunningStd().state()}
        _loop(args, model, torch.optim.Adam(model.parameters(), lr=1e-3), state, RunningStd(),
              lambda stage: (env, builder, obs), lambda s: None, np.random.default_rng(0), anchor.requires_grad_(False))
        return before, gap()

    before, held = gap_after("robots_circle")
    _, free = gap_after("random")
    assert held < 0.5 * before  # pulled towards the reference
    assert free > 0.8 * before  # a free scene is not


def test_shield_in_the_loop_replaces_actions_and_frees_them_from_the_anchor():
    """--shield: the robots drive behind the laser shield during training; the steps where it replaced
    the sampled action are counted, and the anchor leaves them free."""
    torch = pytest.importorskip("torch")
    from models.policy.train_ppo import ActorCritic, Args, MixEnv, RunningStd, _loop, anchor_held

    layout = ObsLayout()

    def rollout(shield: bool) -> dict:
        torch.manual_seed(0)
        model = ActorCritic(layout)
        with torch.no_grad():
            model.mu.bias += torch.tensor([3.0, 0.0])  # straight ahead at full speed, into the crowd
        args = Args(stage1_steps=0, total_steps=64 * 2, n_steps=64, epochs=1, minibatch=64, max_episode_steps=200,
                    shield=shield, shield_penalty=0.5, anchor_coef=1.0, anchor_free="none", checkpoint_every=1e9)
        env = MixEnv("circle_crossing10-blind:2", seed=0, max_steps=200)
        o = env.reset()
        builder = ObservationBuilder(env.num_envs, layout)
        obs = builder.reset(o["scan"], o["goal"], o["vel"])
        state = {"step": 0, "update": 0, "seconds": 0.0, "history": [], "stage": 2, "ret_rms": RunningStd().state()}
        anchor = ActorCritic(layout)
        anchor.load_state_dict(model.state_dict())
        _loop(args, model, torch.optim.Adam(model.parameters()), state, RunningStd(), lambda stage: (env, builder, obs),
              lambda s: None, np.random.default_rng(0), anchor.requires_grad_(False))
        return state

    assert rollout(shield=False)["shielded_frac"] == 0.0
    assert rollout(shield=True)["shielded_frac"] > 0.0  # ten people walking through the robot's path
    shielded = np.array([[False, True, False], [False, False, False]])
    held = anchor_held(["campus", "campus", "robots_circle"], "robots_circle", shielded)
    assert held.tolist() == [[True, False, False], [True, True, False]]
    near = np.array([[False, True, True], [False, False, True]])  # --anchor-near-goal: a near goal is held too
    held = anchor_held(["campus", "campus", "robots_circle"], "robots_circle", shielded, near)
    assert held.tolist() == [[True, False, True], [True, True, True]]


def test_teacher_pulls_the_mean_to_the_shields_action_while_the_robots_drive_alone():
    """--teacher: a shield watches the robots of the named scenes drive alone; where it would replace the
    policy's mean action, the behaviour-cloning term pulls the mean towards its replacement."""
    torch = pytest.importorskip("torch")
    from models.policy.train_ppo import ActorCritic, Args, MixEnv, RunningStd, Teacher, _loop

    layout = ObsLayout()
    mix = "circle_crossing10-blind:2,random:1"

    def headlong() -> ActorCritic:  # straight into the crowd at 0.57 m/s; a tiny std: it drives its mean
        torch.manual_seed(0)
        model = ActorCritic(layout, log_std_init=(-9.0, -9.0))
        with torch.no_grad():
            model.mu.bias += torch.tensor([1.5, 0.0])
        return model

    def start():
        env = MixEnv(mix, seed=0, max_steps=200)
        o = env.reset()
        builder = ObservationBuilder(env.num_envs, layout)
        return env, builder, builder.reset(o["scan"], o["goal"], o["vel"])

    # what the teacher says along the policy's own path; the random scene's robot is not watched
    model, (env, builder, obs) = headlong(), start()
    teacher = Teacher(env, "circle_crossing10-blind", all_round=False)
    speed_teacher = Teacher(env, "circle_crossing10-blind", all_round=False, speed_only=True)
    far_teacher = Teacher(env, "circle_crossing10-blind", all_round=False, min_goal=5.5)
    scans, others, labels = [], [], []
    n_near = 0  # taught steps within 5.5 m of the goal
    for _ in range(120):
        with torch.no_grad():
            mean = model.act_mean(torch.from_numpy(obs["scan"]), torch.from_numpy(obs["other"])).numpy()
        label, taught = teacher.label(env, mean)
        assert not taught[2] and np.array_equal(label[2], mean[2])
        speed_label, _ = speed_teacher.label(env, mean)  # the same shield's speed, the policy's turn
        assert np.array_equal(speed_label[:, 0], label[:, 0]) and np.array_equal(speed_label[:, 1], mean[:, 1])
        far_label, far_taught = far_teacher.label(env, mean)  # the same shield, silent near the goal
        near = env.obs["goal"][:, 0] < 5.5
        assert np.array_equal(far_label[~near], label[~near]) and not far_taught[near].any()
        n_near += int((near & taught).sum())
        scans.append(obs["scan"][taught]), others.append(obs["other"][taught]), labels.append(label[taught])
        o, _, term, trunc, _ = env.step(mean)
        for t in (teacher, speed_teacher, far_teacher):
            t.reset(term | trunc)
        obs = builder.step(o["scan"], o["goal"], o["vel"], term | trunc)
    scan, other, label = (torch.from_numpy(np.concatenate(x)).float() for x in (scans, others, labels))
    assert len(label) >= 20  # ten people walk through its path: the shield would veto it now and then
    assert 0 < n_near < len(label)  # and the far-goal teacher keeps out of some of it

    def gap(m) -> float:
        with torch.no_grad():
            return float((((m.act_mean(scan, other) - label) / m.scale) ** 2).sum(1).mean())

    def trained(coef: float) -> tuple[ActorCritic, dict]:
        """One update on the same 120 steps (the robots drive the same path: the teacher changes nothing)."""
        m = headlong()
        args = Args(stage1_steps=0, total_steps=120 * 3, n_steps=120, epochs=30, minibatch=360, target_kl=0.0,
                    max_episode_steps=200, teacher="circle_crossing10-blind", teacher_coef=coef, lr=1e-3,
                    lr_final=1e-3, checkpoint_every=1e9)
        state = {"step": 0, "update": 0, "seconds": 0.0, "history": [], "stage": 2, "ret_rms": RunningStd().state()}
        run = start()
        _loop(args, m, torch.optim.Adam(m.parameters()), state, RunningStd(), lambda stage: run, lambda s: None,
              np.random.default_rng(0))
        return m, state

    taught_model, state = trained(1.0)
    assert round(state["taught_frac"] * 360) == len(label) and state["shielded_frac"] == 0.0  # drove alone
    assert gap(taught_model) < 0.4 * gap(model)
    assert gap(trained(0.0)[0]) > 0.8 * gap(model)  # PPO alone does not go there


def test_resume_falls_back_to_a_committed_checkpoint(tmp_path):
    pytest.importorskip("torch")
    from models.policy.train_ppo import latest_checkpoint

    run = tmp_path / "run"
    run.mkdir()
    committed = tmp_path / "committed.pt"
    assert latest_checkpoint(run, committed) is None  # nothing anywhere: start fresh
    committed.write_bytes(b"x")
    assert latest_checkpoint(run, committed) == committed
    for step in (5, 12):
        (run / f"ckpt_{step:010d}.pt").write_bytes(b"x")
    assert latest_checkpoint(run, committed) == run / "ckpt_0000000012.pt"  # the run's own come first


def test_learning_rate_schedule():
    pytest.importorskip("torch")
    from models.policy.train_ppo import Args, learning_rate

    assert learning_rate(Args(lr=3e-4, lr_final=3e-4), 12_000_000) == 3e-4  # lr_final = lr: constant
    a = Args(lr=3e-4, lr_final=3e-5, anneal_from=1_000_000, total_steps=3_000_000)
    assert learning_rate(a, 0) == 3e-4 and learning_rate(a, 1_000_000) == 3e-4
    assert learning_rate(a, 2_000_000) == pytest.approx(1.65e-4)
    assert learning_rate(a, 3_000_000) == pytest.approx(3e-5) and learning_rate(a, 9_000_000) == pytest.approx(3e-5)


def test_committed_policy_loads():
    if not COMMITTED.exists():
        pytest.skip("models/policy/policy.npz not exported yet")
    pol = Policy.load(COMMITTED)
    assert pol.layout.beams == 512 and pol.layout.frames == 3
    assert pol.p["conv1.weight"].shape == (32, 3, 5) and pol.p["fc2.weight"].shape == (128, 260)
    env = VecEnv(VecEnvConfig(scenario="random", num_robots=4))
    obs = env.reset(seed=0)
    b = ObservationBuilder(4, pol.layout)
    x = b.reset(obs["scan"], obs["goal"], obs["vel"])
    for _ in range(3):
        a = pol.predict_batch(x)
        assert a.shape == (4, 2) and np.isfinite(a).all()
        obs, *_ = env.step(a)
        x = b.step(obs["scan"], obs["goal"], obs["vel"])
    v, w = pol.predict({k: x[k][:1] for k in x})
    assert 0.0 <= v <= 0.7 and abs(w) <= 1.8


def test_within_reach_slows_only_where_the_goal_is_inside_the_turning_circle():
    a = np.tile(np.float32([0.7, 1.2]), (4, 1))
    out = within_reach(a, dist=[0.4, 0.4, 5.0, 0.4], bearing=[math.pi / 2, 0.0, math.pi / 2, -2.5], w_max=1.8)
    # abeam at 0.4 m the forward arc through the goal has radius 0.2: at most 1.8 * 0.2 m/s
    np.testing.assert_allclose(out[:, 0], [0.36, 0.7, 0.7, 1.8 * 0.4 / (2 * math.sin(2.5))], rtol=1e-5)
    np.testing.assert_array_equal(out[:, 1], a[:, 1])  # the turn is the policy's


def _free_space_arrivals(act, layout, dist, bearing, v0, seconds=20.0):
    """Seconds to come within 0.3 m of a goal at (dist, bearing) in free space (nan: never), driving act(x)
    on the simulator's Turtlebot from forward speed v0."""
    from services.sim.robot import RobotConfig, accelerate, clip_command, integrate

    n, rc = len(dist), RobotConfig()
    pose, vel = np.zeros((n, 3)), np.tile([v0, 0.0], (n, 1))
    goal = np.stack([dist * np.cos(bearing), dist * np.sin(bearing)], 1)
    scan = np.full((n, layout.beams), layout.range_max, np.float32)  # nothing in sight
    b = ObservationBuilder(n, layout)
    x = b.reset(scan, goal_in_robot_frame(pose, goal), vel)
    arrived = np.full(n, np.nan)
    for t in range(int(seconds / 0.1)):
        vel = accelerate(vel, clip_command(act(x), rc), rc, 0.1)
        pose = integrate(pose, vel, 0.1)
        polar = goal_in_robot_frame(pose, goal)
        arrived[np.isnan(arrived) & (polar[:, 0] < 0.3)] = (t + 1) * 0.1
        x = b.step(scan, polar, vel)
    return arrived


def test_the_committed_policy_reaches_goals_close_at_its_side():
    """The network alone circles goals within 0.8 m at its side or behind it; with within_reach it
    reaches every one of them (nineteenth session)."""
    if not COMMITTED.exists():
        pytest.skip("models/policy/policy.npz not exported yet")
    pol = Policy.load(COMMITTED)
    grid = np.meshgrid(np.linspace(0.35, 1.5, 12), np.linspace(-math.pi, math.pi, 24, endpoint=False))
    dist, bearing = (g.ravel() for g in grid)
    for v0 in (0.0, 0.7):
        network = _free_space_arrivals(lambda x: pol.mean(x["scan"], x["other"]), pol.layout, dist, bearing, v0)
        reached = _free_space_arrivals(pol.predict_batch, pol.layout, dist, bearing, v0)
        assert np.isnan(network).sum() > 20  # the network alone never gets there from these
        assert not np.isnan(reached).any(), (dist[np.isnan(reached)], bearing[np.isnan(reached)])
        assert np.nanmedian(reached) < 3.0  # and no dawdling on the way


def test_committed_checkpoint_is_the_committed_policy():
    """`--resume` on a fresh machine starts from models/policy/checkpoint.pt: it must hold the very
    network that policy.npz ships."""
    pytest.importorskip("torch")
    from services.policy_eval.eval import load_policy

    ck = ROOT / "models" / "policy" / "checkpoint.pt"
    if not (COMMITTED.exists() and ck.exists()):
        pytest.skip("no committed policy yet")
    shipped, resumed = Policy.load(COMMITTED), load_policy(ck)
    assert shipped.meta["step"] == resumed.meta["step"]
    for k in shipped.p:
        np.testing.assert_array_equal(shipped.p[k], resumed.p[k])


def test_training_checkpoints_load_from_outside_the_repository(tmp_path):
    """`snhi eval-policy --policy CKPT.pt` rebuilds the network with models.policy.train_ppo, so the
    installed package must carry models/ too, not only a checkout run from its root."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", "import models.policy.train_ppo"], cwd=tmp_path,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("name", ["stop", "orca", "orca-laser", "orca-laser-360", "policy", "shield", "shield-360"])
def test_eval_controllers_run(name, tmp_path):
    from services.policy_eval import eval as ev

    if name in ("policy", "shield", "shield-360"):
        torch = pytest.importorskip("torch")  # noqa: F841
        from models.policy.train_ppo import export_policy

        path = tmp_path / "p.npz"
        export_policy(_torch_model(), path)
        ctrl = ev.make_controller(name, argparse.Namespace(policy=path, shield_set={}))
        if name == "shield-360":
            ev.evaluate(ctrl, "circle_crossing5", episodes=1, seed=0, max_steps=2)
            assert ctrl.shield.all_round and len(ctrl.shield.angles) == 1022
    else:
        ctrl = ev.make_controller(name, argparse.Namespace(stop_distance=0.5))
    r = ev.evaluate(ctrl, "circle_crossing5", episodes=3, seed=0, max_steps=60)
    assert r["episodes"] >= 3 - 0 and abs(r["success"] + r["collision"] + r["timeout"] - 1.0) < 1e-9
    assert math.isnan(r["min_person_dist"]) or r["min_person_dist"] > -1.0
    assert 0.0 <= r["close_frac"] <= 1.0


def test_eval_laser_noise_reaches_the_simulated_lasers(monkeypatch):
    from services.policy_eval import eval as ev

    envs = []

    class Recorded(ev.VecEnv):
        def __init__(self, cfg):
            super().__init__(cfg)
            envs.append(self)

    monkeypatch.setattr(ev, "VecEnv", Recorded)
    ev.evaluate(ev.StopController(), "circle_crossing5", episodes=1, seed=0, max_steps=5, laser_noise=0.03)
    scene = envs[0].scenes[0]
    twice = [scene.scan(0), scene.scan(0)]  # the same pose scanned twice: the hits differ by the noise
    hit = twice[0] < scene.laser.config.range_max
    assert hit.any() and 0.02 < np.std(twice[0][hit] - twice[1][hit]) / np.sqrt(2) < 0.04
    rear = [scene.scan(0, rear=True), scene.scan(0, rear=True)]
    assert not np.array_equal(*rear)


def test_oracle_shield_diagnostics_run_and_the_future_needs_own_crowd_streams(tmp_path):
    pytest.importorskip("torch")
    from models.policy.train_ppo import export_policy
    from services.policy_eval import eval as ev

    path = tmp_path / "p.npz"
    export_policy(_torch_model(), path)
    future = ev.OracleShieldController(Policy.load(path), knows="future")
    with pytest.raises(ValueError, match="own-crowd-streams"):
        ev.evaluate(future, "campus", episodes=2, seed=0, max_steps=20)
    for ctrl in (ev.OracleShieldController(Policy.load(path), knows="now"), future,
                 ev.OracleShieldController(Policy.load(path), knows="intent"), ev.TrueTrackController(Policy.load(path))):
        r = ev.evaluate(ctrl, "campus", episodes=4, seed=0, max_steps=40, own_crowd_streams=True)
        assert r["episodes"] == 4 and abs(r["success"] + r["collision"] + r["timeout"] - 1.0) < 1e-9
    assert future.forecasts  # it did forecast the crowd


def test_sensed_orca_crosses_the_circle_on_laser_tracks_alone():
    """ORCA fed only by the laser tracker still gets the robots across a crowd, without collisions."""
    from services.policy_eval import eval as ev

    ctrl = ev.SensedOrcaController()
    r = ev.evaluate(ctrl, "circle_crossing5", episodes=10, seed=0, max_steps=250)
    assert r["success"] >= 0.8 and r["collision"] == 0.0
    assert sum(len(t.pos) for t in ctrl.tracker.tracks) > 0  # it did see people and robots


def test_sensed_orca_is_reproducible():
    """The same seed gives the same episodes: the number of tracks changes every step, and pyrvo's
    clear_agents (used before) left its agent tree on freed agents, so runs differed."""
    from services.policy_eval import eval as ev

    runs = [ev.evaluate(ev.SensedOrcaController(), "lab", episodes=8, seed=0, max_steps=150) for _ in range(2)]
    for key in ("success", "collision", "time_to_goal", "path_length", "min_person_dist", "close_frac"):
        assert runs[0][key] == runs[1][key] or (math.isnan(runs[0][key]) and math.isnan(runs[1][key]))


def test_episodes_are_shared_out_by_slot_not_by_when_they_end():
    """Each slot ran ceil(episodes / robots) and the last to end were cut: the long ones and the
    timeouts (a review: 4 timeouts of 90 s dropped from the campus's default 100)."""
    import collections

    from services.policy_eval import eval as ev

    rows, _ = ev.seed_rows(ev.StopController(), "circle_crossing5", episodes=13, seed=0, max_steps=60)
    assert collections.Counter(r["slot"] for r in rows) == {i: 2 if i < 3 else 1 for i in range(10)}


def test_path_and_nearest_person_count_the_episodes_last_step():
    """The done step's move and state were lost to the reset: paths 7.68 m where 7.70 m is the least
    possible, and a collision with a person never read as contact (a review)."""
    from services.policy_eval import eval as ev

    rows, _ = ev.seed_rows(ev.StopController(), "circle_crossing5", episodes=10, seed=0, max_steps=250)
    done = [r["path"] for r in rows if r["success"]]
    assert done and min(done) >= 8.0 - 0.3  # start and goal 8 m apart, arrival within 0.3 m
    rows, _ = ev.seed_rows(ev.StopController(), "circle_crossing10", episodes=20, seed=0, max_steps=250,
                           invisible=True)
    hits = sorted(r["min_person"] for r in rows if r["hit_what"] == "person")
    assert hits and hits[len(hits) // 2] < 0.0  # most overlap at the end (contact is judged within the step)


def test_orca_gives_a_seed_its_own_figures_whatever_it_ran_before():
    from services.policy_eval import eval as ev

    ctrl = ev.OrcaController()
    first, again = (ev.evaluate(ctrl, "circle_crossing10", episodes=10, seed=1, max_steps=250, invisible=True)
                    for _ in range(2))
    assert first["success"] > 0
    assert all(first[k] == again[k] for k in ("success", "collision", "time_to_goal", "min_person_dist"))


def test_seeds_pool_their_episodes():
    """Several seeds: each runs its own episodes, and the pooled rates are their episode-weighted mean."""
    from services.policy_eval import eval as ev

    one = [ev.evaluate(ev.StopController(), "circle_crossing5", episodes=10, seed=sd, max_steps=80) for sd in (0, 1)]
    both = ev.evaluate(ev.StopController(), "circle_crossing5", episodes=10, seed=[0, 1], max_steps=80)
    assert both["episodes"] == 20
    for key in ("success", "collision", "timeout"):
        assert both["per_seed"][0][key] == one[0][key] and both["per_seed"][1][key] == one[1][key]
        assert abs(both[key] - (one[0][key] + one[1][key]) / 2) < 1e-12


def test_eval_cli_markdown(tmp_path):
    import argparse

    from services.policy_eval import eval as ev

    p = argparse.ArgumentParser()
    ev.add_args(p)
    args = p.parse_args(["--controllers", "stop", "--scenarios", "circle_crossing5", "--episodes", "2",
                         "--max-steps", "40", "--markdown", str(tmp_path / "t.md"), "--json", str(tmp_path / "t.json")])
    assert ev.run(args) == 0
    assert "| circle_crossing5 | stop |" in (tmp_path / "t.md").read_text()


def test_eval_jobs_give_the_results_of_one_process(tmp_path):
    """--jobs N runs each (scenario, controller, seed) in a worker process: the same episodes, so the
    same figures as one process, to the last bit (only the seconds differ)."""
    from services.policy_eval import eval as ev

    p = argparse.ArgumentParser()
    ev.add_args(p)
    out = {}
    for jobs in (1, 2):
        args = p.parse_args(["--controllers", "stop,orca", "--scenarios", "circle_crossing5,lab", "--seed", "0,1",
                             "--episodes", "10", "--max-steps", "150", "--world-max-steps", "60", "--jobs", str(jobs),
                             "--json", str(tmp_path / f"{jobs}.json")])
        assert ev.run(args) == 0
        out[jobs] = json.loads((tmp_path / f"{jobs}.json").read_text())
        for per in out[jobs]["results"].values():
            for r in per.values():
                assert r.pop("seconds") > 0
    assert out[1]["results"]["lab"]["stop"]["per_seed"].keys() == {"0", "1"}
    assert out[1]["results"]["circle_crossing5"]["orca"]["success"] > 0.5  # episodes that end, with times and paths
    assert out[1] == out[2]


def test_rates_come_with_wilson_intervals():
    from services.policy_eval.eval import wilson

    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)  # the textbook value
    lo, hi = wilson(22, 400)  # the committed policy's campus collisions on seed 0
    assert lo < 22 / 400 < hi and (lo, hi) == pytest.approx((0.0366, 0.0819), abs=1e-4)
    assert wilson(40, 400)[1] - wilson(40, 400)[0] > wilson(400, 4000)[1] - wilson(400, 4000)[0]


def test_shield_set_reaches_the_shield_and_rejects_unknown_fields():
    """`eval-policy --shield-set` changes ShieldConfig fields of the shield controllers (experiments)."""
    import argparse

    from services.policy_eval import eval as ev
    from services.sim.vec_env import VecEnv, VecEnvConfig

    parser = argparse.ArgumentParser()
    ev.add_args(parser)
    args = parser.parse_args(["--shield-set", "hesitant_speed=0.6,min_age=2", "--policy", str(COMMITTED)])
    assert args.shield_set == {"hesitant_speed": 0.6, "min_age": 2} and isinstance(args.shield_set["min_age"], int)
    with pytest.raises(argparse.ArgumentTypeError, match="ShieldConfig field"):
        ev.shield_settings("no_such_field=1")
    if not COMMITTED.exists():
        pytest.skip("no committed policy yet")
    ctrl = ev.make_controller("shield", args)
    env = VecEnv(VecEnvConfig(scenario="circle_crossing", people=2, num_robots=2))
    ctrl.reset(env, env.reset(seed=0))
    cfg = ctrl.shield.cfg
    assert (cfg.hesitant_speed, cfg.min_age, cfg.radius) == (0.6, 2, env.config.robot.radius)  # the robot's own fields kept


def test_collisions_that_find_the_robot_standing_are_counted_apart():
    """`collision_still`: the share of episodes that ended with something running into a robot that
    stood (it cannot back away). A robot parked in the middle of a blind crowd is run into; one that
    drives straight through never stands. `collision_blind`: those with a person blind to the robot."""
    from services.policy_eval import eval as ev

    class ParkInTheMiddle:
        def reset(self, env, obs):
            self.start = obs["goal"][:, 0].copy()

        def act(self, env, obs):
            v = np.where(obs["goal"][:, 0] > self.start / 2, 0.5, 0.0)
            return np.stack([v, np.zeros(env.num_envs)], 1)

        def observe(self, env, obs, done):
            self.start = np.where(done, obs["goal"][:, 0], self.start)

    parked = ev.evaluate(ParkInTheMiddle(), "circle_crossing5", episodes=10, seed=0, max_steps=150, invisible=True)
    assert 0 < parked["collision_still"] <= parked["collision"]
    # nobody sees the robot here, so every person it met was blind to it
    assert parked["collision_blind"] == parked["collisions_with"]["person"] / parked["episodes"] > 0
    driving = ev.evaluate(ev.StopController(stop_distance=0.0), "circle_crossing5", episodes=10, seed=0,
                          max_steps=150, invisible=True)
    assert driving["collision"] > 0 and driving["collision_still"] == 0
