"""Dataset exporter (COCO) and world drawing."""

import json

import cv2
import numpy as np
import pytest

from services.sim.export_dataset import export, rle_decode, rle_encode
from shared.coco import ID_OF


def test_rle_roundtrip():
    rng = np.random.default_rng(0)
    for _ in range(5):
        m = rng.random((7, 9)) < 0.4
        r = rle_encode(m)
        assert sum(r["counts"]) <= m.size and np.array_equal(rle_decode(r), m)


def test_export_small_dataset(tmp_path):
    pytest.importorskip("mujoco")
    stats = export(tmp_path, count=4, seed=3)
    d = json.loads((tmp_path / "annotations.json").read_text())
    assert stats["images"] == len(d["images"]) == 4
    assert {c["id"] for c in d["categories"]} == set(ID_OF.values())
    per_image = {}
    for a in d["annotations"]:
        m = rle_decode(a["segmentation"])
        assert m.sum() == a["area"] >= 80 and a["iscrowd"] == 0
        x, y, w, h = a["bbox"]
        ys, xs = np.nonzero(m)
        assert (xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1) == (x, y, w, h)
        per_image[a["image_id"]] = per_image.get(a["image_id"], 0) + 1
    assert all(1 <= n <= 8 for n in per_image.values()) and len(per_image) == 4
    im = d["images"][0]
    assert cv2.imread(str(tmp_path / im["file_name"])).shape == (240, 320, 3)
    depth = cv2.imread(str(tmp_path / im["depth_file_name"]), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == (240, 320)


def test_draw_world(tmp_path):
    from services.sim.draw import main
    out = tmp_path / "lab.png"
    main(["--world", "lab", "--out", str(out), "--ppm", "10"])
    assert cv2.imread(str(out)).shape == (240, 400, 3)
