"""`snhi up`: start the nodes of deploy/dataflow.yaml as child processes, one log file each, and
stop them all on Ctrl-C, SIGTERM or `snhi down`."""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import zenoh

from services.launcher.dataflow import DEFAULT_DATAFLOW, load_dataflow
from shared.runtime import Node
from shared.runtime.config import make_config

PIDFILE = Path("run/up.json")
NODE_ID_ENV = "SNHI_NODE_ID"  # each node's id in the dataflow, for a node that takes its name from it (the recorder)
PR_SET_PDEATHSIG = 1  # prctl(2)


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataflow", default=str(DEFAULT_DATAFLOW), help="dataflow file (default %(default)s)")
    parser.add_argument("--profile", default="local", help="zenoh profile in the dataflow (default %(default)s)")
    parser.add_argument("--host", default="all", help="start only this host's nodes (default: all, on this machine)")
    parser.add_argument("--robot", help="robot name (default: the dataflow's)")
    parser.add_argument("--logs", default="logs", help="parent folder of the run's log folder")


def _router_port(config_file: str) -> int | None:
    """The loopback port a router config listens on, to wait for it before starting the peers."""
    text = Path(config_file).read_text()
    marker = "tcp/127.0.0.1:"
    i = text.find(marker)
    if i < 0:
        return None
    digits = "".join(c for c in text[i + len(marker):i + len(marker) + 6] if c.isdigit())
    return int(digits) if digits else None


def _wait_port(port: int, timeout: float, give_up=lambda: False) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end and not give_up():
        if _port_open(port):
            return True
        time.sleep(0.1)
    return False


def read_state() -> dict | None:
    """run/up.json, or None when there is none, or it does not read (an `up` killed while writing it)."""
    try:
        state = json.loads(PIDFILE.read_text())
        int(state["pid"]), dict(state["children"])
        return state
    except (OSError, ValueError, KeyError, TypeError):
        return None


def write_state(logdir: Path, children: list) -> None:
    """run/up.json, written whole or not at all: the launcher's pid, the nodes started so far, and
    when each began (a pid a killed `up` left may since belong to anyone)."""
    pids = {"up": os.getpid(), **{n: p.pid for n, p in children}}
    state = {"pid": os.getpid(), "logdir": str(logdir), "children": {n: p.pid for n, p in children},
             "started": {str(pid): start_time(pid) for pid in pids.values()}}
    PIDFILE.parent.mkdir(parents=True, exist_ok=True)
    tmp = PIDFILE.with_suffix(".tmp")
    tmp.write_text(json.dumps(state))
    os.replace(tmp, PIDFILE)


def running() -> dict | None:
    """The state file of a `snhi up` still running here, or None."""
    state = read_state()
    return state if state is not None and is_ours(state["pid"], state) else None


def is_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
        return True
    except ProcessLookupError:
        return False


def start_time(pid: int) -> int | None:
    """When the process began (clock ticks after boot; Linux), None where that is not known."""
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


def is_ours(pid: int, state: dict | None = None) -> bool:
    """Whether pid runs snhi (`snhi ...` or `python -m services.cli ...`) and, given the run/up.json
    it is from, is the very process started then: the pids a killed `snhi up` left may since have
    gone to other processes, snhi ones too."""
    if not Path("/proc/self").is_dir():  # not Linux: alive is the best we know
        return is_alive(pid)
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:  # gone
        return False
    began = (state or {}).get("started", {}).get(str(pid))
    if began is not None and start_time(pid) != began:
        return False
    return any(a == b"services.cli" or os.path.basename(a) == b"snhi" for a in argv)


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _die_with(parent: int):
    """A preexec_fn that has the kernel SIGTERM the child when `snhi up` dies, SIGKILL included, so
    that no node outlives it (Linux; elsewhere `snhi down` still stops them)."""
    def arm() -> None:
        if sys.platform.startswith("linux"):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # it died before the line above
            os.kill(os.getpid(), signal.SIGTERM)
    return arm


def _stop(children: list[tuple[str, subprocess.Popen]], grace: float = 5.0) -> None:
    """SIGTERM the nodes in reverse start order (the router last), SIGKILL what outlives the grace."""
    for _, p in reversed(children):
        if p.poll() is None:
            _killpg(p.pid, signal.SIGTERM)  # the child leads its own group: what it forked goes too
            try:
                p.wait(grace)
            except subprocess.TimeoutExpired:
                _killpg(p.pid, signal.SIGKILL)
                p.wait()


def _killpg(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


class _ReadyWatch:
    """Prints "ready" once every node started has come up on the network (nlp and perception load
    their models first). Its session opens when it can: on the GPU host, a client of the robot's
    router, which may not be up yet."""

    def __init__(self, robot: str, specs):
        self.robot, self.started = robot, time.monotonic()
        self.waiting = {spec.id for spec in specs}
        self.hint = ('try `just say "go to the cafe"`' if "nlp" in self.waiting
                     else "nlp runs on another host: `snhi status` shows when it is up")  # two hosts
        self.config = next((spec.zenoh for spec in specs if spec.id != "router"), None)
        self.node: Node | None = None
        self.next_try = 0.0

    def poll(self, wait: float) -> None:
        """Look for `wait` s (or sleep it, once all are up)."""
        if self.node is None and self.waiting and self.config and time.monotonic() >= self.next_try:
            try:
                self.node = Node("up", self.robot, make_config(self.config), log_level="warning")
            except zenoh.ZError:
                self.next_try = time.monotonic() + 2.0
        if self.node is None or not self.waiting:
            time.sleep(wait)
            return
        self.waiting -= {name for _, name in self.node.live_nodes(
            wait=wait, until=lambda live: self.waiting <= {name for _, name in live})}
        if not self.waiting:
            print(f"snhi up: ready, every node is up ({time.monotonic() - self.started:.0f} s); {self.hint}", flush=True)
            self.close()  # its work is done: `snhi status` lists the dataflow's nodes only

    def close(self) -> None:
        if self.node is not None:
            self.node.close()
            self.node = None


def run(args: argparse.Namespace) -> int:
    flow = load_dataflow(args.dataflow, args.profile)
    robot = args.robot or flow.robot
    specs = flow.for_host(args.host)
    if not specs:
        print(f"snhi up: no nodes for host {args.host!r} in {args.dataflow}", file=sys.stderr)
        return 2
    # a second dataflow on the same keys would mix with the first (two simulators, two navigators)
    if (other := running()) is not None:
        print(f"snhi up: already running (pid {other['pid']}, logs in {other['logdir']}/); "
              "`just down` stops it", file=sys.stderr)
        return 1
    for spec in specs:
        port = _router_port(spec.zenoh) if spec.id == "router" else None
        if port and _port_open(port):
            print(f"snhi up: port {port} is in use: another zenoh router, or a dataflow not started here, "
                  "is running (`snhi status` lists its nodes)", file=sys.stderr)
            return 1
    logdir = Path(args.logs) / time.strftime("%Y%m%d-%H%M%S")
    logdir.mkdir(parents=True, exist_ok=True)
    latest = Path(args.logs) / "latest"
    if latest.is_symlink() or latest.exists():
        latest.unlink()
    latest.symlink_to(logdir.name)

    stopping = {"flag": False}
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.__setitem__("flag", True))

    children: list[tuple[str, subprocess.Popen]] = []
    watcher = None
    print(f"snhi up: robot {robot}, profile {args.profile}, host {args.host}; logs in {logdir}/", flush=True)
    try:
        write_state(logdir, children)  # from the start: a `snhi down` during start-up finds us
        for spec in specs:
            if stopping["flag"]:  # Ctrl-C or `snhi down` while starting: start no more
                return 0
            shown = [a.format(logdir=logdir, robot=robot) for a in spec.cmd]
            # "snhi": the snhi of this very install, wherever PATH points
            cmd = [sys.executable, "-m", "services.cli"] + shown[1:] if shown[0] == "snhi" else list(shown)
            cmd += ["--robot", robot, "--zenoh-config", spec.zenoh]
            log = open(logdir / f"{spec.id}.log", "ab")
            p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 env={**os.environ, NODE_ID_ENV: spec.id},
                                 start_new_session=True,  # Ctrl-C reaches us, and we stop them in order
                                 preexec_fn=_die_with(os.getpid()))
            children.append((spec.id, p))
            write_state(logdir, children)
            print(f"  started {spec.id:<12} pid {p.pid:<7} {' '.join(shown)}", flush=True)
            port = _router_port(spec.zenoh) if spec.id == "router" else None
            if port and not _wait_port(port, 10.0, give_up=lambda: stopping["flag"]):
                if stopping["flag"]:
                    return 0
                log.flush()
                said = [ln for ln in (logdir / "router.log").read_text(errors="replace").splitlines() if ln.strip()]
                why = f":\n  {said[-1][-300:]}" if said and p.poll() is not None else ""  # "Cannot assign requested address"
                print(f"snhi up: the router did not open port {port}{why}\nsee {logdir}/router.log", file=sys.stderr)
                return 1
        print("snhi up: running; Ctrl-C or `just down` stops everything", flush=True)
        watcher = _ReadyWatch(robot, specs)
        exited: set[str] = set()
        while not stopping["flag"]:
            for name, p in children:
                if name not in exited and p.poll() is not None:
                    exited.add(name)
                    print(f"snhi up: {name} exited with code {p.returncode}; see {logdir}/{name}.log", flush=True)
                    if name == "router":  # every node and tool connects to it: no new one can join now
                        print("snhi up: the router is gone, so the dataflow is unusable (`snhi say` and "
                              "`snhi status` cannot reach it); stopping every node", file=sys.stderr, flush=True)
                        return 1
            if len(exited) == len(children):
                return 1
            watcher.poll(0.2)
        return 0
    finally:
        if watcher is not None:
            watcher.close()
        _stop(children)
        if (state := read_state()) is not None and state["pid"] == os.getpid():
            PIDFILE.unlink()
        print("snhi up: stopped", flush=True)
