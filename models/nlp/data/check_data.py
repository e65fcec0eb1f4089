#!/usr/bin/env python3
"""Validate instructions.jsonl and print its counts (standard library only).

    python check_data.py [path/to/instructions.jsonl]

Exits 1 and lists the problems if any line is wrong. Checks, per line: valid JSON object; the
required fields with the right types; unique ids; phrase labels in {goal, constraint,
uninformative}; the phrases occur in `text` in order (case-insensitive, not overlapping) and what
lies between them is only connectors (punctuation and the conjunctions of services/nlp/text.py:
and, then, but, while, whilst, also, plus, afterwards, after that, as well as, and "so"); `goal` is null iff there is no goal phrase; `kind` agrees with
the phrases; every constraint phrase has at least one constraint entry and every entry's words occur
in its phrase; constraint labels are COCO labels as torchvision spells them (or null for an object
COCO has no class for); `unseen` words of a test line never occur in any train text; the same text
is not in both splits. Then it prints counts per split / kind / label / source, and how many test
phrases also occur verbatim as train phrases.
"""
from __future__ import annotations

import collections
import json
import os
import re
import sys

HERE = os.path.dirname(os.path.abspath(__file__))

COCO_LABELS = [
    "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat",
    "traffic light", "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat", "dog",
    "horse", "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "backpack", "umbrella",
    "handbag", "tie", "suitcase", "frisbee", "skis", "snowboard", "sports ball", "kite",
    "baseball bat", "baseball glove", "skateboard", "surfboard", "tennis racket", "bottle",
    "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple", "sandwich", "orange",
    "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair", "couch", "potted plant",
    "bed", "dining table", "toilet", "tv", "laptop", "mouse", "remote", "keyboard", "cell phone",
    "microwave", "oven", "toaster", "sink", "refrigerator", "book", "clock", "vase", "scissors",
    "teddy bear", "hair drier", "toothbrush",
]
LABELS = ("goal", "constraint", "uninformative")
KINDS = ("task", "followup", "stop", "chatter")
CONNECTOR_WORDS = {"and", "then", "but", "while", "whilst", "also", "so", "plus", "afterwards", "as", "well",
                   "after", "that", "&"}
REQUIRED = {"id": str, "text": str, "phrases": list, "goal": (str, type(None)),
            "constraints": list, "kind": str, "source": str, "split": str}


def words_in(text):
    return set(re.findall(r"[\w'-]+", text.lower()))


def contains_word(text, phrase):
    return re.search(r"(?<![\w'-])" + re.escape(phrase.lower()) + r"(?![\w'-])", text.lower()) is not None


def check_gap(gap):
    toks = re.findall(r"[\w'&]+", gap.lower())
    for i, t in enumerate(toks):
        if t not in CONNECTOR_WORDS:
            return f"non-connector word {t!r} between phrases"
        if t == "that" and (i == 0 or toks[i - 1] != "after"):
            return "'that' between phrases (only 'after that' is a connector)"
        if t == "after" and (i + 1 >= len(toks) or toks[i + 1] != "that"):
            return "'after' between phrases (only 'after that' is a connector)"
    return None


def check_record(r, errs):
    for k, t in REQUIRED.items():
        if k not in r:
            errs.append(f"missing field {k!r}")
            return
        if not isinstance(r[k], t):
            errs.append(f"field {k!r} has type {type(r[k]).__name__}")
            return
    if r["kind"] not in KINDS:
        errs.append(f"kind {r['kind']!r}")
    if r["source"] not in ("hand", "generated"):
        errs.append(f"source {r['source']!r}")
    if r["split"] not in ("train", "test"):
        errs.append(f"split {r['split']!r}")
    if not re.fullmatch(r"[hg]\d{4,}", r["id"]) or (r["id"][0] == "h") != (r["source"] == "hand"):
        errs.append(f"id {r['id']!r} does not match source {r['source']!r}")
    text = r["text"]
    if not text.strip() or text != text.strip():
        errs.append("text empty or has outer whitespace")
    low = text.lower()
    pos = 0
    labels = []
    if not r["phrases"]:
        errs.append("no phrases")
    for i, p in enumerate(r["phrases"]):
        if not (isinstance(p, list) and len(p) == 2 and all(isinstance(x, str) for x in p)):
            errs.append(f"phrase {i} is not [text, label]")
            return
        ptext, label = p
        if label not in LABELS:
            errs.append(f"phrase {i} label {label!r}")
        if not ptext.strip() or ptext != ptext.strip():
            errs.append(f"phrase {i} empty or has outer whitespace")
        if re.search(r"[,;]", ptext):
            errs.append(f"phrase {i} {ptext!r} contains a comma/semicolon (phrases are split there)")
        at = low.find(ptext.lower(), pos)
        if at < 0:
            errs.append(f"phrase {i} {ptext!r} not found in text (in order)")
            return
        bad = check_gap(text[pos:at])
        if bad:
            errs.append(f"before phrase {i}: {bad}: {text[pos:at]!r}")
        pos = at + len(ptext)
        labels.append(label)
    bad = check_gap(text[pos:])
    if bad:
        errs.append(f"after the last phrase: {bad}: {text[pos:]!r}")
    has_goal = "goal" in labels
    has_con = "constraint" in labels
    if has_goal != (r["goal"] is not None):
        errs.append("goal must be null iff there is no goal phrase")
    if r["goal"] is not None and not r["goal"].strip():
        errs.append("empty goal")
    want = "task" if has_goal else None
    if has_goal and r["kind"] != "task":
        errs.append(f"kind {r['kind']!r} but it has a goal phrase")
    if not has_goal and r["kind"] == "task":
        errs.append("kind task without a goal phrase")
    if r["kind"] == "followup" and not has_con:
        errs.append("followup without a constraint phrase")
    if r["kind"] == "chatter" and (has_goal or has_con):
        errs.append("kind chatter with a goal/constraint phrase")
    if r["kind"] == "stop" and has_goal:
        errs.append("kind stop with a goal phrase (a stop followed by a new goal is a task)")
    if not has_goal and has_con and r["kind"] not in ("followup", "stop"):
        errs.append("constraint-only instruction must be kind followup (or stop)")
    del want
    con_phrases = {i for i, l in enumerate(labels) if l == "constraint"}
    covered = set()
    if has_con != bool(r["constraints"]):
        errs.append("constraints must be non-empty iff there is a constraint phrase")
    for j, c in enumerate(r["constraints"]):
        if not isinstance(c, dict):
            errs.append(f"constraint {j} not an object")
            continue
        for k, t in (("words", str), ("label", (str, type(None))), ("relation", str), ("far", bool)):
            if not isinstance(c.get(k, ...), t):
                errs.append(f"constraint {j} field {k!r} missing or wrong type")
        if c.get("label") is not None and c.get("label") not in COCO_LABELS:
            errs.append(f"constraint {j} label {c.get('label')!r} is not a COCO label")
        pi = c.get("phrase")
        if pi is not None:
            if pi not in con_phrases:
                errs.append(f"constraint {j} points at phrase {pi}, not a constraint phrase")
            elif isinstance(c.get("words"), str) and c["words"].lower() not in r["phrases"][pi][0].lower():
                errs.append(f"constraint {j} words {c['words']!r} not in its phrase")
            covered.add(pi)
        elif isinstance(c.get("words"), str) and c["words"].lower() not in low:
            errs.append(f"constraint {j} words {c['words']!r} not in text")
    if any("phrase" in c for c in r["constraints"] if isinstance(c, dict)) and con_phrases - covered:
        errs.append(f"constraint phrases {sorted(con_phrases - covered)} have no constraint entry")
    if "unseen" in r and r["split"] != "test":
        errs.append("'unseen' only makes sense on test lines")


def table(title, rows, cols, cell):
    print(f"\n{title}")
    w = max([len(str(x)) for x in rows] + [6])
    print(" " * w + "".join(f"{c:>14}" for c in cols))
    for row in rows:
        print(f"{str(row):<{w}}" + "".join(f"{cell(row, c):>14}" for c in cols))


def main():
    path = sys.argv[1] if len(sys.argv) > 1 else os.path.join(HERE, "instructions.jsonl")
    problems = []
    recs = []
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            try:
                r = json.loads(line)
            except json.JSONDecodeError as e:
                problems.append(f"line {n}: invalid JSON: {e}")
                continue
            if not isinstance(r, dict):
                problems.append(f"line {n}: not an object")
                continue
            errs = []
            check_record(r, errs)
            problems += [f"line {n} ({r.get('id')}): {e}" for e in errs]
            recs.append(r)
    ids = collections.Counter(r.get("id") for r in recs)
    problems += [f"duplicate id {i}" for i, c in ids.items() if c > 1]
    norm = lambda s: re.sub(r"[^\w' ]+", "", s.lower()).split()
    by_text = collections.defaultdict(set)
    for r in recs:
        by_text[" ".join(norm(r.get("text", "")))].add(r.get("split"))
    problems += [f"text in both splits: {t!r}" for t, s in by_text.items() if len(s) > 1]
    train_text = " \n ".join(r["text"].lower() for r in recs if r.get("split") == "train")
    for r in recs:
        for w in r.get("unseen", []):
            if contains_word(train_text, w):
                problems.append(f"{r['id']}: 'unseen' word {w!r} occurs in train")
    if problems:
        print("\n".join(problems[:200]))
        print(f"\nFAILED: {len(problems)} problems")
        sys.exit(1)

    splits = ["train", "test", "all"]
    sel = lambda s: [r for r in recs if s == "all" or r["split"] == s]
    table("instructions per kind", list(KINDS) + ["total"], splits,
          lambda k, s: len([r for r in sel(s) if k == "total" or r["kind"] == k]))
    table("instructions per source", ["hand", "generated"], splits,
          lambda k, s: len([r for r in sel(s) if r["source"] == k]))
    table("phrases per label", list(LABELS) + ["total"], splits,
          lambda k, s: sum(1 for r in sel(s) for p in r["phrases"] if k == "total" or p[1] == k))
    table("constraints per instruction", [0, 1, 2, 3, "4+"], splits,
          lambda k, s: len([r for r in sel(s) if (len(r["constraints"]) >= 4 if k == "4+" else len(r["constraints"]) == k)]))
    table("instructions with ... phrases", [1, 2, 3, 4, "5+"], splits,
          lambda k, s: len([r for r in sel(s) if (len(r["phrases"]) >= 5 if k == "5+" else len(r["phrases"]) == k)]))
    goals = collections.Counter(r["goal"] for r in recs if r["goal"])
    print(f"\ngoals ({len(goals)} distinct): " + ", ".join(f"{g} {c}" for g, c in goals.most_common()))
    labs = collections.Counter(str(c["label"]) for r in recs for c in r["constraints"])
    print(f"\nconstraint labels ({len(labs)} distinct): " + ", ".join(f"{g} {c}" for g, c in labs.most_common()))
    far = sum(c["far"] for r in recs for c in r["constraints"])
    print(f"far constraints: {far} of {sum(labs.values())}")
    tags = collections.Counter(t for r in recs for t in r.get("tags", []))
    print("tags: " + ", ".join(f"{t} {c}" for t, c in tags.most_common()))
    unseen = [r for r in recs if r.get("unseen")]
    test = sel("test")
    print(f"test lines marked unseen (place synonyms / objects absent from train): {len(unseen)} "
          f"of {len(test)} ({100 * len(unseen) / max(1, len(test)):.0f}%)")
    hand = len([r for r in recs if r["source"] == "hand"])
    print(f"hand-written: {hand} of {len(recs)} ({100 * hand / len(recs):.1f}%); "
          f"test share {100 * len(test) / len(recs):.1f}%")
    train_ph = {" ".join(norm(p[0])) for r in sel("train") for p in r["phrases"]}
    for lab in LABELS:
        tp = [" ".join(norm(p[0])) for r in test for p in r["phrases"] if p[1] == lab]
        same = sum(1 for p in tp if p in train_ph)
        print(f"test {lab} phrases also verbatim in train: {same} of {len(tp)} ({100 * same / max(1, len(tp)):.0f}%)")
    dup = [t for t, s in by_text.items() if True]
    dups = collections.Counter(" ".join(norm(r["text"])) for r in recs)
    nd = sum(c - 1 for c in dups.values() if c > 1)
    print(f"duplicate texts within a split: {nd}")
    if hand < 0.7 * len(recs):
        print("FAILED: fewer than 70% hand-written")
        sys.exit(1)
    print("\nOK")


if __name__ == "__main__":
    main()
