"""MCAP logs of zenoh traffic: one channel per key, payloads stored exactly as they travelled.

Writing: `LogWriter(path)` creates a channel the first time it sees a key and appends samples with
their log time (when recorded) and publish time (the record's own stamp). Chunks are zstd-compressed
and `flush()` closes the open chunk, so a recorder that flushes every second and is then killed
with SIGKILL leaves a file that reads back up to its last complete chunk.

Reading: `read_raw(path)` yields every sample in file order and stops quietly at a truncated end;
`read_messages(path)` decodes them to records (for tests and tools), passing over the samples that
are not records (the dataflow drops and counts those too, and the recorder keeps what it was sent);
`summarize(path)` counts. A file that does not start as an MCAP file raises NotMcapError.
"""

from __future__ import annotations

import fnmatch
import struct
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from shared import keys, messages

MAGIC = b"\x89MCAP0\r\n"  # the first 8 bytes of every MCAP file
ENCODING = "msgpack"  # the instruction key may also carry plain UTF-8 text, stored as it came
PROFILE = "snhi"


class LogWriter:
    def __init__(self, path: str | Path, *, chunk_size: int = 1 << 20, metadata: dict[str, str] | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library="snhi")
        if metadata:
            self._writer.add_metadata("snhi", {k: str(v) for k, v in metadata.items()})
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.count = 0
        self.closed = False

    def _channel(self, key: str) -> int:
        cid = self._channels.get(key)
        if cid is None:
            topic = keys.topic_for_key(key)
            meta = {"type": topic.type.__name__} if topic else {}
            cid = self._writer.register_channel(topic=key, message_encoding=ENCODING, schema_id=0, metadata=meta)
            self._channels[key] = cid
            self._sequence[cid] = 0
        return cid

    def write(self, key: str, payload: bytes, log_time: float | None = None, publish_time: float | None = None) -> None:
        """Append one sample; times in seconds (default: now, and the record's stamp)."""
        log_time = time.time() if log_time is None else log_time
        if publish_time is None:
            publish_time = messages.peek(payload)[1]
        if publish_time is None or not 0 <= publish_time < 1.8e10:  # a nanosecond count must fit 64 bits
            publish_time = log_time
        cid = self._channel(key)
        self._sequence[cid] += 1
        self._writer.add_message(cid, log_time=int(log_time * 1e9), data=bytes(payload),
                                 publish_time=int(publish_time * 1e9), sequence=self._sequence[cid])
        self.count += 1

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
    channels: dict[int, str] = field(default_factory=dict)
    undecodable: list[tuple[str, str]] = field(default_factory=list)  # read_messages: (key, why) passed over


class NotMcapError(ValueError):
    pass


def read_raw(path: str | Path, keys_filter: Iterable[str] | None = None,
             result: ReadResult | None = None) -> Iterator[RawSample]:
    """Every sample in file order. A file cut short ends the iteration at its last whole chunk;
    pass a ReadResult to learn whether that happened. One that is not MCAP raises NotMcapError."""
    result = result if result is not None else ReadResult()
    patterns = list(keys_filter) if keys_filter is not None else None
    with open(path, "rb") as f:
        if not MAGIC.startswith(f.read(len(MAGIC))):  # an empty or shorter file may still be being written
            raise NotMcapError(f"{path}: not an MCAP file")
        f.seek(0)
        reader = StreamReader(f, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Channel):
                    result.channels[record.id] = record.topic
                elif isinstance(record, Message):
                    key = result.channels.get(record.channel_id)
                    if key is not None and key_matches(key, patterns):
                        yield RawSample(key, record.data, record.log_time / 1e9, record.publish_time / 1e9,
                                        record.sequence)
        except Exception as e:  # cut short (struct.error, EndOfFile, bad CRC...): keep what was whole
            result.truncated = True
            result.error = ("the file ends mid-record: it is still being written, or its writer did not close it"
                            if isinstance(e, (EndOfFile, struct.error)) else f"{type(e).__name__}: {e}")


def read_messages(path: str | Path, keys_filter: Iterable[str] | None = None,
                  result: ReadResult | None = None) -> Iterator[LoggedMessage]:
    """Samples decoded to records. One that is not a record is passed over; pass a ReadResult to
    learn which (`undecodable`) and whether the file was cut short."""
    result = result if result is not None else ReadResult()
    for s in read_raw(path, keys_filter, result):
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


def summarize(path: str | Path, *, check: bool = False) -> dict:
    """Channels with message counts and types, the time span, and whether the file was cut short.
    With `check`, also decodes every sample and counts, per channel, those that are not records."""
    result = ReadResult()
    counts: dict[str, int] = {}
    undecodable: dict[str, int] = {}
    first = last = None
    for s in read_raw(path, result=result):
        counts[s.key] = counts.get(s.key, 0) + 1
        if check:
            try:
                decode_sample(s)
            except messages.DecodeError:
                undecodable[s.key] = undecodable.get(s.key, 0) + 1
        first = s.log_time if first is None else min(first, s.log_time)
        last = s.log_time if last is None else max(last, s.log_time)
    channels = {}
    for key in sorted(set(result.channels.values())):
        topic = keys.topic_for_key(key)
        channels[key] = {"count": counts.get(key, 0), "type": topic.type.__name__ if topic else "?"}
        if check:
            channels[key]["undecodable"] = undecodable.get(key, 0)
    return {"path": str(path), "messages": sum(counts.values()), "channels": channels,
            "start": first, "end": last, "duration": (last - first) if first is not None else 0.0,
            "truncated": result.truncated, "error": result.error}
