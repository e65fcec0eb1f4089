"""Simulator throughput: python tests/bench/bench_sim.py  (or import and call run()).

- sim steps/s: campus, 20 people (its shipped crowd trimmed to 20), one laser scan per step
- RGB-D frames/s at 320x240: colour + depth + instance ids together, campus, 20 people
- vectorised RL env robot-steps/s with 16 robots (random scenes, and campus)
- the campus route guidance: one goal's distance field, against relaxing every cell in each sweep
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


def bench_sim_steps_no_laser(seconds: float = 2.0) -> float:
    """The same loop without the scan: what the laser costs."""
    from services.sim import SimConfig, Simulation
    sim = Simulation(_campus_20(), seed=0, config=SimConfig(camera_enabled=False))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        sim.step(0.4, 0.2 * np.sin(n * 0.01))
        n += 1
    return n / (time.perf_counter() - t0)


def bench_route_field(goals: int) -> tuple[float, float]:
    """Seconds per campus route field (a new goal), frontier relaxation and every-cell sweeps."""
    from services.sim.routes import RouteMap, _path_lengths
    from shared.world import load_world
    from tests.test_sim_routes import _sweep_every_cell
    occ = load_world("campus").static_occupancy
    free = RouteMap(occ.distance_field(), occ.resolution, occ.origin, clearance=0.28).free
    cells = [tuple(c) for c in np.argwhere(free)[np.random.default_rng(0).integers(free.sum(), size=goals)]]
    times = []
    for fn in (_path_lengths, _sweep_every_cell):
        t0 = time.perf_counter()
        for c in cells:
            fn(free, c)
        times.append((time.perf_counter() - t0) / goals)
    return times[0], times[1]


def run(quick: bool = False) -> dict:
    seconds, frames, steps = (1.0, 15, 50) if quick else (3.0, 60, 200)
    with_laser, without = bench_sim_steps(seconds), bench_sim_steps_no_laser(seconds / 2)
    fps = bench_rgbd(frames)
    realtime = 1 / 0.05  # the simulator's default dt
    rows = [
        {"metric": "sim steps/s, campus, 20 people, a 512-beam scan each step", "value": f"{with_laser:,.0f}",
         "baseline": f"{with_laser / realtime:.0f}x real time; without the scan {without:,.0f}/s",
         "target": ">= 1,000", "ok": with_laser >= 1000},
        {"metric": "RGB-D frames/s, 320x240, colour + depth + instance masks", "value": f"{fps:.1f}",
         "baseline": f"{fps / 5:.1f}x the 5 Hz the dataflow publishes", "target": ">= 30", "ok": fps >= 30},
    ]
    for scenario, kw in (("random", {}), ("campus", {}), ("circle_crossing", {"people": 10})):
        rate = bench_vec_env(scenario, steps, **kw)
        rows.append({"metric": f"RL env robot-steps/s, 16 robots, {scenario}", "value": f"{rate:,.0f}",
                     "baseline": "", "target": "", "ok": None})
    frontier, sweeps = bench_route_field(3 if quick else 10)
    rows.append({"metric": "campus route field, one goal (180 x 250 cells of 0.2 m)", "value": f"{frontier * 1e3:.0f} ms",
                 "baseline": f"relaxing every cell in each sweep: {sweeps * 1e3:.0f} ms (ratio {sweeps / frontier:.1f})",
                 "target": "", "ok": None})
    return {"title": "Simulator: physics + laser, camera, RL environment (CPU, software GL)", "rows": rows,
            "notes": "Rendering is MuJoCo 4 on EGL with llvmpipe (no GPU); shadows and anti-aliasing are off "
                     "(18 fps with MuJoCo's defaults, measured when the renderer was written)."}


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
