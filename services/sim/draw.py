"""Draw a world to a PNG: map, objects by label, place names, people, robot start, optional path.

    python -m services.sim.draw --world campus --out docs/campus.png [--path path.json] [--ppm 20]

--path takes a JSON list of [x, y] points (e.g. a planner's output) drawn as a polyline.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import cv2
import numpy as np

from shared.world import World, load_world

LABEL_BGR = {"person": (60, 60, 230), "dining table": (40, 110, 170), "chair": (30, 80, 120), "bench": (60, 140, 190),
             "potted plant": (60, 160, 40), "car": (150, 50, 150), "couch": (150, 100, 70), "tv": (40, 40, 40)}


def draw_world(world: World, ppm: float = 20.0, people: np.ndarray | None = None, path=None,
               robot_pose=None) -> np.ndarray:
    """BGR image of the world at `ppm` pixels per metre (y up)."""
    m = world.map
    xmin, ymin, xmax, ymax = m.bounds
    W, H = int(round((xmax - xmin) * ppm)), int(round((ymax - ymin) * ppm))
    grid = np.full(m.shape, 255, np.uint8)
    grid[m.unknown] = 180
    grid[m.occupied] = 40
    img = cv2.resize(grid[::-1], (W, H), interpolation=cv2.INTER_NEAREST)
    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    # floor patches tinted under the walls
    for f in world.floors:
        x0, y0, x1, y1 = f.rect
        p0, p1 = _px((x0, y1), m, ppm, H), _px((x1, y0), m, ppm, H)
        roi = img[max(p0[1], 0):p1[1], max(p0[0], 0):p1[0]]
        tint = np.array(f.color[::-1], np.float32) * 0.35 + 255 * 0.65
        roi[roi[..., 0] > 200] = tint.astype(np.uint8)

    def P(xy):
        return _px(xy, m, ppm, H)

    for o in world.objects:
        col = LABEL_BGR.get(o.label, (120, 120, 120))
        poly = np.array([P(p) for p in o.footprint()], np.int32)
        cv2.fillPoly(img, [poly], col, cv2.LINE_AA)
    if path is not None and len(path) > 1:
        cv2.polylines(img, [np.array([P(p) for p in path], np.int32)], False, (200, 40, 200), 2, cv2.LINE_AA)
    if people is not None:
        for x, y, vx, vy, r in people:
            c = P((x, y))
            cv2.circle(img, c, max(2, int(r * ppm)), LABEL_BGR["person"], -1, cv2.LINE_AA)
            cv2.line(img, c, P((x + vx * 0.6, y + vy * 0.6)), (0, 0, 120), 1, cv2.LINE_AA)
    x, y, yaw = robot_pose if robot_pose is not None else world.robot_start
    c = P((x, y))
    cv2.circle(img, c, max(3, int(0.18 * ppm)), (200, 120, 0), -1, cv2.LINE_AA)
    cv2.arrowedLine(img, c, P((x + 0.8 * math.cos(yaw), y + 0.8 * math.sin(yaw))), (200, 120, 0), 2, cv2.LINE_AA, tipLength=0.4)
    scale = max(0.35, ppm / 40)
    for p in world.places:
        c = P(p.xy)
        cv2.drawMarker(img, c, (0, 140, 255), cv2.MARKER_DIAMOND, 10, 2)
        (tw, th), _ = cv2.getTextSize(p.name, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        org = (min(max(c[0] - tw // 2, 2), W - tw - 2), max(c[1] - 8, th + 2))
        _label(img, p.name, org, scale)
    # legend
    y0 = 18
    for label, col in LABEL_BGR.items():
        cv2.rectangle(img, (W - 130, y0 - 9), (W - 120, y0 + 1), col, -1)
        cv2.putText(img, label, (W - 115, y0), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        y0 += 14
    _label(img, f"{world.name}: {xmax - xmin:.0f} x {ymax - ymin:.0f} m, {m.resolution} m/cell", (12, H - 12), 0.45)
    return img


def _label(img, text, org, scale):
    """Black text on a light box, so names stay readable over walls and objects."""
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    x, y = org
    roi = img[max(y - th - 2, 0):y + base, max(x - 2, 0):x + tw + 2]
    roi[:] = (roi * 0.3 + 255 * 0.7).astype(np.uint8)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)


def _px(xy, m, ppm, H):
    return int(round((xy[0] - m.origin[0]) * ppm)), int(round(H - (xy[1] - m.origin[1]) * ppm))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--world", required=True)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--ppm", type=float, default=20.0, help="pixels per metre")
    ap.add_argument("--path", type=Path, help="JSON list of [x, y] points")
    ap.add_argument("--seed", type=int, default=0, help="crowd seed for the people drawn")
    ap.add_argument("--no-people", action="store_true")
    a = ap.parse_args(argv)
    world = load_world(a.world)
    people = None
    if not a.no_people:
        from .simulation import SimConfig, Simulation
        people = Simulation(world, seed=a.seed, config=SimConfig(camera_enabled=False)).people()
    path = json.loads(a.path.read_text()) if a.path else None
    a.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(a.out), draw_world(world, a.ppm, people, path))
    print("wrote", a.out)


if __name__ == "__main__":
    main()
