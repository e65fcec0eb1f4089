"""Global planning (OMPL's RRTConnect or RRT* on the static map) and local planning (A* on the
costmap), plus the small path helpers the navigator needs.

The RRT's validity checker reads a boolean free-space grid: the static map inflated by the robot
radius (plus a margin), and optionally the constraint discs. OMPL's random numbers are seeded before
every plan, so the same inputs give the same path (what replay needs).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import cv2
import numpy as np

from services.onboard.costmap import INSCRIBED, LETHAL, MAX_NON_OBSTACLE
from shared.world import OccupancyMap


@dataclass
class GlobalPlannerConfig:
    planner: str = "rrtconnect"  # "rrtconnect" | "rrtstar"
    clearance: float = 0.25  # m kept from the static map: the robot radius plus a margin
    time_limit: float = 1.0  # s; RRT* uses all of it, RRTConnect stops at the first solution
    # RRTConnect's first solution goes round whichever side its trees met: from one start it is the
    # direct way, from one 2 cm off a detour of twice the length (docs/system_eval.md). The shortest
    # of a few, each simplified, is the direct way nearly always, at a few ms each.
    attempts: int = 4
    simplify_time: float = 0.2  # s for OMPL's shortcutting
    goal_snap_limit: float = 1.0  # m: a goal in an obstacle moves at most this far, else it is refused
    seed: int = 1
    spacing: float = 0.1  # m between the poses of the published (densified) path


@dataclass
class PlanResult:
    path: np.ndarray | None  # (N, 2) metres, start to goal, densified
    reason: str = ""
    goal: tuple[float, float] | None = None  # the goal actually used (moved out of an obstacle)
    start: tuple[float, float] | None = None
    seconds: float = 0.0


def free_cells(occupancy: OccupancyMap, clearance: float,
               discs: list[tuple[float, float, float]] = ()) -> np.ndarray:
    """Cells whose centre is at least `clearance` from the static map and outside every disc
    (each grown by the clearance)."""
    free = occupancy.distance_field() >= clearance
    if discs:
        free = free.copy()
        res, (ox, oy) = occupancy.resolution, occupancy.origin[:2]
        h, w = free.shape
        for x, y, a in discs:
            r = a + clearance
            c0, c1 = max(0, int((x - r - ox) / res)), min(w, int((x + r - ox) / res) + 1)
            r0, r1 = max(0, int((y - r - oy) / res)), min(h, int((y + r - oy) / res) + 1)
            if r0 >= r1 or c0 >= c1:
                continue
            xs = ox + (np.arange(c0, c1) + 0.5) * res
            ys = oy + (np.arange(r0, r1) + 0.5) * res
            inside = (xs[None, :] - x) ** 2 + (ys[:, None] - y) ** 2 <= r * r
            free[r0:r1, c0:c1] &= ~inside
    return free


def nearest_free(free: np.ndarray, occupancy: OccupancyMap, xy, limit: float) -> tuple[float, float] | None:
    """xy itself when free, else the centre of the nearest free cell within `limit` m, else None."""
    rc = occupancy.world_to_cell(xy)
    h, w = free.shape
    if 0 <= rc[0] < h and 0 <= rc[1] < w and free[rc[0], rc[1]]:
        return float(xy[0]), float(xy[1])
    n = int(math.ceil(limit / occupancy.resolution))
    r0, r1, c0, c1 = max(0, rc[0] - n), min(h, rc[0] + n + 1), max(0, rc[1] - n), min(w, rc[1] + n + 1)
    rows, cols = np.nonzero(free[r0:r1, c0:c1])
    if not len(rows):
        return None
    centres = occupancy.cell_to_world(np.stack([rows + r0, cols + c0], axis=-1))
    d = np.hypot(centres[:, 0] - xy[0], centres[:, 1] - xy[1])
    i = int(np.argmin(d))
    return (float(centres[i, 0]), float(centres[i, 1])) if d[i] <= limit else None


def _parts(free: np.ndarray) -> np.ndarray:
    """The free space's 8-connected parts: cells a continuous path can join share a label (0: blocked)."""
    return cv2.connectedComponents(free.astype(np.uint8), connectivity=8)[1]


def densify(points: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a polyline at (about) `spacing`, keeping its vertices' shape."""
    pts = np.asarray(points, np.float64)
    if len(pts) < 2:
        return pts.copy()
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(math.ceil(s[-1] / spacing)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])], axis=-1)


class GlobalPlanner:
    def __init__(self, occupancy: OccupancyMap, config: GlobalPlannerConfig = GlobalPlannerConfig()):
        from ompl import util as ou  # imported here so that A* users need no OMPL

        ou.setLogLevel(ou.LOG_NONE)  # OMPL warns on stderr when the seed is reset: expected here
        if config.planner not in ("rrtconnect", "rrtstar"):
            raise ValueError(f"planner {config.planner!r}: use rrtconnect or rrtstar")
        self.map, self.config = occupancy, config
        self.static_free = free_cells(occupancy, config.clearance)
        self.static_parts = _parts(self.static_free)
        self.plans = 0

    def plan(self, start, goal, discs: list[tuple[float, float, float]] = ()) -> PlanResult:
        import time

        from ompl import base as ob, geometric as og, util as ou

        t0 = time.perf_counter()
        cfg, m = self.config, self.map
        # Out of walls only: a goal moved out of a zone would be kept after the object has gone.
        goal_ok = nearest_free(self.static_free, m, goal, cfg.goal_snap_limit)
        if goal_ok is None:
            return PlanResult(None, f"goal ({goal[0]:.2f}, {goal[1]:.2f}) is inside an obstacle and no free "
                                    f"cell lies within {cfg.goal_snap_limit} m")
        # A zone over the goal cannot be planned round: the local plan copes with it. Every other one
        # still shapes the route.
        discs = [(x, y, a) for x, y, a in discs if math.hypot(goal_ok[0] - x, goal_ok[1] - y) > a + cfg.clearance]
        free = free_cells(m, cfg.clearance, discs) if discs else self.static_free
        goal_rc = tuple(m.world_to_cell(goal_ok))
        # The robot may stand closer to a wall than the clearance: start from the nearest free cell.
        start_ok = nearest_free(free, m, start, cfg.goal_snap_limit)
        if start_ok is None:
            # the goal is fine: a caller may try again once the robot (or its localisation) has moved
            return PlanResult(None, f"start ({start[0]:.2f}, {start[1]:.2f}) has no free cell nearby", goal=goal_ok)
        # RRT cannot prove that no path exists, and would search for its whole time limit: ask the grid.
        start_rc = tuple(m.world_to_cell(start_ok))
        goal_part = self.static_parts[goal_rc]
        if self.static_parts[start_rc] != goal_part:
            # snapped into a pocket of the clearance (a room's corner): start from the goal's part, if
            # it lies within reach and in sight (not behind a thin wall)
            near = nearest_free(free & (self.static_parts == goal_part), m, start, cfg.goal_snap_limit)
            if near is not None and m.line_of_sight(start[:2], near):
                start_ok, start_rc = near, tuple(m.world_to_cell(near))
        if self.static_parts[start_rc] != goal_part:
            if not self._stands_free(start):  # in a wall's band or a wall (localisation?): it may yet move
                return PlanResult(None, "no path leads to the goal from where the robot is said to be", goal_ok,
                                  start_ok, time.perf_counter() - t0)
            return PlanResult(None, "no path on the map leads from the robot to the goal", None, start_ok,
                              time.perf_counter() - t0)  # the map does not change: a final answer
        if discs:
            parts = _parts(free)
            if parts[start_rc] != parts[goal_rc]:  # the zones may move on: the caller may try again
                return PlanResult(None, "constraint zones close every way to the goal", goal_ok, start_ok,
                                  time.perf_counter() - t0)

        # OMPL takes seeds 1 .. 2^32 - 1 (it ignores 0 once its generator exists): deterministic given
        # the inputs and the plan count
        seed = cfg.seed + self.plans
        ou.RNG.setSeed(seed if 1 <= seed < 2 ** 32 else 1 + seed % (2 ** 32 - 1))
        self.plans += 1
        space = ob.RealVectorStateSpace(2)
        bounds = ob.RealVectorBounds(2)
        x0, y0, x1, y1 = m.bounds
        bounds.setLow(0, x0)
        bounds.setHigh(0, x1)
        bounds.setLow(1, y0)
        bounds.setHigh(1, y1)
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)
        h, w = free.shape
        res = m.resolution

        def valid(s) -> bool:
            c, r = int((s[0] - x0) / res), int((s[1] - y0) / res)
            return 0 <= r < h and 0 <= c < w and bool(free[r, c])

        ss.setStateValidityChecker(valid)
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(0.5 * res / space.getMaximumExtent())  # every half cell
        a, b = space.allocState(), space.allocState()
        a[0], a[1] = start_ok
        b[0], b[1] = goal_ok
        ss.setStartAndGoalStates(a, b, 0.5 * res)
        if cfg.planner == "rrtstar":
            ss.setPlanner(og.RRTstar(si))
            ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
        else:
            ss.setPlanner(og.RRTConnect(si))
        best = None
        for _ in range(cfg.attempts if cfg.planner == "rrtconnect" else 1):
            ss.clear()  # the trees and solutions of the last attempt; the start and goal stay
            ss.solve(cfg.time_limit)
            if not ss.haveExactSolutionPath():
                if best is None:
                    return PlanResult(None, "no collision-free path to the goal", goal_ok, start_ok,
                                      time.perf_counter() - t0)
                break
            ss.simplifySolution(cfg.simplify_time)
            p = ss.getSolutionPath()
            if best is None or p.length() < best[0]:
                best = (p.length(), np.array([(p.getState(i)[0], p.getState(i)[1]) for i in range(p.getStateCount())]))
        pts = best[1]
        pts = np.vstack([[start[0], start[1]], pts]) if np.hypot(*(pts[0] - start[:2])) > 1e-6 else pts
        return PlanResult(densify(pts, cfg.spacing), "", goal_ok, start_ok, time.perf_counter() - t0)

    def _stands_free(self, xy) -> bool:
        rc = self.map.world_to_cell(xy)
        h, w = self.static_free.shape
        return bool(0 <= rc[0] < h and 0 <= rc[1] < w and self.static_free[rc[0], rc[1]])

    def segment_free(self, path: np.ndarray, discs=()) -> bool:
        """True when every pose of a (dense) path is in free space (for tests and checks)."""
        free = free_cells(self.map, self.config.clearance, discs) if discs else self.static_free
        rc = self.map.world_to_cell(path)
        h, w = free.shape
        ok = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
        return bool(ok.all() and free[rc[:, 0], rc[:, 1]].all())


# -- A* ------------------------------------------------------------------------------------------

_MOVES = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]
SQRT2 = math.sqrt(2.0)


def step_costs(cost: np.ndarray, weight: float) -> np.ndarray:
    """Per-cell multiplier for entering a cell: 1 + weight·cost/252; inf where cost >= 253."""
    c = cost.astype(np.float64)
    mult = 1.0 + weight * c / MAX_NON_OBSTACLE
    mult[cost >= INSCRIBED] = np.inf
    return mult


def astar(cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int], weight: float = 3.0,
          escape: bool | np.ndarray = True) -> tuple[np.ndarray | None, bool]:
    """8-connected A* over a costmap. Moving into a cell costs its length (1 or √2 cells) times
    1 + weight·cost/252, so inflation is a soft cost; cells at 253 or more are impassable.

    Returns (path as (N, 2) [row, col] from start to goal, reached). If the goal cannot be reached
    the path ends at the expanded cell closest to it (reached=False), so the robot still moves the
    right way. With `escape`, a start inside the inscribed/lethal zone may leave it: the cells of
    `escape` (a mask), or by default the blocked cells joined to the start without crossing a lethal
    one, cost 50× instead of infinity.
    """
    h, w = cost.shape
    mult = step_costs(cost, weight).ravel()
    if escape is not False and not np.isfinite(mult[start[0] * w + start[1]]):
        if escape is True:
            escape = _joined(((cost >= INSCRIBED) & (cost < LETHAL)), start)
        blob = escape.ravel().copy()
        blob[start[0] * w + start[1]] = True
        mult = mult.copy()
        mult[blob] = 50.0
    sr, sc = start
    gr, gc = goal
    start_i, goal_i = sr * w + sc, gr * w + gc
    g = np.full(h * w, np.inf)
    g[start_i] = 0.0
    parent = np.full(h * w, -1, np.int64)
    closed = np.zeros(h * w, bool)
    # Octile distance: admissible because every step costs at least its length.
    def heur(r: int, c: int) -> float:
        dr, dc = abs(r - gr), abs(c - gc)
        return (dr + dc) + (SQRT2 - 2.0) * min(dr, dc)

    best_i, best_h = start_i, heur(sr, sc)
    heap = [(best_h, 0.0, start_i)]
    g_list = g  # local aliases: this loop is the hot path
    while heap:
        f, gi, i = heapq.heappop(heap)
        if closed[i]:
            continue
        closed[i] = True
        r, c = divmod(i, w)
        hi = f - gi
        if hi < best_h:
            best_i, best_h = i, hi
        if i == goal_i:
            break
        for dr, dc in _MOVES:
            nr, nc = r + dr, c + dc
            if nr < 0 or nr >= h or nc < 0 or nc >= w:
                continue
            j = nr * w + nc
            m = mult[j]
            if closed[j] or m == math.inf:
                continue
            ng = gi + (SQRT2 if dr and dc else 1.0) * m
            if ng < g_list[j]:
                g_list[j] = ng
                parent[j] = i
                heapq.heappush(heap, (ng + heur(nr, nc), ng, j))
    end = goal_i if closed[goal_i] else best_i
    out = [end]
    while out[-1] != start_i:
        out.append(int(parent[out[-1]]))
    out.reverse()
    idx = np.array(out, np.int64)
    return np.stack([idx // w, idx % w], axis=-1), bool(closed[goal_i])


def path_cost(cost: np.ndarray, path: np.ndarray, weight: float = 3.0) -> float:
    """The A* cost of a cell path (for tests)."""
    mult = step_costs(cost, weight)
    d = np.abs(np.diff(path, axis=0)).sum(axis=1)
    lengths = np.where(d == 2, SQRT2, 1.0)
    return float((lengths * mult[path[1:, 0], path[1:, 1]]).sum())


def project(path: np.ndarray, xy, start_index: int = 0, window: int | None = None) -> int:
    """Index of the path pose closest to xy, searching from start_index (so loops are not skipped)."""
    stop = len(path) if window is None else min(len(path), start_index + window)
    seg = path[start_index:stop]
    if not len(seg):
        return len(path) - 1
    return start_index + int(np.argmin(np.hypot(seg[:, 0] - xy[0], seg[:, 1] - xy[1])))


def point_ahead(path: np.ndarray, index: int, distance: float) -> int:
    """Index of the first pose at least `distance` along the path after `index` (or the last)."""
    if index >= len(path) - 1:
        return len(path) - 1
    seg = np.hypot(*np.diff(path[index:], axis=0).T)
    s = np.cumsum(seg)
    k = int(np.searchsorted(s, distance))
    return min(index + k + 1, len(path) - 1)


def remaining_length(path: np.ndarray, index: int) -> float:
    if index >= len(path) - 1:
        return 0.0
    return float(np.hypot(*np.diff(path[index:], axis=0).T).sum())


def pool_max(cost: np.ndarray, factor: int) -> np.ndarray:
    """Max-pool by `factor` (a cell is as expensive as its worst part: conservative)."""
    if factor == 1:
        return cost
    h, w = cost.shape[0] // factor * factor, cost.shape[1] // factor * factor
    return cost[:h, :w].reshape(h // factor, factor, w // factor, factor).max(axis=(1, 3))


def _joined(cells: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """The 8-connected part of a mask that holds `start` (empty when start is not in it)."""
    labels = cv2.connectedComponents(cells.astype(np.uint8), connectivity=8)[1]
    return (labels == labels[start]) & cells


def _escape_cells(grid, cost, start, window, downsample: int, inscribed_radius: float) -> np.ndarray:
    """The (pooled) cells a robot standing on a blocked cell may cross to get out: the zones and their
    bands joined to where it stands, and the few cells round it. Never a wall or a laser return, nor,
    away from the robot, a cell closer to one than its radius (it would not fit); and, standing in a
    wall's band only, no zone at all. Held to the zone it stands at alone, the policy was stuck at the
    cafe among walkers (2 of 30 runs out of time, against 1), and pursuit between two people in the lab."""
    r0, r1, c0, c1 = window
    blocked = cost >= INSCRIBED
    walls = pool_max((grid.data[r0:r1, c0:c1] >= LETHAL) & ~grid.zone[r0:r1, c0:c1], downsample).astype(np.uint8)
    k = int(math.ceil(inscribed_radius / (grid.resolution * downsample)))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    too_close = cv2.dilate(walls, disc).astype(bool)
    here = np.zeros_like(blocked)
    here[max(0, start[0] - k - 1):start[0] + k + 2, max(0, start[1] - k - 1):start[1] + k + 2] = True
    here &= blocked & ~walls.astype(bool)  # where the robot stands it may be that close to a wall already
    zone = pool_max(grid.zone[r0:r1, c0:c1], downsample).astype(np.uint8)
    zone = cv2.dilate(zone, disc).astype(bool) & blocked  # the zones and their bands
    if not zone[start]:
        return here  # walls or a laser return alone: just step away from them
    return _joined((zone & ~too_close) | here, start)


def local_plan(grid, start_xy, goal_xy, *, weight: float = 3.0, downsample: int = 2,
               pad: float = 1.0, inscribed_radius: float = 0.18) -> tuple[np.ndarray, bool]:
    """A* on the part of the costmap that spans start and goal (padded), max-pooled by `downsample`:
    the search stays small enough for a 10 Hz cycle in Python. A goal in a lethal or inscribed cell
    moves to the nearest cheaper cell first. A robot that starts inside a constraint zone may drive
    out through it, but never through a wall or laser return nor, away from where it stands,
    closer to one than `inscribed_radius` (its body would not fit).
    Returns ((N, 2) metres from start, reached)."""
    res, (ox, oy) = grid.resolution, grid.origin
    h, w = grid.shape
    xs = (min(start_xy[0], goal_xy[0]) - pad, max(start_xy[0], goal_xy[0]) + pad)
    ys = (min(start_xy[1], goal_xy[1]) - pad, max(start_xy[1], goal_xy[1]) + pad)
    c0 = max(0, int((xs[0] - ox) / res) // downsample * downsample)
    r0 = max(0, int((ys[0] - oy) / res) // downsample * downsample)
    c1, r1 = min(w, int((xs[1] - ox) / res) + 1), min(h, int((ys[1] - oy) / res) + 1)
    cost = pool_max(grid.data[r0:r1, c0:c1], downsample)
    cres = res * downsample
    ch, cw = cost.shape

    def cell(xy) -> tuple[int, int]:
        return (int(np.clip((xy[1] - oy) / res - r0, 0, ch * downsample - 1)) // downsample,
                int(np.clip((xy[0] - ox) / res - c0, 0, cw * downsample - 1)) // downsample)

    start, goal = cell(start_xy), cell(goal_xy)
    escape = True
    if cost[start] >= INSCRIBED:
        escape = _escape_cells(grid, cost, start, (r0, r1, c0, c1), downsample, inscribed_radius)
    if cost[goal] >= INSCRIBED:
        rows, cols = np.nonzero(cost < INSCRIBED)
        if len(rows):
            k = int(np.argmin((rows - goal[0]) ** 2 + (cols - goal[1]) ** 2))
            goal = (int(rows[k]), int(cols[k]))
    cells, reached = astar(cost, start, goal, weight, escape)
    xy = np.stack([ox + c0 * res + (cells[:, 1] + 0.5) * cres, oy + r0 * res + (cells[:, 0] + 0.5) * cres], axis=-1)
    xy[0] = start_xy[:2]
    return xy, reached
