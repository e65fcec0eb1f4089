"""World files: occupancy map, named places, static objects, pedestrian groups, robot start.

A world is a folder (see services/sim/README.md for the full format):

    world.yaml     name, references to the map and places, objects, pedestrians, robot_start
    map.yaml       ROS map_server convention (image, resolution, origin, thresholds, negate)
    map.png        the occupancy image it names (walls only; objects are listed in world.yaml)
    places.json    {"name": ..., "places": [{"name": ..., "xy": [x, y], "aliases": [...]}]}

Only numpy, cv2 and yaml are imported so that every service (the NLP service needs the places, the
onboard planner the occupancy grid) can use this module without the simulator's dependencies.

Grid convention: ``occupied[row, col]`` with row 0 at the *lowest* y (the image is flipped on load,
ROS images have their first row at the top); cell (row, col) has its centre at
``origin + ((col + 0.5) * res, (row + 0.5) * res)``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np
import yaml

from shared.coco import ID_OF

WORLDS_DIR = Path(__file__).resolve().parent / "worlds"

# Radius used to check that places are reachable free space (the Turtlebot 2 footprint).
ROBOT_RADIUS = 0.18


class WorldError(ValueError):
    """A world file is missing or wrong; the message names the file and the problem."""

    def __init__(self, path, problem: str):
        self.path = Path(path) if path is not None else None
        self.problem = problem
        super().__init__(f"{path}: {problem}" if path is not None else problem)


# ------------------------------------------------------------------------------------------------
# Occupancy map
# ------------------------------------------------------------------------------------------------


@dataclass
class OccupancyMap:
    """A ROS-style occupancy grid as numpy arrays (row 0 = lowest y)."""

    occupied: np.ndarray  # bool (H, W)
    unknown: np.ndarray  # bool (H, W)
    resolution: float
    origin: tuple[float, float, float]
    source: Path | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) in metres."""
        h, w = self.occupied.shape
        return w * self.resolution, h * self.resolution

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) in metres."""
        w, h = self.size_m
        return self.origin[0], self.origin[1], self.origin[0] + w, self.origin[1] + h

    @property
    def blocked(self) -> np.ndarray:
        """Cells a robot may not enter: occupied or unknown."""
        return self.occupied | self.unknown

    def world_to_cell(self, xy) -> np.ndarray:
        """(..., 2) metres -> (..., 2) int [row, col] (may lie outside the grid)."""
        xy = np.asarray(xy, dtype=np.float64)
        col = np.floor((xy[..., 0] - self.origin[0]) / self.resolution).astype(np.int64)
        row = np.floor((xy[..., 1] - self.origin[1]) / self.resolution).astype(np.int64)
        return np.stack([row, col], axis=-1)

    def cell_to_world(self, rc) -> np.ndarray:
        """(..., 2) [row, col] -> (..., 2) metres at cell centres."""
        rc = np.asarray(rc, dtype=np.float64)
        x = self.origin[0] + (rc[..., 1] + 0.5) * self.resolution
        y = self.origin[1] + (rc[..., 0] + 0.5) * self.resolution
        return np.stack([x, y], axis=-1)

    def in_bounds(self, xy) -> np.ndarray:
        rc = self.world_to_cell(xy)
        h, w = self.shape
        return (rc[..., 0] >= 0) & (rc[..., 0] < h) & (rc[..., 1] >= 0) & (rc[..., 1] < w)

    def is_free(self, xy, clearance: float = 0.0, grid: np.ndarray | None = None) -> np.ndarray:
        """True where xy is inside the map, not blocked, and at least `clearance` from obstacles."""
        rc = self.world_to_cell(xy)
        ok = self.in_bounds(xy)
        h, w = self.shape
        r = np.clip(rc[..., 0], 0, h - 1)
        c = np.clip(rc[..., 1], 0, w - 1)
        blocked = self.blocked if grid is None else grid
        dist = self.distance_field() if grid is None else distance_field(grid, self.resolution)
        return ok & ~blocked[r, c] & (dist[r, c] >= clearance)  # a blocked cell is 0 from itself

    def line_of_sight(self, a, b, skip_end: float = 0.0) -> bool:
        """No blocked cell on the segment a -> b, nor any part of it off the map, leaving out its
        last `skip_end` metres (a target's own footprint)."""
        a, b = np.asarray(a, np.float64)[:2], np.asarray(b, np.float64)[:2]
        length = float(np.hypot(*(b - a)))
        if length <= skip_end:
            return True
        s = np.linspace(0.0, length - skip_end, int((length - skip_end) / (self.resolution / 2)) + 2)
        return bool(self.is_free(a + (b - a) / length * s[:, None]).all())

    def distance_field(self) -> np.ndarray:
        """Metres from each cell centre to the nearest blocked cell's edge (0 on blocked cells)."""
        if not hasattr(self, "_dist"):
            self._dist = distance_field(self.blocked, self.resolution)
        return self._dist

    def to_image(self) -> np.ndarray:
        """ROS trinary image (0 occupied, 254 free, 205 unknown), first row = highest y."""
        img = np.full(self.shape, 254, np.uint8)
        img[self.unknown] = 205
        img[self.occupied] = 0
        return np.ascontiguousarray(img[::-1])

    def with_cells(self, occupied: np.ndarray) -> "OccupancyMap":
        return OccupancyMap(occupied, self.unknown.copy(), self.resolution, self.origin, self.source)


def distance_field(blocked: np.ndarray, resolution: float) -> np.ndarray:
    """Euclidean distance (m) from free cell centres to the nearest blocked cell's edge."""
    free = (~blocked).astype(np.uint8)
    # Pad with a blocked border so the map edge counts as an obstacle.
    free = cv2.copyMakeBorder(free, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    d = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    # distanceTransform measures centre to centre; the obstacle's edge is half a cell closer.
    return np.maximum(d - 0.5, 0.0).astype(np.float32) * resolution


def load_map(yaml_path) -> OccupancyMap:
    """Load a ROS map_server map.yaml and its image."""
    yaml_path = Path(yaml_path)
    if not yaml_path.is_file():
        raise WorldError(yaml_path, "map yaml not found")
    try:
        meta = yaml.safe_load(yaml_path.read_text())
    except yaml.YAMLError as e:
        raise WorldError(yaml_path, f"not valid YAML: {e}") from None
    if not isinstance(meta, dict):
        raise WorldError(yaml_path, "expected a mapping with image, resolution, origin, ...")
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise WorldError(yaml_path, f"missing key {key!r}")
    res = float(meta["resolution"])
    if not res > 0:
        raise WorldError(yaml_path, f"resolution must be > 0, got {res}")
    origin = meta["origin"]
    if not (isinstance(origin, (list, tuple)) and len(origin) == 3):
        raise WorldError(yaml_path, f"origin must be [x, y, yaw], got {origin!r}")
    origin = tuple(float(v) for v in origin)
    if abs(origin[2]) > 1e-9:
        raise WorldError(yaml_path, "origin yaw other than 0 is not supported")
    occ_t = float(meta.get("occupied_thresh", 0.65))
    free_t = float(meta.get("free_thresh", 0.196))
    if not 0.0 <= free_t < occ_t <= 1.0:
        raise WorldError(yaml_path, f"need 0 <= free_thresh < occupied_thresh <= 1, got {free_t}, {occ_t}")
    image_path = (yaml_path.parent / meta["image"]).resolve()
    if not image_path.is_file():
        raise WorldError(yaml_path, f"map image {meta['image']!r} not found ({image_path})")
    img = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise WorldError(image_path, "cannot decode map image")
    if img.ndim == 3:  # map_server averages colour channels (alpha ignored)
        img = img[..., :3].mean(axis=2)
    img = img.astype(np.float64)
    scale = 65535.0 if img.max() > 255 else 255.0
    p = img / scale if int(meta.get("negate", 0)) else (scale - img) / scale
    p = p[::-1]  # first image row is the top of the map (highest y)
    occupied = p > occ_t
    unknown = ~occupied & ~(p < free_t)
    return OccupancyMap(np.ascontiguousarray(occupied), np.ascontiguousarray(unknown), res, origin, yaml_path)


def save_map(grid: OccupancyMap, folder, image_name: str = "map.png") -> Path:
    """Write map.yaml + image in the ROS convention (trinary, negate 0)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / image_name), grid.to_image())
    meta = {
        "image": image_name,
        "resolution": grid.resolution,
        "origin": [float(v) for v in grid.origin],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
        "mode": "trinary",
    }
    path = folder / "map.yaml"
    path.write_text(yaml.safe_dump(meta, sort_keys=False))
    return path


# ------------------------------------------------------------------------------------------------
# Semantic map
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Place:
    name: str
    xy: tuple[float, float]
    aliases: tuple[str, ...] = ()
    description: str = ""


@dataclass
class SemanticMap:
    name: str
    places: list[Place]
    source: Path | None = None

    def names(self) -> list[str]:
        return [p.name for p in self.places]

    def find(self, name: str) -> Place | None:
        """Case-insensitive lookup by name or alias."""
        key = name.strip().lower()
        for p in self.places:
            if p.name.lower() == key or key in (a.lower() for a in p.aliases):
                return p
        return None

    def __getitem__(self, name: str) -> Place:
        p = self.find(name)
        if p is None:
            raise KeyError(f"no place {name!r} in semantic map {self.name!r}")
        return p

    def __contains__(self, name: str) -> bool:
        return self.find(name) is not None

    def to_json(self) -> dict:
        out = []
        for p in self.places:
            d = {"name": p.name, "xy": [round(p.xy[0], 3), round(p.xy[1], 3)]}
            if p.aliases:
                d["aliases"] = list(p.aliases)
            if p.description:
                d["description"] = p.description
            out.append(d)
        return {"name": self.name, "places": out}


def load_semantic_map(path) -> SemanticMap:
    """Load places.json on its own (the minimal form is {"name", "places": [{"name", "xy"}]})."""
    path = Path(path)
    if not path.is_file():
        raise WorldError(path, "places file not found")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise WorldError(path, f"not valid JSON: {e}") from None
    if not isinstance(data, dict) or not isinstance(data.get("places"), list):
        raise WorldError(path, 'expected {"name": ..., "places": [...]}')
    places, seen = [], set()
    for i, p in enumerate(data["places"]):
        if not isinstance(p, dict) or "name" not in p or "xy" not in p:
            raise WorldError(path, f"place #{i} needs 'name' and 'xy'")
        name = str(p["name"])
        xy = p["xy"]
        if not (isinstance(xy, (list, tuple)) and len(xy) == 2 and all(_is_number(v) for v in xy)):
            raise WorldError(path, f"place {name!r}: xy must be [x, y] numbers, got {xy!r}")
        aliases = p.get("aliases", [])
        if not isinstance(aliases, list) or not all(isinstance(a, str) for a in aliases):
            raise WorldError(path, f"place {name!r}: aliases must be a list of strings")
        for key in [name, *aliases]:
            if key.lower() in seen:
                raise WorldError(path, f"place name or alias {key!r} is used twice")
            seen.add(key.lower())
        places.append(Place(name, (float(xy[0]), float(xy[1])), tuple(aliases), str(p.get("description", ""))))
    return SemanticMap(str(data.get("name", path.parent.name)), places, path)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


# ------------------------------------------------------------------------------------------------
# Static objects and pedestrians
# ------------------------------------------------------------------------------------------------

SHAPES = ("box", "cylinder")

# Footprint shape and size per label when a world file leaves them out:
# box size = [length x, width y, height], cylinder size = [radius, height] (metres).
LABEL_DEFAULTS: dict[str, tuple[str, list[float], list[int]]] = {
    "dining table": ("box", [1.2, 0.8, 0.75], [150, 105, 60]),
    "chair": ("box", [0.45, 0.45, 0.9], [90, 60, 40]),
    "bench": ("box", [1.6, 0.5, 0.8], [120, 85, 50]),
    "potted plant": ("cylinder", [0.25, 1.0], [60, 140, 50]),
    "car": ("box", [4.3, 1.8, 1.5], [180, 30, 30]),
    "couch": ("box", [2.0, 0.9, 0.85], [70, 90, 140]),
    "tv": ("box", [1.0, 0.35, 1.25], [30, 30, 30]),
    "refrigerator": ("box", [0.7, 0.7, 1.8], [220, 220, 225]),
    "bicycle": ("box", [1.7, 0.5, 1.0], [40, 90, 170]),
    "fire hydrant": ("cylinder", [0.15, 0.7], [200, 30, 30]),
    "toilet": ("box", [0.4, 0.7, 0.75], [240, 240, 240]),
    "sink": ("box", [0.6, 0.5, 0.9], [230, 230, 235]),
    "bed": ("box", [2.0, 1.4, 0.6], [200, 200, 220]),
    "suitcase": ("box", [0.45, 0.25, 0.65], [40, 40, 60]),
}


@dataclass(frozen=True)
class StaticObject:
    id: str
    label: str  # a COCO label from shared/coco.py
    shape: str  # "box" | "cylinder"
    size: tuple[float, ...]  # box: (sx, sy, sz); cylinder: (radius, height)
    color: tuple[int, int, int]  # RGB 0..255
    pose: tuple[float, float, float]  # x, y, yaw

    @property
    def height(self) -> float:
        return self.size[-1]

    def footprint(self) -> np.ndarray:
        """(K, 2) polygon, counter-clockwise (cylinders as 12-gons)."""
        x, y, yaw = self.pose
        if self.shape == "box":
            hx, hy = self.size[0] / 2, self.size[1] / 2
            local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        else:
            a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
            local = self.size[0] * np.stack([np.cos(a), np.sin(a)], 1)
        c, s = math.cos(yaw), math.sin(yaw)
        return local @ np.array([[c, s], [-s, c]]) + (x, y)

    def contains(self, xy, margin: float = 0.0) -> np.ndarray:
        """True where points lie within `margin` of the footprint."""
        xy = np.asarray(xy, np.float64)
        x, y, yaw = self.pose
        d = xy - (x, y)
        if self.shape == "cylinder":
            return np.hypot(d[..., 0], d[..., 1]) <= self.size[0] + margin
        c, s = math.cos(yaw), math.sin(yaw)
        lx, ly = d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c
        qx = np.maximum(np.abs(lx) - self.size[0] / 2, 0)
        qy = np.maximum(np.abs(ly) - self.size[1] / 2, 0)
        return np.hypot(qx, qy) <= margin


@dataclass(frozen=True)
class PedestrianGroup:
    """People spawned in `spawn` who walk to goals: a region, a list of points, or a cyclic route."""

    name: str
    count: int
    spawn: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax
    goal_region: tuple[float, float, float, float] | None = None
    goals: tuple[tuple[float, float], ...] = ()
    route: tuple[tuple[float, float], ...] = ()
    speed: tuple[float, float] = (0.9, 1.3)  # preferred speed drawn uniformly per person
    radius: float = 0.25
    react_to_robot: bool = True


@dataclass(frozen=True)
class Floor:
    """A coloured floor patch for rendering (grass, paving, carpet); no effect on physics."""

    rect: tuple[float, float, float, float]
    color: tuple[int, int, int]


@dataclass
class World:
    name: str
    root: Path | None
    map: OccupancyMap  # walls only, as map.yaml says
    semantic: SemanticMap
    objects: list[StaticObject]
    pedestrians: list[PedestrianGroup]
    robot_start: tuple[float, float, float]
    wall_height: float = 2.5
    wall_color: tuple[int, int, int] = (200, 200, 195)
    floor_color: tuple[int, int, int] = (150, 150, 150)
    floors: list[Floor] = field(default_factory=list)
    description: str = ""

    @property
    def places(self) -> list[Place]:
        return self.semantic.places

    def place(self, name: str) -> Place:
        return self.semantic[name]

    def object(self, object_id: str) -> StaticObject:
        for o in self.objects:
            if o.id == object_id:
                return o
        raise KeyError(object_id)

    @cached_property
    def static_occupancy(self) -> OccupancyMap:
        """Walls plus rasterised object footprints: the map a SLAM run would give a planner."""
        return self.map.with_cells(rasterize_objects(self.map, self.objects) | self.map.occupied)

    def free_mask(self, clearance: float = ROBOT_RADIUS) -> np.ndarray:
        """Cells whose centre is at least `clearance` from walls, unknown cells and objects."""
        return self.static_occupancy.distance_field() >= clearance

    def reachable_mask(self, clearance: float = ROBOT_RADIUS) -> np.ndarray:
        """Free cells connected to the robot start (a disc of radius `clearance` can get there)."""
        free = self.free_mask(clearance).astype(np.uint8)
        _, labels = cv2.connectedComponents(free, connectivity=8)
        r, c = self.map.world_to_cell(self.robot_start[:2])
        start_label = labels[r, c] if 0 <= r < labels.shape[0] and 0 <= c < labels.shape[1] else 0
        if start_label == 0:
            return np.zeros_like(free, bool)
        return labels == start_label


def rasterize_objects(grid: OccupancyMap, objects) -> np.ndarray:
    """bool (H, W) grid of cells covered by object footprints (cv2.fillPoly, sub-cell precision)."""
    mask = np.zeros(grid.shape, np.uint8)
    shift = 4  # fillPoly's fixed-point bits: 1/16 cell precision
    for o in objects:
        poly = o.footprint()
        cells = (poly - np.array(grid.origin[:2])) / grid.resolution - 0.5  # cell-centre coordinates
        pts = np.round(cells * (1 << shift)).astype(np.int32)  # (x=col, y=row) order as cv2 wants
        cv2.fillPoly(mask, [pts], 1, lineType=cv2.LINE_8, shift=shift)
    return mask.astype(bool)


# ------------------------------------------------------------------------------------------------
# Loading and validation
# ------------------------------------------------------------------------------------------------


def resolve_world_path(name_or_path) -> Path:
    p = Path(name_or_path)
    if p.is_dir() or p.suffix in (".yaml", ".yml") or len(p.parts) > 1:
        return p
    return WORLDS_DIR / str(name_or_path)


def load_world(name_or_path, validate: bool = True) -> World:
    """Load a world by name (shared/worlds/<name>) or by folder / world.yaml path."""
    p = resolve_world_path(name_or_path)
    world_yaml = p if p.suffix in (".yaml", ".yml") else p / "world.yaml"
    if not world_yaml.is_file():
        known = sorted(d.name for d in WORLDS_DIR.iterdir() if (d / "world.yaml").is_file()) if WORLDS_DIR.is_dir() else []
        raise WorldError(world_yaml, f"world file not found (shipped worlds: {', '.join(known)})")
    root = world_yaml.parent
    try:
        spec = yaml.safe_load(world_yaml.read_text())
    except yaml.YAMLError as e:
        raise WorldError(world_yaml, f"not valid YAML: {e}") from None
    if not isinstance(spec, dict):
        raise WorldError(world_yaml, "expected a mapping")

    grid = load_map(root / spec.get("map", "map.yaml"))
    semantic = load_semantic_map(root / spec.get("places", "places.json"))
    objects = [_parse_object(world_yaml, i, o) for i, o in enumerate(spec.get("objects") or [])]
    ids = [o.id for o in objects]
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:
        raise WorldError(world_yaml, f"object ids used twice: {sorted(dup)}")
    groups = [_parse_group(world_yaml, i, g) for i, g in enumerate(spec.get("pedestrians") or [])]
    start = spec.get("robot_start", {})
    if not isinstance(start, dict) or "xy" not in start:
        raise WorldError(world_yaml, "robot_start needs xy: [x, y] (and optional yaw)")
    xy = _vec(world_yaml, "robot_start.xy", start["xy"], 2)
    robot_start = (xy[0], xy[1], float(start.get("yaw", 0.0)))
    floors = []
    for i, f in enumerate(spec.get("floors") or []):
        floors.append(Floor(_vec(world_yaml, f"floors[{i}].rect", f.get("rect"), 4), _color(world_yaml, f"floors[{i}]", f.get("color"))))
    world = World(
        name=str(spec.get("name", root.name)),
        root=root,
        map=grid,
        semantic=semantic,
        objects=objects,
        pedestrians=groups,
        robot_start=robot_start,
        wall_height=float(spec.get("wall_height", 2.5)),
        wall_color=_color(world_yaml, "wall_color", spec.get("wall_color", [200, 200, 195])),
        floor_color=_color(world_yaml, "floor_color", spec.get("floor_color", [150, 150, 150])),
        floors=floors,
        description=str(spec.get("description", "")),
    )
    if validate:
        validate_world(world, world_yaml)
    return world


def _vec(path, what, v, n) -> tuple:
    if not (isinstance(v, (list, tuple)) and len(v) == n and all(_is_number(x) for x in v)):
        raise WorldError(path, f"{what} must be a list of {n} numbers, got {v!r}")
    return tuple(float(x) for x in v)


def _color(path, what, v) -> tuple[int, int, int]:
    if not (isinstance(v, (list, tuple)) and len(v) == 3 and all(_is_number(x) and 0 <= x <= 255 for x in v)):
        raise WorldError(path, f"{what}: color must be [r, g, b] in 0..255, got {v!r}")
    return tuple(int(x) for x in v)


def _parse_object(path, i, o) -> StaticObject:
    if not isinstance(o, dict):
        raise WorldError(path, f"objects[{i}] must be a mapping")
    oid = str(o.get("id", f"object_{i}"))
    label = o.get("label")
    if label not in ID_OF:
        raise WorldError(path, f"object {oid!r}: unknown COCO label {label!r} (see shared/coco.py)")
    d_shape, d_size, d_color = LABEL_DEFAULTS.get(label, (None, None, [128, 128, 128]))
    shape = o.get("shape", d_shape)
    if shape not in SHAPES:
        raise WorldError(path, f"object {oid!r}: bad shape {shape!r}, expected one of {SHAPES}")
    size = o.get("size", d_size if shape == d_shape else None)
    n = 3 if shape == "box" else 2
    if not (isinstance(size, (list, tuple)) and len(size) == n and all(_is_number(s) and s > 0 for s in size)):
        want = "[sx, sy, sz]" if shape == "box" else "[radius, height]"
        raise WorldError(path, f"object {oid!r}: {shape} size must be {want} positive numbers, got {size!r}")
    pose = o.get("pose")
    if isinstance(pose, (list, tuple)) and len(pose) == 2:
        pose = [*pose, 0.0]
    pose = _vec(path, f"object {oid!r} pose", pose, 3)
    color = _color(path, f"object {oid!r}", o.get("color", d_color))
    return StaticObject(oid, label, shape, tuple(float(s) for s in size), color, pose)


def _parse_group(path, i, g) -> PedestrianGroup:
    if not isinstance(g, dict):
        raise WorldError(path, f"pedestrians[{i}] must be a mapping")
    name = str(g.get("name", f"group_{i}"))
    count = g.get("count", 0)
    if not isinstance(count, int) or count < 0:
        raise WorldError(path, f"pedestrian group {name!r}: count must be an integer >= 0")
    spawn = _vec(path, f"pedestrian group {name!r} spawn", g.get("spawn"), 4)
    kinds = [k for k in ("goal_region", "goals", "route") if g.get(k) is not None]
    if len(kinds) != 1:
        raise WorldError(path, f"pedestrian group {name!r}: give exactly one of goal_region, goals, route")
    region = _vec(path, f"group {name!r} goal_region", g["goal_region"], 4) if "goal_region" in kinds else None
    pts = {}
    for k in ("goals", "route"):
        if k in kinds:
            if not isinstance(g[k], list) or len(g[k]) < (2 if k == "route" else 1):
                raise WorldError(path, f"pedestrian group {name!r}: {k} must be a list of [x, y] points")
            pts[k] = tuple(_vec(path, f"group {name!r} {k}[{j}]", p, 2) for j, p in enumerate(g[k]))
    speed = g.get("speed", [0.9, 1.3])
    speed = (float(speed), float(speed)) if _is_number(speed) else _vec(path, f"group {name!r} speed", speed, 2)
    if not 0 < speed[0] <= speed[1]:
        raise WorldError(path, f"pedestrian group {name!r}: speed must be > 0 and [lo, hi] ordered")
    radius = float(g.get("radius", 0.25))
    if not 0.1 <= radius <= 0.6:
        raise WorldError(path, f"pedestrian group {name!r}: radius {radius} outside 0.1..0.6 m")
    return PedestrianGroup(name, count, spawn, region, pts.get("goals", ()), pts.get("route", ()), speed, radius,
                           bool(g.get("react_to_robot", True)))


def validate_world(world: World, path=None) -> None:
    """Raise WorldError naming the file and the first problem found."""
    path = path or (world.root / "world.yaml" if world.root else None)
    places_path = world.semantic.source or path
    grid = world.map
    clear = world.static_occupancy.distance_field()
    reach = world.reachable_mask(ROBOT_RADIUS)

    def check_point(file, what, xy, need_reach=True):
        xy = np.asarray(xy, np.float64)
        if not grid.in_bounds(xy):
            b = grid.bounds
            raise WorldError(file, f"{what} at ({xy[0]:.2f}, {xy[1]:.2f}) is outside the map "
                                   f"[{b[0]:.1f}, {b[2]:.1f}] x [{b[1]:.1f}, {b[3]:.1f}]")
        r, c = grid.world_to_cell(xy)
        if grid.occupied[r, c] or grid.unknown[r, c]:
            raise WorldError(file, f"{what} at ({xy[0]:.2f}, {xy[1]:.2f}) is inside a wall or unknown space")
        hit = [o.id for o in world.objects if o.contains(xy, ROBOT_RADIUS)]
        if hit:
            raise WorldError(file, f"{what} at ({xy[0]:.2f}, {xy[1]:.2f}) is inside an obstacle (object {hit[0]!r})")
        if clear[r, c] < ROBOT_RADIUS:
            raise WorldError(file, f"{what} at ({xy[0]:.2f}, {xy[1]:.2f}) is inside an obstacle "
                                   f"(closer than the robot radius {ROBOT_RADIUS} m to a wall)")
        if need_reach and not reach[r, c]:
            raise WorldError(file, f"{what} at ({xy[0]:.2f}, {xy[1]:.2f}) cannot be reached from the robot start")

    check_point(path, "robot_start", world.robot_start[:2], need_reach=False)
    for p in world.places:
        check_point(places_path, f"place {p.name!r}", p.xy)
    for o in world.objects:
        if not grid.in_bounds(o.pose[:2]):
            raise WorldError(path, f"object {o.id!r} at ({o.pose[0]:.2f}, {o.pose[1]:.2f}) is outside the map")
    for g in world.pedestrians:
        for what, rect in (("spawn", g.spawn), ("goal_region", g.goal_region)):
            if rect is None:
                continue
            if not (rect[0] < rect[2] and rect[1] < rect[3]):
                raise WorldError(path, f"pedestrian group {g.name!r}: {what} must be [xmin, ymin, xmax, ymax]")
            corners = np.array([[rect[0], rect[1]], [rect[2], rect[3]]])
            if not grid.in_bounds(corners).all():
                raise WorldError(path, f"pedestrian group {g.name!r}: {what} {list(rect)} is outside the map")
        for j, q in enumerate((*g.goals, *g.route)):
            check_point(path, f"pedestrian group {g.name!r} goal #{j}", q, need_reach=False)
