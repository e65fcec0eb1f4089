#!/usr/bin/env python3
"""Compile the annotated source files into instructions.jsonl (standard library only).

Sources
  hand/*.txt            written by hand (source = "hand")
  generated/*.txt       written by generate.py (source = "generated")

Markup (one instruction per line; blank lines and lines starting with '# ' are ignored):

  g{go to the thrift shop} u{to buy some water} and c{watch out the table in the shop}, u{you know}

  g{...}  goal phrase            c{...}  constraint phrase
  u{...}  uninformative phrase   s{...}  stop/cancel phrase (label "uninformative", makes kind "stop")

  Text outside braces is the connecting material (commas, "and", "then", ...): it is kept in
  "text" but belongs to no phrase.  The instruction text is the concatenation of everything with
  the braces and annotations removed.

  Annotations after '|' inside the braces (the text before the first '|' is the phrase):
    g{take me to the canteen|restaurant}       canonical goal (else looked up in place_synonyms.json)
    c{mind the little ones|the little ones=person}   object words=COCO label (else looked up in
                                                     coco_synonyms.json; several '|' allowed)
    c{avoid the stairs|the stairs=none}       an object with no COCO label (label null)
    c{...|far}  c{...|nofar}                  force the far flag (else: radius_words.json "far")

  Line options after '||':   || tags=question,typo unseen=eatery,toddlers
  Batch header (applies to the following lines of the file):
  #! batch=b01 split=train style="polite office worker" tags=polite

Run:  python build.py   (then python check_data.py)
"""
from __future__ import annotations

import glob
import json
import os
import re
import sys

HERE = os.path.dirname(os.path.abspath(__file__))

PHRASE_RE = re.compile(r"([gcus])\{([^{}]*)\}")
LABEL_OF = {"g": "goal", "c": "constraint", "u": "uninformative", "s": "uninformative"}

MODIFIERS = set("""
the a an any those these that this all some my your our his her their its other others two three
four five few several many both each every whole entire same next
little small big large huge giant tiny tall short old young new cute fluffy fat lazy angry noisy
loud crazy wild friendly
red blue green yellow black white brown grey gray pink purple orange silver golden dark light
wooden metal plastic glass leather cardboard electric folding rolling
parked sleeping running stray loose nearby random empty broken wet spilled moving stationary
standing sitting playing barking crying walking waiting working chatting
office kitchen front back left right first second last nearest closest
""".split())

RELATIONS = [  # (canonical relation, regex on the text before the object words), first match wins
    ("steer clear", r"\bsteer\b"),
    ("stay clear", r"\bclear\b"),
    ("give space", r"\bgive\b|\bberth\b|\bspace\b|\broom\b"),
    ("keep distance", r"\bdistance\b|\bmargin\b"),
    ("don't collide", r"\bcollid|\brun into\b|\brunning into\b|\bcrash"),
    ("don't run over", r"\brun over\b|\brunning over\b|\bdrive over\b|\broll over\b|\bsquash"),
    ("don't bump", r"\bbump"),
    ("don't hit", r"\bhit\b|\bhitting\b|\bknock|\bsmash|\bram\b|\bslam"),
    ("don't touch", r"\btouch|\bbrush|\bscratch|\bscrape"),
    ("don't step on", r"\bstep\b|\bstepping\b|\btrample|\btread"),
    ("watch out", r"\bwatch\b|\bwatching\b|\blook out\b|\blookout\b|\blooking out\b|\beye\b|\balert\b|\battention\b|\baware\b"),
    ("mind", r"\bmind\b|\bminding\b"),
    ("be careful", r"\bcareful|\bcaution|\bgentle|\bslow|\bcare\b"),
    ("avoid", r"\bavoid|\bdodge|\bevade|\bskip\b|\bstay off\b|\bkeep off\b"),
    ("keep away", r"\baway\b|\bback\b|\bdistance"),
    ("stay far", r"\bfar\b"),
    ("don't go near", r"\bnear\b|\bclose\b|\bcloser\b|\bapproach|\bnext to\b|\bby\b|\bpast\b"),
    ("go around", r"\baround\b|\bround\b|\bdetour|\bcircle"),
    ("don't disturb", r"\bdisturb|\bbother|\bscare|\bstartle|\binterrupt|\bupset|\bwake\b"),
]


def load_json(name):
    with open(os.path.join(HERE, name), encoding="utf-8") as f:
        return json.load(f)


COCO = load_json("coco_synonyms.json")
PLACES = {}
for group, places in load_json("place_synonyms.json").items():
    if group.startswith("_"):
        continue
    for canon, syns in places.items():
        for s in syns + [canon]:
            PLACES[s.lower()] = canon
COCO_WORD = {}
for label, syns in COCO.items():
    for s in syns:
        COCO_WORD[s.lower()] = label
FAR = [w.lower() for w in load_json("radius_words.json")["far"]]


def find_all(text, lexicon):
    """Non-overlapping lexicon matches in text, longest first: [(start, end, canonical)]."""
    low = text.lower()
    cands = []
    for word, canon in lexicon.items():
        for m in re.finditer(r"(?<![\w'-])" + re.escape(word) + r"(?![\w'-])", low):
            cands.append((m.start(), m.end(), canon))
    cands.sort(key=lambda c: (-(c[1] - c[0]), c[0]))
    chosen = []
    for c in cands:
        if all(c[1] <= o[0] or c[0] >= o[1] for o in chosen):
            chosen.append(c)
    return sorted(chosen)


DETERMINERS = set("the a an any those these that this all some my your our his her their its every each both".split())
BREAK = set("""from of for with into onto around round near to at on in by past over under between behind beside
next close and or but not don't do never avoid hit mind watch out keep stay away clear give steer bump touch
run go get be careful watch avoiding hitting is are there""".split())


def extend_left(text, start):
    """Grow an object match leftwards over determiners / adjectives ('the red chairs', 'the cleaning staff')."""
    toks = list(re.finditer(r"[A-Za-z'-]+", text[:start]))[-4:]
    for k in range(len(toks) - 1, -1, -1):
        w = toks[k].group(0).lower()
        if w in BREAK:
            break
        if w in DETERMINERS:
            return toks[k].start()
    while True:
        m = re.search(r"([A-Za-z']+)\s+$", text[:start])
        if not m or m.group(1).lower() not in MODIFIERS:
            return start
        start = m.start(1)


def relation_of(prefix):
    p = prefix.lower()
    for rel, rx in RELATIONS:
        if re.search(rx, p):
            return rel
    return "avoid"


def is_far(text):
    low = text.lower()
    return any(re.search(r"(?<![\w'])" + re.escape(w) + r"(?![\w'])", low) for w in FAR)


LISTY = re.compile(r"^(\s|,|and|or|also|plus|as well as|&|" + "|".join(sorted(MODIFIERS)) + r")*$", re.I)


class MarkupError(Exception):
    pass


def constraints_of(phrase, notes, idx):
    """Object entries of one constraint phrase."""
    far_flag = None
    manual = []
    for n in notes:
        if n == "far":
            far_flag = True
        elif n == "nofar":
            far_flag = False
        elif "=" in n:
            words, label = n.rsplit("=", 1)
            words, label = words.strip(), label.strip()
            if words.lower() not in phrase.lower():
                raise MarkupError(f"object words {words!r} not in phrase {phrase!r}")
            manual.append((phrase.lower().index(words.lower()), words, None if label == "none" else label))
        else:
            raise MarkupError(f"bad constraint note {n!r}")
    far = is_far(phrase) if far_flag is None else far_flag
    if manual:
        objs = sorted(manual)
    else:
        masked = phrase
        for s, e, _ in find_all(phrase, PLACES):  # 'information desk', 'table area', 'bus stop' are places
            masked = masked[:s] + " " * (e - s) + masked[e:]
        hits = find_all(masked, COCO_WORD)
        if not hits:
            raise MarkupError(f"no COCO object found in constraint phrase {phrase!r}; annotate |words=label")
        for (s0, e0, _), (s1, e1, _) in zip(hits, hits[1:]):
            between = phrase[e0:extend_left(phrase, s1)]
            if not LISTY.match(between):
                raise MarkupError(f"several objects not in a list in {phrase!r}: annotate which")
        objs = []
        for s, e, label in hits:
            s2 = extend_left(phrase, s)
            objs.append((s2, phrase[s2:e], label))
    out = []
    first = objs[0][0]
    rel = relation_of(phrase[:first]) if first > 0 else relation_of(phrase)
    for _, words, label in objs:
        out.append({"words": words, "label": label, "relation": rel, "far": far, "phrase": idx})
    return out


def parse_line(line, header, n):
    opts = {}
    if "||" in line:
        line, tail = line.split("||", 1)
        for kv in tail.split():
            k, v = kv.split("=", 1)
            opts[k] = v
    pieces, phrases, constraints, goals = [], [], [], []
    pos = 0
    has_stop = False
    for m in PHRASE_RE.finditer(line):
        outside = line[pos:m.start()]
        if "{" in outside or "}" in outside:
            raise MarkupError(f"stray brace in {line!r}")
        pieces.append(outside)
        kind, body = m.group(1), m.group(2)
        parts = [p.strip() for p in body.split("|")]
        ptext, notes = parts[0], parts[1:]
        if not ptext:
            raise MarkupError("empty phrase")
        pieces.append(ptext)
        idx = len(phrases)
        phrases.append([ptext, LABEL_OF[kind]])
        if kind == "g":
            if notes:
                goals.append(notes[0])
            else:
                hits = find_all(ptext, PLACES)
                if len(hits) != 1:
                    raise MarkupError(f"goal phrase {ptext!r}: {len(hits)} place matches; annotate |place")
                goals.append(hits[0][2])
        elif kind == "c":
            constraints.extend(constraints_of(ptext, notes, idx))
        elif kind == "s":
            has_stop = True
        elif notes:
            raise MarkupError("notes on an uninformative phrase")
        pos = m.end()
    tail = line[pos:]
    if "{" in tail or "}" in tail:
        raise MarkupError(f"stray brace in {line!r}")
    pieces.append(tail)
    if not phrases:
        raise MarkupError("no phrases")
    text = re.sub(r"\s+", " ", "".join(pieces)).strip()
    text = re.sub(r"\s+([,.;!?])", r"\1", text)
    if len(set(goals)) > 1:
        raise MarkupError(f"several different goals {goals}")
    goal = goals[0] if goals else None
    if goal:
        kind = "task"
    elif has_stop:
        kind = "stop"
    elif constraints:
        kind = "followup"
    else:
        kind = "chatter"
    if has_stop and (goal or constraints) and "stop_override" not in opts:
        pass  # e.g. "stop, go back to the lab" is a new task; "stop and avoid the dog" a follow-up
    tags = [t for t in (header.get("tags", "") + "," + opts.get("tags", "")).split(",") if t]
    rec = {
        "id": None,
        "text": text,
        "phrases": phrases,
        "goal": goal,
        "constraints": constraints,
        "kind": kind,
        "source": header["source"],
        "split": opts.get("split", header.get("split", "train")),
        "batch": header.get("batch"),
        "style": header.get("style"),
        "tags": sorted(set(tags)),
    }
    if "unseen" in opts:
        rec["unseen"] = [w.replace("_", " ") for w in opts["unseen"].split(",")]
    return rec


def parse_header(line, source):
    h = {"source": source}
    for m in re.finditer(r'(\w+)=("([^"]*)"|\S+)', line[2:]):
        h[m.group(1)] = m.group(3) if m.group(3) is not None else m.group(2)
    return h


def read_sources():
    files = [(p, "hand") for p in sorted(glob.glob(os.path.join(HERE, "hand", "*.txt")))]
    files += [(p, "generated") for p in sorted(glob.glob(os.path.join(HERE, "generated", "*.txt")))]
    recs, errors = [], []
    for path, source in files:
        header = {"source": source}
        with open(path, encoding="utf-8") as f:
            for n, raw in enumerate(f, 1):
                line = raw.rstrip("\n")
                if not line.strip() or line.startswith("# ") or line.strip() == "#":
                    continue
                if line.startswith("#!"):
                    header = parse_header(line, source)
                    continue
                try:
                    recs.append(parse_line(line, header, n))
                except (MarkupError, ValueError) as e:
                    errors.append(f"{os.path.relpath(path, HERE)}:{n}: {e}")
    return recs, errors


def main():
    recs, errors = read_sources()
    if errors:
        print("\n".join(errors))
        print(f"{len(errors)} markup errors; nothing written")
        sys.exit(1)
    counters = {"hand": 0, "generated": 0}
    for r in recs:
        counters[r["source"]] += 1
        r["id"] = ("h" if r["source"] == "hand" else "g") + f"{counters[r['source']]:04d}"
    out = os.path.join(HERE, "instructions.jsonl")
    with open(out, "w", encoding="utf-8") as f:
        for r in recs:
            f.write(json.dumps(r, ensure_ascii=False) + "\n")
    print(f"wrote {len(recs)} instructions to {os.path.relpath(out)} "
          f"({counters['hand']} hand, {counters['generated']} generated)")


if __name__ == "__main__":
    main()
