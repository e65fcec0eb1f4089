"""The two-host deployment of deploy/dataflow.yaml, for real: a "robot" and a "gpu" network
namespace joined by a veth link, each running `snhi up --profile two-host --host ...` with the
shipped two-host configs (the placeholder robot address replaced by the link's). Needs root for
`ip netns`; skipped where that is not allowed."""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid

import pytest
import yaml

from tests.conftest import ROOT, output, snhi_cmd, spawn_logged, stop, wait_until

PLACEHOLDER, ROBOT_IP, GPU_IP = "192.168.50.10", "10.213.0.1", "10.213.0.2"


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


@pytest.fixture
def hosts():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2")
    tag = uuid.uuid4().hex[:6]
    robot, gpu = f"snhi-robot-{tag}", f"snhi-gpu-{tag}"
    if _ip("netns", "add", robot).returncode != 0:
        pytest.skip("ip netns add is not permitted here")
    try:
        _ip("netns", "add", gpu)
        _ip("link", "add", f"vr{tag}", "type", "veth", "peer", "name", f"vg{tag}")
        for ns, dev, addr in ((robot, f"vr{tag}", ROBOT_IP), (gpu, f"vg{tag}", GPU_IP)):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield robot, gpu
    finally:
        for ns in (robot, gpu):
            _ip("netns", "del", ns)


def _deploy_copy(tmp_path):
    """deploy/ with the robot's address on the test link, and only router + recorder + nlp."""
    shutil.copytree(ROOT / "deploy", tmp_path / "deploy")
    for f in (tmp_path / "deploy/zenoh/two-host").glob("*.json5"):
        f.write_text(f.read_text().replace(PLACEHOLDER, ROBOT_IP))
    flow = yaml.safe_load((tmp_path / "deploy/dataflow.yaml").read_text())
    flow["nodes"] = [n for n in flow["nodes"] if n["id"] in ("router", "recorder", "nlp")]
    (tmp_path / "deploy/dataflow.yaml").write_text(yaml.safe_dump(flow))


def test_robot_and_gpu_host_over_a_real_link(hosts, tmp_path):
    robot, gpu = hosts
    _deploy_copy(tmp_path)
    run_in = lambda ns, *cmd: ["ip", "netns", "exec", ns, *cmd]  # noqa: E731
    up_robot = spawn_logged(run_in(robot, *snhi_cmd("up", "--profile", "two-host", "--host", "robot")), cwd=tmp_path)
    (tmp_path / "gpu").mkdir()
    shutil.copytree(tmp_path / "deploy", tmp_path / "gpu/deploy")
    up_gpu = spawn_logged(run_in(gpu, *snhi_cmd("up", "--profile", "two-host", "--host", "gpu")), cwd=tmp_path / "gpu")
    try:
        def nlp_ready() -> bool:
            out = subprocess.run(run_in(robot, *snhi_cmd("status", "--json")), capture_output=True, text=True,
                                 cwd=tmp_path, timeout=30)
            return '"tb1/nlp"' in out.stdout
        assert wait_until(nlp_ready, 120.0, interval=1.0), output(up_robot) + output(up_gpu)
        # The nlp node on the GPU host answers an instruction said on the robot.
        said = subprocess.run(run_in(robot, *snhi_cmd("say", "go to the cafe", "--timeout", "8")),
                              capture_output=True, text=True, cwd=tmp_path, timeout=60)
        assert "goal cafe at" in said.stdout, said.stdout + said.stderr
    finally:
        stop(up_gpu)
        stop(up_robot)
