"""Export a COCO instance-segmentation dataset rendered from randomised scenes of the shipped worlds.

    python -m services.sim.export_dataset --out DIR --count N --seed S [--worlds campus,lab]

Writes DIR/images/NNNNNN.jpg (RGB), DIR/depth/NNNNNN.png (uint16 millimetres, 0 = no return) and
DIR/annotations.json (COCO: images, annotations with torchvision category ids from shared/coco.py,
bbox xywh, uncompressed RLE segmentation, area, iscrowd 0; categories = all 80 COCO labels).

Each image: a random person or object of a world is picked, the robot is placed 1.2-5 m from it with
free space around, facing it with some jitter; people are re-spawned and walked a little; object,
clothes, floor and wall colours and the lighting are randomised. Instances smaller than --min-area
pixels, or showing less than 25% of their projected 3-D box (mostly occluded), are skipped; views
with 0 or more than 8 kept instances are re-drawn.
"""

from __future__ import annotations

import argparse
import colorsys
import json
import math
import time
from pathlib import Path

import cv2
import numpy as np

from shared.coco import LABELS, label_id

from .simulation import SimConfig, Simulation


def rle_encode(mask: np.ndarray) -> dict:
    """COCO uncompressed RLE (column-major, counts start with the number of zeros)."""
    m = np.asarray(mask, bool).flatten(order="F")
    change = np.nonzero(np.diff(np.concatenate([[False], m, [False]]).astype(np.int8)))[0]
    runs = np.diff(np.concatenate([[0], change, [m.size]]))
    counts = runs[:-1] if runs[-1] == 0 else runs  # the final zero-run may be empty
    return {"size": [int(mask.shape[0]), int(mask.shape[1])], "counts": [int(c) for c in counts]}


def rle_decode(rle: dict) -> np.ndarray:
    h, w = rle["size"]
    vals = np.zeros(len(rle["counts"]), bool)
    vals[1::2] = True
    flat = np.repeat(vals, rle["counts"])
    flat = np.concatenate([flat, np.zeros(h * w - flat.size, bool)])
    return flat.reshape((h, w), order="F")


class Randomizer:
    """Colours and lighting re-drawn per image, around each geom's original colour."""

    def __init__(self, sim: Simulation):
        self.wm = sim._wm
        m = self.wm.model
        self.base_rgba = m.geom_rgba.copy()
        self.base_light = m.light_diffuse.copy()
        self.inst = self.wm.geom_instance
        names = [m.geom(i).name for i in range(m.ngeom)]
        self.floor = np.array([n == "floor" or n.startswith("floorpatch") for n in names])
        self.wall = np.array([n.startswith("wall_") for n in names])

    def apply(self, rng: np.random.Generator):
        m = self.wm.model
        rgba = self.base_rgba.copy()
        # per instance: a hue shift and a brightness factor shared by all its geoms
        n_inst = int(self.inst.max()) + 1
        hue = rng.uniform(-0.5, 0.5, n_inst) * (rng.random(n_inst) < 0.6)
        gain = rng.uniform(0.6, 1.3, n_inst)
        for g in np.nonzero(self.inst > 0)[0]:
            i = self.inst[g]
            h, s, v = colorsys.rgb_to_hsv(*rgba[g, :3])
            rgba[g, :3] = colorsys.hsv_to_rgb((h + hue[i]) % 1.0, s, min(1.0, v * gain[i]))
        rgba[self.floor, :3] = np.clip(rgba[self.floor, :3] * rng.uniform(0.5, 1.4, 3), 0, 1)
        rgba[self.wall, :3] = np.clip(rng.uniform(0.45, 0.95) * rng.uniform(0.85, 1.15, 3), 0, 1)
        m.geom_rgba[:] = rgba
        m.light_diffuse[:] = self.base_light * rng.uniform(0.5, 1.4)
        m.light_dir[:] = [rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), -1.0]
        m.vis.headlight.ambient[:] = rng.uniform(0.2, 0.5)
        m.vis.headlight.diffuse[:] = rng.uniform(0.25, 0.6)


def _box_corners(sim: Simulation, label: str, wid: str) -> np.ndarray:
    """(8, 3) world corners of an instance's 3-D box (objects: footprint x height; people: a cylinder box)."""
    if label == "person":
        i = int(wid.split("/")[1])
        x, y = sim.people()[i, :2]
        h = sim._wm.person_heights[i]
        foot = np.array([[x - 0.3, y - 0.3], [x + 0.3, y - 0.3], [x + 0.3, y + 0.3], [x - 0.3, y + 0.3]])
    else:
        o = sim.world.object(wid)
        foot, h = o.footprint(), o.height
    return np.concatenate([np.c_[foot, np.zeros(len(foot))], np.c_[foot, np.full(len(foot), h)]])


def _projected_area(sim: Simulation, corners: np.ndarray, W: int, H: int) -> float:
    """Image area of the projected box, clipped to the image (0 if behind the camera)."""
    x, y, yaw = sim.robot_pose
    c, s = math.cos(yaw), math.sin(yaw)
    T_mb = np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1]])
    T_mc = T_mb @ sim.config.camera.camera_to_base()
    p = (np.linalg.inv(T_mc) @ np.c_[corners, np.ones(len(corners))].T)[:3]
    if (p[2] <= 0.05).all():
        return 0.0
    p = p[:, p[2] > 0.05]
    fx, fy, cx, cy = sim.config.camera.intrinsics()
    u, v = fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy
    u0, u1 = np.clip([u.min(), u.max()], 0, W)
    v0, v1 = np.clip([v.min(), v.max()], 0, H)
    return float(max(u1 - u0, 0) * max(v1 - v0, 0))


def export(out: Path, count: int, seed: int, worlds=("campus", "lab"), min_area: int = 80,
           min_visible: float = 0.25, max_instances: int = 8, quality: int = 92) -> dict:
    out = Path(out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    sims = [Simulation(w, seed=int(rng.integers(1 << 31)), config=SimConfig()) for w in worlds]
    for s in sims:
        s.render_rgbd()  # builds the MuJoCo scene
    rands = [Randomizer(s) for s in sims]
    images, anns = [], []
    t0 = time.perf_counter()
    for k in range(count):
        wi = k % len(sims)
        sim, rnd = sims[wi], rands[wi]
        if k // len(sims) % 10 == 0:  # fresh crowd every 10 images of a world
            sim.reset(int(rng.integers(1 << 31)))
        for _ in range(int(rng.integers(0, 30))):
            sim.step(0.0, 0.0)
        rnd.apply(rng)
        kept = None
        for _try in range(30):
            kept = _try_view(sim, rng, min_area, min_visible, max_instances)
            if kept is not None:
                break
        if kept is None:
            continue
        frame, inst_list = kept
        iid = len(images) + 1
        name = f"{iid:06d}"
        cv2.imwrite(str(out / "images" / f"{name}.jpg"), frame.color[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
        cv2.imwrite(str(out / "depth" / f"{name}.png"), np.clip(np.round(frame.depth * 1000), 0, 65535).astype(np.uint16))
        H, W = frame.depth.shape
        images.append({"id": iid, "file_name": f"images/{name}.jpg", "depth_file_name": f"depth/{name}.png",
                       "width": W, "height": H, "world": sim.world.name,
                       "robot_pose": [round(v, 4) for v in frame.robot_pose]})
        for label, wid, mask in inst_list:
            ys, xs = np.nonzero(mask)
            anns.append({"id": len(anns) + 1, "image_id": iid, "category_id": label_id(label),
                         "bbox": [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)],
                         "area": int(mask.sum()), "segmentation": rle_encode(mask), "iscrowd": 0, "object_id": wid})
    for s in sims:
        s.close()
    dataset = {
        "info": {"description": "snhi simulator instance segmentation", "seed": seed, "worlds": list(worlds)},
        "images": images,
        "annotations": anns,
        "categories": [{"id": label_id(n), "name": n, "supercategory": "object"} for n in LABELS],
    }
    (out / "annotations.json").write_text(json.dumps(dataset))
    return {"images": len(images), "annotations": len(anns), "seconds": time.perf_counter() - t0}


def _try_view(sim: Simulation, rng, min_area, min_visible, max_instances):
    world = sim.world
    people = sim.people()
    n_obj = len(world.objects)
    pick = int(rng.integers(n_obj + len(people)))
    target = world.objects[pick].pose[:2] if pick < n_obj else people[pick - n_obj, :2]
    d, a = rng.uniform(1.2, 5.0), rng.uniform(-np.pi, np.pi)
    xy = np.asarray(target) + d * np.array([math.cos(a), math.sin(a)])
    if sim.statics.clearance(xy[None])[0] < sim.config.robot.radius + 0.05:
        return None
    if len(people) and (np.linalg.norm(people[:, :2] - xy, axis=1) < people[:, 4] + 0.3).any():
        return None
    yaw = math.atan2(target[1] - xy[1], target[0] - xy[0]) + rng.uniform(-0.35, 0.35)
    sim.set_robot_pose((xy[0], xy[1], yaw))
    frame = sim.render_rgbd()
    H, W = frame.depth.shape
    kept = []
    for iid, (label, wid) in frame.instance_labels.items():
        mask = frame.instances == iid
        area = int(mask.sum())
        if area < min_area:
            continue
        ys, xs = np.nonzero(mask)
        box_area = (xs.max() - xs.min() + 1) * (ys.max() - ys.min() + 1)
        expected = _projected_area(sim, _box_corners(sim, label, wid), W, H)
        if expected > 0 and box_area / expected < min_visible:
            continue  # mostly occluded
        kept.append((label, wid, mask))
    if not 1 <= len(kept) <= max_instances:
        return None
    return frame, kept


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--count", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--worlds", default="campus,lab")
    ap.add_argument("--min-area", type=int, default=80)
    a = ap.parse_args(argv)
    stats = export(a.out, a.count, a.seed, tuple(a.worlds.split(",")), a.min_area)
    print(f"wrote {stats['images']} images, {stats['annotations']} annotations to {a.out} "
          f"in {stats['seconds']:.1f} s")


if __name__ == "__main__":
    main()

