"""Controllers (waypoint + last three scans + velocity -> (v, w)) and the safety supervisor.

`Controller.command(scans, goal, velocity)`:
  scans     (3, beams) float ranges, oldest first (beam 0 at angle_min, counter-clockwise)
  goal      (x, y) of the next A* waypoint in the robot frame (x forward, y left), metres
  velocity  (v, w) now
The default is `PolicyController`, the RL policy (shared.policy, numpy only); `PursuitController`
is a small heading controller that slows for what the laser sees ahead. Both drive behind the
laser safety shield (`Shielded`: shared/shield.py), which the navigator feeds every scan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from shared import messages as m
from shared.policy import Policy, within_reach
from shared.shield import LaserShield, ShieldConfig, full_circle

POLICY_PATH = Path(__file__).resolve().parents[2] / "models" / "policy" / "policy.npz"


@dataclass
class LaserGeometry:
    angle_min: float = -math.pi / 2
    angle_increment: float = math.pi / 511
    range_max: float = 6.0

    def angles(self, beams: int) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(beams)


class Controller(Protocol):
    waypoint_distance: float  # m along the A* path to the waypoint it is given

    def command(self, scans: np.ndarray, goal: tuple[float, float],
                velocity: tuple[float, float]) -> tuple[float, float]: ...

    def hold(self, velocity: tuple[float, float]) -> tuple[float, float]:
        """Stand still: (0, 0), unless that would be run into (the shield's nearest clear action)."""


@dataclass
class PursuitConfig:
    v_max: float = 0.5
    w_max: float = 1.5
    k_heading: float = 2.0  # w = k·heading error
    turn_in_place: float = 1.0  # rad: beyond this heading error, rotate without driving
    slow_radius: float = 0.5  # m: slow down when the waypoint is this close
    clear_gain: float = 0.8  # v <= gain·(clearance ahead - stop distance)
    stop_distance: float = 0.35  # m from the laser (the base centre)
    corridor: float = 0.22  # m: half-width of the swept corridor checked ahead (robot radius + margin)
    waypoint_distance: float = 0.6  # m along the A* path: close, so that it tracks the path's bends


class Shielded:
    """The laser safety shield (shared/shield.py) as part of a controller: it tracks movers scan by
    scan (`observe_scan`, fed by the navigator) and vetoes an action that would meet one within its
    look-ahead, putting the nearest clear action in its place (`shielded`). With a rear laser that
    completes the front one to a full circle it sees all round. Without `veto` it only tracks: the
    navigator's zones round laser tracks still follow people, and every action stands."""

    shield_config: ShieldConfig | None = None  # None: no shield
    veto: bool = True
    shield: LaserShield | None = None  # made for the first scan's beams, remade when they change
    front: np.ndarray | None = None  # the front laser's beam angles, from its last scan

    def rear_scan_problem(self, laser: LaserGeometry, beams: int) -> str | None:
        """Why a laser looking back cannot complete the front one to a full circle (None: it can, or
        no front scan has come yet: observe_scan checks again)."""
        if self.front is not None and not full_circle(np.concatenate([self.front, laser.angles(beams)])):
            return (f"its {beams} beams from {math.degrees(laser.angle_min):.1f} deg do not go on round the back "
                    f"from the front laser's last beam at its spacing")
        return None

    def observe_scan(self, ranges: np.ndarray, laser: LaserGeometry, pose: tuple[float, float, float], dt: float,
                     rear: m.LaserScan | None = None, blind: np.ndarray | None = None,
                     rear_blind: np.ndarray | None = None) -> None:
        """Every accepted scan (the real one, without zones drawn in, read from the centre) with its
        geometry and the odometry pose it was taken at, and the rear laser's scan taken with it, if
        any; blind, rear_blind: their beams that cannot see next to the robot (shared/scans.py
        `blind`; None: all can). The shield starts afresh when the beams change (a rear laser comes
        or goes)."""
        if self.shield_config is None:
            return
        self.front = angles = laser.angles(len(ranges))
        scan = np.asarray(ranges)
        unseen = np.zeros(len(scan), bool) if blind is None else blind
        if rear is not None:
            back = LaserGeometry(rear.angle_min, rear.angle_increment, rear.range_max)
            if self.rear_scan_problem(back, len(rear.ranges)) is None:
                angles = np.concatenate([angles, back.angles(len(rear.ranges))])
                scan = np.concatenate([scan, np.asarray(rear.ranges, np.float32)])
                unseen = np.concatenate([unseen, np.zeros(len(rear.ranges), bool) if rear_blind is None else rear_blind])
        if self.shield is None or not np.array_equal(angles, self.shield.angles):
            self.shield = LaserShield(1, angles, replace(self.shield_config, range_max=laser.range_max))
        self.shield.observe(scan[None], np.asarray(pose, np.float64)[None], dt, blind=unseen[None] if unseen.any() else None)

    def shielded(self, v: float, w: float, velocity) -> tuple[float, float]:
        if self.shield is not None and self.veto:
            v, w = self.shield.filter(np.array([[v, w]]), np.array([velocity], np.float64))[0]
        return float(v), float(w)

    def hold(self, velocity) -> tuple[float, float]:
        return self.shielded(0.0, 0.0, velocity)


class PursuitController(Shielded):
    """Turn towards the waypoint, drive when facing it, and never faster than the free space in
    the robot's swept corridor allows (the laser sees what the costmap may not yet know); behind
    the shield (`shield=True`), which sees the movers coming; without it, its tracking only."""

    def __init__(self, config: PursuitConfig = PursuitConfig(), laser: LaserGeometry = LaserGeometry(),
                 shield: bool = True):
        self.config, self.laser = config, laser
        self.waypoint_distance = config.waypoint_distance
        # its replacement actions stay within the pursuit's own speed limits
        self.shield_config, self.veto = ShieldConfig(v_max=config.v_max, w_max=config.w_max), shield

    def command(self, scans, goal, velocity):
        return self.shielded(*self.pursue(scans, goal), velocity)

    def pursue(self, scans, goal) -> tuple[float, float]:
        cfg = self.config
        gx, gy = goal
        dist = math.hypot(gx, gy)
        if dist < 1e-3:
            return 0.0, 0.0
        heading = math.atan2(gy, gx)
        w = float(np.clip(cfg.k_heading * heading, -cfg.w_max, cfg.w_max))
        if abs(heading) > cfg.turn_in_place:
            return 0.0, w
        v = cfg.v_max * math.cos(heading) * min(1.0, dist / cfg.slow_radius)
        ahead = corridor_clearance(np.asarray(scans)[-1], self.laser, cfg.corridor)
        v = min(v, max(0.0, cfg.clear_gain * (ahead - cfg.stop_distance)))
        return float(max(v, 0.0)), w


def draw_discs(ranges: np.ndarray, pose, laser: LaserGeometry, discs, standoff: float = 0.0) -> np.ndarray:
    """The scan with every constraint disc (x, y, a) in the map frame drawn in as a solid obstacle,
    so that a controller that only avoids what its laser sees also keeps out of the zones. A disc
    the robot is already inside is left out (every beam would end at once). With a standoff, a disc
    is drawn no nearer than that to the robot's centre: it shrinks, and goes once its centre is that
    near."""
    r = np.asarray(ranges, np.float32)
    d = np.asarray(discs, np.float64).reshape(-1, 3)
    if not len(d):
        return r
    dist = np.hypot(d[:, 0] - pose[0], d[:, 1] - pose[1])
    d = np.concatenate([d[:, :2], np.minimum(d[:, 2:], dist[:, None] - standoff)], 1)[dist > d[:, 2]]
    d = d[d[:, 2] > 0]
    ox, oy = d[:, 0:1] - pose[0], d[:, 1:2] - pose[1]
    a = pose[2] + laser.angles(len(r))[None, :]
    along = ox * np.cos(a) + oy * np.sin(a)  # (discs, beams): the ray parameter nearest each centre
    disc = along ** 2 - (ox ** 2 + oy ** 2 - d[:, 2:3] ** 2)
    hit = (disc >= 0) & (along > 0)
    t = np.where(hit, along - np.sqrt(np.maximum(disc, 0.0)), np.inf).min(0) if len(d) else np.inf
    return np.fmin(r, t).astype(np.float32)  # fmin: a beam that read nan still shows the zone


def corridor_clearance(ranges: np.ndarray, laser: LaserGeometry, half_width: float) -> float:
    """Distance ahead to the nearest laser return inside the corridor |y| <= half_width, x > 0."""
    r = np.asarray(ranges, np.float64)
    a = laser.angles(len(r))
    x, y = r * np.cos(a), r * np.sin(a)
    hit = (x > 0) & (np.abs(y) <= half_width) & (r < laser.range_max - 1e-3)
    return float(x[hit].min()) if hit.any() else laser.range_max


class PolicyController(Shielded):
    """The RL collision-avoidance policy (Long et al.) as a Controller, behind the shield; numpy
    inference only. `policy`: weights already loaded (shared.policy.Policy), in place of `path`."""

    zones_in_scan = True  # it sees constraint zones only as obstacles drawn into its scans
    # ... no nearer than this (m): a person walking up carries their zone onto the robot, and a
    # wall drawn at its body stops the policy, which turns on the spot (seventeenth session: the cafe)
    zone_standoff = 0.9
    # Trained on goals 3-30 m away and, in the worlds, on carrots 2.5 m down a route: a waypoint at
    # 0.6 m reads to it as "almost there" and it dawdles; at 1.2 m it still follows the A* bends.
    waypoint_distance = 1.2

    def __init__(self, path: str | Path = POLICY_PATH, shield: bool = True, policy=None):
        self.policy = policy or Policy.load(str(path))
        layout = self.policy.layout
        self.shield_config, self.veto = ShieldConfig(v_max=layout.v_max, w_max=layout.w_max), shield

    @property
    def frames(self) -> int:
        """How many scans the policy stacks (the navigator keeps as many)."""
        return self.policy.layout.frames

    def scan_problem(self, laser: LaserGeometry, beams: int) -> str | None:
        """Why this laser is not the one the policy was trained with (None: it is)."""
        return self.policy.layout.scan_problem(laser.angle_min, laser.angle_increment, beams, laser.range_max)

    @property
    def beam_grid(self) -> tuple[float, float, int]:
        """The beams the policy reads (first angle, increment, beams): any laser that looks along
        them is read onto them (shared/scans.py `centred`)."""
        a = self.policy.layout.beam_angles()
        return float(a[0]), float(a[1] - a[0]), len(a)

    def command(self, scans, goal, velocity):
        # The policy's own layout (from its npz): normalised 3-scan stack, polar goal, scaled velocity.
        layout = self.policy.layout
        scan = layout.normalise_scan(np.asarray(scans, np.float32)[-layout.frames:])[None]
        polar = (math.hypot(*goal), math.atan2(goal[1], goal[0]))
        # slowed where the waypoint lies inside its turning circle (within 0.78 m: the path's end, at
        # the goal or at the edge of a zone over it), which the network alone circles at full speed.
        # It cost arrivals among the cafe's crowd until the robot could arrive at a zone's edge
        # (nineteenth session: 24 of 30 against 28; thirty-second: 30 against 29, and quicker)
        v, w = (float(x) for x in within_reach(self.policy.mean(scan, layout.other(polar, velocity)), *polar,
                                                layout.w_max)[0])
        return self.shielded(v, w, velocity)


def make_controller(kind: str = "policy") -> Controller:
    """'policy', 'pursuit', or 'auto' (the policy when its weights exist, else pursuit)."""
    if kind == "policy" or (kind == "auto" and POLICY_PATH.exists()):
        return PolicyController()
    if kind in ("pursuit", "auto"):
        return PursuitController()
    raise ValueError(f"controller {kind!r}: use policy, pursuit or auto")


# -- the safety supervisor ---------------------------------------------------------------------


@dataclass
class SupervisorConfig:
    stop_distance: float = 0.30  # m: a return this close in the front sector stops forward motion
    front_half_angle: float = math.radians(40)
    scan_timeout: float = 0.5  # s
    odom_timeout: float = 0.5  # s
    constraints_slow_after: float = 3.0  # s without a constraints message while the task has some
    constraints_stop_after: float = 6.0
    slow_factor: float = 0.4


@dataclass
class Verdict:
    scale: float  # multiply v by this (0: no forward motion)
    allow_turn: bool  # w passes (turning in place cannot hit anything: the base is round)
    reason: str = ""  # a stable phrase (no numbers), so a Status only changes when the reason does

    @property
    def ok(self) -> bool:
        return self.scale >= 1.0


class SafetySupervisor:
    """The last word before cmd_vel: stop on stale inputs, no task, an obstacle in front, or
    constraints that have gone stale while the task has constraints."""

    def __init__(self, config: SupervisorConfig = SupervisorConfig(), laser: LaserGeometry = LaserGeometry()):
        self.config, self.laser = config, laser

    def check(self, now: float, *, task_active: bool, scan: np.ndarray | None, scan_stamp: float | None,
              odom_stamp: float | None, has_constraints: bool, constraints_stamp: float | None,
              pose_lost: str = "") -> Verdict:
        """`pose_lost`: why the localizer says it has lost the robot ("" while it tracks it, or with none)."""
        cfg = self.config
        if not task_active:
            return Verdict(0.0, False, "no active task")
        # Inputs are stamped no later than they came, so a stamp ahead of now is a clock that stepped
        # back: how old the input is cannot be told, and it counts as stale.
        if scan is None or scan_stamp is None or abs(now - scan_stamp) > cfg.scan_timeout:
            return Verdict(0.0, False, "scan stale" if scan_stamp is not None else "no scan yet")
        if pose_lost:  # the pose held is a wrong one, not only an old one: not even a turn on it
            return Verdict(0.0, False, pose_lost)  # (before staleness: the localizer sends no pose then)
        if odom_stamp is None or abs(now - odom_stamp) > cfg.odom_timeout:
            return Verdict(0.0, False, "odometry stale" if odom_stamp is not None else "no odometry yet")
        if has_constraints:
            age = math.inf if constraints_stamp is None else now - constraints_stamp
            age = math.inf if age < -cfg.scan_timeout else age
            if age > cfg.constraints_stop_after:
                return Verdict(0.0, True, "constraints stale: turning in place only")
            if age > cfg.constraints_slow_after:
                return Verdict(cfg.slow_factor, True, "constraints stale: slowing")
        r = np.asarray(scan, np.float64)
        r = np.where(np.isnan(r), 0.0, r)  # an invalid return may hide anything: treat it as too close
        a = (self.laser.angles(len(r)) + np.pi) % (2 * np.pi) - np.pi  # a grid may run past pi (a laser turned round)
        front = np.abs(a) <= cfg.front_half_angle
        if not front.any():  # no beam looks ahead (an empty scan, a broken geometry): nothing says it is clear
            return Verdict(0.0, True, "no laser beam ahead")
        near = float(r[front].min())
        if near < cfg.stop_distance:
            return Verdict(0.0, True, "obstacle in front")
        return Verdict(1.0, True, "")

    @staticmethod
    def apply(verdict: Verdict, v: float, w: float) -> tuple[float, float]:
        if not (math.isfinite(v) and math.isfinite(w)):
            return 0.0, 0.0  # a controller fault never reaches the base
        return v * min(1.0, verdict.scale), (w if verdict.allow_turn else 0.0)
