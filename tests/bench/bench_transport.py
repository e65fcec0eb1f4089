"""Round-trip latency between two processes on loopback: zenoh (through snhi's runtime) against a
plain TCP socket echo, for a small record and for a 320x240 RGB-D frame."""

from __future__ import annotations

import socket
import struct
import subprocess
import sys
import threading
import time

import cv2
import numpy as np

from shared import keys, messages
from shared.runtime import Node, make_config
from tests.conftest import Router, spawn_logged, stop, wait_until

TCP_ECHO = r"""
import socket, struct, sys
srv = socket.socket(); srv.bind(("127.0.0.1", 0)); srv.listen(1)
print(srv.getsockname()[1], flush=True)
c, _ = srv.accept(); c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
def recv(n):
    b = bytearray()
    while len(b) < n:
        chunk = c.recv(n - len(b))
        if not chunk: sys.exit(0)
        b += chunk
    return bytes(b)
while True:
    (n,) = struct.unpack("!I", recv(4)); c.sendall(struct.pack("!I", n) + recv(n))
"""


def rgbd_payload() -> bytes:
    """A realistic frame: textured colour as JPEG q90 and smooth depth as a 16-bit PNG."""
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:240, 0:320]
    color = np.stack([(xx % 64) * 4, (yy % 48) * 5, (xx + yy) % 256], axis=-1).astype(np.uint8)
    color = cv2.add(color, rng.integers(0, 20, color.shape, dtype=np.uint8))
    depth = (1000 + 3 * xx + 2 * yy).astype(np.uint16)
    ok1, jpg = cv2.imencode(".jpg", color, [cv2.IMWRITE_JPEG_QUALITY, 90])
    ok2, png = cv2.imencode(".png", depth)
    frame = messages.RGBDFrame(frame_id=1, width=320, height=240, fx=277.0, fy=277.0, cx=160.0, cy=120.0,
                               color_jpeg=jpg.tobytes(), depth_png=png.tobytes(), camera_to_base=np.eye(4),
                               base_pose=[0.0, 0.0, 0.0])
    return messages.encode(frame)


def percentiles(samples: list[float]) -> tuple[float, float]:
    a = np.array(samples) * 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def zenoh_rtt(node: Node, payload: bytes, n: int) -> list[float]:
    got = threading.Event()
    sub = node.session.declare_subscriber(keys.service("tb1", "test/pong"), lambda s: got.set())
    pub = node.session.declare_publisher(keys.service("tb1", "test/ping"), express=True)
    assert wait_until(lambda: (got.clear(), pub.put(payload), got.wait(0.2))[2], 20.0), "echo node never answered"
    out = []
    for _ in range(n):
        got.clear()
        t = time.perf_counter()
        pub.put(payload)
        if not got.wait(2.0):
            raise RuntimeError("lost a round trip")
        out.append(time.perf_counter() - t)
    sub.undeclare()
    pub.undeclare()
    return out


def tcp_rtt(payload: bytes, n: int) -> list[float]:
    proc = subprocess.Popen([sys.executable, "-c", TCP_ECHO], stdout=subprocess.PIPE, text=True)
    port = int(proc.stdout.readline())
    s = socket.create_connection(("127.0.0.1", port))
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    frame = struct.pack("!I", len(payload)) + payload
    out = []
    try:
        for _ in range(n):
            t = time.perf_counter()
            s.sendall(frame)
            left = len(frame)
            while left:
                left -= len(s.recv(min(left, 1 << 20)))
            out.append(time.perf_counter() - t)
    finally:
        s.close()
        proc.kill()
        proc.wait()
    return out


def run(quick: bool = False) -> dict:
    small = messages.encode(messages.VelocityCommand(v=0.3, w=-0.1))
    frame = rgbd_payload()
    n_small, n_frame = (300, 50) if quick else (3000, 500)
    router = Router()
    echo = spawn_logged([sys.executable, "-m", "tests.support.echo_node", *router.args()])
    rows = []
    try:
        with Node("bench", "tb1", make_config(connect=[router.endpoint]), log_level="warning") as node:
            for label, payload, n, target in (("small record", small, n_small, 0.3), ("RGB-D frame", frame, n_frame, None)):
                z50, z99 = percentiles(zenoh_rtt(node, payload, n))
                t50, t99 = percentiles(tcp_rtt(payload, n))
                rows.append({"metric": f"{label} ({len(payload):,} B) round trip p50 / p99, ms",
                             "value": f"{z50:.3f} / {z99:.3f}",
                             "baseline": f"TCP socket echo {t50:.3f} / {t99:.3f} (zenoh/TCP p50 {z50 / t50:.2f}x)",
                             "target": f"p50 < {target} ms" if target else "",
                             "ok": (z50 < target) if target else None})
    finally:
        stop(echo)
        router.close()
    t = time.perf_counter()
    for _ in range(200):
        messages.decode(frame, messages.RGBDFrame)
    decode_us = (time.perf_counter() - t) / 200 * 1e6
    rows.append({"metric": "RGB-D frame msgpack decode, µs", "value": f"{decode_us:.1f}", "baseline": "",
                 "target": "", "ok": None})
    return {"title": "Transport: zenoh round trips between two processes on loopback", "rows": rows,
            "notes": "Peer to peer via the local router's gossip, express publishers, echo on zenoh's thread. "
                     "The TCP baseline is a Python socket echo process with TCP_NODELAY."}


if __name__ == "__main__":
    for row in run()["rows"]:
        print(row)
