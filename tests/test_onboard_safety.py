"""Ways bad or untimely input could make the robot move when it must not (found in review)."""


import numpy as np
import pytest

from services.onboard import core, planning
from services.onboard.control import LaserGeometry, SafetySupervisor
from services.onboard.costmap import LETHAL, CostmapConfig, Disc, LayeredCostmap
from services.sim.simulation import SimConfig, Simulation
from shared import messages as m
from shared.world import OccupancyMap, load_world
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


def test_odometry_absurdly_far_from_the_map_is_rejected(campus):
    st = core.make_state(campus.static_occupancy)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["fountain"].xy)))
    st, out = core.step(st, core.Inputs(now=0.0, odom=m.Odometry(x=1e18, y=1e18, yaw=0.0, stamp=0.0)))
    assert out.rejected == ["odom: a pose more than 100000 m from the map origin"] and st.odom is None
    st, out = core.step(st, core.Inputs(now=0.0, tick=True))  # and the cycle runs (it used to raise)
    assert out.cmd.v == 0.0


def test_a_task_without_a_usable_goal_is_dropped_with_a_reply_and_does_not_move(campus):
    st = core.make_state(campus.static_occupancy)
    bad = m.Task(task_id="t9", revision=1, goal_place="", goal_xy=[float("nan"), 1.0], instruction_id="i9", stamp=0.0)
    st, out = core.step(st, core.Inputs(now=0.0, task=bad))
    assert st.mode == m.State.IDLE and st.task is None and out.rejected == ["task t9 has no usable goal [nan, 1.0]"]
    assert (out.reply.state, out.reply.task_id, out.reply.instruction_id) == (m.State.FAILED, "t9", "i9")
    assert out.status is None  # the robot's own state did not change


@pytest.mark.parametrize("radius", [float("nan"), float("inf"), 0.0, -1.0, 1e6])
def test_a_task_with_an_unusable_constraint_radius_is_dropped_and_does_not_move(campus, radius):
    """A zone of radius nan would be dropped object by object while the robot drives (found in review)."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False, people=False))
    st = core.make_state(campus.static_occupancy)
    person = m.Constraint(id=0, phrase="keep away from people", object="people", label="person", radius=radius)
    st, out = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["fountain"].xy, [person])))
    assert st.task is None and "constraint 0 (person) has radius" in out.reply.reason
    for k in range(20):
        st, out = _cycle(st, sim, 0.1 * k)
        assert out.cmd.v == 0.0 and out.cmd.w == 0.0


def test_an_unusable_task_leaves_the_current_task_running(campus):
    """One bad Task, whatever its id, used to cancel the task the robot was on, and told no one why."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False, people=False))
    st = core.make_state(campus.static_occupancy)
    good = task(campus.semantic["fountain"].xy)
    st, _ = core.step(st, core.Inputs(now=0.0, task=good))
    for k in range(10):
        st, out = _cycle(st, sim, 0.1 * k)
    assert st.mode == m.State.NAVIGATING and out.cmd.v > 0
    bad = m.Task(task_id="other", revision=1, goal_place="", goal_xy=[float("nan"), 0.0], stamp=1.0)
    st, out = core.step(st, core.Inputs(now=1.0, task=bad))
    assert st.task is good and out.reply.task_id == "other" and "the current task goes on" in out.reply.reason
    for k in range(10, 20):
        st, out = _cycle(st, sim, 0.1 * k)
    assert st.mode == m.State.NAVIGATING and out.cmd.v > 0


def test_astar_escape_never_crosses_a_wall():
    cost = np.zeros((20, 20), np.uint8)
    cost[:, 10] = 254  # a wall
    cost[:, 8:10] = 253  # the robot stands in its inscribed band
    path, reached = planning.astar(cost, (10, 9), (10, 15))
    assert not reached
    assert path is None or all(cost[r, c] < 254 for r, c in path)


def test_escaping_a_zone_never_squeezes_through_a_gap_narrower_than_the_robot():
    occupied = np.zeros((120, 120), bool)  # 6 x 6 m at 0.05 m
    occupied[:, 60:62] = True  # a wall along x = 3 m ...
    occupied[58:62, 60:62] = False  # ... with a 0.2 m slit at y = 3 m (the robot is 0.36 m wide)
    omap = OccupancyMap(occupied, np.zeros_like(occupied), 0.05, (0.0, 0.0, 0.0))
    cm = LayeredCostmap(CostmapConfig(), omap)
    cm.layer("constraints").set([Disc(2.3, 1.6, 0.8, stamp=0.0)], now=0.0)  # a zone round the robot, up to the wall
    grid = cm.update((2.2, 1.5, 0.0))
    assert grid.zone.any()
    xy, reached = planning.local_plan(grid, (2.2, 1.5), (4.0, 3.0))
    assert not reached  # the only way is the slit
    assert (xy[:, 0] < 3.0).all()
    # with a slit the robot fits through, the escape reaches the goal
    occupied[50:70, 60:62] = False
    cm = LayeredCostmap(CostmapConfig(), OccupancyMap(occupied, np.zeros_like(occupied), 0.05, (0.0, 0.0, 0.0)))
    cm.layer("constraints").set([Disc(2.3, 1.6, 0.8, stamp=0.0)], now=0.0)
    xy, reached = planning.local_plan(cm.update((2.2, 1.5, 0.0)), (2.2, 1.5), (4.0, 3.0))
    assert reached


def _constrained(campus):
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False, people=False))
    st = core.make_state(campus.static_occupancy)
    person = m.Constraint(id=0, phrase="keep away from people", object="people", label="person", radius=0.8)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["fountain"].xy, [person])))
    return sim, st


@pytest.mark.parametrize("empty_frames_for", [0.0, 2.5])
def test_when_perception_falls_silent_the_zones_stay_for_as_long_as_the_robot_drives_forward(campus, empty_frames_for):
    """Zones were forgotten 3 s after their frame while the supervisor let the robot drive on at 40 %
    until 6 s: 0.75 m with no zone at all (an audit, perception killed mid-task). Also when the person
    went out of sight a while before perception fell silent (a review)."""
    sim, st = _constrained(campus)
    x, y, _ = campus.robot_start
    person = m.GroundedObject(constraint_id=0, label="person", x=x + 3.0, y=y + 2.0, radius=0.8, confidence=0.9,
                              track_id=1)
    st, _ = core.step(st, core.Inputs(now=0.0, constraints=m.GroundedObjects(task_id="t1", frame_stamp=0.0,
                                                                               objects=[person])))
    forward = []
    for k in range(1, 100):  # frames with no one in them for a while, then perception says nothing more
        if 0.1 * k <= empty_frames_for:
            st, _ = core.step(st, core.Inputs(now=0.1 * k, constraints=m.GroundedObjects(task_id="t1",
                                                                                         frame_stamp=0.1 * k)))
        st, out = _cycle(st, sim, 0.1 * k)
        zones = st.costmap.layer("constraints").active()
        if out.cmd.v > 0:
            forward.append(0.1 * k)
            assert zones, f"driving at {out.cmd.v:.2f} m/s {0.1 * k:.1f} s after the last frame, with no zone"
        sim.step(out.cmd.v, out.cmd.w)
        sim.step(out.cmd.v, out.cmd.w)
    assert forward and max(forward) > 3.0  # it did drive on, slowed, past the old 3 s
    assert not st.costmap.layer("constraints").active()  # and the zone went once it had stopped (6 s)


def test_unusable_constraint_objects_are_dropped_and_said_why(campus):
    sim, st = _constrained(campus)
    x, y, _ = campus.robot_start
    obj = lambda **kw: m.GroundedObject(**{**dict(constraint_id=0, label="person", x=x + 2, y=y, radius=0.8,
                                                  confidence=0.9, track_id=len(kw)), **kw})
    # non-finite, or finite but absurd: 1e18 m overflows the costmap's cells and would empty it
    bad = [obj(x=float("inf")), obj(vx=float("nan"), track_id=5), obj(radius=0.0, track_id=6),
           obj(x=1e18, track_id=8), obj(radius=1e18, track_id=9), obj(vx=1e18, track_id=10)]
    msg = m.GroundedObjects(task_id="t1", frame_stamp=0.0, objects=[*bad, obj(track_id=7)])
    st, out = core.step(st, core.Inputs(now=0.0, constraints=msg))
    assert out.rejected == ["constraints: 6 object(s) without a position within 100000 m, a speed up to "
                            "20 m/s and a radius in (0, 50] m"]
    assert [k[1] for k in st.camera_discs] == [7]
    st, out = _cycle(st, sim, 0.1)  # the cycle runs, and the walls are still in the costmap
    assert st.mode == m.State.NAVIGATING and (out.costmap.data == LETHAL).sum() > 100


def test_a_late_copy_of_an_older_task_revision_is_ignored(campus):
    sim, st = _constrained(campus)  # revision 1, keep away from people
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((30.0, 13.8), revision=2)))  # revised: no constraint
    st, _ = core.step(st, core.Inputs(now=0.1, task=task(campus.semantic["fountain"].xy, revision=1)))
    assert st.task.revision == 2 and st.task.goal_xy == [30.0, 13.8] and not st.task.constraints


def test_constraints_with_a_non_finite_stamp_are_dropped(campus):
    sim, st = _constrained(campus)
    st, out = core.step(st, core.Inputs(now=0.0, constraints=m.GroundedObjects(task_id="t1", frame_stamp=float("nan"))))
    assert out.rejected and st.constraints_stamp is None
    for k in range(70):  # no usable word from perception for 7 s: stopped
        st, out = _cycle(st, sim, 0.1 * k)
    assert out.cmd.v == 0.0 and "constraints stale" in st.reason


def test_a_constraint_stamped_in_the_future_still_expires(campus):
    sim, st = _constrained(campus)
    x, y, _ = campus.robot_start
    o = m.GroundedObject(constraint_id=0, label="person", x=x + 2, y=y, radius=0.8, confidence=0.9, track_id=1)
    st, _ = core.step(st, core.Inputs(now=0.0, constraints=m.GroundedObjects(task_id="t1", frame_stamp=100.0, objects=[o])))
    assert list(st.camera_discs.values())[0].stamp == 0.0
    st, _ = _cycle(st, sim, 6.5)  # perception silent since: forgotten after the hold, like any other
    assert not st.camera_discs


@pytest.mark.parametrize("bad", [dict(ranges=np.zeros(0, np.float32)), dict(ranges=np.zeros((3, 4), np.float32)),
                                 dict(ranges=np.array(["a"] * 512)), dict(angle_increment=float("nan")),
                                 dict(angle_increment=0.0), dict(stamp=float("nan")), dict(range_max=-1.0),
                                 dict(ranges=np.full(512, 255, np.uint8)), dict(range_min=10.0),
                                 dict(range_min=float("nan")), dict(ranges=np.full(512, np.nan, np.float32)),
                                 dict(ranges=np.zeros(512, np.float32))])
def test_unusable_scans_are_dropped(campus, bad):
    sim, st = _constrained(campus)
    good = sensor_inputs(sim, 0.0)
    st, _ = core.step(st, good)
    scan = m.LaserScan(**{**{k: getattr(good.scan, k) for k in ("angle_min", "angle_increment", "range_min", "range_max",
                                                                 "ranges", "stamp")}, **bad})
    st, out = core.step(st, core.Inputs(now=0.05, scan=scan))
    assert out.rejected and out.rejected[0].startswith("scan:") and st.last_scan is good.scan


def test_no_beam_ahead_means_stop():
    assert _check(SafetySupervisor(), scan=np.zeros(0)).scale == 0.0
    sup = SafetySupervisor()
    sup.laser = LaserGeometry(float("nan"), 0.006, 6.0)
    verdict = _check(sup, scan=np.full(512, 5.0))
    assert verdict.scale == 0.0 and verdict.reason == "no laser beam ahead"


@pytest.mark.parametrize("v, w", [(float("nan"), 0.0), (1e30, 0.0), (0.0, -1e30)])
def test_odometry_with_a_non_finite_or_impossible_velocity_is_dropped(campus, v, w):
    st = core.make_state(campus.static_occupancy)
    x, y, yaw = campus.robot_start
    st, out = core.step(st, core.Inputs(now=0.0, odom=m.Odometry(x=x, y=y, yaw=yaw, v=v, w=w, stamp=0.0)))
    assert out.rejected and st.odom is None


def test_a_start_with_no_free_cell_nearby_is_blocked_not_failed():
    occupied = np.ones((100, 100), bool)
    occupied[:, 70:] = False  # free only on the right: the robot (localised at x = 1 m) is deep in "walls"
    omap = OccupancyMap(occupied, np.zeros_like(occupied), 0.05, (0.0, 0.0, 0.0))
    result = planning.GlobalPlanner(omap).plan((1.0, 2.5), (4.2, 2.5))
    assert result.path is None and "start" in result.reason and result.goal is not None
    st = core.make_state(omap)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((4.2, 2.5))))
    st, _ = core.step(st, core.Inputs(now=0.0, odom=m.Odometry(x=1.0, y=2.5, yaw=0.0, stamp=0.0)))
    st, out = core.step(st, core.Inputs(now=0.0, tick=True))
    assert st.mode == m.State.BLOCKED and out.cmd.v == 0.0  # retried after blocked_retry, not given up


@pytest.mark.parametrize("message", ["all objects unusable", "no task id"])
def test_perception_words_the_navigator_cannot_use_do_not_release_it(campus, message):
    """Constraints whose every object is rejected, or that name no task, are not perception's word
    on this task: the robot waits as if perception were silent (found in review)."""
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False, people=False))
    st = core.make_state(campus.static_occupancy)
    person = m.Constraint(id=0, phrase="keep away from people", object="people", label="person", radius=0.8)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["fountain"].xy, [person])))
    x, y, _ = campus.robot_start
    for k in range(40):
        t = 0.1 * k
        if message == "all objects unusable":
            objects = [m.GroundedObject(constraint_id=0, label="person", x=float("nan"), y=y, radius=0.8, confidence=0.9)]
            msg = m.GroundedObjects(task_id="t1", frame_stamp=t, objects=objects)
        else:
            msg = m.GroundedObjects(task_id="", frame_stamp=t)
        st, _ = core.step(st, core.Inputs(now=t, constraints=msg))
        st, out = _cycle(st, sim, t)
        assert out.cmd.v == 0.0, (k, st.reason)
    assert st.constraints_stamp is None and "constraints stale" in st.reason
