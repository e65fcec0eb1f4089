"""A 2-D laser scanner: analytic ray casting against segments and circles, vectorised over beams.

Beams are ordered counter-clockwise from angle_min (the ROS LaserScan convention), so beam 0 looks to
the robot's right and the last beam to its left. A beam that hits nothing returns range_max (what
Long et al.'s policy expects as input), not inf.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np

from shared.messages import laser_beams
from shared.poses import compose


@dataclass(frozen=True)
class LaserConfig:
    beams: int = 512
    fov: float = math.pi  # radians, centred on the robot's heading
    range_max: float = 6.0
    range_min: float = 0.0
    noise_std: float = 0.0  # metres, Gaussian, added to hits only
    mount: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the laser in base_link (x, y, yaw)

    @property
    def angle_min(self) -> float:
        return laser_beams(self.fov, self.beams)[0]

    @property
    def angle_max(self) -> float:
        return self.angle_min + (self.beams - 1) * self.angle_increment

    @property
    def angle_increment(self) -> float:
        return laser_beams(self.fov, self.beams)[1]

    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.beams)


def add_laser_args(parser: argparse.ArgumentParser) -> None:
    """The robot's laser, as `snhi sim` and the evaluations that run the simulator set it."""
    parser.add_argument("--laser-fov", type=float, default=180.0, metavar="DEG",
                        help="the laser's field of view, centred ahead; the RL policy reads any that looks along the "
                             "180 deg it was trained on (default %(default)s)")
    parser.add_argument("--laser-beams", type=int, default=512, metavar="N",
                        help="its beams, evenly over the field of view (default %(default)s)")
    parser.add_argument("--laser-mount", type=float, nargs=2, default=(0.0, 0.0), metavar=("X", "Y"),
                        help="where the front laser sits on the robot (m, in base_link; a rear laser sits opposite, "
                             "at -X -Y, turned round); the scans say so in their origin (default: the centre)")


def laser_from_args(args: argparse.Namespace, robot_radius: float) -> LaserConfig:
    """The LaserConfig `add_laser_args`'s flags name; ValueError, naming the flag, for one that cannot be."""
    if not 0 < args.laser_fov <= 360:
        raise ValueError("--laser-fov must be in (0, 360] degrees")
    if args.laser_beams < 2:
        raise ValueError("--laser-beams must be at least 2")
    if not math.hypot(*args.laser_mount) < robot_radius:
        raise ValueError(f"--laser-mount must be on the robot: within its radius of {robot_radius:g} m of the centre")
    return LaserConfig(args.laser_beams, math.radians(args.laser_fov), mount=(*args.laser_mount, 0.0))


def cast(origin, yaw: float, angles: np.ndarray, segments: np.ndarray, circles: np.ndarray,
         range_max: float) -> np.ndarray:
    """Ranges (B,) from one origin: min over segments (S, 4) and circles (C, 3); misses -> range_max."""
    ox, oy = float(origin[0]), float(origin[1])
    c, s = np.cos(yaw), np.sin(yaw)
    if angles.min() >= -np.pi / 2 and angles.max() <= np.pi / 2:
        # A front-facing scanner cannot hit anything wholly behind the robot (robot-frame x < 0).
        if len(segments):
            bx0 = (segments[:, 0] - ox) * c + (segments[:, 1] - oy) * s
            bx1 = (segments[:, 2] - ox) * c + (segments[:, 3] - oy) * s
            segments = segments[(bx0 >= 0) | (bx1 >= 0)]
        if len(circles):
            circles = circles[(circles[:, 0] - ox) * c + (circles[:, 1] - oy) * s + circles[:, 2] >= 0]
    # float32 halves the memory traffic of the (beams x primitives) arrays; ranges stay mm-exact
    a = (angles + yaw).astype(np.float32)
    dx, dy = np.cos(a), np.sin(a)
    best = np.full(len(angles), range_max, np.float32)
    segments = segments.astype(np.float32)
    circles = circles.astype(np.float32)
    ox, oy = np.float32(ox), np.float32(oy)
    with np.errstate(divide="ignore", invalid="ignore"):
        if len(segments):
            px, py = segments[:, 0] - ox, segments[:, 1] - oy
            ex, ey = segments[:, 2] - segments[:, 0], segments[:, 3] - segments[:, 1]
            denom = dx[:, None] * ey[None] - dy[:, None] * ex[None]  # cross(d, e), (B, S)
            inv = 1.0 / denom
            t = (px * ey - py * ex)[None] * inv  # cross(p - o, e) / cross(d, e)
            u = (px[None] * dy[:, None] - py[None] * dx[:, None]) * inv  # cross(p - o, d) / cross(d, e)
            t = np.where((t >= 0) & (u >= 0) & (u <= 1), t, np.inf)
            best = np.minimum(best, t.min(axis=1))
        if len(circles):
            fx, fy, r = circles[:, 0] - ox, circles[:, 1] - oy, circles[:, 2]
            tc = dx[:, None] * fx[None] + dy[:, None] * fy[None]  # projection of centre on the ray
            h2 = (r * r - fx * fx - fy * fy)[None] + tc * tc
            h = np.sqrt(np.maximum(h2, 0.0))
            t = np.where((h2 >= 0) & (tc + h > 0), np.maximum(tc - h, 0.0), np.inf)
            best = np.minimum(best, t.min(axis=1))
    return best


def rear_half(config: LaserConfig) -> LaserConfig:
    """The beams that complete a 180-degree scan to a full circle at the same spacing, as seen by the
    robot turned round: a second scanner looking back (the shield's all-round view), mounted opposite
    the front one, at (-x, -y). Off the centre, the two leave a strip beside the robot that neither
    sees (shared/scans.py `blind`)."""
    if abs(config.fov - math.pi) > 1e-9:
        raise ValueError(f"a rear half completes a 180-degree scan, not {math.degrees(config.fov):.0f} degrees")
    x, y, yaw = config.mount
    return LaserConfig(config.beams - 2, config.fov - 2 * config.angle_increment, config.range_max,
                       config.range_min, config.noise_std, (-x, -y, yaw + math.pi))


class Laser:
    """A configured scanner; `scan` casts from one pose against pre-culled primitives."""

    def __init__(self, config: LaserConfig = LaserConfig()):
        self.config = config
        self.angles = config.angles()

    def scan(self, pose, segments, circles, rng: np.random.Generator | None = None) -> np.ndarray:
        """Ranges from the laser on a robot at `pose` (the laser at its mount)."""
        cfg = self.config
        x, y, yaw = compose(pose, cfg.mount)
        r = cast((x, y), yaw, self.angles, segments, circles, cfg.range_max)
        if cfg.noise_std > 0 and rng is not None:
            hit = r < cfg.range_max
            r = np.where(hit, r + rng.normal(0.0, cfg.noise_std, r.shape), r)
        return np.clip(r, cfg.range_min, cfg.range_max).astype(np.float32)
