"""Every record that crosses the wire, and the one msgpack codec for all of them.

A message is a dataclass registered with `@message`. On the wire it is a msgpack map:

    {"_t": "LaserScan", "_v": 2, "stamp": 1765500000.12, ...its fields...}

`_t` names the type, `_v` is that type's schema version and `stamp` (seconds, Unix time) is when the
data was made. numpy arrays travel as raw bytes with dtype and shape and decode as read-only views
of the received buffer (no copy). Nested records (a Task's constraints) are plain maps whose type
comes from the field annotation.

`decode` raises `DecodeError`, and only `DecodeError`, for anything it cannot turn into a valid
record: random bytes, msgpack of the wrong shape, an unknown type, a schema version this code does
not speak, a missing or mistyped field. An array's dtype and shape are checked by its consumer (a
scan's ranges, an image's pixels), which drops and counts what it cannot use in the same way.
Services count and drop such samples; they never crash.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import reprlib
import time
import types
import typing
from dataclasses import dataclass, field
from typing import Any, TypeVar, get_args, get_origin

import msgpack
import numpy as np

_NDARRAY_TAG = "__nd__"
_REGISTRY: dict[str, type] = {}
M = TypeVar("M")


class DecodeError(ValueError):
    """Bytes that are not a valid snhi message (of the expected type)."""


def message(cls: type[M] | None = None, *, version: int = 1, reads: tuple[int, ...] = ()):
    """Register a top-level wire record: `@message`, or `@message(version=2, reads=(1,))` for a type
    whose new version only added fields with defaults (an older record decodes with the defaults;
    an older reader refuses the new one, rather than drop what it does not know)."""

    def wrap(c: type[M]) -> type[M]:
        c = dataclass(c)
        c.SCHEMA_VERSION = version
        c.READS = frozenset((version, *reads))
        _REGISTRY[c.__name__] = c
        return c

    return wrap(cls) if cls is not None else wrap


def now() -> float:
    return time.time()


# ---------------------------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------------------------


@message
class Instruction:
    """A spoken or typed instruction. A plain UTF-8 payload on the instruction key means the same."""

    text: str
    source: str = ""
    id: str = ""  # set by the sender to follow the replies (`snhi say`); the nlp service fills it in
    stamp: float = field(default_factory=now)


@dataclass
class Constraint:
    """One constraint phrase, parsed: "keep well clear of the red chairs"."""

    id: int
    phrase: str  # the phrase as spoken
    object: str  # the object words: "the red chairs"
    label: str  # the COCO label the detector uses: "chair"
    relation: str = "keep away"
    radius: float = 0.8  # a, metres: the disc around the object the robot must stay out of


@message
class Task:
    """What the robot must do: reach a place while honouring constraints. Revised by follow-ups."""

    task_id: str
    revision: int
    goal_place: str
    goal_xy: list[float]
    constraints: list[Constraint] = field(default_factory=list)
    instruction: str = ""
    instruction_id: str = ""
    active: bool = True  # False: the task was cancelled ("stop")
    stamp: float = field(default_factory=now)

    MAX_RADIUS = 50.0  # m: a constraint's a beyond this is no zone round an object but a typo

    def problem(self) -> str | None:
        """Why the robot cannot act on this task (None: it can): every node that acts on it checks."""
        if not self.active:
            return None  # a cancel needs no goal
        if len(self.goal_xy) != 2 or not all(math.isfinite(v) for v in self.goal_xy):
            return f"task {self.task_id} has no usable goal {self.goal_xy!r}"
        if len({c.id for c in self.constraints}) != len(self.constraints):  # each names one zone
            return f"task {self.task_id}: two constraints share an id ({[c.id for c in self.constraints]})"
        for c in self.constraints:
            if not (math.isfinite(c.radius) and 0 < c.radius <= self.MAX_RADIUS):
                return f"task {self.task_id}: constraint {c.id} ({c.label}) has radius {c.radius}, not in (0, {self.MAX_RADIUS:g}] m"
        return None


@dataclass
class GroundedObject:
    """A constraint object seen by perception and placed in the map frame."""

    constraint_id: int
    label: str
    x: float
    y: float
    radius: float  # the constraint's a
    confidence: float
    track_id: int = -1
    vx: float = 0.0
    vy: float = 0.0
    size: float = 0.0  # the object's own extent (m), from its mask


@message
class GroundedObjects:
    """All constraint objects grounded in one camera frame (`frame_stamp`), in `frame` (map)."""

    task_id: str
    frame_stamp: float
    objects: list[GroundedObject] = field(default_factory=list)
    frame: str = "map"
    stamp: float = field(default_factory=now)
    # constraint objects the camera detected but could not place (no depth under the mask: nearer
    # than the sensor's minimum range, glass, dark clothing): the list is not the whole answer
    unplaced: int = 0


def laser_beams(fov: float, beams: int) -> tuple[float, float]:
    """(angle_min, angle_increment) of `beams` beams spread over `fov` radians centred ahead,
    counter-clockwise (ROS: angle_max = angle_min + (beams - 1) * angle_increment); a full circle
    does not repeat its backward beam."""
    full = fov >= 2 * math.pi - 1e-9
    return -fov / 2, fov / (beams if full else beams - 1)


@message(version=2, reads=(1,))  # 2: origin, the laser's mount (a version 1 scan's laser is at the centre)
class LaserScan:
    """A planar scan, REP-117 style: ranges beyond range_max are range_max. `origin` is where the laser
    sits in `frame` ([x, y, yaw]): its beams start there and its angles are measured from that yaw
    (shared/scans.py reads a scan in the robot's frame from it)."""

    angle_min: float
    angle_increment: float
    range_max: float
    ranges: np.ndarray  # float32, (beams,)
    range_min: float = 0.0
    frame: str = "base_link"
    stamp: float = field(default_factory=now)
    origin: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    MAX_MOUNT = 2.0  # m: a laser further from the robot's centre is a typo, not a mount

    def problem(self) -> str | None:
        """Why no node can use this scan (None: it can): every node that reads scans checks."""
        ranges = np.asarray(self.ranges)
        if ranges.ndim != 1 or not len(ranges) or ranges.dtype.kind != "f":  # uint8 255 would read as 255 m of room
            return "scan: ranges must be a non-empty 1-D array of floats"
        if not (all(math.isfinite(v) for v in (self.angle_min, self.angle_increment, self.range_min, self.range_max,
                                                self.stamp)) and self.angle_increment != 0
                and 0 <= self.range_min < self.range_max):
            return "scan: its geometry (angles, 0 <= range_min < range_max, stamp) is not usable"
        if not (len(self.origin) == 3 and all(math.isfinite(v) for v in self.origin)
                and math.hypot(self.origin[0], self.origin[1]) <= self.MAX_MOUNT):
            return f"scan: its origin {self.origin!r} is no laser mount ([x, y, yaw] within {self.MAX_MOUNT:g} m)"
        if not np.any((ranges > 0) & (ranges >= self.range_min)):  # NaN compares false: no reading at all
            return "scan: no beam has a reading (all NaN, zero or below range_min): it is no scan"
        return None


@message
class Odometry:
    """Robot pose (x, y, yaw in `frame`) and body velocity (v forward, w yaw rate)."""

    x: float
    y: float
    yaw: float
    v: float = 0.0
    w: float = 0.0
    frame: str = "map"
    stamp: float = field(default_factory=now)


@message
class RGBDFrame:
    """One camera frame: JPEG colour, 16-bit PNG depth, pinhole intrinsics, where the camera was.

    depth_png holds uint16 depth in units of `depth_scale` metres (0 = no return).
    camera_to_base is the 4x4 pose of the camera optical frame (z forward, x right, y down) in
    base_link; base_pose is the robot's (x, y, yaw) in `pose_frame` at `stamp`: "map" from a driver
    that knows the map pose (the simulator's default), "odom" from one that only has its wheel
    odometry (perception then places it in the map with the localizer's correction).
    """

    frame_id: int
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    color_jpeg: bytes
    depth_png: bytes
    camera_to_base: np.ndarray  # float64 (4, 4)
    base_pose: list[float]  # [x, y, yaw] in pose_frame
    depth_scale: float = 0.001
    stamp: float = field(default_factory=now)
    pose_frame: str = "map"


@message
class Localization:
    """The localizer's estimate: the map -> odom correction (as ROS's map -> odom transform), so that a
    pose in the wheel odometry's frame is `map_to_odom` composed with it; `spread` (m) is how far the
    filter's particles lie from their mean, `match` the share of the laser's readings that end on
    the map (people and anything else not on it lower it), `see_through` the share that go on
    through the map's walls at the pose (a wrong pose: people only shorten readings; the mean of the
    last second), `state` "tracking" or "lost" (no pose is published then)."""

    map_to_odom: list[float]  # [x, y, yaw]
    spread: float
    match: float = 1.0
    see_through: float = 0.0
    state: str = "tracking"
    stamp: float = field(default_factory=now)  # the scan it was corrected with


@message
class VelocityCommand:
    v: float
    w: float
    stamp: float = field(default_factory=now)


@message
class Path:
    """A planned path: (N, 2) or (N, 3) poses in `frame`. `kind` says which planner made it."""

    poses: np.ndarray
    kind: str = "global"  # "global" | "local"
    frame: str = "map"
    stamp: float = field(default_factory=now)


@message
class Costmap:
    """A (downsampled) costmap with Nav2's values: 0 free .. 252, 253 inscribed, 254 lethal."""

    resolution: float
    origin_x: float
    origin_y: float
    data: np.ndarray  # uint8 (rows, cols); row 0 at origin_y
    frame: str = "map"
    stamp: float = field(default_factory=now)


class State(str, enum.Enum):
    IDLE = "idle"
    PARSING = "parsing"
    PLANNING = "planning"
    NAVIGATING = "navigating"
    ARRIVED = "arrived"
    BLOCKED = "blocked"
    FAILED = "failed"


@message
class Status:
    """Where a node (or the robot's task) stands, with a reason a person can read."""

    node: str
    state: State
    reason: str = ""
    task_id: str = ""
    instruction_id: str = ""  # the instruction this status answers, when it answers one
    stamp: float = field(default_factory=now)

    @property
    def final(self) -> bool:
        """True when the task this status is about is over (arrived, failed, or cancelled)."""
        return self.state in (State.ARRIVED, State.FAILED, State.IDLE)


@message
class ParseResult:
    """The nlp service's full parse of one instruction (the answer of snhi/<robot>/nlp/parse), as the
    JSON object `snhi parse` prints."""

    text: str
    result_json: str
    stamp: float = field(default_factory=now)


@message
class DetectorInfo:
    """What the perception service's segmenter can detect (the answer of snhi/<robot>/perception/labels):
    nlp asks before it takes a constraint, so that "keep away from the umbrellas" is not accepted for
    a model that has never learnt umbrellas."""

    model: str  # "light" or "resnet50"
    labels: list[str]  # COCO names
    stamp: float = field(default_factory=now)


@message
class SimTruth:
    """Simulator ground truth, for evaluation only (no navigation node may read it)."""

    sim_time: float
    robot_pose: list[float]  # [x, y, yaw] in map
    people: np.ndarray  # float32 (N, 5): x, y, vx, vy, radius
    collisions: int  # total so far
    world: str = ""  # the world's name, so that a log says which map to score it on (`snhi score`)
    stamp: float = field(default_factory=now)


@message
class Collision:
    """The robot touched something: what (wall, object, person, robot), its label, where."""

    sim_time: float
    what: str
    label: str
    x: float
    y: float
    stamp: float = field(default_factory=now)


@message
class NodeStats:
    """A node's counters, answered by its stats queryable."""

    node: str
    robot: str
    pid: int
    uptime: float
    counters: dict[str, int] = field(default_factory=dict)
    rates: dict[str, float] = field(default_factory=dict)
    status: Status | None = None  # the last Status it published (heartbeats come only every few seconds)
    stamp: float = field(default_factory=now)


# ---------------------------------------------------------------------------------------------
# Codec
# ---------------------------------------------------------------------------------------------


def _pack_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        if a.dtype.hasobject:
            raise TypeError("object arrays cannot be sent")
        # an empty array has no bytes (and memoryview cannot cast a shape with a zero in it)
        return {_NDARRAY_TAG: [a.dtype.str, list(a.shape)], "b": memoryview(a).cast("B") if a.size else b""}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, np.generic):
        return obj.item()
    if dataclasses.is_dataclass(obj):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    raise TypeError(f"cannot encode {type(obj).__name__}")


def encode(msg: Any) -> bytes:
    """Serialise a registered record to msgpack bytes."""
    cls = type(msg)
    if _REGISTRY.get(cls.__name__) is not cls:
        raise TypeError(f"{cls.__name__} is not a registered message")
    body = {"_t": cls.__name__, "_v": cls.SCHEMA_VERSION}
    body.update((f.name, getattr(msg, f.name)) for f in dataclasses.fields(msg))
    return msgpack.packb(body, default=_pack_default, use_bin_type=True)


def _array_from(value: Any, where: str) -> np.ndarray:
    try:
        (dtype_str, shape), raw = value[_NDARRAY_TAG], value["b"]
        dtype = np.dtype(dtype_str)
        if dtype.hasobject:
            raise ValueError("object dtype")
        return np.frombuffer(raw, dtype=dtype).reshape(shape)
    except Exception as e:  # a malformed array is a malformed message
        raise DecodeError(f"{where}: bad array ({e})") from None


def _convert(value: Any, hint: Any, where: str) -> Any:
    """Check `value` against the annotation `hint` and build nested records."""
    origin = get_origin(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in get_args(hint):
            return None
        options = [a for a in get_args(hint) if a is not type(None)]
        return _convert(value, options[0], where)
    if hint is np.ndarray:
        if not isinstance(value, dict):
            raise DecodeError(f"{where}: expected an array")
        return _array_from(value, where)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise DecodeError(f"{where}: expected a number, got {type(value).__name__}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise DecodeError(f"{where}: expected an integer, got {type(value).__name__}")
        return value
    if hint in (str, bool, bytes):
        if not isinstance(value, hint):
            raise DecodeError(f"{where}: expected {hint.__name__}, got {type(value).__name__}")
        return value
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint(value)
        except ValueError:
            raise DecodeError(f"{where}: {reprlib.repr(value)} is not one of {[m.value for m in hint]}") from None
    if origin is list:
        if not isinstance(value, list):
            raise DecodeError(f"{where}: expected a list")
        (item,) = get_args(hint)
        return [_convert(v, item, f"{where}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise DecodeError(f"{where}: expected a map")
        k_hint, v_hint = get_args(hint)
        return {_convert(k, k_hint, where): _convert(v, v_hint, f"{where}.{k}") for k, v in value.items()}
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise DecodeError(f"{where}: expected a {hint.__name__} map")
        return _build(hint, value, where)
    raise TypeError(f"unsupported annotation {hint!r} at {where}")  # a bug in this module, not input


_HINTS: dict[type, dict[str, Any]] = {}


def _build(cls: type, body: dict, where: str):
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in body:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise DecodeError(f"{where}: missing field {f.name!r}")
            continue
        kwargs[f.name] = _convert(body[f.name], hints[f.name], f"{where}.{f.name}")
    return cls(**kwargs)  # unknown extra fields are ignored: a newer sender may add some


def decode(data: bytes | bytearray | memoryview, expected: type[M] | None = None) -> M:
    """Parse msgpack bytes into a registered record, optionally of one `expected` type."""
    try:
        body = msgpack.unpackb(data, raw=False, strict_map_key=False, use_list=True)
    except Exception as e:
        raise DecodeError(f"not msgpack: {e}") from None
    if not isinstance(body, dict):
        raise DecodeError(f"expected a map, got {type(body).__name__}")
    name, version = body.get("_t"), body.get("_v")
    cls = _REGISTRY.get(name) if isinstance(name, str) else None
    if cls is None:
        raise DecodeError(f"unknown message type {reprlib.repr(name)}")
    if expected is not None and cls is not expected:
        raise DecodeError(f"expected {expected.__name__}, got {name}")
    if not isinstance(version, int) or isinstance(version, bool) or version not in cls.READS:
        raise DecodeError(f"{name} schema version {reprlib.repr(version)}, this build speaks {cls.SCHEMA_VERSION}")
    msg = _build(cls, body, name)
    stamp = getattr(msg, "stamp", None)
    if stamp is not None and not math.isfinite(stamp):
        raise DecodeError(f"{name}.stamp is not finite")
    return msg


def peek(data: bytes) -> tuple[str | None, float | None]:
    """(type name, stamp) of a payload without validating it; (None, None) if it is not a record."""
    try:
        body = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception:
        return None, None
    if not isinstance(body, dict):
        return None, None
    name, stamp = body.get("_t"), body.get("stamp")
    ok_stamp = isinstance(stamp, (int, float)) and not isinstance(stamp, bool) and math.isfinite(stamp)
    return (name if isinstance(name, str) else None), (float(stamp) if ok_stamp else None)


_MSGPACK_MAP_FIRST_BYTES = set(range(0x80, 0x90)) | {0xDE, 0xDF}


def decode_instruction(data: bytes) -> Instruction:
    """An Instruction from its msgpack record or from plain UTF-8 text (what `zenoh put` sends)."""
    try:
        return decode(data, Instruction)
    except DecodeError:
        if not data or data[0] in _MSGPACK_MAP_FIRST_BYTES:
            raise
    try:
        text = bytes(data).decode("utf-8")
    except UnicodeDecodeError:
        raise DecodeError("instruction is neither an Instruction record nor UTF-8 text") from None
    return Instruction(text=text, source="text")


def message_types() -> dict[str, type]:
    return dict(_REGISTRY)

