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
turned). So the filter runs on whole views only, from one to the next across any cut views between
them; a cut view moves the published position but not the filter, nor the size. A track seen only
cut for over `cut_hold` seconds has no velocity (the one seen last says nothing any more), and its
next whole view starts the filter afresh. Tracks not seen for `timeout` seconds (of frame time) are
dropped, so a person who has left is forgotten.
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
    moving: bool = False  # its velocity has been measured (from two whole views)
    whole: tuple[float, float, float] | None = None  # the filter's (t, x, y) at its last whole view
    cut: bool = False  # seen cut by the image's side since that view

    def predict(self, t: float) -> tuple[float, float]:
        dt = max(0.0, t - self.last_seen)
        return self.x + self.vx * dt, self.y + self.vy * dt

    @property
    def speed(self) -> float:
        return float(np.hypot(self.vx, self.vy))


class Tracker:
    def __init__(self, gate: float = 1.0, timeout: float = 2.0, alpha: float = 0.5, beta: float = 0.2,
                 gate_per_second: float = 1.0, max_speed: float = 3.0, cut_hold: float = 1.0):
        self.gate, self.timeout, self.alpha, self.beta = gate, timeout, alpha, beta
        self.cut_hold = cut_hold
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
                    cut = bool(partial and partial[0])
                    tr = Track(next(self._ids), label, float(x), float(y), size=float(size), last_seen=t,
                               whole=None if cut else (t, float(x), float(y)), cut=cut)
                    self.tracks.append(tr)
                    out[i] = tr
        return out  # type: ignore[return-value]

    def _correct(self, tr: Track, t: float, x: float, y: float, size: float, partial: bool = False) -> Track:
        if partial:  # the part in view: nudge the published position, measure nothing of the motion
            px, py = tr.predict(t)
            tr.x, tr.y = px + self.alpha * (x - px), py + self.alpha * (y - py)
            tr.cut = True
            if tr.whole is None or t - tr.whole[0] > self.cut_hold:
                tr.vx = tr.vy = 0.0
            tr.size = max(tr.size, float(size))  # a cut view only says the object is at least that wide
        else:
            if tr.whole is None or tr.cut and t - tr.whole[0] > self.cut_hold:  # the first, or after a long cut
                tr.x, tr.y, tr.moving = float(x), float(y), False
                tr.vx = tr.vy = 0.0
            else:
                t0, x0, y0 = tr.whole
                dt = t - t0
                if not tr.moving:
                    tr.vx, tr.vy = (x - x0) / dt, (y - y0) / dt
                    tr.x, tr.y, tr.moving = float(x), float(y), True
                else:
                    px, py = x0 + tr.vx * dt, y0 + tr.vy * dt
                    rx, ry = x - px, y - py
                    tr.x, tr.y = px + self.alpha * rx, py + self.alpha * ry
                    tr.vx += self.beta * rx / dt
                    tr.vy += self.beta * ry / dt
            tr.whole, tr.cut = (t, tr.x, tr.y), False
            tr.size = 0.7 * tr.size + 0.3 * float(size)
        speed = np.hypot(tr.vx, tr.vy)
        if speed > self.max_speed:  # a jump, not a walk
            tr.vx, tr.vy = tr.vx * self.max_speed / speed, tr.vy * self.max_speed / speed
        tr.last_seen = t
        tr.hits += 1
        return tr
