"""Global localisation (services/localizer/relocate.py): where on the whole map a scan fits, an
answer only where one place fits and no other alike, and when a lost filter searches."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.localizer.mcl import Mcl
from services.localizer.relocate import GlobalSearch, Relocator
from services.sim.simulation import SimConfig, Simulation
from shared.poses import wrap
from shared.scans import Rays, rays
from shared.world import OccupancyMap


def _poses(sim: Simulation, n: int, seed: int) -> list[tuple[float, float, float]]:
    """n random poses where the robot can stand in the world (0.3 m from its obstacles)."""
    cells = np.argwhere(sim.world.reachable_mask(0.3))
    rng = np.random.default_rng(seed)
    xy = sim.world.static_occupancy.cell_to_world(cells[rng.choice(len(cells), n, replace=False)])
    return [(float(x), float(y), float(rng.uniform(-math.pi, math.pi))) for x, y in xy]


@pytest.mark.parametrize("world", ["campus", "lab"])
def test_the_search_finds_the_robot_on_the_whole_map_or_says_it_cannot(world):
    """Set down at random poses among the world's people, both lasers: the answer is the true pose,
    or none (two places fit alike); never a wrong pose. Most poses have one (52 of 60 on the campus
    and 50 of 60 in the lab at this size of search)."""
    sim = Simulation(world, seed=0, config=SimConfig(camera_enabled=False, people=True))
    search = GlobalSearch(Mcl(sim.world.static_occupancy))
    found, reasons = 0, []
    for pose in _poses(sim, 8, seed=3):
        sim.set_robot_pose(pose)
        sim.step(0.0, 0.0)
        truth = sim.robot_pose
        answer = search.find(rays(sim.laser_scan()) + rays(sim.laser_scan(rear=True)))
        reasons.append(answer.reason)
        if answer.pose is None:
            assert "two places alike" in answer.reason, answer.reason
            continue
        x, y, yaw = answer.pose
        assert math.hypot(x - truth[0], y - truth[1]) < 0.5 and abs(wrap(yaw - truth[2])) < 0.15, (truth, answer)
        found += 1
    assert found >= 5, reasons
    sim.close()


def _two_rooms() -> OccupancyMap:
    """Two rooms alike, 4 x 3 m, side by side behind a wall, a post in each at the same place."""
    occupied = np.zeros((80, 180), bool)  # 5 cm cells: 9 x 4 m
    occupied[[0, -1], :] = True
    occupied[:, [0, 89, 90, -1]] = True
    for c in (20, 110):
        occupied[50:56, c:c + 6] = True
    return OccupancyMap(occupied, np.zeros_like(occupied), 0.05, (0.0, 0.0, 0.0))


def _scan_on(mcl: Mcl, pose, beams: int = 360) -> Rays:
    """What a laser at the centre reads at `pose` on the map: the ray cast of every beam."""
    heading = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    x, y, yaw = pose
    r = mcl._ray_cast(np.full(beams, x), np.full(beams, y), yaw + heading, 6.0)
    return Rays(np.zeros(beams), np.zeros(beams), heading, r, 6.0)


def test_a_scan_that_fits_two_places_alike_has_no_answer_and_names_both():
    mcl = Mcl(_two_rooms())
    search = GlobalSearch(mcl)
    answer = search.find(_scan_on(mcl, (1.5, 1.2, 0.3)))
    assert answer.pose is None and "two places alike" in answer.reason, answer.reason
    xs = sorted([answer.best.pose[0], answer.runner_up.pose[0]])
    assert abs(xs[0] - 1.5) < 0.15 and abs(xs[1] - 6.0) < 0.15, answer.reason  # the room on the right: 4.5 m on
    # a cupboard in one room only, 1 m across, tells them apart
    mcl = Mcl(_two_rooms().with_cells(_two_rooms().occupied | _box(130, 30, 20)))
    answer = GlobalSearch(mcl).find(_scan_on(mcl, (6.0, 1.2, 0.3)))
    assert answer.pose is not None and math.hypot(answer.pose[0] - 6.0, answer.pose[1] - 1.2) < 0.1, answer.reason


def _box(col: int, row: int, size: int) -> np.ndarray:
    box = np.zeros((80, 180), bool)
    box[row:row + size, col:col + size] = True
    return box


def test_a_scan_that_sees_nothing_has_no_answer():
    mcl = Mcl(_two_rooms())
    nothing = _scan_on(mcl, (1.5, 1.2, 0.0))
    nothing = Rays(nothing.x, nothing.y, nothing.heading, np.full(len(nothing), 6.0), 6.0)  # no return anywhere
    answer = GlobalSearch(mcl).find(nothing)
    assert answer.pose is None and "too few to place" in answer.reason


def test_a_lost_filter_searches_after_a_while_and_again_while_it_stays_lost():
    mcl = Mcl(_two_rooms())
    readings = _scan_on(mcl, (1.5, 1.2, 0.3))
    relocator = Relocator(mcl, after=3.0)
    due = [t for t in np.arange(0.0, 10.0, 0.1).round(1) if relocator.step(float(t), False, readings) is not None]
    assert due == [3.0, 6.0, 9.0]
    assert relocator.step(9.5, True, readings) is None and relocator.since is None  # found: nothing is due
    assert relocator.step(10.0, False, readings) is None and relocator.step(12.9, False, readings) is None
    assert relocator.step(13.0, False, readings) is not None
    relocator.reset()  # a pose given: it has its time to fit first
    assert relocator.step(13.5, False, readings) is None and relocator.step(16.4, False, readings) is None
    never = Relocator(mcl, after=0.0)
    assert all(never.step(float(t), False, readings) is None for t in range(20))
    with pytest.raises(ValueError, match="--relocate-after"):
        Relocator(mcl, after=-1.0)
