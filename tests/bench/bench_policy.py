"""The RL collision-avoidance policy: inference time per control step (one robot) in numpy on one
thread against torch on one thread, and PPO training throughput in environment steps per second."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from shared.policy import ObservationBuilder, Policy

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = ROOT / "models" / "policy" / "policy.npz"


def _time(fn, n: int) -> float:
    """Median seconds per call over n calls (after a short warm-up)."""
    for _ in range(min(20, n)):
        fn()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def run(quick: bool = False) -> dict:
    import torch
    from threadpoolctl import threadpool_limits

    from models.policy.train_ppo import ActorCritic, Args, export_policy, train
    from shared.policy import ObsLayout

    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = ActorCritic(ObsLayout()).eval()
    if COMMITTED.exists():
        pol = Policy.load(COMMITTED)
        _load_into(model, pol)
        src = "the committed models/policy/policy.npz"
    else:
        pol = export_policy(model, None)
        src = "a freshly initialised network"
    rng = np.random.default_rng(0)
    builder = ObservationBuilder(1, pol.layout)
    scan = rng.uniform(0.2, 6.0, (1, 512)).astype(np.float32)
    goal, vel = np.array([[4.0, 0.3]], np.float32), np.array([[0.5, 0.1]], np.float32)
    builder.reset(scan, goal, vel)
    n = 200 if quick else 2000
    with threadpool_limits(1):
        t_np = _time(lambda: pol.predict(builder.step(scan, goal, vel)), n)
        x = builder.step(scan, goal, vel)
        t_np_net = _time(lambda: pol.predict(x), n)
    ts, to = torch.from_numpy(x["scan"]), torch.from_numpy(x["other"])

    def torch_step():
        with torch.no_grad():
            a = model.act_mean(ts, to)
        return float(a[0, 0]), float(a[0, 1])

    t_torch = _time(torch_step, n)
    with torch.no_grad():
        diff = float(np.abs(model.act_mean(ts, to).numpy() - pol.mean(x["scan"], x["other"])).max())

    with threadpool_limits(1):
        t_shield, shield_acts, shield_steps = _time_shield(pol, n)
        t_round, round_acts, _ = _time_shield(pol, n, all_round=True)

    # training throughput: a few PPO updates of the stage-1 recipe (32 robots in random scenes)
    with tempfile.TemporaryDirectory() as d:
        robots, n_steps, updates = (16, 32, 2) if quick else (32, 128, 3)
        args = Args(stage1=f"random:{robots}", total_steps=robots * n_steps * updates, n_steps=n_steps,
                    run_dir=f"{d}/run", export=None, curves=None, minibatch=1024 if not quick else 256)
        log: list[str] = []
        t = time.perf_counter()
        out = train(args, log=log.append)
        train_s = time.perf_counter() - t
        hist = out["state"]["history"]
        sps = out["state"]["step"] / train_s
        env_frac = hist[-1]["env_frac"] if hist else float("nan")
    rows = [
        {"metric": "policy step, numpy 1 thread (obs building + forward)", "value": f"{t_np * 1e6:.0f} µs",
         "baseline": f"torch 1 thread forward: {t_torch * 1e6:.0f} µs", "target": "< 1000 µs", "ok": t_np < 1e-3},
        {"metric": "policy forward only, numpy 1 thread", "value": f"{t_np_net * 1e6:.0f} µs",
         "baseline": f"torch {t_torch * 1e6:.0f} µs", "target": "", "ok": None},
        {"metric": "numpy vs torch max |action difference|", "value": f"{diff:.1e}", "baseline": "",
         "target": "< 1e-5", "ok": diff < 1e-5},
        {"metric": "safety shield step, one robot, 3 people walking at it (observe + filter)",
         "value": f"{t_shield * 1e6:.0f} µs", "baseline": f"policy step above: {t_np * 1e6:.0f} µs "
         f"(ratio {t_shield / t_np:.1f}); it replaced {shield_acts} of {shield_steps} actions", "target": "", "ok": None},
        {"metric": "safety shield step seeing all round (front + rear laser, 1022 beams), same scene",
         "value": f"{t_round * 1e6:.0f} µs", "baseline": f"front laser only: {t_shield * 1e6:.0f} µs "
         f"(ratio {t_round / t_shield:.2f}); it replaced {round_acts} of {shield_steps} actions", "target": "", "ok": None},
        {"metric": f"PPO training throughput ({robots} robots, random scenes, 1 torch thread)",
         "value": f"{sps:.0f} env steps/s", "baseline": f"{env_frac:.0%} of the time in the environment",
         "target": "", "ok": None},
    ]
    notes = (f"Inference on {src}; median over {n} calls. Training throughput includes the environment "
             f"(VecEnv, laser) and the PPO update ({args.epochs} epochs, minibatch {args.minibatch}); the "
             f"machine is shared, so this is a lower bound. OPENBLAS limited to 1 thread via threadpoolctl "
             f"(OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}).")
    return {"title": "RL collision-avoidance policy", "rows": rows, "notes": notes}


def _time_shield(pol: Policy, n: int, all_round: bool = False) -> tuple[float, int, int]:
    """Median seconds of one shield step on real scans (a corridor, three people walking at a waiting
    robot), and how many of the steps' actions it replaced; all_round: with a rear laser's scan too."""
    from services.sim.laser import Laser, LaserConfig, rear_half
    from shared.shield import LaserShield

    front = LaserConfig(fov=pol.layout.fov)
    lasers = [(Laser(front), 0.0)] + ([(Laser(rear_half(front)), np.pi)] if all_round else [])  # (laser, its mount's yaw)
    walls = np.array([[-1.0, -2.0, 8.0, -2.0], [-1.0, 2.0, 8.0, 2.0]])
    start = np.array([[5.0, -1.5, -0.6, 0.3], [4.0, 1.2, -0.8, -0.2], [6.0, 0.0, -1.0, 0.0]])
    frames = [np.concatenate([laser.scan((0.0, 0.0, 0.0), walls, np.c_[start[:, :2] + start[:, 2:] * 0.1 * (k % 40),
                                                                       np.full(3, 0.25)]) for laser, yaw in lasers])
              for k in range(40)]
    shield = LaserShield(1, np.concatenate([laser.angles + yaw for laser, yaw in lasers]))
    k = [0]
    act, vel, pose = np.array([[0.0, 0.0]]), np.zeros((1, 2)), np.zeros((1, 3))

    def step():
        i = k[0] % len(frames)
        if i == 0:
            shield.reset()
        shield.observe(frames[i][None], pose)
        shield.filter(act, vel)
        k[0] += 1

    return _time(step, n), int(shield.interventions.sum()), k[0]


def _load_into(model, pol: Policy) -> None:
    import torch

    t = model.trunk
    mods = {"conv1": t.conv1, "conv2": t.conv2, "fc1": t.fc1, "fc2": t.fc2, "mu": model.mu}
    with torch.no_grad():
        for name, m in mods.items():
            m.weight.copy_(torch.from_numpy(pol.p[f"{name}.weight"]))
            m.bias.copy_(torch.from_numpy(pol.p[f"{name}.bias"]))
        model.log_std.copy_(torch.from_numpy(pol.p["log_std"]))


if __name__ == "__main__":
    r = run(quick=True)
    for row in r["rows"]:
        print(row)
    print(r["notes"])
