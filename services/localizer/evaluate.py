"""How well the localizer holds the robot's pose: a drive through a world, scored against the truth.

    python -m services.localizer.evaluate --world campus --places fountain,cafe,library --seed 0

The simulated robot drives to each place in turn (a carrot on the shortest route, steered on the
true pose: this measures localisation, not navigation), among the world's people, with drifting
wheel odometry (services/sim/odometry.py). At every scan (10 Hz) the filter is given the wheel
odometry and the scan, and two poses are set against the truth: the filter's, and dead reckoning
(the wheel odometry from the known start, what the robot would have without the localizer).
`carried` lifts the robot a few metres elsewhere on the way, and measures how soon the filter
says it is lost (services/localizer/lost.py), next to its spread alone, and how soon it finds the
robot again. `set_down` puts the robot at random poses of the map, with nothing known of where,
and asks the search of the whole map (services/localizer/relocate.py) where it is, next to the
textbook answer: particles spread over the whole map (AMCL's global localisation), weighed scan
after scan.

    python -m services.localizer.evaluate --set-down 60 --world lab
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from services.localizer.lost import LostRule
from services.localizer.mcl import Mcl, MclConfig
from services.localizer.relocate import RELOCATE_AFTER, ROBOT_CLEARANCE, GlobalSearch
from services.localizer.simulated import SimulatedLocalizer, has_rear, scan_rays
from services.sim.laser import LaserConfig, add_laser_args, laser_from_args
from services.sim.odometry import WheelNoise
from services.sim.robot import RobotConfig
from services.sim.routes import RouteMap
from services.sim.simulation import SimConfig, Simulation
from shared.poses import compose

SCAN_PERIOD = 0.1  # s, as `snhi sim` publishes it
WATCH_S = 20.0  # s a carried robot is watched: four searches of the whole map fit in it, with their waits


def _errors(est, truth) -> tuple[float, float]:
    return math.hypot(est[0] - truth[0], est[1] - truth[1]), abs((est[2] - truth[2] + math.pi) % (2 * math.pi) - math.pi)


def step_towards(sim: Simulation, field) -> None:
    """One simulator step after a carrot 1 m along the route, steered on the true pose."""
    x, y, yaw = sim.robot_pose
    cx, cy = field.carrot((x, y), 1.0)
    turn = (math.atan2(cy - y, cx - x) - yaw + math.pi) % (2 * math.pi) - math.pi
    sim.step(0.5 * max(0.0, math.cos(turn)) ** 2, float(np.clip(2.0 * turn, -1.5, 1.5)))


def drive(world: str, places: list[str], seed: int = 0, people: bool = True, config: MclConfig = MclConfig(),
          wheel: WheelNoise = WheelNoise(), use_rear: bool = True, max_time: float = 240.0,
          laser: LaserConfig = LaserConfig()) -> dict:
    """laser: the robot's front laser (a rear one opposite a 180-degree one), as `snhi sim`'s flags set it."""
    sim = Simulation(world, seed=seed, config=SimConfig(camera_enabled=False, people=people, wheel=wheel,
                                                        laser=laser))
    try:
        occ = sim.world.static_occupancy
        routes = RouteMap(occ.distance_field(), occ.resolution, occ.origin, clearance=0.35)
        start = sim.robot_pose
        loc = SimulatedLocalizer(sim, config, seed=seed, use_rear=use_rear)
        steps_per_scan = round(SCAN_PERIOD / sim.config.dt)
        rows, update_s, step, found = [], [], 0, False
        for name in places:
            goal = np.asarray(sim.world.place(name).xy, np.float64)
            field = routes.field(goal)
            t_end = sim.time + max_time
            while sim.time < t_end:
                x, y, yaw = sim.robot_pose
                if math.hypot(*(goal - (x, y))) < 0.4:
                    break
                if found:
                    step_towards(sim, field)
                else:  # held, as the navigator holds it, until the localizer has its first fix
                    sim.step(0.0, 0.0)
                step += 1
                if step % steps_per_scan:
                    continue
                t0 = time.perf_counter()
                if loc.update():
                    update_s.append(time.perf_counter() - t0)
                truth, odom = sim.robot_pose, loc.wheel_pose()
                found |= not loc.lost  # lost is counted from the first time it has the robot: not the start-up
                rows.append((*_errors(loc.pose(), truth), *_errors(compose(start, odom), truth), loc.mcl.spread(),
                             loc.lost and found))
        e = np.asarray(rows)
        pct = lambda col, q: round(float(np.percentile(e[:, col], q)), 3)  # noqa: E731
        return {"world": world, "places": places, "seed": seed, "people": people, "sim_time_s": round(sim.time, 1),
                "scans": len(rows), "filter_updates": loc.mcl.updates, "collisions": sim.collisions,
                "localizer": {"median_m": pct(0, 50), "p95_m": pct(0, 95), "max_m": pct(0, 100),
                              "heading_median_deg": round(math.degrees(np.median(e[:, 1])), 2),
                              "heading_max_deg": round(math.degrees(e[:, 1].max()), 2),
                              "spread_median_m": pct(4, 50), "spread_max_m": pct(4, 100),
                              "lost_pct": round(100 * float(e[:, 5].mean()), 2),
                              # what the navigator is given: no pose is published while lost
                              "published_max_m": round(float(e[e[:, 5] == 0, 0].max(initial=0.0)), 3)},
                "dead_reckoning": {"median_m": pct(2, 50), "p95_m": pct(2, 95), "max_m": pct(2, 100),
                                   "final_m": round(float(e[-1, 2]), 3),
                                   "heading_max_deg": round(math.degrees(e[:, 3].max()), 2)},
                "update_ms_median": round(1e3 * float(np.median(update_s)), 3) if update_s else None}
    finally:
        sim.close()


def carried(world: str, distance: float, seed: int = 0, after_s: float = 15.0, watch_s: float = WATCH_S,
            relocate_after: float = RELOCATE_AFTER, laser: LaserConfig = LaserConfig(), use_rear: bool = True) -> dict:
    """Drive towards the world's first place; after `after_s` lift the robot `distance` m in a random
    direction (the seed's) to free space, its wheels still, and drive on towards the place for
    `watch_s`, held still while the filter says it is lost (as the navigator holds it), its lasers
    `laser` (and the rear one behind a 180-degree front laser, with `use_rear`). How many
    seconds the filter takes to say it is lost, by its rule and by its spread alone, and to find the
    robot again (None: not within `watch_s`; by its search of the whole map, or its search round
    the pose it had), and how far off its pose is when it says each."""
    sim = Simulation(world, seed=seed, config=SimConfig(camera_enabled=False, wheel=WheelNoise(), laser=laser))
    try:
        occ = sim.world.static_occupancy
        clearance = occ.distance_field()
        routes = RouteMap(clearance, occ.resolution, occ.origin, clearance=0.35)
        loc = SimulatedLocalizer(sim, MclConfig(), seed=seed, relocate_after=relocate_after, use_rear=use_rear)
        goal = np.asarray(sim.world.places[0].xy, np.float64)
        field, rng = routes.field(goal), np.random.default_rng(seed)
        steps_per_scan = round(SCAN_PERIOD / sim.config.dt)
        lifted_at, lost_s, spread_s, error, found_s, found_error = None, None, None, None, None, None
        step = 0
        while sim.time < after_s + watch_s:
            if lifted_at is None and sim.time >= after_s:
                x, y, yaw = sim.robot_pose
                for _ in range(200):
                    a = rng.uniform(-math.pi, math.pi)
                    xy = np.array([x + distance * math.cos(a), y + distance * math.sin(a)])
                    if occ.is_free(xy) and clearance[tuple(occ.world_to_cell(xy))] > 0.5:
                        break
                else:
                    raise RuntimeError(f"no free space {distance} m from ({x:.1f}, {y:.1f}) to carry the robot to")
                sim.set_robot_pose((xy[0], xy[1], yaw))
                lifted_at = sim.time
            if loc.lost and lost_s is not None:
                sim.step(0.0, 0.0)  # held, as the navigator holds a robot whose localizer is lost
            else:
                step_towards(sim, field)
            step += 1
            if step % steps_per_scan:
                continue
            loc.update()
            if lifted_at is None:
                continue
            if lost_s is None and loc.lost:
                lost_s, error = sim.time - lifted_at, _errors(loc.pose(), sim.robot_pose)[0]
            if lost_s is not None and found_s is None and not loc.lost:
                found_s, found_error = sim.time - lifted_at, _errors(loc.pose(), sim.robot_pose)[0]
            if spread_s is None and loc.mcl.spread() > LostRule().spread:
                spread_s = sim.time - lifted_at
        return {"world": world, "distance_m": distance, "seed": seed, "lost_after_s": lost_s,
                "spread_alone_after_s": spread_s, "error_when_lost_m": error, "found_after_s": found_s,
                "error_when_found_m": found_error, "searches": loc.relocator.searches,
                "error_end_m": _errors(loc.pose(), sim.robot_pose)[0]}
    finally:
        sim.close()


def set_down(world: str, poses: int, seed: int = 0, uniform_particles: int = 10_000, uniform_s: float = 3.0,
             laser: LaserConfig = LaserConfig(), use_rear: bool = True) -> dict:
    """Set the robot down at `poses` random poses among the world's people (0.3 m from obstacles,
    any heading), held still, its lasers `laser` (and the rear one behind a 180-degree front laser,
    with `use_rear`). Each pose is asked of the search of the whole map, on the scan there;
    and of the filter with `uniform_particles` spread uniformly over where a robot can stand, given
    `uniform_s` of scans (10 Hz, the people moving). Right: within 0.5 m and 0.15 rad (a filter
    started round a pose that near settles on the truth); the particles over the whole map answer
    only once they gather within the lost rule's spread. One search is judged here, not the
    relocator's two agreeing (services/localizer/relocate.py)."""
    sim = Simulation(world, seed=seed, config=SimConfig(camera_enabled=False, laser=laser))
    use_rear = use_rear and has_rear(laser)
    try:
        occ = sim.world.static_occupancy
        mcl = Mcl(occ, MclConfig(), seed=seed)
        search = GlobalSearch(mcl)
        uniform = Mcl(occ, MclConfig(particles=uniform_particles), seed=seed)
        standing = occ.cell_to_world(np.argwhere(occ.distance_field() >= ROBOT_CLEARANCE))
        cells = np.argwhere(sim.world.reachable_mask(0.3))
        rng = np.random.default_rng(seed)
        tally = {who: {"right": 0, "wrong": 0, "no answer": 0} for who in ("search", "uniform")}
        search_s, uniform_s_taken, right_errors = [], [], []

        def judge(who, pose, truth):
            if pose is None:
                tally[who]["no answer"] += 1
                return
            e, ey = _errors(pose, truth)
            right = e < 0.5 and ey < 0.15
            tally[who]["right" if right else "wrong"] += 1
            if right and who == "search":
                right_errors.append(e)

        steps_per_scan = round(SCAN_PERIOD / sim.config.dt)
        for r, c in cells[rng.choice(len(cells), poses, replace=False)]:
            x, y = occ.cell_to_world(np.array([r, c]))
            sim.set_robot_pose((x, y, rng.uniform(-math.pi, math.pi)))
            sim.step(0.0, 0.0)
            truth = sim.robot_pose
            answer = search.find(scan_rays(sim, use_rear))
            search_s.append(answer.seconds)
            judge("search", answer.pose, truth)
            pick = rng.integers(len(standing), size=uniform_particles)
            uniform.particles = np.column_stack([standing[pick], rng.uniform(-math.pi, math.pi, uniform_particles)])
            uniform.weights = np.full(uniform_particles, 1.0 / uniform_particles)
            uniform.last_odom = None
            t0 = time.perf_counter()
            for _ in range(round(uniform_s / SCAN_PERIOD)):
                for _ in range(steps_per_scan):
                    sim.step(0.0, 0.0)
                uniform.update((0.0, 0.0, 0.0), scan_rays(sim, use_rear), search=True)
            uniform_s_taken.append(time.perf_counter() - t0)
            judge("uniform", uniform.estimate() if uniform.spread() <= LostRule().spread else None, truth)
        lasers = f"{math.degrees(laser.fov):.0f} deg" + (" + rear" if use_rear else "")
        return {"world": world, "poses": poses, "seed": seed, "lasers": lasers, "search": tally["search"],
                "search_s_median": round(float(np.median(search_s)), 2), "search_s_max": round(max(search_s), 2),
                "search_right_error_median_m": round(float(np.median(right_errors)), 3) if right_errors else None,
                "search_right_error_max_m": round(max(right_errors), 3) if right_errors else None,
                f"uniform {uniform_particles} particles, {uniform_s:g} s": tally["uniform"],
                "uniform_s_median": round(float(np.median(uniform_s_taken)), 2)}
    finally:
        sim.close()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="campus")
    parser.add_argument("--places", default="fountain,cafe,library,playground")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-people", action="store_true")
    add_laser_args(parser)
    parser.add_argument("--set-down", type=int, metavar="N",
                        help="instead of a drive: set the robot down at N random poses, and find it on the whole map")
    parser.add_argument("--no-rear-laser", action="store_true",
                        help="no rear laser behind a 180-degree front one (a robot with one laser)")
    args = parser.parse_args(argv)
    try:
        laser = laser_from_args(args, RobotConfig().radius)
    except ValueError as e:
        parser.error(str(e))
    if args.set_down:
        print(json.dumps(set_down(args.world, args.set_down, args.seed, laser=laser, use_rear=not args.no_rear_laser),
                         indent=1))
        return 0
    print(json.dumps(drive(args.world, args.places.split(","), args.seed, people=not args.no_people,
                           laser=laser, use_rear=not args.no_rear_laser), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
