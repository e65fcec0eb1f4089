"""A learnt forecast of where a walking person goes in the next few seconds (numpy only, onboard).

The laser shield (shared/shield.py) used to keep every mover at its velocity. In the campus the
children walk straight to a point, slow down, and set off in a new direction, and that is where
the robot was hit: the same shield given the people's true future had no collision in 1,200
episodes (models/policy/HISTORY.md, eleventh session). This network (models/forecast/train.py)
maps a mover's last second of positions to K possible paths over the next H steps, each with a
probability; the shield keeps clear of every path that is likely enough.

    fc = Forecaster.load("models/forecast/forecast.npz")
    paths, prob = fc.predict(history)      # history (M, L, 2) positions, oldest first, dt apart
                                           # paths (M, K, H, 2) positions, prob (M, K)

Both ends work in the mover's own frame (origin at its last position, x along its heading over the
last two steps), so the network sees only the shape of the walk, not where it is.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def heading_frame(history: np.ndarray):
    """(origin (M, 2), rotation (M, 2, 2) world -> mover frame) from the last positions (M, L, 2)."""
    origin = history[:, -1]
    d = history[:, -1] - history[:, -3]
    th = np.arctan2(d[:, 1], d[:, 0])
    c, s = np.cos(th), np.sin(th)
    R = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)  # rows: the frame's x and y axes
    return origin, R


def features(history: np.ndarray) -> np.ndarray:
    """(M, 2 (L - 1)) the earlier positions relative to the last one, in the mover's frame."""
    origin, R = heading_frame(history)
    rel = np.einsum("mij,mlj->mli", R, history[:, :-1] - origin[:, None])
    return rel.reshape(len(history), -1)


class Forecaster:
    def __init__(self, params: dict):
        self.p = {k: np.asarray(v, np.float32) for k, v in params.items()}
        self.k, self.h, self.length, self.n_layers = (int(params[n]) for n in ("modes", "horizon", "history", "n_layers"))
        self.dt = float(params["dt"])
        self.min_prob = float(params["min_prob"])  # a path counts as likely from this probability

    @classmethod
    def load(cls, path) -> "Forecaster":
        with np.load(Path(path)) as z:
            return cls({k: z[k] for k in z.files})

    def predict(self, history: np.ndarray):
        history = np.asarray(history, np.float64)
        if history.shape[1:] != (self.length, 2):
            raise ValueError(f"history must be (M, {self.length}, 2), got {history.shape}")
        x = features(history).astype(np.float32)
        for i in range(self.n_layers):
            x = x @ self.p[f"w{i}"].T + self.p[f"b{i}"]
            if i < self.n_layers - 1:
                x = np.maximum(x, 0.0)
        logits = x[:, :self.k]
        prob = np.exp(logits - logits.max(1, keepdims=True))
        prob /= prob.sum(1, keepdims=True)
        rel = x[:, self.k:].reshape(len(x), self.k, self.h, 2).astype(np.float64)
        origin, R = heading_frame(history)
        world = np.einsum("mji,mkhj->mkhi", R, rel) + origin[:, None, None]  # R^T: mover frame -> world
        return world, prob.astype(np.float64)
