"""COCO category names and ids exactly as torchvision's detection models use them.

Index i of CATEGORIES is the category id a torchvision Mask R-CNN predicts; "N/A" marks ids COCO
left unused and "__background__" is id 0. Every label in snhi (detector output, constraint labels,
simulator objects, dataset annotations) is one of LABELS.
"""

CATEGORIES = [
    "__background__", "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train",
    "truck", "boat", "traffic light", "fire hydrant", "N/A", "stop sign", "parking meter", "bench",
    "bird", "cat", "dog", "horse", "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "N/A",
    "backpack", "umbrella", "N/A", "N/A", "handbag", "tie", "suitcase", "frisbee", "skis",
    "snowboard", "sports ball", "kite", "baseball bat", "baseball glove", "skateboard",
    "surfboard", "tennis racket", "bottle", "N/A", "wine glass", "cup", "fork", "knife", "spoon",
    "bowl", "banana", "apple", "sandwich", "orange", "broccoli", "carrot", "hot dog", "pizza",
    "donut", "cake", "chair", "couch", "potted plant", "bed", "N/A", "dining table", "N/A", "N/A",
    "toilet", "N/A", "tv", "laptop", "mouse", "remote", "keyboard", "cell phone", "microwave",
    "oven", "toaster", "sink", "refrigerator", "N/A", "book", "clock", "vase", "scissors",
    "teddy bear", "hair drier", "toothbrush",
]

LABELS = [name for name in CATEGORIES if name not in ("__background__", "N/A")]
ID_OF = {name: i for i, name in enumerate(CATEGORIES) if name in LABELS}
assert len(LABELS) == 80


def label_id(name: str) -> int:
    """The torchvision category id of a COCO label; KeyError names the bad label."""
    try:
        return ID_OF[name]
    except KeyError:
        raise KeyError(f"unknown COCO label {name!r}") from None
