"""How well the localizer holds the robot's pose: a drive through a world, scored against the truth.

    python -m services.localizer.evaluate --world campus --places fountain,cafe,library --seed 0

The simulated robot drives to each place in turn (a carrot on the shortest route, steered on the
true pose: this measures localisation, not navigation), among the world's people, with drifting
wheel odometry (services/sim/odometry.py). At every scan (10 Hz) the filter is given the wheel
odometry and the scan, and two poses are set against the truth: the filter's, and dead reckoning
(the wheel odometry from the known start, what the robot would have without the localizer).
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from services.localizer.mcl import MclConfig
from services.localizer.simulated import SimulatedLocalizer
from services.sim.odometry import WheelNoise
from services.sim.routes import RouteMap
from services.sim.simulation import SimConfig, Simulation
from shared.poses import compose

SCAN_PERIOD = 0.1  # s, as `snhi sim` publishes it


def _errors(est, truth) -> tuple[float, float]:
    return math.hypot(est[0] - truth[0], est[1] - truth[1]), abs((est[2] - truth[2] + math.pi) % (2 * math.pi) - math.pi)


def drive(world: str, places: list[str], seed: int = 0, people: bool = True, config: MclConfig = MclConfig(),
          wheel: WheelNoise = WheelNoise(), use_rear: bool = True, max_time: float = 240.0) -> dict:
    sim = Simulation(world, seed=seed, config=SimConfig(camera_enabled=False, people=people, wheel=wheel))
    try:
        occ = sim.world.static_occupancy
        routes = RouteMap(occ.distance_field(), occ.resolution, occ.origin, clearance=0.35)
        start = sim.robot_pose
        loc = SimulatedLocalizer(sim, config, seed=seed, use_rear=use_rear)
        steps_per_scan = round(SCAN_PERIOD / sim.config.dt)
        rows, update_s, step = [], [], 0
        for name in places:
            goal = np.asarray(sim.world.place(name).xy, np.float64)
            field = routes.field(goal)
            t_end = sim.time + max_time
            while sim.time < t_end:
                x, y, yaw = sim.robot_pose
                if math.hypot(*(goal - (x, y))) < 0.4:
                    break
                cx, cy = field.carrot((x, y), 1.0)
                turn = (math.atan2(cy - y, cx - x) - yaw + math.pi) % (2 * math.pi) - math.pi
                sim.step(0.5 * max(0.0, math.cos(turn)) ** 2, float(np.clip(2.0 * turn, -1.5, 1.5)))
                step += 1
                if step % steps_per_scan:
                    continue
                t0 = time.perf_counter()
                if loc.update():
                    update_s.append(time.perf_counter() - t0)
                truth, odom = sim.robot_pose, loc.wheel_pose()
                rows.append((*_errors(loc.pose(), truth), *_errors(compose(start, odom), truth), loc.mcl.spread()))
        e = np.asarray(rows)
        pct = lambda col, q: round(float(np.percentile(e[:, col], q)), 3)  # noqa: E731
        return {"world": world, "places": places, "seed": seed, "people": people, "sim_time_s": round(sim.time, 1),
                "scans": len(rows), "filter_updates": loc.mcl.updates, "collisions": sim.collisions,
                "localizer": {"median_m": pct(0, 50), "p95_m": pct(0, 95), "max_m": pct(0, 100),
                              "heading_median_deg": round(math.degrees(np.median(e[:, 1])), 2),
                              "heading_max_deg": round(math.degrees(e[:, 1].max()), 2),
                              "spread_median_m": pct(4, 50), "spread_max_m": pct(4, 100)},
                "dead_reckoning": {"median_m": pct(2, 50), "p95_m": pct(2, 95), "max_m": pct(2, 100),
                                   "final_m": round(float(e[-1, 2]), 3),
                                   "heading_max_deg": round(math.degrees(e[:, 3].max()), 2)},
                "update_ms_median": round(1e3 * float(np.median(update_s)), 3) if update_s else None}
    finally:
        sim.close()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="campus")
    parser.add_argument("--places", default="fountain,cafe,library,playground")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-people", action="store_true")
    args = parser.parse_args(argv)
    print(json.dumps(drive(args.world, args.places.split(","), args.seed, people=not args.no_people), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
