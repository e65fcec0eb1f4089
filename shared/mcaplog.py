"""MCAP logs of zenoh traffic: one channel per key, payloads stored exactly as they travelled.

Writing: `LogWriter(path)` creates a channel the first time it sees a key and appends samples with
their log time (when recorded) and publish time (the record's own stamp). Chunks are zstd-compressed
and `flush()` closes the open chunk, so a recorder that flushes every second and is then killed
with SIGKILL leaves a file that reads back up to its last complete chunk.

A long recording is split, as rosbag2 splits a bag: with `split_seconds` or `split_bytes` the writer
closes the file it writes and goes on in a part beside it (run.mcap, run.1.mcap, run.2.mcap, ...),
so that no file grows without end and the writer's index, which the mcap library keeps in memory
until a file closes, stays small. Each part is a whole MCAP file; its "snhi" metadata names its
series and its place in it, and sequence numbers run on across parts. `keep_bytes` bounds the
disk a series takes: at each split the oldest parts are deleted until the rest hold no more.

Reading: `read_raw(paths)` yields every sample in recorded order and stops quietly at a truncated
end; `paths` is one file or several, in any order (a shell glob of a split recording's parts), and
`recording(paths)` is that order. `read_messages(paths)` decodes the samples to records (for tests
and tools), passing over those that are not records (the dataflow drops and counts those too, and
the recorder keeps what it was sent); `summarize(paths)` counts, and `notes(paths)` says what a
tool should tell its user first (parts of the recording beside those named and not named, a part
missing, a part named twice, two recordings). A file that does not start as an MCAP file raises
NotMcapError.
"""

from __future__ import annotations

import argparse
import fnmatch
import glob
import math
import os
import re
import struct
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from shared import keys, messages

MAGIC = b"\x89MCAP0\r\n"  # the first 8 bytes of every MCAP file
ENCODING = "msgpack"  # the instruction key may also carry plain UTF-8 text, stored as it came
PROFILE = "snhi"


Paths = str | Path | Sequence[str | Path]  # one log file, or the parts of one recording


def part_path(first: Path, number: int) -> Path:
    """The name of a split recording's part `number` (the first part, 0, is the file named)."""
    return first if number == 0 else first.with_name(f"{first.stem}.{number}{first.suffix}")


class LogWriter:
    """Writes samples to `path`, and, with `split_seconds` (of log time) or `split_bytes`, to parts
    beside it (see the module's doc). A part ends at the first sample past either bound; `keep_bytes`
    then deletes the oldest closed parts until those left hold no more than that, so the series
    takes at most keep_bytes and the part being written. `on_part(new_path, deleted_paths)` is
    told of each new part. A split that fails (the next part cannot be opened, an old one not
    deleted) loses nothing: the sample goes in the part open, the error is raised after it, and the
    split is tried again a second later."""

    RETRY_SECONDS = 1.0

    def __init__(self, path: str | Path, *, chunk_size: int = 1 << 20, metadata: dict[str, str] | None = None,
                 split_seconds: float | None = None, split_bytes: int | None = None,
                 keep_bytes: int | None = None, on_part: Callable[[Path, list[Path]], None] | None = None):
        for name, bound in (("split_seconds", split_seconds), ("split_bytes", split_bytes), ("keep_bytes", keep_bytes)):
            if bound is not None and not 0 < bound < math.inf:
                raise ValueError(f"{name} must be a positive number, not {bound}")
        self.first = Path(path)
        self.first.parent.mkdir(parents=True, exist_ok=True)
        self._chunk_size = chunk_size
        self._split_seconds, self._split_bytes, self._keep_bytes = split_seconds, split_bytes, keep_bytes
        self._on_part = on_part
        self._metadata = {k: str(v) for k, v in (metadata or {}).items()}
        self._metadata.update(series=uuid.uuid4().hex, series_started=repr(time.time()), first=self.first.stem)
        self._sequence: dict[str, int] = {}  # per key, on across parts
        self.parts: list[Path] = []  # the parts on disk, oldest first
        self._part_number = 0
        self._retry_at = -math.inf  # the log time before which a failed split is not tried again
        self.count = 0
        self.closed = False
        # the first file may have been claimed (created empty) by the caller
        self._start(open(self.first, "wb"))
        self.parts.append(self.first)

    @property
    def path(self) -> Path:
        """The part being written."""
        return self.parts[-1]

    def _start(self, file) -> None:
        """Write into `file`, a new part: its header and metadata first."""
        self._file = file
        self._writer = Writer(file, chunk_size=self._chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library="snhi")
        self._writer.add_metadata("snhi", {**self._metadata, "part": str(self._part_number)})
        file.flush()  # a reader that finds the part finds where it belongs from the start
        self._channels: dict[str, int] = {}
        self._part_start: float | None = None  # the log time of the part's first sample

    def _split_due(self, log_time: float) -> bool:
        if self._part_start is None or log_time < self._retry_at:
            return False
        return (self._split_seconds is not None and log_time - self._part_start >= self._split_seconds
                or self._split_bytes is not None and self._file.tell() >= self._split_bytes)

    def _split(self, log_time: float) -> Exception | None:
        """Go on in the next part; what went wrong, if anything, is returned for `write` to raise."""
        number = self._part_number + 1
        try:
            while True:  # a name taken by another file is passed over; the part number is in the metadata
                try:
                    path = part_path(self.first, number)
                    file = open(path, "xb")
                    break
                except FileExistsError:
                    number += 1
        except OSError as e:  # no part opened: the one open goes on
            self._retry_at = log_time + self.RETRY_SECONDS
            return e
        self._writer.finish()
        self._file.close()
        self._part_number += 1
        self._start(file)
        self.parts.append(path)
        deleted, problem = [], None
        try:
            while self._keep_bytes is not None and len(self.parts) > 1 and \
                    sum(p.stat().st_size for p in self.parts[:-1] if p.exists()) > self._keep_bytes:
                self.parts[0].unlink(missing_ok=True)
                deleted.append(self.parts.pop(0))
            if self._on_part is not None:
                self._on_part(self.path, deleted)
        except Exception as e:
            problem = e
        return problem

    def _channel(self, key: str) -> int:
        cid = self._channels.get(key)
        if cid is None:
            topic = keys.topic_for_key(key)
            meta = {"type": topic.type.__name__} if topic else {}
            cid = self._writer.register_channel(topic=key, message_encoding=ENCODING, schema_id=0, metadata=meta)
            self._channels[key] = cid
        return cid

    def write(self, key: str, payload: bytes, log_time: float | None = None, publish_time: float | None = None) -> None:
        """Append one sample; times in seconds (default: now, and the record's stamp)."""
        log_time = time.time() if log_time is None else log_time
        if publish_time is None:
            publish_time = messages.peek(payload)[1]
        if publish_time is None or not 0 <= publish_time < 1.8e10:  # a nanosecond count must fit 64 bits
            publish_time = log_time
        problem = self._split(log_time) if self._split_due(log_time) else None
        if self._part_start is None:
            self._part_start = log_time
        self._sequence[key] = sequence = self._sequence.get(key, 0) + 1
        self._writer.add_message(self._channel(key), log_time=int(log_time * 1e9), data=bytes(payload),
                                 publish_time=int(publish_time * 1e9), sequence=sequence)
        self.count += 1
        if problem is not None:
            raise problem

    def flush(self) -> None:
        """End the open chunk and push it to the OS: what a crash after this can no longer lose."""
        self._writer.flush()

    def close(self) -> None:
        if not self.closed:
            self._writer.finish()
            self._file.close()
            self.closed = True

    def __enter__(self) -> "LogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def claim(path: Path, *, renumber: bool) -> Path:
    """The file to record into, created here so that no other recorder takes it too: two started in the
    same second each get their own (`renumber`: <time>-2.mcap); an --out that exists is refused, and
    so is one beside which parts of an earlier recording of that name lie (they would read as one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for n in range(1, 1000):
        candidate = path if n == 1 else path.with_name(f"{path.stem}-{n}{path.suffix}")
        stale = _part_files(candidate.parent, candidate.stem)
        try:
            if stale:
                raise FileExistsError
            os.close(os.open(candidate, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))  # not executable (umask applies)
            return candidate
        except FileExistsError:
            if not renumber:
                beside = f" (parts of an earlier recording lie beside it: {', '.join(f.name for f in stale[:3])})" \
                    if stale else ""
                raise ValueError(f"{path} exists{beside}: remove it, or record to another name") from None
    raise ValueError(f"{path}: no free name beside it")


def _part_files(folder: Path, first: str) -> list[Path]:
    """The files named as the later parts of a recording whose first file is <first>.mcap."""
    return sorted(f for f in folder.glob(f"{glob.escape(first)}.*.mcap")
                  if re.fullmatch(rf"{re.escape(first)}\.\d+\.mcap", f.name))


def add_split_args(parser: argparse.ArgumentParser) -> None:
    """The options of a node that records: how its log is split into parts, and how much it keeps."""
    parser.add_argument("--split-minutes", type=float, default=60.0, metavar="MIN",
                        help="go on in a new part after this long (default %(default)s; 0: never)")
    parser.add_argument("--split-mb", type=float, default=1024.0, metavar="MB",
                        help="go on in a new part once a file holds this much (default %(default)s; 0: never)")
    parser.add_argument("--keep-mb", type=float, metavar="MB",
                        help="delete the oldest parts while the others hold more than this (default: keep all)")


def split_options(args: argparse.Namespace) -> dict:
    """LogWriter's keywords from add_split_args' options; a bad one raises ValueError, naming it (call
    this before anything starts, so that the node says so and exits)."""
    for name, value, least, never in (("--split-minutes", args.split_minutes, 0.0, 0), ("--split-mb", args.split_mb, 1, 0),
                                      ("--keep-mb", args.keep_mb, 1, None)):
        if value is not None and value != never and not least <= value < math.inf:
            raise ValueError(f"{name} {value}: give {'0 (never) or ' if never == 0 else ''}a number "
                             f"{f'of at least {least}' if least else 'above 0'}")
    return {"split_seconds": args.split_minutes * 60 or None, "split_bytes": int(args.split_mb * 1e6) or None,
            "keep_bytes": int(args.keep_mb * 1e6) if args.keep_mb is not None else None}


def log_parts(log) -> Callable[[Path, list[Path]], None]:
    """An `on_part` for a node: its log says where the recording goes on, and which parts were deleted."""
    return lambda path, deleted: log.info("recording", path=str(path), deleted=[str(d) for d in deleted])


@dataclass
class RawSample:
    key: str
    payload: bytes
    log_time: float  # seconds
    publish_time: float
    sequence: int = 0


@dataclass
class LoggedMessage:
    key: str
    log_time: float
    publish_time: float
    message: Any  # a shared.messages record


def key_matches(key: str, patterns: Iterable[str] | None) -> bool:
    """Shell-style patterns over keys ('snhi/*/scan', '*/odom'); None matches everything."""
    return patterns is None or any(fnmatch.fnmatchcase(key, p) for p in patterns)


@dataclass
class ReadResult:
    truncated: bool = False
    error: str = ""
    keys: set[str] = field(default_factory=set)  # the keys of every channel read
    undecodable: list[tuple[str, str]] = field(default_factory=list)  # read_messages: (key, why) passed over


class NotMcapError(ValueError):
    pass


@dataclass(frozen=True)
class PartInfo:
    series: str  # "" for a file written before logs were split, or by another tool
    started: float  # when the series' first part was opened
    first: str  # the first part's file name, without .mcap
    part: int


def metadata(path: str | Path) -> dict[str, str]:
    """The "snhi" metadata written at a file's start (who wrote it: robot, world, controller, ...,
    and its place in a split recording), read without going through its chunks; {} where there is
    none (another tool's file, or one cut short before it)."""
    with open(path, "rb") as f:
        if not MAGIC.startswith(f.read(len(MAGIC))):  # an empty or shorter file may still be being written
            raise NotMcapError(f"{path}: not an MCAP file")
        f.seek(0)
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Metadata) and record.name == "snhi":
                    return dict(record.metadata)
                if isinstance(record, (Chunk, Message)):  # the metadata comes before any sample
                    break
        except Exception:  # cut short before its metadata
            pass
    return {}


def part_info(path: str | Path) -> PartInfo:
    """Which recording a file belongs to and its place in it."""
    m = metadata(path)
    if "series" not in m:  # written before logs were split
        return PartInfo("", 0.0, Path(path).stem, 0)
    return PartInfo(m["series"], float(m["series_started"]), m["first"], int(m["part"]))


def _files(paths: Paths) -> list[Path]:
    files = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
    if not files:
        raise ValueError("no log file given")
    return files


def recording(paths: Paths) -> list[Path]:
    """The files in the order they were recorded: a split recording's parts by their part number,
    recordings by when they started, and the files that carry no part metadata (written before logs
    were split, by another tool, or cut short before it) after them, in the order given. A part
    named twice (a copy beside it, `all.mcap all*.mcap`) is read once; `notes` says so."""
    files = _files(paths)
    seen, keyed = set(), []
    for k, (f, info) in enumerate(zip(files, map(part_info, files))):
        if info.series and (info.series, info.part) in seen:
            continue
        seen.add((info.series, info.part))
        keyed.append(((0, info.started, info.series, info.part) if info.series else (1, k, "", 0), f))
    return [f for _, f in sorted(keyed, key=lambda pair: pair[0])]


def label(files: Sequence[str | Path]) -> str:
    """How a tool names a recording (its files in order, as `recording` gives them) in what it says:
    its first file, and how many parts follow."""
    return str(files[0]) + (f" and {len(files) - 1} file(s) after it" if len(files) > 1 else "")


def notes(paths: Paths) -> list[str]:
    """What a tool should tell its user about the files named before it reads them: parts of the
    recording lying beside them and not named, parts missing between those named, a part named twice,
    files of more than one recording."""
    infos = [(f, part_info(f)) for f in _files(paths)]
    series: dict[tuple[str, Path, str], set[int]] = {}
    out = []
    named = [(i.series, i.part) for _, i in infos if i.series]
    if (twice := len(named) - len(set(named))) > 0:
        out.append(f"{twice} file(s) named hold a part named already (a copy, or a file named twice): read once")
    for f, info in infos:
        if info.series:
            series.setdefault((info.series, f.parent, info.first), set()).add(info.part)
    if len(series) > 1:
        out.append(f"the files hold {len(series)} recordings: they are read one after the other, "
                   "in the order they were started")
    for (name, folder, first), parts in series.items():
        beside = {info.part: f for f in [folder / f"{first}.mcap", *_part_files(folder, first)]
                  if f.exists() and (info := part_info(f)).series == name}
        if left := sorted(set(beside) - parts):
            names = ", ".join(beside[n].name for n in left[:4]) + (f" and {len(left) - 4} more" if len(left) > 4 else "")
            out.append(f"only part of the recording is read: it has parts not named ({names}); "
                       f"to read it all, name {folder / first}*.mcap")
        if gone := sorted(set(range(min(parts), max(parts) + 1)) - parts - set(beside)):
            out.append(f"part(s) {', '.join(map(str, gone))} of {folder / first}.mcap are missing (deleted or "
                       "moved): their samples are not read")
        elif min(parts) > 0 and 0 not in beside:
            out.append(f"{folder / first}.mcap is read from part {min(parts)}: the parts before it were deleted "
                       "(--keep-mb) or moved")
    return out


def read_raw(paths: Paths, keys_filter: Iterable[str] | None = None,
             result: ReadResult | None = None) -> Iterator[RawSample]:
    """Every sample in recorded order, file by file (see `recording`). A file cut short ends its
    part at its last whole chunk; pass a ReadResult to learn whether that happened. A file that is
    not MCAP raises NotMcapError."""
    result = result if result is not None else ReadResult()
    patterns = list(keys_filter) if keys_filter is not None else None
    for path in recording(paths):
        yield from _read_file(path, patterns, result)


def _read_file(path: Path, patterns: list[str] | None, result: ReadResult) -> Iterator[RawSample]:
    channels: dict[int, str] = {}  # ids are the file's own
    with open(path, "rb") as f:
        if not MAGIC.startswith(f.read(len(MAGIC))):  # an empty or shorter file may still be being written
            raise NotMcapError(f"{path}: not an MCAP file")
        f.seek(0)
        reader = StreamReader(f, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                    result.keys.add(record.topic)
                elif isinstance(record, Message):
                    key = channels.get(record.channel_id)
                    if key is not None and key_matches(key, patterns):
                        yield RawSample(key, record.data, record.log_time / 1e9, record.publish_time / 1e9,
                                        record.sequence)
        except Exception as e:  # cut short (struct.error, EndOfFile, bad CRC...): keep what was whole
            if not result.truncated:
                result.truncated = True
                result.error = path.name + ": " + (
                    "the file ends mid-record: it is still being written, or its writer did not close it"
                    if isinstance(e, (EndOfFile, struct.error)) else f"{type(e).__name__}: {e}")


def read_messages(paths: Paths, keys_filter: Iterable[str] | None = None,
                  result: ReadResult | None = None) -> Iterator[LoggedMessage]:
    """Samples decoded to records. One that is not a record is passed over; pass a ReadResult to
    learn which (`undecodable`) and whether the file was cut short."""
    result = result if result is not None else ReadResult()
    for s in read_raw(paths, keys_filter, result):
        try:
            msg = decode_sample(s)
        except messages.DecodeError as e:
            result.undecodable.append((s.key, str(e)))
            continue
        yield LoggedMessage(s.key, s.log_time, s.publish_time, msg)


def decode_sample(s: RawSample) -> Any:
    """The record a sample carries; raises messages.DecodeError when it is not one."""
    topic = keys.topic_for_key(s.key)
    if topic is keys.INSTRUCTION:
        msg = messages.decode_instruction(s.payload)
        if msg.source == "text":  # plain text carries no stamp: it was said when it was recorded
            msg = replace(msg, stamp=s.log_time)
        return msg
    return messages.decode(s.payload, topic.type if topic else None)


def keys_of(paths: Paths) -> set[str]:
    """The keys of a log's channels: from each file's summary where it has one (a closed file, at its
    end: no chunk is read, so a day's recording answers at once), else by reading the file through."""
    found: set[str] = set()
    for path in recording(paths):
        with open(path, "rb") as f:
            try:
                summary = make_reader(f).get_summary()
            except Exception:  # cut short, or still being written: no summary yet
                summary = None
        if summary is not None:
            found |= {c.topic for c in summary.channels.values()}
        else:
            result = ReadResult()
            for _ in _read_file(path, None, result):
                pass
            found |= result.keys
    return found


def summarize(paths: Paths, *, check: bool = False) -> dict:
    """Channels with message counts and types, the time span, whether a file was cut short, and each
    part (file) on its own. With `check`, also decodes every sample and counts, per channel, those
    that are not records."""
    result = ReadResult()
    counts: dict[str, int] = {}
    undecodable: dict[str, int] = {}
    parts = []
    for path in recording(paths):
        part = {"path": str(path), "part": part_info(path).part, "messages": 0, "start": None, "end": None}
        for s in _read_file(path, None, result):
            counts[s.key] = counts.get(s.key, 0) + 1
            if check:
                try:
                    decode_sample(s)
                except messages.DecodeError:
                    undecodable[s.key] = undecodable.get(s.key, 0) + 1
            part["messages"] += 1
            part["start"] = s.log_time if part["start"] is None else min(part["start"], s.log_time)
            part["end"] = s.log_time if part["end"] is None else max(part["end"], s.log_time)
        parts.append(part)
    channels = {}
    for key in sorted(result.keys):
        topic = keys.topic_for_key(key)
        channels[key] = {"count": counts.get(key, 0), "type": topic.type.__name__ if topic else "?"}
        if check:
            channels[key]["undecodable"] = undecodable.get(key, 0)
    starts = [p["start"] for p in parts if p["start"] is not None]
    ends = [p["end"] for p in parts if p["end"] is not None]
    first, last = (min(starts), max(ends)) if starts else (None, None)
    return {"path": parts[0]["path"],  # the recording's first file that was read; each is in "parts"
            "messages": sum(counts.values()), "channels": channels, "parts": parts,
            "start": first, "end": last, "duration": (last - first) if first is not None else 0.0,
            "truncated": result.truncated, "error": result.error}
