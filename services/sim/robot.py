"""Differential-drive kinematics with Turtlebot 2 limits, vectorised over robots."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RobotConfig:
    radius: float = 0.18
    v_min: float = 0.0  # no reverse: the Turtlebot 2 has no rear bumper sensing
    v_max: float = 0.7
    w_max: float = 1.8
    a_max: float = 1.0  # m/s^2
    alpha_max: float = 3.0  # rad/s^2


def clip_command(cmd: np.ndarray, cfg: RobotConfig) -> np.ndarray:
    """Clip (R, 2) [v, w] commands to the velocity limits; non-finite commands become 0 (not full speed)."""
    cmd = np.nan_to_num(np.asarray(cmd, np.float64).reshape(-1, 2), nan=0.0, posinf=0.0, neginf=0.0)
    return np.stack([np.clip(cmd[:, 0], cfg.v_min, cfg.v_max), np.clip(cmd[:, 1], -cfg.w_max, cfg.w_max)], 1)


def accelerate(vel: np.ndarray, cmd: np.ndarray, cfg: RobotConfig, dt: float) -> np.ndarray:
    """New (R, 2) velocity: move towards the clipped command within the acceleration limits."""
    cmd = clip_command(cmd, cfg)
    dv = np.clip(cmd[:, 0] - vel[:, 0], -cfg.a_max * dt, cfg.a_max * dt)
    dw = np.clip(cmd[:, 1] - vel[:, 1], -cfg.alpha_max * dt, cfg.alpha_max * dt)
    return np.stack([vel[:, 0] + dv, vel[:, 1] + dw], 1)


def integrate(pose: np.ndarray, vel: np.ndarray, dt: float) -> np.ndarray:
    """Exact constant-(v, w) arc over dt for (R, 3) poses; yaw wrapped to [-pi, pi)."""
    x, y, th = pose[:, 0], pose[:, 1], pose[:, 2]
    v, w = vel[:, 0], vel[:, 1]
    th1 = th + w * dt
    straight = np.abs(w) < 1e-6
    w_safe = np.where(straight, 1.0, w)
    nx = np.where(straight, x + v * np.cos(th) * dt, x + v / w_safe * (np.sin(th1) - np.sin(th)))
    ny = np.where(straight, y + v * np.sin(th) * dt, y - v / w_safe * (np.cos(th1) - np.cos(th)))
    return np.stack([nx, ny, wrap(th1)], 1)


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
