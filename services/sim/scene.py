"""The 2-D state of one scene: static geometry, a crowd, and R robots with collision handling.

Shared by `Simulation` (one world, camera on top) and `VecEnv` (many scenes, laser only).
"""

from __future__ import annotations

import math

import numpy as np

from shared.world import PedestrianGroup

from .crowd import Crowd, CrowdConfig
from .geometry import StaticGeometry
from .laser import Laser, LaserConfig, rear_half
from .robot import RobotConfig, accelerate, integrate


CONTACT_MARGIN = 0.05  # metres


class Scene:
    def __init__(self, statics: StaticGeometry, groups: list[PedestrianGroup], n_robots: int = 1,
                 robot: RobotConfig = RobotConfig(), laser: LaserConfig = LaserConfig(), dt: float = 0.05,
                 crowd: CrowdConfig = CrowdConfig(), people: bool = True):
        self.statics = statics
        self.robot_cfg = robot
        self.laser = Laser(laser)
        self._rear: Laser | None = None  # made on first use
        self.dt = dt
        self.n_robots = n_robots
        self.crowd = Crowd(groups if people else [], statics, dt, crowd, n_robots, robot.radius)
        self.pose = np.zeros((n_robots, 3))
        self.vel = np.zeros((n_robots, 2))
        self.time = 0.0
        self.collisions = np.zeros(n_robots, np.int64)
        self._contacts: list[set] = [set() for _ in range(n_robots)]
        self._cull_at = np.full((n_robots, 2), np.inf)
        self._cull: list = [None] * n_robots
        self.rng = np.random.default_rng(0)
        self.noise_rng = self.rng

    # -- lifecycle --------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, robot_poses: np.ndarray):
        self.rng = rng
        # laser noise from a stream of its own, spawned (which draws nothing from rng): how often the
        # lasers are read must change neither the crowd nor the robots' next starts and goals
        seq = getattr(rng.bit_generator, "seed_seq", None)
        self.noise_rng = np.random.default_rng(seq.spawn(1)[0]) if seq is not None else rng
        self.pose = np.array(robot_poses, np.float64).reshape(self.n_robots, 3)
        self.vel[:] = 0.0
        self.time = 0.0
        self.collisions[:] = 0
        self._contacts = [set() for _ in range(self.n_robots)]
        self._cull_at[:] = np.inf
        self.crowd.reset(rng, keep_out=self.pose[:, :2], keep_out_dist=self.robot_cfg.radius + 0.8)

    def set_robot(self, r: int, pose, vel=(0.0, 0.0)):
        """Teleport one robot (used by VecEnv's per-robot auto-reset)."""
        self.pose[r] = pose
        self.vel[r] = vel
        self._contacts[r] = set()
        self._cull_at[r] = np.inf

    def robot_world_velocity(self) -> np.ndarray:
        """(R, 2) vx, vy in the map frame."""
        return self.vel[:, :1] * np.stack([np.cos(self.pose[:, 2]), np.sin(self.pose[:, 2])], 1)

    # -- stepping ---------------------------------------------------------------------------------
    def step(self, cmds: np.ndarray, active: np.ndarray | None = None) -> list[dict]:
        """Advance dt with (R, 2) [v, w] commands; returns collision events that began this step."""
        cfg, dt = self.robot_cfg, self.dt
        cmds = np.asarray(cmds, np.float64).reshape(self.n_robots, 2)
        self.crowd.step(self._robot_agents(active))
        vel = accelerate(self.vel, cmds, cfg, dt)
        prop = integrate(self.pose, vel, dt)
        self.time += dt
        events = []
        hits = self._hits(prop[:, :2], active)
        for r in range(self.n_robots):
            if not hits[r]:
                continue
            # the robot stops where it was, so it never penetrates; a turn in place moves no part of a
            # round base, so it stays possible when a person who does not see the robot walks into it
            if vel[r, 0] != 0.0:
                vel[r] = 0.0
                prop[r] = self.pose[r]
            for key, info in hits[r].items():
                if key not in self._contacts[r]:
                    self.collisions[r] += 1
                    events.append({"time": round(self.time, 6), "robot": r, **info,
                                   "position": (float(self.pose[r, 0]), float(self.pose[r, 1]))})
        # A contact lasts while the robot stays within CONTACT_MARGIN of what it hit, so creeping
        # forward against a wall (stop, accelerate, stop, ...) counts as one collision, not many.
        touching = [r for r in range(self.n_robots) if self._contacts[r] or hits[r]]
        if touching:
            near = self._hits(prop[:, :2], active, margin=CONTACT_MARGIN)
            for r in touching:
                self._contacts[r] = set(hits[r]) | (self._contacts[r] & set(near[r]))
        self.pose, self.vel = prop, vel
        return events

    def _robot_agents(self, active) -> np.ndarray:
        """(R, 4) x, y, vx, vy of the robots as the crowd's ORCA sees them."""
        robots = np.concatenate([self.pose[:, :2], self.robot_world_velocity()], 1)
        if active is not None:  # inactive robots are parked far away so people ignore them
            robots[~active] = (1e4, 1e4, 0.0, 0.0)
        return robots

    def forecast(self, steps: int, active: np.ndarray | None = None, keep_goals: bool = False) -> np.ndarray:
        """(steps, N, 2) the people's positions over the next steps if the robots keep their velocities
        (Crowd.forecast: a diagnostic oracle)."""
        if not self.crowd.n:
            return np.zeros((steps, 0, 2))
        return self.crowd.forecast(self._robot_agents(active), steps, keep_goals)

    def _hits(self, xy: np.ndarray, active=None, margin: float = 0.0) -> list[dict]:
        """Per robot: {key: {what, label, id}} of everything within radius + margin of positions xy (R, 2)."""
        rad = self.robot_cfg.radius + margin
        out = [dict() for _ in range(self.n_robots)]
        if len(self.statics.segments) > 64:  # big maps: only the primitives near each robot
            d, owner = np.empty(len(xy)), np.empty(len(xy), np.int64)
            for r in range(len(xy)):
                si, ci = self._near(r, xy[r])
                d[r:r + 1], owner[r:r + 1] = self.statics.nearest(xy[r:r + 1], si, ci)
        else:
            d, owner = self.statics.nearest(xy)
        # The grid catches a robot that is somehow inside a box (edges alone would not).
        inside = self.statics.blocked_at(xy)
        for r in np.nonzero((d < rad) | inside)[0]:
            label, oid = self.statics.owner_label(int(owner[r]))
            out[r][("static", oid)] = {"what": "wall" if oid == "wall" else "object", "label": label, "id": oid}
        if self.crowd.n:
            dp = np.linalg.norm(xy[:, None] - self.crowd.pos[None], axis=-1) - self.crowd.radius[None]
            for r, p in zip(*np.nonzero(dp < rad)):
                out[r][("person", int(p))] = {"what": "person", "label": "person", "id": f"person/{p}"}
        if self.n_robots > 1:
            dr = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
            np.fill_diagonal(dr, np.inf)
            if active is not None:
                dr[~active] = np.inf
                dr[:, ~active] = np.inf
            for r, q in zip(*np.nonzero(dr < rad + self.robot_cfg.radius)):
                out[r][("robot", int(q))] = {"what": "robot", "label": "robot", "id": f"robot/{q}"}
        if active is not None:
            for r in np.nonzero(~active)[0]:
                out[r] = {}
        return out

    # -- sensing ----------------------------------------------------------------------------------
    def _near(self, r: int, xy):
        """Static primitives within laser range + 1 m of robot r, re-culled after it moves 1 m."""
        if np.hypot(*(xy - self._cull_at[r])) > 1.0:
            self._cull[r] = self.statics.near(xy, self.laser.config.range_max + 2.0)
            self._cull_at[r] = np.array(xy, np.float64)
        return self._cull[r]

    def scan(self, r: int = 0, active: np.ndarray | None = None, rear: bool = False) -> np.ndarray:
        """(beams,) float32 ranges of robot r: walls, objects, people and the other robots.
        rear: the beams behind the robot that complete its 180-degree scan to a full circle
        (laser.rear_half), counter-clockwise from just past its left."""
        cfg = self.laser.config
        pose = self.pose[r]
        laser = self.laser
        if rear:  # its mount turns it round
            laser = self._rear = self._rear or Laser(rear_half(cfg))
        si, ci = self._near(r, pose[:2])
        circles = [self.statics.circles[ci]]
        if self.crowd.n:
            circles.append(np.concatenate([self.crowd.pos, self.crowd.radius[:, None]], 1))
        if self.n_robots > 1:
            others = np.ones(self.n_robots, bool)
            others[r] = False
            if active is not None:
                others &= active
            circles.append(np.concatenate([self.pose[others, :2], np.full((others.sum(), 1), self.robot_cfg.radius)], 1))
        circles = np.concatenate(circles)
        reach = cfg.range_max + math.hypot(cfg.mount[0], cfg.mount[1])  # from the robot's centre
        near = np.hypot(circles[:, 0] - pose[0], circles[:, 1] - pose[1]) < reach + circles[:, 2]
        return laser.scan(pose, self.statics.segments[si], circles[near], self.noise_rng)

    def people(self) -> np.ndarray:
        return self.crowd.state if self.crowd.n else np.zeros((0, 5))

    def is_free(self, xy: np.ndarray, clearance: float) -> np.ndarray:
        """Static clearance check for candidate robot positions (N, 2)."""
        return self.statics.clearance(xy) >= clearance
