"""`just bench [NAME ...]`: run tests/bench/bench_*.py and rewrite tests/bench/RESULTS.md.

Each module's `run()` returns {"title", "rows": [{"metric", "value", "baseline", "target", "ok"}],
"notes"}. Results of benches not run this time are kept from the previous run, with their dates.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from pathlib import Path

# as on the robot (services/onboard/__init__.py): one BLAS thread, set before numpy is imported
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

HERE = Path(__file__).parent
RESULTS_JSON = HERE / "results.json"
RESULTS_MD = HERE / "RESULTS.md"


def machine() -> str:
    load = os.getloadavg()[0]  # other work on the machine while it ran: read the figures in its light
    return (f"{platform.machine()}, {os.cpu_count()} CPUs, load average {load:.1f} at the start, "
            f"Python {platform.python_version()}, {platform.platform()}")


def render(results: dict) -> str:
    lines = ["# Benchmark results", "",
             "Written by `just bench` (`python -m tests.bench.run`); rerun one with `just bench NAME`.",
             "Machines here are shared and noisy: compare the ratios against the baseline measured in the same run.", ""]
    for name in sorted(results):
        r = results[name]
        lines += [f"## {r['title']}", "",
                  f"`just bench {name}` on {r['date']} ({r['machine']}, {r['seconds']:.0f} s)", "",
                  "| metric | value | baseline in the same run | target | met |", "|---|---|---|---|---|"]
        for row in r["rows"]:
            met = {True: "yes", False: "**no**", None: ""}[row.get("ok")]
            lines.append(f"| {row['metric']} | {row['value']} | {row.get('baseline', '')} | {row.get('target', '')} | {met} |")
        if r.get("notes"):
            lines += ["", r["notes"]]
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    available = sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))
    parser = argparse.ArgumentParser(prog="just bench")
    parser.add_argument("names", nargs="*", help=f"which (default all): {', '.join(available)}")
    parser.add_argument("--quick", action="store_true", help="fewer samples (a smoke run; results not saved)")
    args = parser.parse_args(argv)
    unknown = set(args.names) - set(available)
    if unknown:
        parser.error(f"unknown bench {sorted(unknown)}; have {available}")
    results = json.loads(RESULTS_JSON.read_text()) if RESULTS_JSON.exists() else {}
    for name in args.names or available:
        print(f"bench {name} ...", flush=True)
        module = importlib.import_module(f"tests.bench.bench_{name}")
        t, where = time.time(), machine()
        r = module.run(quick=args.quick)
        r.update(date=time.strftime("%Y-%m-%d %H:%M"), machine=where, seconds=time.time() - t)
        for row in r["rows"]:
            print(f"  {row['metric']}: {row['value']}  {row.get('baseline', '')}", flush=True)
        results[name] = r
    if args.quick:
        return 0
    RESULTS_JSON.write_text(json.dumps(results, indent=1) + "\n")
    RESULTS_MD.write_text(render(results))
    print(f"wrote {RESULTS_MD}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
