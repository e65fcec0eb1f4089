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

import difflib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.nlp.embed import Embedder
from services.nlp.text import (BELOW_100, DISTANCE_UNITS, NUMBER_WORDS, SMALL_UNITS, english_vocabulary, number_value,
                               words)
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
# nouns that, said after a place's name, name another thing: "the school gym", "the post box", "the toilet paper"
_HEAD_NOUNS = set("""room box machine meter paper depot gym station shop store house hall building centre center desk
    door entrance lobby yard field court club bar park garage roof floor corner wall sign stand counter window gate
    tower supply truck van""".split())
# "'s" words that are no one's: "let's go to the cafe", "that's the library"
_NOT_POSSESSIVE = {"let's", "that's", "it's", "what's", "here's", "there's", "where's", "he's", "she's", "who's",
                   "how's", "one's"}
_POLITE_WORDS = {"please", "pls", "now", "then"}
# a relation's first word, said right after a place's name: "the cafe away from people"
_OPENS_A_RELATION = {"away", "avoid", "avoiding", "keep", "keeping", "stay", "staying", "steer", "steering", "clear",
                     "far", "mind", "minding", "careful", "watch", "watching", "without", "distance"}
_TO = {"to", "2", "towards", "toward", "into", "reach", "find", "visit", "for", "at"}  # before the place gone to
_BESIDE = {"next", "close", "near", "up", "due", "according"}  # "next to the thrift shop" is no destination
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
    ("gap from", "keep distance"), ("gap to", "keep distance"),
    ("steer clear of", "stay clear"), ("stay clear of", "stay clear"), ("keep clear of", "stay clear"),
    ("clear of", "stay clear"), ("stay away from", "keep away"), ("keep away from", "keep away"),
    ("keeping away from", "keep away"), ("staying away from", "keep away"), ("away from", "keep away"),
    ("far from", "keep away"), ("don't go near", "keep away"), ("dont go near", "keep away"),
    ("don't get close to", "keep away"), ("too close to", "keep away"), ("close to", "keep away"),
    ("watch out for", "watch out"), ("watch out", "watch out"), ("look out for", "watch out"),
    ("careful around", "be careful around"), ("careful with", "be careful around"), ("careful of", "be careful around"),
    ("care around", "be careful around"), ("mind the", "mind"), ("mind", "mind"), ("minding", "mind"), ("avoiding", "avoid"),
    ("avoid", "avoid"), ("around", "be careful around"), ("berth", "keep away"), ("room for", "keep away"),
    ("space", "keep away"), ("past", "avoid"), ("without", "avoid"), ("ignore", "avoid"), ("watch", "watch out"),
]
_OBJECT_STOP = {"in", "on", "at", "near", "by", "with", "over", "under", "behind", "next", "beside", "inside",
                "outside", "along", "when", "while", "as", "because", "if", "who", "which", "that's", "please",
                "to", "you", "ok", "okay", "thanks", "like", "from", "there", "here", "too"}
_INDEFINITE = {"anything", "everything", "something", "nothing"}  # the words "anyone", "everybody" are people
_SIZE_COLOUR = set("""red blue green yellow black white grey gray brown orange pink purple big small large little tiny
    huge old new tall short parked moving walking running sitting standing wooden metal plastic silver dark light
    nearby those these same other""".split())
MIN_RADIUS, MAX_RADIUS = 0.3, 5.0  # m: a spoken distance outside is brought inside (and the reply says so)
# a number as said or typed: "2", "1.5", "1,5" (a decimal comma), "1,000", "2.5e1", "-5" (read as 5);
# then the unit, after a space, nothing or a hyphen ("2 m", "2m", "a 2-metre gap"); a half said
# before or after the unit ("two and a half metres", "a metre and a half") adds half a unit
_NUMBER = r"(?P<digits>-?(?:\d{1,3}(?:,\d{3})+|\d+(?:,\d{1,2}(?!\d))?)(?:\.\d+)?(?:e[+-]?\d+)?)"
_HALF = r"\s+and\s+a\s+half"
# the smaller unit after a whole one, before what the distance is from: "one metre fifty from people"
# (cm), "five feet six away" (inches); not "2 m, 5 dogs"
_SUB_UNITS = {1.0: 0.01, 0.3048: 0.0254}  # what a bare number after metres, or feet, counts in
_SUB = (rf"(?:\s+and)?\s+(?:(?P<sub_d>\d{{1,2}})(?![\w.,])|(?P<sub_w>{BELOW_100})\b)"
        r"(?:\s*(?P<sub_u>cm|centimetres|centimeters|inches|inch|in)\b)?(?=\s*(?:from|away|off|clear|between|$|[,.;!?]))")
_DISTANCE = re.compile(
    r"(?<![\w.])(?:" + _NUMBER + rf"(?P<half_d>{_HALF})?(?:\s*|-)"
    rf"|\b(?P<word>{NUMBER_WORDS})(?P<half_w>{_HALF})?[\s-]+)"
    rf"(?P<unit>{'|'.join(sorted(DISTANCE_UNITS, key=len, reverse=True))})\b(?:(?P<half_u>{_HALF}\b)|{_SUB})?")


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
    nearest: str | None = None  # when no place is accepted: the one nearest in meaning, for a hint


@dataclass
class ObjectMatch:
    object: str  # the words as spoken
    label: str | None  # COCO label, None if nothing matches
    score: float
    how: str  # "lexicon" | "spelling" | "similarity" | "none"


def _same_word(w: str, f: str) -> bool:
    """Whether a spoken word is a form's word, whole, misspelt or cut short ("libary", "caf")."""
    return w == f or len(w) >= 3 and (f.startswith(w) or difflib.SequenceMatcher(None, w, f).ratio() >= 0.75)


def _fits(span: str, form: str) -> bool:
    """Whether a span found only by similarity says the place's form: every word of the form, and
    the span's head (its last word) is one of them. Close in meaning is not the same place: "the
    university" is not the "school", "the tea shop" not the "coffee shop", "the bus" not the "bus
    station", "office 204" not the "office"; "the main libary" is the library."""
    said = [w for w in span.split() if w not in _DETERMINERS]
    needed = [f for f in form.split() if f not in _DETERMINERS]
    return bool(said) and all(any(_same_word(w, f) for w in said) for f in needed) \
        and any(_same_word(said[-1], f) for f in needed)


def _by_first_word(forms) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for form in set(forms):
        if form:
            out.setdefault(form.split()[0], []).append(form)
    return out


# what a distance said in a phrase of its own may come with: "keep away from the tv, like a metre"
_DISTANCE_HEDGES = set("""like say about around roughly approximately some maybe at least or so ish please a good
    minimum min of keep stay give them it that away back off clear distance space""".split())


def says_distance(phrase: str) -> bool:
    return bool(_DISTANCE.search(phrase.lower()))


def bare_distance(phrase: str) -> bool:
    """Whether the phrase says a distance and nothing else ("like a metre", "at least 2 m please")."""
    low = phrase.lower()
    return says_distance(low) and all(w in _DISTANCE_HEDGES for w in words(_DISTANCE.sub(" ", low)))


def _no_distance(phrase: str) -> str:
    """A spoken distance said as the word "distance": "keep 2 m from people" -> "keep distance from
    people", so that it is read as a relation and not as an object."""
    return _DISTANCE.sub("distance", phrase.lower())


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
        self._here_by_first = _by_first_word(f for _, f in self._forms)
        self._any_by_first = _by_first_word(self.place_forms)
        self._form_vecs = embedder.encode([f for _, f in self._forms]) if self._forms else np.zeros((0, 384))
        labels = _load_json("coco_synonyms.json") if use_lexicons else {}
        self.lexicon = {}  # word or phrase -> label
        for label in coco.LABELS:
            for form in [label, *labels.get(label, [])]:
                self.lexicon.setdefault(_form(form), label)
        self._lexicon_words = [f for f in self.lexicon if " " not in f]
        # things no COCO label names: a similar label would put the zone round something else
        self.no_label = {_form(f) for f in _load_json("no_coco_label.json")["objects"]} if use_lexicons else set()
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

    @staticmethod
    def _spans(ws: list[str], forms: dict[str, list[str]]) -> list[tuple[int, int, str]]:
        """(start, end, form) of each place form said, longest forms first, none overlapping; `forms`
        by their first word (`_by_first_word`), so that one pass over the words finds them."""
        found = [(k, k + len(f.split()), f) for k, w in enumerate(ws) for f in forms.get(w, ())
                 if ws[k:k + len(f.split())] == f.split()]
        spans: list[tuple[int, int, str]] = []
        for k, end, form in sorted(found, key=lambda s: -len(s[2])):
            if not any(a < end and k < b for a, b, _ in spans):
                spans.append((k, end, form))
        return sorted(spans)

    def place_spans(self, ws: list[str]) -> list[tuple[int, int, str]]:
        """Where the words name a place, of this map or not."""
        return self._spans(ws, self._any_by_first)

    def _gone_to(self, ws: list[str], spans: list[tuple[int, int, str]], to=_TO) -> list[tuple[int, int, str]]:
        """The spans said right after "to" ("from the library to the cafe"), not "next to" one."""
        out = []
        for k, end, form in spans:
            j = k - 1
            while j >= 0 and ws[j] in _DETERMINERS:
                j -= 1
            if j >= 0 and ws[j] in to and not (j > 0 and ws[j - 1] in _BESIDE):
                out.append((k, end, form))
        return out

    def _destination(self, low: str, verbatim: list[tuple[int, int, str]]) -> tuple[int, int, str]:
        """Of the places a phrase names, the one it goes to: the first said after "to" ("from the
        library to the cafe", "the cafe next to the thrift shop", "the library via the fountain"),
        else the longest name ("the post office" is not the "office")."""
        ws = low.split()
        gone_to = self._gone_to(ws, self._spans(ws, _by_first_word(f for _, _, f in verbatim)))
        return next((v for v in verbatim if v[2] == gone_to[0][2]), max(verbatim)) if gone_to else max(verbatim)

    def opens_with_object_at(self, ws: list[str]) -> bool:
        """Whether the words open with an object the camera knows, said to be somewhere: "people at the
        cafe", "the dogs near the fountain"."""
        k = next((i for i, w in enumerate(ws) if w not in _DETERMINERS | _SIZE_COLOUR), len(ws))
        found = [o.split() for o, _ in self.lexicon_objects(ws)]
        first = next((o for o in found if ws[k:k + len(o)] == o), None)
        return first is not None and ws[k + len(first):k + len(first) + 1] in (["at"], ["in"], ["near"], ["by"],
                                                                              ["around"], ["outside"], ["inside"])

    def opens_with_place(self, phrase: str) -> bool:
        """Whether a phrase opens with the name of a place of this map and goes straight on to what to
        keep from: "the cafe away from people", "stairs, 1 m from people" (a goal and a constraint)."""
        ws = words(_no_distance(phrase))
        k = next((i for i, w in enumerate(ws) if w not in _DETERMINERS | _POLITE_WORDS), len(ws))
        end = next((b for a, b, _ in self._spans(ws, self._here_by_first) if a == k), None)
        rest = [w for w in ws[end:] if w not in _POLITE_WORDS] if end else []
        return bool(rest) and rest[0] in _OPENS_A_RELATION and bool(self.relation(" ".join(rest))[1])

    def names_destination(self, phrase: str, *, at: bool = True) -> bool:
        """Whether a phrase names a place of this map after "to": "go to the cafe away from people"
        (and after "at" unless not `at`: "mind the bus at the bus stop" goes nowhere)."""
        ws = words(phrase)
        return bool(self._gone_to(ws, self._spans(ws, self._here_by_first), _TO if at else _TO - {"at"}))

    def names_a_place(self, phrase: str, obj: ObjectMatch) -> bool:
        """Whether an object of a constraint is a place's name, of this map or not: "stay away from the
        library" (no zone round books), "mind the information desk". A label's own name is the object
        ("don't hit the toilet"), unless it is said only inside a longer place name ("avoid the bus
        stop") or inside the name of the place gone to ("go to the bus stop 5 feet from people" is no zone
        round buses); one said apart from the place is the object too ("the desk at the information desk")."""
        ws, ow = words(phrase), [w for w in words(obj.object) if w not in _DETERMINERS]
        if not ow or obj.label is None:
            return False
        spans = self.place_spans(ws)
        if any(w in (obj.label, obj.label + "s") for w in ow):
            gone = self._gone_to(ws, spans)
            spans = [s for s in spans if s in gone or s[1] - s[0] > len(ow)]
        said = [k for k in range(len(ws) - len(ow) + 1) if ws[k:k + len(ow)] == ow]
        return bool(said) and all(any(a <= k and k + len(ow) <= b for a, b, _ in spans) for k in said)

    def left_open(self, phrase: str) -> bool:
        """Whether a phrase that names several places leaves open which: "the cafe or the library",
        "cafe, library", "the cafe is next to the library", "the school library"."""
        ws = words(phrase)
        spans = self._spans(ws, self._here_by_first)
        if len({self.places[i].name for _, _, f in spans for i, g in self._forms if g == f}) < 2:
            return False
        between = [ws[a:b] for (_, a, _), (b, _, _) in zip(spans, spans[1:])]
        return (not self._gone_to(ws, spans) or "," in phrase
                or any(not w or {"or", "and"} & set(w) for w in between))

    def ground_goal(self, phrase: str) -> GoalMatch:
        if not self.places:
            return GoalMatch(None, None, 0.0, phrase)
        low = " " + " ".join(words(phrase)) + " "
        verbatim = [(len(f), i, f) for i, f in self._forms if f" {f} " in low]
        if verbatim:
            _, i, form = self._destination(low, verbatim)
            before, rest = low.split(f" {form} ", 1)  # what is said before and after the place's name
            whose = before.split()[-1:]
            if whose and whose[0].endswith("'s") and whose[0] not in _NOT_POSSESSIVE:
                return GoalMatch(None, None, 0.0, f"{whose[0]} {form}")  # "the dean's office": one of its own
            after = rest.split()[:1]
            if after and (after[0] in self.lexicon or after[0] in _HEAD_NOUNS
                          or after[0].isdigit() and not _DISTANCE.match(rest.strip())):
                # "the school bus" is no school, "office 204" no office building ("the cafe 2 m from people" is)
                return GoalMatch(None, None, 0.0, f"{form} {after[0]}")
            p = self.places[i]
            return GoalMatch(p.name, p.xy, 1.0, p.name)
        absent = next((f for f in self.absent_forms if f" {f} " in low), None)
        if absent is not None:
            return GoalMatch(None, None, 0.0, absent)
        cands = self.goal_candidates(phrase)
        sims = self.embedder.encode(cands) @ self._form_vecs.T  # (cands, forms)
        per_place = np.full(len(self.places), -1.0)
        best_span, best_form = [""] * len(self.places), [""] * len(self.places)
        for k, (i, form) in enumerate(self._forms):
            c = int(sims[:, k].argmax())
            if sims[c, k] > per_place[i]:
                per_place[i], best_span[i], best_form[i] = sims[c, k], cands[c], form
        top = int(np.argmax(per_place))
        score = float(per_place[top])
        if score < GOAL_THRESHOLD or not _fits(best_span[top], best_form[top]):
            return GoalMatch(None, None, score, best_span[top], self.places[top].name)
        return GoalMatch(self.places[top].name, self.places[top].xy, score, best_span[top])

    def spelt_like(self, said: str) -> str | None:
        """The place whose name `said` reads as a misspelling of ("fountian" -> fountain), or None.
        Only a hint for the reply: the robot does not move on a guess."""
        names = {f: self.places[i].name for i, f in self._forms}
        close = difflib.get_close_matches(_form(said), list(names), n=1, cutoff=0.8)
        return names[close[0]] if close else None

    # -- constraints -------------------------------------------------------------------------------

    def relation(self, phrase: str) -> tuple[str, int]:
        """The canonical relation and the index of the first word after its trigger (in the words
        of `_no_distance(phrase)`)."""
        low = " ".join(words(_no_distance(phrase)))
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
        toks = words(_no_distance(phrase))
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
            elif w in _OBJECT_STOP or (w.endswith("ing") and w not in self.lexicon
                                       and any(x not in _DETERMINERS for x in cur)):  # "the overflowing bins"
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
            said = m["digits"] or ""
            comma = said.replace(",", ".") if re.fullmatch(r"-?\d+,\d{1,2}", said) else said.replace(",", "")
            number = float(comma) if said else number_value(m["word"])
            if m["half_d"] or m["half_w"] or m["half_u"]:
                number = math.copysign(abs(number) + 0.5, number)
            value = number * DISTANCE_UNITS[m["unit"]]
            if sub := m["sub_d"] or m["sub_w"]:
                per = SMALL_UNITS[m["sub_u"]] if m["sub_u"] else _SUB_UNITS.get(DISTANCE_UNITS[m["unit"]], 0)
                value = math.copysign(abs(value) + (float(sub) if m["sub_d"] else number_value(sub)) * per, value)
            a = float(np.clip(abs(value), MIN_RADIUS, MAX_RADIUS))  # "-5 m": a stray sign, the larger zone is safer
            return a, (value if a != value else None)
        return (FAR_RADIUS if any(f" {f} " in low for f in self.far_words) else DEFAULT_RADIUS), None

    def _names_no_label(self, toks: list[str]) -> bool:
        """Whether the object words' head is a thing no COCO label names ("the overflowing bins")."""
        for n in (3, 2, 1):
            head = " ".join(toks[-n:]) if len(toks) >= n else ""
            if head and any(form in self.no_label for form in (head, head[:-1] if head.endswith("s") else "",
                                                               head[:-2] if head.endswith("es") else "")):
                return True
        return False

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
            if toks[-1:] and toks[-1] in _INDEFINITE:  # "don't hit anything": no one object (the laser sees them all)
                out.append(ObjectMatch(obj, None, 1.0, "indefinite"))
                continue
            if not label and self._names_no_label(toks):  # "the trash can": no zone round trucks
                out.append(ObjectMatch(obj, None, 1.0, "no label"))
                continue
            how = "lexicon" if label else "spelling"
            if not label:  # "peopel", "pedestrains": a lexicon word misspelt, before any similarity
                close = [difflib.get_close_matches(w, self._lexicon_words, n=1, cutoff=0.8) for w in toks
                         if len(w) >= 5 and w not in english_vocabulary()]
                label = next((self.lexicon[c[0]] for c in reversed(close) if c), None)  # the head noun first
            if label:
                out.append(ObjectMatch(obj, label, 1.0, how))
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
