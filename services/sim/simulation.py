"""The simulator's public API: one world, one or more robots, laser, odometry, RGB-D camera, crowd."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shared.messages import LaserScan
from shared.world import World, load_world

from .crowd import CrowdConfig
from .geometry import StaticGeometry
from .laser import LaserConfig, rear_half
from .odometry import WheelNoise, WheelOdometry
from .robot import RobotConfig
from .scene import Scene

try:  # the camera needs MuJoCo + an OpenGL backend; everything else runs without
    from .render import CameraConfig
except ImportError:  # pragma: no cover
    @dataclass(frozen=True)
    class CameraConfig:  # type: ignore[no-redef]
        width: int = 320
        height: int = 240


@dataclass(frozen=True)
class SimConfig:
    dt: float = 0.05
    robot: RobotConfig = field(default_factory=RobotConfig)
    laser: LaserConfig = field(default_factory=LaserConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    crowd: CrowdConfig = field(default_factory=CrowdConfig)
    people: bool = True  # spawn the world's pedestrian groups
    camera_enabled: bool = True  # build the MuJoCo scene lazily on the first render_rgbd()
    robot_starts: tuple[tuple[float, float, float], ...] | None = None  # None: the world's one start
    wheel: WheelNoise = field(default_factory=WheelNoise)  # `odometry()`'s errors (a stream of their own)


@dataclass
class RGBD:
    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 metres along the optical axis; 0 = no return
    instances: np.ndarray  # (H, W) int32; 0 = background (floor, walls, robots)
    instance_labels: dict[int, tuple[str, str]]  # instance id -> (COCO label, world id) for ids in view
    intrinsics: tuple[float, float, float, float]  # fx, fy, cx, cy (pixels)
    camera_to_base: np.ndarray  # (4, 4) REP-103 optical frame (z fwd, x right, y down) in base_link
    robot_pose: tuple[float, float, float]  # true map-frame pose when the frame was taken
    time: float = 0.0


@dataclass(frozen=True)
class LaserInfo:
    angle_min: float
    angle_max: float
    angle_increment: float
    range_min: float
    range_max: float
    beams: int


class Simulation:
    """A world with robots and people, stepped at a fixed dt.

    `pose()` is the true pose in the map; `odometry()` is wheel odometry, which drifts from it
    (services/sim/odometry.py; its noise has a random stream of its own, so reading it changes no run).
    """

    def __init__(self, world: World | str, seed: int = 0, config: SimConfig = SimConfig()):
        self.world = load_world(world) if isinstance(world, str) else world
        self.config = config
        starts = config.robot_starts or (self.world.robot_start,)
        self._starts = np.array(starts, np.float64).reshape(-1, 3)
        self.n_robots = len(self._starts)
        self.statics = StaticGeometry.build(self.world.map, self.world.objects)
        self._scene = Scene(self.statics, self.world.pedestrians, self.n_robots, config.robot, config.laser,
                            config.dt, config.crowd, config.people)
        lc = config.laser
        self.laser = LaserInfo(lc.angle_min, lc.angle_max, lc.angle_increment, lc.range_min, lc.range_max, lc.beams)
        self._seed = seed
        self._wm = None
        self._camera = None
        self.events: list[dict] = []  # every collision event since reset
        self.reset(seed)

    # -- control ----------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Robots back to their starts, people respawned; same seed -> same run."""
        if seed is not None:
            self._seed = seed
        self._rng = np.random.default_rng(self._seed)
        self._scene.reset(self._rng, self._starts)
        self._wheels = [WheelOdometry(start, self.config.wheel, seed=(self._seed, i, 0x0D0))
                        for i, start in enumerate(self._starts)]
        self.events = []
        self._last_render_time = 0.0

    def step(self, v_cmd: float, w_cmd: float, robot: int = 0) -> list[dict]:
        """One dt for a single-robot simulation (other robots, if any, get zero commands)."""
        cmds = np.zeros((self.n_robots, 2))
        cmds[robot] = (v_cmd, w_cmd)
        return self.step_all(cmds)

    def step_all(self, cmds) -> list[dict]:
        """One dt with (R, 2) [v, w] commands. Returns the collision events that began in this step:
        dicts with time, robot, what ('wall' | 'object' | 'person' | 'robot'), label, id, position."""
        events = self._scene.step(np.asarray(cmds, np.float64).reshape(self.n_robots, 2))
        for i, wheel in enumerate(self._wheels):
            wheel.update(self._scene.pose[i])
        self.events.extend(events)
        return events

    # -- state ------------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return self._scene.time

    @property
    def robot_pose(self) -> tuple[float, float, float]:
        return self.pose(0)

    @property
    def robot_velocity(self) -> tuple[float, float]:
        return self.velocity(0)

    def pose(self, robot: int = 0) -> tuple[float, float, float]:
        return tuple(float(v) for v in self._scene.pose[robot])

    def velocity(self, robot: int = 0) -> tuple[float, float]:
        return tuple(float(v) for v in self._scene.vel[robot])

    def odometry(self, robot: int = 0) -> dict:
        """Wheel odometry in the odom frame (the map frame at the robot's start, drifting from it):
        pose, and the velocity measured with the wheels' scale errors."""
        wheel = self._wheels[robot]
        x, y, yaw = wheel.pose
        v, w = self.velocity(robot)
        return {"x": x, "y": y, "yaw": yaw, "v": v * wheel.bias_v, "w": w * wheel.bias_w, "time": self.time}

    @property
    def collisions(self) -> int:
        return int(self._scene.collisions.sum())

    def collisions_of(self, robot: int) -> int:
        return int(self._scene.collisions[robot])

    def set_robot_pose(self, pose, robot: int = 0) -> None:
        """Teleport a robot (stopped); for tests, the dataset exporter and scripted scenarios. Its
        wheels do not turn, so its odometry does not see the move (a kidnapped robot)."""
        self._scene.set_robot(robot, np.asarray(pose, np.float64))
        self._wheels[robot].last = tuple(float(v) for v in self._scene.pose[robot])

    def people(self) -> np.ndarray:
        """(N, 5) float64: x, y, vx, vy, radius of every pedestrian (ground truth)."""
        return self._scene.people().copy()

    def set_people(self, state: np.ndarray) -> None:
        """Overwrite pedestrian positions/velocities (N, >=4); they carry on towards their goals."""
        crowd = self._scene.crowd
        state = np.asarray(state, np.float64)
        crowd.pos[:] = state[:, :2]
        crowd.vel[:] = state[:, 2:4]
        for s in (crowd._sim, crowd._sim_blind):
            if s is not None:
                for i in range(crowd.n):
                    s.set_agent_position(i, tuple(crowd.pos[i]))
                    s.set_agent_velocity(i, tuple(crowd.vel[i]))

    # -- sensors ----------------------------------------------------------------------------------
    def scan(self, robot: int = 0, rear: bool = False) -> np.ndarray:
        """(beams,) float32 ranges in metres, counter-clockwise from laser.angle_min; misses = range_max.
        rear: a second laser looking back, which completes a 180-degree one to a full circle
        (laser.rear_half, mounted opposite the front one)."""
        return self._scene.scan(robot, rear=rear)

    def laser_scan(self, robot: int = 0, rear: bool = False, stamp: float | None = None) -> LaserScan:
        """`scan` as a driver publishes it: on the laser's own beams, its mount as the origin."""
        cfg = rear_half(self.config.laser) if rear else self.config.laser
        return LaserScan(angle_min=float(cfg.angle_min), angle_increment=float(cfg.angle_increment),
                         range_max=float(cfg.range_max), range_min=float(cfg.range_min),
                         ranges=np.asarray(self.scan(robot, rear=rear), np.float32), origin=[float(v) for v in cfg.mount],
                         stamp=self.time if stamp is None else stamp)

    def render_rgbd(self, robot: int = 0) -> RGBD:
        if not self.config.camera_enabled:
            raise RuntimeError("camera disabled in SimConfig")
        if self._camera is None:
            from .render import Camera, WorldModel
            self._wm = WorldModel(self.world, self._scene.crowd.n, self.n_robots, self.config.camera,
                                  self.config.robot.radius, seed=self._seed)
            self._camera = Camera(self._wm)
        dt = self.time - self._last_render_time
        self._last_render_time = self.time
        self._wm.set_state(self._scene.pose, self.people(), dt)
        color, depth, inst = self._camera.render(robot)
        ids = np.unique(inst)
        labels = {int(i): self._wm.instance_labels[int(i)] for i in ids if i > 0}
        cam = self.config.camera
        return RGBD(color, depth, inst, labels, cam.intrinsics(), cam.camera_to_base(), self.pose(robot), self.time)

    @property
    def instance_table(self) -> dict[int, tuple[str, str]]:
        """Every instance id the camera can report -> (COCO label, world id)."""
        if self._wm is None:
            self.render_rgbd()
        return dict(self._wm.instance_labels)

    def close(self) -> None:
        if self._camera is not None:
            self._camera.close()
            self._camera = None
