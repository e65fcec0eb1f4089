"""Grounding: a goal phrase to a place of the semantic map, a constraint phrase to COCO labels.

Goals (the paper: the noun of the goal phrase vs. the map's place names, cosine similarity of word
embeddings). Candidate destination spans of the phrase (after "to", "at", "towards", ... and the
phrase without its verbs) are embedded with MiniLM and compared with each place's name, aliases and
the curated synonyms of models/nlp/data/place_synonyms.json; a name said verbatim wins outright.
Below GOAL_THRESHOLD the goal is unknown.

Constraints: the relation ("keep away", "avoid", ...), the object words after it, a radius (larger
for "far away", "well clear", "a wide berth", or a spoken distance in metres), and for each object
a COCO label: the curated label lexicon (models/nlp/data/coco_synonyms.json) on the object's head
noun first, else the most similar of all 80 labels and their synonyms, if it stands out from the
rest (the paper's rule is a fixed threshold; DESIGN.md shows one alone misgrounds everyday nouns).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.nlp.embed import Embedder
from services.nlp.text import words
from shared import coco

DATA = Path(__file__).resolve().parents[2] / "models" / "nlp" / "data"

GOAL_THRESHOLD = 0.6  # cosine, set on the train split with the lexicons off (models/nlp/REPORT.md)
LABEL_THRESHOLD = 0.45  # cosine for a label found by similarity only
LABEL_MARGIN = 0.04  # ... and its lead over the best other label
DEFAULT_RADIUS = 0.8  # a, metres
FAR_RADIUS = 1.6

_DEST_PREPS = {"to", "2", "towards", "toward", "into", "at", "in", "for", "near", "by", "reach", "find", "visit"}
_GOAL_NOISE = set("""
    please pls plz kindly robot hey buddy okay ok so well um uh like you know i i'd id we can could would will
    go goes going gonna head heading walk walking move moving drive driving get getting come take bring make
    your yourself my me us way over there here now just then navigate proceed return run roll travel find
    to 2 towards toward into at in for the a an this that to be need want like would you're right away
    quickly quick fast slowly asap immediately straight directly back reach visit let's lets
    """.split())
_DETERMINERS = {"the", "a", "an", "any", "all", "those", "these", "that", "this", "some", "my", "your", "every",
                "each", "other", "its", "their", "his", "her", "our", "of"}

# Relation triggers, longest first; each maps to a canonical relation.
_RELATIONS = [
    ("don't bump into", "don't bump into"), ("dont bump into", "don't bump into"), ("bump into", "don't bump into"),
    ("don't collide with", "don't collide with"), ("dont collide with", "don't collide with"),
    ("collide with", "don't collide with"), ("run into", "don't bump into"), ("running into", "don't bump into"),
    ("don't hit", "don't hit"), ("dont hit", "don't hit"), ("hitting", "don't hit"), ("hit", "don't hit"),
    ("run over", "don't hit"), ("don't touch", "don't hit"),
    ("keep your distance from", "keep distance"), ("keep a safe distance from", "keep distance"),
    ("keep distance from", "keep distance"), ("safe distance from", "keep distance"), ("distance from", "keep distance"),
    ("steer clear of", "stay clear"), ("stay clear of", "stay clear"), ("keep clear of", "stay clear"),
    ("clear of", "stay clear"), ("stay away from", "keep away"), ("keep away from", "keep away"),
    ("keeping away from", "keep away"), ("staying away from", "keep away"), ("away from", "keep away"),
    ("far from", "keep away"), ("don't go near", "keep away"), ("dont go near", "keep away"),
    ("don't get close to", "keep away"), ("too close to", "keep away"), ("close to", "keep away"),
    ("watch out for", "watch out"), ("watch out", "watch out"), ("look out for", "watch out"),
    ("careful around", "be careful around"), ("careful with", "be careful around"), ("careful of", "be careful around"),
    ("care around", "be careful around"), ("mind the", "mind"), ("mind", "mind"), ("avoiding", "avoid"),
    ("avoid", "avoid"), ("around", "be careful around"), ("berth", "keep away"), ("room for", "keep away"),
    ("space", "keep away"), ("past", "avoid"), ("without", "avoid"), ("ignore", "avoid"), ("watch", "watch out"),
]
_OBJECT_STOP = {"in", "on", "at", "near", "by", "with", "over", "under", "behind", "next", "beside", "inside",
                "outside", "along", "when", "while", "as", "because", "if", "who", "which", "that's", "please",
                "to", "you", "ok", "okay", "thanks", "like", "from", "there", "here", "too"}
_SIZE_COLOUR = set("""red blue green yellow black white grey gray brown orange pink purple big small large little tiny
    huge old new tall short parked moving walking running sitting standing wooden metal plastic silver dark light
    nearby those these same other""".split())
MIN_RADIUS, MAX_RADIUS = 0.3, 5.0  # m: a spoken distance outside is brought inside (and the reply says so)
_DISTANCE = re.compile(r"(\d+(?:\.\d+)?)\s*(m|metres|meters|metre|meter|feet|foot|ft)\b")


@dataclass
class Place:
    name: str
    xy: tuple[float, float]
    forms: list[str] = field(default_factory=list)  # name, aliases and synonyms, as words (`_form`)


@dataclass
class GoalMatch:
    place: str | None
    xy: tuple[float, float] | None
    score: float
    said: str  # the span that matched best
    runner_up: str | None = None


@dataclass
class ObjectMatch:
    object: str  # the words as spoken
    label: str | None  # COCO label, None if nothing matches
    score: float
    how: str  # "lexicon" | "similarity" | "none"


def _form(name: str) -> str:
    """A name as the words of a phrase read: "Ladies' room" and "second-hand shop" -> "ladies room",
    "second hand shop"."""
    return " ".join(words(name))


def _load_json(name: str) -> dict:
    return json.loads((DATA / name).read_text())


class Grounder:
    def __init__(self, embedder: Embedder, places: list[dict], *, use_lexicons: bool = True):
        self.embedder = embedder
        synonyms: dict[str, list[str]] = {}
        if use_lexicons:
            for group, table in _load_json("place_synonyms.json").items():
                if not group.startswith("_"):
                    for name, forms in table.items():
                        synonyms.setdefault(name.lower(), []).extend(forms)
        here = {p["name"].lower() for p in places}
        # Words that name a place this map does not have ("kitchen" on a campus): refused outright,
        # rather than grounded to the nearest-sounding place that is here.
        self.absent_forms = sorted({_form(f) for name, forms in synonyms.items() if name not in here
                                    for f in [name, *forms]}, key=len, reverse=True)
        self.places = []
        for p in places:
            forms = [p["name"], *p.get("aliases", []), *synonyms.get(p["name"].lower(), [])]
            self.places.append(Place(p["name"], tuple(p["xy"]), list(dict.fromkeys(map(_form, forms)))))
        self._forms = [(i, f) for i, p in enumerate(self.places) for f in p.forms]
        # Every way of naming a place, here or not, longest first: "bus stop" is not a "stop".
        self.place_forms = sorted({f for _, f in self._forms} | set(self.absent_forms), key=len, reverse=True)
        self._form_vecs = embedder.encode([f for _, f in self._forms]) if self._forms else np.zeros((0, 384))
        labels = _load_json("coco_synonyms.json") if use_lexicons else {}
        self.lexicon = {}  # word or phrase -> label
        for label in coco.LABELS:
            for form in [label, *labels.get(label, [])]:
                self.lexicon.setdefault(_form(form), label)
        self._label_forms = [(lab, f) for f, lab in self.lexicon.items()] or [(lab, lab) for lab in coco.LABELS]
        self._label_vecs = embedder.encode([f for _, f in self._label_forms])
        radius = _load_json("radius_words.json") if use_lexicons else {"far": ["far", "well clear", "wide berth"]}
        self.far_words = sorted(map(_form, radius["far"]), key=len, reverse=True)

    # -- goals -------------------------------------------------------------------------------------

    def goal_candidates(self, phrase: str) -> list[str]:
        toks = words(phrase)
        cands = []
        for i, w in enumerate(toks):
            if w in _DEST_PREPS and i + 1 < len(toks):
                span = toks[i + 1:]
                cut = next((j for j, x in enumerate(span) if x in ("to", "and", "so", "because", "then")), len(span))
                cands.append(span[:cut])
        cands.append([w for w in toks if w not in _GOAL_NOISE])
        out = []
        for c in cands:
            c = [w for w in c if w not in _DETERMINERS]
            text = " ".join(c)
            if text and text not in out:
                out.append(text)
        return out or [phrase.lower()]

    def places_named(self, phrase: str) -> list[str]:
        """The places of this map a phrase names word for word, in the order of their longest forms."""
        low = " " + " ".join(words(phrase)) + " "
        named = []
        for i, form in sorted(self._forms, key=lambda f: -len(f[1])):
            if f" {form} " in low:
                low = low.replace(f" {form} ", " | ")  # "post office" is not also an "office"
                named += [self.places[i].name] if self.places[i].name not in named else []
        return named

    def ground_goal(self, phrase: str) -> GoalMatch:
        if not self.places:
            return GoalMatch(None, None, 0.0, phrase)
        low = " " + " ".join(words(phrase)) + " "
        verbatim = [(len(f), i, f) for i, f in self._forms if f" {f} " in low]
        if verbatim:
            _, i, form = max(verbatim)
            after = low.split(f" {form} ", 1)[1].split()[:1]
            if after and after[0] in self.lexicon:  # "the school bus" is a bus, not the school
                return GoalMatch(None, None, 0.0, f"{form} {after[0]}")
            p = self.places[i]
            return GoalMatch(p.name, p.xy, 1.0, p.name)
        absent = next((f for f in self.absent_forms if f" {f} " in low), None)
        if absent is not None:
            return GoalMatch(None, None, 0.0, absent)
        cands = self.goal_candidates(phrase)
        sims = self.embedder.encode(cands) @ self._form_vecs.T  # (cands, forms)
        per_place = np.full(len(self.places), -1.0)
        best_span = [""] * len(self.places)
        for k, (i, _) in enumerate(self._forms):
            c = int(sims[:, k].argmax())
            if sims[c, k] > per_place[i]:
                per_place[i], best_span[i] = sims[c, k], cands[c]
        order = np.argsort(-per_place)
        top = int(order[0])
        runner = self.places[int(order[1])].name if len(order) > 1 else None
        score = float(per_place[top])
        if score < GOAL_THRESHOLD:
            return GoalMatch(None, None, score, best_span[top], self.places[top].name)
        return GoalMatch(self.places[top].name, self.places[top].xy, score, best_span[top], runner)

    # -- constraints -------------------------------------------------------------------------------

    def relation(self, phrase: str) -> tuple[str, int]:
        """The canonical relation and the index of the first word after its trigger."""
        low = " ".join(words(phrase))
        for trigger, canonical in _RELATIONS:
            m = re.search(rf"(?:^| ){re.escape(trigger)}(?: |$)", low)
            if m:
                return canonical, len(low[:m.end()].split())
        return "avoid", 0

    def lexicon_objects(self, toks: list[str]) -> list[tuple[str, str]]:
        """(object words, label) for every lexicon noun in the phrase, longest match first, with the
        determiners and adjectives said before it: "give the big dogs a wide berth" -> the big dogs."""
        found = []
        taken = [False] * len(toks)
        for n in (3, 2, 1):
            for i in range(len(toks) - n + 1):
                span = " ".join(toks[i:i + n])
                if not any(taken[i:i + n]) and span in self.lexicon:
                    for k in range(i, i + n):
                        taken[k] = True
                    start = i
                    while start > 0 and (toks[start - 1] in _SIZE_COLOUR or toks[start - 1] in _DETERMINERS) \
                            and not taken[start - 1] and toks[start - 1] != "of":
                        start -= 1
                    found.append((i, " ".join(toks[start:i + n]), self.lexicon[span]))
        return [(words_, label) for _, words_, label in sorted(found)]

    def relation_and_objects(self, phrase: str) -> tuple[str, list[str]]:
        """The relation and the object words of a constraint phrase, for objects the label lexicon
        does not know: the noun phrases after the relation's trigger."""
        toks = words(phrase)
        relation, start = self.relation(phrase)
        rest = toks[start:]
        for far in self.far_words:  # "stay far away from the kids": drop the distance words
            fw = far.split()
            if rest[:len(fw)] == fw:
                rest = rest[len(fw):]
        while rest and rest[0] in ("from", "of", "for", "to", "into", "with", "around", "out", "away"):
            rest = rest[1:]
        objects, cur = [], []
        for w in rest:
            if w in ("and", "or", "nor", "plus"):
                if cur:
                    objects.append(cur)
                cur = []
            elif w in _OBJECT_STOP or (w.endswith("ing") and cur and w not in self.lexicon):
                if cur:
                    objects.append(cur)
                cur = []
                if objects:  # a trailing "in the shop" / "running on the track" ends the object list
                    break
            else:
                cur.append(w)
        if cur:
            objects.append(cur)
        return relation, [" ".join(o) for o in objects if any(w not in _DETERMINERS for w in o)]

    def constraint_objects(self, phrase: str) -> tuple[str, list[ObjectMatch]]:
        """Relation and grounded objects of one constraint phrase."""
        relation, _ = self.relation(phrase)
        known = self.lexicon_objects(words(phrase))
        relation, objects = self.relation_and_objects(phrase)
        if not known:
            return relation, self.ground_objects(objects)
        # the lexicon's objects; any other the phrase lists ("the people and the puddles") is named,
        # ungrounded, so that the reply says it was ignored rather than lose it
        named = {w for obj, _ in known for w in obj.split()} - _DETERMINERS
        rest = [o for o in objects if not named & set(o.split())]
        return relation, [ObjectMatch(obj, label, 1.0, "lexicon") for obj, label in known] + \
            [ObjectMatch(o, None, 0.0, "none") for o in rest]

    def radius(self, phrase: str) -> tuple[float, float | None]:
        """(the zone's radius a in m, the distance said when a had to be brought into MIN-MAX_RADIUS)."""
        low = " " + " ".join(words(phrase)) + " "
        m = _DISTANCE.search(phrase.lower())
        if m:
            value = float(m.group(1)) * (0.3048 if m.group(2) in ("feet", "foot", "ft") else 1.0)
            a = float(np.clip(value, MIN_RADIUS, MAX_RADIUS))
            return a, (value if a != value else None)
        return (FAR_RADIUS if any(f" {f} " in low for f in self.far_words) else DEFAULT_RADIUS), None

    def ground_objects(self, objects: list[str]) -> list[ObjectMatch]:
        out: list[ObjectMatch | None] = []
        pending = []
        for obj in objects:
            toks = [w for w in obj.split() if w not in _DETERMINERS]
            label = None
            for n in (3, 2, 1):  # the longest lexicon entry, preferring the head (rightmost) noun
                for i in range(len(toks) - n, -1, -1):
                    if " ".join(toks[i:i + n]) in self.lexicon:
                        label = self.lexicon[" ".join(toks[i:i + n])]
                        break
                if label:
                    break
            if label:
                out.append(ObjectMatch(obj, label, 1.0, "lexicon"))
            else:
                out.append(None)
                pending.append((len(out) - 1, " ".join(w for w in toks if w not in _SIZE_COLOUR) or obj))
        if pending:
            sims = self.embedder.encode([p for _, p in pending]) @ self._label_vecs.T
            for (k, _text), row in zip(pending, sims):
                best_per_label: dict[str, float] = {}
                for (lab, _), s in zip(self._label_forms, row):
                    best_per_label[lab] = max(best_per_label.get(lab, -1.0), float(s))
                ranked = sorted(best_per_label.items(), key=lambda kv: -kv[1])
                (lab, s1), s2 = ranked[0], ranked[1][1] if len(ranked) > 1 else -1.0
                ok = s1 >= LABEL_THRESHOLD and s1 - s2 >= LABEL_MARGIN
                out[k] = ObjectMatch(objects[k], lab if ok else None, s1, "similarity" if ok else "none")
        return out
