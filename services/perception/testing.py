"""Helpers for tests and the benchmark: simulator views of people and a ground-truth "segmenter".

`TruthSegmenter` answers `detect(color)` with the simulator's instance masks for frames it was told
about (keyed by the decoded colour image), so the service can be tested end to end without depending
on how well the trained model does.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

from shared.coco import LABELS

from .segmenter import Detection


def face(sim, target_xy, distance: float, bearing: float, yaw_jitter: float = 0.0) -> bool:
    """Put the robot `distance` m from target at `bearing` (map rad), looking at it; False if not free."""
    xy = np.asarray(target_xy, float) + distance * np.array([math.cos(bearing), math.sin(bearing)])
    if sim.statics.clearance(xy[None])[0] < sim.config.robot.radius + 0.05:
        return False
    people = sim.people()
    if len(people) and (np.linalg.norm(people[:, :2] - xy, axis=1) < people[:, 4] + 0.3).any():
        return False
    yaw = math.atan2(target_xy[1] - xy[1], target_xy[0] - xy[0]) + yaw_jitter
    sim.set_robot_pose((float(xy[0]), float(xy[1]), yaw))
    return True


def person_views(sim, n: int, rng: np.random.Generator, dist=(1.5, 5.0), min_area: int = 300,
                 clear_only: bool = False, max_tries: int = 400):
    """Up to n (frame, mask, true xy, person index) views of people, each the person the robot faces."""
    out = []
    for _ in range(max_tries):
        if len(out) >= n:
            break
        people = sim.people()
        i = int(rng.integers(len(people)))
        if not face(sim, people[i, :2], rng.uniform(*dist), rng.uniform(-np.pi, np.pi), rng.uniform(-0.3, 0.3)):
            continue
        frame = sim.render_rgbd()
        iid = next((k for k, (lab, wid) in frame.instance_labels.items() if wid == f"person/{i}"), None)
        if iid is None:
            continue
        mask = frame.instances == iid
        if mask.sum() < min_area:
            continue
        if clear_only:
            ys, xs = np.nonzero(mask)
            if xs.min() == 0 or xs.max() == mask.shape[1] - 1 or ys.max() == mask.shape[0] - 1:
                continue  # cut by the image border
            # another instance in front covering part of the silhouette's box: skip
            box = frame.instances[ys.min():ys.max() + 1, xs.min():xs.max() + 1]
            d = frame.depth[ys.min():ys.max() + 1, xs.min():xs.max() + 1]
            zmed = np.median(frame.depth[mask])
            if ((box != iid) & (box != 0) & (d > 0) & (d < zmed - 0.3)).sum() > 0.05 * mask.sum():
                continue
        out.append((frame, mask, sim.people()[i, :2].copy(), i))
    return out


def color_key(color: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(color).tobytes()).hexdigest()


class TruthSegmenter:
    """A Segmenter stand-in that returns the simulator's masks for registered colour images."""

    name = "truth"
    meta: dict = {}
    labels = frozenset(LABELS)  # the simulator names every object

    def __init__(self):
        self.frames: dict[str, list[Detection]] = {}
        self.calls = 0

    def register(self, decoded_color: np.ndarray, instances: np.ndarray, instance_labels: dict,
                 labels: set[str] | None = None, min_area: int = 80) -> None:
        dets = []
        for iid, (label, _wid) in instance_labels.items():
            if labels is not None and label not in labels:
                continue
            m = instances == iid
            if m.sum() < min_area:
                continue
            ys, xs = np.nonzero(m)
            dets.append(Detection(label, 0.99, np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], np.float32), m))
        self.frames[color_key(decoded_color)] = dets

    def detect(self, color: np.ndarray, labels=None) -> list[Detection]:
        self.calls += 1
        return list(self.frames.get(color_key(color), []))
