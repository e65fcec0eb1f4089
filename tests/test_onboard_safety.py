"""Ways bad or untimely input could make the robot move when it must not (found in review)."""

from dataclasses import replace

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


@pytest.mark.parametrize("robot_y", [4.22, 4.14, 5.0])
def test_a_robot_near_a_wall_in_no_zone_plans_through_none(robot_y):
    """A start in a wall's band made every zone joined to that band passable (a review: 0.75 m from
    a person whose zone is 0.8 m)."""
    occ = np.ones((200, 400), bool)
    occ[80:120, :] = False  # a 2 m corridor between walls at y = 4 and y = 6
    omap = OccupancyMap(occ, np.zeros_like(occ), 0.05, (0.0, 0.0, 0.0))
    cm = LayeredCostmap(CostmapConfig(), omap)
    cm.layer("constraints").set([Disc(6.3, 5.0, 0.8, stamp=0.0, label="person")], now=0.0)
    xy, _ = planning.local_plan(cm.update((5.0, robot_y, 0.0)), (5.0, robot_y), (7.8, 5.0))
    assert np.hypot(xy[:, 0] - 6.3, xy[:, 1] - 5.0).min() >= 0.8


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


# -- the onboard review of the thirty-sixth session: old, reordered or foreign input ----------------

@pytest.mark.parametrize("then", ["a newer task", "nlp's cancel of whatever runs"])
def test_a_late_copy_of_a_task_the_robot_has_left_starts_nothing(campus, then):
    sim, st = _constrained(campus)
    first = st.task
    nxt = (replace(task((30.0, 13.8)), task_id="t2") if then == "a newer task" else
           m.Task(task_id="", revision=0, goal_place="", goal_xy=[], active=False, stamp=0.5))
    st, _ = core.step(st, core.Inputs(now=0.5, task=nxt))
    st, _ = core.step(st, core.Inputs(now=0.6, task=first))  # a re-send, or a replay onto the live key
    assert st.task is nxt  # before the fix the robot drove to the fountain again, after "stop" too


def test_the_zones_kept_over_frames_are_bounded(campus):
    """The zones of untracked objects (track id -1), or of ever new track ids, were kept for seconds
    whatever their number: 20 frames of 500 kept 10,000, and one cycle took half a second. The newest
    MAX_ZONES are kept, and the rest counted."""
    sim, st = _constrained(campus)
    x, y, _ = campus.robot_start
    for k in range(20):
        t = 0.01 * k
        objects = [m.GroundedObject(constraint_id=0, label="person", x=x + 30 + i % 7, y=y + i % 11, radius=0.8,
                                    confidence=0.9, track_id=-1 if k < 10 else k * core.MAX_OBJECTS + i)
                   for i in range(core.MAX_OBJECTS)]
        st, out = core.step(st, core.Inputs(now=t, constraints=m.GroundedObjects(task_id="t1", frame_stamp=t,
                                                                                 objects=objects)))
    assert len(st.camera_discs) == core.MAX_ZONES and "forgotten" in out.rejected[0]
    assert min(d.stamp for d in st.camera_discs.values()) == pytest.approx(0.18)  # the newest two frames


def test_input_out_of_order_does_not_take_the_place_of_newer_input(campus):
    sim, st = _constrained(campus)
    x, y, _ = campus.robot_start

    def frame(t, px):
        return m.GroundedObjects(task_id="t1", frame_stamp=t, objects=[m.GroundedObject(
            constraint_id=0, label="person", x=px, y=y, radius=0.8, confidence=0.9, track_id=7)])
    st, _ = core.step(st, core.Inputs(now=1.0, constraints=frame(1.0, x + 2.0)))
    st, out = core.step(st, core.Inputs(now=1.01, constraints=frame(0.5, x + 6.0)))  # overtaken on the way
    assert out.rejected and st.camera_discs[(0, 7)].x == x + 2.0 and st.constraints_stamp == 1.0
    st, _ = core.step(st, core.Inputs(now=2.0, odom=m.Odometry(x=x + 1.0, y=y, yaw=0.0, stamp=2.0)))
    st, out = core.step(st, core.Inputs(now=2.01, odom=m.Odometry(x=x, y=y, yaw=0.0, stamp=1.5)))
    assert out.rejected and st.odom.x == x + 1.0
    st, out = core.step(st, core.Inputs(now=20.0, odom=m.Odometry(x=x, y=y, yaw=0.0, stamp=10.0)))
    assert not out.rejected and st.odom.stamp == 10.0  # far older: a clock stepped back, taken afresh


def test_a_clock_stepped_back_makes_no_input_fresh(campus):
    sim, st = _constrained(campus)
    x, y, _ = campus.robot_start
    person = m.GroundedObject(constraint_id=0, label="person", x=x + 5, y=y, radius=0.8, confidence=0.9, track_id=1)
    for k in range(30):
        st, _ = core.step(st, core.Inputs(now=1000 + 0.1 * k, constraints=m.GroundedObjects(
            task_id="t1", frame_stamp=1000 + 0.1 * k, objects=[person])))
        st, out = _cycle(st, sim, 1000 + 0.1 * k)
    assert out.cmd.v > 0
    # the laser and odometry fall silent, and the clock steps back 10 s (an NTP step): they read 8 s old
    # then, not -8 s, and the robot drove on blind for 10 s
    st, out = core.step(st, core.Inputs(now=st.scan_stamp - 8.0, tick=True))
    assert out.cmd.v == 0.0 and out.cmd.w == 0.0
    v = _check(SafetySupervisor(), now=0.0, scan_stamp=0.0, odom_stamp=0.0, has_constraints=True, constraints_stamp=8.0)
    assert v.scale == 0.0 and "constraints stale" in v.reason


def test_a_task_for_a_place_of_another_map_is_refused():
    campus, lab = load_world("campus"), load_world("lab")
    st = core.make_state(campus.static_occupancy, places={p.name: p.xy for p in campus.places})
    desk = lab.place("information desk")
    st, out = core.step(st, core.Inputs(now=0.0, task=replace(task(desk.xy), goal_place=desk.name)))
    assert st.task is None and out.reply.state == m.State.FAILED
    assert "no place of this robot's map" in out.reply.reason and "fountain" in out.reply.reason
    st, out = core.step(st, core.Inputs(now=0.0, task=replace(task(desk.xy), goal_place="fountain")))
    assert st.task is None and "not at (5, 6.6)" in out.reply.reason  # a campus name at lab coordinates
    fountain = campus.place("fountain")
    for goal_place in ("fountain", ""):  # "": a goal by its coordinates alone
        st, out = core.step(st, core.Inputs(now=0.0, task=replace(task(fountain.xy), goal_place=goal_place)))
        assert st.task is not None and st.mode == m.State.PLANNING and not out.rejected


def test_the_obstacle_layer_puts_a_scan_where_it_was_seen_from():
    """It was drawn at the tick's pose: a robot turning at 1.5 rad/s for the 0.05 s between a scan and
    the tick moved a return 3 m ahead by 0.22 m in the costmap A* plans on."""
    occ = np.zeros((200, 200), bool)
    st = core.make_state(OccupancyMap(occ, np.zeros_like(occ), 0.05, (0.0, 0.0, 0.0)), core.NavConfig(controller="pursuit"))
    st, _ = core.step(st, core.Inputs(now=0.0, task=task((9.0, 5.0))))
    amin, inc = -np.pi / 2, np.pi / 511
    ranges = np.full(512, 6.0, np.float32)
    ranges[np.abs(amin + inc * np.arange(512)) < 0.03] = 3.0  # a post 3 m ahead, at (8, 5)
    st, _ = core.step(st, core.Inputs(now=0.0, odom=m.Odometry(x=5.0, y=5.0, yaw=0.0, stamp=0.0)))
    st, _ = core.step(st, core.Inputs(now=0.0, scan=m.LaserScan(angle_min=amin, angle_increment=inc, range_max=6.0,
                                                                ranges=ranges, stamp=0.0)))
    st, _ = core.step(st, core.Inputs(now=0.05, odom=m.Odometry(x=5.0, y=5.0, yaw=0.075, w=1.5, stamp=0.05)))
    st, _ = core.step(st, core.Inputs(now=0.06, tick=True))
    assert np.hypot(*(st.costmap.layer("obstacles").points.mean(axis=0) - (8.0, 5.0))) < 0.05


def test_a_dropped_scan_leaves_the_policy_frames_as_they_were(campus):
    sim = Simulation(campus, 0, SimConfig(camera_enabled=False, people=False))
    st = core.make_state(campus.static_occupancy)
    st, _ = core.step(st, core.Inputs(now=0.0, task=task(campus.semantic["fountain"].xy)))
    for k in range(5):
        st, _ = _cycle(st, sim, 0.1 * k)
    good = sensor_inputs(sim, 0.5).scan
    st, out = core.step(st, core.Inputs(now=0.5, scan=replace(good, ranges=np.full(100, 3.0, np.float32))))
    assert out.rejected and len(st.scans) == 3  # it emptied them: the policy then saw one frame, and no motion


def test_constraints_in_another_frame_are_dropped_and_counted(campus):
    sim, st = _constrained(campus)
    msg = m.GroundedObjects(task_id="t1", frame_stamp=0.0, frame="odom", objects=[m.GroundedObject(
        constraint_id=0, label="person", x=1.0, y=1.0, radius=0.8, confidence=0.9, track_id=1)])
    st, out = core.step(st, core.Inputs(now=0.0, constraints=msg))
    assert out.rejected == ["constraints: in the frame 'odom'; the planner works in 'map' only"] and not st.camera_discs
