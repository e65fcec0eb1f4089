"""2-D poses (x, y, yaw) and the two operations frames need: compose and invert (as tf2 does).

`compose(a, b)` is the pose b, given in a's frame, in a's parent frame: with a = map -> odom (the
localizer's correction) and b a wheel odometry pose, it is that pose in the map.
"""

from __future__ import annotations

import math


def wrap(angle: float) -> float:
    """An angle in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def compose(a, b) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap(a[2] + b[2]))


def inverse(a) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], wrap(-a[2]))
