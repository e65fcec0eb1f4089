"""2-D static geometry shared by the laser, collision checks and the crowd model.

Walls become exact axis-aligned segments along the edges between blocked and free cells (merged into
runs, so a straight wall is one segment per side); box objects become their four edges and cylinder
objects stay circles, so the laser sees objects at their true shape rather than at grid resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.world import OccupancyMap, StaticObject, distance_field, rasterize_objects

WALL = -1  # owner id of wall segments


def _runs(mask: np.ndarray):
    """Runs of True along axis 1 of a 2-D bool array: (row, start, end) with end exclusive."""
    padded = np.zeros((mask.shape[0], mask.shape[1] + 2), np.int8)
    padded[:, 1:-1] = mask
    d = np.diff(padded, axis=1)
    r0, c0 = np.nonzero(d == 1)
    r1, c1 = np.nonzero(d == -1)  # row-major order pairs each start with its end
    return r0, c0, c1


def wall_segments(blocked: np.ndarray, resolution: float, origin) -> np.ndarray:
    """(S, 4) [x0, y0, x1, y1] segments on the boundary of blocked cells (the map edge counts as a wall)."""
    b = np.pad(blocked, 1, constant_values=True)
    ox, oy = origin[0], origin[1]
    # Horizontal edges: between padded rows k and k+1 -> y = oy + k * res, over original columns.
    h = (b[1:, 1:-1] != b[:-1, 1:-1])
    k, c0, c1 = _runs(h)
    horiz = np.stack([ox + c0 * resolution, oy + k * resolution, ox + c1 * resolution, oy + k * resolution], 1)
    # Vertical edges: between padded cols k and k+1 -> x = ox + k * res.
    v = (b[1:-1, 1:] != b[1:-1, :-1]).T
    k, r0, r1 = _runs(v)
    vert = np.stack([ox + k * resolution, oy + r0 * resolution, ox + k * resolution, oy + r1 * resolution], 1)
    return np.concatenate([horiz, vert]).astype(np.float64)


def point_segment_distance(p: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distances (N, S) from points (N, 2) to segments (S, 4)."""
    a = segs[None, :, 0:2]
    ab = segs[None, :, 2:4] - segs[None, :, 0:2]
    ap = p[:, None, :] - a
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.linalg.norm(p[:, None, :] - closest, axis=-1)


@dataclass
class StaticGeometry:
    """Everything that does not move: wall segments, object edges and circles, and their owners."""

    segments: np.ndarray  # (S, 4)
    segment_owner: np.ndarray  # (S,) int: WALL or object index
    circles: np.ndarray  # (C, 3) x, y, radius
    circle_owner: np.ndarray  # (C,)
    objects: list[StaticObject]
    grid: OccupancyMap  # walls + rasterised objects: for sampling free positions
    clearance_field: np.ndarray  # metres to the nearest static obstacle, per cell

    @classmethod
    def build(cls, walls: OccupancyMap, objects: list[StaticObject]) -> "StaticGeometry":
        segs = [wall_segments(walls.blocked, walls.resolution, walls.origin)]
        owners = [np.full(len(segs[0]), WALL)]
        circles, circle_owner = [], []
        for i, o in enumerate(objects):
            if o.shape == "cylinder":
                circles.append((o.pose[0], o.pose[1], o.size[0]))
                circle_owner.append(i)
            else:
                poly = o.footprint()
                segs.append(np.concatenate([poly, np.roll(poly, -1, axis=0)], axis=1))
                owners.append(np.full(4, i))
        blocked = walls.blocked | rasterize_objects(walls, objects)
        grid = OccupancyMap(blocked, np.zeros_like(blocked), walls.resolution, walls.origin)
        return cls(
            segments=np.concatenate(segs),
            segment_owner=np.concatenate(owners).astype(np.int64),
            circles=np.asarray(circles, np.float64).reshape(-1, 3),
            circle_owner=np.asarray(circle_owner, np.int64),
            objects=list(objects),
            grid=grid,
            clearance_field=distance_field(blocked, walls.resolution),
        )

    def owner_label(self, owner: int) -> tuple[str, str]:
        """(label, id) of a static owner: ("wall", "wall") or an object's COCO label and id."""
        if owner == WALL:
            return "wall", "wall"
        o = self.objects[owner]
        return o.label, o.id

    def clearance(self, xy: np.ndarray, exact: bool = True) -> np.ndarray:
        """Metres from points (N, 2) to the nearest static obstacle; <= 0 outside the map or inside.
        exact=False reads the distance field only (about 3 cm accurate): enough for sampling goals."""
        xy = np.atleast_2d(np.asarray(xy, np.float64))
        rc = self.grid.world_to_cell(xy)
        h, w = self.grid.shape
        inside = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
        rc = np.clip(rc, 0, [h - 1, w - 1])
        coarse = np.where(inside, self.clearance_field[rc[:, 0], rc[:, 1]], 0.0)
        if not exact:
            return coarse
        # Refine near obstacles with the exact primitives (the grid is only 5 cm accurate).
        exact = self.exact_distance(xy)
        return np.where(coarse > 0, exact, np.minimum(coarse, 0.0))

    def exact_distance(self, xy: np.ndarray) -> np.ndarray:
        """Exact distance (N,) from points to the nearest segment or circle."""
        return self.nearest(xy)[0]

    def blocked_at(self, xy: np.ndarray) -> np.ndarray:
        """True where points lie outside the map or on a blocked (wall or object) cell."""
        xy = np.atleast_2d(np.asarray(xy, np.float64))
        rc = self.grid.world_to_cell(xy)
        h, w = self.grid.shape
        inside = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
        rc = np.clip(rc, 0, [h - 1, w - 1])
        return ~inside | self.grid.occupied[rc[:, 0], rc[:, 1]]

    def nearest(self, xy: np.ndarray, seg_idx=None, circle_idx=None):
        """(distance (N,), owner (N,)) of the nearest static primitive to each point, optionally
        among a subset of segments / circles (indices); inf and WALL when the subset is empty."""
        xy = np.atleast_2d(np.asarray(xy, np.float64))
        segs = self.segments if seg_idx is None else self.segments[seg_idx]
        sown = self.segment_owner if seg_idx is None else self.segment_owner[seg_idx]
        circ = self.circles if circle_idx is None else self.circles[circle_idx]
        cown = self.circle_owner if circle_idx is None else self.circle_owner[circle_idx]
        d, own = np.full(len(xy), np.inf), np.full(len(xy), WALL)
        if len(segs):
            ds = point_segment_distance(xy, segs)
            d, own = ds.min(1), sown[ds.argmin(1)]
        if len(circ):
            dc = np.linalg.norm(xy[:, None, :] - circ[None, :, :2], axis=-1) - circ[None, :, 2]
            closer = dc.min(1) < d
            own = np.where(closer, cown[dc.argmin(1)], own)
            d = np.minimum(d, dc.min(1))
        return d, own

    def near(self, xy, radius: float):
        """Indices of segments and circles within `radius` of a point (culling for the laser)."""
        p = np.asarray(xy, np.float64)[None, :2]
        s = np.nonzero(point_segment_distance(p, self.segments)[0] < radius)[0]
        if len(self.circles):
            c = np.nonzero(np.linalg.norm(self.circles[:, :2] - p, axis=1) - self.circles[:, 2] < radius)[0]
        else:
            c = np.zeros(0, np.int64)
        return s, c
