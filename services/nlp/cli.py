"""`snhi parse` and `snhi classify`: the parser and the phrase classifier from the command line.

    snhi parse --map MAP.json "go to the cafe and keep away from people"
    snhi parse --map MAP.json --jsonl < instructions.txt      # one JSON object per input line
    snhi parse --map campus --why "go to the cafe, just kidding"   # and what the service makes of it
    snhi classify < phrases.txt                               # one phrase per line
"""

from __future__ import annotations

import argparse
import json
import sys


def add_parse_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("text", nargs="?", help="the instruction (or use --jsonl)")
    parser.add_argument("--map", required=True, help="semantic map JSON ({name, places: [{name, xy}]}) or a world name")
    parser.add_argument("--jsonl", action="store_true", help="read one instruction per stdin line")
    parser.add_argument("--why", action="store_true",
                        help="also print what the service makes of it: kind (task, followup, stop, none), the "
                             "reason nothing is done, what was said and not acted on, constraints not grounded")


def run_parse(args: argparse.Namespace) -> int:
    from services.nlp.embed import shared_embedder
    from services.nlp.parser import Parser, load_places

    if (args.text is None) == (not args.jsonl):
        print("snhi parse: give TEXT or --jsonl (not both)", file=sys.stderr)
        return 2
    parser = Parser(load_places(args.map), shared_embedder())
    texts = (line.rstrip("\n") for line in sys.stdin) if args.jsonl else [args.text]
    for text in texts:
        result = parser.parse(text).to_json()
        print(json.dumps(result if args.why else evaluation_view(result)), flush=True)
    return 0


def evaluation_view(result: dict) -> dict:
    """Exactly the evaluation interface: phrases, goal, constraints with a COCO label."""
    return {"phrases": result["phrases"], "goal": result["goal"],
            "constraints": [c for c in result["constraints"] if c["label"]]}


def add_classify_args(parser: argparse.ArgumentParser) -> None:
    pass


def run_classify(args: argparse.Namespace) -> int:
    from services.nlp import model
    from services.nlp.embed import shared_embedder
    from services.nlp.parser import WEIGHTS

    classifier = model.load(WEIGHTS, shared_embedder())
    for line in sys.stdin:
        text = line.rstrip("\n")
        (label, probs, _), = classifier.predict([text])
        print(json.dumps({"text": text, "label": label, "p": {k: round(v, 4) for k, v in probs.items()}}), flush=True)
    return 0
