"""3-D version of a world in MuJoCo and an RGB-D + instance-mask camera.

Walls are the occupancy map's blocked cells merged into boxes and extruded to wall_height; objects
are assembled from primitives by label (a table is a top and four legs, a chair a seat, back and legs,
...); people are mocap bodies with hinged legs and arms that swing with walking speed; robots are
mocap Turtlebot-like stacks carrying the cameras. Only the rendering side of MuJoCo is used: nothing
is simulated physically, positions come from the 2-D scene.

Rendering uses two passes per frame: colour (shadows and reflections off: 5 ms instead of 67 ms
with the default shadow map) and one segmentation pass whose depth buffer is read at the same time.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco  # noqa: E402

from shared.world import World, StaticObject  # noqa: E402


@dataclass(frozen=True)
class CameraConfig:
    width: int = 320
    height: int = 240
    hfov_deg: float = 60.0
    mount_xyz: tuple[float, float, float] = (0.12, 0.0, 0.45)  # in base_link
    pitch_deg: float = 0.0  # positive looks down
    depth_max: float = 10.0  # metres; farther (or sky) reads 0 = no return

    @property
    def fovy_deg(self) -> float:
        return math.degrees(2 * math.atan(math.tan(math.radians(self.hfov_deg) / 2) * self.height / self.width))

    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in pixels, OpenCV convention (pixel centres at integers)."""
        f = (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)
        return f, f, (self.width - 1) / 2, (self.height - 1) / 2

    def camera_to_base(self) -> np.ndarray:
        """4x4 pose of the REP-103 optical frame (z forward, x right, y down) in base_link."""
        p = math.radians(self.pitch_deg)
        c, s = math.cos(p), math.sin(p)
        T = np.eye(4)
        T[:3, 0] = (0.0, -1.0, 0.0)  # x right
        T[:3, 1] = (-s, 0.0, -c)  # y down
        T[:3, 2] = (c, 0.0, -s)  # z forward
        T[:3, 3] = self.mount_xyz
        return T


def _rgba(color, a=1.0) -> str:
    return f"{color[0] / 255:.3f} {color[1] / 255:.3f} {color[2] / 255:.3f} {a}"


def _shade(color, k: float):
    return tuple(int(min(255, max(0, c * k))) for c in color)


def wall_boxes(blocked: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover blocked cells with rectangles (row0, row1, col0, col1; exclusive ends): row runs merged downwards."""
    boxes, open_ = [], {}
    H = blocked.shape[0]
    padded = np.zeros((H, blocked.shape[1] + 2), np.int8)
    padded[:, 1:-1] = blocked
    d = np.diff(padded, axis=1)
    for r in range(H + 1):
        runs = set()
        if r < H:
            runs = set(zip(np.nonzero(d[r] == 1)[0].tolist(), np.nonzero(d[r] == -1)[0].tolist()))
        for key in list(open_):
            if key not in runs:  # the rectangle ends at this row
                boxes.append((open_.pop(key), r, key[0], key[1]))
        for key in runs:
            open_.setdefault(key, r)
    return boxes


def object_geoms(o: StaticObject) -> list[str]:
    """MJCF geoms (in the object's body frame) that make the object look like its label."""
    col, dark = o.color, _shade(o.color, 0.6)
    g = []

    def box(pos, half, color=col):
        g.append(f'<geom type="box" pos="{pos[0]:.3f} {pos[1]:.3f} {pos[2]:.3f}" '
                 f'size="{half[0]:.3f} {half[1]:.3f} {half[2]:.3f}" rgba="{_rgba(color)}"/>')

    def cyl(pos, r, hh, color=col, axis=None):
        zaxis = f' zaxis="{axis}"' if axis else ""
        g.append(f'<geom type="cylinder" pos="{pos[0]:.3f} {pos[1]:.3f} {pos[2]:.3f}" size="{r:.3f} {hh:.3f}"'
                 f'{zaxis} rgba="{_rgba(color)}"/>')

    def sph(pos, r, color=col):
        g.append(f'<geom type="sphere" pos="{pos[0]:.3f} {pos[1]:.3f} {pos[2]:.3f}" size="{r:.3f}" rgba="{_rgba(color)}"/>')

    def ell(pos, half, color=col):
        g.append(f'<geom type="ellipsoid" pos="{pos[0]:.3f} {pos[1]:.3f} {pos[2]:.3f}" '
                 f'size="{half[0]:.3f} {half[1]:.3f} {half[2]:.3f}" rgba="{_rgba(color)}"/>')

    def legs(hx, hy, h, r=0.025, color=dark, inset=0.05):
        for sx in (-1, 1):
            for sy in (-1, 1):
                cyl((sx * (hx - inset), sy * (hy - inset), h / 2), r, h / 2, color)

    L = o.label
    if o.shape == "box":
        sx, sy, h = o.size
        hx, hy = sx / 2, sy / 2
    else:
        r, h = o.size
    if L == "dining table":
        box((0, 0, h - 0.02), (hx, hy, 0.02))
        legs(hx, hy, h - 0.04, r=0.03)
    elif L == "chair":
        seat = min(0.46, h * 0.5)
        box((0, 0, seat), (hx, hy, 0.025))
        legs(hx, hy, seat - 0.025, r=0.018)
        box((0, hy - 0.02, (seat + h) / 2), (hx, 0.02, (h - seat) / 2))  # back on local +y
    elif L == "bench":
        seat = 0.45
        box((0, -0.05, seat), (hx, hy - 0.05, 0.03))
        for s in (-1, 1):
            box((s * (hx - 0.1), 0, seat / 2), (0.04, hy - 0.05, seat / 2), dark)
        box((0, hy - 0.04, (seat + h) / 2 + 0.05), (hx, 0.03, (h - seat) / 2 - 0.05))
    elif L == "couch":
        seat = 0.42
        box((0, -0.05, seat / 2), (hx, hy - 0.05, seat / 2))
        box((0, hy - 0.1, (seat + h) / 2), (hx, 0.1, (h - seat) / 2))
        for s in (-1, 1):
            box((s * (hx - 0.1), -0.05, seat + 0.1), (0.1, hy - 0.05, 0.1))
    elif L == "potted plant":
        pot_h = 0.3 * h
        cyl((0, 0, pot_h / 2), 0.65 * r, pot_h / 2, (170, 90, 50))
        sph((0, 0, pot_h + 0.35 * (h - pot_h)), 0.9 * r)
        sph((0.35 * r, 0.2 * r, h - 0.8 * r), 0.7 * r, _shade(col, 1.15))
        sph((-0.3 * r, -0.25 * r, h - 0.6 * r), 0.6 * r, _shade(col, 0.85))
    elif L == "car":
        clearance, wheel = 0.18, 0.34
        body_h = 0.45 * h
        box((0, 0, clearance + body_h / 2), (hx, hy, body_h / 2))
        cab_h = h - clearance - body_h
        box((-0.08 * sx, 0, clearance + body_h + cab_h / 2), (0.28 * sx, hy * 0.9, cab_h / 2), (50, 60, 75))
        for wx in (-0.32 * sx, 0.32 * sx):
            for wy in (-hy + 0.1, hy - 0.1):
                cyl((wx, wy, wheel), wheel, 0.1, (20, 20, 20), axis="0 1 0")
        for wy in (-hy * 0.7, hy * 0.7):
            box((hx, wy, clearance + body_h * 0.7), (0.02, 0.15, 0.06), (240, 240, 200))  # headlights
    elif L == "tv":
        box((0, 0, 0.02), (0.25, hy * 0.6, 0.02), dark)
        cyl((0, 0, (h - 0.6) / 2), 0.03, (h - 0.6) / 2, dark)
        box((0, 0, h - 0.3), (hx, 0.03, 0.3), col)
        box((0, -0.032, h - 0.3), (hx - 0.03, 0.002, 0.27), (20, 30, 60))  # screen faces local -y
    elif L == "refrigerator":
        box((0, 0, h / 2), (hx, hy, h / 2))
        box((hx - 0.08, -hy - 0.02, h * 0.6), (0.02, 0.02, 0.25), (120, 120, 120))
    elif L == "toilet":
        box((0, hy - 0.1, 0.6), (hx, 0.1, 0.2))  # tank on local +y
        cyl((0, -0.05, 0.2), min(hx, 0.2), 0.2)
    elif L == "sink":
        box((0, 0, 0.4), (hx, hy, 0.4), (180, 170, 160))
        box((0, 0, 0.83), (hx, hy, 0.03))
    elif L == "bicycle":
        for wx in (-hx + 0.33, hx - 0.33):
            cyl((wx, 0, 0.33), 0.33, 0.015, (20, 20, 20), axis="0 1 0")
        g.append(f'<geom type="capsule" fromto="{-hx + 0.33:.3f} 0 0.33 0 0 0.7" size="0.025" rgba="{_rgba(col)}"/>')
        g.append(f'<geom type="capsule" fromto="0 0 0.7 {hx - 0.33:.3f} 0 0.33" size="0.025" rgba="{_rgba(col)}"/>')
        g.append(f'<geom type="capsule" fromto="0 0 0.7 0.25 0 0.9" size="0.02" rgba="{_rgba(dark)}"/>')
    elif L == "fire hydrant":
        cyl((0, 0, 0.45 * h), 0.8 * r, 0.45 * h)
        sph((0, 0, 0.9 * h), 0.8 * r)
        cyl((0, 0, 0.6 * h), 0.35 * r, 1.2 * r, axis="0 1 0")
    elif L == "stop sign":
        cyl((0, 0, (h - 0.4) / 2), 0.03, (h - 0.4) / 2, (150, 150, 150))
        cyl((0, 0, h - 0.3), 0.3, 0.01, col, axis="1 0 0")
    elif L == "suitcase":
        box((0, 0, h / 2 + 0.04), (hx, hy, h / 2 - 0.04))
        g.append(f'<geom type="capsule" fromto="-0.08 0 {h:.3f} 0.08 0 {h:.3f}" size="0.015" rgba="{_rgba(dark)}"/>')
    elif o.shape == "box":
        box((0, 0, h / 2), (hx, hy, h / 2))
    else:
        cyl((0, 0, h / 2), r, h / 2)
    return g


# Appearance palettes for people (RGB 0..255).
SKIN = [(255, 220, 180), (230, 185, 140), (190, 140, 100), (140, 95, 60), (95, 65, 45)]
HAIR = [(30, 25, 20), (80, 50, 30), (160, 120, 60), (200, 180, 120), (120, 120, 120)]
CLOTHES = [(200, 40, 40), (40, 80, 170), (30, 130, 60), (220, 200, 60), (90, 90, 95), (240, 240, 240),
           (30, 30, 35), (150, 80, 160), (230, 120, 40), (90, 60, 40), (60, 160, 180), (180, 160, 130)]


def person_body(name: str, rng: np.random.Generator) -> tuple[str, float]:
    """A mocap person (legs, hips, torso, arms, head, hair) with hinged limbs; returns (xml, height)."""
    height = float(rng.uniform(1.5, 1.92))
    s = height / 1.75
    skin = SKIN[rng.integers(len(SKIN))]
    hair = HAIR[rng.integers(len(HAIR))]
    shirt = CLOTHES[rng.integers(len(CLOTHES))]
    trousers = CLOTHES[rng.integers(len(CLOTHES))]
    hip, leg, shoulder = 0.92 * s, 0.88 * s, 1.42 * s
    parts = [f'<body name="{name}" mocap="true">']
    for side, y in (("l", 0.085 * s), ("r", -0.085 * s)):  # legs touch: no see-through gap between them
        parts.append(f'<body name="{name}_leg_{side}" pos="0 {y:.3f} {hip:.3f}"><joint name="{name}_hip_{side}" type="hinge" axis="0 1 0"/>'
                     f'<geom type="capsule" fromto="0 0 0 0 0 {-leg + 0.06:.3f}" size="{0.085 * s:.3f}" rgba="{_rgba(trousers)}"/>'
                     f'<geom type="box" pos="0.05 0 {-leg + 0.04:.3f}" size="{0.12 * s:.3f} {0.05 * s:.3f} 0.04" rgba="0.1 0.1 0.1 1"/></body>')
    parts.append(f'<geom type="ellipsoid" pos="0 0 {hip:.3f}" size="{0.12 * s:.3f} {0.18 * s:.3f} {0.12 * s:.3f}" rgba="{_rgba(trousers)}"/>')
    parts.append(f'<geom type="ellipsoid" pos="0 0 {1.2 * s:.3f}" size="{0.13 * s:.3f} {0.21 * s:.3f} {0.28 * s:.3f}" rgba="{_rgba(shirt)}"/>')
    for side, y in (("l", 0.25 * s), ("r", -0.25 * s)):
        parts.append(f'<body name="{name}_arm_{side}" pos="0 {y:.3f} {shoulder:.3f}"><joint name="{name}_shoulder_{side}" type="hinge" axis="0 1 0"/>'
                     f'<geom type="capsule" fromto="0 0 0 0 0 {-0.3 * s:.3f}" size="{0.05 * s:.3f}" rgba="{_rgba(shirt)}"/>'
                     f'<geom type="capsule" fromto="0 0 {-0.3 * s:.3f} 0 0 {-0.56 * s:.3f}" size="{0.04 * s:.3f}" rgba="{_rgba(skin)}"/></body>')
    parts.append(f'<geom type="capsule" fromto="0 0 {1.45 * s:.3f} 0 0 {1.55 * s:.3f}" size="{0.05 * s:.3f}" rgba="{_rgba(skin)}"/>')
    parts.append(f'<geom type="sphere" pos="0.01 0 {1.63 * s:.3f}" size="{0.11 * s:.3f}" rgba="{_rgba(skin)}"/>')
    parts.append(f'<geom type="sphere" pos="-0.025 0 {1.67 * s:.3f}" size="{0.11 * s:.3f}" rgba="{_rgba(hair)}"/>')
    parts.append("</body>")
    return "".join(parts), height


def robot_body(name: str, cam: CameraConfig, radius: float) -> str:
    """A Turtlebot 2-like stack (base, two plates on posts) with the RGB-D camera on a mast."""
    p = math.radians(cam.pitch_deg)
    x, y, z = cam.mount_xyz
    g = [f'<body name="{name}" mocap="true">',
         f'<geom type="cylinder" pos="0 0 0.06" size="{radius:.3f} 0.05" rgba="0.15 0.15 0.15 1"/>',
         f'<geom type="cylinder" pos="0 0 0.2" size="{radius - 0.01:.3f} 0.005" rgba="0.3 0.3 0.3 1"/>',
         f'<geom type="cylinder" pos="0 0 0.34" size="{radius - 0.01:.3f} 0.005" rgba="0.3 0.3 0.3 1"/>']
    for a in (0.5, 2.6, 4.0):
        g.append(f'<geom type="cylinder" pos="{0.14 * math.cos(a):.3f} {0.14 * math.sin(a):.3f} 0.2" size="0.01 0.14" rgba="0.7 0.7 0.7 1"/>')
    g.append(f'<geom type="box" pos="{x - 0.03:.3f} {y:.3f} {z:.3f}" size="0.02 0.09 0.02" rgba="0.1 0.1 0.1 1"/>')
    g.append(f'<camera name="{name}_camera" pos="{x:.3f} {y:.3f} {z:.3f}" '
             f'xyaxes="0 -1 0 {math.sin(p):.6f} 0 {math.cos(p):.6f}" fovy="{cam.fovy_deg:.4f}"/>')
    g.append("</body>")
    return "".join(g)


class WorldModel:
    """The MJCF model of a world and the map from geoms to instances."""

    def __init__(self, world: World, n_people: int, n_robots: int, camera: CameraConfig = CameraConfig(),
                 robot_radius: float = 0.18, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.world, self.camera = world, camera
        m = world.map
        xmin, ymin, xmax, ymax = m.bounds
        res = m.resolution
        H = world.wall_height
        body = [f'<geom name="floor" type="plane" pos="{(xmin + xmax) / 2} {(ymin + ymax) / 2} 0" '
                f'size="{(xmax - xmin) / 2 + 5} {(ymax - ymin) / 2 + 5} 0.1" rgba="{_rgba(world.floor_color)}"/>']
        for i, f in enumerate(world.floors):
            x0, y0, x1, y1 = f.rect
            body.append(f'<geom name="floorpatch_{i}" type="box" pos="{(x0 + x1) / 2:.3f} {(y0 + y1) / 2:.3f} 0.004" '
                        f'size="{(x1 - x0) / 2:.3f} {(y1 - y0) / 2:.3f} 0.004" rgba="{_rgba(f.color)}"/>')
        for i, (r0, r1, c0, c1) in enumerate(wall_boxes(m.blocked)):
            cx, cy = xmin + (c0 + c1) / 2 * res, ymin + (r0 + r1) / 2 * res
            body.append(f'<geom name="wall_{i}" type="box" pos="{cx:.3f} {cy:.3f} {H / 2:.3f}" '
                        f'size="{(c1 - c0) / 2 * res:.4f} {(r1 - r0) / 2 * res:.4f} {H / 2:.3f}" rgba="{_rgba(world.wall_color)}"/>')
        for o in world.objects:
            x, y, yaw = o.pose
            body.append(f'<body name="obj:{o.id}" pos="{x:.3f} {y:.3f} 0" euler="0 0 {yaw:.5f}">'
                        + "".join(object_geoms(o)) + "</body>")
        self.person_heights = []
        for i in range(n_people):
            xml, h = person_body(f"person_{i}", rng)
            body.append(xml)
            self.person_heights.append(h)
        for r in range(n_robots):
            body.append(robot_body(f"robot_{r}", camera, robot_radius))
        cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
        xml = f"""<mujoco model="{world.name}">
  <compiler angle="radian"/>
  <option timestep="0.05" gravity="0 0 0"/>
  <visual>
    <global offwidth="{max(640, camera.width)}" offheight="{max(480, camera.height)}"/>
    <!-- software GL (llvmpipe) pays per triangle and per sample: coarse tessellation, no MSAA -->
    <quality shadowsize="0" offsamples="0" numslices="12" numstacks="8" numquads="1"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0 0 0"/>
    <map znear="0.01" zfar="50"/>
  </visual>
  <statistic extent="1" center="{cx} {cy} 1"/>
  <worldbody>
    <light name="sun" directional="true" pos="{cx} {cy} 30" dir="-0.3 -0.2 -1" diffuse="0.55 0.55 0.52" castshadow="false"/>
    {''.join(body)}
  </worldbody>
</mujoco>"""
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        mj = self.model
        # Metric near/far planes: znear/zfar are fractions of the extent, which is 1 here.
        mj.vis.map.znear, mj.vis.map.zfar = 0.02, 100.0
        # geom -> instance id; instance table id -> (COCO label, world id). 0 = background (floor, walls, robots).
        self.instance_labels: dict[int, tuple[str, str]] = {}
        self.geom_instance = np.zeros(mj.ngeom, np.int32)
        body_instance = np.zeros(mj.nbody, np.int32)
        next_id = 1
        for o in world.objects:
            bid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, f"obj:{o.id}")
            body_instance[bid] = next_id
            self.instance_labels[next_id] = (o.label, o.id)
            next_id += 1
        self.first_person_instance = next_id
        self.person_mocap, self.robot_mocap = [], []
        for i in range(n_people):
            bid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, f"person_{i}")
            self.person_mocap.append(mj.body_mocapid[bid])
            body_instance[bid] = next_id
            self.instance_labels[next_id] = ("person", f"person/{i}")
            next_id += 1
        for r in range(n_robots):
            self.robot_mocap.append(mj.body_mocapid[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, f"robot_{r}")])
        # limbs are child bodies: give them their root's instance
        root = mj.body_rootid
        self.geom_instance = body_instance[root[mj.geom_bodyid]].astype(np.int32)
        self.person_joints = np.array([[mj.jnt_qposadr[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, f"person_{i}_{j}")]
                                        for j in ("hip_l", "hip_r", "shoulder_l", "shoulder_r")] for i in range(n_people)],
                                      np.int64).reshape(n_people, 4)
        self.camera_ids = [mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_CAMERA, f"robot_{r}_camera") for r in range(n_robots)]
        self._phase = np.zeros(n_people)
        self._yaw = np.zeros(n_people)

    def set_state(self, robot_poses: np.ndarray, people: np.ndarray, dt: float = 0.0):
        """Place robots (R, 3) and people (N, 5: x, y, vx, vy, r); swing limbs with walking speed."""
        d = self.data
        for r, mid in enumerate(self.robot_mocap):
            x, y, yaw = robot_poses[r]
            d.mocap_pos[mid] = (x, y, 0.0)
            d.mocap_quat[mid] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        n = len(self.person_mocap)
        if n:
            speed = np.hypot(people[:n, 2], people[:n, 3])
            heading = np.arctan2(people[:n, 3], people[:n, 2])
            # Face the walking direction; keep the last heading when standing still.
            self._yaw = np.where(speed > 0.1, heading, self._yaw)
            self._phase += 2 * np.pi * speed * dt / 1.4  # one gait cycle per ~1.4 m
            swing = 0.45 * np.minimum(speed / 1.2, 1.0) * np.sin(self._phase)
            for i, mid in enumerate(self.person_mocap):
                d.mocap_pos[mid] = (people[i, 0], people[i, 1], 0.0)
                d.mocap_quat[mid] = (math.cos(self._yaw[i] / 2), 0.0, 0.0, math.sin(self._yaw[i] / 2))
            q = self.person_joints
            d.qpos[q[:, 0]] = swing
            d.qpos[q[:, 1]] = -swing
            d.qpos[q[:, 2]] = -0.8 * swing
            d.qpos[q[:, 3]] = 0.8 * swing
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)  # camera poses are computed here, not in mj_kinematics


class Camera:
    """Offscreen renderer: colour, metric depth and instance ids from one robot's camera."""

    def __init__(self, wm: WorldModel):
        self.wm = wm
        cam = wm.camera
        self.width, self.height = cam.width, cam.height
        self._gl = mujoco.GLContext(self.width, self.height)
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(wm.model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(wm.model, maxgeom=wm.model.ngeom + 100)
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._rgb = np.empty((self.height, self.width, 3), np.uint8)
        self._seg = np.empty((self.height, self.width, 3), np.uint8)
        self._depth = np.empty((self.height, self.width), np.float32)
        self._seg_lut = None
        self._seg_lut_n = -1
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
            self._scene.flags[flag] = False

    def render(self, robot: int = 0, exclude_robot_instances: bool = True):
        """(color (H,W,3) uint8, depth (H,W) float32 m with 0 = no return, instances (H,W) int32)."""
        wm, m = self.wm, self.wm.model
        self._gl.make_current()
        self._cam.fixedcamid = wm.camera_ids[robot]
        mujoco.mjv_updateScene(m, wm.data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._ctx)
        color = np.flipud(self._rgb).copy()
        # Segmentation pass: flat id colours; its depth buffer is the same geometry's depth.
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._seg, self._depth, self._rect, self._ctx)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = False
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
        segid = (self._seg[..., 0].astype(np.int32) | (self._seg[..., 1].astype(np.int32) << 8)
                 | (self._seg[..., 2].astype(np.int32) << 16))
        instances = np.flipud(self._lut()[np.minimum(segid, self._scene.ngeom)])
        depth = np.flipud(self._linear_depth(self._depth))
        depth = np.where((depth > 0) & (depth < wm.camera.depth_max), depth, 0.0).astype(np.float32)
        return color, depth, np.ascontiguousarray(instances)

    def _lut(self) -> np.ndarray:
        """segid -> instance id. The scene's geom order only changes if its geom count does."""
        n = self._scene.ngeom
        if self._seg_lut_n != n:
            lut = np.zeros(n + 1, np.int32)
            for g in self._scene.geoms[:n]:
                if g.segid >= 0 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                    lut[g.segid + 1] = self.wm.geom_instance[g.objid]
            self._seg_lut, self._seg_lut_n = lut, n
        return self._seg_lut

    def _linear_depth(self, z: np.ndarray) -> np.ndarray:
        # Same conversion as mujoco.Renderer (reverse-Z float depth buffer -> metres along the optical axis).
        m = self.wm.model
        near = np.float32(m.vis.map.znear * m.stat.extent)
        far = np.float32(m.vis.map.zfar * m.stat.extent)
        c = -(far + near) / (far - near)
        d = -(np.float32(2) * far * near) / (far - near)
        c = np.float32(-0.5) * c - np.float32(0.5)
        d = np.float32(-0.5) * d
        with np.errstate(divide="ignore"):
            out = d / (z.astype(np.float64) + c)
        # far plane (cleared buffer) -> no return
        return np.where(z <= 0, 0.0, out)

    def close(self):
        if self._gl is not None:
            self._gl.free()
            self._gl = None
