"""`snhi score`: a hand-made MCAP log of the lab, whose outcome, zones, collisions and perception
figures are known, scored by the command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.cli import main
from services.cli.score import score_log
from shared import keys, messages
from shared.mcaplog import LogWriter

ROBOT = "tb1"
PERSON = (6.0, 12.3)  # in the lab's hall, 0.3 m beside the robot's line y = 12
BEHIND = (1.0, 12.0)  # always behind the robot: never in the camera's view


def robot_x(t: float) -> float:
    return 3.0 + (t - 100.0)  # east along y = 12 at 1 m/s, from t = 100 to 104


def grounded(frame_stamp: float, objects: list[tuple[str, float, float, int]], cid: int) -> messages.GroundedObjects:
    return messages.GroundedObjects(task_id="t1", frame_stamp=frame_stamp, objects=[
        messages.GroundedObject(constraint_id=cid, label=label, x=x, y=y, radius=0.8 if cid >= 0 else 0.0,
                                confidence=0.9, track_id=track) for label, x, y, track in objects])


@pytest.fixture
def log(tmp_path):
    path = tmp_path / "run.mcap"
    with LogWriter(path) as w:
        def put(topic, msg, t):
            w.write(topic.key(ROBOT), messages.encode(msg), log_time=t, publish_time=t)

        people = np.array([[*PERSON, 0.0, 0.0, 0.25], [*BEHIND, 0.0, 0.0, 0.25]], np.float32)
        for k in range(21):  # truth at 5 Hz, stamped on the simulator's clock (here the same as the log's)
            t = 100.0 + 0.2 * k
            put(keys.SIM_TRUTH, messages.SimTruth(sim_time=t - 100.0, robot_pose=[robot_x(t), 12.0, 0.0], people=people,
                                                  collisions=int(t >= 102.0), world="lab", stamp=t), t)
        for k in range(100):  # driving, but for a stop of 0.4 s beside the person; the pose 5 cm off for 1 s
            t = 99.9 + 0.05 * k
            v = 0.0 if 102.44 < t < 102.84 else 1.0
            y = 12.05 if 101.0 <= t < 102.0 else 12.0
            put(keys.ODOM, messages.Odometry(x=robot_x(t), y=y, yaw=0.0, v=v, stamp=t), t)
        put(keys.TASK, messages.Task(task_id="t1", revision=1, goal_place="hall", goal_xy=[7.0, 12.0],
                                     constraints=[messages.Constraint(id=0, phrase="keep away from people",
                                                                      object="people", label="person", radius=0.8)],
                                     instruction="go to the hall and keep away from people", stamp=100.0), 100.0)
        put(keys.SIM_COLLISION, messages.Collision(sim_time=2.0, what="person", label="person", x=5.0, y=12.0,
                                                   stamp=102.0), 102.0)
        # three camera frames, each grounded 0.2 s after it was sent: the person 0.1 m off twice (in
        # the first frame also found a second time, 0.11 m from the first), then
        # missed with a wrong person elsewhere and the one behind the robot, who is there though no
        # view of the camera holds her; a chair (no constraint's label) is not scored
        frames = {100.5: [("person", PERSON[0] + 0.1, PERSON[1], 1), ("person", PERSON[0], PERSON[1] - 0.05, 4)],
                  101.5: [("person", PERSON[0], PERSON[1] + 0.1, 1)],
                  102.0: [("person", 6.0, 14.0, 2), ("person", *BEHIND, 3)]}
        for stamp, objects in frames.items():
            put(keys.RGBD, messages.RGBDFrame(frame_id=1, width=1, height=1, fx=1.0, fy=1.0, cx=0.0, cy=0.0,
                                              color_jpeg=b"", depth_png=b"", camera_to_base=np.eye(4),
                                              base_pose=[robot_x(stamp), 12.0, 0.0], stamp=stamp), stamp + 0.01)
            put(keys.CONSTRAINTS, grounded(stamp, objects, 0), stamp + 0.21)
            put(keys.DETECTIONS, grounded(stamp, [("chair", robot_x(stamp) + 1.0, 12.0, 9)], -1), stamp + 0.21)
        for t in (101.0, 104.0):  # heartbeats repeat; the first final status ends the task
            put(keys.STATUS, messages.Status(node="onboard", state=messages.State.NAVIGATING, task_id="t1"), t - 0.5)
        put(keys.STATUS, messages.Status(node="onboard", state=messages.State.ARRIVED, reason="within 0.3 m",
                                         task_id="t1"), 104.0)
        put(keys.STATUS, messages.Status(node="onboard", state=messages.State.ARRIVED, task_id="t1"), 104.2)
        # a stop said after the arrival (an nlp that did not know) cancels nothing: t1 arrived
        put(keys.TASK, messages.Task(task_id="t1", revision=2, goal_place="hall", goal_xy=[7.0, 12.0], active=False,
                                     instruction="stop", stamp=104.3), 104.3)
        # a second task, cancelled by a stop sent past nlp (task id "": whatever runs)
        put(keys.TASK, messages.Task(task_id="t2", revision=1, goal_place="lift", goal_xy=[32.1, 8.0],
                                     instruction="go to the lift", stamp=104.5), 104.5)
        # the navigator's reply to the stop reached the recorder a little before the stop itself
        put(keys.STATUS, messages.Status(node="onboard", state=messages.State.IDLE, reason="task cancelled",
                                         task_id="t2"), 104.9996)
        put(keys.TASK, messages.Task(task_id="", revision=0, goal_place="", goal_xy=[], active=False,
                                     instruction="stop", stamp=105.0), 105.0)
    return path


def test_a_task_is_scored_against_the_truth(log):
    score = score_log(str(log))
    assert (score["robot"], score["world"], len(score["tasks"])) == (ROBOT, "lab", 2)
    t = score["tasks"][0]
    assert (t["task_id"], t["outcome"], t["goal"]) == ("t1", "arrived", "hall")
    assert t["seconds"] == pytest.approx(4.0) and t["path_length"] == pytest.approx(4.0, abs=1e-4)
    assert t["left"] == pytest.approx(0.0, abs=1e-4)  # it ended at (7, 12)
    assert (t["collisions"], t["collisions_by_kind"], t["collisions_moving"]) == (1, {"person": 1}, 1)
    # inside the person's 0.8 m zone while |x - 6| < sqrt(0.8² - 0.3²) = 0.74: x = 5.4 .. 6.6, 7 of 21 samples
    assert t["zones"]["person"]["inside"] == pytest.approx(7 / 21)
    assert t["zones"]["person"]["inside_driving"] == pytest.approx(5 / 21)  # not at x = 5.6 and 5.8, standing
    assert t["zones"]["person"]["closest"] == pytest.approx(0.3, abs=1e-4)
    assert t["person_clearance"] == pytest.approx(0.3 - 0.25 - 0.18, abs=1e-4)
    p = t["perception"]
    assert (p["frames"], p["visible"], p["found"], p["objects"], p["objects_near"]) == (3, 3, 2, 5, 5)
    assert p["recall"] == pytest.approx(2 / 3, abs=1e-3) and p["precision"] == pytest.approx(4 / 5, abs=1e-3)
    assert p["duplicates"] == 1
    assert (p["error_median"], p["error_p90"]) == pytest.approx((0.075, 0.095), abs=1e-3)  # errors 0.05 and 0.1
    assert p["latency_median"] == pytest.approx(0.2, abs=1e-6)
    assert p["first_after"] == pytest.approx(0.71, abs=1e-6)
    # the pose it drove on against the truth: 81 samples, t = 100 to 104 at 20 Hz, 20 of them 5 cm off
    assert t["pose_error"]["samples"] == 81 and t["pose_error"]["max"] == pytest.approx(0.05, abs=1e-4)
    assert t["pose_error"]["median"] == pytest.approx(0.0, abs=1e-4) and score["all"]["pose_error_max"] == t["pose_error"]["max"]
    cancelled = score["tasks"][1]
    assert (cancelled["outcome"], cancelled["perception"]) == ("cancelled", None)
    assert "stop" in cancelled["reason"]
    assert score["all"]["outcomes"] == {"arrived": 1, "cancelled": 1} and score["all"]["collisions"] == 1
    assert score["all"]["zones_inside"] == {"person": pytest.approx(7 / 21, abs=1e-4)}  # the one task with a zone


def test_snhi_score_prints_each_task_and_its_json(log, capsys):
    assert main(["score", str(log)]) == 0
    out = capsys.readouterr().out
    assert "outcome arrived (within 0.3 m)" in out and "found 2 of 3 visible" in out and "outcome cancelled" in out
    assert "all 2 tasks: 1 arrived, 1 cancelled" in out
    assert main(["score", str(log), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["tasks"][0]["collisions"] == 1


def test_a_log_without_the_simulators_truth_is_refused_with_the_reason(tmp_path, capsys):
    path = tmp_path / "robot.mcap"
    with LogWriter(path) as w:
        w.write(keys.ODOM.key(ROBOT), messages.encode(messages.Odometry(x=0.0, y=0.0, yaw=0.0)))
    assert main(["score", str(path), "--world", "lab"]) == 2
    assert "no sim/truth in the log" in capsys.readouterr().err
