"""Grounding: the Task's constraint labels pick the detections that are constraint objects."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.perception.grounding import constraint_labels, ground
from shared.messages import Constraint


@dataclass
class Det:
    label: str


def task_constraints():
    # what the nlp service makes of "keep away from the kids and the people, and avoid the desk"
    return [
        Constraint(id=0, phrase="keep away from the kids", object="the kids", label="person", radius=1.2),
        Constraint(id=1, phrase="stay clear of the people", object="the people", label="person", radius=0.8),
        Constraint(id=2, phrase="avoid the children", object="children", label="person", radius=1.0),
        Constraint(id=3, phrase="do not bump into the desk", object="the desk", label="dining table", radius=0.5),
    ]


def test_people_children_kids_ground_to_person_and_desk_to_dining_table():
    dets = [Det("person"), Det("chair"), Det("dining table"), Det("person"), Det("tv")]
    matched, unmatched = ground(task_constraints(), dets)
    pairs = [(c.id, dets.index(d) if d is not dets[3] else 3) for c, d in matched]
    assert pairs == [(0, 0), (0, 3), (1, 0), (1, 3), (2, 0), (2, 3), (3, 2)]
    assert [d.label for d in unmatched] == ["chair", "tv"]
    assert {c.radius for c, d in matched if d.label == "person"} == {1.2, 0.8, 1.0}


def test_no_constraints_or_nothing_seen_matches_nothing():
    dets = [Det("person")]
    assert ground([], dets) == ([], dets)
    assert ground(task_constraints(), []) == ([], [])
    matched, unmatched = ground(task_constraints()[3:], dets)
    assert matched == [] and unmatched == dets


def test_default_needs_equal_labels_and_the_embedding_fallback_is_opt_in():
    odd = [Constraint(id=7, phrase="avoid the sofa", object="the sofa", label="sofa", radius=0.6)]
    dets = [Det("couch"), Det("person")]
    # default: "sofa" is not a COCO label, no similarity given -> nothing grounded
    assert ground(odd, dets)[0] == []

    def fake_similarity(a, b):  # stands in for the sentence embedder
        table = {("the sofa", "couch"): 0.82, ("the sofa", "person"): 0.12}
        return np.array([[table[(x, y)] for y in b] for x in a])

    matched, unmatched = ground(odd, dets, similarity=fake_similarity, threshold=0.5)
    assert [(c.id, d.label) for c, d in matched] == [(7, "couch")]
    assert [d.label for d in unmatched] == ["person"]
    # a COCO label is always matched exactly, never by similarity
    exact = [Constraint(id=1, phrase="", object="the sofa", label="person", radius=1)]
    assert constraint_labels(exact, {"couch", "person"}, fake_similarity) == {1: {"person"}}
