"""Parse + ground latency of the nlp service on the CPU, and how it grows with instruction length
(the paper's Fig. of time against sentence count). Baseline in the same run: splitting + the
classifier alone, without grounding."""

from __future__ import annotations

import time

import numpy as np
import torch

from services.nlp.embed import shared_embedder
from services.nlp.parser import Parser, load_places
from services.nlp.split import split_phrases

FOUR = "go to the thrift shop to buy some water and watch out the table in the shop and you know, keep away from the people"
CLAUSES = ["go to the cafe", "keep away from the people", "you know", "watch out for the bikes", "mind the tables",
           "please", "stay clear of the dogs", "don't bump into the benches"]


def timed(fn, n: int) -> np.ndarray:
    out = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return np.array(out) * 1e3


def run(quick: bool = False) -> dict:
    torch.set_num_threads(2)
    parser = Parser(load_places("campus"), shared_embedder())
    n = 30 if quick else 200
    for _ in range(10):
        parser.parse(FOUR)  # warm-up: kernels, caches
    full = timed(lambda: parser.parse(FOUR), n)
    base = timed(lambda: parser.classify(split_phrases(FOUR)), n)
    rows = [{"metric": "parse + ground, 4-phrase instruction, p50 / p99 ms",
             "value": f"{np.percentile(full, 50):.2f} / {np.percentile(full, 99):.2f}",
             "baseline": f"split + classify only {np.percentile(base, 50):.2f} / {np.percentile(base, 99):.2f}",
             "target": "p50 < 10 ms", "ok": bool(np.percentile(full, 50) < 10)}]
    fresh = iter(range(10**6))
    cold = timed(lambda: parser.parse(f"go to the cafe number {next(fresh)} and keep away from the people"), max(20, n // 4))
    rows.append({"metric": "parse + ground with a never-seen goal phrase (embedding computed), p50 / p99 ms",
                 "value": f"{np.percentile(cold, 50):.2f} / {np.percentile(cold, 99):.2f}", "baseline": "",
                 "target": "", "ok": None})
    for k in (1, 2, 4, 8):
        text = ", and ".join(CLAUSES[:k])
        t = timed(lambda: parser.parse(text), max(10, n // 4))
        rows.append({"metric": f"{k} phrase(s), p50 ms", "value": f"{np.percentile(t, 50):.2f}", "baseline": "",
                     "target": "", "ok": None})
    return {"title": "NLP: parse + ground on the CPU (2 threads)", "rows": rows,
            "notes": "Repeated instructions hit the embedding cache for words and goal spans: this is the steady "
                     "state of a service that hears similar sentences; a never-seen goal phrase adds one MiniLM "
                     "encode (~5-8 ms). Parse + ground includes the rules of services/nlp/speech.py (stops, "
                     "take-backs, negations, questions) and the place spans of ground.py: on 2026-12-23 they took the "
                     "ratio to split + classify from 1.3 to 1.8-2.4 over two runs (written first without an index by first "
                     "word: 3.1); on 2026-12-24 \"them\", the constraint said after the goal's place and the "
                     "word-for-word check of similar places left it at 1.9-2.0 over three runs; later that day, on "
                     "a slower machine (split + classify 1.4 ms against 0.65 ms), the rules for what is only told "
                     "(\"I went to the library\") took it to 2.4 over three runs, against 2.2-2.3 over two runs of "
                     "the code before them there and then. The thirty-fifth session's rules (distances in words, "
                     "later times, the no-label lexicon, \"did you mean\") left it at 2.2; the thirty-sixth's (own "
                     "going told, later times in words, smaller units) gave 2.3-3.2 over three runs against "
                     "2.7 over two of the code before them, run back to back on a loaded machine: within its noise. "
                     "The thirty-eighth's (a distance said in a phrase of its own, a place said first, an object "
                     "said to be at a place, questions about a thing) cost 1.10-1.24x the code before them in the "
                     "bench's instruction's p50, timed alternately three times each on a machine at load 1-1.5 "
                     "(2.4-4.4 ms against 2.2-3.7 ms). The thirty-ninth's (indefinite objects, on the way to a "
                     "place not on the map, a goal said with a constraint for later) measured 0.73-1.02x, timed "
                     "the same way at load 0.3-1.0 (2.77-2.98 ms against 2.82-4.07 ms): no cost that shows."}
