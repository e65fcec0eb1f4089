"""`snhi eval-policy`: fixed-seed episodes of the RL policy and the baselines, CrowdNav-style metrics.

    snhi eval-policy                                  # models/policy/policy.npz, 100 episodes a scenario
    snhi eval-policy --scenarios campus --episodes 400 --seed 0,2,3   # 400 on each seed, pooled
    snhi eval-policy --episodes 500 --markdown models/policy/eval.md --json eval.json
    snhi eval-policy --policy runs/policy/ckpt_0001234567.pt   # a training checkpoint (needs torch)
    snhi eval-policy --scenarios campus --seed 0,2,3 --jobs 2  # each seed and controller in its own process

Controllers, all run on the same scenarios and seeds:
- `policy`: the exported network (shared/policy.py, numpy), deterministic mean action, slowed
  where a goal close by lies inside its turning circle (`within_reach`, as the onboard navigator
  does with its waypoints);
- `shield`: the same policy behind the laser safety shield (shared/shield.py): the policy's action
  unless it would meet a mover the front laser tracks;
- `shield-360`: the same shield with the rear laser too, so that it tracks all round, as the
  onboard navigator runs it on the robot (the policy still reads its 180-degree scan only);
- `orca`: the robot follows its goal with ORCA (pyrvo) and sees every person's and robot's true
  position and velocity (privileged, as CrowdNav's ORCA baseline), the holonomic ORCA velocity
  turned into (v, w) for the differential drive;
- `orca-laser`: the same ORCA with the shielded policy's sensors: the map, and people and other
  robots only as the shield's laser tracker sees them, with its velocity estimates
  (`orca-laser-360`, experimental: on the front and rear lasers' tracks);
- `stop`: turns towards the goal and drives straight at it, and stops while the laser's minimum over
  the front +-60 deg is under --stop-distance.

Diagnostics (not in the default list; no robot has what they know): `shield-true-tracks` is
`shield-360` with every laser track that lies on a person given that person's true position,
velocity and size, and counted from its first scan (so it splits what sensing costs into the
people the laser tracks badly and those it does not track at all); `shield-true-now` is the shield
checking every person's and robot's true position and velocity all round, `shield-true-future` the
people's actual next 2.5 s, `shield-true-intent` that future if people stopped at the goal they walk
to now (with --own-crowd-streams, and `shield` run the same way to compare). `--shield-set
FIELD=VALUE,...` runs the shield controllers with other ShieldConfig settings, for experiments.

In campus and lab every controller steers at a carrot 2.5 m down the shortest path to its goal
(`--route-lookahead`), as the onboard planners feed the policy; `--route-lookahead 0` aims it
straight at goals that may lie behind walls.

Metrics per scenario: success / collision / timeout rates, success and collisions with their 95%
Wilson intervals (and, in brackets, the collisions with a person who came from outside the laser's
view: behind the robot for a 180 deg laser), mean time to goal and path length (over successes),
the minimum distance between the robot's and a person's edge (mean over episodes of the
per-episode minimum), and the fraction of time closer than 0.2 m (edge to edge, i.e. 0.2 m + radii
centre to centre) to a person; both count each episode's last state, where a collision is. Episodes
are counted per robot: the slots share them out by slot (episodes // robots each, one more for the
first episodes % robots), not by when they end, so short episodes are not over-represented. One
seed gives the same first episode in every slot to every controller; later episodes depend on when
earlier ones ended, so two controllers' figures are not paired episode by episode.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import functools
import json
import math
import multiprocessing
import os
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from types import SimpleNamespace
from typing import Sequence

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from services.sim.laser import LaserConfig
from services.sim.robot import wrap
from services.sim.vec_env import VecEnv, VecEnvConfig
from shared.policy import ObservationBuilder, Policy
from shared.shield import LaserShield, ShieldConfig, rotation


ROOT = Path(__file__).resolve().parents[2]
DEFAULT_POLICY = ROOT / "models" / "policy" / "policy.npz"
DISCOMFORT = 0.2  # metres edge to edge
STILL = 0.05  # m/s: a robot slower than this is standing
ROUTE_LOOKAHEAD = 2.5  # m, as the onboard navigator's look-ahead on its global path

# name -> (VecEnvConfig kwargs, has pedestrians)
SCENARIOS = {
    "circle_crossing5": ({"scenario": "circle_crossing", "people": 5, "num_robots": 10}, True),
    "circle_crossing10": ({"scenario": "circle_crossing", "people": 10, "num_robots": 10}, True),
    "campus": ({"scenario": "campus", "num_robots": 8}, True),
    "lab": ({"scenario": "lab", "num_robots": 8}, True),
    # in rounds (VecEnvConfig.circle_rounds): a robot sent back to its slot at once could land on another
    "robots_circle": ({"scenario": "robots_circle", "num_robots": 12, "circle_rounds": True}, False),
    "random": ({"scenario": "random", "num_robots": 16}, False),  # stage 1's static scenes (not in the default list)
    # 6 children who ignore the robot in an open 10 m square, 2 robots each (a training scene; not in the default list)
    "playground": ({"scenario": "playground", "people": 6, "num_robots": 8}, True),
}
DEFAULT_SCENARIOS = ("circle_crossing5", "circle_crossing10", "campus", "lab", "robots_circle")
CONTROLLERS = ("policy", "shield", "shield-360", "orca", "orca-laser", "stop")
# the shield with the learnt forecast (models/forecast); ORCA on the front and rear lasers' tracks
EXPERIMENTAL_CONTROLLERS = ("shield-forecast", "orca-laser-360")
# the shield on true positions (now, or the actual future): what sensing and prediction could give
DIAGNOSTIC_CONTROLLERS = ("shield-true-tracks", "shield-true-now", "shield-true-intent", "shield-true-future")


# -- controllers --------------------------------------------------------------------------------
class PolicyController:
    name = "policy"

    def __init__(self, policy: Policy):
        self.policy = policy
        self.fov = policy.layout.fov  # the laser it was trained with

    def reset(self, env: VecEnv, obs: dict):
        self.builder = ObservationBuilder(env.num_envs, self.policy.layout)
        self.x = self.builder.reset(obs["scan"], obs["goal"], obs["vel"])

    def act(self, env: VecEnv, obs: dict) -> np.ndarray:
        return self.policy.predict_batch(self.x)

    def observe(self, env: VecEnv, obs: dict, done: np.ndarray):
        self.x = self.builder.step(obs["scan"], obs["goal"], obs["vel"], done)


def laser_view(env: VecEnv, obs: dict, all_round: bool) -> np.ndarray:
    """The scans a laser tracker reads: the policy's, and with all_round the rear laser's after them."""
    return np.concatenate([obs["scan"], env.rear_scans()], 1) if all_round else obs["scan"]


class ShieldedController(PolicyController):
    """The policy behind the laser safety shield (shared.shield): its action unless a mover would meet it.
    With a forecaster (`shield-forecast`) the shield checks the movers' likely paths, not their velocity;
    settings: ShieldConfig fields that differ from the robot's shield (`--shield-set`, experiments)."""

    name = "shield"

    def __init__(self, policy: Policy, forecaster=None, settings: dict | None = None, all_round: bool = False):
        super().__init__(policy)
        self.forecaster = forecaster
        self.settings = settings or {}
        self.all_round = all_round
        if forecaster is not None:
            self.name = "shield-forecast"
        if all_round:
            self.name = "shield-360"

    def reset(self, env: VecEnv, obs: dict):
        super().reset(env, obs)
        self.shield = env.shield(self.forecaster, self.all_round, **self.settings)

    def act(self, env: VecEnv, obs: dict) -> np.ndarray:
        # the robot's pose stands in for its odometry: the shield sees people only in the laser
        self.shield.observe(laser_view(env, obs, self.all_round), env.poses, env.config.dt)
        return self.shield.filter(super().act(env, obs), obs["vel"])

    def observe(self, env: VecEnv, obs: dict, done: np.ndarray):
        super().observe(env, obs, done)
        self.shield.reset(done)


class OracleShield(LaserShield):
    """Diagnostic: the shield's check on people's and robots' true positions all round, with no
    tracking and no field of view, rather than on its laser tracks. `truth[i]` holds robot i's
    others (the controller sets it every step): positions now (M, 2), predicted positions (H, M, 2)
    and radii (M,), in the map. A body counts as a mover where it is within laser range and its
    predicted speed reaches min_speed at some point."""

    def __init__(self, base: LaserShield):
        super().__init__(len(base.tracks), base.angles, base.cfg)
        self.truth: list = [None] * len(self.tracks)

    def _movers(self, i: int):
        c, t = self.cfg, self.tracks[i]
        now, future, radius = self.truth[i]
        speed = np.linalg.norm(np.diff(np.concatenate([now[None], future]), axis=0), axis=-1).max(0) / c.dt
        moving = (np.hypot(*(now - t.pose[:2]).T) < c.range_max) & (speed >= c.min_speed)
        if not moving.any():
            return None
        R = rotation(t.pose[2])
        body = (now[moving] - t.pose[:2]) @ R
        gap = np.linalg.norm(t.points[:, None] - body[None], axis=-1) - radius[moving]
        static = t.points[(gap > 0.1).all(1)]  # the scan's points off the movers' bodies
        return (future[:, moving] - t.pose[:2]) @ R, radius[moving], static


class TrueTrackShield(LaserShield):
    """Diagnostic: the laser shield, where each track within 0.4 m of a person takes that person's
    true position, velocity and radius, and counts however young it is. `people[i]` holds robot i's
    scene's people (x, y, vx, vy, radius) in the map, set every step by the controller."""

    GATE = 0.4

    def __init__(self, base: LaserShield):
        super().__init__(len(base.tracks), base.angles, base.cfg)
        self.people: list = [np.zeros((0, 5))] * len(self.tracks)

    def _movers(self, i: int):
        t, people = self.tracks[i], self.people[i]
        if not (len(t.pos) and len(people)):
            return super()._movers(i)
        d = np.linalg.norm(t.pos[:, None] - people[None, :, :2], axis=-1)
        near = d.argmin(1)
        on = d[np.arange(len(d)), near] < self.GATE
        true = copy.copy(t)
        true.pos, true.vel, true.radius, true.age = t.pos.copy(), t.vel.copy(), t.radius.copy(), t.age.copy()
        true.pos[on], true.vel[on], true.radius[on] = people[near[on], :2], people[near[on], 2:4], people[near[on], 4]
        true.age[on] = np.maximum(t.age[on], self.cfg.min_age)
        self.tracks[i] = true
        try:
            return super()._movers(i)
        finally:
            self.tracks[i] = t


class TrueTrackController(ShieldedController):
    """`shield-true-tracks`: the all-round shield on its laser tracks with true states (TrueTrackShield)."""

    def __init__(self, policy: Policy, settings: dict | None = None):
        super().__init__(policy, settings=settings, all_round=True)
        self.name = "shield-true-tracks"

    def reset(self, env: VecEnv, obs: dict):
        super().reset(env, obs)
        self.shield = TrueTrackShield(self.shield)

    def act(self, env: VecEnv, obs: dict) -> np.ndarray:
        self.shield.people = [scene.people() for scene in env.scenes for _ in range(scene.n_robots)]
        return super().act(env, obs)


class OracleShieldController(ShieldedController):
    """The policy behind an OracleShield (diagnostic, no robot has this). knows: "now", every body's
    true position and velocity, kept constant as the laser shield assumes; "future", the people's true
    next 2.5 s (Scene.forecast; robots keep their velocity); "intent", that future if everybody stopped
    at the goal they walk to now. Against `shield` they split what is left between sensing, knowing
    where people head, and knowing where they turn next. The forecasts need --own-crowd-streams."""

    def __init__(self, policy: Policy, knows: str, settings: dict | None = None):
        if knows not in ("now", "intent", "future"):
            raise ValueError(f"knows: now, intent or future, not {knows!r}")
        super().__init__(policy, settings=settings)
        self.knows = knows
        self.name = f"shield-true-{knows}"

    def reset(self, env: VecEnv, obs: dict):
        if self.knows != "now" and not env.config.own_crowd_streams:
            raise ValueError(f"{self.name} forecasts the crowd: run it with --own-crowd-streams")
        super().reset(env, obs)
        self.shield = OracleShield(self.shield)
        self.forecasts: dict[int, list] = {}  # scene -> [people's positions over the coming steps, steps used]

    REFORECAST = 10  # steps a forecast is used at most
    TOLERANCE = 0.02  # m from the forecast that anybody may be before it is made anew

    def _forecast(self, s: int, scene, active, steps: int) -> np.ndarray:
        """The people's next `steps` positions, from a forecast made up to REFORECAST steps ago (it costs
        a crowd step per step ahead) while everybody is where it said. People who ignore the robots go
        where it says anyway; those who avoid them go elsewhere once a robot changes its velocity."""
        f = self.forecasts.get(s)
        pos = scene.people()[:, :2]
        stale = (f is None or f[1] >= self.REFORECAST or f[0].shape[1] != len(pos)
                 or (f[1] > 0 and np.abs(f[0][f[1] - 1] - pos).max(initial=0.0) > self.TOLERANCE))
        if stale:  # f[0][k]: where people will be k + 1 steps after the forecast; f[1]: steps since
            f = self.forecasts[s] = [scene.forecast(steps + self.REFORECAST, None if active.all() else active,
                                                    keep_goals=self.knows == "intent"), 0]
        f[1] += 1
        return f[0][f[1] - 1:f[1] - 1 + steps]

    def act(self, env: VecEnv, obs: dict) -> np.ndarray:
        times = self.shield.times[:, None, None]
        self.shield.truth = [(np.zeros((0, 2)), np.zeros((len(times), 0, 2)), np.zeros(0))] * env.num_envs  # parked
        i0 = 0
        for s, scene in enumerate(env.scenes):
            n = scene.n_robots
            active = ~env.parked[i0:i0 + n]
            people = scene.people()
            now = np.concatenate([people[:, :2], scene.pose[active, :2]])
            vel = np.concatenate([people[:, 2:4], scene.robot_world_velocity()[active]])
            radius = np.concatenate([people[:, 4], np.full(active.sum(), scene.robot_cfg.radius)])
            future = now[None] + vel[None] * times
            if self.knows != "now":  # the people's forecast; robots keep their velocity
                future[:, :len(people)] = self._forecast(s, scene, active, len(times))
            body = len(people) + np.cumsum(active) - 1  # each active robot's own row
            for k in np.nonzero(active)[0]:
                others = np.arange(len(now)) != body[k]
                self.shield.truth[i0 + k] = now[others], future[:, others], radius[others]
            i0 += n
        return super().act(env, obs)


class StopController:
    """Straight at the goal; stop while something is within `stop_distance` in front."""

    name = "stop"
    fov = math.pi  # the robot's default laser (it looks only +-60 deg ahead)

    def __init__(self, stop_distance: float = 0.5, half_fov: float = math.radians(60)):
        self.stop_distance, self.half_fov = stop_distance, half_fov

    def reset(self, env, obs):
        self.front = np.abs(env.config.laser.angles()) <= self.half_fov

    def act(self, env, obs):
        rc = env.config.robot
        ang = obs["goal"][:, 1].astype(np.float64)
        w = np.clip(2.0 * ang, -rc.w_max, rc.w_max)
        v = rc.v_max * np.clip(np.cos(ang), 0, 1) ** 4 * np.clip(obs["goal"][:, 0] / 0.5, 0.3, 1.0)
        blocked = obs["scan"][:, self.front].min(1) < self.stop_distance
        return np.stack([np.where(blocked, 0.0, v), w], 1)

    def observe(self, env, obs, done):
        pass


class OrcaController:
    """Goal-following ORCA with ground-truth people and robots (privileged information)."""

    name = "orca"

    def __init__(self, time_horizon: float = 3.0, margin: float = 0.05, jitter: float = 0.05, seed: int = 0):
        self.time_horizon, self.margin, self.jitter, self.seed = time_horizon, margin, jitter, seed

    def _new_sim(self, env, scene):
        import pyrvo

        sim = pyrvo.RVOSimulator()
        sim.set_time_step(env.config.dt)
        for poly in scene.crowd._obstacles:  # the map's walls and objects: the robot has the map
            sim.add_obstacle(poly)
        sim.process_obstacles()
        return sim

    def _add_robot(self, sim, env):
        rc = env.config.robot
        sim.add_agent((0.0, 0.0), 5.0, 10, self.time_horizon, 1.0, rc.radius + self.margin, rc.v_max, (0.0, 0.0))

    def _add_other(self, sim, xy, vel, radius):
        """A person or another robot, expected to keep its velocity."""
        sim.add_agent((0.0, 0.0), 5.0, 10, self.time_horizon, 1.0, 0.1, 2.0, (0.0, 0.0))
        self._set_other(sim, sim.get_num_agents() - 1, xy, vel, radius)

    def _set_other(self, sim, agent, xy, vel, radius):
        vel = (float(vel[0]), float(vel[1]))
        sim.set_agent_position(agent, (float(xy[0]), float(xy[1])))
        sim.set_agent_velocity(agent, vel)
        sim.set_agent_pref_velocity(agent, vel)
        sim.set_agent_radius(agent, float(radius) + 0.02)

    def reset(self, env, obs):
        # perturbs preferred velocities (breaks symmetric deadlocks); reseeded, so a run is its seed's
        self.rng = np.random.default_rng(self.seed)
        self.sims = []
        for scene in env.scenes:
            sim = self._new_sim(env, scene)
            for _ in range(scene.n_robots):
                self._add_robot(sim, env)
            for p in scene.people():
                self._add_other(sim, p[:2], (0.0, 0.0), p[4])
            self.sims.append(sim)

    def _set_robot(self, sim, agent, env, scene, k, i):
        """Robot k of the scene (global index i) as ORCA agent `agent`, preferring to head for its target."""
        x, y = (float(scene.pose[k, 0]), float(scene.pose[k, 1])) if not env.parked[i] else (1e4 + 10.0 * k, 1e4)
        sim.set_agent_position(agent, (x, y))
        sim.set_agent_velocity(agent, tuple(float(u) for u in scene.robot_world_velocity()[k]))
        d = env.target[i] - scene.pose[k, :2]  # the goal, or the carrot on the route in the worlds
        dist = float(np.hypot(*d))
        pv = d / max(dist, 1e-9) * env.config.robot.v_max * min(1.0, dist / 0.5) + self.rng.normal(0.0, self.jitter, 2)
        sim.set_agent_pref_velocity(agent, (float(pv[0]), float(pv[1])))

    @staticmethod
    def _drive(sim, agent, yaw, rc) -> tuple[float, float]:
        """ORCA's holonomic velocity as (v, w) for the differential drive."""
        vx, vy = sim.get_agent_velocity(agent).to_tuple()
        sp = math.hypot(vx, vy)
        err = float(wrap(math.atan2(vy, vx) - yaw)) if sp > 1e-3 else 0.0
        return sp * max(math.cos(err), 0.0), float(np.clip(3.0 * err, -rc.w_max, rc.w_max))

    def act(self, env, obs):
        out = np.zeros((env.num_envs, 2))
        i0 = 0
        for scene, sim in zip(env.scenes, self.sims):
            n = scene.n_robots
            for k in range(n):
                self._set_robot(sim, k, env, scene, k, i0 + k)
            for j, p in enumerate(scene.people()):
                self._set_other(sim, n + j, p[:2], p[2:4], p[4])
            sim.do_step()
            for k in range(n):
                out[i0 + k] = self._drive(sim, k, scene.pose[k, 2], env.config.robot)
            i0 += n
        return out

    def observe(self, env, obs, done):
        pass


class SensedOrcaController(OrcaController):
    """ORCA with the robot's own sensors: the map's statics, and people and other robots only as the
    laser tracks them (the shield's tracker, shared.shield), each with its estimated velocity. The
    fair classical counterpart of the shielded policy."""

    name = "orca-laser"

    def __init__(self, all_round: bool = False):
        """all_round: it tracks with the rear laser too, as `shield-360` does (`orca-laser-360`)."""
        super().__init__()
        self.all_round = all_round
        if all_round:
            self.name = "orca-laser-360"

    def reset(self, env, obs):
        # Every narrow cluster is a body to ORCA: the shield's flat-cluster filter (min_bulge) also drops
        # slivers of people and robots, and cost ORCA collisions (4.2% against 2.7% in the campus)
        self.rng = np.random.default_rng(self.seed)
        self.tracker = env.shield(all_round=self.all_round, min_bulge=0.0)
        # One ORCA problem per robot, what it alone sees. Each keeps a pool of agents for the tracks,
        # unused ones parked far away: pyrvo's clear_agents leaves its agent tree pointing at freed
        # agents (runs were not reproducible), and a fresh simulator per step would rebuild the map.
        self.sims = [self._new_sim(env, scene) for scene in env.scenes for _ in range(scene.n_robots)]
        for sim in self.sims:
            self._add_robot(sim, env)

    def act(self, env, obs):
        self.tracker.observe(laser_view(env, obs, self.all_round), env.poses, env.config.dt)
        out = np.zeros((env.num_envs, 2))
        i = 0
        for scene in env.scenes:
            for k in range(scene.n_robots):
                sim, t = self.sims[i], self.tracker.tracks[i]
                self._set_robot(sim, 0, env, scene, k, i)
                while sim.get_num_agents() < 1 + len(t.pos):
                    self._add_other(sim, (0.0, 0.0), (0.0, 0.0), 0.1)
                for j in range(1, sim.get_num_agents()):
                    if j <= len(t.pos):
                        self._set_other(sim, j, t.pos[j - 1], t.vel[j - 1], t.radius[j - 1])
                    else:
                        self._set_other(sim, j, (1e4 + 10.0 * j, -1e4), (0.0, 0.0), 0.1)
                sim.do_step()
                out[i] = self._drive(sim, 0, scene.pose[k, 2], env.config.robot)
                i += 1
        return out

    def observe(self, env, obs, done):
        self.tracker.reset(done)


# -- episodes -----------------------------------------------------------------------------------
def evaluate(controller, scenario: str, episodes: int, seed: int | Sequence[int] = 0, max_steps: int | None = None,
             invisible: bool = False, route_lookahead: float | None = ROUTE_LOOKAHEAD,
             own_crowd_streams: bool = False, laser_noise: float = 0.0) -> dict:
    """seed: one seed, or several: `episodes` on each, pooled (a seed draws the crowd, and seeds differ
    by more than one seed's binomial interval), with each seed's rates under "per_seed".
    invisible: people ignore the robot (CrowdNav's harder protocol; the VecEnv default is that they see it).
    route_lookahead: in campus and lab every controller steers at a carrot this far down the shortest
    path to its goal, as the robot's planners feed it (None: straight at the goal).
    own_crowd_streams: VecEnvConfig.own_crowd_streams (for shield-true-future).
    laser_noise: m, Gaussian noise on every laser return (the policy was trained without)."""
    seeds = [seed] if isinstance(seed, int) else list(seed)
    return pooled([seed_rows(controller, scenario, episodes, sd, max_steps, invisible, route_lookahead,
                             own_crowd_streams, laser_noise) for sd in seeds], seeds)


def seed_rows(controller, scenario: str, episodes: int, seed: int, max_steps: int | None = None,
              invisible: bool = False, route_lookahead: float | None = ROUTE_LOOKAHEAD,
              own_crowd_streams: bool = False, laser_noise: float = 0.0) -> tuple[list[dict], float]:
    """The episodes of one seed (evaluate's arguments), one row each, and the seconds they took."""
    kw, has_people = SCENARIOS[scenario]
    cfg = VecEnvConfig(**kw, max_steps=max_steps or 400, people_see_robot=not invisible,
                       route_lookahead=route_lookahead or None, own_crowd_streams=own_crowd_streams,
                       laser=LaserConfig(fov=getattr(controller, "fov", math.pi),  # the policy's own laser
                                         noise_std=laser_noise))
    t0 = time.time()
    rows = _episodes(controller, cfg, has_people, episodes, seed)
    return rows, time.time() - t0


def pooled(per_seed: list[tuple[list[dict], float]], seeds: Sequence[int]) -> dict:
    """The summary of several seeds' episodes pooled, with each seed's rates under "per_seed" when
    there are several; "seconds" is the time the seeds took, added up (run side by side, more than
    the wall clock's)."""
    out = summarise([r for rows, _ in per_seed for r in rows], sum(sec for _, sec in per_seed))
    if len(seeds) > 1:
        out["per_seed"] = {sd: {k: v for k, v in summarise(rows, 0.0).items() if k in ("success", "collision", "timeout")}
                           for sd, (rows, _) in zip(seeds, per_seed)}
    return out


def _episodes(controller, cfg: VecEnvConfig, has_people: bool, episodes: int, seed: int) -> list[dict]:
    """One row per episode of `controller` in a fresh VecEnv(cfg) reset with `seed`."""
    env = VecEnv(cfg)
    obs = env.reset(seed=seed)
    controller.reset(env, obs)
    N = env.num_envs
    # each slot's number of episodes, chosen by slot index (not by when episodes end): `episodes` in all
    quota = episodes // N + (np.arange(N) < episodes % N)
    count = np.zeros(N, np.int64)
    path = np.zeros(N)
    min_person = np.full(N, np.inf)
    close_steps = np.zeros(N)
    rows = []
    prev_xy = np.concatenate([s.pose[:, :2] for s in env.scenes])
    hit_unseen = np.zeros(N, bool)  # the episode ended on a person the laser could not see
    hit_what = [""] * N  # what the episode's collision was with: person, object, wall, robot
    hit_still = np.zeros(N, bool)  # the robot stood (under STILL m/s, before and during the step) when hit
    hit_blind = np.zeros(N, bool)  # the person hit does not react to robots (the campus's children, --invisible)
    step_cap = int(quota.max()) * cfg.max_steps + 10
    for _ in range(step_cap):
        if (count >= quota).all():
            break
        # person distances in the current state
        poses = env.poses
        people = [s.people().copy() for s in env.scenes]
        gaps = env.person_gaps()
        min_person = np.minimum(min_person, gaps)
        close_steps += gaps < DISCOMFORT
        act = controller.act(env, obs)
        standing = (np.abs(obs["vel"][:, 0]) < STILL) & (np.abs(act[:, 0]) < STILL)
        obs, _, term, trunc, infos = env.step(act)
        for e in env.events:
            hit_what[e["robot"]] = hit_what[e["robot"]] or e["what"]
            hit_still[e["robot"]] |= standing[e["robot"]]
            if e["what"] == "person":
                i, j = e["robot"], int(e["id"].split("/")[1])
                px, py = people[e["scene"]][j, :2]
                bearing = wrap(math.atan2(py - poses[i, 1], px - poses[i, 0]) - poses[i, 2])
                hit_unseen[i] |= abs(bearing) > cfg.laser.fov / 2
                hit_blind[i] |= not env.scenes[e["scene"]].crowd.reacts[j]
        xy = np.concatenate([s.pose[:, :2] for s in env.scenes])
        done = term | trunc
        fresh = done | env.restarted  # episodes that start this step: with a done, or at a new round
        path += np.where(fresh, 0.0, np.linalg.norm(xy - prev_xy, axis=1))
        for i in np.nonzero(done)[0]:
            if count[i] < quota[i]:
                inf = infos[i]
                path[i] += float(np.hypot(*(inf["terminal_pose"][:2] - prev_xy[i])))  # the episode's last step
                min_person[i] = min(min_person[i], inf["terminal_person_gap"])  # and its last state
                steps = inf["episode"]["l"]
                rows.append({"slot": int(i), "success": inf["is_success"], "collision": inf["collided"],
                             "timeout": inf["TimeLimit.truncated"], "time": steps * cfg.dt, "path": path[i],
                             "min_person": float(min_person[i]) if has_people else float("nan"),
                             "close_frac": float(close_steps[i] / steps) if has_people else float("nan"),
                             "hit_unseen": bool(hit_unseen[i] and inf["collided"]),
                             "hit_what": hit_what[i] if inf["collided"] else "",
                             "hit_still": bool(hit_still[i] and inf["collided"]),
                             "hit_blind": bool(hit_blind[i] and inf["collided"])})
            count[i] += 1
            path[i], min_person[i], close_steps[i], hit_unseen[i], hit_what[i] = 0.0, np.inf, 0, False, ""
            hit_still[i] = hit_blind[i] = False
        controller.observe(env, obs, fresh)
        prev_xy = xy
    return rows


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a rate k / n: how far two controllers' rates must differ to mean it."""
    if n == 0:
        return float("nan"), float("nan")
    p, zz = k / n, z * z
    mid, half = (p + zz / (2 * n)) / (1 + zz / n), z * math.sqrt(p * (1 - p) / n + zz / (4 * n * n)) / (1 + zz / n)
    return max(mid - half, 0.0), min(mid + half, 1.0)


def summarise(rows: list[dict], seconds: float) -> dict:
    n = len(rows)
    ok = [r for r in rows if r["success"]]
    hits = sum(r["collision"] for r in rows)
    f = lambda key, rs: float(np.nanmean([r[key] for r in rs])) if rs and not all(np.isnan(r[key]) for r in rs) else float("nan")
    return {"episodes": n, "success": len(ok) / max(n, 1), "success_ci95": wilson(len(ok), n),
            "collision": hits / max(n, 1), "collision_ci95": wilson(hits, n),
            "timeout": sum(r["timeout"] for r in rows) / max(n, 1),
            # collisions with a person who came from outside the laser's field of view (behind the robot)
            "collision_unseen": sum(r["hit_unseen"] for r in rows) / max(n, 1),
            # collisions that found the robot standing: something ran into it (it cannot back away, v >= 0)
            "collision_still": sum(r["hit_still"] for r in rows) / max(n, 1),
            # collisions with a person who does not see the robot and so does not give way
            "collision_blind": sum(r["hit_blind"] for r in rows) / max(n, 1),
            "collisions_with": dict(Counter(r["hit_what"] for r in rows if r["hit_what"])),
            "time_to_goal": f("time", ok), "path_length": f("path", ok),
            "min_person_dist": f("min_person", rows), "close_frac": f("close_frac", rows), "seconds": seconds}


def fmt(x, pct=False, digits=2):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{100 * x:.1f}%" if pct else f"{x:.{digits}f}"


def markdown(results: dict, episodes: int) -> str:
    header = ("| scenario | controller | episodes | success [95% interval] | collision [95% interval] (unseen, standing, blind) | timeout | "
              "time to goal (s) | path (m) | min dist to person (m) | time < 0.2 m of a person |")
    lines = [header, "|---|---|---|---|---|---|---|---|---|---|"]
    ci = lambda lo_hi: f"[{100 * lo_hi[0]:.1f}–{100 * lo_hi[1]:.1f}]"
    for sc, per in results.items():
        for ctrl, r in per.items():
            lines.append(f"| {sc} | {ctrl} | {r['episodes']} | {fmt(r['success'], True)} {ci(r['success_ci95'])} | "
                         f"{fmt(r['collision'], True)} {ci(r['collision_ci95'])} "
                         f"({fmt(r['collision_unseen'], True)}, {fmt(r['collision_still'], True)}, "
                         f"{fmt(r.get('collision_blind'), True)}) | "
                         f"{fmt(r['timeout'], True)} | {fmt(r['time_to_goal'])} | {fmt(r['path_length'])} | "
                         f"{fmt(r['min_person_dist'])} | {fmt(r['close_frac'], True)} |")
    return "\n".join(lines)


def load_policy(path) -> Policy:
    path = Path(path)
    if path.suffix == ".pt":  # a training checkpoint: rebuild the network and export it (needs torch)
        import torch

        from models.policy.train_ppo import ActorCritic, export_policy
        from shared.policy import ObsLayout

        blob = torch.load(path, weights_only=False, map_location="cpu")
        m = ActorCritic(ObsLayout(**blob["layout"]), blob["args"].get("shared_trunk", True))
        m.load_state_dict(blob["model"])
        st = blob["state"]
        return export_policy(m, None, {"step": st["step"], "train_seconds": st["seconds"], "stage": st["stage"],
                                       "checkpoint": str(path)})
    return Policy.load(path)


def make_controller(name: str, args) -> object:
    if name == "policy":
        return PolicyController(load_policy(args.policy))
    if name == "shield":
        return ShieldedController(load_policy(args.policy), settings=args.shield_set)
    if name == "shield-360":
        return ShieldedController(load_policy(args.policy), settings=args.shield_set, all_round=True)
    if name == "shield-forecast":
        from shared.forecast import Forecaster

        return ShieldedController(load_policy(args.policy), Forecaster.load(args.forecast), args.shield_set)
    if name == "shield-true-tracks":
        return TrueTrackController(load_policy(args.policy), args.shield_set)
    if name in DIAGNOSTIC_CONTROLLERS:
        return OracleShieldController(load_policy(args.policy), name.removeprefix("shield-true-"), args.shield_set)
    if name == "orca":
        return OrcaController()
    if name in ("orca-laser", "orca-laser-360"):
        return SensedOrcaController(all_round=name.endswith("-360"))
    if name == "stop":
        return StopController(args.stop_distance)
    raise ValueError(f"unknown controller {name!r}; have {CONTROLLERS + EXPERIMENTAL_CONTROLLERS + DIAGNOSTIC_CONTROLLERS}")


def shield_settings(text: str) -> dict:
    """"hesitant_speed=0.6,margin=0.15" -> ShieldConfig fields, each value of its field's type."""
    defaults, out = ShieldConfig(), {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, sep, value = (t.strip() for t in item.partition("="))
        if not sep or not hasattr(defaults, key):
            raise argparse.ArgumentTypeError(f"{item!r}: want FIELD=VALUE with a ShieldConfig field "
                                             f"({', '.join(f.name for f in dataclasses.fields(ShieldConfig))})")
        out[key] = type(getattr(defaults, key))(value)
    return out


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", default=str(DEFAULT_POLICY), help="policy .npz (or a training checkpoint .pt)")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per scenario and controller")
    parser.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS), help=f"comma-separated: {', '.join(SCENARIOS)}")
    parser.add_argument("--controllers", default=",".join(CONTROLLERS),
                        help=f"comma-separated: {', '.join(CONTROLLERS + EXPERIMENTAL_CONTROLLERS)}; "
                             f"diagnostics: {', '.join(DIAGNOSTIC_CONTROLLERS)}")
    parser.add_argument("--forecast", default=str(ROOT / "models" / "forecast" / "forecast.npz"),
                        help="shield-forecast: the forecaster (models/forecast/train.py)")
    parser.add_argument("--shield-set", type=shield_settings, default={}, metavar="FIELD=VALUE,...",
                        help="the shield controllers: ShieldConfig fields changed from the robot's (experiments)")
    parser.add_argument("--seed", type=lambda t: [int(x) for x in t.split(",")], default=[0],
                        help="seed, or comma-separated seeds: --episodes on each, pooled (e.g. 0,2,3)")
    parser.add_argument("--max-steps", type=int, default=400, help="episode limit in steps of 0.1 s")
    parser.add_argument("--world-max-steps", type=int, default=900,
                        help="episode limit in campus and lab (goals there are 5-40 m apart)")
    parser.add_argument("--route-lookahead", type=float, default=ROUTE_LOOKAHEAD,
                        help="campus and lab: steer at a carrot this far down the shortest path (0: at the goal)")
    parser.add_argument("--invisible", action="store_true",
                        help="people do not see the robot (CrowdNav protocol); by default they avoid it")
    parser.add_argument("--laser-noise", type=float, default=0.0, metavar="M",
                        help="Gaussian noise (m, standard deviation) on every laser return, front and rear")
    parser.add_argument("--own-crowd-streams", action="store_true",
                        help="each crowd draws from its own random stream (VecEnvConfig.own_crowd_streams; other "
                             "crowds than the default's), which shield-true-future needs")
    parser.add_argument("--stop-distance", type=float, default=0.5, help="stop baseline: front laser threshold (m)")
    parser.add_argument("--jobs", type=int, default=1, metavar="N",
                        help="run the (scenario, controller, seed) units in N processes side by side; "
                             "the results are those of one process")
    parser.add_argument("--json", help="write the results here as JSON")
    parser.add_argument("--markdown", help="write the table here as Markdown")


def _unit(args, scenario: str, controller: str, seed: int) -> tuple[list[dict], float]:
    """One seed of one controller in one scenario, as `run` asks for it (in a worker process with --jobs)."""
    ms = args.world_max_steps if scenario in ("campus", "lab") else args.max_steps
    return seed_rows(make_controller(controller, args), scenario, args.episodes, seed, ms, args.invisible,
                     args.route_lookahead, args.own_crowd_streams, args.laser_noise)


class _InProcess:
    """ProcessPoolExecutor's submit for --jobs 1: each unit runs here when its result is asked for."""

    def submit(self, fn, *fn_args):
        return SimpleNamespace(result=functools.partial(fn, *fn_args))


def _print_row(s: str, c: str, r: dict) -> None:
    print(f"{s:18s} {c:7s} n={r['episodes']:4d} success {fmt(r['success'], True):>6s} "
          f"collision {fmt(r['collision'], True):>6s} {r['collisions_with']} timeout {fmt(r['timeout'], True):>6s} "
          f"time {fmt(r['time_to_goal'])} s path {fmt(r['path_length'])} m "
          f"min-person {fmt(r['min_person_dist'])} m close {fmt(r['close_frac'], True)} ({r['seconds']:.0f} s)",
          flush=True)
    for sd, q in r.get("per_seed", {}).items():
        print(f"{'':18s} {'':7s} seed {sd}: success {fmt(q['success'], True)} collision "
              f"{fmt(q['collision'], True)} timeout {fmt(q['timeout'], True)}", flush=True)


def run(args) -> int:
    import sys

    results: dict[str, dict] = {}
    scen = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    for s in scen:
        if s not in SCENARIOS:
            print(f"unknown scenario {s!r}; have {', '.join(SCENARIOS)}", file=sys.stderr)
            return 2
    ctrls = [c.strip() for c in args.controllers.split(",") if c.strip()]
    meta = {}
    if {"policy", "shield", "shield-360", "shield-forecast", *DIAGNOSTIC_CONTROLLERS} & set(ctrls):
        pol = load_policy(args.policy)
        meta = {k: pol.meta.get(k) for k in ("step", "train_seconds", "stage", "checkpoint")}
        print(f"policy {args.policy}: {meta}", flush=True)
    if args.shield_set:
        print(f"shield settings: {args.shield_set}", flush=True)
    # every (scenario, controller, seed) is a unit of its own: the same episodes in one process or in many
    units = [(s, c, sd) for s in scen for c in ctrls for sd in args.seed]
    # spawn: each worker a fresh interpreter, not a fork of this one (which may hold torch's threads)
    with (ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) if args.jobs > 1
          else contextlib.nullcontext(_InProcess())) as pool:
        # the shield controllers' units take 2-3 times as long as the others: started first, none of them
        # is left to run alone at the end while the other workers idle
        pending = {u: pool.submit(_unit, args, *u) for u in sorted(units, key=lambda u: not u[1].startswith("shield"))}
        for s in scen:
            results[s] = {}
            for c in ctrls:
                results[s][c] = r = pooled([pending[s, c, sd].result() for sd in args.seed], args.seed)
                _print_row(s, c, r)
    table = markdown(results, args.episodes)
    print()
    print(table)
    if args.json:
        Path(args.json).write_text(json.dumps({"policy": str(args.policy), "meta": meta, "seed": args.seed,
                                               "invisible": args.invisible, "own_crowd_streams": args.own_crowd_streams,
                                               "laser_noise": args.laser_noise,
                                               "shield_set": args.shield_set,
                                               "route_lookahead": args.route_lookahead, "episodes": args.episodes,
                                               "results": results}, indent=1))
    if args.markdown:
        Path(args.markdown).write_text(table + "\n")
    return 0
