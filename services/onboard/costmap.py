"""The rolling local costmap, composed from small layers as Nav2's costmap_2d is.

A `LayeredCostmap` owns one uint8 grid (Nav2's values) centred on the robot. Each cycle it moves
the window to the robot, asks every layer in config order how far it will paint (`update_bounds`,
which may only grow the dirty window), resets that window and lets the layers paint in order
(`update_costs`). Inflation is the last layer and owns no data: it inflates whatever is lethal.

The window is axis-aligned with the map (Nav2's rolling window does the same) and its origin snaps
to the static map's grid, so the static layer is a plain slice and nothing is resampled. Waypoints
go to the controller in the robot frame.

Everything is vectorised: slices, boolean masks and cv2.distanceTransform; no per-cell loops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from shared.world import OccupancyMap

# Nav2's cost values (nav2_costmap_2d/cost_values.hpp).
FREE = 0
MAX_NON_OBSTACLE = 252
INSCRIBED = 253
LETHAL = 254
NO_INFORMATION = 255


@dataclass
class CostmapConfig:
    size_m: float = 8.0
    resolution: float = 0.05
    layers: tuple[str, ...] = ("static", "constraints", "obstacles", "inflation")  # paint order
    inscribed_radius: float = 0.18  # the robot's radius (m): cells closer than this to lethal are 253
    inflation_radius: float = 0.9  # where the decay ends (m)
    cost_scaling_factor: float = 4.0  # k in 252·exp(-k·(d - r_inscribed))
    # A constraint object is forgotten once perception's newest frame is this much newer than its own
    # (perception looked and no longer saw it), ...
    constraint_timeout: float = 3.0  # s
    # ... or, while perception says nothing newer, once it is this old: the safety supervisor stops
    # forward motion by then (constraints_stop_after), so the robot never drives on with the zones gone
    constraint_hold: float = 6.0  # s
    extrapolate_s: float = 1.0  # predict moving objects with (vx, vy) for at most this long
    obstacle_max_range: float = 5.5  # m: laser returns beyond this are not marked


Window = tuple[int, int, int, int]  # r0, r1, c0, c1 (half-open) in the master grid
Bounds = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax in metres (map frame)
EMPTY_BOUNDS: Bounds = (math.inf, math.inf, -math.inf, -math.inf)


def grow(b: Bounds, xmin: float, ymin: float, xmax: float, ymax: float) -> Bounds:
    return min(b[0], xmin), min(b[1], ymin), max(b[2], xmax), max(b[3], ymax)


class Grid:
    """A uint8 costmap with an origin (map frame, lower-left corner) and a resolution."""

    def __init__(self, data: np.ndarray, origin: tuple[float, float], resolution: float):
        self.data, self.origin, self.resolution = data, origin, resolution
        # lethal only because a constraint zone covers it (no wall, no laser return): a robot that
        # finds itself inside a zone (a person walked up to it) may drive out through such cells
        self.zone = np.zeros(data.shape, bool)

    @property
    def shape(self) -> tuple[int, int]:
        return self.data.shape

    def world_to_cell(self, xy) -> np.ndarray:
        xy = np.asarray(xy, np.float64)
        col = np.floor((xy[..., 0] - self.origin[0]) / self.resolution).astype(np.int64)
        row = np.floor((xy[..., 1] - self.origin[1]) / self.resolution).astype(np.int64)
        return np.stack([row, col], axis=-1)

    def cell_to_world(self, rc) -> np.ndarray:
        rc = np.asarray(rc, np.float64)
        return np.stack([self.origin[0] + (rc[..., 1] + 0.5) * self.resolution,
                         self.origin[1] + (rc[..., 0] + 0.5) * self.resolution], axis=-1)

    def contains(self, rc) -> np.ndarray:
        rc = np.asarray(rc)
        return (rc[..., 0] >= 0) & (rc[..., 0] < self.shape[0]) & (rc[..., 1] >= 0) & (rc[..., 1] < self.shape[1])

    def window_of(self, b: Bounds) -> Window:
        """The cells whose centres may lie inside bounds, clipped to the grid."""
        if b[0] > b[2]:
            return 0, 0, 0, 0
        r0, c0 = self.world_to_cell((b[0], b[1]))
        r1, c1 = self.world_to_cell((b[2], b[3])) + 1
        h, w = self.shape
        return max(0, int(r0)), min(h, int(r1)), max(0, int(c0)), min(w, int(c1))

    def cell_centres(self, win: Window) -> tuple[np.ndarray, np.ndarray]:
        """x (1, cols) and y (rows, 1) of the cell centres in a window, for broadcasting."""
        r0, r1, c0, c1 = win
        xs = self.origin[0] + (np.arange(c0, c1) + 0.5) * self.resolution
        ys = self.origin[1] + (np.arange(r0, r1) + 0.5) * self.resolution
        return xs[None, :], ys[:, None]

    def downsampled(self, factor: int) -> "Grid":
        """Max-pooled by `factor` (a conservative picture for display)."""
        h, w = (s // factor * factor for s in self.shape)
        d = self.data[:h, :w].reshape(h // factor, factor, w // factor, factor).max(axis=(1, 3))
        return Grid(d, self.origin, self.resolution * factor)


# -- layers ----------------------------------------------------------------------------------------


class Layer:
    """One source of cost. `update_bounds` may only grow the bounds; `update_costs` paints the window."""

    name = "layer"

    def update_bounds(self, pose: tuple[float, float, float], bounds: Bounds) -> Bounds:
        return bounds

    def update_costs(self, master: Grid, win: Window) -> None:
        raise NotImplementedError


class StaticLayer(Layer):
    """The global map around the robot: walls and object footprints (and off-map space) are lethal."""

    name = "static"

    def __init__(self, occupancy: OccupancyMap, half_size: float):
        self.map, self.half = occupancy, half_size
        self.blocked = occupancy.blocked

    def update_bounds(self, pose, bounds):
        return grow(bounds, pose[0] - self.half, pose[1] - self.half, pose[0] + self.half, pose[1] + self.half)

    def update_costs(self, master, win):
        r0, r1, c0, c1 = win
        # Master cell (r, c) is map cell (r + dr, c + dc): the origins share the map's grid.
        dr = int(round((master.origin[1] - self.map.origin[1]) / master.resolution))
        dc = int(round((master.origin[0] - self.map.origin[0]) / master.resolution))
        h, w = self.blocked.shape
        patch = np.ones((r1 - r0, c1 - c0), bool)  # off the map counts as blocked
        mr0, mr1 = max(r0 + dr, 0), min(r1 + dr, h)
        mc0, mc1 = max(c0 + dc, 0), min(c1 + dc, w)
        if mr0 < mr1 and mc0 < mc1:
            patch[mr0 - dr - r0:mr1 - dr - r0, mc0 - dc - c0:mc1 - dc - c0] = self.blocked[mr0:mr1, mc0:mc1]
        view = master.data[r0:r1, c0:c1]
        view[patch] = LETHAL


@dataclass
class Disc:
    """A grounded constraint object: the disc (x - x0)² + (y - y0)² <= a² is lethal."""

    x: float
    y: float
    radius: float
    stamp: float
    vx: float = 0.0
    vy: float = 0.0
    label: str = ""
    key: tuple = ()  # (constraint_id, track_id): a newer sighting of the same object replaces it


def forgotten(d: Disc, now: float, newest: float | None, timeout: float, hold: float) -> bool:
    """Whether a constraint object is past remembering (`CostmapConfig.constraint_timeout` and `hold`):
    `newest` is the stamp of perception's newest frame, None before its first."""
    last_word = d.stamp if newest is None else max(d.stamp, newest)  # the supervisor's stop counts from it too
    return now - last_word > hold or (newest is not None and newest - d.stamp > timeout)


class ConstraintLayer(Layer):
    """Lethal discs around the task's constraint objects, until they are `forgotten`."""

    name = "constraints"

    def __init__(self, timeout: float, hold: float, extrapolate_s: float):
        self.timeout, self.hold, self.extrapolate_s = timeout, hold, extrapolate_s
        self.discs: list[Disc] = []
        self.now, self.newest = 0.0, None

    def set(self, discs: list[Disc], now: float, newest: float | None = None) -> None:
        """The objects, the time, and the stamp of perception's newest frame (None: none yet)."""
        self.now, self.newest = now, newest
        self.discs = discs

    def live(self) -> list[tuple[Disc, float, float]]:
        """Each disc not forgotten at `now`, with where it is now: moved along its velocity (people walk)."""
        out = []
        for d in self.discs:
            if not forgotten(d, self.now, self.newest, self.timeout, self.hold):
                dt = min(max(self.now - d.stamp, 0.0), self.extrapolate_s)
                out.append((d, d.x + d.vx * dt, d.y + d.vy * dt))
        return out

    def active(self, max_speed: float | None = None, skip_labels=()) -> list[tuple[float, float, float]]:
        """(x, y, a) of the live discs; with max_speed, only the objects moving slower than that; none
        of the labels in skip_labels."""
        return [(x, y, d.radius) for d, x, y in self.live() if d.label not in skip_labels
                and (max_speed is None or math.hypot(d.vx, d.vy) <= max_speed)]

    def update_bounds(self, pose, bounds):
        for x, y, a in self.active():
            bounds = grow(bounds, x - a, y - a, x + a, y + a)
        return bounds

    def update_costs(self, master, win):
        for x, y, a in self.active():  # one loop per object, each disc painted as one mask
            sub = master.window_of((x - a, y - a, x + a, y + a))
            sub = (max(sub[0], win[0]), min(sub[1], win[1]), max(sub[2], win[2]), min(sub[3], win[3]))
            if sub[0] >= sub[1] or sub[2] >= sub[3]:
                continue
            xs, ys = master.cell_centres(sub)
            # at least the cell the centre is in: a disc smaller than a cell may hold no cell centre
            reach = max(a, master.resolution / math.sqrt(2.0))
            inside = (xs - x) ** 2 + (ys - y) ** 2 <= reach * reach
            view = master.data[sub[0]:sub[1], sub[2]:sub[3]]
            master.zone[sub[0]:sub[1], sub[2]:sub[3]] |= inside & (view != LETHAL)
            view[inside] = LETHAL


class ObstacleLayer(Layer):
    """The latest laser scan's returns as lethal cells (the window is rebuilt each cycle, so nothing
    needs clearing: a person who walked on is gone from the next map)."""

    name = "obstacles"

    def __init__(self, max_range: float):
        self.max_range = max_range
        self.points = np.zeros((0, 2))

    def set_scan(self, pose, ranges: np.ndarray, angle_min: float, angle_increment: float, range_max: float,
                 range_min: float = 0.0):
        r = np.asarray(ranges, np.float64)
        # 0 or under range_min is no reading (many drivers send 0 for no return): not an obstacle at the robot
        ok = np.isfinite(r) & (r > 0) & (r >= range_min) & (r < min(self.max_range, range_max - 1e-3))
        a = pose[2] + angle_min + angle_increment * np.nonzero(ok)[0]
        self.points = np.stack([pose[0] + r[ok] * np.cos(a), pose[1] + r[ok] * np.sin(a)], axis=-1)

    def update_bounds(self, pose, bounds):
        if len(self.points):
            lo, hi = self.points.min(axis=0), self.points.max(axis=0)
            bounds = grow(bounds, lo[0], lo[1], hi[0], hi[1])
        return bounds

    def update_costs(self, master, win):
        if not len(self.points):
            return
        rc = master.world_to_cell(self.points)
        r0, r1, c0, c1 = win
        ok = (rc[:, 0] >= r0) & (rc[:, 0] < r1) & (rc[:, 1] >= c0) & (rc[:, 1] < c1)
        master.data[rc[ok, 0], rc[ok, 1]] = LETHAL
        master.zone[rc[ok, 0], rc[ok, 1]] = False  # a laser return is a real obstacle, zone or not


def inflation_cost(distance_m: np.ndarray, inscribed_radius: float, inflation_radius: float,
                   k: float) -> np.ndarray:
    """Nav2's computeCost: 254 on the obstacle, 253 within the inscribed radius, then
    int(252·exp(-k·(d - r_inscribed))) out to the inflation radius, 0 beyond."""
    d = np.asarray(distance_m, np.float64)
    decay = (MAX_NON_OBSTACLE * np.exp(-k * (d - inscribed_radius))).astype(np.int64)
    cost = np.where(d <= inscribed_radius, INSCRIBED, np.clip(decay, 0, MAX_NON_OBSTACLE))
    cost = np.where(d > inflation_radius, FREE, cost)
    return np.where(d == 0, LETHAL, cost).astype(np.uint8)


class InflationLayer(Layer):
    """Inflates every lethal cell painted before it (owns no data), as Nav2's InflationLayer."""

    name = "inflation"

    def __init__(self, inscribed_radius: float, inflation_radius: float, k: float):
        self.inscribed, self.radius, self.k = inscribed_radius, inflation_radius, k

    def update_bounds(self, pose, bounds):
        if bounds[0] > bounds[2]:
            return bounds
        r = self.radius
        return grow(bounds, bounds[0] - r, bounds[1] - r, bounds[2] + r, bounds[3] + r)

    def update_costs(self, master, win):
        r0, r1, c0, c1 = win
        view = master.data[r0:r1, c0:c1]
        not_lethal = (view != LETHAL).astype(np.uint8)
        if not_lethal.all():
            return
        # Exact Euclidean distance (in cells, centre to centre) to the nearest lethal cell.
        d = cv2.distanceTransform(not_lethal, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * master.resolution
        np.maximum(view, inflation_cost(d, self.inscribed, self.radius, self.k), out=view)


# -- the layered costmap ---------------------------------------------------------------------------


class LayeredCostmap:
    """The master grid plus its layers, in config order."""

    def __init__(self, config: CostmapConfig, occupancy: OccupancyMap | None = None):
        self.config = config
        n = int(round(config.size_m / config.resolution))
        self.grid = Grid(np.zeros((n, n), np.uint8), (0.0, 0.0), config.resolution)
        if occupancy is not None and not math.isclose(occupancy.resolution, config.resolution):
            raise ValueError(f"the costmap's resolution ({config.resolution} m) must equal the map's "
                             f"({occupancy.resolution} m)")
        self.map = occupancy
        available = {
            "static": lambda: StaticLayer(occupancy, config.size_m / 2) if occupancy is not None else None,
            "constraints": lambda: ConstraintLayer(config.constraint_timeout, config.constraint_hold,
                                                   config.extrapolate_s),
            "obstacles": lambda: ObstacleLayer(config.obstacle_max_range),
            "inflation": lambda: InflationLayer(config.inscribed_radius, config.inflation_radius,
                                                config.cost_scaling_factor),
        }
        unknown = [name for name in config.layers if name not in available]
        if unknown:
            raise ValueError(f"unknown costmap layers {unknown}; known: {list(available)}")
        self.layers: list[Layer] = [layer for name in config.layers if (layer := available[name]()) is not None]

    def layer(self, name: str) -> Layer | None:
        return next((l for l in self.layers if l.name == name), None)

    def recentre(self, x: float, y: float) -> None:
        """Move the window so the robot is at its centre, origin on the static map's grid."""
        res, n = self.grid.resolution, self.grid.shape[0]
        ox, oy = (self.map.origin[0], self.map.origin[1]) if self.map is not None else (0.0, 0.0)
        col = math.floor((x - ox) / res) - n // 2
        row = math.floor((y - oy) / res) - n // 2
        self.grid.origin = (ox + col * res, oy + row * res)

    def update(self, pose: tuple[float, float, float]) -> Grid:
        self.recentre(pose[0], pose[1])
        bounds = EMPTY_BOUNDS
        for layer in self.layers:
            new = layer.update_bounds(pose, bounds)
            if new[0] > bounds[0] or new[1] > bounds[1] or new[2] < bounds[2] or new[3] < bounds[3]:
                raise RuntimeError(f"costmap layer {layer.name!r} shrank the update bounds")
            bounds = new
        # The window moved, so every cell is stale: reset all, paint only where layers asked.
        self.grid.data[:] = FREE
        self.grid.zone[:] = False
        win = self.grid.window_of(bounds)
        if win[0] < win[1] and win[2] < win[3]:
            for layer in self.layers:
                layer.update_costs(self.grid, win)
        return self.grid
