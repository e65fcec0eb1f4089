"""Train the phrase classifier (Att-Bi-LSTM) and the paper's two baselines; write the weights and a report.

    just train-nlp            # = python -m models.nlp.train

Data: models/nlp/data/instructions.jsonl (see its README). Training phrases are the annotated
phrases of the train split plus the phrases our own splitter makes of the same instructions,
labelled by the annotation they cover, so the network learns the phrases it will really see.
A fixed sixth of the train split's instructions is held out for validation: each network is
trained from several seeds, each run keeps its epoch of best validation accuracy, and the seed of
best validation accuracy is the one kept. The test split is never trained on nor chosen on; it
is measured once per run, and the report gives the spread over seeds. The same command on the same
machine gives the same weights to the bit. Writes models/nlp/phrase_classifier.pt,
models/nlp/REPORT.md and models/nlp/loss_curves.png.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import random
import statistics
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from models.nlp.spoken import DATA as SPOKEN
from models.nlp.spoken import HELD_OUT as SPOKEN_HELD_OUT
from models.nlp.spoken import SPEECH as SPEECH_HELD_OUT
from models.nlp.spoken import STATEMENTS as STATEMENTS_HELD_OUT
from models.nlp.spoken import counts as spoken_counts
from models.nlp.spoken import score as spoken_score
from services.nlp import model
from services.nlp.embed import Embedder
from services.nlp.split import split_phrases
from services.nlp.text import words

HERE = Path(__file__).parent


@dataclass
class Args:
    data: str = str(HERE / "data" / "instructions.jsonl")
    """the annotated instructions"""
    out: str = str(HERE)
    """where the weights, REPORT.md and loss_curves.png go"""
    epochs: int = 20
    """passes over the training phrases"""
    batch_size: int = 32
    lr: float = 2e-3
    """Adam learning rate"""
    embed_dim: int = 64
    hidden: int = 64
    dropout: float = 0.3
    weight_decay: float = 1e-5
    seed: int = 0
    """the first seed"""
    seeds: int = 5
    """networks trained per kind (seeds seed, seed+1, ...); the best on validation is kept"""
    threads: int = 2
    kinds: str = "lstm,bilstm,att-bilstm"
    """which networks to train (the last one listed is not special: att-bilstm is what is saved)"""


def parse_args() -> Args:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in dataclasses.fields(Args):
        p.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=f.default)
    return Args(**vars(p.parse_args()))


def _labelled_splits(row: dict) -> list[tuple[str, str]]:
    """Our splitter's phrases of one instruction, each labelled by the annotated phrases it covers:
    goal or constraint if it covers exactly one of those kinds, else uninformative; a phrase that
    mixes a goal and a constraint (a missed split) is left out."""
    text = row["text"].lower()
    spans, pos = [], 0
    for phrase, label in row["phrases"]:
        i = text.find(phrase.lower(), pos)
        spans.append((i, i + len(phrase), label))
        pos = i + len(phrase)
    out, pos = [], 0
    for piece in split_phrases(row["text"]):
        i = text.find(piece.lower(), pos)
        j = i + len(piece)
        pos = j
        covered = {lab for a, b, lab in spans if min(b, j) - max(a, i) > 0}
        informative = covered - {"uninformative"}
        if len(informative) <= 1:
            out.append((piece, informative.pop() if informative else "uninformative"))
    return out


def held_out_for_validation(row: dict) -> bool:
    """A fixed sixth of the train split, by instruction id (the same on every machine)."""
    return row["split"] != "test" and zlib.crc32(row["id"].encode()) % 6 == 0


@dataclass
class Phrases:
    train: list[tuple[str, str]]
    val: list[tuple[str, str]]
    test: list[tuple[str, str]]
    test_rows: list[dict]


def load_phrases(path: str) -> Phrases:
    rows = [json.loads(line) for line in open(path)]
    train, val, test = [], [], []
    for r in rows:
        annotated = [(p, lab) for p, lab in r["phrases"]]
        if r["split"] == "test":
            test += annotated
        elif held_out_for_validation(r):
            val += annotated
        else:
            train += annotated + _labelled_splits(r)
    train = list(dict.fromkeys(train))  # the same phrase twice teaches nothing new
    return Phrases(train, val, test, [r for r in rows if r["split"] == "test"])


def batches(items, size, rng):
    idx = list(range(len(items)))
    rng.shuffle(idx)
    for k in range(0, len(idx), size):
        yield [items[i] for i in idx[k:k + size]]


def evaluate(net, data, embedder, max_words) -> tuple[float, np.ndarray]:
    net.eval()
    with torch.no_grad():
        x, lengths = model.phrase_tensors([p for p, _ in data], embedder, max_words)
        pred = net(x, lengths)[0].argmax(1).numpy()
    truth = np.array([model.LABELS.index(lab) for _, lab in data])
    confusion = np.zeros((3, 3), int)
    np.add.at(confusion, (truth, pred), 1)
    net.train()
    return float((pred == truth).mean()), confusion


def train_one(kind: str, seed: int, args: Args, data: Phrases, embedder) -> tuple[model.PhraseClassifier, dict]:
    """One network from one seed, at its epoch of best validation accuracy."""
    torch.manual_seed(seed)
    rng = random.Random(seed)
    cfg = model.ClassifierConfig(kind=kind, embed_dim=args.embed_dim, hidden=args.hidden, dropout=args.dropout)
    net = model.PhraseClassifier(cfg)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    loss_fn = nn.CrossEntropyLoss()
    losses, val_accs, best = [], [], (-1.0, 0, None)
    for epoch in range(args.epochs):
        total, n = 0.0, 0
        for batch in batches(data.train, args.batch_size, rng):
            x, lengths = model.phrase_tensors([p for p, _ in batch], embedder, cfg.max_words)
            y = torch.tensor([model.LABELS.index(lab) for _, lab in batch])
            loss = loss_fn(net(x, lengths)[0], y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total, n = total + loss.item() * len(batch), n + len(batch)
        losses.append(total / n)
        val_accs.append(evaluate(net, data.val, embedder, cfg.max_words)[0])
        if val_accs[-1] > best[0]:
            best = (val_accs[-1], epoch + 1, copy.deepcopy(net.state_dict()))
        print(f"  {kind:<10} seed {seed} epoch {epoch + 1:>2}/{args.epochs}  loss {losses[-1]:.4f}  "
              f"validation acc {val_accs[-1]:.3f}", flush=True)
    net.load_state_dict(best[2])
    acc, confusion = evaluate(net, data.test, embedder, cfg.max_words)
    return net, {"kind": kind, "seed": seed, "loss": losses, "val_acc": val_accs, "best_val": best[0],
                 "best_epoch": best[1], "final_acc": acc, "confusion": confusion.tolist()}


def end_to_end(rows: list[dict], all_rows: list[dict], classifier: model.Classifier, embedder: Embedder) -> dict:
    """Goal place and constraint labels of whole test instructions, grounded against one map that
    holds every place named in the data (46 places: harder than either world alone)."""
    from services.nlp.parser import Parser

    places = sorted({r["goal"] for r in all_rows if r.get("goal")})
    parser = Parser([{"name": p, "xy": [0.0, 0.0]} for p in places], embedder, classifier=classifier)
    goal_ok = cons_ok = both = 0
    errors = []
    for r in rows:
        parsed = parser.parse(r["text"])
        want_goal = r.get("goal") if r["kind"] == "task" else None
        got_goal = parsed.goal["place"] if parsed.goal else None
        want_labels = sorted(c["label"] for c in r.get("constraints", []) if c.get("label"))
        got_labels = sorted(c.label for c in parsed.constraints if c.label)
        g, c = got_goal == want_goal, got_labels == want_labels
        goal_ok, cons_ok, both = goal_ok + g, cons_ok + c, both + (g and c)
        if not (g and c) and len(errors) < 25:
            errors.append({"text": r["text"], "want": [want_goal, want_labels], "got": [got_goal, got_labels]})
    n = len(rows)
    return {"instructions": n, "goal_acc": goal_ok / n, "constraint_acc": cons_ok / n, "both_acc": both / n,
            "errors": errors, "places": len(places)}


def goal_grounding_check(rows: list[dict], embedder: Embedder) -> dict:
    """How the goal threshold behaves, on the annotated goal phrases of each split: with the
    embeddings alone (lexicons off), how often the right place is accepted / a wrong one is; and
    with everything on, how often a goal whose place is missing from the map is refused."""
    from services.nlp import ground

    places = sorted({r["goal"] for r in rows if r.get("goal")})
    out = {}
    for split in ("train", "test"):
        goal_rows = [r for r in rows if r["split"] == split and r.get("goal") and any(lab == "goal" for _, lab in r["phrases"])]
        bare = ground.Grounder(embedder, [{"name": p, "xy": [0.0, 0.0]} for p in places], use_lexicons=False)
        right = wrong = 0
        for r in goal_rows:
            m = bare.ground_goal(next(p for p, lab in r["phrases"] if lab == "goal"))
            right, wrong = right + (m.place == r["goal"]), wrong + (m.place not in (None, r["goal"]))
        refused = 0
        sample = goal_rows[:150]
        for r in sample:
            g = ground.Grounder(embedder, [{"name": p, "xy": [0.0, 0.0]} for p in places if p != r["goal"]])
            refused += g.ground_goal(next(p for p, lab in r["phrases"] if lab == "goal")).place is None
        out[split] = {"n": len(goal_rows), "embedding_right": right / len(goal_rows),
                      "embedding_wrong": wrong / len(goal_rows), "absent_refused": refused / len(sample)}
    out["threshold"] = ground.GOAL_THRESHOLD
    return out


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for r in results:
        a.semilogy(range(1, len(r["loss"]) + 1), r["loss"], label=r["kind"])
        b.plot(range(1, len(r["val_acc"]) + 1), r["val_acc"], label=r["kind"])
        b.plot([r["best_epoch"]], [r["best_val"]], "k.")
    a.set(xlabel="epoch", ylabel="training loss (cross-entropy)", title="Training loss (kept seed)")
    b.set(xlabel="epoch", ylabel="validation phrase accuracy", title="Validation accuracy (dot: epoch kept)")
    a.legend(), b.legend(), a.grid(alpha=0.3), b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def report(args: Args, kept: list[dict], runs: dict[str, list[dict]], e2e, goals,
           spoken_sets: tuple[list[dict], list[dict], list[dict], list[dict]], data: Phrases, seconds) -> str:
    lines = ["# Phrase classifier: training report", "",
             f"`just train-nlp` ({seconds:.0f} s on {args.threads} CPU threads; seeds {args.seed}–{args.seed + args.seeds - 1} "
             f"for each network, {args.epochs} epochs, Adam lr {args.lr}, batch {args.batch_size}, embedding "
             f"{args.embed_dim}, hidden {args.hidden}, dropout {args.dropout}). Run again on the same machine, "
             "it gives the same weights to the bit.", "",
             f"Training phrases: {len(data.train)} (train split, annotated + our splitter's); validation phrases: "
             f"{len(data.val)} (the annotated phrases of a fixed sixth of the train split's instructions, held out); "
             f"test phrases: {len(data.test)} (annotated phrases of the test split, whose instructions are never "
             "trained on; short phrases such as \"go to the library\" also occur, word for word, in train).", "",
             "Each network is trained from every seed; each run keeps its epoch of best validation accuracy, and the "
             "seed of best validation accuracy is the one kept. The test split takes no part in either choice.", "",
             f"| network | test accuracy, kept seed | test accuracy over the {args.seeds} seeds: mean ± sd (min–max) | "
             "validation accuracy, kept seed | epoch kept | training loss there | paper accuracy | paper loss |",
             "|---|---|---|---|---|---|---|---|"]
    paper = {"lstm": ("82%", "~0.15"), "bilstm": ("88%", "~0.05"), "att-bilstm": ("96%", "~0.006")}
    for r in kept:
        accs = [x["final_acc"] for x in runs[r["kind"]]]
        spread = f"{statistics.mean(accs):.1%} ± {statistics.pstdev(accs):.1%} ({min(accs):.1%}–{max(accs):.1%})"
        lines.append(f"| {r['kind']} | {r['final_acc']:.1%} | {spread} | {r['best_val']:.1%} | {r['best_epoch']} | "
                     f"{r['loss'][r['best_epoch'] - 1]:.4f} | {paper[r['kind']][0]} | {paper[r['kind']][1]} |")
    lines += ["", "![loss curves](loss_curves.png)", ""]
    for r in kept:
        lines += [f"Confusion matrix, {r['kind']}, kept seed (rows: truth, columns: prediction):", "",
                  "| | " + " | ".join(model.LABELS) + " |", "|---|---|---|---|"]
        for lab, row in zip(model.LABELS, r["confusion"]):
            lines.append(f"| {lab} | " + " | ".join(str(v) for v in row) + " |")
        lines.append("")
    lines += ["## Whole instructions (test split)", "",
              f"Parsed with the kept Att-Bi-LSTM, grounded against one map of all {e2e['places']} places named in the data:", "",
              f"- goal place right (or correctly no goal): {e2e['goal_acc']:.1%} of {e2e['instructions']}",
              f"- constraint labels right (as a set): {e2e['constraint_acc']:.1%}",
              f"- both right: {e2e['both_acc']:.1%}", "",
              "The grounding lexicons (place_synonyms.json, coco_synonyms.json) were written with the data, so these "
              "figures are optimistic for instructions written by others; the phrase accuracy is not affected.", "",
              f"## Goal threshold (cosine {goals['threshold']})", "",
              "| split | goal phrases | embeddings alone: right place | embeddings alone: wrong place | "
              "place missing from the map: refused |", "|---|---|---|---|---|"]
    for split in ("train", "test"):
        g = goals[split]
        lines.append(f"| {split} | {g['n']} | {g['embedding_right']:.1%} | {g['embedding_wrong']:.1%} | {g['absent_refused']:.1%} |")
    lines += ["", "With the lexicons on, a place named by one of its listed synonyms is matched verbatim; a word that "
              "names a listed place missing from the map is refused outright. A place found by similarity alone must "
              "also be said word for word, if misspelt or cut short, with its head noun last (`ground._fits`): close "
              "in meaning is not the same place (\"the tea shop\" is not the \"coffee shop\", \"the bus\" not the "
              "\"bus station\"). With the lexicons off this refuses synonyms too (\"the rest area\" for the rest "
              "region), which is the column's cost.", "", "Some errors:", ""]
    lines += [f"- `{e['text']}`: want {e['want']}, got {e['got']}" for e in e2e["errors"][:15]]
    spoken, held_out, statements, speech = spoken_sets  # the development set and the three held-out ones, scored
    by = spoken_counts(spoken)
    verdicts = ["ok", "wrong move", "refused", "other"]
    lines += ["", "## Spoken instructions written to break the parser (`python -m models.nlp.spoken`)", "",
              "Instructions each with what must come of it (a stop, a refusal, a place, the zones), on the campus or lab "
              "map, parsed with the kept Att-Bi-LSTM. A wrong move: the robot would move where it must not, go "
              "elsewhere, lose or shrink a zone asked for, or drive on after a stop. data/spoken.jsonl is a development "
              "set: the rules of services/nlp/speech.py were written against it, so its figures are optimistic. "
              "data/spoken_heldout.jsonl was written afterwards by a second writer who saw neither (`--held-out`), "
              "data/statements_heldout.jsonl (statements about places and things, and the wants and warnings like "
              "them) by a third (`--statements`), data/speech_heldout.jsonl (instructions as a speech recogniser "
              "writes them, from several kinds of speaker) by a fifth (`--speech`). The fourth writer's 203 cases are "
              "the development set's round 5, scored once before its rules were written (185 of 220 ok, 24 wrong "
              "moves).", "",
              "| set | instructions | " + " | ".join(verdicts) + " |", "|---|---|" + "---|" * len(verdicts)]
    for name, results in (("spoken.jsonl (development)", spoken), ("spoken_heldout.jsonl (held out)", held_out),
                          ("statements_heldout.jsonl (held out)", statements),
                          ("speech_heldout.jsonl (held out)", speech)):
        c = spoken_counts(results)["all"]
        lines.append(f"| {name} | {sum(c.values())} | " + " | ".join(str(c[v]) for v in verdicts) + " |")
    lines += ["", "The development set by group:", "",
              "| group | instructions | " + " | ".join(verdicts) + " |", "|---|---|" + "---|" * len(verdicts)]
    for group, c in sorted(by.items(), key=lambda kv: (kv[0] == "all", -kv[1]["wrong move"], kv[0])):
        lines.append(f"| {group} | {sum(c.values())} | " + " | ".join(str(c[v]) for v in verdicts) + " |")
    for title, results in (("Wrong moves left, development set:", spoken), ("Wrong moves, held-out set:", held_out),
                           ("Wrong moves, held-out statements:", statements),
                           ("Wrong moves, held-out speech:", speech)):
        lines += ["", title, ""]
        lines += [f"- `{r['text']}` ({r['map']}): expected {r['expect']}, got {r['got']['kind']}"
                  f"{' ' + r['got']['place'] if r['got']['place'] else ''} {sorted(r['got']['labels'])}"
                  for r in results if r["verdict"] == "wrong move"]
    return "\n".join(lines) + "\n"


def main() -> None:
    args = parse_args()
    torch.set_num_threads(args.threads)
    random.seed(args.seed)
    np.random.seed(args.seed)
    t0 = time.time()
    data = load_phrases(args.data)
    print(f"{len(data.train)} training, {len(data.val)} validation, {len(data.test)} test phrases", flush=True)
    embedder = Embedder()
    embedder.encode(sorted({w for p, _ in data.train + data.val + data.test for w in words(p)}))  # every word once
    runs: dict[str, list[dict]] = {}
    kept, nets = [], {}
    for kind in args.kinds.split(","):
        best = None
        for seed in range(args.seed, args.seed + args.seeds):
            net, r = train_one(kind, seed, args, data, embedder)
            runs.setdefault(kind, []).append(r)
            print(f"{kind} seed {seed}: validation {r['best_val']:.3f} (epoch {r['best_epoch']}), "
                  f"test {r['final_acc']:.3f}", flush=True)
            if best is None or r["best_val"] > best[1]["best_val"]:
                best = (net, r)
        nets[kind] = best[0]
        kept.append(best[1])
    out = Path(args.out)
    chosen = nets["att-bilstm"]
    all_rows = [json.loads(line) for line in open(args.data)]
    e2e = end_to_end(data.test_rows, all_rows, model.Classifier(chosen, embedder), embedder)
    print(f"end to end: goal {e2e['goal_acc']:.3f}, constraints {e2e['constraint_acc']:.3f}", flush=True)
    goals = goal_grounding_check(all_rows, embedder)
    spoken = [spoken_score(model.Classifier(chosen, embedder), embedder, path)
              for path in (SPOKEN, SPOKEN_HELD_OUT, STATEMENTS_HELD_OUT, SPEECH_HELD_OUT)]
    print(f"spoken instructions: {[spoken_counts(s)['all'] for s in spoken]}", flush=True)
    model.save(chosen, out / "phrase_classifier.pt", {r["kind"]: r["final_acc"] for r in kept})
    plot(kept, out / "loss_curves.png")
    (out / "REPORT.md").write_text(report(args, kept, runs, e2e, goals, spoken, data, time.time() - t0))
    print(f"wrote {out / 'phrase_classifier.pt'}, {out / 'REPORT.md'}, {out / 'loss_curves.png'}")


if __name__ == "__main__":
    main()
