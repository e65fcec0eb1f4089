"""Train the light Mask R-CNN (MobileNetV3-Large FPN, from scratch) on the simulator's renders.

    just train-perception                      # = python -m models.perception.train
    python -m models.perception.train --resume # carry on from runs/perception/checkpoint.pt
    python -m models.perception.train --eval-only --resume   # just refresh the report

Exports its datasets first when they are absent (services.sim.export_dataset: randomised scenes of
campus and lab, COCO format with torchvision ids). Training directories that appear later (another
export running alongside) are picked up at the next evaluation. Every `ckpt_minutes` it writes
runs/perception/checkpoint.pt; every `eval_minutes` it evaluates box and mask AP50 per class on
`eval_images` held-out images (a different seed, so different scenes), and refreshes
models/perception/light_maskrcnn.pt (fp16), REPORT.md and samples.png. Progress goes to stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from services.perception.segmenter import LightConfig, build_light_model, save_light_weights
from services.sim.export_dataset import rle_decode  # after torchvision (see tests/conftest.py)
from shared.coco import CATEGORIES, label_id

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


@dataclass
class Args:
    train_dirs: str = "runs/perception/train_a,runs/perception/train_b"
    """comma-separated COCO datasets (exported by services.sim.export_dataset); missing ones are skipped"""
    val_dir: str = "runs/perception/val"
    """held-out rendered scenes (another seed)"""
    export_count: int = 1500
    """images to export into the first train dir when no train dir exists"""
    val_count: int = 120
    work: str = "runs/perception"
    """checkpoint and log folder (gitignored)"""
    out: str = str(HERE)
    """where light_maskrcnn.pt, REPORT.md and samples.png go"""
    batch_size: int = 4
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup: int = 150
    total_iters: int = 6000
    """cosine schedule length (the run may stop earlier or be resumed past it at the floor lr)"""
    hours: float = 0.0
    """stop after this many hours of this invocation (0: until total_iters)"""
    ckpt_minutes: float = 5.0
    eval_minutes: float = 15.0
    eval_images: int = 100
    threads: int = 1
    seed: int = 0
    resume: bool = False
    eval_only: bool = False


def parse_args(argv=None) -> Args:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in dataclasses.fields(Args):
        flag = f"--{f.name.replace('_', '-')}"
        if isinstance(f.default, bool):
            p.add_argument(flag, action="store_true", default=f.default)
        else:
            p.add_argument(flag, type=type(f.default), default=f.default)
    return Args(**vars(p.parse_args(argv)))


def log(*a):
    print(time.strftime("%H:%M:%S"), *a, flush=True)


# --------------------------------------------------------------------------------------------
# data


class CocoSet:
    def __init__(self, dirs: list[Path]):
        self.items = []  # (image path, [anns])
        for d in dirs:
            ann = json.loads((d / "annotations.json").read_text())
            by_img: dict[int, list] = {}
            for a in ann["annotations"]:
                by_img.setdefault(a["image_id"], []).append(a)
            for im in ann["images"]:
                if by_img.get(im["id"]):
                    self.items.append((d / im["file_name"], by_img[im["id"]]))

    def __len__(self):
        return len(self.items)

    def labels(self) -> list[str]:
        """The COCO names annotated in this set: what a model trained on it can detect."""
        return sorted({CATEGORIES[a["category_id"]] for _, anns in self.items for a in anns})

    def load(self, i: int, augment: bool = False):
        path, anns = self.items[i]
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)[:, :, ::-1]
        masks = np.stack([rle_decode(a["segmentation"]) for a in anns])
        labels = np.array([a["category_id"] for a in anns], np.int64)
        if augment:
            if random.random() < 0.5:
                img, masks = img[:, ::-1], masks[:, :, ::-1]
            img = img.astype(np.float32) * random.uniform(0.7, 1.3) + random.uniform(-25, 25)
            img = img * np.random.uniform(0.9, 1.1, 3)
            img = np.clip(img, 0, 255).astype(np.uint8)
        img = np.ascontiguousarray(img)
        masks = np.ascontiguousarray(masks)
        boxes = []
        for m in masks:
            ys, xs = np.nonzero(m)
            boxes.append([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])
        x = torch.from_numpy(img).permute(2, 0, 1).float().div_(255.0)
        target = {"boxes": torch.tensor(boxes, dtype=torch.float32), "labels": torch.from_numpy(labels),
                  "masks": torch.from_numpy(masks.astype(np.uint8))}
        return x, target, img


def ensure_datasets(a: Args) -> list[Path]:
    from services.sim.export_dataset import export

    dirs = [REPO / d for d in a.train_dirs.split(",") if d]
    if not any((d / "annotations.json").exists() for d in dirs):
        log(f"no training data: exporting {a.export_count} images to {dirs[0]}")
        log(export(dirs[0], a.export_count, seed=1))
    val = REPO / a.val_dir
    if not (val / "annotations.json").exists():
        log(f"no held-out data: exporting {a.val_count} images to {val}")
        log(export(val, a.val_count, seed=9001))
    return [d for d in dirs if (d / "annotations.json").exists()]


# --------------------------------------------------------------------------------------------
# evaluation: AP at IoU 0.5 per class (all-point interpolated precision, as VOC/COCO), boxes and masks


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    x0 = np.maximum(a[:, None, 0], b[None, :, 0]); y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2]); y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area = lambda r: (r[:, 2] - r[:, 0]) * (r[:, 3] - r[:, 1])
    return inter / (area(a)[:, None] + area(b)[None, :] - inter + 1e-9)


def mask_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    fa = a.reshape(len(a), -1).astype(np.float32); fb = b.reshape(len(b), -1).astype(np.float32)
    inter = fa @ fb.T
    return inter / (fa.sum(1)[:, None] + fb.sum(1)[None, :] - inter + 1e-9)


def average_precision(scores: list, matched: list, n_gt: int) -> float:
    if n_gt == 0:
        return float("nan")
    if not scores:
        return 0.0
    order = np.argsort(-np.asarray(scores))
    tp = np.asarray(matched, np.float64)[order]
    ctp, cfp = np.cumsum(tp), np.cumsum(1 - tp)
    rec, prec = ctp / n_gt, ctp / np.maximum(ctp + cfp, 1e-9)
    prec = np.maximum.accumulate(prec[::-1])[::-1]
    r = np.concatenate([[0], rec])
    return float(np.sum((r[1:] - r[:-1]) * prec))


def evaluate(model, data: CocoSet, n: int) -> tuple[dict, list]:
    """{"box": {label: AP50}, "mask": {...}, "n_gt": {...}, "images", "sec_per_image"}, sample outputs."""
    model.eval()
    per = {"box": {}, "mask": {}}  # label -> (scores, matched)
    n_gt: dict[str, int] = {}
    samples = []
    t0 = time.perf_counter()
    count = min(n, len(data))
    with torch.inference_mode():
        for i in range(count):
            x, tgt, img = data.load(i)
            out = model([x])[0]
            keep = out["scores"] >= 0.05
            pb, pl, ps = out["boxes"][keep].numpy(), out["labels"][keep].numpy(), out["scores"][keep].numpy()
            pm = (out["masks"][keep, 0] >= 0.5).numpy()
            gb, gl, gm = tgt["boxes"].numpy(), tgt["labels"].numpy(), tgt["masks"].numpy().astype(bool)
            if len(samples) < 6:
                samples.append((img, pb, pl, ps, pm))
            for c in set(gl.tolist()) | set(pl.tolist()):
                name = CATEGORIES[c]
                gi, pi = np.nonzero(gl == c)[0], np.nonzero(pl == c)[0]
                n_gt[name] = n_gt.get(name, 0) + len(gi)
                pi = pi[np.argsort(-ps[pi])]
                for kind, iou in (("box", box_iou(pb[pi], gb[gi])), ("mask", mask_iou(pm[pi], gm[gi]))):
                    s, mt = per[kind].setdefault(name, ([], []))
                    used = np.zeros(len(gi), bool)
                    for r, p in enumerate(pi):
                        ok = False
                        if len(gi):
                            cand = np.where(used, -1, iou[r])
                            j = int(np.argmax(cand))
                            if cand[j] >= 0.5:
                                used[j] = ok = True
                        s.append(float(ps[p])); mt.append(ok)
    res = {"images": count, "sec_per_image": (time.perf_counter() - t0) / max(count, 1), "n_gt": n_gt}
    for kind in ("box", "mask"):
        res[kind] = {name: average_precision(*per[kind].get(name, ([], [])), n_gt.get(name, 0))
                     for name in sorted(n_gt) if n_gt[name] > 0}
    model.train()
    return res, samples


def draw_samples(samples, path: Path, thr: float = 0.5):
    tiles = []
    rng = np.random.default_rng(0)
    for img, pb, pl, ps, pm in samples:
        canvas = img.astype(np.float32).copy()
        for b, l, s, m in zip(pb, pl, ps, pm):
            if s < thr:
                continue
            col = rng.uniform(60, 255, 3)
            canvas[m] = 0.5 * canvas[m] + 0.5 * col
        canvas = np.clip(canvas, 0, 255).astype(np.uint8)[:, :, ::-1].copy()
        for b, l, s in zip(pb, pl, ps):
            if s < thr:
                continue
            x0, y0, x1, y1 = b.astype(int)
            cv2.rectangle(canvas, (x0, y0), (x1, y1), (0, 255, 255), 1)
            cv2.putText(canvas, f"{CATEGORIES[l]} {s:.2f}", (x0, max(y0 - 3, 9)), cv2.FONT_HERSHEY_SIMPLEX,
                        0.35, (0, 255, 255), 1, cv2.LINE_AA)
        tiles.append(canvas)
    while len(tiles) < 6:
        tiles.append(np.zeros_like(tiles[0]) if tiles else np.zeros((240, 320, 3), np.uint8))
    grid = np.vstack([np.hstack(tiles[:3]), np.hstack(tiles[3:6])])
    cv2.imwrite(str(path), grid)


def precise_bn(model, data: "CocoSet", batches: int = 16, batch_size: int = 4) -> None:
    """Recompute the backbone's BatchNorm running statistics as a plain average over a few training
    batches with the current weights (the only BatchNorms are in the backbone), before evaluating."""
    bns = [m for m in model.backbone.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    saved = [m.momentum for m in bns]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    model.train()
    with torch.no_grad():
        for _ in range(batches):
            xs = [data.load(random.randrange(len(data)), augment=True)[0] for _ in range(batch_size)]
            images, _ = model.transform(xs)
            model.backbone(images.tensors)
    for m, mom in zip(bns, saved):
        m.momentum = mom


def write_report(a: Args, res: dict, history: list, it: int, train_images: int, seconds: float, path: Path):
    mean = lambda d: float(np.nanmean(list(d.values()))) if d else float("nan")
    lines = [
        "# Light Mask R-CNN: evaluation report", "",
        "Written by `python -m models.perception.train` (refreshed during training from the latest weights).", "",
        f"- model: Mask R-CNN, MobileNetV3-Large FPN (strides 8/16/32 + pool), box head 256, mask head 2x128, "
        f"from scratch, 91 torchvision COCO ids; BatchNorm statistics recomputed on 64 training images before each evaluation", 
        f"- iterations: {it} at batch {a.batch_size} ({seconds / 3600:.2f} h of training, {a.threads} thread(s), "
        f"shared CPU); training images: {train_images} rendered scenes",
        f"- held-out: {res['images']} images of `{a.val_dir}` (export seed 9001: scenes never trained on); "
        f"inference {res['sec_per_image'] * 1000:.0f} ms/image on the training machine while training",
        "", "| class | instances | box AP50 | mask AP50 |", "|---|---|---|---|",
    ]
    for name in sorted(res["box"], key=lambda n: -res["n_gt"][n]):
        lines.append(f"| {name} | {res['n_gt'][name]} | {res['box'][name]:.3f} | {res['mask'][name]:.3f} |")
    lines.append(f"| **mean** | | **{mean(res['box']):.3f}** | **{mean(res['mask']):.3f}** |")
    lines += ["", "AP50: area under the interpolated precision-recall curve at IoU 0.5, detections with score >= 0.05, "
              "greedy matching by score (VOC/COCO style, our own implementation; pycocotools is not installed). "
              "Classes with few held-out instances (car, fire hydrant, stop sign, toilet, ...) have noisy APs.", "",
              "## How it was made", "",
              "- data: `python -m services.sim.export_dataset` renders randomised scenes of both worlds (campus, lab): "
              "the robot 1.2-5 m from a random person or object, random colours, floors, walls and lighting, "
              "mostly occluded instances dropped; training set seed 1 (1,500 images), held-out seed 9001 (120 images). "
              "`train.py` exports them itself when they are absent.",
              "- training: batch 4, AdamW lr 1e-3 (warm-up 150 iterations, cosine to 2% over `--total-iters`), "
              "weight decay 1e-4, gradient clipping 10, horizontal flips and brightness/contrast/colour jitter, "
              "1 torch thread at `nice 10` on a 2-core machine shared with other jobs (0.1-0.7 it/s).",
              "- BatchNorm: torchvision's MobileNetV3 sets BatchNorm momentum 0.01; from scratch the running "
              "statistics then lag the weights so far that proposal recall at IoU 0.5 on held-out images was 0.33 "
              "with them against 0.83 with batch statistics (iteration 487: mean box AP50 0.006). The model now "
              "uses momentum 0.1 and, before every evaluation and export, the statistics are recomputed as a plain "
              "average over 16 training batches (\"precise BN\"): the same weights then scored mean box AP50 0.17.",
              "- resume: `python -m models.perception.train --resume` continues from `runs/perception/checkpoint.pt` "
              "(model, optimiser, iteration, history); checkpoints every 5 minutes, evaluation + export every 15.",
              "- weights: `light_maskrcnn.pt` is the fp16 state dict with its `LightConfig`; "
              "`services.perception.segmenter.load_segmenter(\"light\")` loads it.", ""]
    lines += ["## History (held-out AP50 at each evaluation)", "",
              "| iteration | training hours | mean box | mean mask | person box | person mask |",
              "|---|---|---|---|---|---|"]
    for h in history:
        lines.append(f"| {h['it']} | {h['hours']:.2f} | {h['box_mean']:.3f} | {h['mask_mean']:.3f} | "
                     f"{h['person_box']:.3f} | {h['person_mask']:.3f} |")
    lines += ["", "Rows before iteration 1073 were evaluated with the lagging BatchNorm statistics (see above).", "",
              "![sample detections on held-out images (score >= 0.5)](samples.png)", ""]
    path.write_text("\n".join(lines))


# --------------------------------------------------------------------------------------------


def lr_at(a: Args, it: int) -> float:
    if it < a.warmup:
        return a.lr * (0.05 + 0.95 * it / a.warmup)
    t = min(1.0, (it - a.warmup) / max(1, a.total_iters - a.warmup))
    return a.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * t)))


def main(argv=None) -> int:
    a = parse_args(argv)
    torch.set_num_threads(a.threads)
    random.seed(a.seed); np.random.seed(a.seed); torch.manual_seed(a.seed)
    work, out = REPO / a.work, Path(a.out)
    work.mkdir(parents=True, exist_ok=True)
    ckpt_path = work / "checkpoint.pt"
    train_dirs = ensure_datasets(a)
    data, val = CocoSet(train_dirs), CocoSet([REPO / a.val_dir])
    log(f"train: {len(data)} images from {[d.name for d in train_dirs]}; held-out: {len(val)}")
    cfg = LightConfig()
    model = build_light_model(cfg)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=a.lr, weight_decay=a.weight_decay)
    it, seconds, history = 0, 0.0, []
    if a.resume and ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["model"]); opt.load_state_dict(ck["opt"])
        it, seconds, history = ck["it"], ck["seconds"], ck["history"]
        log(f"resumed at iteration {it} ({seconds / 3600:.2f} h)")
    elif a.resume and (Path(a.out) / "light_maskrcnn.pt").exists():
        # A new machine has no runs/ (checkpoints are not in git): carry on from the committed
        # weights, with a fresh optimiser, at their iteration of the schedule.
        from services.perception.segmenter import load_light_weights

        committed, meta = load_light_weights(Path(a.out) / "light_maskrcnn.pt")
        model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in committed.state_dict().items()})
        it, seconds = int(meta.get("iteration", 0)), float(meta.get("hours", 0.0)) * 3600
        log(f"--resume: no checkpoint; warm start from the committed weights at iteration {it}")
    elif a.resume:
        log("--resume: no checkpoint yet, starting fresh")

    def checkpoint():
        tmp = ckpt_path.with_suffix(".tmp")
        torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "it": it, "seconds": seconds,
                    "history": history, "args": dataclasses.asdict(a)}, tmp)
        tmp.replace(ckpt_path)

    def do_eval():
        precise_bn(model, data)
        res, samples = evaluate(model, val, a.eval_images)
        bm = float(np.nanmean(list(res["box"].values()))); mm = float(np.nanmean(list(res["mask"].values())))
        history.append({"it": it, "hours": seconds / 3600, "box_mean": bm, "mask_mean": mm,
                        "person_box": res["box"].get("person", float("nan")),
                        "person_mask": res["mask"].get("person", float("nan")), "per_class": res})
        out.mkdir(parents=True, exist_ok=True)
        save_light_weights(model, cfg, out / "light_maskrcnn.pt",
                           {"iteration": it, "hours": seconds / 3600, "box_ap50": res["box"], "mask_ap50": res["mask"],
                            "labels": data.labels()})
        draw_samples(samples, out / "samples.png")
        write_report(a, res, history, it, len(data), seconds, out / "REPORT.md")
        log(f"eval @ {it}: box AP50 {bm:.3f} mask {mm:.3f} | " +
            " ".join(f"{k}={v:.2f}/{res['mask'][k]:.2f}" for k, v in res["box"].items()))

    if a.eval_only:
        do_eval()
        return 0
    model.train()
    start = time.time()
    last_ckpt = last_eval = time.time()
    seen_dirs = set(train_dirs)
    losses: list[float] = []
    t_log = time.time()
    while it < a.total_iters and not (a.hours and time.time() - start > a.hours * 3600):
        t_it = time.time()
        batch = [data.load(random.randrange(len(data)), augment=True) for _ in range(a.batch_size)]
        for g in opt.param_groups:
            g["lr"] = lr_at(a, it)
        loss_d = model([b[0] for b in batch], [b[1] for b in batch])
        loss = sum(loss_d.values())
        if not torch.isfinite(loss):
            log(f"non-finite loss at {it}: {({k: float(v) for k, v in loss_d.items()})}; skipping batch")
            opt.zero_grad(set_to_none=True)
            continue
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 10.0)
        opt.step()
        it += 1
        seconds += time.time() - t_it
        losses.append(loss.item())
        if time.time() - t_log > 60:
            log(f"it {it} loss {np.mean(losses):.3f} lr {lr_at(a, it):.2e} "
                f"{len(losses) / (time.time() - t_log):.2f} it/s | " +
                " ".join(f"{k[5:]}={v.item():.3f}" for k, v in loss_d.items()))
            losses, t_log = [], time.time()
        if time.time() - last_ckpt > a.ckpt_minutes * 60:
            checkpoint(); last_ckpt = time.time()
        if time.time() - last_eval > a.eval_minutes * 60:
            do_eval(); checkpoint(); last_eval = time.time()
            now_dirs = [REPO / d for d in a.train_dirs.split(",") if d and (REPO / d / "annotations.json").exists()]
            if set(now_dirs) != seen_dirs:
                data, seen_dirs = CocoSet(now_dirs), set(now_dirs)
                log(f"training set now {len(data)} images from {[d.name for d in now_dirs]}")
    checkpoint()
    do_eval()
    return 0


if __name__ == "__main__":
    sys.exit(main())
