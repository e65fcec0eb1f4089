"""Instance segmentation in COCO's label space: two torchvision Mask R-CNN configurations, one interface.

    seg = load_segmenter("light")                     # the project's model, committed, CPU-friendly
    seg = load_segmenter("resnet50", weights=path)    # the paper's model, COCO weights from a file
    for det in seg.detect(color_rgb_uint8):           # (H, W, 3) RGB uint8
        det.label, det.score, det.box, det.mask        # COCO name, 0..1, [x0, y0, x1, y1] px, bool (H, W)
    seg.labels                                         # the COCO names it has learnt to detect

Both predict torchvision's 91 category ids (shared/coco.py), so the labels are the same strings
whichever model runs. Neither ever downloads anything: models are built with `weights=None,
weights_backbone=None` and their weights come from a file.

- "resnet50": `maskrcnn_resnet50_fpn` with torchvision's published COCO weights, which the user
  places at models/perception/maskrcnn_resnet50_fpn_coco.pth (or passes a path). The file is checked
  against the SHA-256 prefix torchvision puts in its name (bf2d0c1e) before it is loaded.
- "light": Mask R-CNN on a MobileNetV3-Large FPN (strides 8/16/32 + pool, trainable BatchNorm),
  a 256-wide box head and a 2x128 mask head, trained from scratch on the simulator's renders by
  models/perception/train.py and committed as models/perception/light_maskrcnn.pt (fp16).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

# torchvision is imported here, at module level, on purpose: importing torchvision's detection models
# after MuJoCo has created its EGL context (the simulator's camera) segfaults in this environment.
from torchvision.models import mobilenet_v3_large
from torchvision.models.detection import MaskRCNN, maskrcnn_resnet50_fpn
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.backbone_utils import BackboneWithFPN
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.ops import MultiScaleRoIAlign
from torchvision.ops.feature_pyramid_network import LastLevelMaxPool

from shared.coco import CATEGORIES, LABELS

REPO = Path(__file__).resolve().parents[2]
MODEL_DIR = REPO / "models" / "perception"
LIGHT_WEIGHTS = MODEL_DIR / "light_maskrcnn.pt"
RESNET50_WEIGHTS = MODEL_DIR / "maskrcnn_resnet50_fpn_coco.pth"
RESNET50_FILE = "maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth"
RESNET50_SHA256_PREFIX = "bf2d0c1e"
NUM_CLASSES = len(CATEGORIES)  # 91, torchvision's ids


class WeightsError(RuntimeError):
    """A weights file that is missing, corrupt or for another model."""


@dataclass
class Detection:
    label: str
    score: float
    box: np.ndarray  # float32 [x0, y0, x1, y1] pixels
    mask: np.ndarray  # bool (H, W)

    def __iter__(self):  # unpacks as (label, score, box, mask)
        return iter((self.label, self.score, self.box, self.mask))


@dataclass
class LightConfig:
    """What build_light_model needs; stored with the weights so a file rebuilds its own network."""

    min_size: int = 240
    max_size: int = 320
    return_blocks: tuple = (6, 12, 16)  # MobileNetV3-Large blocks ending the stride 8 / 16 / 32 stages
    anchor_sizes: tuple = ((16, 24, 32), (40, 56, 80), (96, 128, 160), (208, 288, 384))
    aspect_ratios: tuple = (0.5, 1.0, 2.0, 3.0)  # h / w; people are tall
    box_head: int = 256
    mask_layers: tuple = (128, 128)
    sampling_ratio: int = 1
    box_batch_size_per_image: int = 64
    rpn_pre_nms_top_n_train: int = 1000
    rpn_post_nms_top_n_train: int = 300
    rpn_pre_nms_top_n_test: int = 500
    rpn_post_nms_top_n_test: int = 150
    box_detections_per_img: int = 30
    bn_momentum: float = 0.1  # torchvision's MobileNetV3 uses 0.01: running stats then lag far behind from scratch
    extra: dict = field(default_factory=dict)


def build_light_model(cfg: LightConfig | None = None) -> nn.Module:
    """The light Mask R-CNN with random weights (real BatchNorm: nothing is frozen)."""
    cfg = cfg or LightConfig()
    features = mobilenet_v3_large(weights=None, weights_backbone=None).features
    for m in features.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.momentum = cfg.bn_momentum
    return_layers = {str(b): str(i) for i, b in enumerate(cfg.return_blocks)}
    in_channels = [features[b].out_channels for b in cfg.return_blocks]
    backbone = BackboneWithFPN(features, return_layers, in_channels, 256, extra_blocks=LastLevelMaxPool())
    names = [str(i) for i in range(len(cfg.return_blocks))]
    anchors = AnchorGenerator(tuple(tuple(s) for s in cfg.anchor_sizes),
                              (tuple(cfg.aspect_ratios),) * len(cfg.anchor_sizes))
    box_pool = MultiScaleRoIAlign(names, 7, sampling_ratio=cfg.sampling_ratio)
    mask_pool = MultiScaleRoIAlign(names, 14, sampling_ratio=cfg.sampling_ratio)
    model = MaskRCNN(
        backbone, num_classes=None,
        min_size=cfg.min_size, max_size=cfg.max_size,
        rpn_anchor_generator=anchors,
        rpn_pre_nms_top_n_train=cfg.rpn_pre_nms_top_n_train, rpn_post_nms_top_n_train=cfg.rpn_post_nms_top_n_train,
        rpn_pre_nms_top_n_test=cfg.rpn_pre_nms_top_n_test, rpn_post_nms_top_n_test=cfg.rpn_post_nms_top_n_test,
        box_roi_pool=box_pool,
        box_head=TwoMLPHead(256 * 7 * 7, cfg.box_head),
        box_predictor=FastRCNNPredictor(cfg.box_head, NUM_CLASSES),
        box_batch_size_per_image=cfg.box_batch_size_per_image,
        box_detections_per_img=cfg.box_detections_per_img,
        mask_roi_pool=mask_pool,
        mask_head=MaskRCNNHeads(256, list(cfg.mask_layers), 1),
        mask_predictor=MaskRCNNPredictor(cfg.mask_layers[-1], cfg.mask_layers[-1], NUM_CLASSES),
    )
    return model


def build_resnet50_model() -> nn.Module:
    return maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=NUM_CLASSES)


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _load_file(path: Path) -> dict:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise WeightsError(f"{path}: not a torch weights file ({type(e).__name__}: {e})") from None


def load_resnet50_weights(model: nn.Module, path: Path, check_hash: bool = True) -> None:
    path = Path(path)
    if not path.is_file():
        raise WeightsError(
            f"the paper's Mask R-CNN needs COCO weights at {path}: download torchvision's "
            f"{RESNET50_FILE} (https://download.pytorch.org/models/{RESNET50_FILE}) on a machine with "
            f"network access and copy it there, or pass --weights PATH; or use --model light")
    if check_hash:
        digest = sha256(path)
        if not digest.startswith(RESNET50_SHA256_PREFIX):
            raise WeightsError(f"{path}: SHA-256 {digest[:16]}... does not start with {RESNET50_SHA256_PREFIX} "
                               f"(the hash prefix in {RESNET50_FILE}); a wrong or corrupt file")
    state = _load_file(path)
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise WeightsError(f"{path}: does not fit maskrcnn_resnet50_fpn: {str(e)[:300]}") from None


def save_light_weights(model: nn.Module, cfg: LightConfig, path: Path, meta: dict | None = None) -> None:
    """fp16 state dict (BatchNorm counters stay integers) + the config, written atomically."""
    state = OrderedDict((k, v.half() if v.is_floating_point() else v) for k, v in model.state_dict().items())
    cfg_d = {k: getattr(cfg, k) for k in LightConfig.__dataclass_fields__}
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    torch.save({"format": "snhi-light-maskrcnn/1", "config": cfg_d, "state_dict": state, "meta": meta or {}}, tmp)
    tmp.replace(path)


def load_light_weights(path: Path) -> tuple[nn.Module, dict]:
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"no light model weights at {path}: train them with `just train-perception`")
    blob = _load_file(path)
    if not isinstance(blob, dict) or blob.get("format") != "snhi-light-maskrcnn/1":
        raise WeightsError(f"{path}: not a light Mask R-CNN file (format {blob.get('format') if isinstance(blob, dict) else None})")
    cfg = LightConfig(**{k: (tuple(tuple(x) if isinstance(x, list) else x for x in v) if isinstance(v, list) else v)
                         for k, v in blob["config"].items()})
    model = build_light_model(cfg)
    state = {k: v.float() if v.is_floating_point() else v for k, v in blob["state_dict"].items()}
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise WeightsError(f"{path}: does not fit the light model: {str(e)[:300]}") from None
    return model, blob.get("meta", {})


class Segmenter:
    """`detect(color) -> [Detection]`: label (COCO name), score, box xyxy, boolean mask."""

    def __init__(self, model: nn.Module, name: str, score_threshold: float = 0.5,
                 mask_threshold: float = 0.5, threads: int | None = None, meta: dict | None = None):
        self.model = model.eval()
        self.name = name
        self.score_threshold = score_threshold
        self.mask_threshold = mask_threshold
        self.meta = meta or {}
        # drop low scores inside the box head, before the mask head and the mask pasting (the
        # costly part on a CPU) run on them; torchvision's default keeps everything above 0.05
        if hasattr(self.model, "roi_heads"):
            self.model.roi_heads.score_thresh = score_threshold
        if threads:
            torch.set_num_threads(threads)

    @property
    def labels(self) -> frozenset[str]:
        """The COCO names this model has learnt: a model trained on the simulator's renders outputs all
        91 ids but has only ever seen the classes of its training set. Files written before the label
        list was stored name them by their evaluation (the classes of its validation set)."""
        learnt = self.meta.get("labels") or list(self.meta.get("box_ap50", {}))
        return frozenset(learnt) if learnt else frozenset(LABELS)

    @torch.inference_mode()
    def detect(self, color: np.ndarray, labels: set[str] | None = None) -> list[Detection]:
        color = np.asarray(color)
        if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
            raise ValueError(f"colour must be (H, W, 3) uint8 RGB, got {color.shape} {color.dtype}")
        x = torch.from_numpy(np.ascontiguousarray(color)).permute(2, 0, 1).float().div_(255.0)
        out = self.model([x])[0]
        dets = []
        for box, lab, score, mask in zip(out["boxes"], out["labels"], out["scores"], out["masks"]):
            s = float(score)
            if s < self.score_threshold:
                continue
            name = CATEGORIES[int(lab)]
            if name in ("__background__", "N/A") or (labels is not None and name not in labels):
                continue
            m = (mask[0] >= self.mask_threshold).numpy()
            if not m.any():
                continue
            dets.append(Detection(name, s, box.numpy().astype(np.float32), m))
        return dets


def load_segmenter(kind: str = "light", weights: str | Path | None = None, *, score_threshold: float = 0.5,
                   threads: int | None = None, check_hash: bool = True) -> Segmenter:
    """The "light" (default) or "resnet50" model from its weights file; WeightsError if unusable."""
    if kind == "light":
        model, meta = load_light_weights(Path(weights) if weights else LIGHT_WEIGHTS)
        return Segmenter(model, "light", score_threshold, threads=threads, meta=meta)
    if kind in ("resnet50", "maskrcnn_resnet50_fpn", "paper"):
        model = build_resnet50_model()
        load_resnet50_weights(model, Path(weights) if weights else RESNET50_WEIGHTS, check_hash)
        return Segmenter(model, "resnet50", score_threshold, threads=threads)
    raise ValueError(f"unknown model {kind!r}: use 'light' or 'resnet50'")
