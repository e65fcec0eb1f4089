"""Route guidance: geodesic distance fields, carrots, and the VecEnv's guided world scenarios."""

import numpy as np
import pytest

from services.sim.routes import _MOVES, RouteMap, _path_lengths
from services.sim.vec_env import VecEnv, VecEnvConfig
from shared.world import distance_field, load_world


def _room(walls: list[tuple[slice, slice]], size=(40, 40), res=0.05):
    """A walled-in square room of `size` fine cells with extra wall blocks; its RouteMap (0.2 m cells)."""
    blocked = np.zeros(size, bool)
    blocked[0, :] = blocked[-1, :] = blocked[:, 0] = blocked[:, -1] = True
    for w in walls:
        blocked[w] = True
    return RouteMap(distance_field(blocked, res), res, (0.0, 0.0), clearance=0.1)


def test_open_room_distances_are_octile():
    rm = _room([])
    f = rm.field((1.1, 1.1))  # a cell centre
    # from 3 cells right and 1 up: one diagonal and two straight moves of 0.2 m
    assert f.remaining((1.1 + 0.6, 1.1 + 0.2)) == pytest.approx(0.2 * (2 + np.sqrt(2)))
    assert f.remaining((1.1, 1.1)) == 0.0


def test_wall_makes_the_route_go_round():
    # a wall across the middle of the room (x = 1.0 m) with a gap at the top
    rm = _room([(slice(0, 32), slice(19, 21))])
    goal, start = np.array([1.5, 0.5]), np.array([0.5, 0.5])
    f = rm.field(goal)
    assert f.remaining(start) > 2 * np.hypot(*(goal - start))  # up to the gap and down again
    c = f.carrot(start, 1.0)
    assert c[1] > start[1] + 0.4  # the carrot leads up towards the gap, not through the wall
    assert np.hypot(*(c - start)) <= 1.0 + 1e-9


def test_carrot_is_the_goal_when_close_and_visible():
    f = _room([]).field((1.0, 1.0))
    assert np.allclose(f.carrot((1.5, 1.2), 2.5), (1.0, 1.0))


def test_goals_that_share_a_cell_keep_their_own_carrots():
    """The distance field is cached per goal cell; the goal is not (nineteenth session: a goal took
    the end point of an earlier goal in its cell, so one run's carrots hung on another's goals)."""
    rm = _room([])
    first, second = rm.field((1.02, 1.02)), rm.field((1.17, 1.17))  # one 0.2 m cell
    assert first.dist is second.dist  # computed once
    assert np.allclose(first.carrot((1.6, 1.3), 2.5), (1.02, 1.02))
    assert np.allclose(second.carrot((1.6, 1.3), 2.5), (1.17, 1.17))
    assert np.allclose(rm.field((1.02, 1.02)).carrot((1.6, 1.3), 2.5), (1.02, 1.02))


def _sweep_every_cell(free, goal_cell):
    """The reference: Bellman-Ford relaxing every cell in each sweep until nothing changes."""
    h, w = free.shape
    dist = np.full((h, w), np.inf)
    dist[goal_cell] = 0.0
    while True:
        pad = np.pad(dist, 1, constant_values=np.inf)
        best = dist.copy()
        for dr, dc, step in _MOVES:
            np.minimum(best, pad[1 + dr:1 + dr + h, 1 + dc:1 + dc + w] + step, out=best)
        best[~free] = np.inf
        if np.array_equal(best, dist):
            return dist
        dist = best


def test_frontier_path_lengths_equal_every_cell_sweeps_to_the_last_bit():
    """Relaxing only the frontier must give the very lengths of the full sweeps, not merely close ones:
    a last-bit change moves a carrot, and one moved carrot redraws every later episode of its scene."""
    occ = load_world("campus").static_occupancy
    free = RouteMap(occ.distance_field(), occ.resolution, occ.origin, clearance=0.28).free
    free[40:60, 100] = False  # and a region cut off from the rest
    free[40, 100:120] = free[60, 100:121] = free[40:60, 120] = False
    cells = np.argwhere(free)
    for goal in cells[np.random.default_rng(3).integers(len(cells), size=3)].tolist() + [[50, 110]]:
        expected = _sweep_every_cell(free, tuple(goal))
        assert np.array_equal(_path_lengths(free, tuple(goal)), expected)


@pytest.mark.parametrize("world", ["campus", "lab"])
def test_following_carrots_reaches_random_goals(world):
    w = load_world(world)
    occ = w.static_occupancy
    rm = RouteMap(occ.distance_field(), occ.resolution, occ.origin, clearance=0.28)
    cells = w.map.cell_to_world(np.argwhere(w.reachable_mask(0.33)))
    rng = np.random.default_rng(1)
    for _ in range(5):
        a, b = cells[rng.integers(len(cells), size=2)]
        f = rm.field(b)
        p, walked = a.copy(), 0.0
        while np.hypot(*(b - p)) > 0.3 and walked < 3 * f.remaining(a) + 5:
            d = f.carrot(p, 2.5) - p
            step = min(0.1, np.hypot(*d))
            p, walked = p + d / max(np.hypot(*d), 1e-9) * step, walked + step
        assert np.hypot(*(b - p)) <= 0.3, (a, b, p)


def test_guided_world_scenario_shows_carrots_and_scores_the_real_goal():
    env = VecEnv(VecEnvConfig(scenario="lab", num_robots=4, route_lookahead=2.0, max_steps=50))
    obs = env.reset(seed=3)
    assert (obs["goal"][:, 0] <= 2.0 + 1e-5).all()  # what the robots see is never beyond the look-ahead
    far = np.hypot(*(env.goal - env.poses[:, :2]).T) > 2.5
    assert far.any() and not np.allclose(env.target[far], env.goal[far])
    for _ in range(30):
        obs, rew, term, trunc, infos = env.step(np.zeros((4, 2)))  # standing still: no arrival, no progress
        assert not term.any() and np.allclose(rew, 0.0)


def test_people_can_be_made_blind_to_the_robot():
    env = VecEnv(VecEnvConfig(scenario="circle_crossing", num_robots=2, people=5, people_see_robot=False))
    env.reset(seed=0)
    assert all(not s.crowd.reacts.any() for s in env.scenes)
    for _ in range(60):  # circle-crossing resets rebuild the crowd; it stays blind
        env.step(np.full((2, 2), [0.7, 0.0]))
    assert all(not s.crowd.reacts.any() for s in env.scenes)
    assert all(s.crowd.reacts.all() for s in VecEnv(VecEnvConfig(scenario="circle_crossing", num_robots=2)).scenes)
