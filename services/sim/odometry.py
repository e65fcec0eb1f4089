"""Wheel odometry as a real base reports it: the robot's own motion, measured with errors, integrated
in the `odom` frame (the map frame at the robot's start), so that it drifts from the true pose.

Each step's true motion in the robot's frame (forward dx, turn dyaw) is measured with a scale error
drawn once per run (a wheel's radius, the wheel base: what calibration leaves) and white noise that
grows with the motion (slip), and the turn also picks up noise from driving forward. The noise's
variance is proportional to the motion, so that it adds up as a random walk over the distance
driven and the angle turned, whatever the simulation's step. The defaults
give a Turtlebot-like drift: a few percent of the distance driven, and a heading error of a few
degrees per turn, which is what a localizer has to take out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.poses import compose, inverse


@dataclass(frozen=True)
class WheelNoise:
    scale_v: float = 0.02  # sd of the forward scale error (drawn once)
    scale_w: float = 0.05  # sd of the turning scale error (drawn once)
    # the white noise's sd after a unit of motion; it grows with the square root of the motion
    noise_v: float = 0.05  # m of forward error after 1 m driven
    noise_w: float = 0.05  # rad of turning error after 1 rad turned
    noise_w_per_m: float = 0.01  # rad of turning error after 1 m driven


class WheelOdometry:
    """One robot's wheel odometry, fed the true pose after every step."""

    def __init__(self, start, noise: WheelNoise = WheelNoise(), seed=0):
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        self.bias_v = 1.0 + self.rng.normal(0.0, noise.scale_v)
        self.bias_w = 1.0 + self.rng.normal(0.0, noise.scale_w)
        self.last = tuple(float(v) for v in start)
        self.pose = (0.0, 0.0, 0.0)  # x, y, yaw in odom

    def update(self, true_pose) -> tuple[float, float, float]:
        true_pose = tuple(float(v) for v in true_pose)
        fwd, left, turn = compose(inverse(self.last), true_pose)  # this step's motion, in the robot's frame
        self.last = true_pose
        n = self.noise
        fwd_m = fwd * self.bias_v + self.rng.normal(0.0, n.noise_v * math.sqrt(abs(fwd)) + 1e-12)
        left_m = left * self.bias_v
        turn_sd = math.sqrt(n.noise_w ** 2 * abs(turn) + n.noise_w_per_m ** 2 * abs(fwd))
        turn_m = turn * self.bias_w + self.rng.normal(0.0, turn_sd + 1e-12)
        self.pose = compose(self.pose, (fwd_m, left_m, turn_m))
        return self.pose
