"""Perception: the light Mask R-CNN's frame rate on 2 CPU threads at 320x240, and localisation error
against the simulator's ground truth (mask median depth vs the whole-box mean depth baseline)."""

from __future__ import annotations

import math
import time

import numpy as np
import torch

from services.perception.localize import localize, localize_box_mean, localize_mask_mean
from services.perception.segmenter import LIGHT_WEIGHTS, RESNET50_WEIGHTS, WeightsError, load_segmenter
from services.perception.testing import person_views
from shared.images import decode_rgbd, encode_rgbd


def _views(n: int, seed: int):
    from services.sim import SimConfig, Simulation

    out = []
    for world in ("campus", "lab"):
        sim = Simulation(world, seed=seed, config=SimConfig())
        out += person_views(sim, n // 2, np.random.default_rng(seed), dist=(1.2, 6.0), min_area=200)
        sim.close()
    return out


def _timing(seg, frames, warmup: int = 2):
    for f in frames[:warmup]:
        seg.detect(f.color)
    lat = []
    for f in frames:
        t = time.perf_counter()
        seg.detect(f.color)
        lat.append(time.perf_counter() - t)
    return np.array(lat) * 1000


def run(quick: bool = False) -> dict:
    n_loc, n_time = (20, 8) if quick else (120, 40)
    threads_before = torch.get_num_threads()
    torch.set_num_threads(2)
    rows, notes = [], []
    views = _views(n_loc, seed=21)
    # -- localisation against ground truth, ground-truth masks (isolates the geometry)
    ours, base, paper = [], [], []
    for frame, mask, truth, _ in views:
        loc = localize(mask, frame.depth, frame.intrinsics, frame.camera_to_base, frame.robot_pose, "person")
        ys, xs = np.nonzero(mask)
        b = localize_box_mean([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], frame.depth, frame.intrinsics,
                              frame.camera_to_base, frame.robot_pose)
        pm = localize_mask_mean(mask, frame.depth, frame.intrinsics, frame.camera_to_base, frame.robot_pose)
        if loc is None or b is None or pm is None:
            continue
        ours.append(math.hypot(loc.x - truth[0], loc.y - truth[1]))
        base.append(math.hypot(b.x - truth[0], b.y - truth[1]))
        paper.append(math.hypot(pm.x - truth[0], pm.y - truth[1]))
    ours, base, paper = np.array(ours), np.array(base), np.array(paper)
    rows.append({"metric": f"person localisation error, true masks, median / p90, m ({len(ours)} views, 1.2-6 m)",
                 "value": f"{np.median(ours):.3f} / {np.percentile(ours, 90):.3f}",
                 "baseline": f"box mean depth {np.median(base):.3f} / {np.percentile(base, 90):.3f}; "
                             f"mask mean depth (the paper) {np.median(paper):.3f} / {np.percentile(paper, 90):.3f}",
                 "target": "median < 0.15 m", "ok": bool(np.median(ours) < 0.15)})
    # -- the light model
    if LIGHT_WEIGHTS.exists():
        seg = load_segmenter("light", score_threshold=0.5)
        it = seg.meta.get("iteration")
        frames = [v[0] for v in views[:n_time]]
        lat = _timing(seg, frames)
        fps = 1000.0 / lat.mean()
        # decode + detect + localise, as the node does per frame
        msgs = [encode_rgbd(f, k, 0.0) for k, f in enumerate(frames)]
        t = time.perf_counter()
        for m in msgs:
            color, depth = decode_rgbd(m)
            for d in seg.detect(color):
                localize(d.mask, depth, (m.fx, m.fy, m.cx, m.cy), m.camera_to_base, m.base_pose, d.label)
        pipe = (time.perf_counter() - t) / len(msgs) * 1000
        base_txt = "no ResNet-50 weights file"
        if RESNET50_WEIGHTS.exists():
            try:
                big = load_segmenter("resnet50")
                bl = _timing(big, frames[:5], warmup=1)
                base_txt = f"maskrcnn_resnet50_fpn {1000 / bl.mean():.2f} fps, p50 {np.median(bl):.0f} ms"
            except WeightsError as e:
                base_txt = f"ResNet-50 unusable: {e}"
        rows.append({"metric": f"light Mask R-CNN, 320x240, 2 threads: fps (p50 / p90 latency, ms), iteration {it}",
                     "value": f"{fps:.2f} ({np.median(lat):.0f} / {np.percentile(lat, 90):.0f})",
                     "baseline": base_txt, "target": ">= 4 fps", "ok": bool(fps >= 4)})
        rows.append({"metric": "per frame: decode + detect + localise, ms", "value": f"{pipe:.0f}",
                     "baseline": "", "target": "", "ok": None})
        # -- end to end: the model's person masks, matched to the true mask by IoU
        e2e, e2e_base, found = [], [], 0
        for frame, mask, truth, _ in views:
            dets = [d for d in seg.detect(frame.color) if d.label == "person"]
            ious = [(d.mask & mask).sum() / max((d.mask | mask).sum(), 1) for d in dets]
            if not dets or max(ious) < 0.5:
                continue
            found += 1
            d = dets[int(np.argmax(ious))]
            loc = localize(d.mask, frame.depth, frame.intrinsics, frame.camera_to_base, frame.robot_pose, "person")
            b = localize_box_mean(d.box, frame.depth, frame.intrinsics, frame.camera_to_base, frame.robot_pose)
            if loc is not None and b is not None:
                e2e.append(math.hypot(loc.x - truth[0], loc.y - truth[1]))
                e2e_base.append(math.hypot(b.x - truth[0], b.y - truth[1]))
        if e2e:
            rows.append({"metric": f"person localisation error, light model's masks, median / p90, m "
                                   f"(found {found}/{len(views)} at IoU 0.5)",
                         "value": f"{np.median(e2e):.3f} / {np.percentile(e2e, 90):.3f}",
                         "baseline": f"its box, mean depth {np.median(e2e_base):.3f} / {np.percentile(e2e_base, 90):.3f}",
                         "target": "median < 0.2 m", "ok": bool(np.median(e2e) < 0.2)})
    else:
        notes.append("no light model weights: model rows skipped")
    torch.set_num_threads(threads_before)
    notes.append("Views: the robot faces a random person of campus or lab at 1.2-6 m (people partly occluded or "
                 "cut by the image border included). Error: map-frame distance to the person's true centre. "
                 "Timings on the shared 2-core machine (other jobs running), so they are pessimistic.")
    return {"title": "Perception: light Mask R-CNN speed and localisation against the simulator's truth",
            "rows": rows, "notes": " ".join(notes)}


if __name__ == "__main__":
    for row in run(quick=True)["rows"]:
        print(row)
