"""snhi simulator core: worlds in 2-D (laser, crowd, collisions) and 3-D (MuJoCo RGB-D camera)."""
import os

# MuJoCo picks its GL backend at import time; headless machines need EGL (or osmesa).
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from .laser import LaserConfig  # noqa: E402
from .robot import RobotConfig  # noqa: E402
from .crowd import CrowdConfig  # noqa: E402
from .simulation import RGBD, CameraConfig, SimConfig, Simulation  # noqa: E402

__all__ = ["Simulation", "SimConfig", "RGBD", "CameraConfig", "LaserConfig", "RobotConfig", "CrowdConfig"]
