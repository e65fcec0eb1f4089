"""The nlp half of the paper: splitting, the classifier, grounding, task revisions, the service."""

from __future__ import annotations

import json
import subprocess
import sys
import uuid

import pytest
import torch

from services.nlp import model
from services.nlp.embed import shared_embedder
from services.nlp.parser import MAX_CHARS, Parser, TaskBook, load_places
from services.nlp.split import split_phrases
from shared import keys, messages
from tests.conftest import ROOT, output, snhi_cmd, stop, wait_until

PAPER_TABLE = [  # the paper's Table of sample instructions: (instruction, goal, constraint labels)
    ("go to the restaurant and you know, keep away from people.", "restaurant", ["person"]),
    ("move to the laboratory and watch out the table and chairs.", "laboratory", ["chair", "dining table"]),
    ("robot, go to the lift", "lift", []),
    ("don't collide with people and walk to the information desk", "information desk", ["person"]),
    ("robot, go to the school and stay away from children", "school", ["person"]),
    ("go to the thrift shop to buy some water and watch out the table in the shop and you know, keep away "
     "from the people", "thrift shop", ["dining table", "person"]),
]
PAPER_PLACES = [{"name": n, "xy": [float(i), 0.0]} for i, n in
                enumerate(["restaurant", "laboratory", "lift", "information desk", "school", "thrift shop", "cafe"])]


@pytest.fixture(scope="module")
def parser():
    return Parser(PAPER_PLACES, shared_embedder())


@pytest.fixture(scope="module")
def lab_parser():
    return Parser(load_places("lab"), shared_embedder())


@pytest.fixture(scope="module")
def campus_parser():
    return Parser(load_places("campus"), shared_embedder())


def test_split_the_papers_long_example_into_four_phrases():
    assert split_phrases(PAPER_TABLE[5][0]) == [
        "go to the thrift shop to buy some water", "watch out the table in the shop", "you know",
        "keep away from the people"]


@pytest.mark.parametrize("text, phrases", [
    ("move to the laboratory and watch out the table and chairs.", ["move to the laboratory", "watch out the table and chairs"]),
    ("avoid the dogs, cats and bikes then go to the cafe", ["avoid the dogs, cats and bikes", "go to the cafe"]),
    ("go to the toilet stay away from the sink", ["go to the toilet", "stay away from the sink"]),
    ("so, go to the lab, and then, keep clear of the desks", ["go to the lab", "keep clear of the desks"]),
    ("can you go to the kitchen", ["can you go to the kitchen"]),
    ("", []),
])
def test_split_cases(text, phrases):
    assert split_phrases(text) == phrases


@pytest.mark.parametrize("text, goal, labels", PAPER_TABLE, ids=[t[0][:30] for t in PAPER_TABLE])
def test_paper_table_comes_out_as_printed(parser, text, goal, labels):
    p = parser.parse(text)
    assert p.kind == "task"
    assert p.goal["place"] == goal
    assert sorted(c.label for c in p.constraints) == labels


@pytest.mark.parametrize("kind", model.KINDS)
def test_network_shapes_and_attention_sums_to_one(kind):
    net = model.PhraseClassifier(model.ClassifierConfig(kind=kind)).eval()
    x, lengths = torch.randn(4, 7, 384), torch.tensor([7, 3, 1, 5])
    with torch.no_grad():
        logits, alpha = net(x, lengths)
    assert logits.shape == (4, 3)
    if kind == "att-bilstm":
        assert alpha.shape == (4, 7)
        torch.testing.assert_close(alpha.sum(1), torch.ones(4))
        assert float(alpha[1, 3:].abs().sum()) == 0.0  # padding gets no attention
    else:
        assert alpha is None


def test_committed_weights_load_and_classify(parser):
    out = parser.classify(["go to the kitchen", "keep away from the dogs", "you know", "thanks a lot"])
    assert [p.label for p in out] == ["goal", "constraint", "uninformative", "uninformative"]
    assert all(abs(sum(p.probs.values()) - 1) < 1e-5 for p in out)


def test_the_committed_weights_are_the_ones_the_report_describes():
    blob = torch.load(ROOT / "models/nlp/phrase_classifier.pt", weights_only=True)
    row = next(line for line in (ROOT / "models/nlp/REPORT.md").read_text().splitlines() if line.startswith("| att-bilstm |"))
    assert row.split("|")[2].strip() == f"{blob['metrics']['att-bilstm']:.1%}"


def test_training_holds_out_validation_and_keeps_the_seed_best_on_it(tmp_path):
    from models.nlp import train

    data = train.load_phrases(train.Args.data)
    rows = [json.loads(line) for line in open(train.Args.data)]
    held = [r for r in rows if train.held_out_for_validation(r)]
    assert 0.12 < len(held) / sum(r["split"] == "train" for r in rows) < 0.22
    assert not {p for r in held for p, _ in r["phrases"]} - {p for p, _ in data.val}  # all of theirs are held out
    run = subprocess.run([sys.executable, "-m", "models.nlp.train", "--threads", "1", "--epochs", "2", "--seeds", "2",
                          "--kinds", "att-bilstm", "--out", str(tmp_path)], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert run.returncode == 0, run.stderr[-2000:]
    vals = [float(line.split("validation ")[1].split()[0]) for line in run.stdout.splitlines() if ": validation " in line]
    assert len(vals) == 2 and (tmp_path / "loss_curves.png").stat().st_size > 0
    row = next(line for line in (tmp_path / "REPORT.md").read_text().splitlines() if line.startswith("| att-bilstm |"))
    assert row.split("|")[4].strip() == f"{max(vals):.1%}"  # the kept seed's validation accuracy is the best
    assert torch.load(tmp_path / "phrase_classifier.pt", weights_only=True)["metrics"]["att-bilstm"] > 0.5


@pytest.mark.parametrize("said, place", [
    ("go to the canteen", "restaurant"), ("take me to the elevator", "lift"), ("head to the front desk", "information desk"),
    ("go to the lab", "laboratory"), ("find the bathroom", "toilet"), ("make your way to the staircase", "stairs"),
])
def test_goal_synonyms_ground_to_lab_places(lab_parser, said, place):
    assert lab_parser.parse(said).goal["place"] == place


@pytest.mark.parametrize("words, label", [
    ("people", "person"), ("children", "person"), ("kids", "person"), ("pedestrians", "person"),
    ("the desk", "dining table"), ("the red desks", "dining table"), ("bikes", "bicycle"), ("the sofa", "couch"),
])
def test_constraint_objects_ground_to_coco_labels(parser, words, label):
    p = parser.parse(f"go to the cafe and keep away from {words}")
    assert [c.label for c in p.constraints] == [label]


def test_similarity_fallback_for_words_outside_the_lexicon(parser):
    grounded = parser.grounder.ground_objects(["the motorbikes", "zxqv"])
    assert grounded[0].label == "motorcycle"
    assert grounded[1].label is None


def test_far_words_and_spoken_distances_set_the_radius(parser):
    near, far, metres = (parser.parse(f"go to the cafe and {c}").constraints[0].radius for c in (
        "avoid the dogs", "stay well clear of the dogs", "keep 2 metres from the dogs"))
    assert near < far and metres == 2.0


@pytest.mark.parametrize("text, radii", [
    ("keep away from the tv, like a metre", {"tv": 1.0}),
    ("go to the cafe and keep away from people, at least 2 metres please", {"person": 2.0}),
    ("keep 1 m from people, like 3 metres", {"person": 1.0}),  # the phrase's own distance holds
    ("avoid the dogs, like 2 metres, and stay away from the benches", {"dog": 2.0, "bench": 0.8}),
])
def test_a_distance_said_on_its_own_is_the_constraint_befores(parser, text, radii):
    assert {c.label: c.radius for c in parser.parse(text).constraints} == radii


def test_a_place_whose_name_holds_a_label_is_a_place(campus_parser):
    p = campus_parser.parse("go to the office building and avoid the bus stop")
    assert p.goal["place"] == "office building" and p.constraints == []  # no zone round buses
    assert [c.label for c in campus_parser.parse("mind the buses at the bus stop").constraints] == ["bus"]


@pytest.mark.parametrize("text, place", [("mind the bus at the bus stop", None),
                                         ("avoid people on your way to the cafe", "cafe"),
                                         ("keep away from people on the way to the library", "library")])
def test_a_constraint_said_at_a_place_goes_nowhere_and_one_on_the_way_to_it_goes_there(campus_parser, text, place):
    p = campus_parser.parse(text)
    assert (p.goal or {}).get("place") == place and p.constraints, (p.kind, p.goal)


@pytest.mark.parametrize("text, unknown", [("avoid people on your way to the moon", "moon"),
                                           ("mind the kids on your route to the beach", "beach")])
def test_a_constraint_on_the_way_to_a_place_not_on_the_map_is_an_unknown_goal(campus_parser, text, unknown):
    """It only added a zone to whatever task ran; the reply now says the place is not known."""
    p = campus_parser.parse(text)
    assert p.kind == "none" and p.unknown_goal == unknown and "known places are" in p.reason, (p.kind, p.reason)


@pytest.mark.parametrize("text", ["avoid people on your way to the cafe tomorrow",
                                  "keep away from dogs on your way to the library if it rains",
                                  "forget about going to the cafe", "forget going to the library"])
def test_a_goal_said_with_a_constraint_for_later_or_forgotten_moves_nothing(campus_parser, text):
    """A review's wrong moves: each went to the place at once."""
    assert campus_parser.parse(text).kind == "none"


@pytest.mark.parametrize("text", ["find a way to avoid the dogs", "keep away from people on your way to your destination",
                                  "avoid people on the way to it", "keep away from cars on your way to pick up the parcel",
                                  "the kids avoid the dogs on their way to the school"])
def test_a_way_to_nowhere_new_keeps_the_zone_and_goes_nowhere(campus_parser, text):
    """A review's cases: read as an unknown goal, each lost the zone; on their way, one went to the school."""
    p = campus_parser.parse(text)
    assert p.kind == "followup" and p.goal is None and p.constraints, (p.kind, p.reason)


@pytest.mark.parametrize("text, labels", [
    ("ignore the people", ["person"]), ("you can't ignore the people", ["person"]),
    ("ignore everything except the dogs", ["dog"]), ("ignore the dogs unless they come close", ["dog"]),
    ("ignore the people, actually don't", ["person"]), ("never ever ignore the dogs", ["dog"]),
    ("if you see a dog please avoid it", ["dog"]), ("I keep away from dogs so you should too", ["dog"]),
])
def test_what_may_waive_a_zone_or_tell_of_someone_keeping_away_keeps_it(campus_parser, text, labels):
    """Twice, rules that dropped the zone of "ignore the people" or "I usually keep away from the cars"
    were written and reviewed, and each time the review found zones asked for dropped with them
    (commit 8c0ea62; 2026-12-25, 61 of 270 sentences worse). A zone too many is the milder error:
    these keep theirs, and the reply names it."""
    p = campus_parser.parse(text)
    assert set(labels) <= {c.label for c in p.constraints if c.label}, (p.kind, p.reason)


@pytest.mark.parametrize("text", ["don't hit anything", "avoid everything in your way", "keep away from something",
                                  "anything but the library"])
def test_anything_is_no_object_and_no_person(campus_parser, text):
    """"anything" was grounded, by similarity, as a person; the instructions' data labels it no COCO label."""
    p = campus_parser.parse(text)
    assert not [c.label for c in p.constraints if c.label], p.constraints
    assert campus_parser.parse("avoid anyone").constraints[0].label == "person"


@pytest.mark.parametrize("text, place, labels", [("the cafe away from people", "cafe", ["person"]),
                                                 ("cafe please, keep 2 m from the dogs", "cafe", ["dog"]),
                                                 ("people at the cafe, avoid them", None, ["person"])])
def test_a_place_said_first_is_gone_to_and_an_object_said_to_be_there_is_not(campus_parser, text, place, labels):
    p = campus_parser.parse(text)
    assert (p.goal or {}).get("place") == place and sorted({c.label for c in p.constraints}) == labels, (p.kind, p.goal)


def test_a_distance_said_with_nothing_to_keep_it_from_is_not_understood(parser):
    p = parser.parse("like 2 metres")
    assert p.kind == "none" and "a distance, and nothing said before it" in p.reason


def test_unknown_goal_is_refused_with_the_known_places(parser):
    p = parser.parse("go to the moon")
    assert p.kind == "none" and p.goal is None
    assert "unknown goal" in p.reason and "restaurant" in p.reason and "thrift shop" in p.reason
    task, status = TaskBook().apply(p, messages.Instruction(text="go to the moon"))
    assert task is None and status.state == messages.State.FAILED


@pytest.mark.parametrize("text, place", [("go to the fountian", "fountain"), ("go to the playgrund", "playground")])
def test_a_misspelt_place_is_refused_with_the_place_it_looks_like(campus_parser, text, place):
    p = campus_parser.parse(text)
    assert p.kind == "none" and p.goal is None  # a guess moves nothing
    assert f"did you mean the {place}?" in p.reason and "known places are" in p.reason
    assert "did you mean" not in campus_parser.parse("go to the moon").reason


def test_a_place_the_map_lacks_is_refused_not_replaced_by_a_similar_one(lab_parser, campus_parser):
    p = campus_parser.parse("go to the kitchen")  # the lab has a kitchen, the campus does not
    assert p.goal is None and "unknown goal 'kitchen'" in p.reason and "cafe" in p.reason
    assert lab_parser.parse("go to the kitchen").goal["place"] == "kitchen"


@pytest.mark.parametrize("text, place", [
    ("go to the tea shop", None), ("go to my house", None), ("go to the bar", None), ("go to the bus", None),
    ("go to the flower shop", None), ("go to the pizza place", None), ("go to the office 204", None),
    ("go to the dean's office", None), ("go to Bob's cafe", None), ("let's go to the cafe", "cafe"),
    ("go to the main libary", "library"), ("head to the caf", "cafe"),
])
def test_a_place_close_in_meaning_is_not_the_place(campus_parser, text, place):
    """Found by similarity alone, a match must say the place's name word for word, if misspelt: the
    campus's cafe is also a "coffee shop", "coffee house" and "coffee bar", and none of these is it."""
    p = campus_parser.parse(text)
    assert (p.goal or {}).get("place") == place, (text, p.goal)
    assert place or "unknown goal" in p.reason


@pytest.mark.parametrize("text, place", [("go to the cafe\u0301", "cafe"), ("go to the scho\u0301ol", "school"),
                                         ("ｇｏ ｔｏ ｔｈｅ ｌｉｆｔ", "lift")])
def test_accents_and_typographic_forms_do_not_cut_words(parser, text, place):
    """A combining accent used to cut "school" into "scho" and "ol"."""
    assert parser.parse(text).goal["place"] == place


def test_a_goal_close_in_meaning_to_a_place_gets_a_hint_and_no_move(campus_parser):
    p = campus_parser.parse("go to the tea shop")
    assert p.kind == "none" and p.reason.startswith(
        "unknown goal 'tea shop' (the nearest in meaning is the cafe: say its name to go there): known places are")


@pytest.mark.parametrize("text, reason", [
    ("", "empty"), ("   ", "empty"), ("go to the cafe " * 60, "too long"), ("asdf qwer zxcv", "English"),
    ("hello there, thanks", "no goal or constraint"),
])
def test_bad_input_gets_a_reason_and_no_task(parser, text, reason):
    p = parser.parse(text)
    assert p.kind == "none" and reason in p.reason
    assert len("go to the cafe " * 60) > MAX_CHARS


def test_follow_ups_revise_the_task_and_stop_cancels_it(parser):
    book = TaskBook()
    ins = lambda t: messages.Instruction(text=t, id=uuid.uuid4().hex[:6])  # noqa: E731
    t1, s1 = book.apply(parser.parse("go to the cafe"), ins("go to the cafe"))
    assert t1.revision == 1 and t1.goal_place == "cafe" and s1.state == messages.State.PLANNING
    t2, _ = book.apply(parser.parse("and stay away from the dogs"), ins("and stay away from the dogs"))
    assert t2.task_id == t1.task_id and t2.revision == 2 and [c.label for c in t2.constraints] == ["dog"]
    t3, _ = book.apply(parser.parse("also avoid the bikes"), ins("also avoid the bikes"))
    assert [c.label for c in t3.constraints] == ["dog", "bicycle"] and [c.id for c in t3.constraints] == [0, 1]
    t4, s4 = book.apply(parser.parse("stop"), ins("stop"))
    assert not t4.active and t4.revision == 4 and s4.state == messages.State.IDLE
    none, s5 = book.apply(parser.parse("and avoid the cats"), ins("and avoid the cats"))
    assert none is None and "no task is running" in s5.reason


@pytest.mark.parametrize("text, kind", [
    # a review of the own-going rule: what it brought back to life, and what it refused
    ("the cafe is crowded, never go there", "none"), ("I went to the library yesterday, never go there", "none"),
    ("I'm going to the library, go there later", "none"), ("I'm just going to the library", "none"),
    ("we're all going to the cafe", "none"), ("I'm on my way to the library", "none"),
    ("go to the library alone", "task"), ("I'm going to ask you to go to the cafe", "task"),
    ("I'm going to the cafe, follow me", "task"),
    # later times: spans need an "in", "it's after five" is now, "ten past three" is later
    ("hurry, we have five minutes, go to the bus stop", "task"), ("it's after five, go to the cafe", "task"),
    ("go to the cafe at ten past three", "none"), ("go to the cafe in half an hour", "none"),
    ("go to the cafe in a couple of minutes", "none"), ("go to the cafe in five mins", "none"),
    # a third review: delays with a word between, and a negated "follow me"
    ("go to the cafe after 10 minutes", "none"), ("go to the cafe in about 10 minutes", "none"),
    ("wait for 10 minutes then go to the cafe", "none"), ("go to the cafe for ten minutes", "task"),
    ("I'm going to the cafe, you needn't follow me", "none")])
def test_told_going_and_later_times_as_a_review_found_them(campus_parser, text, kind):
    p = campus_parser.parse(text)
    assert p.kind == kind, p.reason


@pytest.mark.parametrize("text, radius", [("keep 5 ft 6 in from people", 1.676), ("keep -1 m 50 from people", 1.5),
                                          ("keep one metre 6 inches from people", 1.152),
                                          ("keep one metre and fifty centimetres from people", 1.5),
                                          ("keep 2 metres and 30 cm away from people", 2.3)])  # split at "and": 0.3
def test_a_smaller_unit_said_is_the_one_counted(campus_parser, text, radius):
    p = campus_parser.parse(f"go to the cafe and {text}")
    assert [round(c.radius, 3) for c in p.constraints] == [radius]


def test_a_task_the_navigator_has_ended_takes_no_follow_up(parser):
    """After the robot arrived, "keep away from people" revised the finished task and the robot planned
    and drove again; a stop revised it to "cancelled", and a refusal said "the current task goes on"."""
    book = TaskBook()
    ins = lambda t: messages.Instruction(text=t, id=uuid.uuid4().hex[:6])  # noqa: E731
    t1, _ = book.apply(parser.parse("go to the cafe"), ins("go to the cafe"))
    book.navigator_said(messages.Status(node="onboard", state=messages.State.ARRIVED, task_id="another"))
    book.navigator_said(messages.Status(node="nlp", state=messages.State.FAILED, task_id=t1.task_id))
    assert not book.over  # another task's end, and nlp's own reply, end nothing
    book.navigator_said(messages.Status(node="onboard", state=messages.State.ARRIVED, task_id=t1.task_id))
    none, s = book.apply(parser.parse("and avoid the dogs"), ins("and avoid the dogs"))
    assert none is None and "no task is running" in s.reason
    _, s = book.apply(parser.parse("go to the moon"), ins("go to the moon"))
    assert "the current task goes on" not in s.reason
    cancel, s = book.apply(parser.parse("stop"), ins("stop"))  # still a stop, of whatever runs
    assert cancel.task_id == "" and not cancel.active and s.state == messages.State.IDLE
    book.over = False
    book.navigator_said(messages.Status(node="onboard", state=messages.State.FAILED, task_id=t1.task_id))
    book.navigator_said(messages.Status(node="onboard", state=messages.State.NAVIGATING, task_id=t1.task_id))
    assert not book.over  # a revision that crossed the end's word drives it again
    t2, _ = book.apply(parser.parse("go to the cafe"), ins("go to the cafe"))  # a new task takes them again
    t3, _ = book.apply(parser.parse("and avoid the dogs"), ins("and avoid the dogs"))
    assert t3.task_id == t2.task_id != t1.task_id and t3.revision == 2


def test_and_a_half_joins_a_number_only_after_one(campus_parser):
    """"and a half" after "the chairs" is no number: the phrase splits there (a review)."""
    p = campus_parser.parse("keep 30 cm from the chairs and a half metre from people and go to the cafe")
    assert [(c.label, c.radius) for c in p.constraints] == [("chair", 0.3), ("person", 0.5)]


@pytest.mark.parametrize("text", ["go to the school at 42 main street", "go to the cafe at 100 percent speed",
                                  "go to the cafe at 2 km/h"])
def test_a_number_after_at_that_is_no_time_moves_the_robot(campus_parser, text):
    assert campus_parser.parse(text).kind == "task"


@pytest.mark.parametrize("text, obj", [("keep away from the trash can", "the trash can"),  # was truck
                                       ("avoid the wheelchair", "the wheelchair"),  # was chair
                                       ("mind the wet floor", "wet floor"),  # was toilet
                                       ("keep away from the trolleys", "the trolleys"),  # was suitcase
                                       ("avoid the overflowing bins", "the overflowing bins"),  # was lost unsaid
                                       ("avoid the building", "the building")])  # an -ing noun: was person
def test_a_thing_no_coco_label_names_gets_no_zone_round_something_else(campus_parser, text, obj):
    p = campus_parser.parse(f"go to the cafe and {text}")
    assert p.kind == "task" and [(c.object, c.label) for c in p.constraints] == [(obj, None)]
    _, status = TaskBook().apply(p, messages.Instruction(text=p.text))
    assert f"ignored {obj!r}: not an object the camera can recognise" in status.reason
    person = campus_parser.parse("go to the cafe and avoid the person in the wheelchair").constraints
    assert [c.label for c in person] == ["person"]


def test_a_constraint_on_what_perception_cannot_detect_is_left_out_and_named(parser):
    """The light model has learnt 15 of the 80 COCO labels: "keep away from the umbrellas" was taken,
    and the robot kept away from nothing without a word (a review)."""
    light = messages.DetectorInfo(model="light", labels=["bench", "chair", "person"])
    ins = lambda t: messages.Instruction(text=t, id=uuid.uuid4().hex[:6])  # noqa: E731
    text = "go to the cafe, keep away from people and the umbrellas"
    book = TaskBook()
    task, status = book.apply(parser.parse(text), ins(text), light)
    assert [c.label for c in task.constraints] == ["person"] and status.state == messages.State.PLANNING
    assert "ignored 'the umbrellas' (umbrella): perception's light model cannot detect it" in status.reason
    assert "bench, chair, person" in status.reason  # what it can detect
    same, refused = book.apply(parser.parse("also avoid the dogs"), ins("also avoid the dogs"), light)
    assert same is None and refused.state == messages.State.FAILED and book.task == task
    assert "no constraint could be grounded" in refused.reason and "'the dogs' (dog)" in refused.reason
    # no perception answered: nothing to check against (onboard fails a task perception never grounds)
    unchecked, _ = TaskBook().apply(parser.parse(text), ins(text))
    assert [c.label for c in unchecked.constraints] == ["person", "umbrella"]


@pytest.mark.parametrize("text", ["stop", "stop moving", "please stop here", "emergency stop", "hold on, don't move",
                                  "never mind", "cancel that", "stop, go to the moon", "halt!", "wait", "wait!",
                                  "robot, hold on", "hang on a sec", "pause please", "stay here", "stand still",
                                  "that's far enough", "don't go any further", "emergency!", "abort"])
def test_every_way_of_saying_stop_stops(parser, text):
    assert parser.parse(text).kind == "stop"


@pytest.mark.parametrize("text", ["go to the cafe. no! stop! don't move!", "go to the cafe... actually stop",
                                  "go to the cafe. wait, cancel that", "head to the cafe, never mind"])
def test_a_stop_after_the_goal_stops(parser, text):
    """Only a stop before the goal is replaced by it ("stop, go to the kitchen instead")."""
    p = parser.parse(text)
    assert p.kind == "stop"
    assert not TaskBook().apply(p, messages.Instruction(text=text))[0].active


@pytest.mark.parametrize("text, labels", [
    ("there are dogs at the garden, avoid them and go to the cafe", ["dog"]),
    ("see the bikes? keep away from it. go to the cafe", ["bicycle"]),  # "it" checked below, not the question's zone
    ("go to the cafe and avoid them", []),
    ("go to the bus stop and avoid them", []),  # the bus of the bus stop is no object said
])
def test_them_is_the_object_said_before_it_or_nothing(campus_parser, text, labels):
    p = campus_parser.parse(text)
    assert p.kind == "task" and sorted({c.label for c in p.constraints}) == labels, p.constraints
    assert labels or "names nothing said before it" in p.notes[0]
    assert all(c.label in labels for c in p.constraints if c.object in ("them", "it"))
    assert not labels or any(c.object in ("them", "it") for c in p.constraints)  # the pronoun itself grounded


def test_them_alone_is_not_understood(parser):
    p = parser.parse("avoid them")
    assert p.kind == "none" and "names nothing said before it" in p.reason


def test_a_stop_word_that_describes_the_people_is_no_stop(parser):
    p = parser.parse("go to the cafe while avoiding people who stop suddenly")
    assert p.kind == "task" and [c.label for c in p.constraints] == ["person"]


@pytest.mark.parametrize("text, why", [(t, "negation") for t in ("do not go to the cafe", "never go to the school",
                                                                  "don't take me to the cafe", "don't go to the library",
                                                                  "go not to the library")] +
                         [("go to the cafe, just kidding", "taken back: 'just kidding'"),
                          ("go to the cafe, just kidding, and keep away from the school", "taken back: 'just kidding'"),
                          ("go to the cafe? no, don't", "taken back: \"no don't\""),
                          # a fourth writer's take-backs went (thirty-seventh session)
                          ("go to the cafe, oh wait, don't bother", "taken back: \"don't bother\""),
                          ("take me to the cafe, nope, disregard", "taken back: 'nope disregard'"),
                          ("go to the cafe. ugh, nah, forget about it", "taken back: 'forget about it'"),
                          ("go to the cafe... actually, I'll go myself", "taken back: \"i'll go myself\""),
                          ("go to the cafe or the school", "which place?"),
                          ("go to the school and the cafe", "which place?")])
def test_a_goal_negated_taken_back_or_left_open_is_refused_with_the_reason(parser, text, why):
    p = parser.parse(text)
    assert p.kind == "none" and p.goal is None and why in p.reason, p.reason
    task, status = TaskBook().apply(p, messages.Instruction(text=text))
    assert task is None and status.state == messages.State.FAILED


@pytest.mark.parametrize("text", ["under no circumstances go to the cafe", "no longer go to the library",
                                  "refrain from going to the library", "it's forbidden to go to the library",
                                  "you are not allowed to go to the cafe"])
def test_a_goal_forbidden_without_a_not_is_refused(campus_parser, text):
    p = campus_parser.parse(text)
    assert p.kind == "none" and "a goal said with a negation" in p.reason, p.reason


@pytest.mark.parametrize("text", ["don`t go to the library", "don´t go to the library", "donʼt go to the library",
                                  "don‘t go to the library", "don\u00adt go to the library",
                                  "what's the fastest way to the library?", "whats the best route to the library?",
                                  "why would you go to the cafe?", "can I go to the library?", "could I go to the cafe?"])
def test_a_negation_with_any_apostrophe_and_a_question_with_a_contraction_move_nothing(campus_parser, text):
    """Each of these started a task (a review): the apostrophe was not read as one, "what's" was
    one word the question rule did not know, and "would" or "can" counted as a request."""
    p = campus_parser.parse(text)
    assert p.kind == "none" and p.goal is None, (p.kind, p.goal)
    assert campus_parser.parse("can you go to the library?").goal["place"] == "library"


@pytest.mark.parametrize("text, place", [("can the fountain sing?", None), ("will the cafe be open?", None),
                                         ("could the robot go to the cafe?", "cafe"),
                                         ("can the turtlebot go to the library?", "library")])
def test_a_question_about_a_thing_is_no_request_and_one_to_the_robot_by_name_is(campus_parser, text, place):
    assert (campus_parser.parse(text).goal or {}).get("place") == place


@pytest.mark.parametrize("text, when", [("if it rains go to the library", "if it rains"),
                                        ("unless it rains, go to the library", "unless it rains"),
                                        ("go to the library if it rains", "if it rains"),
                                        ("in case of fire go to the parking lot", "in case"),
                                        ("go to the cafe tomorrow", "tomorrow"), ("go to the cafe at 3 pm", "at 3 pm"),
                                        ("go to the library when I say so", "when i say"),
                                        ("go to the cafe if you see Bob wave", "if you see bob"),
                                        ("go to the cafe at 3", "at 3"), ("at 3 go to the library", "at 3"),
                                        ("go to the cafe at noon", "at noon"),
                                        ("go to the cafe at a quarter to 5", "quarter to 5"),
                                        ("go to the cafe at 5pm", "at 5pm"),
                                        # hours in words, "after", and minutes in words went at once
                                        ("go to the cafe at five", "at five"), ("at seven go to the cafe", "at seven"),
                                        ("go to the cafe after 5", "after 5"), ("go to the cafe after lunch", "after lunch"),
                                        ("go to the garden in five minutes", "in five minutes"),
                                        ("go to the cafe at 3 then the library", "at 3"),  # both for then
                                        # after an event, once or when something happens
                                        ("after the meeting, head to the library", "after the meeting"),
                                        ("go to the cafe once the rush is over", "once the rush is"),
                                        ("go to the garden when it stops raining", "when it stops raining"),
                                        # what is said with it is for then too: no zone on today's task
                                        ("go to the cafe tomorrow and keep away from people", "tomorrow"),
                                        ("if it rains go to the library and avoid people", "if it rains")])
def test_a_goal_for_a_condition_or_for_later_moves_nothing_now(campus_parser, text, when):
    """The robot cannot tell when it rains and keeps no timetable: such a goal is refused, with the
    condition in the reply (each started a task at once; a review)."""
    p = campus_parser.parse(text)
    assert p.kind == "none" and f"for when {when!r}" in p.reason, p.reason
    assert campus_parser.parse("go to the cafe and keep at 2 m from people").kind == "task"  # a distance
    assert campus_parser.parse("take me to the cafe by five please").kind == "task"  # a time to be there by


@pytest.mark.parametrize("text", ["go to the cafe if you can", "if possible go to the library",
                                  "go to the cafe in case someone needs help", "If you'd be so good, go to the library",
                                  "it would please me if you went to the library", "go to the cafe if need be",
                                  # forbidding that describes, not forbids (a review)
                                  "go to the cafe where smoking is forbidden", "it is no longer raining, go to the cafe",
                                  "go to the cafe at once", "go to the cafe once more",
                                  "go to the library when you're ready", "goto teh cafe",
                                  # a review: a place, or the robot's own arrival, is no later time
                                  "go to the cafe after the fountain", "go to the cafe text me when you've arrived"])
def test_a_goal_said_politely_or_with_a_reason_is_no_condition(campus_parser, text):
    assert campus_parser.parse(text).kind == "task"


def test_make_it_corrects_only_to_a_place_said_after_it(campus_parser):
    assert campus_parser.parse("go to the cafe, actually no, make it the school").goal["place"] == "school"
    assert campus_parser.parse("go to the cafe and make it quick past the fountain").goal["place"] == "cafe"


@pytest.mark.parametrize("text, zone", [("there's a cat sleeping in the garden", False),
                                        ("someone left a suitcase by the school", False),
                                        ("there's a dog on your left", True),  # here and now: a warning
                                        ("there are people at the cafe, avoid them", True)])
def test_things_said_to_be_at_a_place_with_nothing_that_warns_add_no_zone(campus_parser, text, zone):
    p = campus_parser.parse(text)
    assert (p.kind == "followup") == zone, (p.kind, p.reason)
    assert zone or "it tells where" in p.reason


@pytest.mark.parametrize("text, place", [("go to the cafe, no, the school", "school"),
                                         ("go to the cafe, scratch that, go to the school", "school"),
                                         ("go to the cafe, I changed my mind, go to the lift", "lift"),
                                         ("take me to the cafe, sorry, I mean the lift", "lift"),
                                         ("go to the school no wait the lift", "lift"),
                                         ("go to the cafe or rather the school", "school"),
                                         ("go to the cafe, actually no, make it the school", "school")])
def test_a_correction_names_the_place_meant(parser, text, place):
    p = parser.parse(text)
    assert p.kind == "task" and p.goal["place"] == place, (p.kind, p.goal, p.reason)


def test_a_zone_radius_out_of_range_is_kept_in_range_and_the_reply_says_so(parser):
    p = parser.parse("go to the cafe and keep 100 m away from people")
    assert p.kind == "task" and [c.radius for c in p.constraints] == [5.0]
    _, status = TaskBook().apply(p, messages.Instruction(text=p.text))
    assert "100 m said, 5 m kept (a zone is 0.3 to 5 m)" in status.reason


def test_a_negation_after_the_goal_verb_is_part_of_a_constraint(parser):
    assert parser.parse("can you go to the cafe not near the dogs").goal["place"] == "cafe"


def test_a_negated_motion_towards_an_object_is_a_constraint(parser):
    p = parser.parse("don't go near the people")
    assert p.kind == "followup" and [c.label for c in p.constraints] == ["person"]


@pytest.mark.parametrize("text", ["go to the cafe then the lift", "head to the school, and then go to the lift",
                                  "go to the cafe, forget that person, go to the school"])
def test_two_goals_for_two_places_are_refused(parser, text):
    p = parser.parse(text)
    task, status = TaskBook().apply(p, messages.Instruction(text=text))
    assert task is None and p.kind == "none" and "two goals" in status.reason and "one at a time" in status.reason


@pytest.mark.parametrize("text, place", [("Destination: the lift.", "lift"),  # "Destination" names no place
                                         ("go to the cafe, no, go to the lift", "lift"),  # a correction
                                         ("go to the cafe, yes, the cafe", "cafe"),
                                         ("You can pass close to the tables but go to the cafe.", "cafe")])
def test_the_goal_phrase_that_names_a_place_is_the_goal(parser, text, place):
    p = parser.parse(text)
    assert p.kind == "task" and p.goal["place"] == place, p.reason


def test_a_hyphen_or_an_apostrophe_does_not_split_a_place_name(parser, lab_parser):
    assert split_phrases("Head to the second-hand shop - avoid the bikes") == ["Head to the second-hand shop", "avoid the bikes"]
    assert parser.parse("Head to the second-hand shop").goal["place"] == "thrift shop"
    assert lab_parser.parse("find the ladies' room").goal["place"] == "toilet"


def test_a_place_name_before_an_object_noun_names_the_object(parser):
    """"the school bus" is a bus: the robot does not drive to the school."""
    p = parser.parse("go to the school bus")
    assert p.kind == "none" and p.goal is None and "unknown goal 'school bus'" in p.reason


def test_words_with_no_place_and_nothing_to_avoid_are_not_understood(parser):
    book = TaskBook()
    book.apply(parser.parse("go to the cafe"), messages.Instruction(text="go to the cafe"))
    p = parser.parse("vai al bar")
    task, status = book.apply(p, messages.Instruction(text="vai al bar"))
    assert task is None and p.kind == "none"
    assert "names no place and nothing to avoid" in status.reason and "camera" not in status.reason


def test_an_object_listed_with_a_known_one_is_named_when_ignored(parser):
    p = parser.parse("go to the cafe and avoid the people and the puddles")
    _, status = TaskBook().apply(p, messages.Instruction(text=p.text))
    assert [c.label for c in p.constraints] == ["person", None]
    assert "goal cafe, keep 0.8 m from person ('the people'); ignored 'the puddles'" in status.reason


def test_decimal_distances_are_one_token(parser):
    assert split_phrases("go to the cafe. keep 1.5 m from people") == ["go to the cafe", "keep 1.5 m from people"]
    radii = [parser.parse(f"go to the cafe and keep {d} from people").constraints[0].radius for d in ("1.5 m", "0.5 m")]
    assert radii == [1.5, 0.5]


def test_a_constraint_said_again_is_kept_once_with_the_larger_radius(parser):
    book = TaskBook()
    ins = lambda t: messages.Instruction(text=t)  # noqa: E731
    t1, s1 = book.apply(parser.parse("go to the cafe and avoid the dogs and keep away from the dogs"), ins(""))
    assert [c.label for c in t1.constraints] == ["dog"] and "keep 0.8 m from dog ('the dogs')" in s1.reason
    none, s2 = book.apply(parser.parse("and avoid the dogs"), ins(""))
    assert none is None and "nothing new" in s2.reason and book.task.revision == 1
    t3, s3 = book.apply(parser.parse("keep 3 m from the dogs"), ins(""))
    assert [(c.id, c.radius) for c in t3.constraints] == [(0, 3.0)] and "now keep 3 m from dog" in s3.reason
    assert "(widened 1)" in s3.reason


def test_a_place_named_stop_is_a_goal_not_a_stop(campus_parser):
    assert campus_parser.parse("go to the bus stop").goal["place"] == "bus stop"
    assert campus_parser.parse("stop, go to the bus stop instead").kind == "task"


def test_stop_cancels_even_when_the_service_knows_no_task(parser):
    """After an nlp restart the robot may still be driving: "stop" must still send a cancel."""
    task, status = TaskBook().apply(parser.parse("stop"), messages.Instruction(text="stop"))
    assert task is not None and not task.active and status.state == messages.State.IDLE


def test_an_unknown_goal_leaves_the_running_task_alone_and_says_so(parser):
    book = TaskBook()
    book.apply(parser.parse("go to the cafe"), messages.Instruction(text="go to the cafe"))
    task, status = book.apply(parser.parse("go to the moon"), messages.Instruction(text="go to the moon"))
    assert task is None and "the current task goes on" in status.reason and book.task.active


def test_parse_cli_prints_the_evaluation_interface(tmp_path):
    path = tmp_path / "map.json"
    path.write_text(json.dumps({"name": "paper", "places": PAPER_PLACES}))
    out = subprocess.run(snhi_cmd("parse", "--map", str(path), "--jsonl"), input="go to the cafe and avoid people\ngo to mars\n",
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    first, second = (json.loads(line) for line in out.stdout.splitlines())
    assert set(first) == {"phrases", "goal", "constraints"}
    assert first["goal"]["place"] == "cafe" and set(first["goal"]) == {"place", "xy", "score"}
    assert first["constraints"] == [{"phrase": "avoid people", "object": "people", "label": "person",
                                     "relation": "avoid", "radius": 0.8}]
    assert {"text", "label", "p"} == set(first["phrases"][0])
    assert second["goal"] is None
    cls = subprocess.run(snhi_cmd("classify"), input="keep away from people\n", cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    row = json.loads(cls.stdout)
    assert row["label"] == "constraint" and set(row["p"]) == {"goal", "constraint", "uninformative"}


def test_parse_cli_why_says_what_the_service_makes_of_it():
    out = subprocess.run(snhi_cmd("parse", "--map", "campus", "--why", "go to the cafe, just kidding, and avoid the library"),
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    result = json.loads(out.stdout)
    assert result["kind"] == "none" and result["goal"] is None and "taken back" in result["reason"]
    assert result["notes"] == ["ignored 'the library': a place, not an object the camera can see"]
    assert "Loading weights" not in out.stderr  # no progress bar on every start


def test_the_service_over_zenoh(router):
    nlp = router.spawn("nlp", "--map", "lab")
    try:
        with router.node("tester") as node:
            tasks, statuses = [], []
            node.subscribe(keys.TASK, tasks.append)
            node.subscribe(keys.STATUS, statuses.append)
            assert wait_until(lambda: (node.spin_once(0.05), any(s.reason.startswith("ready") for s in statuses))[1],
                              90.0), output(nlp)
            pub = node.publisher(keys.INSTRUCTION)
            assert pub.wait_for_subscribers(10.0)
            # perception's answer to "what can you detect?": nlp asks it before taking a constraint
            can_see, asked = ["chair", "person"], []
            node.queryable(keys.service("tb1", "perception/labels"),
                           lambda _payload: asked.append(1) or messages.DetectorInfo(model="light", labels=list(can_see)))
            pub.put(messages.Instruction(text="go to the canteen and keep away from people and dogs", id="i1"))
            planning = lambda: [s for s in statuses if s.instruction_id == "i1" and s.state == messages.State.PLANNING]
            # the task and its reply go out one after the other: under load the reply can be a spin later
            assert wait_until(lambda: (node.spin_once(0.05), bool(tasks and planning()))[1], 30.0), output(nlp)
            assert tasks[0].goal_place == "restaurant" and tasks[0].instruction_id == "i1"
            assert [c.label for c in tasks[0].constraints] == ["person"]
            said = planning()[0].reason
            assert "'dogs' (dog): perception's light model cannot detect it" in said
            can_see[:] = ["not a label"]  # a broken answer checks nothing, rather than drop every constraint
            pub.put(messages.Instruction(text="go to the lift and keep away from people", id="i2"))
            assert wait_until(lambda: (node.spin_once(0.05), len(tasks) == 2)[1], 30.0), output(nlp)
            assert [c.label for c in tasks[1].constraints] == ["person"]
            pub.put(b"go to the moon")  # plain text, as `zenoh put` sends it
            pub.put(b"\x81\xa2_t\xa3Bad")  # malformed msgpack
            assert wait_until(lambda: (node.spin_once(0.05),
                                       sum(s.state == messages.State.FAILED for s in statuses) >= 2)[1], 30.0)
            reasons = [s.reason for s in statuses if s.state == messages.State.FAILED]
            assert any("unknown goal 'moon'" in r and "restaurant" in r for r in reasons)
            assert any("malformed" in r for r in reasons)
            assert len(tasks) == 2  # neither moved the robot
            replies = list(node.session.get(keys.service("tb1", "nlp/parse"), payload=b"go to the lift", timeout=10))
            result = json.loads(messages.decode(replies[0].ok.payload.to_bytes(), messages.ParseResult).result_json)
            assert result["goal"]["place"] == "lift"
            held = list(node.session.get(keys.service("tb1", "nlp/task"), timeout=10))  # for a perception restarted
            assert messages.decode(held[0].ok.payload.to_bytes(), messages.Task) == tasks[-1]
            long = list(node.session.get(keys.service("tb1", "nlp/parse"), payload=b"go " * 100_000, timeout=10))
            answer = messages.decode(long[0].ok.payload.to_bytes(), messages.ParseResult)
            assert len(answer.text) < 100 and "too long" in answer.result_json  # not 300 kB echoed back
            assert len(tasks) == 2  # a query does not change the task
            pub.put(messages.Instruction(text="stop, watch out for the car", id="s1"))  # names an object
            assert wait_until(lambda: (node.spin_once(0.05), len(tasks) == 3)[1], 30.0), output(nlp)
            assert not tasks[-1].active and len(asked) == 2  # a stop waits for no answer from perception
    finally:
        stop(nlp)


def test_a_stop_at_the_end_of_a_burst_is_read_and_every_instruction_answered(router):
    """More instructions than the queue holds: the oldest are dropped, each with a reply, and the
    newest, a stop, cancels the task (dropping the newest lost it, and the robot drove on)."""
    nlp = router.spawn("nlp", "--map", "lab")
    try:
        with router.node("tester") as node:
            tasks, statuses = [], []
            node.subscribe(keys.TASK, tasks.append, queue_size=1000)
            node.subscribe(keys.STATUS, statuses.append, queue_size=2000)
            assert wait_until(lambda: (node.spin_once(0.05), any(s.reason.startswith("ready") for s in statuses))[1],
                              90.0), output(nlp)
            pub = node.publisher(keys.INSTRUCTION)
            assert pub.wait_for_subscribers(10.0)
            burst = [f"b{i}" for i in range(300)]
            for i in burst[:-1]:
                pub.put(messages.Instruction(text="go to the laboratory", id=i))
            pub.put(messages.Instruction(text="stop", id=burst[-1]))
            final = lambda s: s.state != messages.State.PARSING  # noqa: E731
            assert wait_until(lambda: (node.spin_once(0.05), {s.instruction_id for s in statuses if final(s)}
                                       >= set(burst))[1], 60.0), output(nlp)
            dropped = [s for s in statuses if s.reason.startswith("dropped 'go to the laboratory'")]
            assert dropped and all(s.state == messages.State.FAILED for s in dropped)
            stop_reply = next(s for s in statuses if s.instruction_id == burst[-1] and final(s))
            assert stop_reply.state == messages.State.IDLE and not tasks[-1].active
    finally:
        stop(nlp)


# What a phrase does beyond its label (services/nlp/speech.py), from an audit of 804 instructions.

@pytest.mark.parametrize("text", ["go to the cafe for me and wait", "go to the cafe and wait for me there"])
def test_wait_after_a_goal_is_part_of_it(parser, text):
    p = parser.parse(text)
    assert p.kind == "task" and p.goal["place"] == "cafe", p.reason


@pytest.mark.parametrize("text, why", [
    ("go to the cafe, nah", "taken back"), ("go to the lift, no", "taken back"), ("go to the cafe just kidding", "taken back"),
    ("go to the school, scratch that", "taken back"), ("go to the cafe, I changed my mind", "taken back"),
    ("go to the lift no wait", "taken back"), ("you shouldn't go to the cafe", "negation"),
    ("don't ever go to the lift", "negation"), ("you can't go to the school", "negation"),
    ("no need to go to the lift", "negation"), ("go anywhere but the cafe", ""),
    ("should I go to the lift?", "a question"), ("did you go to the school?", "a question"),
    ("how do I get to the cafe?", "a question"), ("is it safe to go to the school?", "a question"),
    ("go to the cafe and wait at the lift", "two goals"), ("cafe, school", "which place?"),
    ("the cafe is next to the school, go there", "it tells about a place")])  # and "there" is either
def test_what_is_not_a_request_to_go_moves_nothing(parser, text, why):
    p = parser.parse(text)
    assert p.kind == "none" and p.goal is None and why in p.reason, p.reason


@pytest.mark.parametrize("text, place", [
    ("could you go to the cafe?", "cafe"), ("is it possible to go to the cafe?", "cafe"),
    ("how about going to the school?", "school"), ("go to the cafe next to the thrift shop", "cafe"),
    ("go from the school to the cafe", "cafe"), ("go to the lift via the information desk", "lift"),
    ("go to the cafe instead of the school", "cafe"), ("go to the cafe rather than the lift", "cafe"),
    ("never mind the school, head to the cafe", "cafe")])
def test_the_place_gone_to_is_the_goal(parser, text, place):
    p = parser.parse(text)
    assert p.kind == "task" and p.goal["place"] == place, p.reason


@pytest.mark.parametrize("text, label, radius", [
    ("go to the cafe avoiding people", "person", 0.8), ("go to the cafe away from people", "person", 0.8),
    ("go to the cafe and keep two metres from people", "person", 2.0),
    ("go to the cafe and keep five feet from the dogs", "dog", 1.524),
    ("go to the cafe and keep 200 cm from the bikes", "bicycle", 2.0),
    ("go to the cafe and stay a couple of meters from people", "person", 2.0),
    ("go to the cafe and avoid the peopel", "person", 0.8),
    ("go to the cafe making sure you don't hit anyone", "person", 0.8),
    ("go to the cafe and keep a 2-metre gap from the bikes", "bicycle", 2.0),
    ("go to the cafe and keep 1,5 m from people", "person", 1.5),
    ("go to the cafe and keep 1,000 meters away from people", "person", 5.0),  # was "000 m": 0.3 m
    ("go to the cafe and keep 2.5e1 meters away from people", "person", 5.0),
    ("go to the cafe and keep -5 meters away from people", "person", 5.0),  # a stray sign: the larger zone
    ("go to the cafe 2 metres from people", "person", 2.0),  # a number after the place is no part of its name
    ("go to the cafe, 3 m away from people", "person", 3.0),
    # numbers said in words: "twenty metres" was 0.8 m, and "metres" an object the camera did not know
    ("go to the cafe and keep fifteen feet from people", "person", 4.572),
    ("go to the cafe and keep twenty-five feet from people", "person", 5.0),
    ("go to the cafe and keep twenty metres from people", "person", 5.0),
    ("go to the cafe and keep two and a half metres from people", "person", 2.5),  # no "and" to split at
    ("go to the cafe and keep 1 and a half m from people", "person", 1.5),
    ("go to the cafe keeping a metre and a half from people", "person", 1.5),
    ("go to the cafe and stay a few metres from people", "person", 3.0),
    # the review of the first version: only the last word before the unit was read (0.5 m, 0.3 m)
    ("go to the cafe and keep a hundred and fifty centimetres from people", "person", 1.5),
    ("go to the cafe and keep one hundred and twenty centimetres from people", "person", 1.2),
    ("go to the cafe and keep one point five metres from people", "person", 1.5),  # was "five metres"
    # a smaller unit after the metres or feet: "fifty" was dropped (1 m) and read as an object
    ("go to the cafe and keep one metre fifty from people", "person", 1.5),
    ("go to the cafe and keep 1 m 20 cm away from people", "person", 1.2),
    ("go to the cafe and keep five feet six away from people", "person", 1.676)])
def test_a_goal_keeps_the_constraint_said_with_it(parser, text, label, radius):
    p = parser.parse(text)
    assert p.kind == "task" and p.goal["place"] == "cafe", p.reason
    assert [(c.label, round(c.radius, 3)) for c in p.constraints] == [(label, radius)]


@pytest.mark.parametrize("text", ["I went to the library yesterday", "the bus stop is always crowded",
                                  "I used to go to the school", "the people at the cafe are loud",
                                  # someone's own going, told (these moved the robot)
                                  "I'm going to the library", "we're heading to the cafe",
                                  "they're going to the playground", "I'm gonna go to the cafe",
                                  "I'll go to the garden myself", "I'm also going to the cafe",
                                  "I'll take the bus to the school"])
def test_what_is_told_about_a_place_moves_nothing(campus_parser, text):
    p = campus_parser.parse(text)
    assert p.kind == "none" and "it tells about a place" in p.reason, p.reason


def test_no_annotated_goal_phrase_reads_as_telling():
    """The annotated data's goal phrases ("Your destination is the information desk", "I'd appreciate
    it if you went to the hall") all ask: the telling rule must leave every one of them a goal."""
    from services.nlp import speech

    rows = [json.loads(line) for line in open(ROOT / "models/nlp/data/instructions.jsonl")]
    goals = [p for r in rows for p, label in r["phrases"] if label == "goal"]
    assert len(goals) > 800 and [p for p in goals if speech.tells(p)] == []


@pytest.mark.parametrize("text, place", [("I want to go to the library", "library"),
                                         ("here is the plan, you go to the library", "library"),
                                         ("the cafe was closed, so take me to the library", "library"),
                                         ("I'm going to need you to go to the library", "library"),
                                         ("I'm going to the library, can you take me there", "library")])
def test_a_request_said_with_telling_words_still_goes(campus_parser, text, place):
    p = campus_parser.parse(text)
    assert p.kind == "task" and p.goal["place"] == place, p.reason


@pytest.mark.parametrize("text, kind", [("go to the cafe, I love dogs", "task"), ("dogs are cute", "none"),
                                        ("go to the cafe, the people there are so kind", "task")])
def test_talk_about_things_adds_no_zone(campus_parser, text, kind):
    p = campus_parser.parse(text)
    assert p.kind == kind and not p.constraints and any("it does not ask to keep away" in n for n in p.notes)


def test_a_warning_without_a_relation_still_adds_its_zone(campus_parser):
    p = campus_parser.parse("a bicycle is coming, watch out")
    assert p.kind == "followup" and [c.label for c in p.constraints] == ["bicycle"]


def test_a_place_said_as_a_thing_to_avoid_is_no_zone(parser, lab_parser, campus_parser):
    p = parser.parse("stay away from the library")  # a place, whose name the label lexicon reads as books
    assert p.kind == "none" and "a place, not an object the camera can see" in p.reason
    p = lab_parser.parse("go to the hall and don't hit the toilet")  # a toilet is an object, and a place
    assert p.kind == "task" and [c.label for c in p.constraints] == ["toilet"]
    p = campus_parser.parse("go to the bus stop 5 feet from people")  # the bus of the place gone to is no bus
    assert p.goal["place"] == "bus stop" and [c.label for c in p.constraints] == ["person"]


def test_spoken_instructions_move_the_robot_wrongly_no_more_than_the_report_says():
    """models/nlp/data/spoken.jsonl: 1,007 instructions written to break the parser, on the campus and lab
    maps. Stops, take-backs, questions and corrections must all come out right; the rest no worse."""
    from models.nlp import spoken

    results = spoken.score()
    by = spoken.counts(results)
    report = (ROOT / "models/nlp/REPORT.md").read_text()
    reported = int(next(line for line in report.splitlines() if line.startswith("| all |")).split("|")[4])
    assert by["all"]["wrong move"] <= reported, [r["text"] for r in results if r["verdict"] == "wrong move"]
    for group in ("stop", "takeback", "question", "correction", "two", "typo", "distance", "plain", "lab",
                  "statement-object", "want"):
        assert by[group]["wrong move"] == 0, [r["text"] for r in results if r["group"] == group and r["verdict"] == "wrong move"]
    for path in (spoken.HELD_OUT, spoken.STATEMENTS, spoken.SPEECH):  # by other writers, never tuned on
        held_out = spoken.counts(spoken.score(path=path))["all"]
        row = next(line for line in report.splitlines() if line.startswith(f"| {path.name}"))
        assert held_out["wrong move"] <= int(row.split("|")[4])
