"""Onboard inference of the PPO collision-avoidance policy (Long et al. 2018) in numpy only.

    from shared.policy import Policy, ObservationBuilder
    policy = Policy.load("models/policy/policy.npz")
    builder = ObservationBuilder(n=1, layout=policy.layout)   # one per robot stream
    x = builder.reset(scan, goal, vel)        # first observation of an episode (fills the 3-scan stack)
    x = builder.step(scan, goal, vel)         # every later control step (10 Hz)
    v, w = policy.predict(x)                  # deterministic mean action, (v, w) for one robot
    V = policy.predict_batch(x)               # (N, 2) for N robots
    M = policy.mean(x["scan"], x["other"])    # the network alone (predict adds within_reach)

Observation layout (stored in the npz, so a retrained model with another layout still loads):
- `scan` (N, 3, 512): the last three 512-beam scans over the layout's `fov` (beam 0 at -fov/2),
  oldest first, each clipped to [0, range_max] and normalised as scan / range_max - 0.5 (so [-0.5, 0.5]);
- `other` (N, 4): goal distance / goal_scale (clipped to goal_clip), goal angle / pi (robot frame,
  polar, as the VecEnv gives it), v / v_max, w / w_max.

No torch here: this file runs on the robot. Set OPENBLAS_NUM_THREADS=1 before numpy is imported
for the lowest per-step latency (one small batch gains nothing from threads).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from shared.messages import laser_beams

FORMAT = "snhi-policy-v1"


@dataclass
class ObsLayout:
    beams: int = 512
    frames: int = 3
    range_max: float = 6.0
    fov: float = math.pi  # radians the beams span, centred ahead (Long et al.: 180 deg); older npz files lack it
    goal_scale: float = 5.0
    goal_clip: float = 3.0  # normalised distance is clipped here (15 m)
    v_max: float = 0.7
    w_max: float = 1.8

    def beam_angles(self) -> np.ndarray:
        """(beams,) the direction of each beam the policy expects (shared.messages.laser_beams)."""
        a0, da = laser_beams(self.fov, self.beams)
        return a0 + da * np.arange(self.beams)

    def scan_problem(self, angle_min: float, angle_increment: float, beams: int,
                     range_max: float | None = None) -> str | None:
        """Why a scan with this geometry is not what the policy was trained on (None: it is). A laser
        that reaches less far reports its misses short of range_max: the policy would read them as walls."""
        want = self.beam_angles()
        got = angle_min + angle_increment * np.arange(beams)
        if beams != self.beams or np.abs(got - want).max() > 1e-3:
            return (f"the policy expects {self.beams} beams over {math.degrees(self.fov):.0f} deg from "
                    f"{math.degrees(want[0]):.2f} deg, the scan has {beams} over "
                    f"{math.degrees(angle_increment * beams):.0f} deg from {math.degrees(angle_min):.2f} deg "
                    "(in the robot's frame, its laser's mount turned in)")
        if range_max is not None and range_max < self.range_max - 1e-3:
            return f"the policy expects a laser that reaches {self.range_max:g} m, this one reaches {range_max:g} m"
        return None

    def normalise_scan(self, scan) -> np.ndarray:
        s = np.asarray(scan, np.float32)
        s = np.nan_to_num(s, nan=self.range_max, posinf=self.range_max, neginf=0.0)
        return np.clip(s, 0.0, self.range_max) / np.float32(self.range_max) - np.float32(0.5)

    def other(self, goal, vel) -> np.ndarray:
        g = np.asarray(goal, np.float32).reshape(-1, 2)
        v = np.asarray(vel, np.float32).reshape(-1, 2)
        return np.stack([np.minimum(g[:, 0] / np.float32(self.goal_scale), np.float32(self.goal_clip)),
                         g[:, 1] / np.float32(np.pi),
                         v[:, 0] / np.float32(self.v_max), v[:, 1] / np.float32(self.w_max)], 1).astype(np.float32)


def goal_in_robot_frame(pose, goal_xy) -> np.ndarray:
    """(N, 2) polar (distance, angle) of map-frame goals seen from map-frame poses (x, y, yaw)."""
    p = np.asarray(pose, np.float64).reshape(-1, 3)
    g = np.asarray(goal_xy, np.float64).reshape(-1, 2)
    d = g - p[:, :2]
    ang = (np.arctan2(d[:, 1], d[:, 0]) - p[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return np.stack([np.hypot(d[:, 0], d[:, 1]), ang], 1).astype(np.float32)


class ObservationBuilder:
    """Keeps the last `frames` normalised scans for N robots and builds the network input."""

    def __init__(self, n: int = 1, layout: ObsLayout | None = None):
        self.layout = layout or ObsLayout()
        self.n = n
        self.stack = np.zeros((n, self.layout.frames, self.layout.beams), np.float32)

    def _obs(self, goal, vel) -> dict:
        return {"scan": self.stack.copy(), "other": self.layout.other(goal, vel)}

    def reset(self, scan, goal, vel, idx=None) -> dict:
        """Start episodes: the stack of the robots `idx` (all if None) is filled with this scan."""
        s = self.layout.normalise_scan(scan).reshape(-1, self.layout.beams)
        if idx is None:
            self.stack[:] = s[:, None, :]
        else:
            idx = np.asarray(idx)
            self.stack[idx] = s[idx][:, None, :]
        return self._obs(goal, vel)

    def push(self, scan) -> None:
        s = self.layout.normalise_scan(scan).reshape(-1, self.layout.beams)
        self.stack[:, :-1] = self.stack[:, 1:]
        self.stack[:, -1] = s

    def step(self, scan, goal, vel, done=None) -> dict:
        """Next control step; robots flagged in `done` (bool (N,)) start a new episode with this scan."""
        self.push(scan)
        if done is not None and np.any(done):
            s = self.layout.normalise_scan(scan).reshape(-1, self.layout.beams)
            d = np.asarray(done, bool)
            self.stack[d] = s[d][:, None, :]
        return self._obs(goal, vel)

    def peek(self, scan, goal, vel) -> dict:
        """The observation `step` would give, without changing the stack (terminal observations)."""
        s = self.layout.normalise_scan(scan).reshape(-1, self.layout.beams)
        st = np.concatenate([self.stack[:, 1:], s[:, None]], 1)
        return {"scan": st, "other": self.layout.other(goal, vel)}


class Policy:
    """The actor of the Long et al. network, numpy forward pass, deterministic mean action."""

    def __init__(self, params: dict[str, np.ndarray], layout: ObsLayout, meta: dict | None = None):
        self.p = {k: np.ascontiguousarray(v, np.float32) for k, v in params.items()}
        self.layout = layout
        self.meta = meta or {}
        # pre-transposed weights (the matmuls then run on contiguous arrays)
        p = self.p
        self._c1 = (np.ascontiguousarray(p["conv1.weight"].reshape(p["conv1.weight"].shape[0], -1).T), p["conv1.bias"],
                    p["conv1.weight"].shape)
        self._c2 = (np.ascontiguousarray(p["conv2.weight"].reshape(p["conv2.weight"].shape[0], -1).T), p["conv2.bias"],
                    p["conv2.weight"].shape)
        n_fc = p["fc1.weight"].shape[0]
        c2 = p["conv2.weight"].shape[0]
        # torch flattens (B, C, L) channel-major; our activations are (B, L, C): permute fc1's columns once
        w = p["fc1.weight"].reshape(n_fc, c2, -1).transpose(0, 2, 1).reshape(n_fc, -1)
        self._fc1 = (np.ascontiguousarray(w.T), p["fc1.bias"])
        self._fc2 = (np.ascontiguousarray(p["fc2.weight"].T), p["fc2.bias"])
        self._mu = (np.ascontiguousarray(p["mu.weight"].T), p["mu.bias"])
        self.scale = np.array([layout.v_max, layout.w_max], np.float32)

    # -- io ---------------------------------------------------------------------------------------
    @classmethod
    def load(cls, path) -> Policy:
        with np.load(Path(path), allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("format") != FORMAT:
                raise ValueError(f"{path}: not a {FORMAT} file")
            params = {k[len("w/"):]: z[k] for k in z.files if k.startswith("w/")}
        return cls(params, ObsLayout(**meta["layout"]), meta)

    def save(self, path) -> None:
        meta = dict(self.meta, format=FORMAT, layout=asdict(self.layout),
                    layers={k: list(v.shape) for k, v in self.p.items()})
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(str(path) + ".tmp.npz")
        np.savez_compressed(tmp, meta=np.array(json.dumps(meta)), **{f"w/{k}": v for k, v in self.p.items()})
        tmp.replace(path)

    # -- forward ----------------------------------------------------------------------------------
    def mean(self, scan: np.ndarray, other: np.ndarray) -> np.ndarray:
        """(B, 2) mean [v, w]; scan (B, frames, beams) normalised, other (B, 4)."""
        # channel-last convs as im2col matmuls: windows (B, L_out, C_in, K) against (C_in*K, C_out)
        x = np.asarray(scan, np.float32).transpose(0, 2, 1)  # (B, L, C)
        w, b, (_, ci, k) = self._c1
        win = sliding_window_view(x, k, axis=1)[:, ::2]
        x = np.maximum(win.reshape(win.shape[0], win.shape[1], ci * k) @ w + b, 0)
        w, b, (_, ci, k) = self._c2
        win = sliding_window_view(x, k, axis=1)[:, ::2]
        x = np.maximum(win.reshape(win.shape[0], win.shape[1], ci * k) @ w + b, 0)
        x = np.maximum(x.reshape(x.shape[0], -1) @ self._fc1[0] + self._fc1[1], 0)
        x = np.concatenate([x, np.asarray(other, np.float32)], 1)
        x = np.maximum(x @ self._fc2[0] + self._fc2[1], 0)
        m = x @ self._mu[0] + self._mu[1]
        v = 0.5 * (1.0 + np.tanh(0.5 * m[:, 0]))  # the sigmoid, without exp's overflow for a large -m
        return (np.stack([v, np.tanh(m[:, 1])], 1) * self.scale).astype(np.float32)

    def predict_batch(self, obs: dict) -> np.ndarray:
        """(N, 2) actions: the network's mean, slowed where it could not reach a goal close by (within_reach)."""
        other = np.asarray(obs["other"], np.float32).reshape(-1, 4)
        dist, bearing = other[:, 0] * self.layout.goal_scale, other[:, 1] * np.pi  # exact below 15 m
        return within_reach(self.mean(obs["scan"], other), dist, bearing, self.layout.w_max)

    def predict(self, obs: dict) -> tuple[float, float]:
        """One robot's (v, w) in m/s and rad/s (the first row of a batch)."""
        scan, other = np.asarray(obs["scan"], np.float32), np.asarray(obs["other"], np.float32)
        if scan.ndim == 2:
            scan = scan[None]
        a = self.predict_batch({"scan": scan[:1], "other": other.reshape(-1, other.shape[-1])[:1]})[0]
        return float(a[0]), float(a[1])


def within_reach(action: np.ndarray, dist, bearing, w_max: float) -> np.ndarray:
    """(N, 2) actions with v lowered where the goal (dist, bearing in the robot frame) lies inside the
    tightest turning circle at that speed (radius v / w_max), from where no forward arc reaches it.
    The network alone circles such a goal at full speed, 0.3-0.5 m out, until time runs out
    (nineteenth session: from 22% of the free-space states within 0.8 m of a goal, and in all three
    circle-crossing timeouts of seed 0). The forward arc through the goal has radius
    dist / (2 |sin bearing|); v is capped at w_max times that, which binds only within
    2 v_max / w_max (0.78 m) of the goal."""
    a = np.array(action, np.float32, copy=True)
    arc = np.asarray(dist) / (2.0 * np.maximum(np.abs(np.sin(bearing)), 1e-9))
    a[:, 0] = np.minimum(a[:, 0], np.maximum(w_max * arc, 0.0))
    return a
