"""Global localisation (services/localizer/relocate.py): where on the whole map a scan fits, an
answer only where one place fits and no other alike, and when a lost filter searches."""

from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np
import pytest

from services.localizer.mcl import Mcl
from services.localizer.relocate import SEARCH_S, GlobalSearch, Relocation, Relocator, Searched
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
    """Set down at random poses among the world's people, both lasers: the answer is the true pose
    (within 0.5 m and 0.15 rad: along a corridor one scan places the robot to a third of a metre),
    or none (two places fit alike); never a wrong pose. Most poses have one (46 and 47 of 60 on the
    campus and in the lab, `python -m services.localizer.evaluate --set-down 60`)."""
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
    # readings of some other place: they fit nowhere on this map well enough to be an answer
    rng = np.random.default_rng(0)
    elsewhere = Rays(nothing.x, nothing.y, nothing.heading, rng.uniform(0.3, 1.2, len(nothing)), 6.0)
    answer = GlobalSearch(mcl).find(elsewhere)
    assert answer.pose is None and "fit nowhere" in answer.reason, answer.reason


class _Scripted:
    """Stands in for the search in the schedule's test: its answers in turn (on a thread of its own,
    not before `go` is set)."""

    def __init__(self, config, *poses):
        self.config, self.poses, self.go = config, list(poses), threading.Event()
        self.go.set()

    def find(self, _rays) -> Relocation:
        self.go.wait(5.0)
        pose = self.poses.pop(0)
        if isinstance(pose, Exception):
            raise pose
        return Relocation(pose, None, None, "found" if pose else "two places alike")


def test_a_lost_filter_searches_after_a_while_and_again_while_it_stays_lost():
    """Searched 3 s after it is lost and again 3 s after each search ends; an answer is taken when
    a second search at least 1 s later finds the same place, the odometry's motion allowed for; a
    search that fails is said, and tried again as after no answer."""
    mcl = Mcl(_two_rooms())
    readings = _scan_on(mcl, (1.5, 1.2, 0.3))
    relocator = Relocator(mcl, after=3.0)
    relocator.search = _Scripted(relocator.search.config, None, None, None)
    heard = [t for t in np.arange(0.0, 16.0, 0.1).round(1) if relocator.step(float(t), False, readings, (0, 0, 0))]
    # searched 3 s after it was lost, then 3 s after each ended (SEARCH_S on), each heard SEARCH_S after its scan
    assert heard == pytest.approx([3.0 + SEARCH_S, 6.0 + 2 * SEARCH_S, 9.0 + 3 * SEARCH_S])
    assert relocator.step(15.5, True, readings, (0, 0, 0)) is None and relocator.since is None  # found
    # two answers that agree once the odometry's motion is allowed for: taken
    relocator.search = _Scripted(relocator.search.config, (2.0, 1.0, 0.0), (2.5, 1.0, 0.0))
    assert relocator.step(20.0, False, readings, (5.0, 5.0, 0.0)) is None
    assert relocator.step(23.0, False, readings, (5.0, 5.0, 0.0)) is None  # searched, not yet heard
    first = relocator.step(25.0, False, readings, (5.0, 5.0, 0.0))
    assert first.pose is None and relocator.pending is not None and "checked by a second search" in first.reason
    assert relocator.step(25.1, False, readings, (5.5, 5.0, 0.0)) is None  # 2.1 s on: the second search
    assert relocator.step(27.0, False, readings, (5.5, 5.0, 0.0)) is None
    second = relocator.step(27.1, False, readings, (5.8, 5.0, 0.0))
    assert second.pose == pytest.approx((2.8, 1.0, 0.0))  # it drove 0.5 m between the scans, 0.3 m since
    assert "as on a scan 2.1 s before" in second.reason
    # two that do not: none, and it looks again 3 s later
    relocator.reset()
    relocator.search = _Scripted(relocator.search.config, (2.0, 1.0, 0.0), (2.0, 3.0, 0.0))
    for t in (30.0, 33.0, 35.0, 35.1):
        relocator.step(t, False, readings, (0, 0, 0))
    second = relocator.step(37.1, False, readings, (0, 0, 0))
    assert second.pose is None and "disagree" in second.reason and relocator.pending is None
    relocator.reset()  # a pose given: it has its time to fit first
    assert relocator.step(40.0, False, readings, (0, 0, 0)) is None
    assert relocator.step(42.9, False, readings, (0, 0, 0)) is None
    # on a thread of its own the verdict comes at a scan after the search, carried on by the motion since its scan
    beside = Relocator(mcl, after=3.0, background=True)
    beside.search = _Scripted(beside.search.config, (2.0, 1.0, 0.0), (2.0, 1.0, 0.0))
    assert beside.step(0.0, False, readings, (0, 0, 0)) is None
    for t in (3.0, 4.0):
        beside.search.go.clear()
        assert beside.step(t, False, readings, (0, 0, 0)) is None and beside.running is not None  # under way
        beside.search.go.set()
        beside.running[1].result(5.0)  # its thread is done
        verdict = beside.step(t + 0.1, False, readings, (0.3, 0.0, 0.0) if t == 4.0 else (0, 0, 0))
    assert verdict.pose == pytest.approx((2.3, 1.0, 0.0)) and beside.searches == 2
    beside.reset()
    beside.search = _Scripted(beside.search.config, RuntimeError("out of memory"))
    beside.step(10.0, False, readings, (0, 0, 0))
    beside.step(13.0, False, readings, (0, 0, 0))
    beside.running[1].exception(5.0)
    failed = beside.step(13.1, False, readings, (0, 0, 0))
    assert failed.pose is None and "the search failed (RuntimeError: out of memory)" in failed.reason
    beside.search = _Scripted(beside.search.config, None)
    assert beside.step(15.9, False, readings, (0, 0, 0)) is None and beside.running is None  # 3 s after it began
    beside.step(16.0, False, readings, (0, 0, 0))
    assert beside.running is not None  # tried again
    beside.close()
    never = Relocator(mcl, after=0.0)
    assert all(never.step(float(t), False, readings, (0, 0, 0)) is None for t in range(20))
    for bad in (-1.0, math.nan):
        with pytest.raises(ValueError, match="--relocate-after"):
            Relocator(mcl, after=bad)


def _crowd(readings: Rays, seed: int) -> Rays:
    """People at arm's length (0.4-1 m) over 200-300 degrees of the view, in groups of 10-30 beams."""
    rng = np.random.default_rng(seed)
    r = readings.range.copy()
    width, start = math.radians(rng.uniform(200, 300)), rng.uniform(-math.pi, math.pi)
    beams = np.flatnonzero(np.abs(wrap(readings.heading - start - width / 2)) < width / 2)
    i = 0
    while i < len(beams):
        n = int(rng.integers(10, 30))
        r[beams[i:i + n]] = np.minimum(r[beams[i:i + n]], rng.uniform(0.4, 1.0))
        i += n
    return Rays(readings.x, readings.y, readings.heading, r, readings.range_max)


@pytest.mark.parametrize("world", ["campus", "lab"])
def test_a_crowd_that_fits_a_wrong_place_is_not_taken_for_the_robots_pose(world):
    """Scans a review found (tests/support/crowded_scans.npz): a crowd round the robot whose readings
    end where the map has clutter at a place 10 m off. One search takes that place (the hazard this
    test is about); the relocator, whose second search a second later sees the people moved, does
    not: it gives the true pose or none."""
    data = np.load(Path(__file__).parent / "support" / "crowded_scans.npz")
    crowded = Rays(*(data[f"{world}_{k}"].astype(np.float64) for k in "xyhr"), range_max=6.0)
    truth, wrong = tuple(data[f"{world}_truth"]), tuple(data[f"{world}_wrong"])
    sim = Simulation(world, seed=0, config=SimConfig(camera_enabled=False, people=False))
    mcl = Mcl(sim.world.static_occupancy)
    fooled = GlobalSearch(mcl).find(crowded)
    assert fooled.pose is not None and math.dist(fooled.pose[:2], wrong[:2]) < 0.3, fooled.reason
    assert math.dist(fooled.pose[:2], truth[:2]) > 5.0
    sim.set_robot_pose(truth)
    bare = rays(sim.laser_scan()) + rays(sim.laser_scan(rear=True))
    relocator = Relocator(mcl, after=3.0)
    still = (0.0, 0.0, 0.0)  # held: the odometry does not move
    assert relocator.step(0.0, False, crowded, still) is None
    assert relocator.step(3.0, False, crowded, still) is None  # searched; heard at a scan once it is done
    first = relocator.step(9.0, False, crowded, still)
    assert first.pose is None and relocator.pending is not None and "checked by a second search" in first.reason
    for seed in range(3):  # the people, a second later, stand elsewhere
        relocator.pending, relocator.since = (fooled.pose, Searched(3.0, still)), 3.0
        assert relocator.step(4.0, False, _crowd(bare, seed), still) is None
        second = relocator.step(10.0, False, bare, still)
        assert second.pose is None or math.dist(second.pose[:2], truth[:2]) < 0.5, second.reason
    sim.close()
