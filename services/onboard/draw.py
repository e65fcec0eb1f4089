"""Draw the planner's picture (the paper's "planning without and with constraints" figure).

    python -m services.onboard.draw --world campus --out docs/planning_with.png
    python -m services.onboard.draw --world campus --without --out docs/planning_without.png

A group of people stands near the direct route across the plaza. With the constraint "person"
(radius a) their discs are lethal in the costmap and both plans go around; without it the plans
run straight past them. The costmap here is the onboard one (same layers, same config) on a window
wide enough to show the whole local plan; the look-ahead is stretched to match.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from services.onboard import core
from services.onboard.costmap import INSCRIBED, LETHAL, CostmapConfig
from services.onboard.planning import GlobalPlannerConfig
from shared import messages as m
from shared.world import load_world

# The scene: start, goal, and the group of people (x, y) near the direct route, per world.
SCENES = {
    "campus": dict(start=(27.0, 13.8, 0.0), goal=(40.0, 14.2), people=[(32.4, 14.3), (33.0, 13.7), (32.5, 13.2)],
                   crop=(25.0, 9.5, 42.0, 18.5)),
    "lab": dict(start=(9.0, 12.0, 0.0), goal=(24.0, 12.0), people=[(16.0, 12.3), (16.6, 11.8)],
                crop=(7.0, 9.0, 26.0, 15.0)),
}


def plan_scene(world_name: str, with_constraints: bool, radius: float = 0.8):
    world = load_world(world_name)
    sc = SCENES[world_name]
    # RRT* for the picture: its plan does not depend on which way the first RRTConnect tree grew
    cfg = core.NavConfig(costmap=CostmapConfig(size_m=16.0), lookahead=7.5,
                         planner=GlobalPlannerConfig(planner="rrtstar", time_limit=1.0))
    st = core.make_state(world.static_occupancy, cfg)
    person = m.Constraint(id=0, phrase="keep away from people", object="people", label="person", radius=radius)
    task = m.Task(task_id="draw", revision=1, goal_place="", goal_xy=list(sc["goal"]),
                  constraints=[person] if with_constraints else [], stamp=0.0)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task))
    if with_constraints:
        objs = [m.GroundedObject(constraint_id=0, label="person", x=x, y=y, radius=radius, confidence=1.0, track_id=i)
                for i, (x, y) in enumerate(sc["people"])]
        st, _ = core.step(st, core.Inputs(now=0.0, constraints=m.GroundedObjects(task_id="draw", frame_stamp=0.0,
                                                                                      objects=objs)))
    x, y, yaw = sc["start"]
    scan = m.LaserScan(angle_min=-np.pi / 2, angle_increment=np.pi / 511, range_max=6.0,
                       ranges=np.full(512, 6.0, np.float32), stamp=0.0)  # an empty scan: map and constraints only
    st, _ = core.step(st, core.Inputs(now=0.0, scan=scan, odom=m.Odometry(x=x, y=y, yaw=yaw, stamp=0.0)))
    st, out = core.step(st, core.Inputs(now=0.0, tick=True))
    return world, sc, out


def render(world, sc, out, title: str, ppm: int = 40) -> np.ndarray:
    x0, y0, x1, y1 = sc["crop"]
    omap = world.static_occupancy
    w, h = int((x1 - x0) * ppm), int((y1 - y0) * ppm)
    img = np.full((h, w, 3), 255, np.uint8)

    def px(xy) -> np.ndarray:
        xy = np.asarray(xy, np.float64)
        return np.stack([(xy[..., 0] - x0) * ppm, (y1 - xy[..., 1]) * ppm], axis=-1).round().astype(np.int32)

    # every output pixel's map cell and costmap cell (vectorised lookups)
    us, vs = np.meshgrid(np.arange(w), np.arange(h))
    wx, wy = x0 + (us + 0.5) / ppm, y1 - (vs + 0.5) / ppm
    rc = omap.world_to_cell(np.stack([wx, wy], axis=-1))
    inside = (rc[..., 0] >= 0) & (rc[..., 0] < omap.shape[0]) & (rc[..., 1] >= 0) & (rc[..., 1] < omap.shape[1])
    blocked = np.ones((h, w), bool)
    blocked[inside] = omap.blocked[rc[inside][:, 0], rc[inside][:, 1]]
    grid = out.costmap
    crc = grid.world_to_cell(np.stack([wx, wy], axis=-1))
    cin = grid.contains(crc)
    cost = np.zeros((h, w), np.uint8)
    cost[cin] = grid.data[crc[cin][:, 0], crc[cin][:, 1]]
    # inflation: light to dark violet; inscribed: dark; lethal constraint cells: red; static: black
    soft = (cost > 0) & (cost < INSCRIBED)
    t = cost[soft].astype(np.float64)[:, None] / 252.0
    img[soft] = (255 - t * np.array([60, 150, 90])).astype(np.uint8)  # BGR
    img[cost == INSCRIBED] = (150, 80, 120)
    img[(cost == LETHAL) & ~blocked] = (70, 70, 220)
    img[blocked] = (40, 40, 40)
    # the local window's outline
    g0 = px(grid.origin)
    g1 = px((grid.origin[0] + grid.shape[1] * grid.resolution, grid.origin[1] + grid.shape[0] * grid.resolution))
    cv2.rectangle(img, tuple(int(v) for v in g0), tuple(int(v) for v in g1), (160, 160, 160), 1)
    if out.global_path is not None:
        cv2.polylines(img, [px(out.global_path.poses[:, :2])], False, (60, 160, 30), 3, cv2.LINE_AA)
    if out.local_path is not None:
        cv2.polylines(img, [px(out.local_path.poses[:, :2])], False, (0, 140, 255), 2, cv2.LINE_AA)
    for p in sc["people"]:
        cv2.circle(img, tuple(int(v) for v in px(p)), int(0.25 * ppm), (0, 0, 200), -1, cv2.LINE_AA)
    s, g = sc["start"], sc["goal"]
    cv2.circle(img, tuple(int(v) for v in px(s[:2])), int(0.18 * ppm), (200, 100, 0), -1, cv2.LINE_AA)
    cv2.drawMarker(img, tuple(int(v) for v in px(g)), (0, 120, 0), cv2.MARKER_STAR, int(0.6 * ppm), 2)
    legend = [(title, (0, 0, 0)), ("global RRT plan", (60, 160, 30)), ("local A* plan", (0, 140, 255)),
              ("constraint disc (lethal)", (70, 70, 220)), ("inflation", (195, 105, 165)), ("person", (0, 0, 200))]
    band = np.full((30, w, 3), 255, np.uint8)  # the legend goes under the map, not over it
    cv2.putText(band, legend[0][0], (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    keys_band = np.full((24, w, 3), 255, np.uint8)
    x = 8
    for text, colour in legend[1:]:
        cv2.rectangle(keys_band, (x, 6), (x + 12, 18), colour, -1)
        cv2.putText(keys_band, text, (x + 16, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        x += 24 + cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)[0][0]
    return np.vstack([band, img, keys_band])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--world", default="campus", choices=sorted(SCENES))
    p.add_argument("--out", required=True)
    p.add_argument("--without", action="store_true", help="no constraint: plan as if the people were not a constraint")
    p.add_argument("--radius", type=float, default=0.8, help="the constraint's a (m)")
    p.add_argument("--ppm", type=int, default=40, help="pixels per metre")
    args = p.parse_args(argv)
    world, sc, out = plan_scene(args.world, not args.without, args.radius)
    title = ("without constraints" if args.without else f'with the constraint "person" (a = {args.radius} m)')
    cv2.imwrite(args.out, render(world, sc, out, f"{args.world}: {title}", args.ppm))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
