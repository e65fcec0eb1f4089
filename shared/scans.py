"""A laser's readings in the robot's frame, wherever the laser is mounted.

A LaserScan's `origin` is the laser's pose in base_link ([x, y, yaw]): where its beams start, and
which way its angle 0 looks. A real robot's laser sits off its centre (a few cm ahead, or at two
opposite corners), and a reading taken 15 cm ahead of the centre and drawn from the centre puts the
wall, or the person, 15 cm off. There are two ways to read a scan, and each node takes the one it
needs:

- `rays`: each reading as a ray in base_link, from the laser's own position. The localizer casts
  each one on the map, so it needs no more.
- `centred`: the scan a laser at base_link's origin would have read, on the laser's own beams or on
  the beams a reader was built for (`onto`: the RL policy's 512 over the front 180 degrees, read
  from a 270- or 360-degree lidar, or from a laser turned a little on its mount; `coverage` says
  how many of them the laser looks along). The policy was trained on such a scan, and the shield,
  the costmap and the supervisor read beam by beam.
  Each reading becomes a point of the robot's frame, and each beam of the centre reads what lies
  between the two neighbouring points it passes between, the nearest where several pairs do:
  - two readings on one surface (their points no further apart than a surface at 10 degrees or
    more to the beams would put them): that surface, so a wall seen from the side shows no holes;
  - any other pair: the nearer of the two. A gap between a near edge and the wall behind it is
    what the laser could not see, and it is shown as near, not as free.
  A beam that no reading reaches is NaN (REP-117: no measurement); a reading of -inf (too close to
  measure) is something at the laser, and reads there.
- `blind`: which beams of the centred scan cross a stretch beside the robot that the laser cannot
  see, before they come into its view. A 180-degree laser 15 cm ahead of the centre sees nothing
  behind its own line, so the centre's beams more than about 57 degrees to either side first
  cross a strip it does not see, and then read what it saw beyond. What stands in the strip no
  single range can show: the shield is told, and keeps a person it tracked into it as out of
  view (coasting), not as gone. The policy, the costmap and the supervisor read the beam as it is.

A scan from a laser at the centre (origin [0, 0, 0]) is left as it is, and a laser only turned
there keeps its readings on its beams, with its angles turned.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from shared.messages import LaserScan
from shared.poses import wrap

# Two neighbouring readings are on one surface when their points lie closer than a surface seen at
# GRAZE would put them (the adaptive breakpoint detector of Borges and Aldon, 2004), plus JOIN
GRAZE = math.radians(10)
JOIN = 0.05  # m
BLIND = 0.1  # m: a beam of the centre crossing a longer stretch the laser cannot see is blind there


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


def _in_view(direction: np.ndarray, yaw: float, angle_min: float, increment: float, readings: int) -> np.ndarray:
    """Which directions (base_link) lie in the field of view of a laser turned by `yaw` whose beams go
    from angle_min by increment, half a beam either side."""
    first = angle_min if increment > 0 else angle_min + increment * (readings - 1)
    step = abs(increment)
    return np.mod(direction - yaw - first + 0.5 * step, 2 * math.pi) <= step * readings + 1e-9


@functools.lru_cache(maxsize=16)
def _blind(x: float, y: float, yaw: float, angle_min: float, increment: float, readings: int, a0: float,
           inc: float, beams: int, range_max: float) -> np.ndarray:
    """`blind` on the centre's grid (a0, inc, beams), for a laser at (x, y) turned by yaw with its own
    beams from angle_min: a stretch longer than BLIND, beyond the laser's own distance from the
    centre (inside the robot), before the beam comes into the laser's view. A mount never moves, so
    this is worked out once: 1 cm steps along each beam, each tested for the laser's field of view."""
    t = np.arange(0.0, range_max, 0.01)
    a = a0 + inc * np.arange(beams)
    px, py = np.cos(a)[:, None] * t - x, np.sin(a)[:, None] * t - y
    visible = _in_view(np.arctan2(py, px), yaw, angle_min, increment, readings)
    first = np.where(visible.any(1), t[visible.argmax(1)], np.inf)
    return first > math.hypot(x, y) + BLIND


Grid = tuple[float, float, int]  # beams counter-clockwise: (first angle, increment, beams), in base_link


def blind(scan: LaserScan, onto: Grid | None = None) -> np.ndarray | None:
    """Which beams of `centred(scan, onto)` cross a stretch beside the robot the laser cannot see
    before they come into its view (None: a laser at the centre sees along all its beams). Such a
    beam reads what the laser saw beyond; what stands in the stretch it cannot show: the shield
    keeps a person it tracks there as out of view, not as gone."""
    x, y, yaw = (float(v) for v in scan.origin)
    if x == 0.0 and y == 0.0:
        return None
    unseen = _blind(x, y, yaw, float(scan.angle_min), float(scan.angle_increment), len(scan.ranges),
                    *(onto or centred_grid(scan)), float(scan.range_max))
    return unseen[::-1] if onto is None and scan.angle_increment < 0 else unseen  # as `centred` gives them


def centred_grid(scan: LaserScan) -> Grid:
    """The laser's own beams turned by its mount's yaw, counter-clockwise: `centred`'s default grid."""
    a0, inc, beams = wrap(scan.angle_min + float(scan.origin[2])), float(scan.angle_increment), len(scan.ranges)
    return (a0 + inc * (beams - 1), -inc, beams) if inc < 0 else (a0, inc, beams)


def coverage(scan: LaserScan, onto: Grid) -> float:
    """The share of the grid's beams whose direction, from the laser's mount, lies in its field of
    view (half a beam either side): a scan read onto beams it does not look along has nothing there."""
    a0, inc, beams = onto
    return float(np.mean(_in_view(a0 + inc * np.arange(beams), float(scan.origin[2]), float(scan.angle_min),
                                  float(scan.angle_increment), len(scan.ranges))))


def centred(scan: LaserScan, onto: Grid | None = None) -> LaserScan:
    """The scan as a laser at base_link's origin would have read it (see the module's docstring), on
    the grid `onto` (the beams a reader was built for: the RL policy's), or on the laser's own beams
    turned by its mount's yaw."""
    x, y, yaw = (float(v) for v in scan.origin)
    own = centred_grid(scan)
    same = onto is None or (onto[2] == own[2] and abs(onto[1] - own[1]) < 1e-9 and abs(wrap(onto[0] - own[0])) < 1e-9)
    if x == 0.0 and y == 0.0 and same:
        return scan if yaw == 0.0 else replace(scan, angle_min=wrap(scan.angle_min + yaw), origin=[0.0, 0.0, 0.0])
    a0, inc, beams = onto or own  # a clockwise laser's beams, on its own grid, are flipped back at the end
    range_max = float(scan.range_max)
    circle = round(2 * math.pi / inc)  # beams on the grid's whole circle (`beams` of them a full scan)
    ray = rays(scan)
    # -inf is REP-117's "too close to measure": something at the laser, which is where it is drawn
    close = np.isneginf(np.asarray(scan.ranges, np.float64))
    r = np.where(close, max(float(scan.range_min), 0.02), np.nan_to_num(ray.range, nan=0.0))
    px, py = ray.x + r * np.cos(ray.heading), ray.y + r * np.sin(ray.heading)
    seen = ~np.isnan(ray.range) | close
    miss = seen & (ray.range >= range_max)
    rho = np.where(miss, range_max, np.minimum(np.hypot(px, py), range_max))  # what each reading says from the centre
    phi = np.mod(np.arctan2(py, px) - a0, 2 * math.pi) / inc  # each one's angle, in beams from the first
    # each pair of neighbouring readings (the last and the first too, for a laser that sees all round)
    n = len(ray)
    i = np.arange(n if abs(scan.angle_increment) * n >= 2 * math.pi - 1e-6 else n - 1)
    j = (i + 1) % n
    step = min(abs(scan.angle_increment), 0.5 * GRAZE)  # the laser's own spacing
    reach = JOIN + np.fmin(ray.range[i], ray.range[j]) * math.sin(step) / math.sin(GRAZE - step)
    joined = ~miss[i] & ~miss[j] & (np.hypot(px[j] - px[i], py[j] - py[i]) <= reach)  # NaN compares False
    # the beams of the centre between the two, the short way round
    both = seen[i] & seen[j]
    i, j, pair_joined = i[both], j[both], joined[both]
    arc = np.mod(phi[j] - phi[i] + 0.5 * circle, circle) - 0.5 * circle
    lo = np.where(arc < 0, phi[i] + arc, phi[i])
    k0 = np.ceil(lo).astype(int)
    count = np.maximum(np.floor(lo + np.abs(arc)).astype(int) - k0 + 1, 0)
    first, second = np.repeat(i, count), np.repeat(j, count)
    kk = np.repeat(k0, count) + np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    near, far = np.minimum(rho[first], rho[second]), np.maximum(rho[first], rho[second])
    sx, sy = px[first], py[first]
    ex, ey = px[second] - sx, py[second] - sy
    ux, uy = np.cos(a0 + kk * inc), np.sin(a0 + kk * inc)
    with np.errstate(divide="ignore", invalid="ignore"):  # a beam along the surface: its nearer end
        along = (sx * ey - sy * ex) / (ux * ey - uy * ex)  # where the beam crosses the segment
    along = np.where(np.isfinite(along), np.clip(along, near, far), near)
    kk %= circle
    on_grid = kk < beams
    out = np.full(beams, np.inf)
    np.minimum.at(out, kk[on_grid], np.where(np.repeat(pair_joined, count), along, near)[on_grid])
    # a reading also reads on its nearest beam, unless it lies inside a surface (on a slant, half a
    # beam off is centimetres off): a lone one, a small thing, the end of a run
    inside = np.bincount(np.r_[i[pair_joined], j[pair_joined]], minlength=n) >= 2  # joined on both sides
    k = np.rint(phi).astype(int) % circle
    lone = seen & ~inside & (k < beams)
    np.minimum.at(out, k[lone], rho[lone])
    ranges = np.where(np.isinf(out), np.nan, out).astype(np.float32)
    if onto is None and scan.angle_increment < 0:
        ranges, a0, inc = ranges[::-1].copy(), a0 + inc * (beams - 1), -inc
    return replace(scan, angle_min=a0, angle_increment=inc, ranges=ranges, range_min=0.0, origin=[0.0, 0.0, 0.0])
