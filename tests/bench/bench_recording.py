"""The MCAP writer (shared/mcaplog.py) on the dataflow's mix of samples: write throughput into one file
against the same samples split into parts, the time a split takes, and the writer's index memory
after an hour of one-second chunks, split and not."""

from __future__ import annotations

import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from shared import keys, messages
from shared.mcaplog import LogWriter
from tests.bench.bench_transport import rgbd_payload


def second_of_traffic(rng: np.random.Generator) -> list[tuple[str, bytes, float]]:
    """One second as the recorder hears it (the soak test's rates): camera 10 Hz, both lasers
    10 Hz, odometry 20 Hz, commands and local paths 10 Hz; (key, payload, offset in s)."""
    frame = rgbd_payload()
    scan = messages.encode(messages.LaserScan(angle_min=-1.57, angle_increment=0.006, range_max=6.0,
                                              ranges=rng.random(512, dtype=np.float32) * 6))
    odom = messages.encode(messages.Odometry(x=1.0, y=2.0, yaw=0.3, v=0.5, w=0.1))
    cmd = messages.encode(messages.VelocityCommand(v=0.5, w=0.1))
    path = messages.encode(messages.Path(poses=rng.random((40, 2), dtype=np.float32), kind="local"))
    out = []
    for k in range(10):
        t = k / 10
        out += [(keys.RGBD.key("tb1"), frame, t), (keys.SCAN.key("tb1"), scan, t), (keys.SCAN_REAR.key("tb1"), scan, t),
                (keys.CMD_VEL.key("tb1"), cmd, t), (keys.LOCAL_PATH.key("tb1"), path, t),
                (keys.ODOM.key("tb1"), odom, t), (keys.ODOM.key("tb1"), odom, t + 0.05)]
    return out


def write(folder: Path, seconds: int, traffic, **split) -> tuple[float, list[float], int]:
    """(seconds taken, seconds of each write that split, parts) for `seconds` of traffic, flushed each second."""
    took, splits = 0.0, []
    with LogWriter(Path(tempfile.mkdtemp(dir=folder)) / "all.mcap", **split) as w:
        for s in range(seconds):
            for key, payload, dt in traffic:
                parts = len(w.parts)
                t0 = time.perf_counter()
                w.write(key, payload, log_time=1000.0 + s + dt)
                spent = time.perf_counter() - t0
                took += spent
                if len(w.parts) != parts:
                    splits.append(spent)
            t0 = time.perf_counter()
            w.flush()
            took += time.perf_counter() - t0
        n = len(w.parts)
    return took, splits, n


def index_memory(folder: Path, chunks: int, **split) -> float:
    """MB the writer holds after `chunks` one-second chunks of 40 channels (tiny samples: only the index)."""
    tracemalloc.start()
    with LogWriter(Path(tempfile.mkdtemp(dir=folder)) / "all.mcap", **split) as w:
        for i in range(chunks):
            for k in range(40):
                w.write(f"snhi/tb1/k{k}", b"x", log_time=1000.0 + i)
            w.flush()
        held = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    return held / 1e6


def run(quick: bool = False) -> dict:
    seconds, hour, rounds = (20, 600, 1) if quick else (300, 3600, 3)
    traffic = second_of_traffic(np.random.default_rng(0))
    per_second = sum(len(p) for _, p, _ in traffic)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        whole, parted, splits = [], [], []
        for _ in range(rounds):  # alternately, the best of each: the machine is shared
            whole.append(write(folder, seconds, traffic)[0])
            # as the recorder splits (a size bound too: its check is a tell() per sample), but each 10 s
            took, split_times, parts = write(folder, seconds, traffic, split_seconds=10, split_bytes=1 << 30)
            parted.append(took)
            splits += split_times
        whole, parted = min(whole), min(parted)
        mem_whole = index_memory(folder, hour)
        mem_split = index_memory(folder, hour, split_seconds=600)
    n = seconds * len(traffic)
    return {
        "title": "Recording: the MCAP writer on the dataflow's mix",
        "rows": [
            {"metric": f"write, one file ({seconds} s of traffic, {per_second / 1e6:.2f} MB/s of payload)",
             "value": f"{n / whole:,.0f} samples/s, {seconds * per_second / whole / 1e6:.0f} MB/s"},
            {"metric": "write, split each 10 s of log time",
             "value": f"{n / parted:,.0f} samples/s ({parts} parts)",
             "baseline": f"{whole / parted:.2f}x the speed of one file"},
            {"metric": "a split (close the part, open the next), median / max",
             "value": f"{np.median(splits) * 1e3:.1f} / {max(splits) * 1e3:.1f} ms" if splits else "-"},
            {"metric": f"writer index memory after {hour // 60} min of 1-s chunks, 40 channels, split each 10 min",
             "value": f"{mem_split:.1f} MB", "baseline": f"{mem_whole:.1f} MB unsplit"},
        ],
        "notes": f"Time is the writer's own (write and flush calls), best of {rounds} alternate rounds, zstd chunks "
                 "of 1 MB, each run into a folder of its own. A recorder "
                 f"keeps up while it writes faster than the {per_second / 1e6:.2f} MB/s the dataflow sends it. A split "
                 "here closes a 10-s part; closing an hour-long part of the live dataflow (its summary holds an index "
                 "entry per chunk) took about 28 ms in the live check of 2026-12-25.",
    }
