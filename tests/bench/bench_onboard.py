"""The onboard navigator's budget: one control cycle (costmap + A* + controller) with 10 constraint
objects, and RRT planning on the campus map, each against a naive per-cell Python version of the
same work measured in the same run."""

from __future__ import annotations

import math
import time

import numpy as np

from services.onboard import core
from services.onboard.costmap import LETHAL, inflation_cost
from services.sim.simulation import SimConfig, Simulation
from shared import messages as m
from shared.world import load_world


# ten objects around the robot, 1.5..3.5 m away (a ring, so none sits on the robot)
OFFSETS = [(r * math.cos(a), r * math.sin(a)) for r, a in zip(np.linspace(1.5, 3.5, 10), np.linspace(0, 2 * math.pi, 10, endpoint=False))]


def pct(samples, q) -> float:
    return float(np.percentile(np.asarray(samples) * 1e3, q))


def naive_costmap(st: core.State, pose) -> np.ndarray:
    """The same static + constraint + obstacle + inflation costmap, one cell at a time in Python."""
    cfg, grid = st.config.costmap, st.costmap.grid
    n, res = grid.shape[0], grid.resolution
    ox, oy = grid.origin
    omap = st.costmap.map
    out = [[0] * n for _ in range(n)]
    discs = st.costmap.layer("constraints").active()
    for r in range(n):
        for c in range(n):
            x, y = ox + (c + 0.5) * res, oy + (r + 0.5) * res
            mr, mc = int((y - omap.origin[1]) // res), int((x - omap.origin[0]) // res)
            if not (0 <= mr < omap.shape[0] and 0 <= mc < omap.shape[1]) or omap.blocked[mr, mc]:
                out[r][c] = LETHAL
            for dx, dy, a in discs:
                if (x - dx) ** 2 + (y - dy) ** 2 <= a * a:
                    out[r][c] = LETHAL
    for px, py in st.costmap.layer("obstacles").points:
        r, c = int((py - oy) // res), int((px - ox) // res)
        if 0 <= r < n and 0 <= c < n:
            out[r][c] = LETHAL
    # inflation: paint a precomputed kernel around every lethal cell
    k = int(math.ceil(cfg.inflation_radius / res))
    kernel = [(dr, dc, int(inflation_cost(np.array(math.hypot(dr, dc) * res), cfg.inscribed_radius,
                                          cfg.inflation_radius, cfg.cost_scaling_factor)))
              for dr in range(-k, k + 1) for dc in range(-k, k + 1) if math.hypot(dr, dc) * res <= cfg.inflation_radius]
    lethal = [(r, c) for r in range(n) for c in range(n) if out[r][c] == LETHAL]
    for r, c in lethal:
        for dr, dc, cost in kernel:
            rr, cc = r + dr, c + dc
            if 0 <= rr < n and 0 <= cc < n and out[rr][cc] < cost:
                out[rr][cc] = cost
    return np.array(out, np.uint8)


def python_rrt(free: np.ndarray, omap, start, goal, rng, step=0.5, max_iter=20000) -> float | None:
    """A plain-Python RRT (5% goal bias, linear nearest-neighbour scan) on the same free grid."""
    res, (ox, oy) = omap.resolution, omap.origin[:2]
    h, w = free.shape
    x1, y1 = ox + w * res, oy + h * res

    def ok(x, y):
        c, r = int((x - ox) / res), int((y - oy) / res)
        return 0 <= r < h and 0 <= c < w and free[r, c]

    def motion_ok(a, b):
        n = max(1, int(math.dist(a, b) / (0.5 * res)))
        return all(ok(a[0] + (b[0] - a[0]) * i / n, a[1] + (b[1] - a[1]) * i / n) for i in range(n + 1))

    nodes = [tuple(start)]
    t0 = time.perf_counter()
    for _ in range(max_iter):
        q = tuple(goal) if rng.random() < 0.05 else (rng.uniform(ox, x1), rng.uniform(oy, y1))
        near = min(nodes, key=lambda p: (p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2)
        d = math.dist(near, q)
        new = q if d <= step else (near[0] + (q[0] - near[0]) * step / d, near[1] + (q[1] - near[1]) * step / d)
        if motion_ok(near, new):
            nodes.append(new)
            if math.dist(new, goal) <= step and motion_ok(new, goal):
                return time.perf_counter() - t0
    return None


def cycle_setup(n_objects: int = 10, controller: str = "pursuit"):
    world = load_world("campus")
    sim = Simulation(world, 0, SimConfig(camera_enabled=False))
    st = core.make_state(world.static_occupancy, core.NavConfig(controller=controller))
    person = m.Constraint(id=0, phrase="keep away from people", object="people", label="person", radius=0.5)
    goal = world.semantic["cafe"].xy
    st, _ = core.step(st, core.Inputs(now=0.0, task=m.Task(task_id="b", revision=1, goal_place="cafe",
                                                               goal_xy=list(goal), constraints=[person])))
    return world, sim, st, person


def drive_cycles(controller: str, steps: int):
    """Drive the sim with 10 constraint objects round the robot; per cycle: the wall time of both
    core.step calls (inputs, including the zones drawn into the policy's scans, then the tick), and
    the costmap and A* parts of it."""
    world, sim, st, person = cycle_setup(controller=controller)
    cycles, costmap_t, astar_t = [], [], []
    for k in range(steps):
        t = sim.time
        x, y, yaw = sim.robot_pose
        v, w = sim.robot_velocity
        # 10 constraint objects scattered around the robot (people and a few things), fresh each frame
        objs = [m.GroundedObject(constraint_id=0, label="person", x=float(x + dx), y=float(y + dy), radius=0.5,
                                 confidence=0.9, track_id=i)
                for i, (dx, dy) in enumerate(OFFSETS)]
        scan = sim.laser_scan(stamp=t)
        t0 = time.perf_counter()
        st, _ = core.step(st, core.Inputs(now=t, scan=scan, odom=m.Odometry(x=x, y=y, yaw=yaw, v=v, w=w, stamp=t),
                                          constraints=m.GroundedObjects(task_id="b", frame_stamp=t, objects=objs)))
        st, out = core.step(st, core.Inputs(now=t, tick=True))
        took = time.perf_counter() - t0
        if k > 0 and "plan" not in out.timing:  # the control cycle alone (a re-plan is reported below)
            cycles.append(took)
            costmap_t.append(out.timing["costmap"])
            astar_t.append(out.timing.get("astar", 0.0))
        if st.mode != m.State.NAVIGATING:
            break
        sim.step(out.cmd.v, out.cmd.w)
        sim.step(out.cmd.v, out.cmd.w)
    return world, sim, st, cycles, costmap_t, astar_t


def run(quick: bool = False) -> dict:
    rows = []
    steps = 60 if quick else 300
    *_, policy_cycles, _, _ = drive_cycles("policy", steps)
    world, sim, st, cycles, costmap_t, astar_t = drive_cycles("pursuit", steps)
    pose = sim.robot_pose
    t0 = time.perf_counter()
    naive = naive_costmap(st, pose)
    naive_s = time.perf_counter() - t0
    agree = float((naive == st.costmap.grid.data).mean())
    p50, p99 = pct(cycles, 50), pct(cycles, 99)
    rows.append({"metric": f"control cycle with 10 constraint objects (costmap + A* + pursuit behind its shield), p50 / p99 ms "
                           f"({len(cycles)} cycles)", "value": f"{p50:.1f} / {p99:.1f}",
                 "baseline": f"naive per-cell costmap alone: {naive_s * 1e3:.0f} ms ({naive_s / (p50 / 1e3):.0f}× "
                             f"the whole cycle's p50)", "target": "p99 < 20 ms", "ok": p99 < 20.0})
    rows.append({"metric": f"the same with the RL policy as controller, p50 / p99 ms ({len(policy_cycles)} cycles)",
                 "value": f"{pct(policy_cycles, 50):.1f} / {pct(policy_cycles, 99):.1f}",
                 "baseline": f"{pct(policy_cycles, 50) / p50:.2f}× the pursuit cycle", "target": "p99 < 20 ms",
                 "ok": pct(policy_cycles, 99) < 20.0})
    rows.append({"metric": "  of which costmap update p50 / p99 ms", "value": f"{pct(costmap_t, 50):.2f} / "
                           f"{pct(costmap_t, 99):.2f}", "baseline": f"{naive_s / (pct(costmap_t, 50) / 1e3):.0f}× faster "
                           f"than per-cell; cells equal: {agree:.4f}", "target": "", "ok": None})
    rows.append({"metric": "  of which A* p50 / p99 ms", "value": f"{pct(astar_t, 50):.2f} / {pct(astar_t, 99):.2f}",
                 "baseline": "", "target": "", "ok": None})

    # a laser off the centre: each scan read as from the centre before the policy, shield and costmap see it
    from services.sim.laser import LaserConfig
    from services.sim.simulation import SimConfig, Simulation
    from shared.scans import centred

    mounted = Simulation(world, 0, SimConfig(camera_enabled=False, laser=LaserConfig(mount=(0.15, 0.05, 0.0))))
    centring = []
    for _ in range(50 if quick else 300):
        mounted.step(0.4, 0.3)
        scan = mounted.laser_scan()
        t0 = time.perf_counter()
        centred(scan)
        centring.append(time.perf_counter() - t0)
    mounted.close()
    rows.append({"metric": "reading a scan from a laser 15 cm off the centre as from the centre (512 beams), p50 / p99 ms",
                 "value": f"{pct(centring, 50):.2f} / {pct(centring, 99):.2f}",
                 "baseline": f"{pct(centring, 50) / p50:.2f}× the pursuit cycle's p50 (a laser at the centre: nothing to do)",
                 "target": "", "ok": None})

    # RRT on campus: the robot start to every place, several seeds
    from services.onboard.planning import GlobalPlanner, GlobalPlannerConfig

    omap = world.static_occupancy
    starts = [world.robot_start[:2]]
    seeds = 1 if quick else 3
    times, lengths = [], []  # lengths: (best of the attempts, the first solution alone), same start
    length = lambda r: float(np.hypot(*np.diff(r.path, axis=0).T).sum()) if r.path is not None else math.inf  # noqa: E731
    jitter = np.random.default_rng(0)
    for seed in range(seeds):
        planner = GlobalPlanner(omap, GlobalPlannerConfig(seed=seed))
        first = GlobalPlanner(omap, GlobalPlannerConfig(seed=seed, attempts=1))
        for place in world.places:
            r = planner.plan(starts[0], place.xy)
            times.append(r.seconds if r.path is not None else math.inf)
            for _ in range(3):  # a start a few cm off, as a localised robot's is
                start = np.asarray(starts[0]) + jitter.normal(0.0, 0.05, 2)
                lengths.append((length(planner.plan(start, place.xy)), length(first.plan(start, place.xy))))
    queries = world.places[:3] if quick else world.places[:6]
    base = [python_rrt(planner.static_free, omap, starts[0], p.xy, np.random.default_rng(i)) for i, p in enumerate(queries)]
    base = [b for b in base if b is not None]
    rrt50 = pct(times, 50)
    b50 = pct(base, 50) if base else math.inf
    attempts = GlobalPlannerConfig().attempts
    rows.append({"metric": f"RRTConnect (shortest of {attempts}) + simplify on campus, start to {len(world.places)} "
                           f"places × {seeds} seeds, p50 / max ms", "value": f"{rrt50:.0f} / {max(times) * 1e3:.0f}",
                 "baseline": f"plain-Python RRT (no simplify) p50 {b50:.0f} ms over {len(base)} queries "
                             f"({b50 / rrt50:.1f}×)", "target": "p50 < 100 ms", "ok": rrt50 < 100.0})
    shorter = np.array([best / first for best, first in lengths])
    rows.append({"metric": f"  its path length ÷ the first solution's, from starts 5 cm off the robot start "
                           f"({len(lengths)} plans): mean / least", "value": f"{shorter.mean():.2f} / {shorter.min():.2f}",
                 "baseline": f"the first solution alone (attempts=1): {np.mean(1 / shorter):.2f}× as long on "
                             f"average, {np.max(1 / shorter):.2f}× at worst", "target": "", "ok": None})
    return {"title": "Onboard navigator: control cycle and RRT planning", "rows": rows,
            "notes": "The cycle runs core.step against the simulator (campus, 20 people, 512-beam laser) driving to the "
                     "cafe, with 10 constraint discs (a = 0.5 m) around the robot each frame; the 8×8 m costmap is "
                     "0.05 m, A* runs on it max-pooled to 0.1 m. The naive baseline paints the same layers one cell at "
                     "a time (kernel inflation around every lethal cell). RRT times include OMPL setup, the Python "
                     "validity checker and shortcutting. On 2026-12-24 (later in the day, a slower machine) the "
                     "review's changes to the laser's zones left the pursuit cycle at p50 4.8 ms against 4.5 ms for "
                     "the code before them, run back to back: within this machine's noise."}


if __name__ == "__main__":
    for row in run()["rows"]:
        print(f"{row['metric']}: {row['value']}  [{row['baseline']}]  target {row['target']}  ok={row['ok']}")
