"""One camera frame to grounded objects: detect, place in the map, one per object, track, ground.

The perception node runs it on every frame it receives (after checking and decoding it); `eval-nav
--perception light` runs it on the frames the simulator renders in the same process, so that the
navigator can be measured with the learned detector on the same runs as with the oracle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shared import messages

from .grounding import ground
from .localize import localize, one_per_object
from .tracking import Tracker


# A detection with no depth under it whose box is at least this fraction of the image high is near
# (a person so tall in view is within about 4 m): no depth there means nearer than the sensor's
# minimum range. A small one is beyond the sensor's maximum range, and too far to matter.
NEAR_HEIGHT = 0.5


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
        dets = self.seg.detect(color)
        counts = {"detections.total": len(dets), "detections.no_depth": 0, "detections.too_far": 0}
        located, no_depth = [], []
        for d in dets:
            loc = localize(d.mask, depth, intrinsics, camera_to_base, base_pose, d.label)
            if loc is None or loc.range > self.max_range:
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
