"""RGB-D camera: depth against true distance, masks against labels, frame conventions."""

import math

import numpy as np
import pytest

import services.sim  # noqa: F401  (sets MUJOCO_GL=egl before MuJoCo is first imported: run alone, headless)

pytest.importorskip("mujoco")

from services.sim import SimConfig, Simulation  # noqa: E402
from services.sim.testworld import test_world as make_world  # noqa: E402


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    group = {"name": "g", "count": 1, "spawn": [8.0, 6.5, 8.2, 6.7], "goals": [[8.1, 6.6]], "react_to_robot": False}
    world = make_world(tmp_path_factory.mktemp("w"), pedestrians=[group], robot_start=(3.0, 2.0, 0.0))
    s = Simulation(world, config=SimConfig())
    yield s
    s.close()


def test_rgbd_shapes_and_frames(sim):
    f = sim.render_rgbd()
    assert f.color.shape == (240, 320, 3) and f.color.dtype == np.uint8
    assert f.depth.shape == (240, 320) and f.depth.dtype == np.float32
    assert f.instances.shape == (240, 320) and f.instances.dtype == np.int32
    fx, fy, cx, cy = f.intrinsics
    assert 2 * math.degrees(math.atan(160 / fx)) == pytest.approx(60.0)
    R = f.camera_to_base[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3)) and np.allclose(R[:, 2], [1, 0, 0])  # optical z = base x


def test_depth_matches_true_distance(sim):
    sim.set_robot_pose((3.0, 2.0, 0.0))  # inner wall face at x = 6.0, camera 0.12 m ahead of base
    f = sim.render_rgbd()
    cam_x = f.camera_to_base[0, 3]
    expected = 6.0 - 3.0 - cam_x
    assert f.depth[120, 160] == pytest.approx(expected, abs=0.02)
    # a pixel off-centre on the same wall plane: z-depth is the same, and back-projection lands on x = 6
    u, v = 60, 100
    z = f.depth[v, u]
    fx, fy, cx, cy = f.intrinsics
    p_cam = np.array([(u - cx) / fx * z, (v - cy) / fy * z, z, 1.0])
    p_base = f.camera_to_base @ p_cam
    assert 3.0 + p_base[0] == pytest.approx(6.0, abs=0.02)


def test_sky_is_no_return(sim):
    sim.set_robot_pose((1.0, 6.5, 0.0))
    f = sim.render_rgbd()
    # the room is 2.5 m high with no ceiling: the top rows beyond the far wall see the sky
    assert (f.depth[0] == 0).any()


def test_person_in_front_is_labelled_person(sim):
    sim.set_people(np.array([[5.0, 4.0, 0.0, 0.0]]))
    sim.set_robot_pose((3.0, 4.0, 0.0))  # person 2 m ahead
    f = sim.render_rgbd()
    iid = int(f.instances[120, 160])
    assert iid > 0 and f.instance_labels[iid] == ("person", "person/0")
    # the centre ray (0.45 m high) meets the legs, at most one leg radius before the person's centre
    assert 2.0 - 0.12 - 0.1 < f.depth[120, 160] < 2.0 - 0.12 + 0.01
    assert (f.instances == iid).sum() > 500


def test_object_mask_label(tmp_path):
    table = {"id": "t", "label": "dining table", "pose": [4.5, 4.0, 0.0]}
    chair = {"id": "c", "label": "chair", "pose": [4.5, 6.0, 0.0]}
    sim = Simulation(make_world(tmp_path, objects=[table, chair], robot_start=(2.5, 4.0, 0.0)),
                     config=SimConfig(people=False))
    f = sim.render_rgbd()
    labels = set(f.instance_labels.values())
    assert ("dining table", "t") in labels
    tid = [k for k, v in f.instance_labels.items() if v[1] == "t"][0]
    ys, xs = np.nonzero(f.instances == tid)
    assert abs(xs.mean() - 160) < 20  # straight ahead
    sim.close()
