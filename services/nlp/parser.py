"""Instruction -> Parse: split, classify each phrase, read what it does (speech.py: a stop, a negation,
a take-back, a correction, a question), ground the goal, parse the constraints.

`Parser.parse(text)` is pure (no zenoh, no task state): the service, `snhi parse` and the tests call it.
`TaskBook` turns parses into Task revisions: a goal starts a task, constraints alone add to it,
"stop" cancels it.
"""

from __future__ import annotations

import uuid
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from services.nlp import model, speech
from services.nlp.embed import Embedder
from services.nlp.ground import (GOAL_THRESHOLD, MAX_RADIUS, MIN_RADIUS, Grounder, ObjectMatch, bare_distance,
                                 says_distance)
from services.nlp.split import split_phrases
from services.nlp.text import english_vocabulary, plain, words
from shared import messages

PRONOUNS = {"them", "it", "they", "em", "'em"}  # an object that stands for one said before (`_referent`)
MAX_CHARS = 500  # longer input is refused, not truncated: a cut instruction could change its meaning
WEIGHTS = Path(__file__).resolve().parents[2] / "models" / "nlp" / "phrase_classifier.pt"

@dataclass
class PhraseResult:
    text: str
    label: str
    p: float
    probs: dict[str, float] = field(default_factory=dict)


@dataclass
class ConstraintResult:
    phrase: str
    object: str
    label: str | None
    relation: str
    radius: float
    how: str = ""


@dataclass
class Parse:
    text: str
    phrases: list[PhraseResult]
    goal: dict | None  # {"place", "xy", "score"}
    constraints: list[ConstraintResult]
    kind: str  # "task" | "followup" | "stop" | "none"
    reason: str = ""  # why nothing can be done, for the Status reply
    unknown_goal: str | None = None  # the goal words that matched no place
    known_places: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # what was said and not acted on, for the reply

    def to_json(self) -> dict:
        """The evaluation interface's shape (see the README), with what the service makes of it: the
        kind, why nothing can be done, and what was said and not acted on."""
        return {
            "phrases": [{"text": p.text, "label": p.label, "p": round(p.p, 4)} for p in self.phrases],
            "goal": self.goal,
            "constraints": [{"phrase": c.phrase, "object": c.object, "label": c.label, "relation": c.relation,
                             "radius": c.radius} for c in self.constraints],
            "kind": self.kind,
            "reason": self.reason,
            "notes": self.notes,
        }


class Parser:
    def __init__(self, places: list[dict], embedder: Embedder, weights: str | Path = WEIGHTS, *,
                 classifier: model.Classifier | None = None, use_lexicons: bool = True):
        if classifier is None and not Path(weights).exists():
            raise FileNotFoundError(f"no phrase classifier at {weights}: run `just train-nlp`")
        self.classifier = classifier or model.load(weights, embedder)
        self.grounder = Grounder(embedder, places, use_lexicons=use_lexicons)
        self._english = english_vocabulary()

    def classify(self, phrases: list[str]) -> list[PhraseResult]:
        return [PhraseResult(t, lab, probs[lab], probs) for t, (lab, probs, _) in
                zip(phrases, self.classifier.predict(phrases))]

    def parse(self, text: str) -> Parse:
        text = plain(text).strip()
        known = [p.name for p in self.grounder.places]
        if not text:
            return Parse(text, [], None, [], "none", "empty instruction", known_places=known)
        if len(text) > MAX_CHARS:
            return Parse(text[:80] + "...", [], None, [], "none",
                         f"instruction too long ({len(text)} characters, at most {MAX_CHARS})", known_places=known)
        toks = words(text)
        if not toks or sum(w in self._english for w in toks) < 0.5 * len(toks) and not speech.is_stop(text):
            return Parse(text, [], None, [], "none", "not understood: this does not look like English",
                         known_places=known)
        phrase_texts = split_phrases(text)
        phrases = self.classify(phrase_texts)
        stops = [i for i, p in enumerate(phrases) if speech.stop_command(
            p.text, p.label, self.grounder.place_forms, alone=not any(q.label == "goal" for q in phrases[:i]))]
        for i in stops:
            phrases[i].label = "uninformative"  # a stop is neither a goal nor a constraint
        notes = []
        goals = []
        later, carried = "", ""  # a goal said on a condition or for later: what is said with it is for then too
        for i, p in enumerate(phrases):
            if p.label == "goal" and self._reads_as_constraint(p):
                p.label = "constraint"  # "minding the coffee tables as you go": no place, an object to mind
            if p.label in ("goal", "constraint") and speech.question(text, p.text):
                notes.append(f"ignored {p.text!r}: a question, not a request")
                p.label = "uninformative"
            elif p.label == "goal" and (speech.negated(p.text) or i > 0 and speech.negates_next(
                    text, phrases[i - 1].text, self._says_more(phrases[i - 1]), p.text)):
                notes.append(f"ignored {p.text!r}: a goal said with a negation")
            elif p.label == "uninformative" and i not in stops and speech.negated_motion(p.text):
                notes.append(f"ignored {p.text!r}: a goal said with a negation")
            elif p.label == "goal" and speech.tells(told := speech.with_subject(p.text, phrases[i - 1].text if i else ""))\
                    and not self._asked_after(text, told, phrases[i + 1:]):
                notes.append(f"ignored {p.text!r}: it tells about a place, it does not ask to go there")
            elif (p.label == "goal" or p.label == "constraint" and self._also_a_goal(p)) and (
                    when := speech.condition(phrases[i - 1].text if i and (
                    phrases[i - 1].label == "uninformative" or speech.opens_with_condition(phrases[i - 1].text))
                    else None, p.text, self.grounder.place_forms) or ("" if "now" in words(p.text) else carried)):
                # ... the same for one said with a constraint: "avoid people on your way to the cafe tomorrow"
                notes.append(f"ignored {p.text!r}: a goal said for when {when!r}: I go now or not at all, "
                             "so say it when it is time")
                later = f"{p.text!r} is for when {when!r}: I go now or not at all, so say it when it is time"
                carried = when  # a goal said after it is for then too: "at 3 go to the cafe, then the library"
            elif p.label == "goal" or p.label == "constraint" and self._also_a_goal(p):
                goals.append((i, p))
        goal, unknown, hint, at, doubt = None, None, "", -1, ""
        corrections: set[int] = set()  # the phrases that name the place meant
        if goals:
            at, g, doubt = self._goal_phrase(text, goals, phrases)
            named = self.grounder.places_named(g.text)
            # a correction names the place meant: "go to the cafe, no, the library", "the garden no wait the fountain"
            said = g.label == "constraint" and speech.on_the_way_to(g.text) or g.text  # "... on your way to the cafe"
            for p in [g] + phrases[at + 1:]:
                rest = speech.after_correction(p.text) if p is g or p.label == "uninformative" or (
                    p.label == "constraint" and speech.starts_with_correction(p.text)) else None  # "I mean the lift"
                if rest and len(self.grounder.places_named(rest)) == 1:
                    said, named = rest, self.grounder.places_named(rest)
                    corrections.add(id(p))
            m = self.grounder.ground_goal(said)
            if not doubt and len(named) > 1 and self.grounder.left_open(said):  # "the cafe or the library"
                doubt = f"which place? {g.text!r} names {' and '.join(named)}: say one"
            back = speech.taken_back(self._after_goal(text, phrases, at, m.said))
            if not doubt and back:
                doubt = f"taken back: {back!r}"
            if not doubt and m.place is None:
                unknown = m.said
                if m.score >= GOAL_THRESHOLD and m.nearest:  # close in meaning, and not said: a hint, no move
                    hint = f" (the nearest in meaning is the {m.nearest}: say its name to go there)"
                elif spelt := self.grounder.spelt_like(m.said):
                    hint = f" (did you mean the {spelt}? say its name to go there)"
            elif not doubt:
                goal = {"place": m.place, "xy": [float(m.xy[0]), float(m.xy[1])], "score": round(m.score, 4)}
        constraints = []
        for i, p in enumerate(phrases):
            if bare_distance(p.text):  # the distance of the constraint before it, or of nothing
                if not (i and constraints and constraints[-1].phrase in phrases[i - 1].text):
                    notes.append(f"ignored {p.text!r}: a distance, and nothing said before it to keep it from")
                continue
            if p.label == "constraint" and id(p) not in corrections:
                phrase = p.text
            elif goal is not None and i == at and (tail := self._constraint_after_place(p.text)):
                phrase = tail  # "go to the fountain making sure you don't hit anyone"
            else:
                continue
            relation, matches = self.grounder.constraint_objects(phrase)
            for k, om in enumerate(matches):
                if om.object in PRONOUNS:
                    matches[k] = self._referent(text, phrase, om)
                    if matches[k].label is None:
                        notes.append(f"ignored {om.object!r}: it names nothing said before it")
            matches = [om for om in matches if om.label or om.object not in PRONOUNS]
            if not any(om.label for om in matches) and speech.negated_motion(phrase):
                # "don't go to the library", read as a constraint: no object of it is one the camera
                # knows, so it is the negated goal it looks like ("don't go near the people" grounds)
                notes.append(f"ignored {phrase!r}: a goal said with a negation")
                continue
            said_relation = bool(self.grounder.relation(phrase)[1])  # "avoid", "keep away", ...
            if not any(om.label for om in matches) and not said_relation:
                # no "avoid" or "keep away" and nothing the camera knows: "vai al bar" is no constraint
                notes.append(f"{phrase!r} names no place and nothing to avoid")
                continue
            if not said_relation and speech.small_talk(phrase):
                notes.append(f"ignored {phrase!r}: it tells about {matches[0].object if matches else 'something'}, "
                             "it does not ask to keep away")  # "I love dogs"
                continue
            if not said_relation and self._tells_where(text, phrase, phrases):
                notes.append(f"ignored {phrase!r}: it tells where {matches[0].object if matches else 'something'} "
                             "is, it does not ask to keep away")  # "there's a cat sleeping in the garden"
                continue
            if not matches:  # said, and lost without a word in the reply ("watch out!" asks no zone)
                notes.append(f"ignored {phrase!r}: it names nothing to keep away from")
                continue
            for om in [om for om in matches if self.grounder.names_a_place(phrase, om)]:
                notes.append(f"ignored {om.object!r}: a place, not an object the camera can see")
                matches.remove(om)  # "stay away from the library" is no zone round books
            radius, said = self.grounder.radius(
                phrases[i + 1].text if i + 1 < len(phrases) and bare_distance(phrases[i + 1].text)
                and not says_distance(phrase) else phrase)  # "keep away from the tv, like a metre"
            if said is not None:
                notes.append(f"{said:g} m said, {radius:g} m kept (a zone is {MIN_RADIUS:g} to {MAX_RADIUS:g} m)")
            for om in matches:
                constraints.append(ConstraintResult(phrase, om.object, om.label, relation, radius, om.how))
        if goal is not None and not any(i > at for i in stops):  # "stop, go to the kitchen instead": a new task
            kind, reason = "task", ""
        elif stops:  # "go to the cafe... no, stop!", and "stop, go to the moon": stop
            kind, reason = "stop", ""
        elif doubt:
            kind, reason = "none", f"not acted on: {doubt}"
        elif later and goal is None:  # "go to the cafe tomorrow and avoid people" adds no zone to today's task
            kind, reason = "none", f"not acted on: {later}"
        elif unknown is not None:
            kind, reason = "none", f"unknown goal {unknown!r}{hint}: known places are {', '.join(known)}"
        elif constraints:
            kind, reason = "followup", ""
        elif notes:
            kind, reason = "none", f"not understood: {'; '.join(notes)}"
        else:
            kind, reason = "none", f"not understood: no goal or constraint in {text!r}"
        return Parse(text, phrases, goal, constraints, kind, reason, unknown, known, notes)

    def _tells_where(self, text: str, phrase: str, phrases: list[PhraseResult]) -> bool:
        """Whether a constraint phrase with no relation says where things are, at a place of the map,
        with nothing in the instruction that warns or asks for room: "lots of potted plants in the rest
        region", "someone left a suitcase in the hall"; not "there's a dog on your left" (here and now),
        nor "careful, there are dogs at the garden" or "there are people at the cafe, avoid them"."""
        if not self.grounder.places_named(phrase) or speech.WARNING_WORDS & set(words(text)):
            return False
        return not any(self.grounder.relation(q.text)[1] for q in phrases if q.text != phrase)

    def _referent(self, text: str, phrase: str, pronoun: ObjectMatch) -> ObjectMatch:
        """What "them" or "it" stands for: the last object the instruction named before it, outside
        the places' names ("there are dogs at the garden, avoid them", "see the dog? keep away from
        it"); with none, nothing ("avoid them" alone is not "people")."""
        ws = words(phrase)
        at = len(ws) - 1 - ws[::-1].index(pronoun.object)
        before = words(text[:max(text.find(phrase), 0)]) + ws[:at]
        spans = self.grounder.place_spans(before)
        outside = [w for k, w in enumerate(before) if not any(a <= k < b for a, b, _ in spans)]
        named = self.grounder.lexicon_objects(outside)
        return ObjectMatch(pronoun.object, named[-1][1], 1.0, "referent") if named else \
            ObjectMatch(pronoun.object, None, 0.0, "none")

    def _constraint_after_place(self, phrase: str) -> str | None:
        """The words after the place of a goal phrase, where they say what to avoid: "go to the
        fountain making sure you don't hit anyone" -> "making sure you don't hit anyone"."""
        g, ws = self.grounder, words(phrase)
        spans = g.place_spans(ws)
        tail = ws[spans[-1][1]:] if spans else []
        return " ".join(tail) if tail and g.relation(" ".join(tail))[1] and g.lexicon_objects(tail) else None

    def _also_a_goal(self, p: PhraseResult) -> bool:
        """A constraint phrase that says where to go as well: "go to the cafe away from people", "avoid
        people on your way to the cafe", "the cafe away from people"."""
        g = self.grounder
        if g.opens_with_place(p.text):
            return True
        # on the way to somewhere, on the map or not ("... on your way to the moon" is an unknown goal;
        # "... on your way to your destination" names nowhere new)
        to = speech.on_the_way_to(p.text)
        on_the_way = bool(to) and (bool(g.places_named(to)) or to.split()[0] in speech.SOMEWHERE) and \
            not speech.tells(p.text) and bool(g.relation(p.text)[1])
        return on_the_way or g.names_destination(p.text) and speech.opens_with_motion(p.text)

    def _reads_as_constraint(self, p: PhraseResult) -> bool:
        """A goal phrase with an object after a relation, that names no place gone to and no place
        before the relation: a constraint ("minding the coffee tables", "mind the bus at the bus stop";
        not "the cafe away from people"). So is one that says where an object is ("people at the cafe")."""
        g = self.grounder
        ws, (_, after) = words(p.text), g.relation(p.text)
        if g.opens_with_object_at(ws):
            return True
        if not after or not g.lexicon_objects(ws):
            return False
        if not g.places_named(p.text):
            return not g.names_destination(p.text)
        return not g.names_destination(p.text, at=False) and min(
            (a for a, _, _ in g.place_spans(ws)), default=after) >= after

    def _asked_after(self, text: str, told: str, later: list[PhraseResult]) -> bool:
        """Whether someone's own going, told, is followed by a plain request to go along there, to the
        one place it names: "I'm going to the library, can you take me there", "..., follow me" (not
        "the cafe is next to the school, go there", nor "..., never go there", "..., go there later")."""
        if not (speech.own_going(words(told)) and len(self.grounder.places_named(told)) == 1):
            return False
        return any(q.label != "constraint" and speech.asks_along(q.text) and not self.grounder.places_named(q.text)
                   and not (speech.negated(q.text) or speech.negated_motion(q.text) or speech.question(text, q.text)
                            or speech.condition(None, q.text, self.grounder.place_forms)) for q in later)

    def _says_more(self, p: PhraseResult) -> bool:
        """A goal, a constraint with its relation ("don't hit anyone") or a phrase naming a place: more than
        a bare negation."""
        return (p.label == "goal" or p.label == "constraint" and bool(self.grounder.relation(p.text)[1])
                or bool(self.grounder.places_named(p.text)))  # "don't cut through the playground, head to ..."

    def _goal_phrase(self, text: str, goals: list[tuple[int, PhraseResult]], phrases: list[PhraseResult]
                     ) -> tuple[int, PhraseResult, str]:
        """The goal phrase to act on, its index, and a doubt that keeps the robot still ("" if none).
        Phrases read as goals that name no place give way to one that does ("Destination: the lift"),
        and those that only resemble a place to one that names it ("pass close to the tables but go to
        the cafe"); a goal after a correction replaces the one before ("go to the cafe, no, go to the
        library"); two goals for two places otherwise are one too many."""
        match = {i: self.grounder.ground_goal(p.text) for i, p in goals}
        place = {i: m.place for i, m in match.items()}
        rank = {i: 0 if m.place is None else 1 if m.score < 1.0 else 2 for i, m in match.items()}
        best = max(rank.values())
        placed = [(i, p) for i, p in goals if best and rank[i] == best] or [max(goals, key=lambda ip: ip[1].p)]
        at, g = placed[0]
        for i, p in placed[1:]:
            if place[i] == place[at]:  # said twice
                continue
            if not speech.starts_with_correction(p.text) and not (
                    phrases[i - 1].label == "uninformative" and speech.after_correction(phrases[i - 1].text) == ""
                    or self._taken_back_between(text, g.text, p.text)):
                return at, g, f"two goals, {g.text!r} and {p.text!r}: one at a time"
            at, g = i, p
        return at, g, ""

    def _taken_back_between(self, text: str, first: str, second: str) -> bool:
        """Whether the first goal is taken back before the second is said: "go to the cafe, scratch that,
        go to the library" goes to the library."""
        start = text.find(first)
        ws = words(text[start:text.find(second, start + len(first))])
        spans = self.grounder.place_spans(ws)
        return bool(spans) and speech.ends_with_take_back(ws[spans[0][1]:])

    def _after_goal(self, text: str, phrases: list[PhraseResult], at: int, said: str) -> list[str]:
        """The words said after the goal's place (or after the goal phrase, if no place is named in it),
        for a take-back: "go to the cafe just kidding", "go to the library, no wait", and "go to the
        cafe, just kidding, and avoid the library" (after the first place said, not the last)."""
        start = text.find(phrases[at].text)
        ws = words(text[start:])  # the words between the phrases too: "go to the toilet and wait"
        sw = words(said)
        ends = [end for _, end, _ in self.grounder.place_spans(ws)]
        ends += [i + len(sw) for i in range(len(ws)) if sw and ws[i:i + len(sw)] == sw]
        return ws[min(ends):] if ends else words(text[start + len(phrases[at].text):])


def load_places(map_arg: str) -> list[dict]:
    """Places of a semantic map: a places JSON file (the minimal form loads on its own) or a world name."""
    from shared.world import load_semantic_map, load_world

    path = Path(map_arg)
    semantic = load_semantic_map(path) if path.suffix == ".json" or path.is_file() else load_world(map_arg).semantic
    return [{"name": p.name, "xy": list(p.xy), "aliases": list(p.aliases)} for p in semantic.places]


class TaskBook:
    """The running task and its revisions. One per robot."""

    def __init__(self):
        self.task: messages.Task | None = None
        self.over = False  # the navigator said the task ended (arrived, failed): no follow-up revives it

    def navigator_said(self, st: messages.Status) -> None:
        """The navigator's word on the task: once it has arrived or failed, a follow-up ("keep away from
        people") is no reason to drive again, and a refusal does not say "the current task goes on"."""
        if st.node == "onboard" and self.task is not None and st.task_id == self.task.task_id:
            if st.state in (messages.State.ARRIVED, messages.State.FAILED):
                self.over = True
            elif st.state in (messages.State.PLANNING, messages.State.NAVIGATING, messages.State.BLOCKED):
                self.over = False  # a revision that crossed the end's word drives it again

    def apply(self, parse: Parse, instruction: messages.Instruction,
              detector: messages.DetectorInfo | None = None) -> tuple[messages.Task | None, messages.Status]:
        """The Task to publish (None if nothing changes) and the Status reply for this instruction.

        `detector`: what perception can detect; a constraint on anything else is left out, with a note,
        as one on an object no COCO label names. None (no perception answered) checks nothing."""
        def status(state, reason, task_id=""):
            return messages.Status(node="nlp", state=state, reason=reason, task_id=task_id,
                                   instruction_id=instruction.id)

        grounded = [c for c in parse.constraints if c.label]
        dropped = [c.object for c in parse.constraints if not c.label]
        note = f"; ignored {', '.join(repr(d) for d in dropped)}: not an object the camera can recognise" if dropped else ""
        if detector is not None and (blind := [c for c in grounded if c.label not in detector.labels]):
            grounded = [c for c in grounded if c.label in detector.labels]
            note += (f"; ignored {', '.join(f'{c.object!r} ({c.label})' for c in blind)}: perception's "
                     f"{detector.model} model cannot detect {'it' if len(blind) == 1 else 'them'} "
                     f"(it detects {', '.join(detector.labels)})")
        note += "".join(f"; {n}" for n in parse.notes if parse.kind != "none")
        if parse.kind == "stop":
            if self.task is None or self.over:  # we may have restarted while the robot drives: cancel whatever runs
                cancel = messages.Task(task_id="", revision=0, goal_place="", goal_xy=[], active=False,
                                       instruction=parse.text, instruction_id=instruction.id)
                return cancel, status(messages.State.IDLE, "stopped")
            self.task = _revise(self.task, active=False, instruction=instruction)
            return self.task, status(messages.State.IDLE, "task cancelled", self.task.task_id)
        if parse.kind == "task":
            self.over = False
            self.task = messages.Task(
                task_id=uuid.uuid4().hex[:8], revision=1, goal_place=parse.goal["place"], goal_xy=parse.goal["xy"],
                constraints=_merge([], grounded), instruction=parse.text, instruction_id=instruction.id)
            reason = f"goal {parse.goal['place']}, {_zones(self.task.constraints) or 'no constraints'}{note}"
            return self.task, status(messages.State.PLANNING, reason, self.task.task_id)
        running = self.task is not None and self.task.active and not self.over
        if parse.kind == "followup":
            if not running:
                return None, status(messages.State.FAILED, "no task is running: say where to go first")
            if not grounded:
                return None, status(messages.State.FAILED, f"no constraint could be grounded{note}", self.task.task_id)
            merged = _merge(self.task.constraints, grounded)
            if merged == self.task.constraints:
                return None, status(messages.State.FAILED, f"nothing new: those constraints are set already{note}; "
                                    "the current task goes on", self.task.task_id)
            old = self.task.constraints
            widened = sum(a != b for a, b in zip(merged, old))
            said = f"now {_zones(merged)}" + (f" (widened {widened})" if widened else "")
            self.task = _revise(self.task, instruction=instruction, constraints=merged)
            return self.task, status(messages.State.PLANNING, said + note, self.task.task_id)
        return None, status(messages.State.FAILED, parse.reason + ("; the current task goes on" if running else ""),
                            self.task.task_id if running else "")


def _zones(constraints) -> str:
    """What the robot will keep away from, as the reply says it: the label the camera looks for and
    the words said, so that a label that is not what was meant shows ("keep 0.8 m from person ('the
    kids')")."""
    return "; ".join(f"keep {c.radius:g} m from {c.label} ({c.object!r})" for c in constraints)


def _merge(constraints: list[messages.Constraint], results: list[ConstraintResult]) -> list[messages.Constraint]:
    """The constraints with the new ones added; one already set for the same label is kept once, with
    the larger radius: each becomes one zone round every object of its label, whatever the words
    ("avoid people", then "keep away from people", is one constraint)."""
    out = list(constraints)
    for c in results:
        same = next((k for k, e in enumerate(out) if e.label == c.label), None)
        if same is None:
            out.append(messages.Constraint(id=len(out), phrase=c.phrase, object=c.object, label=c.label,
                                           relation=c.relation, radius=c.radius))
        elif c.radius > out[same].radius:
            out[same] = replace(out[same], phrase=c.phrase, radius=c.radius)
    return out


def _revise(task: messages.Task, instruction: messages.Instruction, **changes) -> messages.Task:
    fields = asdict(task)
    fields["constraints"] = task.constraints
    fields.update(changes, revision=task.revision + 1, instruction=instruction.text,
                  instruction_id=instruction.id, stamp=messages.now())
    return messages.Task(**fields)
