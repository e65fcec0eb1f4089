"""What a phrase does beyond its label: stops, negations, take-backs, corrections, questions and talk.

The classifier says goal / constraint / uninformative; these rules read the words round it, so
that the robot never moves on an instruction that was stopped ("wait!"), negated ("you shouldn't go
to the cafe"), taken back ("go to the cafe, nah"), corrected ("the cafe, no, the library"), only
asked about ("should I go to the library?") or only told about ("I went to the library yesterday",
"I love dogs"). Each is a word list and a few lines, on purpose: they are the cases a person can
check by reading.
"""

from __future__ import annotations

import re

from services.nlp.text import is_number, words

STOP_WORDS = {"stop", "cancel", "halt", "abort", "freeze", "pause", "quit", "brake", "emergency", "whoa"}
STOP_PHRASES = ("never mind", "nevermind", "forget it", "that's enough", "thats enough", "don't move", "dont move",
                "hold on", "hold it", "hold up", "hang on", "stay here", "stay put", "stay where you are",
                "stand still", "far enough", "any further", "no further", "don't go any further",
                "dont go any further", "end task", "hold your horses")
# stops only said on their own: "wait!", "robot, wait a second", "no more" (not "no more than 2 m from them")
_STOP_ALONE = {"wait", "enough"}
_STOP_ALONE_PHRASES = ("no more", "don't go anywhere", "dont go anywhere")
_PAUSE_WORDS = {"a", "second", "sec", "moment", "minute", "here", "up", "please"}
LEAD_INS = {"please", "now", "just", "hey", "oh", "ok", "okay", "robot", "and", "so", "then", "no", "wait", "actually"}
# may come before the verb of a goal: "can you go to ...", "I'd like you to head to ..."
_PREAMBLE = {"can", "could", "would", "will", "you", "u", "kindly", "pls", "i", "i'd", "we", "want", "need", "to",
             "like", "let's", "lets"}
MOTION = {"go", "head", "take", "drive", "move", "walk", "come", "navigate", "bring", "get", "proceed", "travel",
          "run", "return", "find", "lead", "roll"}
_NEGATIONS = {"not", "never", "don't", "dont", "shouldn't", "shouldnt", "can't", "cant", "cannot", "won't", "wont",
              "wouldn't", "wouldnt", "mustn't", "mustnt", "didn't", "didnt", "avoid"}
_NO_GOAL = ("no need", "no reason", "no point", "no going", "anywhere except", "anywhere but", "anything but",
            "anything except", "anywhere other than")  # "no need to go to the library", "anywhere but the cafe"
# forbidding without a "not", said before the verb: "under no circumstances go to the cafe", "refrain
# from going to ...", "it's forbidden to go to ..." (not "go to the cafe where smoking is forbidden")
_FORBIDDING = ("no circumstances", "no longer", "refrain", "forbidden", "not allowed", "prohibited", "a mistake",
               "forget about", "forget going")  # "forget about going to the cafe"
# ... and these in the phrase before it (not "it is no longer raining, go to the cafe")
_FORBIDDING_ALONE = ("no circumstances", "refrain", "forbidden", "not allowed", "prohibited")
# said after the goal, these take the whole instruction back: "go to the cafe, just kidding"
_RETRACTIONS = ("just kidding", "only kidding", "kidding", "joking", "jk", "scratch that", "ignore that",
                "forget that", "disregard that", "take that back", "changed my mind", "second thought", "or not",
                "not really", "don't go there", "dont go there", "do not go there")
_HESITATIONS = {"no", "nah", "nope", "wait", "don't", "dont", "not", "disregard"}  # ending it: "go to the cafe, no"
# ... and these, ending what is said after the goal: "go to the lift, oh, don't bother"
_TAKE_BACK_ENDS = ("don't bother", "dont bother", "forget about it", "forget about that", "i'll go myself",
                   "ill go myself", "i'll do it myself")
_FILLERS = {"um", "uh", "hmm", "hm", "er", "erm", "oh", "well", "lol", "haha", "ok", "okay", "so", "please", "robot"}
CORRECTIONS = ("no", "wait", "sorry", "i mean", "actually", "rather", "instead", "make that", "make it the",
               "or rather")  # "make it the library"; not "make it quick past the fountain"
# a cue followed by these is no correction: "instead of the library", "wait at the fountain", "sorry to ask"
_NOT_AFTER_CUE = {"of", "than", "about", "for", "at", "to", "until", "till", "here", "there", "me", "need", "reason",
                  "one", "longer", "matter"}  # "no one at the cafe"
# a sentence opened by these asks, it does not ask for: "should I go to the library?" ("could you ...?" asks for)
_ASKING = {"should", "did", "does", "why", "how", "when", "have", "has", "was", "were", "am"}
_ASKING_WITH_MARK = {"what", "where", "who", "is", "are", "what's", "whats", "where's", "wheres", "who's", "whos"}
# ... only with a question mark ("what I want is ...")
_THING_DETERMINERS = {"the", "a", "an", "this", "that", "these", "those"}
_ROBOT = {"robot", "turtlebot", "bot", "robo", "machine"}  # the listener, named: "could the robot go to ...?"
_PRONOUNS = {"i", "you", "we", "they"}  # "do you know where the post office is"
# ... unless it asks for something: "is it possible to go to ...?", "how about going to ...?"
_REQUESTS = ("could", "can", "would", "will", "possible", "how about", "what about", "why don't you", "why not",
             "mind")


def is_stop(phrase: str, place_forms: list[str] = (), *, alone: bool = True) -> bool:
    """'stop', 'cancel that', 'never mind', 'hold on', 'wait!': end the task. A stop word anywhere
    counts ("stop moving", "please stop here"): stopping is the safe reading; only a place's own name
    does not ("go to the bus stop"). `alone`: whether "wait" said on its own stops (not after a goal:
    "go to the toilet and wait")."""
    low = " " + " ".join(words(phrase)) + " "
    if place_forms and is_stop(low, alone=alone):  # only then can a place's name be what looked like a stop
        for form in place_forms:
            low = low.replace(f" {form} ", " ")
    bare = [w for w in low.split() if w not in (LEAD_INS - {"no", "wait"}) | _PAUSE_WORDS]  # "robot, wait a sec"
    alone_words = set(bare) - {"no"}
    return (bool(STOP_WORDS & set(low.split())) or any(f" {p} " in low for p in STOP_PHRASES)
            or " ".join(bare) in _STOP_ALONE_PHRASES or alone and bool(alone_words) and alone_words <= _STOP_ALONE)


def stop_command(phrase: str, label: str, place_forms: list[str], *, alone: bool) -> bool:
    """Whether a phrase tells the robot to stop. In a phrase the classifier reads as a constraint the
    stop must open it ("don't go any further"): "avoid the people who stop suddenly" describes them."""
    if not is_stop(phrase, place_forms, alone=alone):
        return False
    ws = [w for w in words(phrase) if w not in LEAD_INS - {"wait"}]
    opens = any(ws[i] in STOP_WORDS or any(ws[i:i + len(p.split())] == p.split() for p in STOP_PHRASES)
                for i in range(min(2, len(ws))))
    return label != "constraint" or opens or set(ws) <= _STOP_ALONE | _PAUSE_WORDS | {"no"}


def negated(phrase: str) -> bool:
    """A goal said with a negation before its verb is no goal: "don't go to the library", "you
    shouldn't head to the lift", "no need to go to the kitchen"; one after it belongs to a constraint
    ("go to the cafe not near the bins")."""
    ws = words(phrase)
    verb = next((i for i, w in enumerate(ws) if w in MOTION), len(ws))
    low, before = " " + " ".join(ws) + " ", " " + " ".join(ws[:verb]) + " "
    return (bool(_NEGATIONS & set(ws[:verb + 2])) or any(f" {n} " in low for n in _NO_GOAL)  # also "go not to"
            or any(f" {n} " in before for n in _FORBIDDING))


def negated_motion(phrase: str) -> bool:
    """A motion said with a negation: "don't go to the library", "never head anywhere"."""
    return negated(phrase) and bool(MOTION & set(words(phrase)))


def opens_with_motion(phrase: str) -> bool:
    """"go to ...", "please head for ...", "can you go to ...": a phrase that opens with a verb of going."""
    ws = [w for w in words(phrase) if w not in LEAD_INS | _PREAMBLE]
    return bool(ws) and ws[0] in MOTION


_OUR_WAY = re.compile(r"\b(?:your|ur|the) (?:way|route) (?:to|2) (.+)")
SOMEWHERE = {"the", "a", "an"}  # "... to the moon" names somewhere; "... to your destination", "to it", "to pick up" no


def on_the_way_to(phrase: str) -> str:
    """The words after "your way to" in "avoid people on your way to the cafe": where a constraint
    phrase says the robot is going ("" when it says nothing of it: "on their way to", "find a way to
    avoid the dogs")."""
    m = _OUR_WAY.search(" ".join(words(phrase)))
    return m[1] if m else ""


def negates_next(text: str, before: str, says_more: bool, phrase: str) -> bool:
    """Whether the phrase said before a goal negates it: "don't you dare, go to the fountain", "do not,
    under any circumstances, go ...", "go anywhere but the cafe". One that `says_more` (a constraint
    with its relation, "don't hit anyone, go to the cafe", or a goal) does not, nor a stop ("never mind
    the library, head to the cafe")."""
    end = text.find(before) + len(before)
    gap = words(text[end:text.find(phrase, end)])
    if words(before)[-1:] in (["anywhere"], ["anything"]) and gap in (["but"], ["except"]):
        return True
    ws = words(before)
    low = " " + " ".join(ws) + " "
    forbids = (bool(_NEGATIONS & set(ws)) or any(f" {n} " in low for n in _FORBIDDING_ALONE)
               or " ".join(ws) in _FORBIDDING)  # "no longer, go to ..."
    return not says_more and forbids and not MOTION & set(ws) and not is_stop(before)


# A goal said on a condition, or for later, is not one to go to now: the robot cannot tell when it
# rains, and keeps no timetable ("if it rains go to the library", "go to the cafe tomorrow").
_CONDITIONS = {"if", "unless", "whenever", "once", "when"}  # "go to the garden when it stops raining"
_NOT_A_CONDITION = {("at", "once"), ("once", "more"), ("once", "again"), ("when", "ready")}  # "at once": now
# "when"/"once" on the robot's own going is no condition on the world: "text me when you've arrived",
# "slow down when there are people"
_ON_THE_WAY = {"you", "you've", "youve", "you're", "youre", "you'll", "we", "we've", "we're", "i", "i've", "there"}
# after an event rather than a clock or a place: "after the meeting, head to the library" ("after 5" is
# a time below; "after the fountain, turn left" is a place)
_AFTER_AN_EVENT = {"the", "my", "our", "your", "his", "her", "their"}
_CONDITIONS_BEFORE = ("in case", "in the event", "in an emergency")  # after a goal "in case" gives a reason
# ... unless it is only politeness: the listener's will or means ("if you can", "if you'd be so good",
# "if you don't mind", "it would please me if you went"), not what they see ("if you see Bob wave"),
# or the asking's ("if possible", "if it isn't too much bother", "if need be")
_YOU_POLITE = {"you'd", "you'll", "you're"}
_WILLING = {"can", "could", "would", "will", "might", "may", "don't", "dont", "do", "please", "like", "want", "wish",
            "have", "are", "were", "wouldn't", "mind", "care", "feel", "happen", "went", "came", "took", "headed",
            "drove", "walked"} | MOTION
_POLITE = ("possible", "ok", "okay", "alright", "all right", "too much", "no trouble", "not a problem", "convenient",
           "need be")
_LATER = ("later", "tomorrow", "tonight", "next week", "when i say", "when i tell you", "until i say", "in an hour",
          "in a while", "in a bit", "at noon", "at midday", "at midnight", "this afternoon", "this evening",
          "this morning", "half past", "quarter past", "after lunch", "after dinner", "after breakfast",
          "after work", "after class", "after school")
_CLOCK = {"am", "pm", "o'clock", "oclock"}  # "at 3 pm", "at five o'clock"
# "in 10 minutes", "in five mins", "in a couple of hours", "wait 5 minutes"; not "we have five minutes, go"
_SPAN = {"minutes", "minute", "mins", "min", "hours", "hour", "hrs", "hr"}
_SPAN_BEFORE = {"in", "wait", "within", "after"}
_SPAN_FILLERS = {"a", "an", "couple", "of", "few", "half", "and", "or", "to", "about", "around", "roughly", "the", "next",
                 "another", "for", "like", "maybe"}  # "in about 10 minutes", "wait for 5 minutes"; not "for 10 minutes"
# a clock's time: "at 3", "at five", "after 5pm", "at 7 30", "at a quarter to 5". "by" is a time to be
# there, not to set off: "I have to be at the school by nine, can we go" asks to go now
_AFTER_A_TIME = {"sharp", "today", "tonight", "please", "and", "then", "or", "so", "exactly", "in"} | MOTION | LEAD_INS | _CLOCK
_HOUR_WORDS = set("one two three four five six seven eight nine ten eleven twelve".split())


def _hour(w: str) -> bool:
    return w.isdigit() and int(w) <= 24 or w in _HOUR_WORDS or bool(re.fullmatch(r"\d{1,2}(?:am|pm)", w))


def _clock_time(ws: list[str]) -> str | None:
    """The clock time said in these words ("at 3", "at 5pm", "quarter to 5"), or None: "at 2 m",
    "at 42 main street", "at one of the tables" are none."""
    for i, w in enumerate(ws[:-1]):
        nxt, after = ws[i + 1], ws[i + 2:i + 3]
        if w in ("past", "to") and i and (ws[i - 1] in ("quarter", "half") or is_number(ws[i - 1])) and _hour(nxt):
            return " ".join(ws[i - 1:i + 2])  # "quarter to 5", "ten past three"
        if w == "at" and nxt == "half" and after and _hour(after[0]):
            return f"at half {after[0]}"  # "at half five"
        if (w in ("at", "after") and _hour(nxt) and (not after or after[0] in _AFTER_A_TIME or is_number(after[0]))
                and ws[max(i - 2, 0):i] != ["it", "is"] and (i == 0 or ws[i - 1] not in ("it's", "its"))):
            return f"{w} {nxt}"  # at its end, before a verb, or with its minutes ("at 7 30"); not "it's after five"
    return None


def opens_with_condition(phrase: str) -> bool:
    """"if it rains", "unless ...", "in case of fire": a phrase that is a condition, whatever its label."""
    ws = words(phrase)
    return bool(ws) and (ws[0] in _CONDITIONS or any(" ".join(ws).startswith(c) for c in _CONDITIONS_BEFORE))


def condition(before: str | None, phrase: str, place_forms: list[str] = ()) -> str | None:
    """The condition or the later time a goal phrase is said with (None: it is for now), from the
    phrase itself and the one said just before it: "if it rains", "unless it rains", "in case of fire",
    "tomorrow", "at 3 pm", "after the meeting"; not "if you can", "if possible", "when you arrive" or,
    with the map's `place_forms`, "after the fountain"."""
    said, goal = words(before or ""), words(phrase)
    ws = said + goal
    low = " " + " ".join(ws) + " "
    for i, w in enumerate(ws):
        before_w, after_w = ws[i - 1] if i else "", ws[i + 1] if i + 1 < len(ws) else ""
        if (before_w, w) in _NOT_A_CONDITION or (w, after_w) in _NOT_A_CONDITION:
            continue
        if w == "after" and ws[i + 1:i + 2] and ws[i + 1] in _AFTER_AN_EVENT and len(ws) > i + 2:
            after = " ".join(ws[i + 2:])
            if not any(after == f or after.startswith(f + " ") for f in place_forms):
                return " ".join(ws[i:i + 3])  # "after the meeting"
            continue
        if w in ("when", "once") and ws[i + 1:i + 2] and ws[i + 1] in _ON_THE_WAY:
            continue
        if w in _CONDITIONS:
            clause = " " + " ".join(ws[i + 1:i + 7]) + " "
            listener = ws[i + 1:i + 2] == ["you"] and ws[i + 2:i + 3] and ws[i + 2] in _WILLING
            if (ws[i + 1:i + 2] and not listener and ws[i + 1] not in _YOU_POLITE
                    and not any(f" {p} " in clause for p in _POLITE)):
                return " ".join(ws[i:len(said)] if i < len(said) else ws[i:i + 4])  # "if it rains"
    for c in _CONDITIONS_BEFORE:
        if f" {c} " in " " + " ".join(said + goal[:1]) + " ":
            return c
    for c in _LATER:
        if f" {c} " in low:
            return c
    for i, w in enumerate(ws[1:], 1):
        if w in _CLOCK and is_number(ws[i - 1]):
            return " ".join(ws[max(i - 2, 0):i + 1])
        if w in _SPAN:  # a span from now: "in 10 minutes", "in a couple of hours", "in half an hour"
            k = i - 1
            while k > 0 and (is_number(ws[k]) or ws[k] in _SPAN_FILLERS):
                k -= 1
            if k < i - 1 and ws[k] in _SPAN_BEFORE:
                return " ".join(ws[k:i + 1])
    return _clock_time(ws)


def _cue_ends(ws: list[str]) -> list[int]:
    """Where each correction cue of the words ends."""
    ends = []
    for i in range(len(ws)):
        for c in CORRECTIONS:
            n = len(c.split())
            if ws[i:i + n] == c.split() and not (i + n < len(ws) and ws[i + n] in _NOT_AFTER_CUE):
                ends.append(i + n)
    return ends


def after_correction(phrase: str) -> str | None:
    """The words after the last correction cue of a phrase ("go to the garden no wait the fountain":
    "the fountain"), or None if it has none."""
    ws = words(phrase)
    ends = _cue_ends(ws)
    return " ".join(ws[max(ends):]) if ends else None


def starts_with_correction(phrase: str) -> bool:
    """A phrase that opens with a correction cue: "no, the library", "actually go to the lift"."""
    ws = words(phrase)
    return any(end == len(c.split()) and ws[:end] == c.split() for end in _cue_ends(ws) for c in CORRECTIONS)


def taken_back(tail: list[str]) -> str | None:
    """The take-back in the words said after the goal's place, or None: "just kidding", "I changed my
    mind", or a last word that says no ("go to the cafe, no", "... no wait", "... uh nah")."""
    low = " " + " ".join(tail) + " "
    said = next((r for r in _RETRACTIONS if f" {r} " in low), None)
    if said:
        return said
    rest = [w for w in tail if w not in _FILLERS]
    end = next((r for r in _TAKE_BACK_ENDS if (" " + " ".join(rest)).endswith(" " + r)), None)
    if end:
        return end
    if rest and rest[-1] in _HESITATIONS and not (rest[-1] == "wait" and rest[-2:-1] == ["and"]):  # "and wait"
        return " ".join(rest[-2:]) if len(rest) > 1 and rest[-2] in _HESITATIONS else rest[-1]
    return None


def ends_with_take_back(ws: list[str]) -> bool:
    """Whether the words end on a take-back, but for fillers: "..., scratch that, (and) go to ..." does,
    "forget that person" does not."""
    rest = list(ws)
    while rest and rest[-1] in _FILLERS | {"and", "then", "now", "just", "instead"}:
        rest.pop()
    low = " " + " ".join(rest)
    return any(low.endswith(" " + r) for r in _RETRACTIONS)


def question(text: str, phrase: str) -> bool:
    """Whether the phrase lies in a sentence that asks rather than requests: "should I go to the
    library?", "how do I get to the bus stop", "is anyone at the playground?"; "could you go to the
    cafe?" is a request."""
    start = text.find(phrase)
    begin = max(text.rfind(c, 0, max(start, 0)) for c in ".!?") + 1
    ends = [e for e in (text.find(c, start + len(phrase)) for c in ".!?") if e >= 0]
    sentence = text[begin:min(ends) + 1 if ends else len(text)]
    ws = [w for w in words(sentence) if w not in LEAD_INS]
    if not ws:
        return False
    low = " " + " ".join(ws) + " "
    if ws[:2] in (["can", "i"], ["could", "i"], ["may", "i"]) and "you" not in ws:
        return True  # the speaker asks leave for themselves: "can I go to the library?"
    said = words(sentence)
    if (said[0] in ("can", "could", "will", "would") and said[1:2] and said[1] in _THING_DETERMINERS
            and not set(said[2:3]) & _ROBOT and "you" not in said and sentence.rstrip().endswith("?")):
        return True  # it asks about a thing, not the listener: "can the fountain sing?", "will the cafe be open?"
    why = ws[0] == "why" and not any(f" {r} " in low for r in ("why don't you", "why not"))
    if not why and any(f" {r} " in low for r in _REQUESTS):  # "why would you go there?" asks
        return False
    asks = ws[0] in _ASKING or (ws[0] == "do" and ws[1:2] and ws[1] in _PRONOUNS)
    return asks or (ws[0] in _ASKING_WITH_MARK and sentence.rstrip().endswith("?"))


# Telling, not asking: "I went to the library yesterday", "the bus stop is always crowded", "I love
# dogs". Said with any of _ASKS the same words ask after all: "I want to go to ...", "my destination
# is ...", "could you ...", "the library is where I need to go".
_WENT = {"went", "gone", "walked", "drove", "driven", "came", "ran", "headed", "travelled", "traveled", "returned",
         "visited", "goes", "walks", "drives", "comes", "runs"}  # a going told, not asked for
_OPINIONS = {"love", "loves", "loved", "like", "likes", "liked", "adore", "adores", "enjoy", "enjoys", "enjoyed"}
_DID = {"saw", "met", "bought", "ate", "lost", "dropped", "had"}  # "I bought a new bike"
_COPULAS = {"is", "are", "was", "were"}
_TELLING = _WENT | _OPINIONS | _DID | _COPULAS | {
    "isn't", "aren't", "wasn't", "weren't", "has", "been", "used", "looks", "looked", "seems", "gets", "opens",
    "opened", "closes", "closed", "broke", "serves", "works", "worked", "lives", "lived", "left"}
_ASKS = {"want", "wanna", "need", "needs", "please", "pls", "plz", "could", "can", "would", "will", "should", "must",
         "let's", "lets", "destination", "goal", "possible", "wondering", "appreciate", "better", "ought", "gotta",
         "i'd", "id"}
_ASKS_PHRASES = ("take me", "bring me", "get me", "have to", "has to", "got to", "time to")
# someone's own going, told: "I'm going to the library", "we're heading to the cafe", "she's walking
# to the fountain", "I'll go there myself"; not "you're" (said to the robot) and not "I'm going to need you to ..."
_BE = {"am", "i'm", "im", "we're", "they're", "he's", "she's", "is", "are", "be"}
_GOING = {"going", "heading", "walking", "driving", "travelling", "traveling", "gonna", "taking", "off"}
_BETWEEN = {"just", "also", "all", "both", "still", "now", "actually", "then", "only", "probably", "really", "soon"}
_OWN_PHRASES = ("on my way", "on our way", "about to go", "about to head", "take the bus", "take the train",
                "take a taxi")
_ON_ONES_OWN = {"myself", "ourselves", "alone"}
_FIRST_PERSON = {"i", "i'm", "im", "i'll", "ill", "we", "we're", "we'll", "i've", "we've", "i'd"}
# talk about things, said with no relation ("avoid", "keep away"): an opinion, a time past, or a
# quality ("dogs are cute"); "a bike is coming", "the corridor is full of people" are warnings
_TIME_PAST = ("yesterday", "ago", "last week", "last night", "last time", "last year", "this morning", "used to")
_DEGREE = {"so", "very", "really", "quite", "always", "a", "an", "the", "just", "too", "pretty", "super", "such", "all",
           "my", "our", "not"}
_PRESENCE = {"on", "in", "at", "behind", "ahead", "near", "by", "under", "over", "next", "around", "about", "here",
             "there", "everywhere", "nearby", "close", "full", "coming", "approaching", "up", "down", "out", "right",
             "left", "back", "off", "outside", "inside", "along", "across", "towards", "toward"}


def _asks(ws: list[str]) -> bool:
    low = " " + " ".join(ws) + " "
    if _ASKS & set(ws) or any(f" {p} " in low for p in _ASKS_PHRASES):
        return True
    if _ON_ONES_OWN & set(ws) and _FIRST_PERSON & set(ws):
        return False  # "I'll go to the garden myself"; not "go to the library alone"
    for i, w in enumerate(ws):
        if w in MOTION and i >= 2 and ws[i - 2:i] == ["you", "to"] or w in ("send", "sending") and ws[i + 1:i + 2] == ["you"]:
            return True  # "I'm going to ask you to go to ...", "we're going to send you to ..."
        if w in MOTION and (i == 0 or ws[i - 1] not in ("to", "gonna")) and not any(
                (" " + " ".join(ws[i:]) + " ").startswith(f" {p} ") for p in _OWN_PHRASES):
            return True  # "go to ...", "so head to ...", not "I used to go to ...", "I'll take the bus to ..."
        if (w in MOTION or w in _WENT) and i > 0 and ws[i - 1] == "you":
            return True  # "here is the plan, you go to ...", "I'd be glad if you went to ..."
    return False


_ALONG = ("follow me", "come with me", "come along", "let's go", "lets go", "lead the way", "meet me there")
_NOT_ALONG = {"needn't", "neednt", "nobody", "no", "without", "stop", "never", "not", "don't", "dont"}


def asks_along(phrase: str) -> bool:
    """Whether a phrase asks to go there, or to come along: "can you take me there", "follow me"."""
    ws = words(phrase)
    low = " " + " ".join(ws) + " "
    if _NOT_ALONG & set(ws):
        return False  # "you needn't follow me", "no one should come with me"
    return "there" in ws and _asks(ws) or any(f" {a} " in low for a in _ALONG)


def with_subject(phrase: str, before: str) -> str:
    """The phrase with the one said before it when that is only who speaks of their going: "I'm",
    split from "also going to the cafe"."""
    said = words(before)
    return f"{before} {phrase}" if said and set(said) <= _BE | _FIRST_PERSON | _BETWEEN else phrase


def tells(phrase: str) -> bool:
    """Whether a goal phrase tells something about a place rather than asks to go there: "I went to
    the library yesterday", "the bus stop is always crowded", "the people at the cafe are loud"."""
    ws = words(phrase)
    return bool(own_going(ws) or _TELLING & set(ws)) and not _asks(ws)


def own_going(ws: list[str]) -> bool:
    """Someone's own going told: "I'm (just) going to ...", "we're on our way to ...", "I'll go there myself"."""
    bare = [w for w in ws if w not in _BETWEEN]
    low = " " + " ".join(ws) + " "
    return (any(a in _BE and b in _GOING for a, b in zip(bare, bare[1:]))
            or bool(_FIRST_PERSON & set(ws)) and (bool(_ON_ONES_OWN & set(ws)) or any(f" {p} " in low for p in _OWN_PHRASES)))


WARNING_WORDS = {"careful", "carefully", "watch", "look", "mind", "beware", "caution", "danger", "warning", "alert"}


def small_talk(phrase: str) -> bool:
    """Whether a constraint phrase said with no relation is talk about things rather than a warning:
    "I love dogs", "the people here are so kind", "there was a car crash yesterday"; not "a bicycle is
    coming" or "there's a dog on your left"."""
    ws = words(phrase)
    if _asks(ws):
        return False
    low = " " + " ".join(ws) + " "
    if (_OPINIONS | _DID) & set(ws) or any(f" {t} " in low for t in _TIME_PAST):
        return True
    for i, w in enumerate(ws):
        existential = i > 0 and ws[i - 1] == "there" and (i == 1 or ws[i - 2] in LEAD_INS | _FILLERS)
        if w in _COPULAS and not existential:  # "there is a dog ..." says where one is
            rest = [x for x in ws[i + 1:] if x not in _DEGREE]
            if rest and not rest[0].endswith("ing") and rest[0] not in _PRESENCE:
                return True  # "... are cute", "... is the best", not "... is coming", "... are everywhere"
    return False
