"""Long recordings split into parts (shared/mcaplog.py): each part a whole MCAP file, the parts read
back as one recording in any order, the oldest deleted to bound the disk, the writer's memory
bounded, and the tools saying when only some parts were given."""

from __future__ import annotations

import random
import subprocess
import time
import tracemalloc

from mcap.reader import make_reader

from shared import keys, mcaplog, messages
from tests.conftest import ROOT, output, snhi_cmd, stop, wait_until

ODOM = keys.ODOM.key("tb1")


def _odom(i: int) -> bytes:
    return messages.encode(messages.Odometry(x=float(i), y=0.0, yaw=0.0, stamp=1000.0 + i))


def _write(path, n: int, **split) -> mcaplog.LogWriter:
    """n odometry samples one second apart, a chunk each, as the recorder flushes."""
    with mcaplog.LogWriter(path, **split) as w:
        for i in range(n):
            w.write(ODOM, _odom(i), log_time=1000.0 + i)
            w.flush()
    return w


def test_a_long_recording_goes_on_in_whole_parts_that_read_back_as_one(tmp_path):
    first = tmp_path / "all.mcap"
    told = []
    w = _write(first, 50, split_seconds=10, on_part=lambda path, deleted: told.append((path.name, deleted)))
    names = ["all.mcap"] + [f"all.{n}.mcap" for n in range(1, 5)]
    assert [p.name for p in w.parts] == names and told == [(n, []) for n in names[1:]]
    for part in w.parts:  # each part is closed: its summary says what it holds
        with open(part, "rb") as f:
            assert make_reader(f).get_summary().statistics.message_count == 10
    shuffled = sorted(tmp_path.glob("all*.mcap"), key=lambda _: random.random())  # a glob's order is the shell's
    assert mcaplog.recording(shuffled) == w.parts
    samples = list(mcaplog.read_raw(shuffled))
    assert [s.payload for s in samples] == [_odom(i) for i in range(50)]
    assert [s.sequence for s in samples] == list(range(1, 51))  # numbered on across parts
    info = mcaplog.summarize(shuffled)
    assert (info["messages"], info["duration"], len(info["parts"])) == (50, 49.0, 5)
    assert [p["part"] for p in info["parts"]] == [0, 1, 2, 3, 4]
    assert mcaplog.left_out(shuffled) == []


def test_a_part_ends_at_a_size_and_keep_bytes_deletes_the_oldest(tmp_path):
    told = []
    w = _write(tmp_path / "run.mcap", 300, split_bytes=4000, keep_bytes=10_000,
               on_part=lambda path, deleted: told.append([d.name for d in deleted]))
    on_disk = sorted(tmp_path.glob("*.mcap"))
    assert set(on_disk) == set(w.parts) and len(on_disk) >= 2
    assert sum(p.stat().st_size for p in w.parts[:-1]) <= 10_000  # the closed parts kept; the last one grows on
    deleted = [name for names in told for name in names]
    assert "run.mcap" in deleted and not set(deleted) & {p.name for p in w.parts}
    samples = list(mcaplog.read_raw(on_disk))  # what is left reads in order, up to the last sample
    assert samples[-1].payload == _odom(299)
    assert [s.sequence for s in samples] == list(range(samples[0].sequence, 301))


def test_the_writers_index_stays_bounded_when_split(tmp_path):
    """The mcap library keeps an index entry per chunk until the file closes: about 6 MB an hour of
    one-second chunks in the dataflow's recorder. Split, only one part's entries are held."""
    def held_after(chunks: int, **split) -> int:
        tracemalloc.start()
        with mcaplog.LogWriter(tmp_path / f"m{chunks}-{len(split)}.mcap", **split) as w:
            for i in range(chunks):
                for k in range(20):  # 20 channels, as the dataflow's recorder has about 40
                    w.write(f"snhi/tb1/k{k}", b"x", log_time=1000.0 + i)
                w.flush()
            held = tracemalloc.get_traced_memory()[0]
        tracemalloc.stop()
        return held

    whole_short, whole_long = held_after(300), held_after(1200)
    split_short, split_long = held_after(300, split_seconds=300), held_after(1200, split_seconds=300)
    assert whole_long - whole_short > 500_000  # unsplit, it grows with the length of the recording
    assert split_long - split_short < (whole_long - whole_short) / 10


def test_tools_read_the_parts_as_one_and_say_when_some_are_left_out(tmp_path):
    _write(tmp_path / "all.mcap", 30, split_seconds=10)
    parts = [str(p) for p in sorted(tmp_path.glob("all*.mcap"))]
    assert mcaplog.left_out(tmp_path / "all.mcap") == [tmp_path / "all.1.mcap", tmp_path / "all.2.mcap"]
    copy = tmp_path / "copy.mcap"  # a copy of a part is not a part left out
    copy.write_bytes((tmp_path / "all.1.mcap").read_bytes())
    assert mcaplog.left_out([copy, tmp_path / "all.mcap", tmp_path / "all.2.mcap"]) == []

    one = subprocess.run(snhi_cmd("info", str(tmp_path / "all.mcap")), cwd=ROOT, capture_output=True, text=True,
                         timeout=30)
    assert one.returncode == 0 and "10 messages" in one.stdout
    assert "parts not given (all.1.mcap, all.2.mcap); to read it all, give all*.mcap" in one.stderr
    every = subprocess.run(snhi_cmd("info", *reversed(parts)), cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert every.returncode == 0 and every.stderr == ""
    assert "all.mcap (3 parts): 30 messages, 29.00 s" in every.stdout and "part   2" in every.stdout


def test_the_recorder_splits_a_live_recording_and_its_parts_replay_as_one(router, tmp_path):
    first, copy = tmp_path / "all.mcap", tmp_path / "copy.mcap"
    sent = [(ODOM, _odom(i)) for i in range(40)]
    rec = router.spawn("record", "--out", str(first), "--split-minutes", "0.01", "--flush-every", "0.2")
    assert wait_until(lambda: "recording" in output(rec), 20.0), output(rec)
    with router.node("source") as src:
        pub = src.publisher(ODOM)
        assert pub.wait_for_subscribers(10.0)
        for _, payload in sent:  # 4 s: a new part each 0.6 s
            pub.put(payload)
            time.sleep(0.1)
        time.sleep(0.5)
    assert stop(rec) == 0, output(rec)
    parts = list(tmp_path.glob("all*.mcap"))
    assert len(parts) >= 4, output(rec)
    assert output(rec).count('"recording"') == len(parts)  # where it goes on is said each time
    assert [(s.key, s.payload) for s in mcaplog.read_raw(parts)] == sent

    rec2 = router.spawn("record", "--out", str(copy))
    assert wait_until(lambda: "recording" in output(rec2), 20.0), output(rec2)
    time.sleep(0.5)
    replay = subprocess.run(snhi_cmd("replay", *map(str, parts), "--fast", "--wait", "5", *router.args()),
                            cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert replay.returncode == 0 and "only part" not in replay.stderr, replay.stderr
    assert wait_until(lambda: sum(1 for _ in mcaplog.read_raw(copy)) >= len(sent), 10.0)
    stop(rec2)
    assert [(s.key, s.payload) for s in mcaplog.read_raw(copy)] == sent
