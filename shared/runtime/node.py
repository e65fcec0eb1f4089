"""The base every snhi service is built on: a zenoh session plus one event loop.

    node = Node("nlp", robot="tb1", config=make_config())
    pub = node.publisher(keys.TASK)
    node.subscribe(keys.INSTRUCTION, lambda ins: pub.put(parse(ins)))
    node.every(0.5, heartbeat)
    node.spin()                       # until SIGINT / SIGTERM / node.stop()

Zenoh delivers samples on its own threads. The node decodes them there (malformed ones are counted
and dropped) and hands the records to the loop thread, so a service's handlers and timers all run
on one thread, one at a time, and need no locks. A subscription with `latest=True` keeps only the
newest sample (a camera: never build a queue); others queue up to `queue_size` and then count drops.

Each node declares a liveliness token (snhi/<robot>/alive/<node>) so `snhi status` sees it, and a
queryable (snhi/<robot>/stats/<node>) that answers its counters as a NodeStats record.
"""

from __future__ import annotations

import collections
import os
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from shared import keys, messages
from shared.runtime.config import make_config
from shared.runtime.log import Log

Handler = Callable[[Any], None]


class Counters:
    """Thread-safe named counters ("scan.received") and arrival rates."""

    def __init__(self):
        self._lock = threading.Lock()
        self._counts: collections.Counter[str] = collections.Counter()
        self._arrivals: dict[str, collections.deque] = {}

    def inc(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counts[name] += n

    def arrived(self, stream: str, t: float) -> None:
        with self._lock:
            self._arrivals.setdefault(stream, collections.deque(maxlen=50)).append(t)

    def get(self, name: str) -> int:
        with self._lock:
            return self._counts[name]

    def snapshot(self) -> tuple[dict[str, int], dict[str, float]]:
        """(counts, rates in Hz over the last arrivals; 0 for a stream silent for 5 s)."""
        now = time.time()
        with self._lock:
            rates = {}
            for stream, ts in self._arrivals.items():
                fresh = len(ts) >= 2 and now - ts[-1] < 5.0
                rates[stream] = round((len(ts) - 1) / (ts[-1] - ts[0]), 2) if fresh and ts[-1] > ts[0] else 0.0
            return dict(self._counts), rates


class Publisher:
    """Publishes records (encoded here) or raw bytes on one key, counting what it sent."""

    def __init__(self, node: "Node", key: str, name: str, express: bool, block: bool):
        self.key, self._name, self._node = key, name, node
        self._status = keys.topic_for_key(key) is keys.STATUS
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        self._pub = node.session.declare_publisher(key, express=express, congestion_control=congestion)

    def wait_for_subscribers(self, timeout: float) -> bool:
        """True once some subscriber matches this key (a one-shot put before that is lost)."""
        end = time.monotonic() + timeout
        while not self._pub.matching_status.matching:
            if time.monotonic() >= end:
                return False
            time.sleep(0.02)
        return True

    def put(self, msg: Any) -> None:
        payload = msg if isinstance(msg, (bytes, bytearray, memoryview)) else messages.encode(msg)
        self._pub.put(bytes(payload))
        self._node.counters.inc(f"{self._name}.sent")
        if self._status:  # answered with the node's stats, for `snhi status`
            try:
                self._node.last_status = msg if isinstance(msg, messages.Status) else \
                    messages.decode(bytes(payload), messages.Status)
            except messages.DecodeError:
                pass


QUEUE_BYTES = 256 << 20  # a subscription's queue holds at most this much payload: a flood of big samples is dropped
MAX_FIELD = 500  # characters of a warning's field: one huge bad sample makes no huge log line


class _Subscription:
    def __init__(self, name: str, handler: Handler, latest: bool, queue_size: int,
                 drop_oldest: bool = False, on_drop: Callable[[Any], None] | None = None):
        self.name, self.handler, self.latest, self.queue_size = name, handler, latest, queue_size
        self.drop_oldest, self.on_drop = drop_oldest, on_drop
        self.pending: collections.deque = collections.deque()  # (item, its payload's bytes)
        self.queued_bytes = 0


class Node:
    def __init__(
        self,
        name: str,
        robot: str = keys.DEFAULT_ROBOT,
        config: zenoh.Config | None = None,
        *,
        log_level: str = "info",
    ):
        self.name, self.robot = name, robot
        self.log = Log(name, log_level)
        self.counters = Counters()
        self.started = time.time()
        self._stopping = threading.Event()
        self._signalled = False  # set by SIGINT / SIGTERM (`request_stop`)
        self._wake = threading.Condition()
        self._ready: collections.deque[_Subscription] = collections.deque()
        self._timers: list[list] = []  # [next_due, period, fn]
        self._declared: list = []
        self._last_warning: dict[str, float] = {}
        self.last_status: messages.Status | None = None  # answered with the stats
        self.session = zenoh.open(config if config is not None else make_config())
        self._declared.append(self.session.liveliness().declare_token(keys.alive(robot, name)))
        self.queryable(keys.stats(robot, name), lambda _payload: self.stats())
        self.log.info("started", robot=robot, zid=str(self.session.zid()), pid=os.getpid())

    # -- declarations --------------------------------------------------------------------------

    def key(self, topic: keys.Topic | str) -> str:
        return topic.key(self.robot) if isinstance(topic, keys.Topic) else topic

    def _stream_name(self, key: str) -> str:
        root = keys.robot_root(self.robot) + "/"
        return key[len(root):] if key.startswith(root) else key

    def publisher(self, topic: keys.Topic | str, *, express: bool = False, block: bool = False) -> Publisher:
        """block: wait when the link's queue is full rather than drop the sample (zenoh's default for
        a put): for a log replayed as fast as it can be, where nothing may be lost."""
        key = self.key(topic)
        return Publisher(self, key, self._stream_name(key), express, block)

    def subscribe(
        self,
        topic: keys.Topic | str,
        handler: Handler,
        *,
        decode: Callable[[bytes], Any] | None = None,
        latest: bool = False,
        queue_size: int = 100,
        drop_oldest: bool = False,
        on_drop: Callable[[Any], None] | None = None,
        name: str | None = None,
    ) -> None:
        """Call `handler(record)` on the loop thread for each sample on `topic`.

        A Topic decodes to its record type (the instruction topic also accepts plain text); a raw
        key string hands over `(key, payload bytes, receive time)` unless `decode` is given.
        `name` labels its counters (default: the key under snhi/<robot>/). Samples keep their order
        within one key only: each subscription's callback runs on its own zenoh thread.
        A full queue drops the sample that arrives, or with `drop_oldest` the oldest one waiting (an
        instruction: the newest, maybe "stop", must be read); `on_drop(item)` is told of each, on
        zenoh's thread, so keep it to a reply.
        """
        key = self.key(topic)
        if decode is None and isinstance(topic, keys.Topic):
            decode = (messages.decode_instruction if topic is keys.INSTRUCTION
                      else lambda b, t=topic.type: messages.decode(b, t))
        sub = _Subscription(name or self._stream_name(key), handler, latest, queue_size, drop_oldest, on_drop)

        def on_sample(sample: zenoh.Sample) -> None:
            t = time.time()
            payload = sample.payload.to_bytes()
            self.counters.inc(f"{sub.name}.received")
            self.counters.arrived(sub.name, t)
            if decode is None:
                item = (str(sample.key_expr), payload, t)
            else:
                try:
                    item = decode(payload)
                except messages.DecodeError as e:
                    self.counters.inc(f"{sub.name}.malformed")
                    self.warn_limited(sub.name, "dropped malformed sample", key=str(sample.key_expr), error=str(e))
                    return
            self._offer(sub, item, len(payload))

        self._declared.append(self.session.declare_subscriber(key, on_sample))

    def queryable(self, key: str, handler: Callable[[bytes | None], Any]) -> None:
        """Answer queries on `key` with `handler(request payload or None)` -> record or bytes.

        Runs on zenoh's thread: keep handlers quick and free of loop state they do not own.
        A handler that raises answers with an error reply that carries the message.
        """

        def on_query(query: zenoh.Query) -> None:
            self.counters.inc(f"{self._stream_name(key)}.queries")
            try:
                request = query.payload.to_bytes() if query.payload is not None else None
                answer = handler(request)
                payload = answer if isinstance(answer, (bytes, bytearray)) else messages.encode(answer)
                query.reply(key, bytes(payload))
            except Exception as e:  # a bad request must not take the node down
                self.counters.inc(f"{self._stream_name(key)}.errors")
                query.reply_err(f"{type(e).__name__}: {e}".encode())

        self._declared.append(self.session.declare_queryable(key, on_query))

    def every(self, period: float, fn: Callable[[], None]) -> None:
        """Run `fn()` on the loop thread every `period` seconds (first call after one period)."""
        if period <= 0:
            raise ValueError("timer period must be positive")
        self._timers.append([time.monotonic() + period, period, fn])
        with self._wake:
            self._wake.notify()

    # -- the loop ------------------------------------------------------------------------------

    def _offer(self, sub: _Subscription, item: Any, nbytes: int = 0) -> None:
        dropped = []
        with self._wake:
            if sub.latest:
                if sub.pending:
                    sub.queued_bytes -= sub.pending.pop()[1]
                    self.counters.inc(f"{sub.name}.dropped")  # replaced by a newer sample
                else:
                    self._ready.append(sub)
                sub.pending.append((item, nbytes))
                sub.queued_bytes += nbytes
            elif not sub.drop_oldest and (len(sub.pending) >= sub.queue_size
                                          or sub.pending and sub.queued_bytes + nbytes > QUEUE_BYTES):
                dropped.append(item)
            else:
                sub.pending.append((item, nbytes))
                sub.queued_bytes += nbytes
                self._ready.append(sub)
                # drop_oldest: the oldest go until both bounds hold again (the newest may be "stop")
                while len(sub.pending) > 1 and (len(sub.pending) > sub.queue_size or sub.queued_bytes > QUEUE_BYTES):
                    old, old_bytes = sub.pending.popleft()
                    sub.queued_bytes -= old_bytes
                    self._ready.remove(sub)  # `_ready` keeps one entry per item
                    dropped.append(old)
            if dropped:
                self.counters.inc(f"{sub.name}.dropped", len(dropped))
            self._wake.notify()
        for d in dropped if sub.on_drop is not None else ():
            try:
                sub.on_drop(d)
            except Exception as e:  # a failed reply must not take the subscriber down
                self.warn_limited(f"{sub.name}.on_drop", "drop callback failed", error=repr(e))

    def _next_timer_wait(self) -> float:
        if not self._timers:
            return 0.2
        return max(0.0, min(t[0] for t in self._timers) - time.monotonic())

    def spin_once(self, timeout: float = 0.2) -> None:
        """Process what has arrived (or wait up to `timeout` for it), then the timers that are due."""
        with self._wake:
            if not self._ready:
                self._wake.wait(min(timeout, self._next_timer_wait()))
            batch = []
            while self._ready:
                sub = self._ready.popleft()
                item, nbytes = sub.pending.popleft()
                sub.queued_bytes -= nbytes
                batch.append((sub, item))
        for sub, item in batch:
            self._call(sub.name, sub.handler, item)
        now = time.monotonic()
        for timer in self._timers:
            if now >= timer[0]:
                timer[0] += timer[1]
                if timer[0] <= now:  # late by a period or more: the next call a whole period on, no backlog
                    timer[0] = now + timer[1]
                self._call("timer", lambda _i, fn=timer[2]: fn(), None)

    def _call(self, name: str, fn: Callable, arg: Any) -> None:
        try:
            fn(arg)
        except Exception as e:  # a handler bug is logged and counted; the node keeps running
            self.counters.inc(f"{name}.errors")
            self.warn_limited(f"error:{name}", "handler failed", stream=name, error=f"{type(e).__name__}: {e}")

    def handle_signals(self) -> None:
        """SIGINT and SIGTERM stop the node cleanly (only possible from the main thread)."""
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self.request_stop)

    def request_stop(self, *_) -> None:
        """stop() for a signal handler: a flag, no lock. A handler runs between two bytecodes of the
        main thread, maybe inside the stop event's own lock, where a second signal took that lock
        again and hung the node for good. The loop sees the flag within a spin_once."""
        self._signalled = True

    def spin(self, duration: float | None = None) -> None:
        """Run the loop until stop(), SIGINT or SIGTERM, or for `duration` seconds."""
        self.handle_signals()
        end = None if duration is None else time.monotonic() + duration
        while not self.stopping and (end is None or time.monotonic() < end):
            self.spin_once()

    def stop(self) -> None:
        self._stopping.set()
        with self._wake:
            self._wake.notify()

    @property
    def stopping(self) -> bool:
        return self._signalled or self._stopping.is_set()

    def close(self) -> None:
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except Exception:
                pass
        self._declared.clear()
        self.session.close()
        self.log.info("stopped")

    def __enter__(self) -> "Node":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- helpers -------------------------------------------------------------------------------

    def stats(self) -> messages.NodeStats:
        counts, rates = self.counters.snapshot()
        return messages.NodeStats(node=self.name, robot=self.robot, pid=os.getpid(),
                                  uptime=time.time() - self.started, counters=counts, rates=rates,
                                  status=self.last_status)

    def live_nodes(self, robot: str | None = None, wait: float = 0.5, until=None) -> set[tuple[str, str]]:
        """(robot, node) of every other live node of `robot` ("*": every robot; default: this node's),
        from their liveliness tokens, gathered for `wait` s or until `until(live)` is true.

        A subscriber with history rather than a one-shot get: a get right after the session opens
        can miss tokens the router has not told it about yet."""
        live: set[tuple[str, str]] = set()
        lock = threading.Lock()

        def on_token(sample: zenoh.Sample) -> None:
            _, r, _, name = str(sample.key_expr).split("/", 3)
            with lock:
                if sample.kind == zenoh.SampleKind.DELETE:
                    live.discard((r, name))
                elif (r, name) != (self.robot, self.name):
                    live.add((r, name))

        tokens = self.session.liveliness().declare_subscriber(keys.alive_all(robot or self.robot), on_token,
                                                              history=True)
        try:
            end = time.monotonic() + wait
            while time.monotonic() < end:
                with lock:
                    if until is not None and until(live):
                        break
                time.sleep(0.05)
        finally:
            tokens.undeclare()
        with lock:
            return set(live)

    def warn_limited(self, what: str, event: str, **fields) -> None:
        """A warning at most once a second per `what`, so a flood of bad input cannot flood the log."""
        now = time.monotonic()
        if now - self._last_warning.get(what, -1e9) >= 1.0:
            self._last_warning[what] = now
            # nor one huge bad sample, whose value an error message may quote
            self.log.warning(event, **{k: v[:MAX_FIELD] + "..." if isinstance(v, str) and len(v) > MAX_FIELD else v
                                       for k, v in fields.items()})
