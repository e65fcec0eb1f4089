"""Route guidance for the world scenarios: a carrot on the shortest path to a far goal.

On the robot the RL policy never sees the final goal of a long trip; it gets the next waypoint of
the planners (issue 7). The world scenarios of the VecEnv and of `snhi eval-policy` do the same with
a cheaper planner: a geodesic distance field to the goal on a coarse grid of the static map, and a
carrot a look-ahead distance down that field from the robot. Every controller gets the same carrot.
"""

from __future__ import annotations

import copy
from collections import OrderedDict

import numpy as np

# 8-connected moves (drow, dcol) and their lengths in cells
_MOVES = [(dr, dc, float(np.hypot(dr, dc))) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]


class RouteMap:
    """Coarse free-space grid of a static map; `field(goal)` is cached per goal cell."""

    def __init__(self, clearance_m: np.ndarray, resolution: float, origin: tuple[float, float],
                 clearance: float, cell: float = 0.2, cache: int = 64):
        """clearance_m: metres from each fine cell centre to the nearest static obstacle (H, W)."""
        k = max(1, round(cell / resolution))
        h, w = clearance_m.shape[0] // k, clearance_m.shape[1] // k
        # a coarse cell is free when the fine cell at its centre keeps `clearance` from every obstacle
        centre = clearance_m[k // 2::k, k // 2::k][:h, :w]
        self.free = centre >= clearance
        self.cell = k * resolution
        self.origin = np.asarray(origin[:2], np.float64)
        # cell-centre coordinates as Python floats, for the carrot's walk (the same arithmetic as to_xy)
        self.col_x = (self.origin[0] + (np.arange(w, dtype=np.float64) + 0.5) * self.cell).tolist()
        self.row_y = (self.origin[1] + (np.arange(h, dtype=np.float64) + 0.5) * self.cell).tolist()
        self._cache: OrderedDict[tuple[int, int], "RouteField"] = OrderedDict()
        self._cache_size = cache

    def to_cell(self, xy) -> np.ndarray:
        rc = np.floor((np.asarray(xy, np.float64)[..., ::-1] - self.origin[::-1]) / self.cell).astype(np.int64)
        return np.clip(rc, 0, np.array(self.free.shape) - 1)

    def to_xy(self, rc) -> np.ndarray:
        return self.origin + (np.asarray(rc, np.float64)[..., ::-1] + 0.5) * self.cell

    def nearest_free(self, rc) -> tuple[int, int]:
        if self.free[rc[0], rc[1]]:
            return int(rc[0]), int(rc[1])
        cells = np.argwhere(self.free)
        j = np.argmin(((cells - np.asarray(rc)) ** 2).sum(1))
        return int(cells[j, 0]), int(cells[j, 1])

    def field(self, goal_xy) -> "RouteField":
        """The route to goal_xy. Its distance field is computed once per goal cell and shared, but the
        goal is each caller's own: goals that share a cell (or snap to the same free one) must not end
        their carrots at each other's goal, nor make one run's carrots depend on an earlier run's goals."""
        goal_xy = np.asarray(goal_xy, np.float64)
        key = self.nearest_free(self.to_cell(goal_xy))
        f = self._cache.pop(key, None) or RouteField(self, key, goal_xy)
        self._cache[key] = f
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return f.to(goal_xy)


def _path_lengths(free: np.ndarray, goal_cell: tuple[int, int]) -> np.ndarray:
    """8-connected path lengths (cells) from every cell of `free` to goal_cell; inf where blocked or cut off.

    Bellman-Ford relaxation from a frontier: each sweep relaxes only the neighbours of the cells the
    last sweep improved. The lengths are the unique fixed point of d = min(d, d[neighbour] + step), so
    they are the same, to the last bit, in whatever order the cells are relaxed."""
    h, w = free.shape
    pw = w + 2  # a blocked border, so that a neighbour's flat index never wraps to another row
    open_ = np.zeros((h + 2, pw), bool)
    open_[1:-1, 1:-1] = free
    open_ = open_.ravel()
    dist = np.full(open_.size, np.inf)
    front = np.array([(goal_cell[0] + 1) * pw + goal_cell[1] + 1])
    dist[front] = 0.0
    offsets = np.array([dr * pw + dc for dr, dc, _ in _MOVES])[:, None]
    steps = np.array([step for _, _, step in _MOVES])[:, None]
    while len(front):
        to = (front[None] + offsets).ravel()
        length = (dist[front][None] + steps).ravel()
        better = open_[to] & (length < dist[to])
        to, length = to[better], length[better]
        np.minimum.at(dist, to, length)
        front = np.unique(to)
    return dist.reshape(h + 2, pw)[1:-1, 1:-1].copy()


class RouteField:
    """Path lengths (metres) from every free coarse cell to one goal, and each cell's next cell."""

    def __init__(self, route_map: RouteMap, goal_cell: tuple[int, int], goal_xy: np.ndarray):
        self.map, self.goal_xy = route_map, goal_xy
        h, w = route_map.free.shape
        self.dist = _path_lengths(route_map.free, goal_cell) * route_map.cell
        # each cell's neighbour with the shortest remaining path (itself at the goal or off the map)
        pad = np.pad(self.dist, 1, constant_values=np.inf)
        nbr = np.stack([pad[1 + dr:1 + dr + h, 1 + dc:1 + dc + w] for dr, dc, _ in _MOVES])
        steps = np.array([step for _, _, step in _MOVES])[:, None, None] * route_map.cell
        j = np.argmin(nbr + steps, 0)  # the first move of a shortest path
        moves = np.array([(dr, dc) for dr, dc, _ in _MOVES])
        stay = ~(np.take_along_axis(nbr, j[None], 0)[0] < self.dist)
        rows, cols = np.indices((h, w))
        self.next_r = np.where(stay, rows, rows + moves[j, 0])
        self.next_c = np.where(stay, cols, cols + moves[j, 1])
        # as nested lists: the carrot walks them cell by cell, where numpy's per-element access is slow
        self._next_rows, self._next_cols = self.next_r.tolist(), self.next_c.tolist()

    def to(self, goal_xy) -> "RouteField":
        """The same field (shared arrays) ending at another goal in its goal cell."""
        f = copy.copy(self)
        f.goal_xy = np.asarray(goal_xy, np.float64)
        return f

    def _entry(self, xy, reach: int = 3):
        """xy's cell, or the best free cell within `reach` cells (a robot brushing a wall sits on a
        cell the coarse grid calls blocked)."""
        r, c = self.map.to_cell(xy)
        if np.isfinite(self.dist[r, c]):
            return int(r), int(c)
        r0, c0 = max(r - reach, 0), max(c - reach, 0)
        win = self.dist[r0:r + reach + 1, c0:c + reach + 1]
        if not np.isfinite(win).any():
            return None, None
        i, j = np.unravel_index(np.argmin(win), win.shape)
        return int(r0 + i), int(c0 + j)

    def remaining(self, xy) -> float:
        """Path length from xy to the goal (inf where the goal cannot be reached)."""
        r, c = self._entry(xy)
        return float(self.dist[r, c]) if r is not None else float("inf")

    def carrot(self, xy, lookahead: float) -> np.ndarray:
        """The farthest point of the path within `lookahead` metres of xy that xy can see in a straight
        line over the free grid (the goal itself once it is that close and in sight)."""
        xy = np.asarray(xy, np.float64)
        r, c = self._entry(xy)
        if r is None:  # nowhere near the free grid: aim at the goal
            return self.goal_xy.copy()
        cells = [(r, c)]
        x0, y0 = float(xy[0]), float(xy[1])
        col_x, row_y, next_rows, next_cols = self.map.col_x, self.map.row_y, self._next_rows, self._next_cols
        for _ in range(int(2 * lookahead / self.map.cell) + 2):
            nr, nc = next_rows[r][c], next_cols[r][c]
            if (nr, nc) == (r, c) or np.hypot(col_x[nc] - x0, row_y[nr] - y0) > lookahead:
                break
            r, c = nr, nc
            cells.append((r, c))
        points = self.map.to_xy(np.array(cells))
        if self.dist[r, c] <= 1.5 * self.map.cell:  # the path ends here: aim at the goal itself
            points[-1] = self.goal_xy
        seen = self._visible(xy, points)
        seen[:min(2, len(seen))] = True  # the next cell is always a step along the path, even round a corner
        return points[np.nonzero(seen)[0][-1]]

    def _visible(self, xy, points: np.ndarray) -> np.ndarray:
        """Which points a straight segment from xy reaches over free cells (samples every half cell)."""
        n = int(np.ceil(np.hypot(*(points - xy).T).max() / (0.5 * self.map.cell))) + 2
        t = np.linspace(0.0, 1.0, n)[None, :, None]
        samples = xy + t * (points[:, None, :] - xy)
        rc = self.map.to_cell(samples)
        ok = self.map.free[rc[..., 0], rc[..., 1]]
        ok[:, 0] = True  # the robot's own cell may be one the coarse grid calls blocked
        return ok.all(1)
