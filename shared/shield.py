"""A laser safety shield for the RL policy: track what moves in the scan, veto actions that meet it.

The policy infers how fast a person comes from three scans (0.2 s); a child who ignores the robot
and runs at it at 1.4 m/s is the campus' main cause of collisions. The shield, in the spirit of the
hybrid control of Fan et al. (2020), the follow-up of Long et al. (2018), keeps the policy's action
unless that action, held for `horizon` seconds while every tracked mover keeps its velocity, would
bring the robot within `margin` of one. Then it takes the candidate action closest to the policy's
that stays clear of movers and of the scan's static points, or, if none does, the one that meets a
mover latest. It uses the laser and odometry only, so it runs on the robot as in the simulator.

    shield = LaserShield(n_robots, layout.beam_angles(), ShieldConfig())
    shield.observe(scans, poses)                  # each new scan (N, beams), odometry poses (N, 3)
    act = shield.filter(policy_act, vel)          # each control step: (N, 2) actions, velocities
    shield.reset(done)                            # robots whose episodes start afresh
    shield.interventions                          # (N,) steps each robot's action was replaced

Tracking: the scan is cut into clusters at range jumps; a cluster narrower than `max_width` that
bulges towards the laser (`min_bulge`; a flat one is a piece of wall) is a candidate person, placed
at its points' mean pushed back by its half width. Clusters are matched
to tracks (greedy nearest within `gate`) in the odometry frame, so the robot's own motion does not
read as theirs, and an alpha-beta filter smooths position and velocity. A track out of sight of the
laser (behind a 180-degree scan) coasts for `coast` seconds; one that should be in sight but is
not is dropped after `lost` seconds. Given a rear laser's beams after the front one's, so that
the angles go once round (`full_circle`), the shield sees all round: the campus' children who
caught the robot up from behind, and most people who walk into it in a crowd blind to it, are in
view (fourteenth session, models/policy/HISTORY.md). Lasers off the robot's centre leave a strip
beside it that neither sees: given those beams (`observe`'s blind), a track there coasts too.

Prediction: movers keep their velocity, or, with a `forecaster` (shared.forecast, experimental: it
made the shield no safer, models/forecast/REPORT.md), each of their likely learnt paths is checked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ShieldConfig:
    horizon: float = 2.5  # s an action is held in the check
    dt: float = 0.1  # s, the control period
    margin: float = 0.1  # m edge to edge that an action must keep from every mover
    static_margin: float = 0.03  # m from the scan's other points, for a replacement action
    min_speed: float = 0.3  # m/s: slower tracks are left to the policy
    min_age: int = 3  # scans a track needs before it counts (its velocity has settled)
    # A person who has walked and now goes slower than `hesitant_speed` is arriving or waiting: they
    # may set off anew in any direction (0: off, movers keep their velocity whatever their speed).
    # Their predicted body grows at `spread` m/s of look-ahead, up to `spread_max`. Tried and not
    # adopted (thirteenth session): it held the robot up and it collided no less.
    hesitant_speed: float = 0.0
    # a track has walked once it is this far from where it settled: a net displacement, which one noisy
    # velocity sample (a pose correction, a body passing in front of a bin) does not make
    walk_distance: float = 0.5  # m
    spread: float = 1.0
    spread_max: float = 0.3
    max_width: float = 0.8  # m: wider clusters are walls or furniture
    # a body bulges towards the laser; a flat cluster is a piece of wall or furniture, whose visible
    # part slides as the robot moves and reads as a mover: it must bulge this fraction of its width
    min_bulge: float = 0.1  # (a whole body: 0.38; 0 takes every narrow cluster, as before the thirteenth session)
    split: float = 0.15  # m range jump between neighbouring beams that ends a cluster
    # with a static map (LaserShield's static_map): returns this close to a mapped wall or object
    # belong to it, and a cluster of them is no person (0: the map is not used). Tried at 0.1 and not
    # adopted (fourteenth session): campus 98.2% / 1.5% against 98.2% / 1.3% without
    map_tolerance: float = 0.0
    gate: float = 0.4  # m a cluster may be from a track's prediction to continue it
    alpha: float = 0.5  # alpha-beta filter gains
    beta: float = 0.2
    coast: float = 1.5  # s a track out of the laser's view is kept
    lost: float = 0.3  # s a track in view but unmatched is kept
    range_max: float = 6.0
    # the robot (Turtlebot 2 as simulated)
    radius: float = 0.18
    v_max: float = 0.7
    w_max: float = 1.8
    a_max: float = 1.0
    alpha_max: float = 3.0
    # candidate actions besides the policy's: a grid of v x w
    n_v: int = 5
    n_w: int = 9


def rotation(th: float) -> np.ndarray:
    c, s = np.cos(th), np.sin(th)
    return np.array([[c, -s], [s, c]])


def full_circle(angles: np.ndarray) -> bool:
    """Whether beam angles, counter-clockwise at an even spacing, go once round the robot."""
    step = np.diff(np.asarray(angles, np.float64))
    return len(step) > 0 and bool(np.all(np.abs(step - step[0]) < 1e-3 * abs(step[0]))) \
        and abs((len(step) + 1) * step[0] - 2 * np.pi) < 0.5 * abs(step[0])


class _Tracks:
    """One robot's tracked clusters, in its odometry frame."""

    def __init__(self, history: int = 1, next_id: int = 0):
        self.pose = np.zeros(3)  # robot in the odometry frame, at the last scan
        self.blind: np.ndarray | None = None  # the last scan's beams that cannot see next to the robot
        self.points = np.zeros((0, 2))  # the last scan's returns (robot frame)
        self.label = np.zeros(0, np.int64)  # each point's person cluster (-1: none)
        self.cluster_track = np.zeros(0, np.int64)  # each person cluster's track
        self.pos = np.zeros((0, 2))
        self.vel = np.zeros((0, 2))
        self.radius = np.zeros(0)
        self.age = np.zeros(0, np.int64)
        self.unseen = np.zeros(0)
        self.walked = np.zeros(0, bool)  # has gone walk_distance from where it settled
        self.origin = np.zeros((0, 2))  # where each track settled (min_age scans)
        self.ids = np.zeros(0, np.int64)  # each track's own number, never reused (the navigator names tracks by it)
        self.next_id = next_id
        self.hist = np.zeros((0, history, 2))  # each track's last positions, oldest first (for a forecaster)


class LaserShield:
    def __init__(self, n: int, beam_angles: np.ndarray, config: ShieldConfig = ShieldConfig(), forecaster=None,
                 static_map=None):
        """forecaster: a shared.forecast.Forecaster to predict the movers' paths (None: their velocity);
        static_map: per robot, a function from points (P, 2) in its odometry frame to their distance
        (m) from the static map's walls and objects (used where config.map_tolerance > 0)."""
        self.cfg = c = config
        self.forecaster = forecaster
        self.static_map = static_map if c.map_tolerance > 0 else None
        self.angles = np.asarray(beam_angles, np.float64)
        # a scan that closes the circle (a rear laser's beams after the front one's): nothing is out of
        # view, and a body on the seam between its last and first beams is one cluster
        self.all_round = full_circle(self.angles)
        self.half_fov = np.inf if self.all_round else float(np.abs(self.angles).max())
        self.dirs = np.stack([np.cos(self.angles), np.sin(self.angles)], 1)
        self.times = np.arange(1, int(round(c.horizon / c.dt)) + 1) * c.dt  # (H,) look-ahead of each step
        v, w = np.meshgrid(np.linspace(0.0, c.v_max, c.n_v), np.linspace(-c.w_max, c.w_max, c.n_w))
        self.grid = np.stack([v.ravel(), w.ravel()], 1)
        if forecaster is not None and forecaster.h != len(self.times):
            raise ValueError(f"the forecaster looks {forecaster.h} steps ahead, the shield {len(self.times)}")
        self.history = forecaster.length if forecaster is not None else 1
        self.tracks = [_Tracks(self.history) for _ in range(n)]
        self.interventions = np.zeros(n, np.int64)
        self.plan = np.full((n, 2), np.nan)  # each robot's replacement action while it lasts (nan: none)
        self.decision = np.zeros(n, np.int64)  # each robot's last step: 0 no mover, 1 policy clear, 2 replaced, 3 no action clear

    # -- perception --------------------------------------------------------------------------
    def clusters(self, scan: np.ndarray, on_map: np.ndarray | None = None):
        """(points (P, 2) robot frame, person centres (K, 2), radii (K,), cluster of each point (P,), -1: wide).
        on_map: (beams,) which returns belong to the static map (none of them make a person)."""
        c = self.cfg
        scan = np.asarray(scan, np.float64)
        dirs = self.dirs
        on_map = np.zeros(len(scan), bool) if on_map is None else on_map
        if self.all_round:  # start the circle where a cluster ends (a miss or a range jump), not on the seam
            ends = np.nonzero((scan >= c.range_max - 1e-3) | (np.abs(scan - np.roll(scan, 1)) > c.split))[0]
            if len(ends):
                scan, dirs, on_map = np.roll(scan, -ends[0]), np.roll(dirs, -ends[0], 0), np.roll(on_map, -ends[0])
        idx = np.nonzero(scan < c.range_max - 1e-3)[0]
        pts = scan[idx, None] * dirs[idx]
        if len(idx) == 0:
            return pts, np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64)
        mapped = on_map[idx]
        cuts = np.nonzero((np.diff(idx) > 1) | (np.abs(np.diff(scan[idx])) > c.split) | (np.diff(mapped) != 0))[0] + 1
        label = np.full(len(idx), -1, np.int64)
        centres, radii = [], []
        for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(idx)]):
            seg = pts[lo:hi]
            width = float(np.linalg.norm(seg[-1] - seg[0]))
            if hi - lo < 2 or width > c.max_width or mapped[lo] or \
                    (c.min_bulge > 0 and self._bulge(seg, width) < c.min_bulge * width):
                continue
            rad = float(np.clip(width / 2, 0.1, 0.3))
            m = seg.mean(0)
            label[lo:hi] = len(centres)
            centres.append(m + m / max(np.linalg.norm(m), 1e-9) * rad)  # the body's centre is behind its surface
            radii.append(rad)
        return pts, np.array(centres).reshape(-1, 2), np.array(radii), label

    @staticmethod
    def _bulge(seg: np.ndarray, width: float) -> float:
        """How far a cluster's points come out of its chord towards the laser (m)."""
        chord = seg[-1] - seg[0]
        normal = np.array([-chord[1], chord[0]]) / max(width, 1e-9)
        if seg[0] @ normal > 0:
            normal = -normal  # point it at the laser, at the origin
        return float(((seg - seg[0]) @ normal).max())

    def _update(self, t: _Tracks, centres_robot: np.ndarray, radii: np.ndarray, dt: float) -> np.ndarray:
        """Match the scan's person clusters to tracks; returns each cluster's track index."""
        c = self.cfg
        R, o = rotation(t.pose[2]), t.pose[:2]
        z = centres_robot @ R.T + o
        pred = t.pos + t.vel * dt
        match = np.full(len(z), -1, np.int64)
        if len(z) and len(pred):
            d = np.linalg.norm(z[:, None] - pred[None], axis=-1)
            for k in np.argsort(d, axis=None):
                i, j = divmod(int(k), len(pred))
                if d[i, j] > c.gate:
                    break
                if match[i] < 0 and j not in match:
                    match[i] = j
        seen = np.zeros(len(pred), bool)
        seen[match[match >= 0]] = True
        t.pos, t.unseen = pred, t.unseen + dt
        for i, j in enumerate(match):
            if j >= 0:
                resid = z[i] - pred[j]
                t.pos[j] = pred[j] + c.alpha * resid
                t.vel[j] = t.vel[j] + c.beta * resid / dt
                t.radius[j], t.unseen[j] = radii[i], 0.0
                t.age[j] += 1
        t.origin = np.where((t.age < c.min_age)[:, None], t.pos, t.origin)
        t.walked |= (t.age >= c.min_age) & (np.hypot(*(t.pos - t.origin).T) >= c.walk_distance)
        # drop what should be in view and is not, or has been out of view too long
        rel = (t.pos - o) @ R
        bearing = np.arctan2(rel[:, 1], rel[:, 0])
        in_view = (np.abs(bearing) < self.half_fov) & (np.hypot(*rel.T) < c.range_max)
        if t.blind is not None and len(bearing):  # ... and not beside the robot where no laser sees
            beam = np.abs((self.angles[None, :] - bearing[:, None] + np.pi) % (2 * np.pi) - np.pi).argmin(1)
            in_view &= ~t.blind[beam]
        keep = seen | (t.unseen <= np.where(in_view, c.lost, c.coast))
        remap = np.append(np.cumsum(keep) - 1, -1)  # old index -> new; index -1 (no match) stays -1
        match = remap[match]
        hist = np.concatenate([t.hist[:, 1:], t.pos[:, None]], 1)
        t.pos, t.vel, t.radius, t.age, t.unseen = t.pos[keep], t.vel[keep], t.radius[keep], t.age[keep], t.unseen[keep]
        t.walked, t.origin, t.ids = t.walked[keep], t.origin[keep], t.ids[keep]
        new = np.nonzero(match < 0)[0]
        t.hist = np.concatenate([hist[keep], np.repeat(z[new, None], self.history, 1)])
        match[new] = len(t.pos) + np.arange(len(new))
        t.pos = np.concatenate([t.pos, z[new]])
        t.vel = np.concatenate([t.vel, np.zeros((len(new), 2))])
        t.radius = np.concatenate([t.radius, radii[new]])
        t.age = np.concatenate([t.age, np.ones(len(new), np.int64)])
        t.unseen = np.concatenate([t.unseen, np.zeros(len(new))])
        t.walked = np.concatenate([t.walked, np.zeros(len(new), bool)])
        t.origin = np.concatenate([t.origin, z[new]])
        t.ids = np.concatenate([t.ids, t.next_id + np.arange(len(new))])
        t.next_id += len(new)
        return match

    def settled(self, i: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Robot i's tracks that have lasted `min_age` scans: (ids (K,), positions (K, 2) and
        velocities (K, 2) in its odometry frame, whether each has walked (K,))."""
        t = self.tracks[i]
        ok = t.age >= self.cfg.min_age
        return t.ids[ok], t.pos[ok], t.vel[ok], t.walked[ok]

    # -- control -----------------------------------------------------------------------------
    def _rollout(self, cands: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """(C, H, 2) robot positions, in its current frame, under each held command from velocity vel."""
        c, k = self.cfg, self.times
        # a held command is reached at the acceleration limits, then kept
        v = vel[0] + np.clip(cands[:, :1] - vel[0], -c.a_max * k, c.a_max * k)  # (C, H)
        w = vel[1] + np.clip(cands[:, 1:] - vel[1], -c.alpha_max * k, c.alpha_max * k)
        th = np.cumsum(w * c.dt, axis=1)
        mid = th - 0.5 * w * c.dt
        return np.stack([np.cumsum(v * np.cos(mid) * c.dt, axis=1), np.cumsum(v * np.sin(mid) * c.dt, axis=1)], -1)

    def _check(self, paths, future, radius):
        """Per candidate: the first step within margin of a mover (H: none), and the least gap.
        future: (H, M, 2) the movers' predicted positions, radius (M,) or, growing, (H, M)."""
        c = self.cfg
        gap = np.linalg.norm(paths[:, :, None] - future[None], axis=-1) - c.radius - radius  # (C, H, M)
        bad = gap.min(2) < c.margin
        return np.where(bad.any(1), bad.argmax(1), paths.shape[1]), gap.min((1, 2))

    def _movers(self, i: int):
        """Robot i's movers in its frame: predicted positions (H, M, 2), radii (M,) or (H, M), and the
        scan's points that are not movers (P, 2); None while nothing moves. Tracks of 3 scans at
        0.3 m/s or more, kept at their velocity, and hesitant ones (ShieldConfig.hesitant_speed)."""
        c, t = self.cfg, self.tracks[i]
        speed = np.hypot(*t.vel.T)
        settled = t.age >= c.min_age
        hesitant = settled & t.walked & (speed < c.hesitant_speed)
        moving = (settled & (speed >= c.min_speed)) | hesitant
        if not moving.any():
            return None
        R = rotation(t.pose[2])
        static = t.points[~np.isin(t.label, np.nonzero(moving[t.cluster_track])[0])]
        if self.forecaster is None:
            mp, mv = (t.pos[moving] - t.pose[:2]) @ R, t.vel[moving] @ R  # into the robot frame
            spread = np.minimum(c.spread * self.times, c.spread_max)[:, None] * hesitant[moving]  # (H, M)
            return mp[None] + mv[None] * self.times[:, None, None], t.radius[moving] + spread, static
        # a young track has no history yet: walk it back along its velocity
        back = t.pos[moving, None] - t.vel[moving, None] * (c.dt * np.arange(self.history)[::-1])[None, :, None]
        hist = np.where((t.age[moving] >= self.history)[:, None, None], t.hist[moving], back)
        paths, prob = self.forecaster.predict(hist)  # (M, K, H, 2), (M, K)
        likely = prob >= self.forecaster.min_prob
        future = (paths[likely] - t.pose[:2]) @ R  # (M', H, 2): every likely path is a mover of its own
        return future.transpose(1, 0, 2), np.repeat(t.radius[moving], likely.sum(1)), static

    def observe(self, scans: np.ndarray, poses: np.ndarray, dt: float | None = None,
                blind: np.ndarray | None = None) -> None:
        """A new scan per robot, (N, beams), taken at odometry poses (N, 3) x, y, yaw; dt since the last.
        blind (N, beams): the beams that cannot see the stretch next to the robot (a laser mounted off
        the centre, shared/scans.py): a track there is out of view, and coasts."""
        c = self.cfg
        dt = c.dt if dt is None else dt
        for i, t in enumerate(self.tracks):
            t.pose = np.asarray(poses[i], np.float64)
            t.blind = None if blind is None else np.asarray(blind[i], bool)
            on_map = None
            if self.static_map is not None:  # each return in the odometry frame, against the map
                xy = np.asarray(scans[i], np.float64)[:, None] * self.dirs @ rotation(t.pose[2]).T + t.pose[:2]
                on_map = self.static_map[i](xy) < c.map_tolerance
            t.points, centres, radii, t.label = self.clusters(scans[i], on_map)
            t.cluster_track = self._update(t, centres, radii, dt)

    def filter(self, actions: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """The actions (N, 2) to execute from velocities vel (N, 2): the policy's, or a replacement
        where the policy's would meet a mover."""
        c = self.cfg
        vel, actions = np.asarray(vel, np.float64), np.asarray(actions, np.float64)
        out = actions.copy()
        for i in range(len(self.tracks)):
            self.decision[i] = 0
            movers = self._movers(i)
            if movers is None:
                self.plan[i] = np.nan
                continue
            future, radius, static = movers
            # the policy's action first, then the replacement chosen last step (kept while it stays clear:
            # re-choosing every step would dither between sides), then the grid
            plan = self.plan[i:i + 1] if not np.isnan(self.plan[i, 0]) else actions[i:i + 1]
            cands = np.concatenate([actions[i:i + 1], plan, self.grid])
            paths = self._rollout(cands, vel[i])
            first, least = self._check(paths, future, radius)
            H = paths.shape[1]
            self.decision[i] = 1
            if first[0] == H:
                self.plan[i] = np.nan
                continue  # the policy's action stays clear
            # the scan's points that are not movers: a replacement must not drive into them
            static = static[np.hypot(*static.T) < c.v_max * c.horizon + c.radius + 0.3][::3]  # ~3 cm apart at 2 m

            def clear_of_static(idx):
                if not len(static):
                    return np.ones(len(idx), bool)
                gap = np.linalg.norm(paths[idx][:, :, None] - static[None, None], axis=-1).min((1, 2)) - c.radius
                return gap >= c.static_margin

            safe = np.nonzero(first == H)[0]
            safe = safe[clear_of_static(safe)]  # checked only where needed: the costly part
            if 1 in safe:
                k = 1
                self.decision[i] = 2
            elif len(safe):
                d = ((cands[safe, 0] - actions[i, 0]) / c.v_max) ** 2 + ((cands[safe, 1] - actions[i, 1]) / c.w_max) ** 2
                k = int(safe[np.argmin(d)])
                self.decision[i] = 2
            else:  # nothing stays clear: meet the mover as late, then as far, as possible
                ok = clear_of_static(np.arange(len(cands)))
                score = first + np.minimum(least, 1.0) / 2.0
                k = int(np.argmax(np.where(ok if ok.any() else True, score, -np.inf)))
                self.decision[i] = 3
            out[i] = self.plan[i] = cands[k]
            self.interventions[i] += k != 0
        return out

    def reset(self, idx=None) -> None:
        """Forget the tracks of robots idx (all if None): their episodes start afresh."""
        for i in range(len(self.tracks)) if idx is None else np.nonzero(np.asarray(idx, bool))[0]:
            self.tracks[i] = _Tracks(self.history, next_id=self.tracks[i].next_id)  # ids stay unique
            self.plan[i] = np.nan
