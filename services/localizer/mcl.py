"""Monte Carlo localisation: a particle filter on the static map with the 2-D laser, as ROS's AMCL.

- **Motion.** Each particle moves by the wheel odometry's motion since the last update, in the
  odometry model of Thrun, Burgard and Fox (turn, drive, turn), with noise that grows with the
  motion (`alpha`, AMCL's "diff" model).
- **Measurement.** The likelihood field: a subset of the beams' end points is scored by each one's
  distance to the nearest obstacle of the static map, a Gaussian of sd `sigma_hit` mixed with a
  uniform `z_rand` for what the map does not have (people, other robots, a bag on the floor).
  Readings at range_max (nothing hit) or under range_min say nothing and are left out, and so
  are beams that end far from every obstacle of the map for nearly all particles (AMCL's beam
  skipping): they hit people, and a crowd standing together would otherwise read as a wall to fit.
- **Weights.** Neighbouring beams are not independent, so the log-likelihood is tempered
  (`beam_weight` per beam); the particles are resampled (low variance) when the effective number
  falls under half of them.
- **Updates** happen once the robot has moved `update_distance` or turned `update_angle` since the
  last one: a robot standing still keeps its particles' spread instead of collapsing it on the
  same scan again and again. A filter that has lost the robot (which is then held still) searches
  instead: at every scan its particles wander a few centimetres and are weighed again, so that it
  finds the pose again near where it lost it: within `search_reach` of its estimate then. Left to
  wander on, led by scans that fit nothing round there, they climbed to wrong places metres off
  (7 m in 12 s in a trial with one laser, the robot turning on the spot), which the lost rule
  could then take.

The estimate is the particles' weighted mean (the circular mean for the heading), and `spread`
how far they lie from it (m, the root of the xy variance): a filter whose particles have spread
over metres has lost the robot. A filter can also be sure and wrong (a robot carried elsewhere, or
slipped): `see_through` says so, from the scan at the pose. People, robots and anything else off
the map only shorten readings; a reading that goes on through a wall the map has there says the
pose is wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.poses import compose, inverse, wrap
from shared.scans import Rays
from shared.world import OccupancyMap, distance_field

OUTSIDE = 1e3  # m: the distance of a point off the map to any obstacle (so it scores as z_rand)


@dataclass(frozen=True)
class MclConfig:
    particles: int = 500
    beams: int = 90  # end points scored per update, evenly spaced over the readings
    sigma_hit: float = 0.1  # m
    z_hit: float = 0.9
    z_rand: float = 0.1
    beam_weight: float = 0.1  # the log-likelihood's power per beam (1: beams independent)
    skip_distance: float = 0.3  # m: a beam ending this far from the map's obstacles for ...
    skip_share: float = 0.3  # ... all but this share of the particles hit something not on the map
    alpha: tuple[float, float, float, float] = (0.05, 0.01, 0.02, 0.005)  # turn/turn, turn/m, m/m, m/turn
    update_distance: float = 0.05  # m
    update_angle: float = 0.05  # rad
    initial_sigma_xy: float = 0.25  # m: how well the initial pose is known
    initial_sigma_yaw: float = 0.1  # rad
    search_sigma_xy: float = 0.05  # m: how far the particles of a lost filter wander each update, to ...
    search_sigma_yaw: float = 0.02  # rad ... find the pose again round where it lost it, standing still
    search_reach: float = 2.0  # m: ... and no further from there (beyond, the search of the whole map finds it)
    see_through_beams: int = 120  # readings ray-cast on the map for `see_through`
    see_through_margin: float = 0.5  # m: a reading this much longer than the map's wall went through it
    see_through_min_walls: int = 8  # readings with a wall of the map in reach, for `see_through` to tell


def _in_range(rays: Rays) -> np.ndarray:
    """Indices of the readings that hit something in range: the rest say nothing of the pose."""
    r = rays.range
    return np.flatnonzero(np.isfinite(r) & (r >= 1e-3) & (r < rays.range_max - 1e-3))


class Mcl:
    def __init__(self, occupancy: OccupancyMap, config: MclConfig = MclConfig(), seed: int = 0):
        self.config = config
        self.map = occupancy
        self.rng = np.random.default_rng(seed)
        # to the nearest occupied cell: unknown space (behind walls, unmapped) is not a wall to hit, as in AMCL
        self._dist = distance_field(occupancy.occupied, occupancy.resolution)
        self.particles = np.zeros((config.particles, 3))
        self.weights = np.full(config.particles, 1.0 / config.particles)
        self.last_odom: tuple[float, float, float] | None = None
        self.updates = 0
        self.match = 1.0
        self.searched_from: np.ndarray | None = None  # (x, y): where the search began, while it goes on

    def reset(self, pose, sigma_xy: float | None = None, sigma_yaw: float | None = None) -> None:
        """Particles round a pose in the map, the spread the initial pose is known to."""
        c = self.config
        n = c.particles
        sxy = c.initial_sigma_xy if sigma_xy is None else sigma_xy
        syaw = c.initial_sigma_yaw if sigma_yaw is None else sigma_yaw
        self.particles = np.column_stack([self.rng.normal(pose[0], sxy, n), self.rng.normal(pose[1], sxy, n),
                                          wrap(self.rng.normal(pose[2], syaw, n))])
        self.weights = np.full(n, 1.0 / n)
        self.last_odom = None
        self.searched_from = None

    # -- the filter --------------------------------------------------------------------------------
    def update(self, odom_pose, rays: Rays, search: bool = False) -> bool:
        """Move the particles by the odometry since the last update and weigh them by the readings
        taken at `odom_pose` (shared/scans.py's rays, in base_link: one scan, or a front and a rear
        one together). False (nothing done) until the robot has moved enough,
        unless `search`: a lost robot is held still, so its particles wander a little and are
        weighed at every scan, moved or not."""
        odom_pose = tuple(float(v) for v in odom_pose)
        if not search:
            self.searched_from = None
        if self.last_odom is not None:
            fwd, left, turn = compose(inverse(self.last_odom), odom_pose)
            moved = math.hypot(fwd, left) >= self.config.update_distance or abs(turn) >= self.config.update_angle
            if not moved and not search:
                return False
            if self.searched_from is not None:  # a robot moved while lost (not held): its reach moves with it
                yaw = self.estimate()[2]
                self.searched_from += (math.cos(yaw) * fwd - math.sin(yaw) * left,
                                       math.sin(yaw) * fwd + math.cos(yaw) * left)
            self._move(self.last_odom, odom_pose)
        valid = _in_range(rays)
        if search and self.last_odom is not None and len(valid):  # a scan that says nothing: no search, no spread
            if self.searched_from is None:
                self.searched_from = np.asarray(self.estimate()[:2])
            self._wander()
        self.last_odom = odom_pose
        self._weigh(rays, valid)
        self.updates += 1
        return True

    def _move(self, a, b) -> None:
        a1, a2, a3, a4 = self.config.alpha
        dx, dy = b[0] - a[0], b[1] - a[1]
        trans = math.hypot(dx, dy)
        rot1 = wrap(math.atan2(dy, dx) - a[2]) if trans > 0.01 else 0.0
        if abs(rot1) > math.pi / 2:  # driving backwards: turn less and drive a negative distance
            rot1, trans = wrap(rot1 + math.pi), -trans
        rot2 = wrap(b[2] - a[2] - rot1)
        n = len(self.particles)
        sd_rot1 = math.sqrt(a1 * rot1 ** 2 + a2 * trans ** 2)
        sd_trans = math.sqrt(a3 * trans ** 2 + a4 * (rot1 ** 2 + rot2 ** 2))
        sd_rot2 = math.sqrt(a1 * rot2 ** 2 + a2 * trans ** 2)
        r1 = rot1 + self.rng.normal(0.0, sd_rot1, n)
        t = trans + self.rng.normal(0.0, sd_trans, n)
        r2 = rot2 + self.rng.normal(0.0, sd_rot2, n)
        p = self.particles
        heading = p[:, 2] + r1
        p[:, 0] += t * np.cos(heading)
        p[:, 1] += t * np.sin(heading)
        p[:, 2] = wrap(heading + r2)

    def _wander(self) -> None:
        c, p = self.config, self.particles
        p[:, :2] += self.rng.normal(0.0, c.search_sigma_xy, (len(p), 2))
        p[:, 2] = wrap(p[:, 2] + self.rng.normal(0.0, c.search_sigma_yaw, len(p)))
        off = p[:, :2] - self.searched_from
        d = np.hypot(off[:, 0], off[:, 1])
        far = d > c.search_reach  # back to the edge of the reach
        p[far, :2] = self.searched_from + off[far] * (c.search_reach / d[far])[:, None]

    def _weigh(self, rays: Rays, valid: np.ndarray) -> None:
        c = self.config
        if not len(valid):
            return  # nothing hit in range: the scan says nothing here
        use = valid[np.linspace(0, len(valid) - 1, min(c.beams, len(valid))).astype(int)]
        r, heading = rays.range[use], rays.heading[use]
        bx, by = rays.x[use] + r * np.cos(heading), rays.y[use] + r * np.sin(heading)  # end points in base_link
        p = self.particles
        cos, sin = np.cos(p[:, 2:3]), np.sin(p[:, 2:3])
        ex, ey = p[:, 0:1] + cos * bx - sin * by, p[:, 1:2] + sin * bx + cos * by  # ... in the map, per particle
        d = self._distance(ex, ey)
        # a beam that ends on nothing of the map for (nearly) every particle hit a person, not a wall:
        # scored, a crowd standing together reads as a wall to fit, and pulls the whole filter off
        near = d < c.skip_distance
        mapped = self.weights @ near >= c.skip_share
        if mapped.sum() >= 0.2 * len(r):  # ... unless most beams do: then it is the filter that is off
            d = d[:, mapped]
        p_hit = c.z_hit * np.exp(-0.5 * (d / c.sigma_hit) ** 2) + c.z_rand / rays.range_max
        log_w = c.beam_weight * np.log(p_hit).sum(1) + np.log(self.weights + 1e-300)
        w = np.exp(log_w - log_w.max())
        self.weights = w / w.sum()
        self.match = float(self.weights @ near.mean(1))  # the share of the readings the map explains
        if 1.0 / np.sum(self.weights ** 2) < 0.5 * len(self.weights):
            self._resample()

    def _distance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        rc = self.map.world_to_cell(np.stack([x, y], -1))
        h, w = self._dist.shape
        inside = (rc[..., 0] >= 0) & (rc[..., 0] < h) & (rc[..., 1] >= 0) & (rc[..., 1] < w)
        d = self._dist[np.clip(rc[..., 0], 0, h - 1), np.clip(rc[..., 1], 0, w - 1)]
        return np.where(inside, d, OUTSIDE)

    def _resample(self) -> None:
        n = len(self.weights)
        positions = (self.rng.random() + np.arange(n)) / n
        idx = np.minimum(np.searchsorted(np.cumsum(self.weights), positions), n - 1)
        self.particles = self.particles[idx]
        self.weights = np.full(n, 1.0 / n)

    # -- what it says ------------------------------------------------------------------------------
    def estimate(self) -> tuple[float, float, float]:
        w, p = self.weights, self.particles
        return (float(w @ p[:, 0]), float(w @ p[:, 1]),
                float(math.atan2(w @ np.sin(p[:, 2]), w @ np.cos(p[:, 2]))))

    def correction(self) -> tuple[float, float, float]:
        """map -> odom: the estimate composed with the inverse of the odometry pose it was made at, so
        that `compose(correction, odom)` is the map pose of any later odometry pose."""
        if self.last_odom is None:
            raise RuntimeError("no readings weighed since the reset: the correction is not known yet")
        return compose(self.estimate(), inverse(self.last_odom))

    def see_through(self, pose, rays: Rays) -> float | None:
        """The share of the readings that go on through a wall of the map, at `pose` (the readings as
        in `update`): among those the map says end on a wall short of range_max, the ones that end
        `see_through_margin` beyond it, or have no return at all (range_max: a laser that is
        covered reads as a wrong pose, and so may a dark surface). None where the map has walls in
        reach of fewer than `see_through_min_walls` readings: too few to tell (open space)."""
        c = self.config
        readable = np.flatnonzero(~np.isnan(rays.range))
        if not len(readable):
            return None
        use = readable[np.linspace(0, len(readable) - 1, min(c.see_through_beams, len(readable))).astype(int)]
        measured, range_max = rays.range[use], rays.range_max
        x, y, yaw = pose
        cos, sin = math.cos(yaw), math.sin(yaw)
        ox, oy = x + cos * rays.x[use] - sin * rays.y[use], y + sin * rays.x[use] + cos * rays.y[use]  # the lasers
        wall = self._ray_cast(ox, oy, yaw + rays.heading[use], range_max)
        on_map = wall < range_max - c.see_through_margin
        if on_map.sum() < c.see_through_min_walls:
            return None
        return float(np.mean(measured[on_map] > wall[on_map] + c.see_through_margin))

    def _ray_cast(self, x: np.ndarray, y: np.ndarray, headings: np.ndarray, range_max: float) -> np.ndarray:
        """Distance along each ray (from x, y along its heading) to the first occupied cell of the map
        (range_max: none)."""
        step = 0.5 * self.map.resolution
        s = np.arange(step, range_max, step)
        px, py = x[:, None] + np.cos(headings)[:, None] * s, y[:, None] + np.sin(headings)[:, None] * s
        rc = self.map.world_to_cell(np.stack([px, py], -1))
        h, w = self.map.occupied.shape
        inside = (rc[..., 0] >= 0) & (rc[..., 0] < h) & (rc[..., 1] >= 0) & (rc[..., 1] < w)
        hit = inside & self.map.occupied[np.clip(rc[..., 0], 0, h - 1), np.clip(rc[..., 1], 0, w - 1)]
        return np.where(hit.any(1), s[hit.argmax(1)], range_max)

    def spread(self) -> float:
        x, y, _ = self.estimate()
        w, p = self.weights, self.particles
        return float(math.sqrt(w @ ((p[:, 0] - x) ** 2 + (p[:, 1] - y) ** 2)))
