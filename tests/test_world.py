import json

import numpy as np
import pytest
import yaml

from shared.coco import ID_OF
from shared.world import WorldError, load_semantic_map, load_world
from services.sim.testworld import write_test_world

CAMPUS_PLACES = ["office building", "post office", "cafe", "thrift shop", "school", "table area", "playground",
                 "library", "bus stop", "parking lot", "fountain", "garden"]
LAB_PLACES = ["restaurant", "information desk", "laboratory", "lift", "hall", "rest region", "workstation",
              "meeting room", "printer room", "kitchen", "toilet", "stairs"]


@pytest.mark.parametrize("name,places,min_size", [("campus", CAMPUS_PLACES, (40, 30)), ("lab", LAB_PLACES, (30, 20))])
def test_shipped_worlds_load(name, places, min_size):
    w = load_world(name)
    assert w.map.resolution == 0.05
    assert w.map.size_m[0] >= min_size[0] and w.map.size_m[1] >= min_size[1]
    for p in places:
        assert p in w.semantic, p
    assert all(o.label in ID_OF for o in w.objects)
    assert sum(g.count for g in w.pedestrians) >= 10
    reach = w.reachable_mask()
    for p in w.places:  # every place is reachable free space
        r, c = w.map.world_to_cell(p.xy)
        assert reach[r, c], p.name


def test_campus_has_people_in_cafe_and_objects():
    w = load_world("campus")
    labels = {o.label for o in w.objects}
    assert {"dining table", "chair", "bench", "potted plant", "car"} <= labels
    assert any("cafe" in g.name for g in w.pedestrians)


def test_semantic_map_minimal_form_loads_alone(tmp_path):
    p = tmp_path / "places.json"
    p.write_text(json.dumps({"name": "x", "places": [{"name": "cafe", "xy": [24.0, 10.0]}]}))
    sm = load_semantic_map(p)
    assert sm.names() == ["cafe"] and sm["CAFE"].xy == (24.0, 10.0)
    lab = load_semantic_map("shared/worlds/lab/places.json")
    assert lab.find("elevator").name == "lift"


def test_world_cell_roundtrip(tmp_path):
    w = load_world(write_test_world(tmp_path))
    xy = np.array([[1.23, 4.56], [9.7, 0.3]])
    rc = w.map.world_to_cell(xy)
    assert np.allclose(w.map.cell_to_world(rc), xy, atol=w.map.resolution / 2 + 1e-9)
    r, c = w.map.world_to_cell((6.2, 2.0))
    assert w.map.occupied[r, c]  # inner wall
    r, c = w.map.world_to_cell((3.0, 3.0))
    assert not w.map.occupied[r, c]
    assert w.map.shape == (160, 200)
    # the image is stored ROS-style: first row = top of the map
    assert w.map.to_image()[0, 100] == 0 and w.map.to_image()[20, 20] == 254


def _expect_error(folder, match):
    with pytest.raises(WorldError, match=match) as e:
        load_world(folder)
    return e.value


def test_error_missing_image(tmp_path):
    write_test_world(tmp_path)
    (tmp_path / "map.png").unlink()
    err = _expect_error(tmp_path, "map image 'map.png' not found")
    assert err.path.name == "map.yaml"


def test_error_place_outside_map(tmp_path):
    write_test_world(tmp_path, places=[{"name": "moon", "xy": [50.0, 1.0]}])
    err = _expect_error(tmp_path, "place 'moon' .* outside the map")
    assert err.path.name == "places.json"


def test_error_place_inside_wall_or_object(tmp_path):
    write_test_world(tmp_path, places=[{"name": "wall", "xy": [6.2, 2.0]}])
    _expect_error(tmp_path, "place 'wall' .* inside a wall")
    obj = {"id": "t1", "label": "dining table", "pose": [3.0, 6.0, 0.0]}
    write_test_world(tmp_path, objects=[obj], places=[{"name": "table", "xy": [3.0, 6.0]}])
    _expect_error(tmp_path, "place 'table' .* inside an obstacle \\(object 't1'\\)")


def test_error_place_unreachable(tmp_path):
    # a place in a sealed pocket: wall off the right part of the room
    write_test_world(tmp_path, places=[{"name": "x", "xy": [8.0, 2.0]}],
                     objects=[{"id": "wall_block", "label": "refrigerator", "shape": "box", "size": [0.4, 3.0, 2.0],
                               "pose": [6.2, 6.3, 0.0]}])
    _expect_error(tmp_path, "place 'x' .* cannot be reached")


def test_error_unknown_label(tmp_path):
    write_test_world(tmp_path, objects=[{"id": "f", "label": "fountain", "pose": [3, 6, 0]}])
    err = _expect_error(tmp_path, "object 'f': unknown COCO label 'fountain'")
    assert err.path.name == "world.yaml"


def test_error_bad_shape(tmp_path):
    write_test_world(tmp_path, objects=[{"id": "s", "label": "chair", "shape": "sphere", "size": [1, 1, 1], "pose": [3, 6, 0]}])
    _expect_error(tmp_path, "object 's': bad shape 'sphere'")
    write_test_world(tmp_path, objects=[{"id": "s", "label": "chair", "shape": "box", "size": [1, -1, 1], "pose": [3, 6, 0]}])
    _expect_error(tmp_path, "object 's': box size must be")


def test_error_bad_yaml_and_group(tmp_path):
    write_test_world(tmp_path, pedestrians=[{"name": "g", "count": 2, "spawn": [1, 1, 3, 3]}])
    _expect_error(tmp_path, "pedestrian group 'g': give exactly one of goal_region, goals, route")
    (tmp_path / "map.yaml").write_text(yaml.safe_dump({"image": "map.png", "resolution": 0.05}))
    _expect_error(tmp_path, "missing key 'origin'")


def test_static_occupancy_includes_objects(tmp_path):
    w = load_world(write_test_world(tmp_path, objects=[{"id": "t", "label": "dining table", "pose": [3.0, 6.0, 0.0]}]))
    r, c = w.map.world_to_cell((3.0, 6.0))
    assert not w.map.occupied[r, c] and w.static_occupancy.occupied[r, c]
    r, c = w.map.world_to_cell((3.7, 6.0))  # table is 1.2 m long: x in [2.4, 3.6]
    assert not w.static_occupancy.occupied[r, c]
