"""The whole-navigator evaluation (services/onboard/compare.py): its oracle perception stand-in, its
metrics on hand-made cases, and short real runs of core.step in the simulator (~15 s in all)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from services.onboard import compare, core
from shared import messages as m
from shared.world import OccupancyMap, load_world


@pytest.fixture(scope="module")
def lab():
    return load_world("lab")


def test_settings_parse_to_coco_labels():
    assert compare.parse_setting("none") == ()
    assert compare.parse_setting("person") == ("person",)
    assert compare.parse_setting("person+dining table") == ("person", "dining table")
    with pytest.raises(ValueError, match="COCO"):
        compare.parse_setting("persons")
    task = compare.make_task("hall", (6.0, 12.0), ("person", "chair"), 0.7)
    assert [(c.id, c.label, c.radius) for c in task.constraints] == [(0, "person", 0.7), (1, "chair", 0.7)]
    assert compare.make_task("hall", (6.0, 12.0), (), 0.8).constraints == []


def test_view_filter_is_5_m_and_the_cameras_30_degrees_either_side_of_the_heading():
    pts = [(3, 0), (3, 1.6), (3, -1.6), (3, 1.8), (0, 3), (5.1, 0), (-3, 0), (4.9, 0)]
    #       ahead  28°       -28°       31°       90°     too far  behind   at range
    assert compare.in_view((0.0, 0.0, 0.0), pts).tolist() == [True, True, True, False, False, False, False, True]
    # the heading wraps: facing -x, a point just off the -x axis is ahead
    assert compare.in_view((1.0, 1.0, math.pi), [(-2.0, 1.1), (4.0, 1.0)]).tolist() == [True, False]


def test_line_of_sight_stops_at_walls_but_not_at_the_target_itself():
    occupied = np.zeros((20, 40), bool)
    occupied[:, 20] = True  # a wall at x = 2.0 .. 2.1 (0.1 m cells)
    grid = OccupancyMap(occupied, np.zeros_like(occupied), 0.1, (0.0, 0.0, 0.0))
    assert grid.line_of_sight((0.5, 1.0), (1.8, 1.0))
    assert not grid.line_of_sight((0.5, 1.0), (3.5, 1.0))
    assert grid.line_of_sight((0.5, 1.0), (2.05, 1.0), skip_end=0.2)  # the wall is the target
    assert not grid.line_of_sight((0.5, 1.0), (5.0, 1.0))  # leaves the map


def test_oracle_reports_only_the_people_in_view_and_sends_at_once(lab):
    task = compare.make_task("laboratory", lab.semantic["laboratory"].xy, ("person",), 0.8)
    eye = compare.OraclePerception(lab, task)
    pose = (12.0, 12.0, math.pi / 2)  # in the corridor, facing its north wall
    people = np.array([[12.0, 13.0, 0.1, 0.0, 0.25],   # 0: 1 m ahead
                       [12.0, 15.0, 0.0, 0.0, 0.25],   # 1: 3 m ahead, behind the wall (y 13.5)
                       [12.0, 10.8, 0.0, 0.0, 0.25],   # 2: behind the robot
                       [12.8, 13.2, 0.0, 0.0, 0.25],   # 3: 34° to the right, outside the camera's ±30°
                       [12.5, 13.2, 0.0, -0.2, 0.25]])  # 4: ahead, 23° to the right
    msg = eye.poll(0.0, pose, people)
    assert isinstance(msg, m.GroundedObjects) and msg.frame == "map" and msg.task_id == task.task_id
    assert msg.frame_stamp == 0.0
    assert [o.track_id for o in msg.objects] == [0, 4]
    o = msg.objects[1]
    assert (o.constraint_id, o.label, o.x, o.y, o.radius, o.confidence, o.vx, o.vy) == \
        (0, "person", 12.5, 13.2, 0.8, 1.0, 0.0, -0.2)
    assert eye.poll(0.1, pose, people) is None  # 5 Hz
    later = eye.poll(0.2, pose, people[2:3])
    assert later is not None and later.objects == [] and later.frame_stamp == 0.2  # empty, still sent
    # without constraints nothing is ever sent
    quiet = compare.OraclePerception(lab, compare.make_task("hall", (6.0, 12.0), (), 0.8))
    assert quiet.poll(0.0, pose, people) is None


def test_oracle_grounds_static_objects_by_label(lab):
    task = compare.make_task("hall", (6.0, 12.0), ("chair",), 0.8)
    eye = compare.OraclePerception(lab, task)
    chair = next(i for i, o in enumerate(lab.objects) if o.id == "chair_1")  # at (5.0, 4.2)
    seen = eye.poll(0.0, (5.0, 2.5, math.pi / 2), np.zeros((0, 5))).objects
    assert [(o.label, o.track_id) for o in seen] == [("chair", compare.STATIC_TRACK_BASE + chair)]
    assert eye.poll(0.2, (5.0, 2.5, -math.pi / 2), np.zeros((0, 5))).objects == []  # looking away


def test_zone_time_and_closest_approach_on_a_hand_made_trajectory(lab):
    trace = compare.Trace(lab, {"person": ("person",), "chair": ("chair",)}, radius=0.8, robot_radius=0.18)
    person = np.array([[2.0, 0.5, 0.0, 0.0, 0.25]])
    xs = np.round(np.arange(0.0, 4.0001, 0.1), 6)  # 41 samples along y = 0
    for x in xs:
        trace.sample((x, 0.0, 0.0), person, driving=x < 2.0)
    r = trace.result()
    inside = np.sum(np.hypot(xs - 2.0, 0.5) < 0.8)  # |x - 2| < 0.62: x = 1.4 .. 2.6
    assert inside == 13
    assert r["zones"]["person"]["inside"] == pytest.approx(13 / 41)
    assert r["zones"]["person"]["inside_driving"] == pytest.approx(6 / 41)  # x = 1.4 .. 1.9
    assert r["zones"]["person"]["closest"] == pytest.approx(0.5)
    assert r["person_clearance"] == pytest.approx(0.5 - 0.25 - 0.18)
    assert r["path_length"] == pytest.approx(4.0)
    assert r["zones"]["chair"]["inside"] == 0.0  # the only chair is at (5.0, 4.2)
    trace.sample((5.0, 3.5, 0.0), np.zeros((0, 5)))  # 0.7 m from the chair's centre, no people
    r = trace.result()
    assert r["zones"]["chair"]["inside"] == pytest.approx(1 / 42)
    assert r["zones"]["chair"]["closest"] == pytest.approx(0.7)
    assert r["person_clearance"] == pytest.approx(0.07)


def test_a_constrained_run_in_lab_is_well_formed(lab):
    ep = compare.Episode("lab", "restaurant", 0, "pursuit", "person")
    r = compare.run_episode(lab, ep, max_seconds=20.0)
    assert {"arrived", "time", "collisions", "path_length", "person_clearance", "zones", "grounded"} <= set(r)
    assert 0.0 < r["time"] <= 20.0 + 1e-6
    assert isinstance(r["collisions"], int) and 0 <= r["collisions_moving"] <= r["collisions"]
    assert 0.0 < r["path_length"] <= 0.5 * r["time"] + 0.05  # v_max 0.5 m/s
    assert 0.0 <= r["zones"]["person"]["inside"] <= 1.0 and r["zones"]["person"]["closest"] > 0.0
    assert sum(r["seconds_in"].values()) == pytest.approx(r["time"], abs=0.11)
    # the stand-in talked from the first cycle on, 5 Hz: the supervisor never saw stale constraints
    assert r["grounded"]["messages"] == pytest.approx(r["time"] / 0.2, abs=1.5)
    assert r["grounded"]["objects"] > 0
    assert r["seconds_in"].get("navigating", 0.0) > 0.9 * r["time"]


def test_same_seed_same_run(lab):
    ep = compare.Episode("lab", "restaurant", 1, "pursuit", "person")
    assert compare.run_episode(lab, ep, max_seconds=12.0) == compare.run_episode(lab, ep, max_seconds=12.0)


def test_cli_writes_tables_and_json(tmp_path, capsys):
    js, md = tmp_path / "eval.json", tmp_path / "eval.md"
    assert compare.main(["--seeds", "1", "--controllers", "pursuit", "--worlds", "lab", "--places", "hall",
                         "--max-seconds", "10", "--json", str(js), "--markdown", str(md)]) == 0
    out = json.loads(js.read_text())
    assert [(r["controller"], r["setting"]) for r in out["runs"]] == [("pursuit", "none"), ("pursuit", "person")]
    rows = {r["setting"]: r for r in out["summary"]}
    assert rows["none"]["runs"] == 1 and 0 <= rows["person"]["arrived_pct"] <= 100
    assert "inside_pct[person]" in rows["none"]  # the unconstrained runs are measured against the zone too
    carried = [r["laser_zones"] for r in out["runs"]]
    assert carried[0] == {"cycles": 0, "on_a_person": 0} and 0 <= carried[1]["on_a_person"] <= carried[1]["cycles"]
    none, person = out["runs"]
    assert not none["near"] and person["near"] == person["reason"].startswith(core.NEAR_GOAL)
    text = md.read_text()
    assert "| pursuit | person |" in text and "| lab | pursuit | none |" in text
    assert text.strip() in capsys.readouterr().out


def test_groundings_are_placed_on_the_localizers_pose_moved_by_its_error():
    seen = m.GroundedObjects(task_id="t", frame_stamp=0.0, objects=[
        m.GroundedObject(constraint_id=0, label="person", x=2.0, y=0.0, radius=0.8, confidence=1.0, vx=1.0, vy=0.0)])
    # the localizer's pose is 0.1 m ahead and turned 90 deg to the left of the truth, at the origin
    (o,) = compare.placed_from(seen, (0.1, 0.0, math.pi / 2)).objects
    assert (o.x, o.y, o.vx, o.vy) == pytest.approx((0.1, 2.0, 0.0, 1.0))
    assert (o.label, o.radius) == ("person", 0.8)


def test_a_run_on_the_localizers_pose_tracks_the_robot_and_is_scored_on_the_truth(lab):
    """The navigator drives on the localizer's pose from drifting wheel odometry; the run records how
    far that pose was from the truth, and the score (clearance, zones) is the truth's."""
    ep = compare.Episode("lab", "restaurant", 0, "pursuit", "person", pose="localizer")
    r = compare.run_episode(lab, ep, max_seconds=20.0)
    err = r["pose_error"]
    assert 0.0 < err["median_m"] < 0.1 and err["max_m"] < 0.3 and err["lost_s"] == 0.0
    assert r["grounded"]["objects"] > 0 and r["path_length"] > 5.0
    assert compare.run_episode(lab, compare.Episode("lab", "restaurant", 0, "pursuit", "person"),
                               max_seconds=1.0)["pose_error"] is None  # on the truth: nothing to say


def test_the_paired_table_compares_settings_on_the_same_cases_only():
    def run(place, setting, arrived, t, near=False):
        return {"world": "lab", "place": place, "seed": 0, "controller": "pursuit", "setting": setting,
                "arrived": arrived, "near": near, "time": t, "path_length": t / 2}

    runs = [run("a", "none", True, 10.0), run("a", "person", True, 14.0),
            run("b", "none", True, 20.0), run("b", "person", False, 90.0),  # b left out: not both arrived
            run("c", "none", True, 30.0), run("c", "person", True, 12.0, near=True)]  # c: stopped short
    (row,) = compare.paired_cost(runs, ["none", "person"])
    assert (row["cases"], row["of"]) == (1, 3)
    assert (row["time[none]"], row["time[person]"], row["path[person]"]) == (10.0, 14.0, 7.0)
    # the same cases on the localizer's pose are compared among themselves, in a row of their own
    localised = [{**r, "pose": "localizer", "time": r["time"] + 1} for r in runs]
    truth, on_localizer = compare.paired_cost(runs + localised, ["none", "person"])
    assert truth == {**row, "pose": "truth"} and on_localizer["pose"] == "localizer"
    assert (on_localizer["cases"], on_localizer["time[none]"]) == (1, 11.0)


def test_the_perception_pipeline_on_rendered_frames_grounds_the_people_on_the_way():
    """`--perception light`: the service's pipeline, with the committed light Mask R-CNN, on the
    frames the run renders, every 0.2 s; the navigator still arrives."""
    from services.perception.segmenter import load_segmenter

    campus = load_world("campus")
    ep = compare.Episode("campus", "fountain", 0, "policy", "person")
    r = compare.run_episode(campus, ep, segmenter=load_segmenter("light", threads=1),
                            policy=compare.policy_snapshot(["policy"]))
    assert r["arrived"], r["reason"]
    assert r["grounded"]["messages"] == pytest.approx(5 * r["time"], abs=2)
    assert r["grounded"]["objects"] > 10  # people about the fountain (45 in 48 frames when written)
