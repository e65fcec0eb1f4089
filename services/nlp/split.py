"""Splitting an instruction into phrases at commas and conjunctions, as the paper does.

    "go to the thrift shop to buy some water and watch out the table in the shop and you know,
     keep away from the people"
    -> ["go to the thrift shop to buy some water", "watch out the table in the shop", "you know",
        "keep away from the people"]

Two refinements. "and" (or a comma) that joins two objects of one verb does not split, so "watch
out the table and chairs" stays one constraint with two objects. The piece after such an "and" is a
bare noun phrase (no verb, no filler). And unpunctuated speech ("go to the toilet stay away from the
sink") splits before an imperative that cannot belong to the clause before it.
"""

from __future__ import annotations

import re

from services.nlp.text import CONJUNCTIONS, DISTANCE_UNITS, PUNCTUATION, SMALL_UNITS, is_number

# a number ("1.5 m", "1,000 m", "-5 m") is one token: its point is no full stop, its comma no pause
_TOKEN = re.compile(r"(?<![A-Za-z0-9])-?\d+(?:[.,]\d+)+|(?<![A-Za-z0-9])-\d+|[A-Za-z0-9]+(?:['’][A-Za-z]+)?|[^\sA-Za-z0-9]")
_CONJ = [c.split() for c in sorted(CONJUNCTIONS, key=lambda c: -len(c.split()))]

# Words that start a new clause rather than continue a list of objects.
_CLAUSE_STARTERS = {
    "go", "head", "walk", "move", "drive", "get", "come", "take", "bring", "make", "navigate", "proceed",
    "find", "return", "run", "roll", "travel", "keep", "stay", "avoid", "watch", "mind", "be", "don't",
    "do", "dont", "never", "give", "steer", "look", "try", "please", "you", "i", "we", "it", "that's",
    "thanks", "thank", "okay", "ok", "well", "um", "uh", "like", "robot", "hey", "now", "just", "then",
    "stop", "cancel", "avoiding", "keeping", "staying", "watching", "minding", "not", "no", "if",
    "when", "once", "after", "before", "let's", "lets", "can", "could", "would", "will", "need",
    "want", "i'd", "i'm", "careful", "pass", "turn", "follow", "use", "wait", "slow",
}


def _tokens(text: str) -> list[tuple[str, int, int]]:
    return [(m.group(0), m.start(), m.end()) for m in _TOKEN.finditer(text)]


def _is_word(tok: str) -> bool:
    return tok[0].isalnum() or tok[0] == "-" and tok[1:2].isdigit()


def _separates(toks: list[tuple[str, int, int]], i: int) -> bool:
    """Whether token i breaks phrases: punctuation and other symbols do ("(", "/", a spaced " - "); an
    apostrophe does not ("ladies' room"), nor a hyphen inside a word ("second-hand")."""
    tok, start, end = toks[i]
    if _is_word(tok) or tok in "'’":
        return False
    in_word = 0 < i < len(toks) - 1 and toks[i - 1][2] == start and toks[i + 1][1] == end
    return not (tok in "-‐" and in_word)


def _is_object_continuation(piece: list[str]) -> bool:
    """A piece like "chairs" or "the red bikes": no verb or filler at its start, and short."""
    return 0 < len(piece) <= 4 and piece[0] not in _CLAUSE_STARTERS


# Imperatives that begin a new clause in unpunctuated speech ("go to the toilet stay away from the
# sink"), unless the word before them belongs to the same clause ("can you go", "please keep").
_IMPERATIVES = {
    "avoid", "stay", "keep", "watch", "mind", "don't", "dont", "never", "steer", "give", "go", "head",
    "walk", "take", "move", "drive", "navigate", "proceed", "ignore", "leave", "roll", "be",
    "avoiding", "keeping", "staying", "steering", "watching", "minding", "without",  # "go to the cafe avoiding people"
}
_SAME_CLAUSE_BEFORE = {
    "to", "and", "or", "please", "pls", "plz", "kindly", "you", "you'd", "you'll", "i", "i'd", "we", "robot",
    "just", "now", "then", "also", "can", "could", "would", "will", "must", "should", "need", "gonna",
    "wanna", "let's", "lets", "me", "us", "don't", "dont", "not", "never", "always", "first", "quickly",
    "carefully", "slowly", "go", "come", "so", "hey", "buddy", "um", "uh", "okay", "ok", "well",
    "alright", "do", "did", "try", "it", "that", "there", "here", "away", "clear", "far", "safe",
}


def _split_run_on(sep: str, piece: list[int], lower: list[str]) -> list[tuple[str, list[int]]]:
    out = [(sep, [])]
    for j in piece:
        if lower[j] in _IMPERATIVES and len(out[-1][1]) >= 2 and lower[out[-1][1][-1]] not in _SAME_CLAUSE_BEFORE:
            out.append(("", []))  # no separator was spoken
        out[-1][1].append(j)
    return out


def _inside_a_number(lower: list[str], i: int) -> bool:
    """Whether the "and" at token i is part of a number: "a hundred and fifty", "two and a half
    metres", "a metre and a half" (not "the chairs and a half-open door")."""
    before, after = lower[i - 1] if i else "", lower[i + 1:i + 3]
    if before == "hundred" and after and is_number(after[0]):
        return True
    if before in DISTANCE_UNITS and len(after) == 2 and is_number(after[0]) and after[1] in SMALL_UNITS:
        return True  # "2 metres and 30 cm"
    return after == ["a", "half"] and (is_number(before) or before in DISTANCE_UNITS)


def split_phrases(text: str) -> list[str]:
    """The phrases of `text`, each a substring of it, in order; separators are dropped."""
    toks = _tokens(text)
    lower = [t[0].lower().replace("’", "'") for t in toks]
    pieces: list[tuple[str, list[int]]] = [("", [])]  # (separator before it, token indices)
    i = 0
    while i < len(toks):
        if _separates(toks, i):
            sep, i = lower[i], i + 1
        elif not _is_word(lower[i]):  # "second-hand", "ladies' room": part of the words
            i += 1
            continue
        else:
            match = next((c for c in _CONJ if lower[i:i + len(c)] == c), None)
            if match == ["and"] and _inside_a_number(lower, i):
                match = None
            if match is None:
                pieces[-1][1].append(i)
                i += 1
                continue
            sep, i = " ".join(match), i + len(match)
        if pieces[-1][1]:
            pieces.append((sep, []))
        else:  # ", and": one separator
            pieces[-1] = (f"{pieces[-1][0]} {sep}".strip(), [])
    pieces = [(sep, p[1:] if lower[p[0]] == "so" else p) for sep, p in pieces if p]  # "so, go" / "so go"
    pieces = [(sep, p) for sep, p in pieces if p]
    pieces = [q for sep, p in pieces for q in _split_run_on(sep, p, lower)]
    # Re-join lists of objects: "the table and chairs", "dogs, cats and bikes".
    merged: list[list[int]] = []
    for sep, piece in pieces:
        if sep in ("and", ",", ", and") and merged and _is_object_continuation([lower[j] for j in piece]):
            merged[-1] = merged[-1] + piece
        else:
            merged.append(piece)
    return [text[toks[p[0]][1]:toks[p[-1]][2]] for p in merged]
