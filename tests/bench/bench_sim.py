"""Simulator throughput: python tests/bench/bench_sim.py  (or import and call run()).

- sim steps/s: campus, 20 people (its shipped crowd trimmed to 20), one laser scan per step
- RGB-D frames/s at 320x240: colour + depth + instance ids together, campus, 20 people
- vectorised RL env robot-steps/s with 16 robots (random scenes, and campus)
"""

from __future__ import annotations

import dataclasses
import json
import time

import numpy as np


def _campus_20():
    from shared.world import load_world
    w = load_world("campus")
    groups, left = [], 20
    for g in w.pedestrians:
        n = min(g.count, left)
        left -= n
        groups.append(dataclasses.replace(g, count=n))
    w.pedestrians = groups
    return w


def bench_sim_steps(seconds: float = 3.0) -> float:
    from services.sim import SimConfig, Simulation
    sim = Simulation(_campus_20(), seed=0, config=SimConfig(camera_enabled=False))
    assert len(sim.people()) == 20
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        sim.step(0.4, 0.2 * np.sin(n * 0.01))
        sim.scan()
        n += 1
    return n / (time.perf_counter() - t0)


def bench_rgbd(frames: int = 60) -> float:
    from services.sim import Simulation
    sim = Simulation(_campus_20(), seed=0)
    sim.render_rgbd()  # builds the scene and GL context
    t0 = time.perf_counter()
    for i in range(frames):
        sim.step(0.4, 0.3)
        sim.render_rgbd()
    fps = frames / (time.perf_counter() - t0)
    sim.close()
    return fps


def bench_vec_env(scenario: str, steps: int = 200, **kw) -> float:
    from services.sim.vec_env import VecEnv, VecEnvConfig
    env = VecEnv(VecEnvConfig(scenario=scenario, num_robots=16, **kw))
    obs = env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        g = obs["goal"]
        a = np.stack([np.clip(g[:, 0], 0, 0.7) * (np.abs(g[:, 1]) < 0.8), np.clip(2 * g[:, 1], -1.8, 1.8)], 1)
        obs = env.step(a)[0]
    return steps * 16 / (time.perf_counter() - t0)


def run() -> dict:
    return {
        "sim_steps_per_s_20_people_with_laser": round(bench_sim_steps(), 1),
        "rgbd_fps_320x240": round(bench_rgbd(), 1),
        "vec_env_robot_steps_per_s_16_robots_random": round(bench_vec_env("random"), 1),
        "vec_env_robot_steps_per_s_16_robots_campus": round(bench_vec_env("campus"), 1),
        "vec_env_robot_steps_per_s_16_robots_circle_crossing_10": round(bench_vec_env("circle_crossing", people=10), 1),
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
