"""Multi-object tracking in the map frame: Hungarian association with a gate, alpha-beta filters.

    tracker = Tracker(gate=1.0, timeout=2.0)
    tracks = tracker.update(stamp, [(label, x, y, size), ...])   # -> one Track per measurement, same order
    tracks = tracker.update(stamp, [(label, x, y, size, partial), ...])  # partial: cut by the image's side

Each label is associated separately (a chair never continues a person's track). A measurement is
matched to the track whose *predicted* position (x + v*dt) is nearest, by minimum total distance
(scipy's linear_sum_assignment), only within `gate` metres (plus `gate_per_second` times the time
since the track was last seen, so a briefly hidden walker is still caught). Unmatched measurements
start new tracks with fresh ids. The filter is alpha-beta: position and velocity blend prediction and
measurement; a track's second sighting sets its velocity from the two positions directly. A
measurement of an object cut by the side of the image is *partial*: its centre is that of the part in
view, which slides as the cut does (a standing person read 0.2 m/s, up to 0.7, while the robot
turned), so it moves the position but sets no velocity and no size; a velocity comes from two whole
views in a row. Tracks not seen for `timeout` seconds (of frame time) are dropped, so a person who
has left is forgotten.
"""

from __future__ import annotations

import itertools
import secrets
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment


@dataclass
class Track:
    track_id: int
    label: str
    x: float
    y: float
    vx: float = 0.0
    vy: float = 0.0
    size: float = 0.0
    last_seen: float = 0.0
    hits: int = 1
    partial: bool = False  # its last measurement was cut by the image's side
    moving: bool = False  # its velocity has been measured (from two whole views in a row)

    def predict(self, t: float) -> tuple[float, float]:
        dt = max(0.0, t - self.last_seen)
        return self.x + self.vx * dt, self.y + self.vy * dt

    @property
    def speed(self) -> float:
        return float(np.hypot(self.vx, self.vy))


class Tracker:
    def __init__(self, gate: float = 1.0, timeout: float = 2.0, alpha: float = 0.5, beta: float = 0.2,
                 gate_per_second: float = 1.0, max_speed: float = 3.0):
        self.gate, self.timeout, self.alpha, self.beta = gate, timeout, alpha, beta
        self.gate_per_second, self.max_speed = gate_per_second, max_speed
        self.tracks: list[Track] = []
        # ids go on from where a perception before this one may have left them: onboard keys its
        # zones by track id, and a restarted perception's track 1 took the zone of the old track 1
        # (someone else, maybe close behind the robot) before it had timed out
        self._ids = itertools.count(1 + secrets.randbelow(2**30))
        self._last_t: float | None = None

    def reset(self) -> None:
        self.tracks.clear()
        self._last_t = None

    def update(self, t: float, measurements: list[tuple]) -> list[Track]:
        """Associate this frame's measurements (label, x, y, size[, partial]) at time t; returns their tracks."""
        if self._last_t is not None and t < self._last_t - 1.0:
            self.reset()  # time went backwards (a replay restarted): start over
        self._last_t = t
        self.tracks = [tr for tr in self.tracks if t - tr.last_seen <= self.timeout]
        out: list[Track | None] = [None] * len(measurements)
        for label in {m[0] for m in measurements}:
            mi = [i for i, m in enumerate(measurements) if m[0] == label]
            cand = [tr for tr in self.tracks if tr.label == label and tr.last_seen < t]
            if cand:
                pred = np.array([tr.predict(t) for tr in cand])
                meas = np.array([measurements[i][1:3] for i in mi], float)
                cost = np.linalg.norm(meas[:, None, :] - pred[None, :, :], axis=2)
                gates = np.array([self.gate + self.gate_per_second * max(0.0, t - tr.last_seen - 0.5)
                                  for tr in cand])
                big = 1e6
                rows, cols = linear_sum_assignment(np.where(cost <= gates[None, :], cost, big))
                for r, c in zip(rows, cols):
                    if cost[r, c] <= gates[c]:
                        out[mi[r]] = self._correct(cand[c], t, *measurements[mi[r]][1:])
            for i in mi:
                if out[i] is None:
                    _, x, y, size, *partial = measurements[i]
                    tr = Track(next(self._ids), label, float(x), float(y), size=float(size), last_seen=t,
                               partial=bool(partial and partial[0]))
                    self.tracks.append(tr)
                    out[i] = tr
        return out  # type: ignore[return-value]

    def _correct(self, tr: Track, t: float, x: float, y: float, size: float, partial: bool = False) -> Track:
        dt = t - tr.last_seen
        px, py = tr.predict(t)
        rx, ry = x - px, y - py
        if partial:  # the part in view: nudge the position, measure nothing of the motion
            tr.x, tr.y = px + self.alpha * rx, py + self.alpha * ry
        elif tr.partial:  # whole again: where it is, as seen; the velocity waits for the next whole view
            tr.x, tr.y = float(x), float(y)
        elif not tr.moving:
            tr.vx, tr.vy = (x - tr.x) / dt, (y - tr.y) / dt
            tr.x, tr.y = float(x), float(y)
            tr.moving = True
        else:
            tr.x, tr.y = px + self.alpha * rx, py + self.alpha * ry
            tr.vx += self.beta * rx / dt
            tr.vy += self.beta * ry / dt
        speed = np.hypot(tr.vx, tr.vy)
        if speed > self.max_speed:  # a jump, not a walk
            tr.vx, tr.vy = tr.vx * self.max_speed / speed, tr.vy * self.max_speed / speed
        # a cut view only says the object is at least that wide
        tr.size = max(tr.size, float(size)) if partial else 0.7 * tr.size + 0.3 * float(size)
        tr.partial = partial
        tr.last_seen = t
        tr.hits += 1
        return tr
