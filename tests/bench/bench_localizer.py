"""The localizer (services/localizer/mcl.py): its error against the simulator's truth on drives through
the campus among its people, next to dead reckoning on the same wheel odometry; how soon it says it
is lost when the robot is carried off, next to its particles' spread alone, and how soon it finds
the robot again; where the search of the whole map (relocate.py) finds a robot set down anywhere,
next to particles spread over the whole map; and the time one filter update takes (both lasers,
500 particles), next to scoring every reading, and beside a search of the whole map on its thread,
next to the same loop with none."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from services.localizer.evaluate import WATCH_S, carried, drive, set_down
from services.localizer.mcl import Mcl, MclConfig
from services.localizer.relocate import GlobalSearch
from services.sim.laser import LaserConfig
from services.sim.odometry import WheelNoise
from services.sim.simulation import SimConfig, Simulation
from shared.scans import rays

PLACES = ["fountain", "cafe", "library", "playground"]
STRONG = WheelNoise(scale_v=0.06, scale_w=0.15, noise_v=0.15, noise_w=0.15, noise_w_per_m=0.03)


def update_times(config: MclConfig, n: int) -> tuple[np.ndarray, np.ndarray]:
    """ms per update on the robot's scans at its start, the particles moved a step each time, and ms
    per see-through check of the same scans."""
    sim = Simulation("campus", seed=0, config=SimConfig(camera_enabled=False))
    readings = rays(sim.laser_scan()) + rays(sim.laser_scan(rear=True))
    mcl = Mcl(sim.world.static_occupancy, config)
    mcl.reset(sim.robot_pose)
    updates, checks = [], []
    for i in range(n):
        t0 = time.perf_counter()
        mcl.update((0.1 * i, 0.0, 0.0), readings)
        t1 = time.perf_counter()
        mcl.see_through(sim.robot_pose, readings)
        updates.append(t1 - t0), checks.append(time.perf_counter() - t1)
    sim.close()
    return 1e3 * np.asarray(updates), 1e3 * np.asarray(checks)


def beside_a_search(searches: int) -> dict[str, np.ndarray]:
    """ms per update at 10 Hz while a search of the whole map runs on a thread of its own (as in the
    node), and in the same loop with none; s per search, beside the updates and alone."""
    sim = Simulation("campus", seed=0, config=SimConfig(camera_enabled=False))
    readings = rays(sim.laser_scan()) + rays(sim.laser_scan(rear=True))
    mcl = Mcl(sim.world.static_occupancy)
    mcl.reset(sim.robot_pose)
    search, t = GlobalSearch(mcl), {k: [] for k in ("beside", "quiet", "search_beside", "search_alone")}

    def update(into: list) -> None:  # one scan's update, then the rest of its tenth of a second
        t0 = time.perf_counter()
        mcl.update((0.1 * mcl.updates, 0.0, 0.0), readings)
        into.append(time.perf_counter() - t0)
        time.sleep(max(0.0, 0.1 - into[-1]))

    with ThreadPoolExecutor(1) as pool:
        for _ in range(searches):
            t["search_alone"].append(search.find(readings).seconds)
            for _ in range(10):
                update(t["quiet"])
            verdict = pool.submit(search.find, readings)
            while not verdict.done():
                update(t["beside"])
            t["search_beside"].append(verdict.result().seconds)
    sim.close()
    return {k: np.asarray(v) * (1e3 if k in ("beside", "quiet") else 1.0) for k, v in t.items()}


def run(quick: bool = False) -> dict:
    seeds = [0] if quick else [0, 1, 2]
    rows = []
    for label, wheel in (("default wheel noise", WheelNoise()), ("three times the noise", STRONG)):
        runs = [drive("campus", PLACES, seed, wheel=wheel) for seed in seeds]
        loc = [r["localizer"] for r in runs]
        dead = [r["dead_reckoning"] for r in runs]
        worst = max(x["max_m"] for x in loc)
        rows.append({"metric": f"pose error, {label}: median / p95 / max m ({len(runs)} drives, "
                               f"{sum(r['sim_time_s'] for r in runs):.0f} s, {sum(r['scans'] for r in runs)} scans)",
                     "value": f"{np.median([x['median_m'] for x in loc]):.3f} / {max(x['p95_m'] for x in loc):.3f} / "
                              f"{worst:.3f}",
                     "baseline": f"dead reckoning {np.median([x['median_m'] for x in dead]):.3f} / "
                                 f"{max(x['p95_m'] for x in dead):.3f} / {max(x['max_m'] for x in dead):.3f}",
                     "target": "max < 0.3 m", "ok": worst < 0.3})
        rows.append({"metric": f"heading error, {label}: max deg", "value": f"{max(x['heading_max_deg'] for x in loc):.2f}",
                     "baseline": f"dead reckoning {max(x['heading_max_deg'] for x in dead):.2f}"})
        lost = max(x["lost_pct"] for x in loc)
        rows.append({"metric": f"time said lost on these drives, {label}: worst drive %; worst error of a pose "
                               "published (none while lost) m",
                     "value": f"{lost:.2f}; {max(x['published_max_m'] for x in loc):.3f}",
                     **({"target": "0 % at the default noise (no false alarm)", "ok": lost == 0}
                        if label.startswith("default") else {})})
    mount = (0.15, 0.05)  # the front laser ahead and to the left, the rear one opposite
    runs = [drive("campus", PLACES, seed, laser=LaserConfig(mount=(*mount, 0.0))) for seed in seeds]
    loc = [r["localizer"] for r in runs]
    worst = max(x["max_m"] for x in loc)
    rows.append({"metric": f"pose error, lasers at ({mount[0]:g}, {mount[1]:g}) m and opposite, default wheel noise: "
                           f"median / p95 / max m ({len(runs)} drives)",
                 "value": f"{np.median([x['median_m'] for x in loc]):.3f} / {max(x['p95_m'] for x in loc):.3f} / {worst:.3f}",
                 "baseline": "lasers at the centre: the first row", "target": "max < 0.3 m", "ok": worst < 0.3})
    for distance in (1.0, 2.0, 4.0):
        runs = [carried("campus", distance, seed) for seed in (range(2) if quick else range(6))]
        said = [r["lost_after_s"] for r in runs if r["lost_after_s"] is not None]
        spread = [r for r in runs if r["spread_alone_after_s"] is not None]
        rows.append({"metric": f"carried {distance:g} m: said lost within {WATCH_S:g} s, runs; median s after",
                     "value": f"{len(said)} of {len(runs)}; {np.median(said):.1f} s" if said else f"0 of {len(runs)}",
                     "baseline": f"spread alone: {len(spread)} of {len(runs)}",
                     "target": "every run, within 1 s", "ok": len(said) == len(runs) and max(said) <= 1.0})
        found = [r for r in runs if r["found_after_s"] is not None]
        alone = carried("campus", distance, 0, relocate_after=0.0)
        rows.append({"metric": f"carried {distance:g} m, held while lost: found again within {WATCH_S:g} s, runs; median / max s "
                               "after the carry; worst error then m",
                     "value": f"{len(found)} of {len(runs)}; " + (
                         f"{np.median([r['found_after_s'] for r in found]):.1f} / {max(r['found_after_s'] for r in found):.1f} s; "
                         f"{max(r['error_when_found_m'] for r in found):.2f} m" if found else "-"),
                     "baseline": "without the search of the whole map (seed 0): "
                                 + ("found" if alone["found_after_s"] is not None else "not found"),
                     "target": "every run, the error under 0.3 m",
                     "ok": len(found) == len(runs) and max(r["error_when_found_m"] for r in found) < 0.3})
    one = [carried("campus", 2.0, seed, use_rear=False) for seed in (range(2) if quick else range(6))]
    found = [r for r in one if r["found_after_s"] is not None]
    rows.append({"metric": f"carried 2 m with one 180-degree laser (no rear), held while lost: found again within "
                           f"{WATCH_S:g} s, runs; median s after the carry; worst error then m",
                 "value": f"{len(found)} of {len(one)}; " + (
                     f"{np.median([r['found_after_s'] for r in found]):.1f} s; "
                     f"{max(r['error_when_found_m'] for r in found):.2f} m" if found else "-"),
                 "baseline": "both lasers: the carried 2 m row"})
    for world in ("campus", "lab"):
        r = set_down(world, 5 if quick else 20)
        ours, uniform = r["search"], next(v for k, v in r.items() if k.startswith("uniform ") and isinstance(v, dict))
        rows.append({"metric": f"set down at {r['poses']} random poses of the {world} among its people: right / wrong / "
                               "no answer (search of the whole map; s a search, median / max)",
                     "value": f"{ours['right']} / {ours['wrong']} / {ours['no answer']} "
                              f"({r['search_s_median']:.2f} / {r['search_s_max']:.2f} s; right ones off by "
                              f"{r['search_right_error_median_m']} / {r['search_right_error_max_m']} m)",
                     "baseline": f"10,000 particles over the whole map, 3 s of scans (AMCL's global localisation): "
                                 f"{uniform['right']} / {uniform['wrong']} / {uniform['no answer']}",
                     "target": "no wrong answer", "ok": ours["wrong"] == 0})
    n = 50 if quick else 300
    ours, checks = update_times(MclConfig(), n)
    every, _ = update_times(MclConfig(beams=10_000), n // 3)
    rows.append({"metric": "one update (both lasers, 500 particles, 90 readings scored), p50 / p99 ms",
                 "value": f"{np.median(ours):.2f} / {np.percentile(ours, 99):.2f}",
                 "baseline": f"every reading scored (1,022): {np.median(every):.2f} ms p50",
                 "target": "p99 < 20 ms (10 Hz scans)", "ok": bool(np.percentile(ours, 99) < 20)})
    t = beside_a_search(2 if quick else 6)
    during, quiet = t["beside"], t["quiet"]
    rows.append({"metric": f"one update while a search of the whole map runs on its own thread ({len(during)} updates "
                           f"at 10 Hz, {len(t['search_alone'])} searches), p50 / p99 ms; the search's s, median",
                 "value": f"{np.median(during):.2f} / {np.percentile(during, 99):.2f}; "
                          f"{np.median(t['search_beside']):.2f} s",
                 "baseline": f"the same loop with no search: {np.median(quiet):.2f} / {np.percentile(quiet, 99):.2f} ms; "
                             f"a search alone {np.median(t['search_alone']):.2f} s (in the loop, it held every scan "
                             "that long)",
                 "target": "p99 < 20 ms (10 Hz scans)", "ok": bool(np.percentile(during, 99) < 20)})
    rows.append({"metric": "the see-through check at every scan (120 readings ray-cast), p50 / p99 ms",
                 "value": f"{np.median(checks):.2f} / {np.percentile(checks, 99):.2f}",
                 "baseline": f"{np.median(checks) / np.median(ours):.2f} x an update"})
    return {"title": "Localizer: pose error against the truth, and update time", "rows": rows,
            "notes": "Drives to the fountain, cafe, library and playground in turn among the campus's people "
                     "(services/localizer/evaluate.py: a carrot on the true pose, so every run drives the same "
                     "way), seeds 0-2; dead reckoning is the same wheel odometry from the known start. "
                     "The error is that of the pose the node publishes (the last correction composed with the "
                     "newest odometry), at every scan. On 2026-12-25 the simulated wheel noise became a random walk "
                     "(its variance grows with the motion, whatever the step; before, its sd did, so at the 20 Hz step "
                     "it was weaker): the same drives then gave 0.035 / 0.102 / 0.203 m and 0.043 / 0.145 / 0.186 m. "
                     "Wider motion noise (alpha) or a wider sigma_hit did not bring the worst case under the new "
                     "noise down (0.34-0.54 m at three times it, seeds 0-2). Carried: driving towards the first "
                     "place, the robot is lifted after 15 s to free space the distance away (a random direction, "
                     "seeds 0-5), its wheels still, and held still while lost, as the navigator holds it; lost is "
                     "the node's rule (services/localizer/lost.py: the spread, or the readings through the map's "
                     "walls at the pose, the mean of 1 s of scans); lost 3 s, the map is searched, and found is "
                     "when the lost rule first says so after two searches, the second on a scan at least a second "
                     "after the first, agreed (or the filter's "
                     "own search found it first), the error that of the pose then; each search's verdict is heard "
                     "at the first scan 2 s (relocate.py SEARCH_S) after the one it searched, about as late as the "
                     "node hears it from the search's thread (until 2026-12-25 the evaluation heard it at once: "
                     "4.6-5.1 s at 2 and 4 m). Set down: "
                     "evaluate.py set_down, seed 0 (right: within 0.5 m and 0.15 rad, where the filter started round "
                     "it settles; the particles' answer counts only once they gather within 0.5 m)."}
