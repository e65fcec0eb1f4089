"""Structured logs: one JSON object per line on stderr, so `just up`'s log files can be grepped or jq'd."""

from __future__ import annotations

import json
import sys
import threading
import time
from typing import TextIO

LEVELS = {"debug": 10, "info": 20, "warning": 30, "error": 40}


class Log:
    def __init__(self, node: str, level: str = "info", stream: TextIO | None = None):
        if level not in LEVELS:
            raise ValueError(f"log level {level!r}: one of {list(LEVELS)}")
        self.node = node
        self.threshold = LEVELS[level]
        self.stream = stream or sys.stderr
        self._lock = threading.Lock()

    def _emit(self, level: str, event: str, fields: dict) -> None:
        if LEVELS[level] < self.threshold:
            return
        record = {"t": round(time.time(), 3), "level": level, "node": self.node, "event": event}
        record.update(fields)
        line = json.dumps(record, default=str)
        with self._lock:
            self.stream.write(line + "\n")
            self.stream.flush()

    def debug(self, event: str, **fields) -> None:
        self._emit("debug", event, fields)

    def info(self, event: str, **fields) -> None:
        self._emit("info", event, fields)

    def warning(self, event: str, **fields) -> None:
        self._emit("warning", event, fields)

    def error(self, event: str, **fields) -> None:
        self._emit("error", event, fields)
