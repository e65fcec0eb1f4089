"""Global localisation: where on the whole map the lasers' readings fit, for a robot that does not
know where it is (carried further than the filter searches, switched on away from its start).

Correlative scan matching (Olson, "Real-time correlative scan matching", ICRA 2009), coarse to fine.
A pose is scored by the readings' mean likelihood (how near each one's end lies to an obstacle of
the static map, the filter's likelihood field), less the points their beams passed on the way that
lie in an obstacle: a beam went through there, so the pose is wrong. Without that second term a
pose among the tables and chairs, where every end lies near something, outscores the true one.
- **Coarse.** Every position of the map where a robot can stand, on a 0.2 m grid, at every heading
  3 degrees apart. For one heading the scores of all positions come at once: the sum, over the
  readings, of the coarse grid shifted by where that reading ends (a slice each). A coarse cell's
  likelihood is that of a distance half a cell shorter, so that the true pose, up to 0.1 m from
  its cell's centre, is not scored as a miss. (It is no strict bound: each reading's shift is
  rounded too, and a heading up to 1.5 degrees off moves a 6 m reading's end by 0.16 m. The
  refinement takes the best 300, and the true pose is nearly always among them.)
- **Fine.** The best 300 coarse poses are refined on finer grids (0.1 m, then 5 cm and half a degree).
- **Checked.** The best distinct poses are weighed by their share of readings that go through the
  map's walls (the lost rule's sign, `Mcl.see_through`); one where over a fifth do is no answer,
  nor one refined into an obstacle's reach.

The answer is the best pose when no other pose, a metre or 30 degrees from it, fits 90% as well
(`ambiguity`): two rooms alike have more than one answer, and then none is given.

One search can still be fooled: people close round the robot over most of its view shorten the
readings, and where their ends happen to fall on the map's clutter at a wrong place, that place
fits better than the true one, whose readings end on the people, in free space. No test on the one
scan tells it (see-through only sees readings that are too long; people only shorten them), and the
lost rule would then accept it. So `Relocator` takes an answer only when a second search, on a scan
at least a second later, finds the same place: the people have moved by then
(`test_a_crowd_that_fits_a_wrong_place_is_not_taken_for_the_robots_pose`). A crowd that stands
still round the robot the whole time is not told apart by this.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from services.localizer.lost import LostRule
from services.localizer.mcl import Mcl, _in_range
from shared.poses import compose, inverse, wrap
from shared.scans import Rays

ROBOT_CLEARANCE = 0.15  # m: a position nearer than this to the map's obstacles is not where a robot stands
RELOCATE_AFTER = 3.0  # s lost before the whole map is searched (`snhi localize --relocate-after`)
SEARCH_S = 2.0  # s a search is taken to last where it runs in the loop (the evaluations): 1.4-1.9 s median, 2.4 at most


@dataclass(frozen=True)
class SearchConfig:
    readings: int = 60  # readings matched, evenly spaced over those in range
    sigma: float = 0.1  # m: the likelihood's width, as the filter's sigma_hit
    coarse_step: int = 4  # fine cells a coarse cell spans (0.2 m on a 5 cm map)
    heading_step: float = math.radians(3.0)
    free_points: int = 4  # points along each reading's beam, short of its end, that must be free space ...
    free_margin: float = 0.3  # m: ... this far short of it, at most
    free_weight: float = 1.0  # what one such point in an obstacle costs, against one reading on a wall
    candidates: int = 300  # coarse poses refined
    # the grids each candidate is refined on in turn: (step m, steps either way, turn step deg, turns either way)
    refine: tuple = ((0.1, 2, 1.5, 1), (0.05, 1, 0.5, 1))
    min_score: float = 0.4  # the mean likelihood of the readings at an answer (1: every one on a wall)
    ambiguity: float = 0.9  # another pose fitting this share of the best's fit makes it no answer
    compared: int = 5  # distinct poses, best scores first, whose fits are compared
    distinct_xy: float = 1.0  # m: poses further apart than this (or ...
    distinct_yaw: float = math.radians(30.0)  # ... turned further) are other answers
    max_see_through: float = 0.2  # share of the readings through the map's walls at an answer


@dataclass(frozen=True)
class Candidate:
    pose: tuple[float, float, float]
    score: float  # the readings' mean likelihood, less the points their beams passed in obstacles (1 at best)
    see_through: float | None  # share through the map's walls (None: too few walls in reach to tell)

    @property
    def fit(self) -> float:
        return self.score * (1.0 - (self.see_through or 0.0))


class Searched(NamedTuple):
    """The scan a search was run on."""

    stamp: float
    odom: tuple[float, float, float]  # the odometry pose at it


@dataclass(frozen=True)
class Relocation:
    pose: tuple[float, float, float] | None  # None: no answer, `reason` says why
    best: Candidate | None
    runner_up: Candidate | None  # the best pose distinct from `best`
    reason: str
    seconds: float = 0.0  # how long the search took


class GlobalSearch:
    """Scores poses over the whole map of a filter (its likelihood field and its ray cast)."""

    def __init__(self, mcl: Mcl, config: SearchConfig = SearchConfig()):
        self.mcl, self.config = mcl, config
        occ, k = mcl.map, config.coarse_step
        self.fine = np.exp(-0.5 * (mcl._dist / config.sigma) ** 2).astype(np.float32)
        # a coarse pose stands for those within half a coarse cell of it: its likelihood is the fine
        # one of a distance that much shorter, so that the true pose's cell is not scored as a miss
        slack = np.maximum(mcl._dist - 0.5 * k * occ.resolution, 0.0)
        self.coarse = np.exp(-0.5 * (slack[k // 2::k, k // 2::k] / config.sigma) ** 2).astype(np.float32)
        H, W = self.coarse.shape
        walls = np.zeros((H * k, W * k), bool)
        walls[: occ.shape[0], : occ.shape[1]] = occ.occupied[: H * k, : W * k]
        self.coarse_occupied = walls.reshape(H, k, W, k).mean((1, 3)).astype(np.float32)  # the share of a cell
        standing = occ.distance_field() >= ROBOT_CLEARANCE
        self.free = standing[k // 2::k, k // 2::k][: self.coarse.shape[0], : self.coarse.shape[1]]
        self.headings = np.arange(0.0, 2 * math.pi, config.heading_step)

    def _coarse_cell_to_world(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k, occ = self.config.coarse_step, self.mcl.map
        xy = occ.cell_to_world(np.stack([rows * k + k // 2, cols * k + k // 2], -1))
        return xy[..., 0], xy[..., 1]

    def find(self, rays: Rays) -> Relocation:
        """Where the readings (shared/scans.py's rays, in base_link) fit on the map: one answer, or
        none and why."""
        t0 = time.perf_counter()
        return replace(self._find(rays), seconds=time.perf_counter() - t0)

    def _find(self, rays: Rays) -> Relocation:
        c = self.config
        valid = _in_range(rays)
        if len(valid) < 10:
            return Relocation(None, None, None, f"{len(valid)} readings hit anything in range: too few to place")
        use = valid[np.linspace(0, len(valid) - 1, min(c.readings, len(valid))).astype(int)]
        r, h = rays.range[use], rays.heading[use]
        bx, by = rays.x[use] + r * np.cos(h), rays.y[use] + r * np.sin(h)  # the readings' ends in base_link
        s = np.maximum(r - c.free_margin, 0.0)[:, None] * (np.arange(1, c.free_points + 1) / (c.free_points + 1))
        fx = (rays.x[use, None] + s * np.cos(h)[:, None]).ravel()  # points the beams passed: free space
        fy = (rays.y[use, None] + s * np.sin(h)[:, None]).ravel()
        coarse = self._coarse(bx, by, fx, fy)
        poses = self._refine(coarse, bx, by, fx, fy)
        scores = self._score(poses, bx, by, fx, fy)
        return self._decide(poses, scores, rays)

    def _coarse(self, bx, by, fx, fy) -> np.ndarray:
        """(candidates, 3) the best coarse poses: x, y, heading."""
        c, occ = self.config, self.mcl.map
        cell = c.coarse_step * occ.resolution
        H, W = self.coarse.shape
        pad = int(math.ceil(np.hypot(bx, by).max() / cell)) + 1
        # off the map a reading's end is no wall's, and a point its beam passed is a wall (as in `_score`)
        grids = ((np.pad(self.coarse, pad), bx, by, 1.0),
                 (np.pad(self.coarse_occupied, pad, constant_values=1.0), fx, fy, -c.free_weight))
        rows, cols = np.nonzero(self.free)
        best = []  # (score, heading, position) of each heading's best: the best overall are among them
        for i, yaw in enumerate(self.headings):
            cos, sin = math.cos(yaw), math.sin(yaw)
            total = np.zeros((H, W), np.float32)
            for grid, x, y, weight in grids:
                shifts = np.stack([np.rint((sin * x + cos * y) / cell), np.rint((cos * x - sin * y) / cell)], 1)
                # points in the same coarse cell (near the robot, most of the free ones) are one shift
                shifts, count = np.unique(shifts.astype(int), axis=0, return_counts=True)
                for (dr, dc), n in zip(shifts, count):
                    total += (weight * n) * grid[pad + dr: pad + dr + H, pad + dc: pad + dc + W]
            standing = total[rows, cols]
            top = np.argpartition(standing, -c.candidates)[-c.candidates:] if len(standing) > c.candidates \
                else np.arange(len(standing))
            best.append((standing[top], np.full(len(top), i), top))
        score, heading, at = (np.concatenate(a) for a in zip(*best))
        top = np.argsort(-score)[: c.candidates]
        x, y = self._coarse_cell_to_world(rows[at[top]], cols[at[top]])
        return np.column_stack([x, y, self.headings[heading[top]]])

    def _refine(self, poses, bx, by, fx, fy) -> np.ndarray:
        """Each coarse pose moved to the best fine pose round it, grid by grid (`refine`)."""
        for step, n, turn, m in self.config.refine:
            xs, turns = step * np.arange(-n, n + 1), math.radians(turn) * np.arange(-m, m + 1)
            ox, oy, oyaw = (a.ravel() for a in np.meshgrid(xs, xs, turns, indexing="ij"))
            around = poses[:, None, :] + np.stack([ox, oy, oyaw], -1)[None]  # (candidates, offsets, 3)
            s = self._score(around.reshape(-1, 3), bx, by, fx, fy).reshape(around.shape[:2])
            poses = around[np.arange(len(poses)), s.argmax(1)]
        poses[:, 2] = wrap(poses[:, 2])
        return poses

    def _score(self, poses, bx, by, fx, fy) -> np.ndarray:
        """(N,) at each pose (N, 3): the readings' mean fine likelihood, less the points they passed
        that lie in the map's obstacles."""
        n = len(bx)
        like = self._lookup(self.fine, poses, bx, by, 0.0).sum(1)
        walls = self._lookup(self.mcl.map.occupied, poses, fx, fy, 1.0).sum(1)
        return (like - self.config.free_weight * walls) / n

    def _lookup(self, grid: np.ndarray, poses: np.ndarray, x: np.ndarray, y: np.ndarray, outside: float) -> np.ndarray:
        """grid at the points (x, y) of base_link at each pose: (N, points); `outside` off the map.
        (OccupancyMap.world_to_cell's stacking was most of a search's time: the refinement looks up
        millions of points.)"""
        occ = self.mcl.map
        cos, sin = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
        col = np.floor((poses[:, 0:1] + cos * x - sin * y - occ.origin[0]) / occ.resolution).astype(np.int64)
        row = np.floor((poses[:, 1:2] + sin * x + cos * y - occ.origin[1]) / occ.resolution).astype(np.int64)
        h, w = grid.shape
        inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        return np.where(inside, grid.ravel()[np.where(inside, row * w + col, 0)], outside)

    def _decide(self, poses: np.ndarray, scores: np.ndarray, rays: Rays) -> Relocation:
        c = self.config
        picked: list[Candidate] = []
        for i in np.argsort(-scores):
            p = poses[i]
            if any(math.hypot(p[0] - q.pose[0], p[1] - q.pose[1]) < c.distinct_xy
                   and abs(wrap(p[2] - q.pose[2])) < c.distinct_yaw for q in picked):
                continue  # the same answer, found from another coarse pose
            if not self.mcl.map.is_free(p[:2], ROBOT_CLEARANCE):
                continue  # refined into an obstacle's reach: not where a robot stands
            through = self.mcl.see_through(tuple(p), rays)
            if through is not None and through > c.max_see_through:
                continue  # the lasers would see through walls there
            picked.append(Candidate((float(p[0]), float(p[1]), float(p[2])), float(scores[i]), through))
            if len(picked) == c.compared:
                break
        # a pose where some readings go through walls fits less well than its likelihood alone says
        picked.sort(key=lambda q: -q.fit)
        best, runner = (picked + [None, None])[:2]
        if best is None or best.fit < c.min_score:
            return Relocation(None, best, runner, "the readings fit nowhere on the map" +
                              (f" (the best pose {_where(best.pose)}, fit {best.fit:.2f} under {c.min_score:g})"
                               if best else ""))
        if runner is not None and runner.fit >= c.ambiguity * best.fit:
            return Relocation(None, best, runner, f"the readings fit two places alike: {_where(best.pose)} "
                              f"(fit {best.fit:.2f}) and {_where(runner.pose)} ({runner.fit:.2f})")
        return Relocation(best.pose, best, runner, f"found on the whole map at {_where(best.pose)}, fit "
                          f"{best.fit:.2f}" + (f" (the next place {runner.fit:.2f})" if runner else ""))


def _where(pose) -> str:
    x, y, yaw = pose
    return f"({x:.2f}, {y:.2f}, {math.degrees(yaw):.0f} deg)"


class Relocator:
    """When a lost filter searches the whole map, and when it takes an answer.

    It searches once it has been lost `after` seconds (its own search round where it lost the robot
    had that long), and again `after` seconds after each search ends while it stays lost (0: never).
    An answer is taken only when a second search, on a scan at least `confirm_after` seconds later,
    finds the same place (the odometry's motion between the two allowed for): the people round the
    robot have moved by then, and a crowd whose readings happened to fit some wrong place fits it no
    more.

    A verdict comes at the first scan after its search ended, its pose carried on by the odometry's
    motion since the scan searched. With `background` the search runs on a thread of its own (the
    node's: it takes 1.5-2.5 s, in which the filter goes on matching scans and a pose a person gives
    is taken at once); without, it runs within `step` (the evaluations, whose simulated time stands
    still meanwhile), and its verdict is heard at the first scan stamped `SEARCH_S` after the one it
    searched, as the node would hear it, the same on any machine. A search still under way when the
    robot is found, or given a pose, is not heard from (one not yet begun is not run)."""

    def __init__(self, mcl: Mcl, after: float = RELOCATE_AFTER, lost: LostRule = LostRule(), confirm_after: float = 1.0,
                 background: bool = False):
        if not (math.isfinite(after) and after >= 0):
            raise ValueError("--relocate-after must be 0 (never) or a positive number of seconds")
        # below the lost rule's own "found" limit: its scans after the start are no second test otherwise
        config = SearchConfig(max_see_through=0.8 * lost.found_see_through)
        self.search, self.after, self.confirm_after = GlobalSearch(mcl, config), after, confirm_after
        # the search reads only the map and the rays it is given, so it may run beside the filter
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="relocate") if background else None
        self.since: float | None = None  # the stamp it was last found lost, or searched, from
        self.took = 0.0  # s the last search took
        self.running: tuple[Searched, Future] | None = None  # the search under way, and its verdict to come
        self.pending: tuple[tuple[float, float, float], Searched] | None = None
        # ^ a first answer, and the scan it was found on, waiting for the second search
        self.searches = 0
        # how well an answer is known, for the particles round it: better than a person's pose, but
        # along a corridor up to a third of a metre off
        self.start_sigma = (0.15, 0.05)  # m, rad

    def reset(self) -> None:
        """A pose was given (or the driver started again): it has `after` seconds to fit first."""
        if self.running is not None:
            self.running[1].cancel()  # (one under way runs on, unheard)
        self.since, self.pending, self.running = None, None, None

    def close(self) -> None:
        """No search is begun any more; one under way ends (within its 2.5 s) before the process does."""
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)

    def step(self, stamp: float, tracking: bool, rays: Rays, odom) -> Relocation | None:
        """At every scan judged (its readings, and the odometry pose at it): the search's verdict when
        one has come, else None. A verdict has a pose, where the robot is at this scan, only when two
        searches agree."""
        if tracking or not self.after:
            self.reset()
            return None
        if self.running is None:
            if self.since is None or stamp < self.since:  # lost from now (a clock that went back: from now too)
                self.since, self.took = stamp, 0.0
                return None
            # the second search starts on the first scan `confirm_after` after the first's; a new one
            # waits `after` from when the last ended, so that slow searches do not take a core's every moment
            if stamp - self.since < (self.confirm_after if self.pending else self.after + self.took):
                return None
            self.running = (Searched(stamp, tuple(odom)), self._start(rays))
        searched, under_way = self.running
        if not under_way.done() or (self.pool is None and stamp < searched.stamp + SEARCH_S):
            return None
        self.running = None
        try:
            answer = under_way.result()
        except Exception as e:  # a fault of the search: said, and tried again as after no answer
            answer = Relocation(None, None, None, f"the search failed ({type(e).__name__}: {e})")
        self.searches += 1
        # in the loop the search took no simulated time: it is taken to have lasted as in the node
        self.since, self.took = searched.stamp, answer.seconds if self.pool is not None else SEARCH_S
        return self._judge(answer, searched, tuple(odom))

    def _start(self, rays: Rays) -> Future:
        if self.pool is not None:
            return self.pool.submit(self.search.find, rays)
        done = Future()
        try:
            done.set_result(self.search.find(rays))
        except Exception as e:  # heard as from the thread
            done.set_exception(e)
        return done

    def _judge(self, answer: Relocation, searched: Searched, odom) -> Relocation:
        first, self.pending = self.pending, None
        if answer.pose is None:
            return answer
        if first is None:
            self.pending = (answer.pose, searched)
            return replace(answer, pose=None, reason=f"{answer.reason}: checked by a second search, on a scan at "
                                                     f"least {self.confirm_after:g} s later, once the people round "
                                                     "the robot have moved")
        (first_pose, first_scan), c = first, self.search.config
        expected = compose(first_pose, compose(inverse(first_scan.odom), searched.odom))
        apart = searched.stamp - first_scan.stamp
        if math.dist(expected[:2], answer.pose[:2]) < c.distinct_xy / 2 and \
                abs(wrap(expected[2] - answer.pose[2])) < c.distinct_yaw / 2:
            now = compose(answer.pose, compose(inverse(searched.odom), odom))  # moved on since its scan
            return replace(answer, pose=now, reason=f"{answer.reason}, as on a scan {apart:.1f} s before")
        return replace(answer, pose=None, reason=f"two searches {apart:.1f} s apart disagree: first "
                                                 f"{_where(expected)}, then {_where(answer.pose)}")
