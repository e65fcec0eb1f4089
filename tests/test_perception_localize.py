"""Localisation: the transform chain on hand-made poses, robust depth, and people in the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.perception.localize import (Localized, backproject, camera_to_map, localize, localize_box_mean,
                                          one_per_object, pose_matrix, robust_depth, transform)
from services.perception.segmenter import Detection
from services.perception.testing import person_views
from shared import messages

INTR = (277.0, 277.0, 159.5, 119.5)


def optical_to_base(mount=(0.12, 0.0, 0.45), pitch=0.0):
    c, s = math.cos(pitch), math.sin(pitch)
    T = np.eye(4)
    T[:3, 0] = (0, -1, 0)
    T[:3, 1] = (-s, 0, -c)
    T[:3, 2] = (c, 0, -s)
    T[:3, 3] = mount
    return T


def test_pose_matrix_rotates_and_translates():
    T = pose_matrix(1.0, 2.0, math.pi / 2)
    np.testing.assert_allclose(transform(T, np.array([1.0, 0, 0])), [1.0, 3.0, 0], atol=1e-12)
    np.testing.assert_allclose(transform(T, np.array([0, 1.0, 0])), [0.0, 2.0, 0], atol=1e-12)


def test_camera_to_map_chain_on_hand_made_poses():
    cam = optical_to_base()
    # the optical axis, 2 m ahead: base (2.12, 0, 0.45); robot at (2, 3) facing +y -> map (2, 5.12)
    T = camera_to_map(cam, [2.0, 3.0, math.pi / 2])
    np.testing.assert_allclose(transform(T, np.array([0, 0, 2.0])), [2.0, 5.12, 0.45], atol=1e-9)
    # optical x (image right) is base -y: with the robot facing +y that is map +x
    np.testing.assert_allclose(transform(T, np.array([0.5, 0, 2.0])), [2.5, 5.12, 0.45], atol=1e-9)
    # optical y (image down) is base -z
    np.testing.assert_allclose(transform(T, np.array([0, 0.3, 2.0])), [2.0, 5.12, 0.15], atol=1e-9)
    # a pixel 100 px right of centre at 3 m: x = 100 * 3 / fx
    p = backproject(159.5 + 100, 119.5, 3.0, INTR)
    np.testing.assert_allclose(p, [100 * 3 / 277.0, 0, 3.0])
    # a pitched camera (looking down 30 deg) sees the floor point on its axis at distance h / sin
    cam = optical_to_base(pitch=math.radians(30))
    T = camera_to_map(cam, [0, 0, 0])
    q = transform(T, np.array([0, 0, 0.45 / math.sin(math.radians(30))]))
    np.testing.assert_allclose(q, [0.12 + 0.45 / math.tan(math.radians(30)), 0, 0], atol=1e-9)


def test_localize_synthetic_box_with_holes_and_background_edges():
    H, W = 240, 320
    depth = np.full((H, W), 6.0, np.float32)  # background wall
    mask = np.zeros((H, W), bool)
    mask[60:200, 140:180] = True
    depth[62:198, 142:178] = 2.0  # the object; the mask's border falls on the wall behind
    rng = np.random.default_rng(0)
    holes = rng.random((H, W)) < 0.2
    depth[holes] = 0.0  # no returns
    z, used = robust_depth(mask, depth)
    assert z == pytest.approx(2.0)
    loc = localize(mask, depth, INTR, optical_to_base(), [0, 0, 0], "box", surface_offset=0.0)
    u = (140 + 179) / 2
    assert loc.range == pytest.approx(2.0)
    assert loc.x == pytest.approx(0.12 + 2.0, abs=1e-6)
    assert loc.y == pytest.approx(-(u - 159.5) * 2.0 / 277.0, abs=0.02)
    assert loc.size == pytest.approx(40 * 2.0 / 277.0, rel=0.15)
    # the box-mean baseline is pulled back by the wall pixels
    base = localize_box_mean([140, 60, 180, 200], depth, INTR, optical_to_base(), [0, 0, 0])
    assert base.range > 2.05


def test_localize_rejects_empty_depth_and_bad_intrinsics():
    mask = np.zeros((240, 320), bool)
    mask[10:50, 10:50] = True
    assert localize(mask, np.zeros((240, 320), np.float32), INTR, optical_to_base(), [0, 0, 0]) is None
    with pytest.raises(ValueError):
        localize(mask, np.ones((240, 320), np.float32), (0, 0, 159.5, 119.5), optical_to_base(), [0, 0, 0])


@pytest.fixture(scope="module")
def campus():
    from services.sim import SimConfig, Simulation

    sim = Simulation("campus", seed=3, config=SimConfig())
    yield sim
    sim.close()


def test_people_in_the_simulator_come_out_within_15cm(campus):
    views = person_views(campus, 12, np.random.default_rng(1), dist=(1.5, 4.5), min_area=600, clear_only=True)
    assert len(views) >= 8
    errs = []
    for frame, mask, truth, _ in views:
        loc = localize(mask, frame.depth, frame.intrinsics, frame.camera_to_base, frame.robot_pose, "person")
        assert loc is not None
        errs.append(math.hypot(loc.x - truth[0], loc.y - truth[1]))
        assert 0.15 < loc.size < 1.0  # a person's width
    errs = np.array(errs)
    assert np.median(errs) < 0.12, errs
    assert (errs < 0.15).mean() >= 0.8, errs
    assert errs.max() < 0.3, errs


def test_one_object_found_twice_is_kept_once_the_more_confident():
    def found(label, score, x, y):
        return Detection(label, score, np.zeros(4, np.float32), np.zeros((1, 1), bool)), \
            Localized(x, y, 1.0, 0.4, 3.0, 100, np.zeros(3))

    located = [found("person", 0.7, 2.0, 1.0), found("person", 0.9, 2.2, 1.1),  # one person, split in two
               found("person", 0.8, 2.0, 1.6),  # another, shoulder to shoulder with the first (0.6 m)
               found("chair", 0.6, 2.0, 1.0)]  # a chair where the first stands is no person
    kept = one_per_object(located)
    assert sorted((d.label, d.score) for d, _ in kept) == [("chair", 0.6), ("person", 0.8), ("person", 0.9)]


class _Fixed:
    """A segmenter that sees the same detections in every frame."""

    def __init__(self, dets):
        self.dets = dets

    def detect(self, color):
        return self.dets


@pytest.mark.parametrize("label, rows, unplaced", [("person", (20, 240), 1), ("chair", (20, 240), 0),
                                                   ("person", (100, 130), 0)])
def test_a_constraint_object_seen_near_without_depth_is_reported_unplaced_not_absent(label, rows, unplaced):
    """Someone nearer than the sensor's minimum range has a mask and no depth: the frame must not say
    "nobody there", or onboard lets their zone go (a review). A chair without depth is no person, and
    a person small in view without depth is beyond the sensor's range (the simulator's 10 m)."""
    from services.perception.pipeline import FramePipeline
    from shared.messages import Constraint

    H, W = 240, 320
    mask = np.zeros((H, W), bool)
    mask[rows[0]:rows[1], 100:220] = True
    depth = np.full((H, W), 6.0, np.float32)
    depth[mask] = 0.0  # no returns under the mask
    det = Detection(label, 0.9, np.array([100, rows[0], 220, rows[1]], np.float32), mask)
    person = Constraint(id=0, phrase="keep away from people", object="people", label="person", radius=0.8)
    found = FramePipeline(_Fixed([det])).run(np.zeros((H, W, 3), np.uint8), depth, INTR, optical_to_base(),
                                             [0, 0, 0], 1.0, [person])
    assert found.constraints == [] and found.counts["detections.no_depth"] == 1
    assert found.unplaced == unplaced


def test_a_person_cut_by_the_side_of_the_image_gets_no_phantom_velocity(campus):
    """The robot turns past people who stand still, so each slides off the image's side: the centre
    of the part in view slid with it, and the tracker read up to 0.7 m/s (a review, M1)."""
    from services.perception.pipeline import FramePipeline
    from services.perception.testing import TruthSegmenter, face
    from services.perception.tracking import Tracker

    people = [messages.Constraint(id=0, phrase="avoid people", object="people", label="person")]
    rng = np.random.default_rng(0)
    cut_speeds, whole_speeds = [], []
    for turn in (0.04, -0.04, 0.04, -0.04):  # rad a frame, 0.4 rad/s at 10 Hz
        still = campus.people().copy()
        still[:, 2:4] = 0.0
        campus.set_people(still)
        i = int(rng.integers(len(still)))
        while not face(campus, still[i, :2], rng.uniform(2.0, 4.0), rng.uniform(-np.pi, np.pi)):
            i = int(rng.integers(len(still)))
        x, y, yaw = campus.robot_pose
        seg = TruthSegmenter()
        pipe = FramePipeline(seg, Tracker())
        for k in range(40):
            campus.set_robot_pose((x, y, yaw + turn * k))
            f = campus.render_rgbd()
            iid = next((q for q, (_, wid) in f.instance_labels.items() if wid == f"person/{i}"), None)
            if iid is None:
                break  # out of view
            seg.register(f.color, f.instances, {iid: f.instance_labels[iid]})
            seen = pipe.run(f.color, f.depth, f.intrinsics, f.camera_to_base, f.robot_pose, 0.1 * k, people)
            if seen.constraints:
                o = seen.constraints[0]
                cols = np.flatnonzero((f.instances == iid).any(axis=0))
                cut = cols[0] == 0 or cols[-1] == f.instances.shape[1] - 1
                (cut_speeds if cut else whole_speeds).append(math.hypot(o.vx, o.vy))
    assert len(cut_speeds) >= 10 and len(whole_speeds) >= 20
    assert max(cut_speeds) < 0.15, cut_speeds  # was 0.22 m/s on average, up to 0.7
    assert max(whole_speeds) < 0.15, whole_speeds


def test_a_frame_larger_than_the_models_work_at_is_shrunk_with_its_intrinsics(campus):
    """A 4096 x 3072 frame cost ~100 MB and ~0.2 s per detection (a review): it is shrunk by a whole
    factor first, and an object is placed where it is in the frame as the camera gave it."""
    from services.perception.pipeline import WORK_MAX_SIDE, working_size

    frame, mask, truth, _ = person_views(campus, 1, np.random.default_rng(3), dist=(2.0, 3.0), min_area=1500,
                                         clear_only=True)[0]
    k = 12  # 3840 x 2880, as a high-resolution camera would see the same scene
    big = [np.repeat(np.repeat(a, k, axis=0), k, axis=1) for a in (frame.color, frame.depth, mask)]
    fx, fy, cx, cy = frame.intrinsics
    intr = (fx * k, fy * k, (cx + 0.5) * k - 0.5, (cy + 0.5) * k - 0.5)
    color, depth, small_intr = working_size(big[0], big[1], intr)
    assert max(color.shape[:2]) <= WORK_MAX_SIDE and color.shape[:2] == depth.shape and color.dtype == np.uint8
    f = big[0].shape[1] // color.shape[1]
    small_mask = big[2][f // 2::f, f // 2::f][:depth.shape[0], :depth.shape[1]]
    at = localize(small_mask, depth, small_intr, frame.camera_to_base, frame.robot_pose, "person")
    ref = localize(mask, frame.depth, frame.intrinsics, frame.camera_to_base, frame.robot_pose, "person")
    assert math.hypot(at.x - ref.x, at.y - ref.y) < 0.03 and math.hypot(at.x - truth[0], at.y - truth[1]) < 0.2
    same = working_size(frame.color, frame.depth, frame.intrinsics)  # a camera's usual size: as it is
    assert same[0] is frame.color and same[2] == frame.intrinsics


def test_max_range_is_the_distance_to_the_object_not_its_depth():
    """At the side of the image an object 15% farther than --max-range had the same depth (a review)."""
    from services.perception.pipeline import FramePipeline

    depth = np.zeros((240, 320), np.float32)
    mask = np.zeros((240, 320), bool)
    mask[60:200, 280:300] = True  # a person at the image's right side, 7.5 m deep: 8.3 m away
    depth[mask] = 7.5

    class OnePerson:
        labels = frozenset({"person"})

        def detect(self, color):
            return [Detection("person", 0.9, np.array([280, 60, 300, 200], np.float32), mask)]

    people = [messages.Constraint(id=0, phrase="avoid people", object="people", label="person")]
    pipe = FramePipeline(OnePerson(), max_range=8.0)
    out = pipe.run(np.zeros((240, 320, 3), np.uint8), depth, INTR, optical_to_base(), (0.0, 0.0, 0.0), 1.0, people)
    assert out.constraints == [] and out.counts["detections.too_far"] == 1
    out = FramePipeline(OnePerson(), max_range=9.0).run(np.zeros((240, 320, 3), np.uint8), depth, INTR,
                                                         optical_to_base(), (0.0, 0.0, 0.0), 1.0, people)
    assert len(out.constraints) == 1 and 8.0 < math.hypot(out.constraints[0].x, out.constraints[0].y) < 9.0
