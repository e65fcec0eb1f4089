"""Shared fixtures: a zenoh router of the test's own on a free loopback port, nodes connected to it,
and `snhi` subprocesses pointed at it. Nothing here touches a port `just up` uses."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

# torchvision's detection models must be imported before MuJoCo opens a GL context in this process
# (the other order segfaults): load them first, once, whatever order the tests run in.
try:
    import torchvision.models.detection  # noqa: F401
except ImportError:  # a robot-only install without torch: the perception tests skip themselves
    pass

from shared.runtime import Node, make_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate, timeout: float = 10.0, interval: float = 0.05) -> bool:
    """Poll `predicate` until it is true or `timeout` passes (bounded, never a bare sleep)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())


def send_to_fountain(node: Node, diagnose) -> tuple[float, float]:
    """Send the onboard navigator an unconstrained Task to the campus fountain; returns its xy.
    `diagnose()`: what to show when no navigator listens (the processes' output)."""
    from shared import keys, messages
    from shared.world import load_world

    pub = node.publisher(keys.TASK)
    assert pub.wait_for_subscribers(20.0), diagnose()
    fountain = load_world("campus").semantic["fountain"].xy
    pub.put(messages.Task(task_id="t1", revision=1, goal_place="fountain", goal_xy=list(fountain),
                          constraints=[], active=True, stamp=time.time()))
    return fountain


def wait_arrived(node: Node, statuses: list, diagnose, timeout: float = 120.0) -> None:
    """Spin `node` until onboard says it arrived (its statuses collected in `statuses`)."""
    from shared import messages

    arrived = lambda: any(s.node == "onboard" and s.state == messages.State.ARRIVED for s in statuses)  # noqa: E731
    assert wait_until(lambda: (node.spin_once(0.05), arrived())[1], timeout), diagnose()


def drive_to_fountain(node: Node, statuses: list, diagnose, timeout: float = 120.0) -> tuple[float, float]:
    """Send the navigator to the campus fountain and wait until it says it arrived; returns its xy."""
    fountain = send_to_fountain(node, diagnose)
    wait_arrived(node, statuses, diagnose, timeout)
    return fountain


def snhi_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


class Router:
    def __init__(self):
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.proc = spawn_logged(snhi_cmd("router", "--listen", self.endpoint))
        with socket.socket() as probe:
            ok = wait_until(lambda: probe.connect_ex(("127.0.0.1", self.port)) == 0, 15.0)
        if not ok:
            self.proc.kill()
            raise RuntimeError(f"test router did not start: {output(self.proc)}")

    def args(self) -> list[str]:
        """Flags that point a snhi command at this router."""
        return ["--connect", self.endpoint]

    def config(self):
        return make_config(connect=[self.endpoint])

    def node(self, name: str, robot: str = "tb1") -> Node:
        return Node(name, robot, self.config(), log_level="warning")

    def spawn(self, *args: str) -> subprocess.Popen:
        """Start `snhi <args> --connect <this router>` as a real process (see `output(proc)`)."""
        return spawn_logged(snhi_cmd(*args, *self.args()))

    def close(self) -> None:
        stop(self.proc)


def spawn_logged(cmd: list[str], **kwargs) -> subprocess.Popen:
    """A subprocess whose stdout+stderr go to a temporary file (a pipe could fill and block it)."""
    log = tempfile.TemporaryFile()
    proc = subprocess.Popen(cmd, cwd=kwargs.pop("cwd", ROOT), stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, **kwargs)
    proc.log_file = log
    return proc


def output(proc: subprocess.Popen) -> str:
    proc.log_file.seek(0)
    return proc.log_file.read().decode(errors="replace")


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


@pytest.fixture
def router():
    r = Router()
    yield r
    r.close()


@pytest.fixture(autouse=True)
def _no_user_zenoh_env(monkeypatch):
    # A developer's ZENOH_* settings must not leak into tests.
    for k in list(os.environ):
        if k.startswith("ZENOH_"):
            monkeypatch.delenv(k, raising=False)
