"""The localizer's filter fed straight from a Simulation, for the evaluations that run without zenoh.

It is fed as `snhi localize` is by `snhi sim --wheel-odometry`: the wheel odometry (which drifts)
and the front and rear scans of one instant, and it says what the node would publish: the map
pose (the newest correction composed with the wheel odometry), or nothing while it is lost (the
node's rule, services/localizer/lost.py). Lost, it searches the whole map as the node does
(services/localizer/relocate.py).
"""

from __future__ import annotations

import math

from services.localizer.lost import LostCheck, LostRule
from services.localizer.mcl import Mcl, MclConfig
from services.localizer.relocate import RELOCATE_AFTER, Relocator
from services.sim.laser import LaserConfig
from services.sim.simulation import Simulation
from shared.poses import compose
from shared.scans import Rays, rays


def scan_rays(sim: Simulation, use_rear: bool = True) -> Rays:
    """The readings of this instant: the front laser's, with the rear one's where `use_rear` and the
    simulator has one (only behind a 180-degree front laser)."""
    readings = rays(sim.laser_scan())
    if use_rear and has_rear(sim.config.laser):
        readings += rays(sim.laser_scan(rear=True))
    return readings


def has_rear(laser: LaserConfig) -> bool:
    return abs(laser.fov - math.pi) < 1e-9


class SimulatedLocalizer:
    def __init__(self, sim: Simulation, config: MclConfig = MclConfig(), seed: int = 0, use_rear: bool = True,
                 lost: LostRule = LostRule(), relocate_after: float = RELOCATE_AFTER):
        self.sim, self.use_rear, self.check = sim, use_rear, LostCheck(lost)
        self.mcl = Mcl(sim.world.static_occupancy, config, seed=seed)
        self.relocator = Relocator(self.mcl, relocate_after, lost)
        self.mcl.reset(sim.robot_pose)  # the world's start, as the node's default
        self.update()  # the first scan is always matched: from it on there is a correction

    def wheel_pose(self) -> tuple[float, float, float]:
        o = self.sim.odometry()
        return o["x"], o["y"], o["yaw"]

    def update(self) -> bool:
        """One scan instant: the filter given the wheel odometry and the scans taken now. False when
        the robot had not moved enough for an update (the correction holds). Lost, it searches at
        every scan, as the node does."""
        readings = scan_rays(self.sim, self.use_rear)
        moved = self.mcl.update(self.wheel_pose(), readings, search=self.lost)
        self.check.judge(self.mcl.spread(), self.mcl.see_through(self.pose(), readings))
        answer = self.relocator.step(self.sim.time, self.check.tracking, readings, self.wheel_pose())
        if answer is not None and answer.pose is not None:  # started again there, as the node's start_at
            self.mcl.reset(answer.pose, *self.relocator.start_sigma)
            self.check.reset()
            self.relocator.reset()
            self.mcl.update(self.wheel_pose(), readings)  # (the node weighs it at its next scan)
        return moved

    @property
    def lost(self) -> bool:
        return not self.check.tracking

    def pose(self) -> tuple[float, float, float]:
        """The map pose the node would publish now (published only while not `lost`)."""
        return compose(self.mcl.correction(), self.wheel_pose())
