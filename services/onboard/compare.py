"""Which controller should drive? Run the whole navigator (`core.step`) against the simulator, with
people, from each world's start to several places, once per controller, and print a table.

    python -m services.onboard.compare [--controllers policy pursuit] [--max-seconds 75]
"""

from __future__ import annotations

import argparse
import math

from services.onboard import core
from services.sim.simulation import SimConfig, Simulation
from shared import messages as m
from shared.world import load_world

ROUTES = {"campus": ["fountain", "cafe", "table area", "library", "playground", "bus stop"],
          "lab": ["laboratory", "restaurant", "lift", "hall"]}


def run_once(world, place: str, controller: str, max_seconds: float, seed: int = 0) -> dict:
    sim = Simulation(world, seed, SimConfig(camera_enabled=False))
    st = core.make_state(world.static_occupancy, core.NavConfig(controller=controller))
    goal = world.semantic[place].xy
    st, _ = core.step(st, core.Inputs(now=0.0, task=m.Task(task_id="cmp", revision=1, goal_place=place,
                                                              goal_xy=list(goal), stamp=0.0)))
    lz = sim.laser
    while sim.time < max_seconds and st.mode not in (m.State.ARRIVED, m.State.FAILED):
        t, (x, y, yaw), (v, w) = sim.time, sim.robot_pose, sim.robot_velocity
        scan = m.LaserScan(angle_min=lz.angle_min, angle_increment=lz.angle_increment, range_max=lz.range_max,
                           ranges=sim.scan(), stamp=t)
        st, _ = core.step(st, core.Inputs(now=t, scan=scan, odom=m.Odometry(x=x, y=y, yaw=yaw, v=v, w=w, stamp=t)))
        st, out = core.step(st, core.Inputs(now=t, tick=True))
        for _ in range(2):  # 10 Hz control, 20 Hz simulation
            sim.step(out.cmd.v, out.cmd.w)
    return {"arrived": st.mode == m.State.ARRIVED, "time": sim.time, "collisions": sim.collisions,
            "left": math.dist(sim.robot_pose[:2], goal)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controllers", nargs="+", default=["policy", "pursuit"])
    p.add_argument("--max-seconds", type=float, default=75.0)
    args = p.parse_args(argv)
    totals = {c: [0, 0.0, 0] for c in args.controllers}
    print("| world | place | " + " | ".join(args.controllers) + " |")
    print("|---|---|" + "---|" * len(args.controllers))
    for name, places in ROUTES.items():
        world = load_world(name)
        for place in places:
            cells = []
            for c in args.controllers:
                r = run_once(world, place, c, args.max_seconds)
                totals[c][0] += r["arrived"]
                totals[c][1] += r["time"] if r["arrived"] else 0.0
                totals[c][2] += r["collisions"]
                cells.append(f"{'arrived' if r['arrived'] else 'not there'} {r['time']:.1f} s, {r['collisions']} coll.")
            print(f"| {name} | {place} | " + " | ".join(cells) + " |", flush=True)
    n = sum(len(v) for v in ROUTES.values())
    print("\n" + "; ".join(f"{c}: {a}/{n} arrived, {t:.0f} s in all, {k} collisions" for c, (a, t, k) in totals.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
