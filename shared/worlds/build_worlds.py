"""Generate the shipped worlds (campus, lab): map.png/map.yaml, places.json, world.yaml.

    python -m shared.worlds.build_worlds          # rewrites shared/worlds/{campus,lab}/

Deterministic (fixed seed, no timestamps), so the PNGs and YAML are reproducible byte for byte.
Walls are axis-aligned rectangles drawn on a 0.05 m grid; rooms get doorways >= 1.2 m wide.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import yaml

from shared.world import OccupancyMap, LABEL_DEFAULTS, load_world, save_map

HERE = Path(__file__).resolve().parent
RES = 0.05
WALL = 0.2


class Builder:
    def __init__(self, name: str, width: float, height: float, seed: int):
        self.name = name
        self.w, self.h = width, height
        self.occ = np.zeros((round(height / RES), round(width / RES)), bool)
        self.places: list[dict] = []
        self.objects: list[dict] = []
        self.groups: list[dict] = []
        self.floors: list[dict] = []
        self.rng = np.random.default_rng(seed)
        self.counts: dict[str, int] = {}
        self.rect(0, 0, width, 0.3)  # perimeter
        self.rect(0, height - 0.3, width, height)
        self.rect(0, 0, 0.3, height)
        self.rect(width - 0.3, 0, width, height)

    def rect(self, x0, y0, x1, y1):
        """Fill a wall rectangle (metres)."""
        c0, c1 = round(x0 / RES), round(x1 / RES)
        r0, r1 = round(y0 / RES), round(y1 / RES)
        self.occ[r0:r1, c0:c1] = True

    def clear(self, x0, y0, x1, y1):
        self.occ[round(y0 / RES):round(y1 / RES), round(x0 / RES):round(x1 / RES)] = False

    def room(self, x0, y0, x1, y1, doors=()):
        """Four walls (outer box x0..x1, y0..y1) with doorways: (side 'N'|'S'|'E'|'W', from, to)."""
        t = WALL
        self.rect(x0, y0, x1, y0 + t)
        self.rect(x0, y1 - t, x1, y1)
        self.rect(x0, y0, x0 + t, y1)
        self.rect(x1 - t, y0, x1, y1)
        for side, a, b in doors:
            if side == "S":
                self.clear(a, y0, b, y0 + t)
            elif side == "N":
                self.clear(a, y1 - t, b, y1)
            elif side == "W":
                self.clear(x0, a, x0 + t, b)
            elif side == "E":
                self.clear(x1 - t, a, x1, b)

    def place(self, name, x, y, aliases=(), description=""):
        d = {"name": name, "xy": [x, y]}
        if aliases:
            d["aliases"] = list(aliases)
        if description:
            d["description"] = description
        self.places.append(d)

    def obj(self, label, x, y, yaw=0.0, size=None, shape=None, color=None, jitter=True):
        shape0, size0, color0 = LABEL_DEFAULTS.get(label, (shape, size, color or [128, 128, 128]))
        n = self.counts.get(label, 0) + 1
        self.counts[label] = n
        if color is None:  # vary colours a little so objects of one label differ
            color = np.clip(np.array(color0) + (self.rng.integers(-25, 26, 3) if jitter else 0), 0, 255)
        self.objects.append({
            "id": f"{label.replace(' ', '_')}_{n}",
            "label": label,
            "shape": shape or shape0,
            "size": [float(s) for s in (size or size0)],
            "color": [int(c) for c in color],
            "pose": [round(float(x), 3), round(float(y), 3), round(float(yaw), 4)],
        })

    def table_set(self, x, y, yaw=0.0, chairs=4, size=(1.2, 0.8, 0.75)):
        """A dining table with chairs on its long sides, facing it."""
        self.obj("dining table", x, y, yaw, size=list(size))
        c, s = math.cos(yaw), math.sin(yaw)
        off = size[1] / 2 + 0.35
        slots = [(-0.3, off), (0.3, off), (-0.3, -off), (0.3, -off)] if chairs == 4 else [(0, off), (0, -off)]
        for lx, ly in slots[:chairs]:
            cx, cy = x + lx * c - ly * s, y + lx * s + ly * c
            # seats have their back on the local +y side: turn it away from the table
            self.obj("chair", cx, cy, yaw + (0.0 if ly > 0 else math.pi))

    def group(self, name, count, spawn, speed=(0.9, 1.3), react=True, radius=0.25, **goal):
        g = {"name": name, "count": count, "spawn": list(spawn)}
        g.update({k: v for k, v in goal.items()})
        g.update({"speed": list(speed), "radius": radius, "react_to_robot": react})
        self.groups.append(g)

    def floor(self, x0, y0, x1, y1, color):
        self.floors.append({"rect": [x0, y0, x1, y1], "color": list(color)})

    def write(self, robot_start, description, floor_color, wall_color, wall_height=2.5):
        folder = HERE / self.name
        grid = OccupancyMap(self.occ, np.zeros_like(self.occ), RES, (0.0, 0.0, 0.0))
        save_map(grid, folder)
        (folder / "places.json").write_text(json.dumps({"name": self.name, "places": self.places}, indent=1) + "\n")
        spec = {
            "name": self.name,
            "description": description,
            "map": "map.yaml",
            "places": "places.json",
            "wall_height": wall_height,
            "wall_color": list(wall_color),
            "floor_color": list(floor_color),
            "floors": self.floors,
            "robot_start": {"xy": list(robot_start[:2]), "yaw": robot_start[2]},
            "objects": self.objects,
            "pedestrians": self.groups,
        }
        (folder / "world.yaml").write_text(
            "# Generated by shared/worlds/build_worlds.py; edit that script, not this file.\n"
            + yaml.safe_dump(spec, sort_keys=False, default_flow_style=None, width=110))
        load_world(folder)  # validate
        return folder


def build_campus() -> Path:
    b = Builder("campus", 50.0, 36.0, seed=1)
    # Paving, grass and building floors (render only).
    b.floor(0.3, 12.5, 49.7, 23.5, (175, 170, 160))     # plaza
    b.floor(14.5, 1.5, 25.5, 10.5, (95, 150, 70))       # playground grass
    b.floor(6.0, 14.0, 12.5, 21.0, (80, 140, 60))       # garden lawn
    b.floor(38.5, 1.5, 48.5, 11.0, (70, 70, 75))        # parking asphalt
    b.floor(26.2, 24.2, 36.8, 34.3, (170, 120, 80))     # cafe wood floor
    # Buildings with doorways onto the plaza.
    b.room(1.5, 24.0, 13.0, 34.5, doors=[("S", 6.5, 8.3)])
    b.room(15.0, 25.0, 23.0, 34.5, doors=[("S", 18.2, 20.0)])
    b.room(26.0, 24.0, 37.0, 34.5, doors=[("S", 30.0, 32.2), ("E", 25.0, 26.6)])
    b.room(39.5, 25.0, 48.5, 34.5, doors=[("S", 43.0, 44.8)])
    b.room(1.5, 1.5, 13.0, 12.0, doors=[("N", 6.5, 8.3), ("E", 5.0, 6.6)])
    b.room(27.0, 1.5, 36.0, 10.0, doors=[("N", 30.5, 32.3)])
    b.rect(38.5, 11.0, 44.0, 11.2)  # low wall beside the parking lot entrance

    b.place("office building", 7.4, 27.0, aliases=["office"])
    b.place("post office", 19.1, 28.0)
    b.place("cafe", 31.1, 26.0, aliases=["coffee shop", "café"])
    b.place("thrift shop", 43.9, 28.0, aliases=["second-hand shop"])
    b.place("school", 7.4, 9.0)
    b.place("library", 31.4, 7.5)
    b.place("table area", 31.5, 18.5, aliases=["outdoor tables"])
    b.place("playground", 20.0, 6.0)
    b.place("parking lot", 43.5, 8.5, aliases=["car park"])
    b.place("fountain", 20.0, 15.2)
    b.place("garden", 9.2, 15.0)
    b.place("bus stop", 47.0, 16.0)

    # Office: desks and chairs, plants.
    for x in (4.0, 10.0):
        for y in (30.0, 32.5):
            b.obj("dining table", x, y, 0, size=[1.4, 0.7, 0.75])
            b.obj("chair", x, y - 0.65, math.pi)
    b.obj("potted plant", 2.3, 25.0)
    b.obj("potted plant", 12.2, 25.0)
    # Post office: counter, bench, plant, hydrant outside.
    b.obj("dining table", 19.0, 32.5, 0, size=[3.0, 0.7, 1.0])
    b.obj("bench", 16.2, 28.5, math.pi / 2)
    b.obj("potted plant", 22.2, 25.9)
    b.obj("fire hydrant", 23.8, 24.3)
    # Cafe: tables with chairs; the entrance zone (y < 27.5) stays clear.
    for x, y in ((28.5, 29.5), (33.8, 29.5), (28.5, 32.6), (33.8, 32.6)):
        b.table_set(x, y)
    b.obj("potted plant", 26.7, 24.7)
    b.obj("potted plant", 36.3, 33.8)
    # Thrift shop: couch, tv, suitcases, bicycle for sale.
    b.obj("couch", 42.0, 32.8)
    b.obj("tv", 46.5, 33.5)
    b.obj("suitcase", 40.6, 29.5)
    b.obj("suitcase", 41.3, 29.5)
    b.obj("bicycle", 46.8, 29.0, math.pi / 2)
    # School: classroom tables.
    for x in (4.0, 7.4, 10.8):
        b.table_set(x, 4.5, chairs=2, size=(1.4, 0.7, 0.75))
    # Library: reading tables and plants.
    b.table_set(29.3, 4.0, chairs=2)
    b.table_set(33.5, 4.0, chairs=2)
    b.obj("potted plant", 27.8, 9.0)
    # Outdoor table area in front of the cafe.
    for x, y in ((28.5, 17.0), (28.5, 20.3), (34.5, 17.0), (34.5, 20.3)):
        b.table_set(x, y)
    # Fountain ringed by plants and benches, garden with plants and a bench.
    for k in range(4):
        a = k * math.pi / 2 + math.pi / 4
        b.obj("potted plant", 20.0 + 1.6 * math.cos(a), 18.0 + 1.6 * math.sin(a), size=[0.35, 1.1])
    b.obj("bench", 20.0, 20.6)
    for x, y in ((7.5, 16.0), (11.0, 17.5), (8.0, 19.5), (10.5, 14.6)):
        b.obj("potted plant", x, y)
    b.obj("bench", 9.2, 18.0)
    # Playground benches along its edge.
    b.obj("bench", 16.0, 9.2)
    b.obj("bench", 24.0, 9.2)
    b.obj("bench", 20.0, 2.4, math.pi)
    # Parking lot: a row of cars (nose north) and one in the second row.
    for x in (39.8, 42.3, 44.8, 47.3):
        b.obj("car", x, 3.6, math.pi / 2)
    b.obj("car", 42.3, 10.0 - 1.2, math.pi / 2)
    # Bus stop: bench and a sign.
    b.obj("bench", 48.9, 16.0, -math.pi / 2)
    b.obj("stop sign", 48.9, 18.0, shape="cylinder", size=[0.08, 2.2], color=[200, 20, 20], jitter=False)

    # People: in and around the cafe (a route through its door), on the plaza, kids on the playground.
    b.group("cafe_visitors", 5, (30.0, 21.5, 32.0, 23.0), route=[[31.1, 22.5], [31.1, 25.8], [28.0, 27.0],
            [31.1, 25.8], [31.0, 22.5], [31.5, 18.6], [31.0, 22.5], [31.1, 25.8], [35.0, 26.8], [31.1, 25.8]])
    b.group("cafe_inside", 3, (27.0, 24.8, 36.0, 27.2), goal_region=[27.0, 24.8, 36.0, 27.6], speed=(0.6, 1.0))
    b.group("table_area", 2, (30.0, 15.5, 33.0, 21.5), goal_region=[30.2, 15.5, 32.8, 21.8], speed=(0.5, 0.9))
    b.group("plaza", 8, (1.0, 13.0, 49.0, 23.0), goal_region=[1.0, 13.0, 49.0, 23.0])
    b.group("playground_kids", 3, (15.5, 3.5, 24.5, 8.5), goal_region=[15.5, 3.5, 24.5, 8.5],
            speed=(0.6, 1.4), react=False, radius=0.2)
    return b.write((24.0, 13.8, 0.0), "Campus with office, post office, cafe, thrift shop, school, library, "
                   "outdoor table area, playground, parking lot, fountain, garden and bus stop.",
                   floor_color=(150, 150, 145), wall_color=(205, 195, 180))


def build_lab() -> Path:
    b = Builder("lab", 40.0, 24.0, seed=2)
    b.floor(0.3, 0.3, 10.0, 23.7, (185, 180, 170))   # hall tiles
    b.floor(10.0, 10.5, 39.7, 13.5, (160, 160, 165))  # corridor
    b.floor(10.2, 13.7, 21.8, 23.7, (150, 115, 80))   # restaurant wood
    # Partition: hall | rooms north and south of the corridor (y 10.5..13.5).
    b.rect(10.0, 13.5, 10.2, 23.7)
    b.clear(10.0, 18.0, 10.2, 19.6)  # restaurant door from the hall
    b.rect(10.0, 0.3, 10.2, 10.5)
    b.clear(10.0, 5.0, 10.2, 6.4)    # workstation door from the hall
    b.rect(10.0, 13.5, 39.7, 13.7)
    b.rect(10.0, 10.3, 39.7, 10.5)
    for x in (22.0, 30.0, 35.0):      # north rooms: restaurant | laboratory | meeting | kitchen
        b.rect(x, 13.5, x + 0.2, 23.7)
    for x in (22.0, 26.0, 30.0, 34.0):  # south rooms: workstation | printer | toilet | lift | stairs
        b.rect(x, 0.3, x + 0.2, 10.5)
    for a, c in ((15.0, 16.6), (25.0, 26.6), (32.0, 33.4), (36.6, 38.0)):
        b.clear(a, 13.5, c, 13.7)
    for a, c in ((15.0, 16.6), (23.4, 24.8), (27.4, 28.8), (31.0, 33.2), (36.0, 37.6)):
        b.clear(a, 10.3, c, 10.5)

    b.place("hall", 6.0, 12.0, aliases=["lobby", "entrance hall"])
    b.place("information desk", 5.0, 6.6, aliases=["reception", "front desk"])
    b.place("rest region", 5.0, 17.5, aliases=["rest area", "lounge"])
    b.place("restaurant", 15.8, 15.2, aliases=["canteen", "dining hall"])
    b.place("laboratory", 25.8, 16.0, aliases=["lab"])
    b.place("meeting room", 32.7, 15.0, aliases=["conference room"])
    b.place("kitchen", 37.3, 15.2, aliases=["pantry"])
    b.place("workstation", 15.8, 8.6, aliases=["office desks", "open office"])
    b.place("printer room", 24.1, 8.0, aliases=["copy room"])
    b.place("toilet", 28.1, 8.2, aliases=["restroom", "bathroom", "washroom"])
    b.place("lift", 32.1, 8.0, aliases=["elevator"])
    b.place("stairs", 36.8, 8.0, aliases=["staircase", "stairwell"])
    b.place("corridor", 25.0, 12.0, aliases=["hallway"])

    # Hall: information desk, rest region with couches, tv and plants.
    b.obj("dining table", 5.0, 5.0, 0, size=[2.4, 0.8, 1.0], color=[120, 80, 50])
    b.obj("chair", 5.0, 4.2, math.pi)
    b.obj("couch", 2.2, 19.5, math.pi / 2)
    b.obj("couch", 5.0, 22.6, 0)
    b.obj("dining table", 4.6, 19.5, 0, size=[1.0, 0.6, 0.45])
    b.obj("tv", 8.9, 19.5, -math.pi / 2)
    b.obj("potted plant", 1.0, 23.0)
    b.obj("potted plant", 9.3, 23.0)
    b.obj("potted plant", 1.0, 1.0)
    b.obj("potted plant", 9.3, 9.8)
    # Restaurant: dining tables with chairs.
    for x in (12.5, 16.0, 19.5):
        for y in (18.0, 21.5):
            b.table_set(x, y)
    # Laboratory: lab benches along the walls, chairs.
    b.obj("dining table", 26.0, 22.8, 0, size=[6.0, 0.8, 0.9], color=[210, 210, 215])
    b.obj("dining table", 23.0, 18.5, math.pi / 2, size=[4.0, 0.8, 0.9], color=[210, 210, 215])
    b.obj("chair", 25.0, 21.9, math.pi)
    b.obj("chair", 27.5, 21.9, math.pi)
    b.obj("tv", 29.4, 19.0, -math.pi / 2)
    # Meeting room: one long table, chairs, tv on the far wall.
    b.table_set(32.6, 19.0, math.pi / 2, size=(2.6, 1.1, 0.75))
    b.obj("tv", 32.6, 23.3, 0)
    # Kitchen: fridge, sink, small table.
    b.obj("refrigerator", 39.2, 22.8)
    b.obj("sink", 37.5, 23.3)
    b.table_set(37.3, 19.0, chairs=2, size=(1.0, 0.7, 0.75))
    # Workstation: rows of desks with chairs.
    for x in (12.5, 16.0, 19.5):
        for y in (2.0, 5.0):
            b.obj("dining table", x, y, 0, size=[1.6, 0.8, 0.75], color=[200, 190, 170])
            b.obj("chair", x, y + 0.75, 0.0)
    b.obj("potted plant", 21.4, 9.7)
    # Printer room: a table, toilet room: toilets and sinks, lift lobby plant.
    b.obj("dining table", 24.1, 2.0, 0, size=[1.6, 0.7, 0.9], color=[180, 180, 180])
    b.obj("toilet", 27.2, 1.0, math.pi)
    b.obj("toilet", 28.8, 1.0, math.pi)
    b.obj("sink", 29.4, 5.0, -math.pi / 2)
    b.obj("potted plant", 33.4, 1.0)

    b.group("hall", 5, (1.0, 8.0, 9.5, 16.0), goal_region=[1.0, 7.0, 9.5, 17.5])
    b.group("corridor", 4, (11.0, 11.0, 39.0, 13.0), route=[[11.0, 12.0], [39.0, 12.0]])
    b.group("restaurant", 3, (11.0, 14.2, 21.5, 16.5), goal_region=[11.0, 14.2, 21.5, 16.5], speed=(0.5, 1.0))
    b.group("workstation", 2, (11.0, 6.2, 21.5, 9.8), goal_region=[11.0, 6.4, 21.5, 9.8], speed=(0.5, 1.0))
    return b.write((7.0, 12.0, 0.0), "Office floor: hall with information desk and rest region, a corridor "
                   "with restaurant, laboratory, meeting room, kitchen, workstation, printer room, toilet, "
                   "lift and stairs.", floor_color=(170, 168, 160), wall_color=(225, 222, 215), wall_height=2.6)


def main():
    for f in (build_campus, build_lab):
        print("wrote", f())


if __name__ == "__main__":
    main()
