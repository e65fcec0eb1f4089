"""Which detections are the active task's constraint objects.

The nlp service has already grounded each constraint's object words to a COCO label ("the kids" ->
person, "the desk" -> dining table), so the default rule here is **equal labels**: a detection
belongs to every constraint whose `label` equals its COCO label.

The paper's fallback, used only for a constraint whose label is not a COCO label the detector can
output (e.g. an empty or free-text label from an older nlp), is embedding similarity: the constraint's
object words against each detected label, matched when the cosine similarity is at least
`threshold` (0.5, as the nlp service uses). It needs the sentence-transformers model, so it is off
unless a `similarity(a: list[str], b: list[str]) -> (len(a), len(b)) array` is passed in
(`services.nlp.embed.shared_embedder().similarity`; the node's `--embed-fallback` does this).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from shared.coco import LABELS

Similarity = Callable[[list[str], list[str]], np.ndarray]
DEFAULT_THRESHOLD = 0.5


def constraint_labels(constraints: Sequence, detected: set[str], similarity: Similarity | None = None,
                      threshold: float = DEFAULT_THRESHOLD) -> dict[int, set[str]]:
    """constraint id -> the detected labels that ground it."""
    out: dict[int, set[str]] = {}
    for c in constraints:
        label = (c.label or "").strip().lower()
        if label in LABELS or similarity is None:
            out[c.id] = {label} & detected
            continue
        words = (c.object or c.label or c.phrase or "").strip()
        cands = sorted(detected)
        if not words or not cands:
            out[c.id] = set()
            continue
        sims = np.asarray(similarity([words], cands))[0]
        out[c.id] = {lab for lab, s in zip(cands, sims) if s >= threshold}
    return out


def ground(constraints: Sequence, detections: Sequence, similarity: Similarity | None = None,
           threshold: float = DEFAULT_THRESHOLD, label_of=lambda d: d.label) -> tuple[list, list]:
    """([(constraint, detection), ...] matched, [detection, ...] unmatched).

    A detection can ground several constraints (two phrases about people); it is then paired once
    with each. Order follows the constraints, then the detections.
    """
    detected = {label_of(d) for d in detections}
    labels = constraint_labels(constraints, detected, similarity, threshold)
    matched, used = [], set()
    for c in constraints:
        for i, d in enumerate(detections):
            if label_of(d) in labels.get(c.id, ()):
                matched.append((c, d))
                used.add(i)
    unmatched = [d for i, d in enumerate(detections) if i not in used]
    return matched, unmatched
