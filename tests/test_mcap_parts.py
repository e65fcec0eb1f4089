"""Long recordings split into parts (shared/mcaplog.py): each part a whole MCAP file, the parts read
back as one recording in any order, the oldest deleted to bound the disk, the writer's memory
bounded, and the tools saying when only some parts were given."""

from __future__ import annotations

import random
import subprocess
import time
import tracemalloc

import pytest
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
    assert mcaplog.notes(shuffled) == []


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
    assert mcaplog.notes(tmp_path / "all.mcap") == [
        f"only part of the recording is read: it has parts not named (all.1.mcap, all.2.mcap); to read it all, "
        f"name {tmp_path}/all*.mcap"]
    one = subprocess.run(snhi_cmd("info", str(tmp_path / "all.mcap")), cwd=ROOT, capture_output=True, text=True,
                         timeout=30)
    assert one.returncode == 0 and "10 messages" in one.stdout and "parts not named" in one.stderr
    every = subprocess.run(snhi_cmd("info", *reversed(parts)), cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert every.returncode == 0 and every.stderr == ""
    assert "all.mcap and 2 file(s) after it: 30 messages, 29.00 s" in every.stdout and "part   2" in every.stdout


def test_a_copy_a_gap_and_a_second_recording_are_said_and_a_part_is_never_read_twice(tmp_path):
    _write(tmp_path / "all.mcap", 30, split_seconds=10)
    copy = tmp_path / "all.1.copy.mcap"  # matches all*.mcap
    copy.write_bytes((tmp_path / "all.1.mcap").read_bytes())
    files = sorted(tmp_path.glob("all*.mcap"))
    assert len(list(mcaplog.read_raw(files))) == 30
    assert mcaplog.notes(files) == ["1 file(s) named hold a part named already (a copy, or a file named twice): read once"]
    copy.unlink()
    (tmp_path / "all.1.mcap").unlink()
    assert mcaplog.notes(sorted(tmp_path.glob("all*.mcap"))) == [
        f"part(s) 1 of {tmp_path}/all.mcap are missing (deleted or moved): their samples are not read"]
    _write(tmp_path / "other.mcap", 5)
    assert "the files hold 2 recordings" in mcaplog.notes([tmp_path / "all.mcap", tmp_path / "other.mcap"])[0]


def test_a_part_cut_short_before_its_metadata_orders_nothing_wrong(tmp_path):
    """A part being opened, or one left by a crash just after a split, carries no part number: it was
    read first or last by the order the shell gave, and so were all the others with it."""
    w = _write(tmp_path / "all.mcap", 40, split_seconds=10)
    w.parts[2].write_bytes(b"")
    got = [s.payload for s in mcaplog.read_raw(sorted(tmp_path.glob("all*.mcap")))]
    assert got == [_odom(i) for i in range(40) if not 20 <= i < 30]
    assert mcaplog.part_info(w.parts[1]).part == 1  # the metadata is on disk as soon as a part is opened


def test_a_logs_keys_come_from_its_summaries_and_from_a_file_cut_short_too(tmp_path):
    """The replay asks which keys a log holds before it starts: read through, a day's recording took
    minutes; a closed part's summary answers at once."""
    w = _write(tmp_path / "all.mcap", 30, split_seconds=10)
    with mcaplog.LogWriter(tmp_path / "scan.mcap") as other:
        other.write(keys.SCAN.key("tb1"), b"x", log_time=1.0)
    cut = tmp_path / "cut.mcap"  # no summary: read through
    cut.write_bytes((tmp_path / "scan.mcap").read_bytes()[:-40])
    assert mcaplog.keys_of(w.parts) == {ODOM} == set(mcaplog.summarize(w.parts)["channels"])
    assert mcaplog.keys_of([w.parts[0], cut]) == {ODOM, keys.SCAN.key("tb1")}


def test_a_split_that_fails_loses_nothing_and_is_tried_again(tmp_path, monkeypatch):
    real_open, failing = open, {"on": True}

    def flaky_open(path, mode="r", *args, **kwargs):
        if failing["on"] and mode == "xb":
            raise OSError(24, "Too many open files")
        return real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr(mcaplog, "open", flaky_open, raising=False)
    w = mcaplog.LogWriter(tmp_path / "all.mcap", split_seconds=10)
    errors = 0
    for i in range(60):  # a sample each half second
        failing["on"] = i < 30  # the split falls due at 10 s, fails until 15 s, then works
        try:
            w.write(ODOM, _odom(i), log_time=1000.0 + i / 2)
        except OSError:
            errors += 1
    w.close()
    assert errors == 5  # at 10, 11, ... 14 s: tried again a second later, not at every sample
    assert [p.name for p in w.parts] == ["all.mcap", "all.1.mcap", "all.2.mcap"]
    assert [s.payload for s in mcaplog.read_raw(w.parts)] == [_odom(i) for i in range(60)]


def test_a_recording_is_not_started_beside_the_parts_of_another_and_bad_options_are_said(tmp_path):
    _write(tmp_path / "all.mcap", 30, split_seconds=10)
    (tmp_path / "all.mcap").unlink()  # as --keep-mb leaves it
    with pytest.raises(ValueError, match=r"parts of an earlier recording lie beside it: all\.1\.mcap"):
        mcaplog.claim(tmp_path / "all.mcap", renumber=False)
    assert mcaplog.claim(tmp_path / "all.mcap", renumber=True).name == "all-2.mcap"
    bad = subprocess.run(snhi_cmd("record", "--out", str(tmp_path / "k.mcap"), "--keep-mb", "0"), cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "--keep-mb 0.0: give a number of at least 1" in bad.stderr
    assert not (tmp_path / "k.mcap").exists()  # nothing claimed: the command given again, put right, runs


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
