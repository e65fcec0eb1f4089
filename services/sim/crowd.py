"""Pedestrians: ORCA (pyrvo, the RVO2 library) for local avoidance plus goal/route bookkeeping here.

Walls are fed to ORCA as two-vertex obstacles (RVO2 treats them as two-sided line segments) and
objects as their convex footprints. People who ignore the robot run in a second ORCA simulator
without the robot agents; the two simulators are re-synchronised every step. Every random choice
comes from one numpy Generator, so a seed reproduces the whole crowd (RVO2 itself is deterministic).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import pyrvo

from shared.world import PedestrianGroup

from .geometry import StaticGeometry


@dataclass(frozen=True)
class CrowdConfig:
    neighbor_dist: float = 5.0
    max_neighbors: int = 10
    time_horizon: float = 3.0
    time_horizon_obst: float = 1.5
    arrive_dist: float = 0.35  # a goal counts as reached within this distance
    stuck_time: float = 5.0  # pick a new goal after this long without 0.2 m of progress
    jitter: float = 0.05  # m/s random perturbation of preferred velocities: breaks ORCA symmetry deadlocks
    robot_margin: float = 0.1  # people keep this much extra room around a robot agent


class Crowd:
    """N people from pedestrian groups; `state` is (N, 5): x, y, vx, vy, radius."""

    def __init__(self, groups: list[PedestrianGroup], statics: StaticGeometry, dt: float,
                 config: CrowdConfig = CrowdConfig(), n_robots: int = 1, robot_radius: float = 0.18):
        self.groups = [g for g in groups if g.count > 0]
        self.statics = statics
        self.dt = dt
        self.config = config
        self.n_robots = n_robots
        self.robot_radius = robot_radius
        self.group_of = np.array([gi for gi, g in enumerate(self.groups) for _ in range(g.count)], np.int64)
        self.n = len(self.group_of)
        self.radius = np.array([self.groups[g].radius for g in self.group_of], np.float64)
        self.reacts = np.array([self.groups[g].react_to_robot for g in self.group_of], bool)
        self.pos = np.zeros((self.n, 2))
        self.vel = np.zeros((self.n, 2))
        self.goal = np.zeros((self.n, 2))
        self.speed = np.ones(self.n)
        self.route_idx = np.zeros(self.n, np.int64)
        self.best_dist = np.zeros(self.n)
        self.since_progress = np.zeros(self.n)
        self.rng = np.random.default_rng(0)
        self._obstacles = self._orca_obstacles()

    # -- ORCA setup -------------------------------------------------------------------------------
    def _orca_obstacles(self) -> list[list[tuple[float, float]]]:
        polys = [[(s[0], s[1]), (s[2], s[3])] for s in self.statics.segments[self.statics.segment_owner < 0]]
        for o in self.statics.objects:
            polys.append([tuple(p) for p in o.footprint()])  # counter-clockwise, as RVO2 wants
        return polys

    def _new_sim(self, with_robots: bool):
        c = self.config
        sim = pyrvo.RVOSimulator()
        sim.set_time_step(self.dt)
        for poly in self._obstacles:
            sim.add_obstacle(poly)
        sim.process_obstacles()
        for i in range(self.n):
            sim.add_agent(tuple(self.pos[i]), c.neighbor_dist, c.max_neighbors, c.time_horizon,
                          c.time_horizon_obst, float(self.radius[i]), float(self.speed[i] * 1.3), (0.0, 0.0))
        if with_robots:
            for _ in range(self.n_robots):
                sim.add_agent((1e4, 1e4), c.neighbor_dist, c.max_neighbors, c.time_horizon, c.time_horizon_obst,
                              self.robot_radius + c.robot_margin, 2.0, (0.0, 0.0))
        return sim

    # -- goals ------------------------------------------------------------------------------------
    def _sample_in(self, rect, radius: float, avoid: np.ndarray | None = None, min_sep: float = 0.0):
        """A point in rect with static clearance >= radius (+ min_sep from `avoid` points)."""
        lo, hi = np.array(rect[:2]), np.array(rect[2:])
        for _ in range(20):
            cand = lo + (hi - lo) * self.rng.random((64, 2))
            ok = self.statics.clearance(cand, exact=False) >= radius + 0.08
            if avoid is not None and len(avoid):
                ok &= np.linalg.norm(cand[:, None] - avoid[None, :, :2], axis=-1).min(1) >= min_sep
            idx = np.nonzero(ok)[0]
            if len(idx):
                return cand[idx[0]]
        raise RuntimeError(f"no free point in region {list(rect)}")

    def _next_goal(self, i: int, advance: bool = True):
        g = self.groups[self.group_of[i]]
        if g.route:
            if advance:
                self.route_idx[i] = (self.route_idx[i] + 1) % len(g.route)
            goal = np.array(g.route[self.route_idx[i]])
        elif g.goals:
            goal = np.array(g.goals[self.rng.integers(len(g.goals))])
        else:
            goal = self._sample_in(g.goal_region, self.radius[i])
        # Small goal jitter: identical goals for several people make ORCA deadlock.
        self.goal[i] = goal + self.rng.uniform(-0.1, 0.1, 2)
        self.best_dist[i] = np.linalg.norm(self.goal[i] - self.pos[i])
        self.since_progress[i] = 0.0

    # -- public -----------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, keep_out: np.ndarray | None = None, keep_out_dist: float = 1.0):
        """Spawn everybody in their spawn regions, at least keep_out_dist from keep_out (R, 2) points.

        Where robots fill a small spawn region, a person may start nearer a robot than keep_out_dist
        (a quarter of it), never touching it."""
        self.rng = rng
        placed = np.zeros((0, 3))
        if keep_out is not None and len(keep_out):
            placed = np.concatenate([np.asarray(keep_out, float)[:, :2], np.full((len(keep_out), 1), keep_out_dist)], 1)
        n_keep_out = len(placed)
        for i in range(self.n):
            g = self.groups[self.group_of[i]]
            self.speed[i] = rng.uniform(*g.speed)
            lo, hi = np.array(g.spawn[:2]), np.array(g.spawn[2:])
            for attempt in range(100):
                cand = lo + (hi - lo) * rng.random((32, 2))
                ok = self.statics.clearance(cand, exact=False) >= self.radius[i] + 0.08
                if len(placed):
                    keep = placed[:, 2].copy()
                    if attempt >= 50:
                        keep[:n_keep_out] *= 0.25
                    d = np.linalg.norm(cand[:, None] - placed[None, :, :2], axis=-1)
                    ok &= (d >= keep[None] + self.radius[i] + 0.05).all(1)
                idx = np.nonzero(ok)[0]
                if len(idx):
                    break
            else:
                raise RuntimeError(f"cannot place pedestrian {i} of group {g.name!r} in {list(g.spawn)}")
            self.pos[i] = cand[idx[0]]
            placed = np.concatenate([placed, [[*self.pos[i], self.radius[i]]]])
            if g.route:  # join the route at the nearest waypoint
                self.route_idx[i] = int(np.argmin(np.linalg.norm(np.array(g.route) - self.pos[i], axis=1)))
            self._next_goal(i, advance=False)
        self.vel[:] = 0.0
        self._sim = self._new_sim(with_robots=True)
        # A second simulator for people who do not see the robot (only built when needed).
        self._sim_blind = self._new_sim(with_robots=False) if (~self.reacts).any() else None

    def ignore_robots(self) -> None:
        """Everybody stops seeing the robots from now on (CrowdNav's protocol), across resets."""
        if self.n and self.reacts.any():
            self.reacts[:] = False
            self._sim_blind = self._new_sim(with_robots=False)

    def step(self, robots: np.ndarray | None = None):
        """Advance dt. robots: (R, 4) x, y, vx, vy of the robot agents that reacting people avoid."""
        if self.n == 0:
            return
        c, dt = self.config, self.dt
        to_goal = self.goal - self.pos
        dist = np.linalg.norm(to_goal, axis=1)
        # Slow down over the last metre so people do not overshoot their goal.
        speed = self.speed * np.minimum(1.0, dist / 1.0)
        pref = to_goal / np.maximum(dist, 1e-9)[:, None] * speed[:, None]
        pref += self.rng.normal(0.0, c.jitter, pref.shape)
        sims = [self._sim] + ([self._sim_blind] if self._sim_blind is not None else [])
        pref_list = pref.tolist()  # python floats: far cheaper per pybind call than numpy scalars
        for s in sims:
            setp = s.set_agent_pref_velocity
            for i, p in enumerate(pref_list):
                setp(i, p)
        if robots is not None:
            for r in range(min(len(robots), self.n_robots)):
                x, y, vx, vy = (float(v) for v in robots[r])
                self._sim.set_agent_position(self.n + r, (x, y))
                self._sim.set_agent_velocity(self.n + r, (vx, vy))
                self._sim.set_agent_pref_velocity(self.n + r, (vx, vy))
        for s in sims:
            s.do_step()
        blind = self._sim_blind
        src = [self._sim if (r or blind is None) else blind for r in self.reacts.tolist()]
        pos = [src[i].get_agent_position(i).to_tuple() for i in range(self.n)]
        vel = [src[i].get_agent_velocity(i).to_tuple() for i in range(self.n)]
        self.pos[:] = pos
        self.vel[:] = vel
        if blind is not None:  # keep both simulators on the same state
            for i, r in enumerate(self.reacts.tolist()):
                other = blind if r else self._sim
                other.set_agent_position(i, pos[i])
                other.set_agent_velocity(i, vel[i])
        # Goal bookkeeping: arrival, or no progress for a while (blocked by others or an obstacle).
        dist = np.linalg.norm(self.goal - self.pos, axis=1)
        improved = dist < self.best_dist - 0.2
        self.best_dist = np.where(improved, dist, self.best_dist)
        self.since_progress = np.where(improved, 0.0, self.since_progress + dt)
        for i in np.nonzero((dist < c.arrive_dist) | (self.since_progress > c.stuck_time))[0]:
            self._next_goal(int(i))

    def forecast(self, robots: np.ndarray | None, steps: int, keep_goals: bool = False) -> np.ndarray:
        """(steps, N, 2): where everybody will be after each of the next `steps` steps, from a twin of
        this crowd stepped with the robots (R, 4: x, y, vx, vy) keeping their velocities; this crowd
        is left as it is. The twin draws what this crowd will draw only if nothing else draws from its
        Generator in between (VecEnvConfig.own_crowd_streams). keep_goals: people stop at the goal they
        walk to now rather than pick the next (the forecast knows their intent, not what comes after).
        An oracle for diagnostics: a robot cannot know where people will go."""
        twin = copy.copy(self)
        for name in ("pos", "vel", "goal", "speed", "route_idx", "best_dist", "since_progress"):
            setattr(twin, name, getattr(self, name).copy())
        twin.rng = copy.deepcopy(self.rng)
        if keep_goals:
            twin._next_goal = lambda i, advance=True: None
        twin._sim = twin._new_sim(with_robots=True)
        twin._sim_blind = twin._new_sim(with_robots=False) if self._sim_blind is not None else None
        vel = self.vel.tolist()
        for sim in (twin._sim, twin._sim_blind):
            for i in range(self.n if sim is not None else 0):
                sim.set_agent_velocity(i, vel[i])
        out = np.empty((steps, self.n, 2))
        for k in range(steps):
            if robots is None:
                twin.step(None)
            else:
                twin.step(np.concatenate([robots[:, :2] + robots[:, 2:] * (k * self.dt), robots[:, 2:]], 1))
            out[k] = twin.pos
        return out

    @property
    def state(self) -> np.ndarray:
        return np.concatenate([self.pos, self.vel, self.radius[:, None]], axis=1)
