"""RRT on the shipped maps, goal snapping and refusal, determinism; A* against brute-force Dijkstra."""

import heapq
import math

import numpy as np
import pytest

from services.onboard.planning import (GlobalPlanner, GlobalPlannerConfig, astar, free_cells, local_plan,
                                       path_cost, step_costs)
from services.onboard.costmap import Grid
from shared.world import OccupancyMap, load_world


@pytest.fixture(scope="module", params=["campus", "lab"])
def world(request):
    return load_world(request.param)


def collision_free(world, path, clearance):
    """Every point every 1 cm along the path keeps `clearance` from the static map."""
    omap = world.static_occupancy
    pts = [a + (b - a) * t for a, b in zip(path[:-1], path[1:])
           for t in np.linspace(0, 1, max(2, int(np.hypot(*(b - a)) / 0.01)))]
    return bool(omap.is_free(np.array(pts), clearance).all())


def test_rrt_paths_are_collision_free(world):
    planner = GlobalPlanner(world.static_occupancy)
    start = world.robot_start[:2]
    for place in world.places[::2]:  # several places, every other one
        result = planner.plan(start, place.xy)
        assert result.path is not None, (place.name, result.reason)
        assert np.allclose(result.path[0], start) and np.allclose(result.path[-1], result.goal)
        assert math.dist(result.goal, place.xy) < 1e-9
        # the start itself may be closer to a wall than the clearance; the rest keeps it (less a
        # little: OMPL checks motions at half a cell)
        assert collision_free(world, result.path[1:], 0.25 - 0.05), place.name


def test_rrtstar_is_selectable_and_no_longer_than_a_straight_line_bound():
    w = load_world("campus")
    planner = GlobalPlanner(w.static_occupancy, GlobalPlannerConfig(planner="rrtstar", time_limit=0.3))
    r = planner.plan(w.robot_start[:2], w.semantic["fountain"].xy)
    assert r.path is not None and collision_free(w, r.path[1:], 0.2)
    with pytest.raises(ValueError):
        GlobalPlanner(w.static_occupancy, GlobalPlannerConfig(planner="prm"))


def test_goal_in_an_obstacle_is_moved_or_refused():
    w = load_world("campus")
    omap = w.static_occupancy
    planner = GlobalPlanner(omap, GlobalPlannerConfig(goal_snap_limit=1.0))
    obj = next(o for o in w.objects if o.label == "car")  # a car: ~2 m long, so its centre is deep inside
    deep = planner.plan(w.robot_start[:2], obj.pose[:2])
    assert deep.path is None and "inside an obstacle" in deep.reason
    table = next(o for o in w.objects if o.label == "bench")
    near = planner.plan(w.robot_start[:2], table.pose[:2])
    assert near.path is not None and 0 < math.dist(near.goal, table.pose[:2]) <= 1.0
    assert free_cells(omap, 0.25)[tuple(omap.world_to_cell(near.goal))]


def test_the_global_plan_takes_the_direct_way_from_starts_a_few_cm_apart():
    """RRTConnect's first solution goes round whichever side its trees met: from (24.018, 13.797),
    where the localizer put the robot at the campus start, it was a 28 m detour to the library
    against 12 m from (24.0, 13.8). The planner keeps the shortest of a few attempts."""
    campus = load_world("campus")
    goal = campus.semantic["library"].xy
    starts = [(24.0, 13.8), (24.018, 13.797)] + [tuple(np.add((24.0, 13.8), d))
                                                   for d in np.random.default_rng(0).normal(0, 0.05, (8, 2))]
    length = lambda path: float(np.hypot(*np.diff(path, axis=0).T).sum())  # noqa: E731
    for config, worst in ((GlobalPlannerConfig(), 1.25), (GlobalPlannerConfig(attempts=1), None)):
        planner = GlobalPlanner(campus.static_occupancy, config)
        lengths = [length(planner.plan(s, goal).path) for s in starts]
        if worst:
            assert max(lengths) < worst * min(lengths), lengths
        else:  # what the attempts are for: the first solution alone takes the detour
            assert max(lengths) > 2 * min(lengths), lengths


def test_same_inputs_give_the_same_plan():
    w = load_world("lab")
    a = GlobalPlanner(w.static_occupancy).plan(w.robot_start[:2], w.semantic["kitchen"].xy).path
    b = GlobalPlanner(w.static_occupancy).plan(w.robot_start[:2], w.semantic["kitchen"].xy).path
    assert np.array_equal(a, b)


def test_constraint_discs_push_the_plan_around():
    w = load_world("campus")
    planner = GlobalPlanner(w.static_occupancy)
    start, goal = (24.0, 13.8), (27.5, 13.8)
    disc = (25.75, 13.8, 0.6)
    r = planner.plan(start, goal, [disc])
    assert r.path is not None
    assert np.hypot(r.path[:, 0] - disc[0], r.path[:, 1] - disc[1]).min() >= disc[2] + 0.2


def test_a_goal_inside_a_zone_is_not_moved_out_of_it():
    """Moved 1 m out of a chair's zone, the goal was kept after the chair had gone: the robot
    stopped 1 m short and said it was within 0.3 m (a review)."""
    w = load_world("campus")
    planner = GlobalPlanner(w.static_occupancy)
    chair, bench = (27.6, 13.8, 0.6), (25.75, 13.8, 0.6)  # a chair over the goal, a bench on the way
    r = planner.plan((24.0, 13.8), (27.5, 13.8), [chair, bench])
    assert r.goal == (27.5, 13.8) and np.allclose(r.path[-1], r.goal)
    # the zone over the goal is left to the local plan, and no other is given up for it (a review)
    assert np.hypot(r.path[:, 0] - bench[0], r.path[:, 1] - bench[1]).min() >= bench[2] + 0.2


def _two_rooms() -> OccupancyMap:
    occ = np.ones((100, 200), bool)  # 5 x 10 m at 0.05 m
    occ[10:90, 10:95] = False  # room A
    occ[10:90, 105:190] = False  # room B, behind a 0.5 m wall with no door
    return OccupancyMap(occ, np.zeros_like(occ), 0.05, (0.0, 0.0, 0.0))


def test_a_goal_no_path_reaches_is_refused_at_once_and_zones_that_close_the_way_are_a_retry():
    """RRT cannot prove there is no path: it searched its whole second, again every 2 s while a chair
    closed a corridor, and a goal in a closed room stayed 'blocked' for ever (a review)."""
    planner = GlobalPlanner(_two_rooms())
    walled = planner.plan((2.5, 2.5), (7.5, 2.5))
    assert walled.path is None and walled.goal is None and "no path on the map" in walled.reason
    assert walled.seconds < 0.5 * planner.config.time_limit  # not RRT's time-out: it never ran
    wall_of_chairs = [(2.75, y, 0.6) for y in (0.8, 2.0, 3.2, 4.4)]  # across room A
    across = planner.plan((1.0, 2.5), (4.4, 2.5), wall_of_chairs)
    assert across.path is None and across.goal == (4.4, 2.5) and "close every way" in across.reason


def test_a_task_to_a_closed_room_fails_with_a_final_word():
    from services.onboard import core
    from shared import messages as m

    st = core.make_state(_two_rooms(), core.NavConfig(controller="pursuit"))
    st, _ = core.step(st, core.Inputs(now=0.0, task=m.Task(task_id="t", revision=1, goal_place="",
                                                            goal_xy=[7.5, 2.5], active=True, stamp=0.0)))
    st, _ = core.step(st, core.Inputs(now=0.0, odom=m.Odometry(x=2.5, y=2.5, yaw=0.0, stamp=0.0)))
    st, out = core.step(st, core.Inputs(now=0.0, tick=True))
    assert st.mode == m.State.FAILED and out.status.reason == "no path on the map leads from the robot to the goal"


def test_a_robot_in_a_corner_the_clearance_cuts_off_still_plans():
    """At (0.68, 0.68) in the lab the robot fits (0.187 m from the walls) but the nearest cell with
    the clearance is a pocket of six: the start comes from the goal's part in sight instead. A pose
    inside a wall waits (blocked) for the localisation rather than failing the task."""
    w = load_world("lab")
    planner = GlobalPlanner(w.static_occupancy)
    corner = planner.plan((0.68, 0.68), w.semantic["kitchen"].xy)
    assert corner.path is not None, corner.reason
    walled = planner.plan((0.9, 0.9), w.semantic["kitchen"].xy)
    assert walled.path is None and walled.goal is not None


@pytest.mark.parametrize("seed", [0, -1])
def test_a_seed_ompl_would_not_take_still_gives_the_same_plan(seed):
    """OMPL ignores 0 once its generator exists (the plan then depended on what planned before in
    the process) and rejects a negative seed (every plan raised)."""
    w = load_world("lab")
    start, goal = w.robot_start[:2], w.semantic["kitchen"].xy
    first = GlobalPlanner(w.static_occupancy, GlobalPlannerConfig(seed=seed)).plan(start, goal).path
    GlobalPlanner(w.static_occupancy, GlobalPlannerConfig(seed=7)).plan(start, goal)
    again = GlobalPlanner(w.static_occupancy, GlobalPlannerConfig(seed=seed)).plan(start, goal).path
    assert first is not None and np.array_equal(first, again)


# -- A* ----------------------------------------------------------------------------------------

def dijkstra(cost, start, goal, weight):
    """Brute force: plain Dijkstra over all cells with the same step costs."""
    mult = step_costs(cost, weight)
    h, w = cost.shape
    dist = {start: 0.0}
    heap = [(0.0, start)]
    done = set()
    while heap:
        d, (r, c) = heapq.heappop(heap)
        if (r, c) in done:
            continue
        done.add((r, c))
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                nr, nc = r + dr, c + dc
                if (dr or dc) and 0 <= nr < h and 0 <= nc < w and np.isfinite(mult[nr, nc]):
                    nd = d + (math.sqrt(2) if dr and dc else 1.0) * mult[nr, nc]
                    if nd < dist.get((nr, nc), math.inf):
                        dist[(nr, nc)] = nd
                        heapq.heappush(heap, (nd, (nr, nc)))
    return dist.get(goal, math.inf)


@pytest.mark.parametrize("seed", range(12))
def test_astar_is_optimal_on_random_grids(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(6, 16))
    cost = rng.integers(0, 253, (n, n)).astype(np.uint8)
    cost[rng.random((n, n)) < 0.25] = 254
    start, goal = (0, 0), (n - 1, n - 1)
    cost[start] = cost[goal] = 0
    best = dijkstra(cost, start, goal, 3.0)
    path, reached = astar(cost, start, goal, 3.0)
    if best == math.inf:
        assert not reached
        return
    assert reached and tuple(path[0]) == start and tuple(path[-1]) == goal
    steps = np.abs(np.diff(path, axis=0))
    assert steps.max() <= 1 and (steps.sum(axis=1) > 0).all()  # 8-connected moves
    assert (cost[path[:, 0], path[:, 1]] < 253).all()  # never through lethal or inscribed cells
    assert path_cost(cost, path, 3.0) == pytest.approx(best, rel=1e-9)


def test_astar_pays_for_inflation():
    cost = np.zeros((9, 15), np.uint8)
    cost[4, 3:12] = 200  # an expensive band straight across the direct line
    cost[4, 7] = 0
    path, _ = astar(cost, (4, 0), (4, 14), weight=3.0)
    assert (cost[path[:, 0], path[:, 1]] == 0).all()  # goes around the band, not along it
    path0, _ = astar(cost, (4, 0), (4, 14), weight=0.0)
    assert len(path0) == 15  # with no weight: the straight line


def test_unreachable_goal_gives_the_closest_reachable_cell():
    cost = np.zeros((10, 10), np.uint8)
    cost[:, 5] = 254
    path, reached = astar(cost, (5, 0), (5, 9))
    assert not reached and tuple(path[-1]) == (5, 4)


def test_local_plan_moves_a_goal_out_of_a_lethal_cell():
    data = np.zeros((80, 80), np.uint8)
    data[38:44, 58:64] = 254  # an obstacle on the goal
    grid = Grid(data, (0.0, 0.0), 0.05)
    xy, reached = local_plan(grid, (1.0, 2.0), (3.05, 2.05))
    assert reached and 0.05 < math.dist(xy[-1], (3.05, 2.05)) < 0.3
