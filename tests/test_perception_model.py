"""The segmenters: the light model loads and finds a person in a rendered frame (once trained); the
paper's ResNet-50 model refuses a missing or wrong weights file with a clear message."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.perception.segmenter import (LIGHT_WEIGHTS, RESNET50_SHA256_PREFIX, LightConfig, WeightsError,
                                           build_light_model, load_segmenter, save_light_weights)
from services.perception.testing import person_views
from shared.coco import LABELS


def test_resnet50_missing_weights_file_says_where_to_put_it(tmp_path):
    with pytest.raises(WeightsError, match="maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth"):
        load_segmenter("resnet50", tmp_path / "nope.pth")


def test_resnet50_wrong_file_fails_the_hash_check(tmp_path):
    bad = tmp_path / "maskrcnn_resnet50_fpn_coco.pth"
    bad.write_bytes(b"not the weights")
    with pytest.raises(WeightsError, match=RESNET50_SHA256_PREFIX):
        load_segmenter("resnet50", bad)


def test_light_weights_round_trip_fp16_and_reject_other_files(tmp_path):
    torch.manual_seed(0)
    m = build_light_model(LightConfig())
    p = tmp_path / "light.pt"
    save_light_weights(m, LightConfig(), p, {"iteration": 7})
    assert p.stat().st_size < 30e6
    seg = load_segmenter("light", p)
    assert seg.meta["iteration"] == 7
    assert seg.labels == frozenset(LABELS)  # no label list and no evaluation: nothing to say it cannot see
    save_light_weights(m, LightConfig(), p, {"labels": ["person", "chair"]})
    assert load_segmenter("light", p).labels == {"person", "chair"}
    out = seg.detect(np.zeros((240, 320, 3), np.uint8))
    assert isinstance(out, list)
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(WeightsError):
        load_segmenter("light", tmp_path / "junk.pt")
    with pytest.raises(WeightsError, match="train-perception"):
        load_segmenter("light", tmp_path / "missing.pt")
    with pytest.raises(ValueError):
        seg.detect(np.zeros((240, 320), np.uint8))


@pytest.mark.skipif(not LIGHT_WEIGHTS.exists(), reason="no trained light model yet")
def test_light_model_detects_a_person_in_a_rendered_frame():
    from services.sim import SimConfig, Simulation

    assert LIGHT_WEIGHTS.stat().st_size < 30e6
    seg = load_segmenter("light", score_threshold=0.3)
    # what it has learnt from the simulator's renders, which nlp checks a constraint against
    assert {"person", "chair", "bench", "bicycle", "dining table"} <= seg.labels
    assert len(seg.labels) == 15 and not {"umbrella", "dog"} & seg.labels
    sim = Simulation("campus", seed=11, config=SimConfig())
    views = person_views(sim, 4, np.random.default_rng(4), dist=(2.0, 3.0), min_area=2500, clear_only=True)
    sim.close()
    found = 0
    for frame, mask, _, _ in views:
        for d in seg.detect(frame.color):
            if d.label == "person" and d.mask.shape == mask.shape:
                iou = (d.mask & mask).sum() / (d.mask | mask).sum()
                if iou > 0.5:
                    found += 1
                    break
    assert found >= len(views) // 2, f"a person found in {found} of {len(views)} frames"
