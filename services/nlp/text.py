"""Tokens and phrases: how the nlp service reads a sentence."""

from __future__ import annotations

import re

WORD = re.compile(r"[a-z0-9]+(?:['’][a-z]+)?")


def words(text: str) -> list[str]:
    """Lower-case word tokens ("Don't" -> "don't")."""
    return [w.replace("’", "'") for w in WORD.findall(text.lower())]


# Where the paper splits a sentence: commas and conjunctions. Multi-word ones are matched first.
CONJUNCTIONS = [
    "and then", "and also", "but also", "and after that", "after that", "as well as",
    "and", "then", "but", "while", "whilst", "also", "plus", "afterwards",
    # "so" splits only where it begins a piece ("..., so go to the lab"): see split.py
]
PUNCTUATION = ",;.!?:"
