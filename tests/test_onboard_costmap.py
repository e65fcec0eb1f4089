"""Each costmap layer against grids computed by hand (brute force over cells, 20x20)."""

import math

import numpy as np
import pytest

from services.onboard.costmap import (INSCRIBED, LETHAL, CostmapConfig, Disc, LayeredCostmap, inflation_cost)
from shared.world import OccupancyMap

RES = 0.05


def small(layers, **kw) -> LayeredCostmap:
    """A 20x20 costmap (1 m at 0.05 m) whose window sits at the origin for a robot at (0.5, 0.5)."""
    return LayeredCostmap(CostmapConfig(size_m=1.0, resolution=RES, layers=layers, **kw))


def centres():
    ys, xs = np.mgrid[0:20, 0:20]
    return (xs + 0.5) * RES, (ys + 0.5) * RES  # origin (0, 0)


def test_window_is_centred_on_the_robot():
    cm = small(("constraints",))
    cm.update((0.5, 0.5, 0.0))
    assert cm.grid.origin == (0.0, 0.0) and cm.grid.shape == (20, 20)


def test_constraint_disc_marks_exactly_the_disc():
    cm = small(("constraints",))
    cm.layer("constraints").set([Disc(0.52, 0.47, 0.3, stamp=10.0)], now=10.0)
    grid = cm.update((0.5, 0.5, 0.0))
    x, y = centres()
    expected = 0
    for r in range(20):  # the hand computation: every cell centre against the disc
        for c in range(20):
            if (x[r, c] - 0.52) ** 2 + (y[r, c] - 0.47) ** 2 <= 0.3 ** 2:
                expected += 1
                assert grid.data[r, c] == LETHAL
    assert (grid.data >= INSCRIBED).sum() == expected
    assert abs(expected - math.pi * 6 ** 2) < 6  # pi·(a/res)² cells, give or take the rim


def test_constraints_expire_and_people_move():
    cm = small(("constraints",), constraint_timeout=2.0, extrapolate_s=1.0)
    layer = cm.layer("constraints")
    layer.set([Disc(0.3, 0.5, 0.1, stamp=0.0, vx=0.2)], now=0.5)  # moved 0.1 m along +x
    grid = cm.update((0.5, 0.5, 0.0))
    lethal = np.argwhere(grid.data == LETHAL)
    assert np.allclose(grid.cell_to_world(lethal).mean(axis=0), (0.4, 0.5), atol=0.03)
    layer.set([Disc(0.3, 0.5, 0.1, stamp=0.0, vx=0.2)], now=2.5)  # perception silent since: kept until the hold
    assert (cm.update((0.5, 0.5, 0.0)).data == LETHAL).any()
    layer.set([Disc(0.3, 0.5, 0.1, stamp=0.0, vx=0.2)], now=2.5, newest=2.2)  # seen since, without it: gone
    assert (cm.update((0.5, 0.5, 0.0)).data == 0).all()
    layer.set([Disc(0.3, 0.5, 0.1, stamp=0.0, vx=0.2)], now=6.5)  # older than the hold
    assert (cm.update((0.5, 0.5, 0.0)).data == 0).all()


def test_static_layer_slices_the_map_and_blocks_off_map_space():
    occ = np.zeros((40, 40), bool)
    occ[10, 5:15] = True
    omap = OccupancyMap(occ, np.zeros_like(occ), RES, (0.0, 0.0, 0.0))
    cm = LayeredCostmap(CostmapConfig(size_m=1.0, resolution=RES, layers=("static",)), omap)
    grid = cm.update((0.31, 0.31, 0.0))  # window from (-0.2, -0.2): 4 rows/cols off the map
    assert grid.origin == pytest.approx((-0.2, -0.2))
    expected = np.ones((20, 20), bool)
    expected[4:, 4:] = occ[0:16, 0:16]
    assert ((grid.data == LETHAL) == expected).all()


def test_obstacle_layer_marks_laser_returns():
    cm = small(("obstacles",), obstacle_max_range=5.0)
    ranges = np.full(512, 6.0, np.float32)
    ranges[255] = 0.3  # straight ahead (beam 255.5 is 0 rad)
    cm.layer("obstacles").set_scan((0.5, 0.5, 0.0), ranges, -math.pi / 2, math.pi / 511, 6.0)
    grid = cm.update((0.5, 0.5, 0.0))
    assert np.argwhere(grid.data == LETHAL).tolist() == [[9, 15]]  # x 0.8, y 0.4997


def test_readings_of_zero_or_under_range_min_are_no_obstacle():
    """Many lasers send 0 for no return: it was a lethal cell at the robot's own centre (a review)."""
    cm = small(("obstacles",), obstacle_max_range=5.0)
    ranges = np.full(512, 6.0, np.float32)
    ranges[[10, 100, 300]] = 0.0
    ranges[[50, 400]] = 0.08  # the robot's own body, under range_min
    ranges[255] = 0.3
    cm.layer("obstacles").set_scan((0.5, 0.5, 0.0), ranges, -math.pi / 2, math.pi / 511, 6.0, range_min=0.12)
    grid = cm.update((0.5, 0.5, 0.0))
    assert np.argwhere(grid.data == LETHAL).tolist() == [[9, 15]]


@pytest.mark.parametrize("radius", [0.01, 0.02, 0.03])
def test_a_zone_smaller_than_a_cell_still_marks_the_cell_it_is_in(radius):
    """A disc holding no cell centre painted nothing: its zone was gone from the local costmap."""
    cm = small(("constraints",))
    cm.layer("constraints").set([Disc(0.5, 0.5, radius, stamp=0.0)], now=0.0)  # centre on a cell corner
    grid = cm.update((0.5, 0.5, 0.0))
    assert (grid.data == LETHAL).sum() >= 1 and grid.zone.any()


def test_inflation_matches_nav2_formula():
    cfg = dict(inscribed_radius=0.18, inflation_radius=0.6, cost_scaling_factor=3.0)
    cm = small(("constraints", "inflation"), **cfg)
    cm.layer("constraints").set([Disc(0.525, 0.525, 0.01, stamp=0.0)], now=0.0)  # one lethal cell (10, 10)
    grid = cm.update((0.5, 0.5, 0.0))
    for r in range(20):
        for c in range(20):
            d = math.hypot(r - 10, c - 10) * RES  # Nav2: cell-centre distance to the obstacle cell
            if d == 0:
                want = 254
            elif d <= 0.18:
                want = 253
            elif d > 0.6:
                want = 0
            else:
                want = int(252 * math.exp(-3.0 * (d - 0.18)))
            assert grid.data[r, c] == want, (r, c, d)
    inscribed = sum(1 for r in range(20) for c in range(20) if math.hypot(r - 10, c - 10) * RES <= 0.18)
    assert (grid.data >= INSCRIBED).sum() == inscribed


def test_inflation_cost_function_values():
    d = np.array([0.0, 0.1, 0.18, 0.2, 0.5, 1.0])
    got = inflation_cost(d, 0.18, 0.9, 4.0)
    assert got.tolist() == [254, 253, 253, int(252 * math.exp(-0.08)), int(252 * math.exp(-1.28)), 0]


def test_layer_order_comes_from_config():
    # Inflation first inflates nothing: what it inflates is what was painted before it.
    disc = [Disc(0.5, 0.5, 0.1, stamp=0.0)]
    after = small(("constraints", "inflation"))
    after.layer("constraints").set(disc, now=0.0)
    before = small(("inflation", "constraints"))
    before.layer("constraints").set(disc, now=0.0)
    a, b = after.update((0.5, 0.5, 0.0)).data, before.update((0.5, 0.5, 0.0)).data
    assert (a >= INSCRIBED).sum() > (b >= INSCRIBED).sum() == (b == LETHAL).sum()
    with pytest.raises(ValueError, match="unknown costmap layers"):
        small(("static", "sonar"))
