"""A laser's readings in the robot's frame, wherever the laser is mounted.

A LaserScan's `origin` is the laser's pose in base_link ([x, y, yaw]): where its beams start, and
which way its angle 0 looks. A real robot's laser sits off its centre (a few cm ahead, or at two
opposite corners), and a reading taken 15 cm ahead of the centre and drawn from the centre puts the
wall, or the person, 15 cm off. There are two ways to read a scan, and each node takes the one it
needs:

- `rays`: each reading as a ray in base_link, from the laser's own position. The localizer casts
  each one on the map, so it needs no more.
- `centred`: the scan a laser at base_link's origin would have read on the same beams. The RL policy
  was trained on such a scan, and the shield, the costmap and the supervisor read beam by beam.
  Each reading becomes a point of the robot's frame, and each beam of the centre reads what lies
  between the two neighbouring points it passes between, the nearest where several pairs do:
  - two readings on one surface (their points as close as a surface seen at a slant of 10 degrees
    or more puts them): the surface, so a wall seen from the side shows no holes;
  - any other pair: the nearer of the two. A gap between a near edge and the wall behind it is
    what the laser could not see, and it is shown as near, not as free.
  A beam that no reading reaches is NaN (REP-117: no measurement): the wedge beside the robot that
  a laser ahead of the centre cannot see.

A scan from a laser at the centre (origin [0, 0, 0]) is left as it is, and a laser only turned
there keeps its readings on its beams, with its angles turned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from shared.messages import LaserScan
from shared.poses import wrap

# Two neighbouring readings are on one surface when their points lie closer than a surface seen at
# GRAZE would put them (the adaptive breakpoint detector of Borges and Aldon, 2004), plus JOIN
GRAZE = math.radians(10)
JOIN = 0.05  # m
MAX_SPAN = 0.5  # rad: a pair spanning more, seen from the centre, is not filled (the seam of a full circle)


@dataclass(frozen=True)
class Rays:
    """Readings as rays in base_link: each one's start (x, y), heading and range (NaN: no reading;
    range_max: no return)."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    range: np.ndarray
    range_max: float

    def __len__(self) -> int:
        return len(self.range)

    def __add__(self, other: Rays) -> Rays:
        """Two lasers' readings of one instant together (a front and a rear laser)."""
        if other.range_max != self.range_max:
            raise ValueError(f"rays of range_max {self.range_max} and {other.range_max} cannot be scored together")
        return Rays(*(np.concatenate([a, b]) for a, b in ((self.x, other.x), (self.y, other.y),
                                                          (self.heading, other.heading), (self.range, other.range))),
                    range_max=self.range_max)


def _readings(scan: LaserScan) -> np.ndarray:
    """The ranges, with what is no reading (0, under range_min, NaN) as NaN and anything beyond
    range_max as range_max (no return)."""
    r = np.asarray(scan.ranges, np.float64)
    r = np.where(np.isnan(r) | (r <= 0) | (r < scan.range_min), np.nan, r)
    return np.minimum(r, scan.range_max)


def rays(scan: LaserScan) -> Rays:
    x, y, yaw = (float(v) for v in scan.origin)
    r = _readings(scan)
    n = len(r)
    heading = yaw + scan.angle_min + scan.angle_increment * np.arange(n)
    return Rays(np.full(n, x), np.full(n, y), heading, r, float(scan.range_max))


def centred(scan: LaserScan) -> LaserScan:
    """The scan as a laser at base_link's origin would have read it, on the laser's beams turned by
    its mount's yaw (see the module's docstring)."""
    x, y, yaw = (float(v) for v in scan.origin)
    if x == 0.0 and y == 0.0:
        return scan if yaw == 0.0 else replace(scan, angle_min=wrap(scan.angle_min + yaw), origin=[0.0, 0.0, 0.0])
    inc, beams, range_max = float(scan.angle_increment), len(scan.ranges), float(scan.range_max)
    a0 = wrap(scan.angle_min + yaw)
    if inc < 0:  # beams going clockwise: the same grid counter-clockwise, flipped back at the end
        a0, inc = a0 + inc * (beams - 1), -inc
    ray = rays(scan)
    r = np.nan_to_num(ray.range, nan=0.0)
    px, py = ray.x + r * np.cos(ray.heading), ray.y + r * np.sin(ray.heading)
    seen = ~np.isnan(ray.range)
    miss = seen & (ray.range >= range_max)
    rho = np.where(miss, range_max, np.minimum(np.hypot(px, py), range_max))  # what each reading says from the centre
    # each angle measured from the first beam, in [-inc/2, 2 pi - inc/2): beam k is at k * inc
    phi = np.mod(np.arctan2(py, px) - a0 + 0.5 * inc, 2 * math.pi) - 0.5 * inc
    # each pair of neighbouring readings: on one surface, or not
    step = min(abs(scan.angle_increment), 0.5 * GRAZE)
    reach = JOIN + np.fmin(ray.range[:-1], ray.range[1:]) * math.sin(step) / math.sin(GRAZE - step)
    joined = ~miss[:-1] & ~miss[1:] & (np.hypot(np.diff(px), np.diff(py)) <= reach)  # NaN compares False
    # the beams of the centre each pair spans
    i = np.flatnonzero(seen[:-1] & seen[1:])
    lo, hi = np.minimum(phi[i], phi[i + 1]), np.maximum(phi[i], phi[i + 1])
    keep = hi - lo <= MAX_SPAN
    i, lo, hi = i[keep], lo[keep], hi[keep]
    k0 = np.maximum(np.ceil(lo / inc).astype(int), 0)
    count = np.maximum(np.minimum(np.floor(hi / inc).astype(int), beams - 1) - k0 + 1, 0)
    pair = np.repeat(i, count)
    kk = np.repeat(k0, count) + np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    near, far = np.minimum(rho[pair], rho[pair + 1]), np.maximum(rho[pair], rho[pair + 1])
    sx, sy = px[pair], py[pair]
    ex, ey = px[pair + 1] - sx, py[pair + 1] - sy
    ux, uy = np.cos(a0 + kk * inc), np.sin(a0 + kk * inc)
    with np.errstate(divide="ignore", invalid="ignore"):  # a beam along the surface: its nearer end
        along = (sx * ey - sy * ex) / (ux * ey - uy * ex)  # where the beam crosses the segment
    along = np.where(np.isfinite(along), np.clip(along, near, far), near)
    out = np.full(beams, np.inf)
    np.minimum.at(out, kk, np.where(joined[pair], along, near))
    # a reading also reads on its nearest beam, unless it lies inside a surface (on a slant, half a
    # beam off is centimetres off): a lone one, a small thing, the end of a run
    inside = np.r_[False, joined] & np.r_[joined, False]
    k = np.rint(phi / inc).astype(int)
    own = seen & ~inside & (k >= 0) & (k < beams)
    np.minimum.at(out, k[own], rho[own])
    ranges = np.where(np.isinf(out), np.nan, out).astype(np.float32)
    if scan.angle_increment < 0:
        ranges, a0, inc = ranges[::-1].copy(), a0 + inc * (beams - 1), -inc
    return replace(scan, angle_min=a0, angle_increment=inc, ranges=ranges, range_min=0.0, origin=[0.0, 0.0, 0.0])
