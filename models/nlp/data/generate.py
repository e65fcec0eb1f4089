#!/usr/bin/env python3
"""Template generator for extra TRAIN variety (standard library only, seeded, deterministic).

Writes generated/generated.txt in the same markup as hand/*.txt (see build.py); build.py marks
every line from it source="generated", split="train".  Nothing generated goes into the test split.

What it adds on top of the hand-written data: many combinations of (motion verb x place
synonym x constraint verb x object synonym x connector x order x filler x punctuation style),
so that every place synonym and many COCO object words are seen in a goal / constraint phrase at
least a few times.  Words reserved for the test split's "unseen" lines are never used here.

    python generate.py [N]      (default N=220), then python build.py
"""
import json
import os
import random
import re
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
SEED = 20240611

# reserved for the held-out "unseen" test lines (t05): never generated
HELDOUT = {"eatery", "mess hall", "food court", "loo", "lavatory", "espresso bar", "op shop",
           "charity shop", "information point", "chill-out zone", "chill out zone", "boardroom",
           "board room", "copy room", "bus shelter", "jungle gym", "mail office", "stairwell",
           "kitchenette", "atrium", "toddler", "toddlers", "pooch", "pooches", "kitty", "kitties",
           "loveseat", "settee", "settees", "rucksack", "rucksacks", "knapsack", "knapsacks",
           "houseplant", "houseplants", "television", "televisions", "mug", "mugs", "motorbike",
           "motorbikes", "lorry", "lorries", "brolly", "doughnut", "doughnuts", "hound", "hounds",
           "pushbike", "pushbikes", "parasol", "parasols", "pigeon", "pigeons", "urinal", "urinals"}

GOAL_VERBS = [
    "go to {p}", "head to {p}", "walk to {p}", "move to {p}", "drive to {p}", "navigate to {p}",
    "take me to {p}", "bring yourself to {p}", "make your way to {p}", "get over to {p}",
    "proceed to {p}", "find {p}", "return to {p}", "go back to {p}", "head over to {p}",
    "please go to {p}", "could you go to {p}", "can you head to {p}", "would you mind going to {p}",
    "i'd like you to go to {p}", "i need you to get to {p}", "go straight to {p}",
    "hurry to {p}", "roll over to {p}", "make for {p}", "go on over to {p}", "get yourself to {p}",
    "let's go to {p}", "you should head to {p}", "take yourself to {p}", "{p} please",
]
CON_VERBS = [
    ("avoid {o}", False), ("keep away from {o}", False), ("stay away from {o}", False),
    ("stay clear of {o}", False), ("steer clear of {o}", False), ("watch out for {o}", False),
    ("watch out {o}", False), ("mind {o}", False), ("be careful around {o}", False),
    ("don't bump into {o}", False), ("don't hit {o}", False), ("don't run over {o}", False),
    ("don't collide with {o}", False), ("give {o} some space", False),
    ("keep your distance from {o}", False), ("don't go near {o}", False),
    ("don't get too close to {o}", False), ("keep a safe distance from {o}", False),
    ("try not to hit {o}", False), ("look out for {o}", False), ("careful with {o}", False),
    ("avoid running into {o}", False), ("go around {o}", False),
    ("stay far from {o}", True), ("keep far away from {o}", True), ("stay well clear of {o}", True),
    ("give {o} a wide berth", True), ("give {o} a lot of space", True),
    ("leave plenty of room for {o}", True), ("keep well away from {o}", True),
]
DETS = ["the", "the", "the", "any", "those", "all the", ""]
ADJS = ["", "", "", "", "", "red", "big", "little", "blue", "old", "black", "white", "green"]
FILLERS = ["um", "uh", "you know", "like", "okay", "please", "robot", "hey robot", "hey buddy",
           "well", "alright", "thanks", "i mean", "hmm", "okay robot", "turtlebot",
           "if you can", "thank you", "sorry"]
PURPOSES = ["to buy some water", "to get a coffee", "to pick up a parcel", "for a meeting",
            "to meet my friend", "to drop this off", "when you get there wait", "for lunch",
            "to print something", "real quick", "as fast as you can", "right now"]
CONNECT = [", ", " and ", ", and ", " then ", " and then ", ", then ", " but ", " also ", ", also "]
ANIMATE = ["person", "dog", "cat", "bird", "horse"]
OBJ_LABELS = ["person"] * 10 + ["dining table"] * 3 + ["chair"] * 3 + [
    "bench", "couch", "potted plant", "bicycle", "car", "motorcycle", "dog", "dog", "cat",
    "suitcase", "backpack", "handbag", "bottle", "cup", "tv", "laptop", "bird", "umbrella",
    "fire hydrant", "stop sign", "truck", "bus", "skateboard", "sports ball", "refrigerator",
    "traffic light", "bed", "sink", "oven", "microwave", "vase", "clock", "book", "keyboard",
    "cell phone", "teddy bear", "toilet", "parking meter"]


def ok(word):
    w = word.lower()
    return w not in HELDOUT and not any(h in w.split() for h in HELDOUT) and not any(
        " " in h and h in w for h in HELDOUT)


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 220
    rnd = random.Random(SEED)
    with open(os.path.join(HERE, "place_synonyms.json"), encoding="utf-8") as f:
        places = json.load(f)
    with open(os.path.join(HERE, "coco_synonyms.json"), encoding="utf-8") as f:
        coco = json.load(f)
    place_list = []
    for group in ("campus", "lab", "campus", "lab", "other"):
        for canon, syns in places[group].items():
            for s in [canon] + syns:
                if ok(s) and not s.startswith("the ") and s not in ("information", "office", "printer", "thrift", "parking", "stair"):
                    place_list.append((canon, s))
    # only words that build.py would also find (multi-word and single-word synonyms)
    obj = {lab: [w for w in ws if ok(w) and w not in ("someone", "somebody", "anyone", "anybody",
                 "everyone", "everybody", "staff", "queue", "crowd", "elderly", "sub", "burger")]
           for lab, ws in coco.items()}
    seen = set()
    lines = []
    while len(lines) < n:
        canon, surf = rnd.choice(place_list)
        det = rnd.choice(["the ", "the ", "the ", ""]) if not any(ch.isdigit() for ch in surf) else ""
        verb = rnd.choice(GOAL_VERBS)
        gtext = verb.format(p=det + surf)
        goal = f"g{{{gtext}|{canon}}}"
        cons = []
        for _ in range(rnd.choice([0, 1, 1, 1, 2, 2, 3])):
            lab = rnd.choice(OBJ_LABELS)
            if not obj[lab]:
                continue
            word = rnd.choice(obj[lab])
            plural = word.endswith("s") or word in ("people", "children", "men", "women", "luggage", "cattle", "sheep", "geese", "baggage")
            d = rnd.choice(DETS if plural else ["the", "the", "the", "that", "any"])
            a = rnd.choice(ADJS) if lab not in ANIMATE else ""
            np_ = " ".join(x for x in (d, a, word) if x)
            tmpl, _far = rnd.choice(CON_VERBS)
            cons.append(f"c{{{tmpl.format(o=np_)}|{np_}={lab}}}")
        lower = rnd.random() < 0.5
        if rnd.random() < 0.2:  # purpose clause glued to the goal, no connector
            goal += f" u{{{rnd.choice(PURPOSES)}}}"
        parts = [goal]
        if cons and rnd.random() < 0.25:
            parts = [cons.pop(0)] + parts  # constraint first
        parts += cons
        out = parts[0]
        for p in parts[1:]:
            sep = rnd.choice([" ", " and ", " then "]) if lower else rnd.choice(CONNECT)
            out += sep + p
        if rnd.random() < 0.35:  # filler / address in front
            out = f"u{{{rnd.choice(FILLERS)}}}" + (" " if lower else ", ") + out
        if rnd.random() < 0.12:  # filler at the end
            out += (" " if lower else ", ") + f"u{{{rnd.choice(FILLERS)}}}"
        if not lower:
            out = re.sub(r"\bi(?=\b|')", "I", out)
            out = out[:2] + out[2].upper() + out[3:]
            out += rnd.choice([".", ".", "!", "", "?"] if "could you" in out.lower() or "can you" in out.lower() else [".", ".", "!", ""])
        else:
            out = out.replace("don't", rnd.choice(["don't", "dont"])).replace("i'd", rnd.choice(["i'd", "id"]))
        key = out.lower()
        if key in seen:
            continue
        seen.add(key)
        lines.append(out)
    os.makedirs(os.path.join(HERE, "generated"), exist_ok=True)
    with open(os.path.join(HERE, "generated", "generated.txt"), "w", encoding="utf-8") as f:
        f.write("# GENERATED by generate.py (seed %d): do not edit by hand; rerun generate.py\n" % SEED)
        f.write('#! batch=gen split=train style="template generator" tags=generated\n')
        for line in lines:
            f.write(line + "\n")
    print(f"wrote {len(lines)} generated lines to generated/generated.txt")


if __name__ == "__main__":
    main()
