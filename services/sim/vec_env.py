"""Vectorised multi-robot environment for RL (laser only, no camera), Gymnasium/SB3-VecEnv style.

    env = VecEnv(VecEnvConfig(scenario="random", num_robots=16))
    obs = env.reset(seed=0)                       # dict: scan (N, 512), goal (N, 2), vel (N, 2)
    obs, reward, terminated, truncated, infos = env.step(actions)   # actions (N, 2) [v, w]

Observations per robot: `scan` ranges in metres (misses = range_max); `goal` = (distance m, angle rad)
of the goal in the robot frame (polar, as Long et al. 2018); `vel` = (v, w) actually executed.
A robot that arrives, collides or times out is reset on its own (new start and goal; its scene keeps
running) and its infos[i] carries `terminal_observation`, `episode` {r, l}, `is_success`, `collided`,
`TimeLimit.truncated`, as stable-baselines3 expects.

Scenarios: "random" (10x10 m, random boxes and cylinders), "circle_crossing" (one robot, 5 or 10
people crossing a 4 m circle, CrowdNav style), "robots_circle" (all robots of a scene on one circle,
swapping sides, Long et al.), "campus" and "lab" (the shipped worlds with their crowds, random goals;
with `route_lookahead` the robots there are shown a carrot on the shortest path, see routes.py).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from shared.shield import LaserShield, ShieldConfig
from shared.world import OccupancyMap, PedestrianGroup, StaticObject, load_world

from .crowd import CrowdConfig
from .geometry import StaticGeometry
from .laser import LaserConfig, rear_half
from .robot import RobotConfig, wrap
from .routes import RouteMap
from .scene import Scene


def long2018_reward(prev_dist, dist, arrived, collided, w) -> np.ndarray:
    """Long et al. 2018: 2.5 * progress, +15 on arrival, -15 on collision, -0.1 |w| when |w| > 0.7."""
    r = np.where(arrived, 15.0, 2.5 * (prev_dist - dist))
    r = np.where(collided, -15.0, r)
    return r + np.where(np.abs(w) > 0.7, -0.1 * np.abs(w), 0.0)


@dataclass
class VecEnvConfig:
    scenario: str = "random"  # random | circle_crossing | robots_circle | campus | lab | playground | near_goals
    num_robots: int = 16
    robots_per_scene: int | None = None  # None: scenario default (random 4, circle_crossing 1, robots_circle all,
    # playground 2, near_goals 1, worlds 4)
    people: int = 5  # circle_crossing: 5 or 10 (any count works); playground: the children
    dt: float = 0.1  # Long et al. control at 10 Hz
    max_steps: int = 400  # truncation
    goal_tolerance: float = 0.3
    people_see_robot: bool = True  # False: CrowdNav's protocol, people walk as if no robot were there
    # campus/lab: the robot is shown a carrot this far down the shortest path to its goal rather than
    # the goal itself, as the planners feed the policy on the robot (None: the goal, however far)
    route_lookahead: float | None = None
    # robots_circle: run it in rounds, as Long et al. do: everybody starts together, a robot that is done
    # waits parked (out of the scene: nobody sees or hits it) until the whole circle is done, then all
    # start again. False: each robot goes back to its slot at once, which can put it onto a robot that
    # is passing there (fine for training, not for measuring collisions)
    circle_rounds: bool = False
    # each crowd draws from a Generator of its own (split off the seed's) rather than the scene's shared
    # one, so Scene.forecast can replay what it will draw (the shield's oracle diagnostics). Off by
    # default: with it every seed draws other crowds than those the reports' tables were measured on
    own_crowd_streams: bool = False
    obstacles: int = 6  # random scenario
    arena: float = 10.0  # random, playground and near_goals scenarios' side, metres
    near_goal_range: tuple[float, float] = (0.4, 2.0)  # near_goals: how far each goal is, metres
    robot: RobotConfig = field(default_factory=RobotConfig)
    laser: LaserConfig = field(default_factory=LaserConfig)
    crowd: CrowdConfig = field(default_factory=CrowdConfig)
    reward_fn: Callable = long2018_reward
    # CrowdNav-style discomfort on top of reward_fn: -weight * (dist - gap) per step while the gap (edge
    # to edge) to the nearest person or other robot is under dist; 0 keeps Long et al.'s reward as is
    discomfort_weight: float = 0.0
    discomfort_dist: float = 0.3
    # closing-in penalty: -weight * (how much that gap shrank this step) while it is under dist. Unlike
    # discomfort, staying close costs nothing, only getting closer does (whoever moved), so the robot
    # learns to give way to people who ignore it without being pushed to end its episode in a dense crowd
    approach_weight: float = 0.0
    approach_dist: float = 1.0


def _open_grid(width: float, height: float, res: float = 0.05, origin=(0.0, 0.0)) -> OccupancyMap:
    """An empty map: its border is the only wall (the map edge counts as one)."""
    shape = (round(height / res), round(width / res))
    return OccupancyMap(np.zeros(shape, bool), np.zeros(shape, bool), res, (origin[0], origin[1], 0.0))


ROUTE_CLEARANCE = 0.28  # m from static obstacles for a route cell: the robot's radius + 0.1
_ROUTE_MAPS: dict[str, RouteMap] = {}


def _route_map(name: str, world) -> RouteMap:
    """One route map per world and process, so scenes share its cache of distance fields."""
    if name not in _ROUTE_MAPS:
        occ = world.static_occupancy
        _ROUTE_MAPS[name] = RouteMap(occ.distance_field(), occ.resolution, occ.origin, clearance=ROUTE_CLEARANCE)
    return _ROUTE_MAPS[name]


class _SceneSpec:
    """One scene's geometry, crowd groups and how to pick robot starts and goals."""

    def __init__(self, cfg: VecEnvConfig, n_robots: int, rng: np.random.Generator):
        self.cfg, self.n_robots = cfg, n_robots
        sc, r = cfg.scenario, cfg.robot.radius
        self.circle = None
        self.routes: RouteMap | None = None
        if sc == "random":
            a = cfg.arena
            objs = []
            for k in range(cfg.obstacles):
                x, y = rng.uniform(1.5, a - 1.5, 2)
                if rng.random() < 0.5:
                    objs.append(StaticObject(f"box_{k}", "dining table", "box",
                                             (rng.uniform(0.3, 1.5), rng.uniform(0.3, 1.5), 0.8), (128, 128, 128),
                                             (x, y, rng.uniform(-np.pi, np.pi))))
                else:
                    objs.append(StaticObject(f"cyl_{k}", "potted plant", "cylinder", (rng.uniform(0.15, 0.6), 1.0),
                                             (60, 140, 50), (x, y, 0.0)))
            self.statics = StaticGeometry.build(_open_grid(a, a), objs)
            self.groups: list[PedestrianGroup] = []
        elif sc in ("circle_crossing", "robots_circle"):
            R = 4.0 if sc == "circle_crossing" else max(4.0, n_robots * 2.5 * r * 2 / (2 * np.pi) + 1.0)
            side = 2 * R + 4.0
            self.center = np.array([side / 2, side / 2])
            self.circle = R
            self.statics = StaticGeometry.build(_open_grid(side, side), [])
            self.groups = []
            if sc == "circle_crossing":
                # CrowdNav layout: the robot crosses from the bottom of the circle to the top; people
                # start on the circle clear of each other and of the robot's start and goal.
                taken = [self.center + (0, -R), self.center + (0, R)]
                for k in range(cfg.people):
                    for _ in range(500):
                        ang = rng.uniform(0, 2 * np.pi)
                        p = self.center + R * np.array([np.cos(ang), np.sin(ang)])
                        if min(np.linalg.norm(p - t) for t in taken) > 1.0:
                            break
                    taken.append(p)
                    q = self.center - (p - self.center) + rng.uniform(-0.3, 0.3, 2)
                    self.groups.append(PedestrianGroup(f"p{k}", 1, (p[0] - 0.3, p[1] - 0.3, p[0] + 0.3, p[1] + 0.3),
                                                       route=(tuple(q), tuple(p)), speed=(0.8, 1.2), radius=0.25))
        elif sc == "playground":
            # the campus's playground children, spread over an open arena: they wander from one random
            # point to the next and never see the robot, whatever people_see_robot says. All of the
            # campus's collisions with people are with them, but there a robot meets one seldom
            a = cfg.arena
            self.statics = StaticGeometry.build(_open_grid(a, a), [])
            kids = next(g for g in load_world("campus").pedestrians if g.name == "playground_kids")
            area = (0.5, 0.5, a - 0.5, a - 0.5)
            self.groups = [replace(kids, count=cfg.people, spawn=area, goal_region=area)]
        elif sc == "near_goals":
            # an empty arena where every goal is near, at any bearing, and a robot that arrives is given
            # the next one where it stands, still moving: the navigator's waypoints, without the crowd
            self.statics = StaticGeometry.build(_open_grid(cfg.arena, cfg.arena), [])
            self.groups = []
        elif sc in ("campus", "lab"):
            world = load_world(sc)
            self.statics = StaticGeometry.build(world.map, world.objects)
            self.groups = world.pedestrians
            free = world.reachable_mask(r + 0.15)
            self.free_cells = world.map.cell_to_world(np.argwhere(free))
            if cfg.route_lookahead:
                self.routes = _route_map(sc, world)
        else:
            raise ValueError(f"unknown scenario {sc!r}")

    def sample_pose_goal(self, rng, others: np.ndarray, people: np.ndarray, slot: int | None = None):
        """A start pose and goal for one robot, clear of statics, other robots and people."""
        cfg, r = self.cfg, self.cfg.robot.radius
        if self.circle is not None and slot is not None:  # fixed slots on the circle, goal opposite
            ang = -np.pi / 2 + 2 * np.pi * slot / self.n_robots
            p = self.center + self.circle * np.array([np.cos(ang), np.sin(ang)])
            g = 2 * self.center - p
            yaw = math.atan2(*(g - p)[::-1]) + rng.uniform(-0.5, 0.5)
            return np.array([p[0], p[1], yaw]), g
        min_goal = 3.0 if cfg.scenario in ("random", "robots_circle", "circle_crossing", "playground") else 5.0
        blockers = np.concatenate([others[:, :2], people[:, :2]]) if len(people) else others[:, :2]
        for _ in range(200):
            if cfg.scenario == "near_goals":
                lo, hi = np.array(self.statics.grid.bounds[:2]) + 0.5, np.array(self.statics.grid.bounds[2:]) - 0.5
                start = lo + (hi - lo) * rng.random(2)
                if len(blockers) and (np.linalg.norm(blockers - start, axis=1) < 1.0).any():
                    continue
                pose = np.array([start[0], start[1], rng.uniform(-np.pi, np.pi)])
                return pose, self.near_goal(rng, pose)
            if cfg.scenario in ("campus", "lab"):
                pts = self.free_cells[rng.integers(len(self.free_cells), size=2)] + rng.uniform(-0.02, 0.02, (2, 2))
            else:
                lo, hi = np.array(self.statics.grid.bounds[:2]) + 0.5, np.array(self.statics.grid.bounds[2:]) - 0.5
                pts = lo + (hi - lo) * rng.random((2, 2))
            if np.linalg.norm(pts[0] - pts[1]) < min_goal:
                continue
            if (self.statics.clearance(pts) < r + 0.1).any():
                continue
            if len(blockers) and (np.linalg.norm(blockers - pts[0], axis=1) < 1.0).any():
                continue
            return np.array([pts[0, 0], pts[0, 1], rng.uniform(-np.pi, np.pi)]), pts[1]
        raise RuntimeError("could not sample a robot start and goal")

    def near_goal(self, rng, pose) -> np.ndarray:
        """near_goals: a goal near_goal_range away from pose, at any bearing, clear of the arena's edge."""
        for _ in range(200):
            d, ang = rng.uniform(*self.cfg.near_goal_range), rng.uniform(-np.pi, np.pi)
            g = pose[:2] + d * np.array([np.cos(ang), np.sin(ang)])
            if self.statics.clearance(g[None])[0] >= self.cfg.robot.radius + 0.1:
                return g
        raise RuntimeError("could not sample a near goal")


def laser_shield(config: VecEnvConfig, n: int, forecaster=None, all_round: bool = False, static_map=None,
                 **settings) -> LaserShield:
    """A laser safety shield (shared.shield) for n robots, matched to the simulated robot and laser;
    forecaster: a shared.forecast.Forecaster for the movers' paths (None: kept at their velocity);
    all_round: it also sees the rear half (VecEnv.rear_scans; give it both scans, front first);
    settings: other ShieldConfig fields (an experiment's variant)."""
    rc = config.robot
    cfg = ShieldConfig(**{"radius": rc.radius, "v_max": rc.v_max, "w_max": rc.w_max, "a_max": rc.a_max,
                          "alpha_max": rc.alpha_max, "dt": config.dt, "range_max": config.laser.range_max, **settings})
    angles = config.laser.angles()
    if all_round:
        angles = np.concatenate([angles, rear_half(config.laser).angles() + np.pi])
    return LaserShield(n, angles, cfg, forecaster, static_map)


class VecEnv:
    def __init__(self, config: VecEnvConfig = VecEnvConfig()):
        self.config = cfg = config
        if any(cfg.laser.mount):  # its observations and the shield's angles are the centre's
            raise ValueError("the vectorised environment's lasers sit at the robots' centres: no LaserConfig.mount")
        per = cfg.robots_per_scene or {"random": 4, "circle_crossing": 1, "robots_circle": cfg.num_robots,
                                       "playground": 2, "near_goals": 1}.get(cfg.scenario, 4)
        per = min(per, cfg.num_robots)
        self.num_envs = cfg.num_robots
        self._layout = [min(per, cfg.num_robots - i) for i in range(0, cfg.num_robots, per)]
        self.beams = cfg.laser.beams
        self.observation_shapes = {"scan": (self.beams,), "goal": (2,), "vel": (2,)}
        self.action_low = np.array([cfg.robot.v_min, -cfg.robot.w_max], np.float32)
        self.action_high = np.array([cfg.robot.v_max, cfg.robot.w_max], np.float32)
        self.scenes: list[Scene] = []
        self.reset(seed=0)

    def shield(self, forecaster=None, all_round: bool = False, **settings) -> LaserShield:
        # the robot's pose is its odometry here, so the map frame is the odometry frame
        maps = [functools.partial(self.scenes[s].statics.clearance, exact=False) for _, s, _ in self._iter()]
        return laser_shield(self.config, self.num_envs, forecaster, all_round, maps, **settings)

    # robot index -> (scene, robot within scene)
    def _iter(self):
        i = 0
        for s, n in enumerate(self._layout):
            for k in range(n):
                yield i, s, k
                i += 1

    def reset(self, seed: int | None = None) -> dict:
        cfg = self.config
        self._rng = np.random.default_rng(seed)
        self.specs, self.scenes = [], []
        n = cfg.num_robots
        self.goal = np.zeros((n, 2))
        self.routes: list = [None] * n  # per robot: its goal's RouteField when the scene guides it
        self.steps = np.zeros(n, np.int64)
        self.returns = np.zeros(n)
        self.parked = np.zeros(n, bool)  # circle_rounds: done, waiting for the round to end
        self.restarted = np.zeros(n, bool)  # robots whose new episode began this step without a done
        for n_r in self._layout:
            spec = _SceneSpec(cfg, n_r, self._rng)
            scene = Scene(spec.statics, spec.groups, n_r, cfg.robot, cfg.laser, cfg.dt, cfg.crowd)
            poses = np.zeros((n_r, 3))
            goals = np.zeros((n_r, 2))
            for k in range(n_r):
                poses[k], goals[k] = spec.sample_pose_goal(self._rng, poses[:k], np.zeros((0, 2)), slot=k)
            self._reset_scene(scene, poses)
            if not cfg.people_see_robot:
                scene.crowd.ignore_robots()
            self.specs.append(spec)
            self.scenes.append(scene)
            base = sum(len(s.pose) for s in self.scenes[:-1])
            for k in range(n_r):
                self._set_goal(base + k, spec, goals[k])
        self.target = self._targets()
        self.dist = self._goal_polar()[:, 0]
        self.gap = self._approach_gap()
        return self._obs()

    def _reset_scene(self, scene: Scene, poses: np.ndarray) -> None:
        scene.reset(self._rng, poses)
        if self.config.own_crowd_streams:
            scene.crowd.rng = np.random.default_rng(self._rng.integers(2**63))

    def _set_goal(self, i: int, spec: _SceneSpec, goal) -> None:
        self.goal[i] = goal
        self.routes[i] = spec.routes.field(goal) if spec.routes is not None else None

    def _targets(self) -> np.ndarray:
        """What each robot is steered at: its goal, or the carrot on its route."""
        target = self.goal.copy()
        poses = self.poses
        for i, route in enumerate(self.routes):
            if route is not None:
                target[i] = route.carrot(poses[i, :2], self.config.route_lookahead)
        return target

    @property
    def poses(self) -> np.ndarray:
        """(N, 3) robot poses x, y, yaw (the shield's odometry in evaluation and training)."""
        return np.concatenate([s.pose for s in self.scenes])

    def _vels(self) -> np.ndarray:
        return np.concatenate([s.vel for s in self.scenes])

    def _goal_polar(self) -> np.ndarray:
        """(distance, bearing) of each robot's target in its own frame."""
        p = self.poses
        d = self.target - p[:, :2]
        return np.stack([np.hypot(d[:, 0], d[:, 1]), wrap(np.arctan2(d[:, 1], d[:, 0]) - p[:, 2])], 1)

    def _active(self, s: int) -> np.ndarray | None:
        """Scene s's robots that take part (None: all of them)."""
        if not self.parked.any():
            return None
        i0 = sum(self._layout[:s])
        return ~self.parked[i0:i0 + self._layout[s]]

    def _obs(self) -> dict:
        scans = np.empty((self.num_envs, self.beams), np.float32)
        for i, s, k in self._iter():
            scans[i] = self.scenes[s].scan(k, self._active(s))
        return {"scan": scans, "goal": self._goal_polar().astype(np.float32), "vel": self._vels().astype(np.float32)}

    def rear_scans(self) -> np.ndarray:
        """(N, beams - 2) each robot's view behind it (sim.laser.rear_half): with obs["scan"] in front
        of it, a full circle. Not part of the policy's observation."""
        return np.stack([self.scenes[s].scan(k, self._active(s), rear=True) for _, s, k in self._iter()])

    def step(self, actions):
        cfg = self.config
        actions = np.where(self.parked[:, None], 0.0, np.asarray(actions, np.float64).reshape(self.num_envs, 2))
        collided = np.zeros(self.num_envs, bool)
        self.events = []  # this step's collision events, "robot" = index in the batch, "scene" = scene index
        self.restarted[:] = False
        i0 = 0
        for s, scene in enumerate(self.scenes):
            n = len(scene.pose)
            for e in scene.step(actions[i0:i0 + n], self._active(s)):
                collided[i0 + e["robot"]] = True
                self.events.append({**e, "robot": i0 + e["robot"], "scene": s, "in_scene": e["robot"]})
            i0 += n
        self.steps += ~self.parked
        xy = self.poses[:, :2]
        arrived = (np.hypot(*(self.goal - xy).T) < cfg.goal_tolerance) & ~collided & ~self.parked
        # progress towards the target the action was chosen for (the carrot moves on afterwards)
        dist = np.hypot(*(self.target - xy).T)
        reward = np.asarray(cfg.reward_fn(self.dist, dist, arrived, collided, self._vels()[:, 1]), np.float64)
        reward[self.parked] = 0.0
        if cfg.discomfort_weight > 0:
            short = np.maximum(cfg.discomfort_dist - self.agent_gaps(), 0.0)
            reward -= np.where(arrived | collided, 0.0, cfg.discomfort_weight * short)
        if cfg.approach_weight > 0:
            gap = self._approach_gap()
            reward -= np.where(arrived | collided, 0.0, cfg.approach_weight * np.maximum(self.gap - gap, 0.0))
        self.returns += reward
        self.target = self._targets()
        self.dist = self._goal_polar()[:, 0]
        terminated = arrived | collided
        truncated = (self.steps >= cfg.max_steps) & ~terminated & ~self.parked
        obs = self._obs()
        infos = [{} for _ in range(self.num_envs)]
        done = np.nonzero(terminated | truncated)[0]
        if len(done):
            term_pose, term_gap = self.poses, self.person_gaps()  # before any reset: the episode's last state
            for i in done:
                infos[i] = {
                    "terminal_observation": {k: v[i].copy() for k, v in obs.items()},
                    "episode": {"r": float(self.returns[i]), "l": int(self.steps[i])},
                    "is_success": bool(arrived[i]), "collided": bool(collided[i]),
                    "TimeLimit.truncated": bool(truncated[i]),
                    "terminal_pose": term_pose[i].copy(), "terminal_person_gap": float(term_gap[i]),
                }
            if self._rounds:
                self._park(done)
            else:
                self._reset_robots(done, arrived)
                fresh = self._obs()  # auto-reset robots report their new episode's first observation
                for k in obs:
                    obs[k][done] = fresh[k][done]
        if self._rounds and self.parked.all():  # the round is over: everybody back to their slots
            self.restarted[:] = True
            self.parked[:] = False
            self._reset_robots(np.arange(self.num_envs))
            obs = self._obs()
        if cfg.approach_weight > 0:
            self.gap = self._approach_gap()  # after the resets: a new episode starts from its own gap
        return obs, reward.astype(np.float32), terminated, truncated, infos

    def person_gaps(self) -> np.ndarray:
        """(N,) edge-to-edge distance from each robot to the nearest person of its scene (inf: none)."""
        r = self.config.robot.radius
        gaps = []
        for s in self.scenes:
            ppl = s.people()
            d = np.linalg.norm(s.pose[:, None, :2] - ppl[None, :, :2], axis=-1) - ppl[None, :, 4] - r
            gaps.append(d.min(1) if len(ppl) else np.full(s.n_robots, np.inf))
        return np.concatenate(gaps)

    def agent_gaps(self) -> np.ndarray:
        """(N,) edge-to-edge distance from each robot to the nearest person or other robot of its scene (inf: none)."""
        r = self.config.robot.radius
        gaps = []
        for k, s in enumerate(self.scenes):
            d = np.linalg.norm(s.pose[:, None, :2] - s.pose[None, :, :2], axis=-1) - 2 * r
            np.fill_diagonal(d, np.inf)
            active = self._active(k)
            if active is not None:
                d[:, ~active] = np.inf  # parked robots are out of the scene
            gaps.append(d.min(1))
        return np.minimum(self.person_gaps(), np.concatenate(gaps))

    @property
    def _rounds(self) -> bool:
        return self.config.circle_rounds and self.config.scenario == "robots_circle"

    def _park(self, idx) -> None:
        """circle_rounds: robots idx are done; they stand still, out of the scene, until the round ends."""
        idx = set(int(j) for j in idx)
        for i, s, k in self._iter():
            if i in idx:
                self.scenes[s].set_robot(k, self.scenes[s].pose[k])  # velocity 0
        self.parked[list(idx)] = True

    def _approach_gap(self) -> np.ndarray:
        """agent_gaps capped at approach_dist, so only the closing inside that distance is penalised."""
        return np.minimum(self.agent_gaps(), self.config.approach_dist)

    def _reset_robots(self, idx, arrived: np.ndarray | None = None):
        """New episodes for robots idx; in near_goals, those that arrived go on from where they are."""
        idx = set(int(i) for i in idx)
        for i, s, k in self._iter():
            if i not in idx:
                continue
            scene, spec = self.scenes[s], self.specs[s]
            if self.config.scenario == "near_goals" and arrived is not None and arrived[i]:
                goal = spec.near_goal(self._rng, scene.pose[k])  # pose and velocity kept
            elif spec.circle is not None and (scene.n_robots == 1 or self.config.scenario == "robots_circle"):
                if scene.n_robots == 1:  # circle crossing: fresh people too
                    pose, goal = spec.sample_pose_goal(self._rng, np.zeros((0, 3)), np.zeros((0, 2)), slot=0)
                    self._reset_scene(scene, pose[None])
                else:  # back to its slot on the circle
                    pose, goal = spec.sample_pose_goal(self._rng, scene.pose, scene.people(), slot=k)
                    scene.set_robot(k, pose)
            else:
                others = np.delete(scene.pose, k, axis=0)
                pose, goal = spec.sample_pose_goal(self._rng, others, scene.people())
                scene.set_robot(k, pose)
            self._set_goal(i, spec, goal)
            self.steps[i] = 0
            self.returns[i] = 0.0
        self.target = self._targets()
        self.dist = self._goal_polar()[:, 0]

    def close(self):
        self.scenes = []
