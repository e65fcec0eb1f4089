"""One camera frame to grounded objects: detect, place in the map, one per object, track, ground.

The perception node runs it on every frame it receives (after checking and decoding it); `eval-nav
--perception light` runs it on the frames the simulator renders in the same process, so that the
navigator can be measured with the learned detector on the same runs as with the oracle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from shared import messages

from .grounding import ground
from .localize import localize, one_per_object
from .tracking import Tracker


# A detection with no depth under it whose box is at least this fraction of the image high is near
# (a person so tall in view is within about 4 m): no depth there means nearer than the sensor's
# minimum range. A small one is beyond the sensor's maximum range, and too far to matter.
NEAR_HEIGHT = 0.5


# The largest side the models work at (resnet50 resizes to at most 1333 px, the light model to 320):
# a 4096 x 3072 frame is shrunk to this first, or its masks, pasted at full size, took ~100 MB and
# ~0.2 s each (a review: 30 detections, 3 GB and 6 s a frame).
WORK_MAX_SIDE = 1333


def working_size(color: np.ndarray, depth: np.ndarray, intrinsics) -> tuple[np.ndarray, np.ndarray, tuple]:
    """Colour, depth and intrinsics shrunk by a whole factor f so that no side exceeds WORK_MAX_SIDE
    (unchanged if none does): colour by area, depth by the pixel nearest each block's centre, so that
    no depth is invented across an object's edge. Pixel u' covers u = f u' + (f - 1) / 2."""
    f = -(-max(color.shape[:2]) // WORK_MAX_SIDE)
    if f <= 1:
        return color, depth, intrinsics
    h, w = color.shape[0] // f, color.shape[1] // f
    small = cv2.resize(color[:h * f, :w * f], (w, h), interpolation=cv2.INTER_AREA)
    o = (f - 1) / 2
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    return small, depth[f // 2:h * f:f, f // 2:w * f:f], (fx / f, fy / f, (cx - o) / f, (cy - o) / f)


@dataclass
class Grounded:
    """What one frame gave: the constraints' objects (one per constraint an object grounds), every
    other detection (constraint id -1, for display), the counts of what was left out, and how many
    of the constraints' objects were seen near but without depth to place them
    (`GroundedObjects.unplaced`)."""

    constraints: list[messages.GroundedObject]
    others: list[messages.GroundedObject]
    counts: dict[str, int] = field(default_factory=dict)
    unplaced: int = 0


class FramePipeline:
    def __init__(self, segmenter, tracker: Tracker | None = None, *, max_range: float = 8.0, similarity=None):
        self.seg = segmenter
        self.tracker = tracker or Tracker()
        self.max_range, self.similarity = max_range, similarity

    def run(self, color: np.ndarray, depth: np.ndarray, intrinsics, camera_to_base: np.ndarray, base_pose,
            stamp: float, constraints) -> Grounded:
        color, depth, intrinsics = working_size(color, depth, intrinsics)
        dets = self.seg.detect(color)
        counts = {"detections.total": len(dets), "detections.no_depth": 0, "detections.too_far": 0}
        located, no_depth = [], []
        for d in dets:
            loc = localize(d.mask, depth, intrinsics, camera_to_base, base_pose, d.label)
            if loc is None or loc.distance > self.max_range:
                counts["detections.no_depth" if loc is None else "detections.too_far"] += 1
                if loc is None and d.box[3] - d.box[1] >= NEAR_HEIGHT * depth.shape[0]:
                    no_depth.append(d)  # seen big: too near for the sensor (a small one is beyond its range)
                continue
            located.append((d, loc))
        distinct = one_per_object(located)
        counts["detections.same_object"] = len(located) - len(distinct)
        tracks = self.tracker.update(stamp, [(d.label, loc.x, loc.y, loc.size, loc.cut) for d, loc in distinct])
        items = [(d, loc, tr) for (d, loc), tr in zip(distinct, tracks)]
        matched, unmatched = ground(constraints, items, self.similarity, label_of=lambda it: it[0].label)

        def obj(cid, radius, it):
            d, _, tr = it
            return messages.GroundedObject(constraint_id=int(cid), label=d.label, x=float(tr.x), y=float(tr.y),
                                           radius=float(radius), confidence=float(d.score), track_id=tr.track_id,
                                           vx=float(tr.vx), vy=float(tr.vy), size=float(tr.size))

        # seen but not placed: "none seen" would be untrue, and onboard would let that object's zone go
        unplaced, _ = ground(constraints, no_depth, self.similarity)
        return Grounded([obj(c.id, c.radius, it) for c, it in matched], [obj(-1, 0.0, it) for it in unmatched],
                        counts, len(unplaced))
