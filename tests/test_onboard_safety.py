"""Ways bad or untimely input could make the robot move when it must not (found in review)."""


import numpy as np
import pytest

from services.onboard import core, planning
from services.onboard.control import SafetySupervisor
from services.sim.simulation import SimConfig, Simulation
from shared import messages as m
from shared.world import load_world
from tests.test_onboard_core import sensor_inputs, task


def _check(sup, now=10.0, scan=None, **kw):
    args = dict(task_active=True, scan=np.full(512, 5.0) if scan is None else scan, scan_stamp=now,
                odom_stamp=now, has_constraints=False, constraints_stamp=None)
    args.update(kw)
    return sup.check(now, **args)


def test_an_invalid_beam_in_front_counts_as_an_obstacle():
    sup = SafetySupervisor()
    scan = np.full(512, 5.0)
    scan[256] = np.nan  # straight ahead
    verdict = _check(sup, scan=scan)
    assert verdict.scale == 0.0 and verdict.reason == "obstacle in front"
    assert _check(sup, scan=np.full(512, np.nan)).scale == 0.0


def test_non_finite_commands_never_leave_the_supervisor():
    ok = _check(SafetySupervisor())
    assert SafetySupervisor.apply(ok, float("nan"), 0.3) == (0.0, 0.0)
    assert SafetySupervisor.apply(ok, 0.3, float("inf")) == (0.0, 0.0)


@pytest.fixture(scope="module")
def campus():
    return load_world("campus")


def _cycle(st, sim, t, stamp_offset=0.0):
    inputs = sensor_inputs(sim, t)
    inputs.scan.stamp += stamp_offset
    inputs.odom.stamp += stamp_offset
    st, _ = core.step(st, inputs)
    return core.step(st, core.Inputs(now=t, tick=True))


def test_sensors_stamped_in_the_future_still_go_stale(campus):
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False, people=False))
    st = core.make_state(campus.static_occupancy)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["fountain"].xy)))
    for k in range(5):
        st, out = _cycle(st, sim, 0.1 * k, stamp_offset=60.0)  # a clock 60 s ahead
    st, out = core.step(st, core.Inputs(now=5.0, tick=True))  # then silence for 4.6 s
    assert out.cmd.v == 0.0 and out.cmd.w == 0.0


def test_a_new_task_does_not_inherit_the_old_tasks_perception(campus):
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False, people=False))
    st = core.make_state(campus.static_occupancy)
    person = m.Constraint(id=0, phrase="keep away from people", object="people", label="person")
    goal = campus.semantic["fountain"].xy
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(goal, [person])))
    st, _ = core.step(st, core.Inputs(now=0.0, constraints=m.GroundedObjects(task_id="t1", frame_stamp=0.0)))
    other = m.Task(task_id="t2", revision=1, goal_place="p", goal_xy=list(goal), constraints=[person], stamp=0.0)
    st, _ = core.step(st, core.Inputs(now=0.5, task=other))
    for k in range(70):  # 7 s with no word from perception about t2
        st, out = _cycle(st, sim, 0.5 + 0.1 * k)
    assert out.cmd.v == 0.0 and "constraints stale" in st.reason


def test_odometry_outside_the_map_frame_is_not_navigated_on(campus):
    st = core.make_state(campus.static_occupancy)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["fountain"].xy)))
    x, y, yaw = campus.robot_start
    st, _ = core.step(st, core.Inputs(now=0.0, odom=m.Odometry(x=x, y=y, yaw=yaw, frame="odom", stamp=0.0)))
    st, out = core.step(st, core.Inputs(now=0.0, tick=True))
    assert out.cmd.v == 0.0 and "map-frame pose" in st.reason


def test_a_task_without_a_usable_goal_fails_and_does_not_move(campus):
    st = core.make_state(campus.static_occupancy)
    bad = m.Task(task_id="t9", revision=1, goal_place="", goal_xy=[float("nan"), 1.0], stamp=0.0)
    st, _ = core.step(st, core.Inputs(now=0.0, task=bad))
    assert st.mode == m.State.FAILED and st.task is None


def test_astar_escape_never_crosses_a_wall():
    cost = np.zeros((20, 20), np.uint8)
    cost[:, 10] = 254  # a wall
    cost[:, 8:10] = 253  # the robot stands in its inscribed band
    path, reached = planning.astar(cost, (10, 9), (10, 15))
    assert not reached
    assert path is None or all(cost[r, c] < 254 for r, c in path)
