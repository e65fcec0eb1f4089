"""How the parser does on spoken instructions written to break it (models/nlp/data/spoken.jsonl).

    python -m models.nlp.spoken            # counts by group
    python -m models.nlp.spoken --show wrong-move

1,007 instructions, each with what must come of it, written down before it was run: stops, take-backs,
negations, questions, corrections, two places, places not on the map, typos, distances, run-on
speech, nonsense, and (round 3) statements about places and things, which move nothing, beside the
wants and warnings that look like them. Round 5 (203 cases) is a fourth writer's, who saw neither
the rules nor the other sets: it was scored once as written (185 of 220 ok, 24 wrong moves) and
has been a development set since. `expect` (and any of `also_ok`) is "task:PLACE:LABELS", "followup:LABELS", "stop"
or "none"; LABELS is a comma list of COCO labels, each with "@radius" where a distance was said, or
"*" for any. A verdict is "wrong move" where the robot would move when it must not, go to another
place, drop or shrink a constraint that was asked for, or drive on after a stop; "refused" where a
clear instruction moves nothing; "other" for a differing extra zone or radius. It is a development
set: the rules of services/nlp/speech.py were written against it. `--held-out` scores
spoken_heldout.jsonl (250 instructions by a second writer, who saw neither the rules nor the first
set, and disagrees with it on one point: "from the library to the cafe" and "the cafe next to the
fountain" are refused there, gone to here). Keep it held out: do not tune the rules on it. So is
`--statements`: statements_heldout.jsonl, 180 statements about places and things ("I went to the
library yesterday", "go to the cafe, I love dogs") and the wants and warnings that look like them.
And `--speech`: speech_heldout.jsonl, 200 instructions as a speech recogniser would write them (no
capitals, few commas, slips such as "print a room"), from elderly, child, busy and non-native
speakers, hedged, mixed with talk, for later, with distances, by a fifth writer.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

DATA = Path(__file__).parent / "data" / "spoken.jsonl"
# written afterwards by another writer who saw neither the rules nor spoken.jsonl; never tuned on
HELD_OUT = Path(__file__).parent / "data" / "spoken_heldout.jsonl"
# 180 statements about places and things, and the requests and warnings like them, written by a third
# writer who saw neither the rules nor the other sets (thirty-third session); never tuned on
STATEMENTS = Path(__file__).parent / "data" / "statements_heldout.jsonl"
# 200 spoken instructions as a recogniser transcribes them, by a fifth writer who saw neither the rules nor
# the other sets (thirty-seventh session, scored once before that session's rules were written); never tuned on
SPEECH = Path(__file__).parent / "data" / "speech_heldout.jsonl"


def _expected(spec: str) -> tuple[str, str | None, dict | str]:
    kind, _, rest = spec.partition(":")
    place, labels = (rest.split(":", 1) if kind == "task" else (None, rest))
    if labels == "*":
        return kind, place, "*"
    pairs = [x.partition("@") for x in labels.split(",") if x]
    return kind, place, {name: float(r) if r else None for name, _, r in pairs}


def _fits(spec: str, got: dict) -> bool:
    kind, place, labels = _expected(spec)
    if kind != got["kind"] or (kind == "task" and place != got["place"]):
        return False
    if kind not in ("task", "followup") or labels == "*":
        return True
    return set(labels) == set(got["labels"]) and all(
        r is None or abs(got["labels"][n] - r) <= 0.05 for n, r in labels.items())


def verdict(case: dict, got: dict) -> str:
    if any(_fits(s, got) for s in [case["expect"], *case["also_ok"]]):
        return "ok"
    kind, place, labels = _expected(case["expect"])
    moved = got["kind"] in ("task", "followup")
    if kind in ("none", "stop") and (moved or kind == "stop"):
        return "wrong move"  # moves, or drives on after a stop
    if got["kind"] == "task" and (kind == "task" and got["place"] != place or kind == "followup"):
        return "wrong move"  # another place, or a goal nobody said
    if kind in ("task", "followup") and got["kind"] == kind and labels != "*":
        if set(labels) - set(got["labels"]) or any(r is not None and got["labels"][n] < r - 0.05
                                                    for n, r in labels.items() if n in got["labels"]):
            return "wrong move"  # a constraint dropped or shrunk
        return "other"
    return "refused" if kind in ("task", "followup") else "other"


def run(parsers: dict, cases: list[dict]) -> list[dict]:
    out = []
    for case in cases:
        p = parsers[case["map"]].parse(case["text"])
        labels: dict[str, float] = {}
        for c in p.constraints:
            if c.label:
                labels[c.label] = max(labels.get(c.label, 0.0), c.radius)
        kind = "none" if p.kind == "followup" and not labels else p.kind  # the task book changes nothing then
        got = {"kind": kind, "place": p.goal["place"] if p.goal else None, "labels": labels, "reason": p.reason}
        out.append({**case, "got": got, "verdict": verdict(case, got)})
    return out


def score(classifier=None, embedder=None, path: Path = DATA) -> list[dict]:
    """Every case of a file (spoken.jsonl), parsed on its world's map, with its verdict."""
    from services.nlp.embed import shared_embedder
    from services.nlp.parser import Parser, load_places

    embedder = embedder or shared_embedder()
    cases = [json.loads(line) for line in open(path)]
    parsers = {m: Parser(load_places(m), embedder, classifier=classifier) for m in {c["map"] for c in cases}}
    return run(parsers, cases)


def counts(results: list[dict]) -> dict[str, collections.Counter]:
    by = collections.defaultdict(collections.Counter)
    for r in results:
        by[r["group"]][r["verdict"]] += 1
        by["all"][r["verdict"]] += 1
    return dict(by)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--show", choices=["wrong-move", "refused", "other"], help="list the cases of a verdict")
    ap.add_argument("--held-out", action="store_true", help=f"score {HELD_OUT.name} instead")
    ap.add_argument("--statements", action="store_true", help=f"score {STATEMENTS.name} instead")
    ap.add_argument("--speech", action="store_true", help=f"score {SPEECH.name} instead")
    args = ap.parse_args()
    results = score(path=HELD_OUT if args.held_out else STATEMENTS if args.statements else SPEECH if args.speech
                    else DATA)
    for group, c in sorted(counts(results).items(), key=lambda kv: kv[0] == "all"):
        print(f"{group:<12} {sum(c.values()):>4} cases: " + ", ".join(f"{v} {k}" for k, v in sorted(c.items())))
    show = (args.show or "").replace("-", " ")
    for r in results:
        if r["verdict"] == show:
            print(f"  [{r['group']}] {r['text']!r} on {r['map']}: expect {r['expect']}, got {r['got']}")


if __name__ == "__main__":
    main()
