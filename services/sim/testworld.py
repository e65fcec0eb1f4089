"""A tiny, fully known world for tests and examples: a 10 x 8 m room with one inner wall.

Geometry (metres): outer walls 0.2 m thick, so free space is x in [0.2, 9.8], y in [0.2, 7.8];
an inner wall occupies x in [6.0, 6.4], y in [0.2, 5.0]. Objects and people are whatever the caller
passes (world.yaml entries).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

from shared.world import OccupancyMap, load_world, save_map

RES = 0.05
SIZE = (10.0, 8.0)
INNER_WALL = (6.0, 0.2, 6.4, 5.0)  # xmin, ymin, xmax, ymax


def write_test_world(folder, objects=(), pedestrians=(), places=None, robot_start=(2.0, 4.0, 0.0),
                     extra: dict | None = None) -> Path:
    folder = Path(folder)
    w, h = round(SIZE[0] / RES), round(SIZE[1] / RES)
    occ = np.zeros((h, w), bool)
    t = round(0.2 / RES)
    occ[:t], occ[-t:], occ[:, :t], occ[:, -t:] = True, True, True, True
    x0, y0, x1, y1 = (round(v / RES) for v in INNER_WALL)
    occ[y0:y1, x0:x1] = True
    save_map(OccupancyMap(occ, np.zeros_like(occ), RES, (0.0, 0.0, 0.0)), folder)
    places = places if places is not None else [{"name": "left", "xy": [1.0, 1.0]}, {"name": "right", "xy": [8.0, 2.0]}]
    (folder / "places.json").write_text(json.dumps({"name": "test", "places": places}))
    spec = {"name": "test", "map": "map.yaml", "places": "places.json",
            "robot_start": {"xy": list(robot_start[:2]), "yaw": robot_start[2]},
            "objects": list(objects), "pedestrians": list(pedestrians)}
    spec.update(extra or {})
    (folder / "world.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
    return folder


def test_world(folder, **kw):
    """Write and load the test world."""
    return load_world(write_test_world(folder, **kw))


test_world.__test__ = False  # not a pytest test
