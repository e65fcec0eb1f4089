"""The user's entry points: `zenoh put`, `snhi say`, `snhi up`/`down`, `snhi info`, the deploy configs."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from shared import keys, mcaplog, messages
from shared.runtime.config import MAX_MESSAGE_BYTES
from tests.conftest import ROOT, free_port, output, snhi_cmd, spawn_logged, stop, wait_until

ZENOH = shutil.which("zenoh") or str(Path(sys.executable).parent / "zenoh")


def test_zenoh_cli_put_of_plain_text_reaches_a_subscriber_as_an_instruction(router):
    with router.node("listener") as node:
        got = []
        node.subscribe(keys.INSTRUCTION, got.append)
        time.sleep(0.3)
        # The README's command, pointed at the test router.
        cmd = [ZENOH, "--mode", "client", "--connect", router.endpoint, "--cfg", "scouting/multicast/enabled:false",
               "put", "-k", keys.INSTRUCTION.key("tb1"), "-v", "go to the cafe"]
        assert subprocess.run(cmd, capture_output=True, timeout=30).returncode == 0
        assert wait_until(lambda: (node.spin_once(0.05), bool(got))[1])
    assert isinstance(got[0], messages.Instruction)
    assert got[0].text == "go to the cafe" and got[0].source == "text"


def _say_to_a_stand_in(router, nlp, answer, *args: str, wait: float = 30.0):
    """`snhi say ARGS` to a stand-in nlp node that answers each instruction with `answer`; the ended say."""
    nlp.subscribe(keys.INSTRUCTION, answer)
    say = router.spawn("say", *args)
    assert wait_until(lambda: (nlp.spin_once(0.05), say.poll() is not None)[1], wait), output(say)
    return say


@pytest.mark.parametrize("status_first", [False, True], ids=["task-first", "status-first"])
def test_say_prints_the_replies_and_ends_with_the_task(router, status_first):
    """A stand-in for nlp + onboard answers the instruction; `snhi say` follows the task to its end,
    also when the statuses overtake the task (they travel on another key)."""
    with router.node("nlp") as nlp:
        task_pub, status_pub = nlp.publisher(keys.TASK), nlp.publisher(keys.STATUS)

        def answer(ins: messages.Instruction) -> None:
            # Both of say's subscriptions must have reached us (on a loaded machine they arrive apart).
            task_pub.wait_for_subscribers(5.0)
            status_pub.wait_for_subscribers(5.0)
            task = messages.Task(task_id="t7", revision=1, goal_place="cafe", goal_xy=[3.0, 4.0],
                                 instruction=ins.text, instruction_id=ins.id)
            if not status_first:
                task_pub.put(task)
            status_pub.put(messages.Status(node="onboard", state=messages.State.NAVIGATING, task_id="t7"))
            # someone else says something that is refused while our task goes on: not our end
            status_pub.put(messages.Status(node="nlp", state=messages.State.FAILED, task_id="t7",
                                           instruction_id="other", reason="unknown goal 'moon'"))
            status_pub.put(messages.Status(node="onboard", state=messages.State.ARRIVED, task_id="t7",
                                           reason="within 0.3 m of cafe"))
            if status_first:
                time.sleep(0.3)
                task_pub.put(task)

        say = _say_to_a_stand_in(router, nlp, answer, "go to the cafe", "--timeout", "20")
    text = output(say)
    assert say.returncode == 0, text
    assert "task t7 r1: goal cafe at (3.00, 4.00)" in text
    assert "onboard: arrived (within 0.3 m of cafe)" in text


def test_say_ends_when_someone_else_cancels_its_task(router):
    with router.node("nlp") as nlp:
        task_pub = nlp.publisher(keys.TASK)

        def answer(ins: messages.Instruction) -> None:
            task_pub.wait_for_subscribers(5.0)
            task = messages.Task(task_id="t8", revision=1, goal_place="cafe", goal_xy=[3.0, 4.0],
                                 instruction=ins.text, instruction_id=ins.id)
            task_pub.put(task)
            time.sleep(0.3)
            task_pub.put(messages.Task(task_id="t8", revision=2, goal_place="cafe", goal_xy=[3.0, 4.0], active=False,
                                       instruction="hold on", instruction_id="other"))

        say = _say_to_a_stand_in(router, nlp, answer, "go to the cafe", "--timeout", "20")
    assert say.returncode == 3, output(say)
    assert "task t8 r2: cancelled; constraints: none (said: 'hold on')" in output(say)
    assert "cancelled by another instruction: 'hold on'" in output(say)


@pytest.mark.parametrize("then", ["a follow-up", "a new goal"])
def test_say_follows_its_task_through_someone_elses_instruction(router, then):
    """A follow-up ("keep away from people") revises our task, and the navigator's statuses then carry
    the follow-up's instruction id: say waited out its timeout for an arrival it had dropped. A new goal
    replaces our task: say waited too, where it should end with 3, cancelled."""
    with router.node("nlp") as nlp:
        task_pub, status_pub = nlp.publisher(keys.TASK), nlp.publisher(keys.STATUS)

        def answer(ins: messages.Instruction) -> None:
            task_pub.wait_for_subscribers(5.0)
            status_pub.wait_for_subscribers(5.0)
            task_pub.put(messages.Task(task_id="t6", revision=1, goal_place="cafe", goal_xy=[3.0, 4.0],
                                       instruction=ins.text, instruction_id=ins.id))
            time.sleep(0.3)
            if then == "a follow-up":
                task_pub.put(messages.Task(task_id="t6", revision=2, goal_place="cafe", goal_xy=[3.0, 4.0],
                                           instruction="keep away from people", instruction_id="other"))
                status_pub.put(messages.Status(node="onboard", state=messages.State.ARRIVED, task_id="t6",
                                               instruction_id="other", reason="within 0.3 m of the goal"))
            else:
                task_pub.put(messages.Task(task_id="t7", revision=1, goal_place="garden", goal_xy=[5.0, 4.0],
                                           instruction="go to the garden", instruction_id="other"))
                # ours ends once the navigator takes it: one it drops ("another map") leaves ours running
                status_pub.put(messages.Status(node="onboard", state=messages.State.PLANNING, task_id="t7",
                                               instruction_id="other"))

        say = _say_to_a_stand_in(router, nlp, answer, "go to the cafe", "--timeout", "20")
    if then == "a follow-up":
        assert say.returncode == 0 and "onboard: arrived (within 0.3 m of the goal)" in output(say), output(say)
    else:
        assert say.returncode == 3 and "cancelled by another instruction: 'go to the garden'" in output(say), output(say)


def test_say_is_not_ended_by_the_old_revisions_arrival(router):
    """Our follow-up revises a task that was arriving: the navigator's word on the old revision (said
    for another instruction) overtakes nlp's revision, and ended say with 0 while the robot drove on."""
    with router.node("nlp") as nlp:
        task_pub, status_pub = nlp.publisher(keys.TASK), nlp.publisher(keys.STATUS)

        def answer(ins: messages.Instruction) -> None:
            task_pub.wait_for_subscribers(5.0)
            status_pub.wait_for_subscribers(5.0)
            status_pub.put(messages.Status(node="onboard", state=messages.State.ARRIVED, task_id="t5",
                                           instruction_id="other"))
            time.sleep(0.3)
            task_pub.put(messages.Task(task_id="t5", revision=2, goal_place="cafe", goal_xy=[3.0, 4.0],
                                       instruction=ins.text, instruction_id=ins.id))

        say = _say_to_a_stand_in(router, nlp, answer, "also keep away from people", "--timeout", "4")
    assert say.returncode == 1 and "no final reply within 4 s" in output(say), output(say)


def test_say_gives_up_when_no_navigator_drives_its_task(router):
    """nlp answers, but no onboard node is alive: say ends, rather than wait out its timeout."""
    with router.node("nlp") as nlp:
        task_pub = nlp.publisher(keys.TASK)

        def answer(ins: messages.Instruction) -> None:
            task_pub.wait_for_subscribers(5.0)
            task_pub.put(messages.Task(task_id="t9", revision=1, goal_place="cafe", goal_xy=[3.0, 4.0],
                                       instruction=ins.text, instruction_id=ins.id))

        say = _say_to_a_stand_in(router, nlp, answer, "go to the cafe", "--timeout", "120", wait=60.0)
    assert say.returncode == 1, output(say)
    assert "no navigator (onboard) of robot 'tb1' has been alive for 10 s: nothing drives the task" in output(say)


def test_say_with_no_nlp_node_says_nothing_and_says_why(router):
    """Another subscriber to the instruction (the recorder, under `just up`) is not an nlp node: an
    instruction said before the nlp node is up would be lost, so none is said."""
    with router.node("recorder") as rec:
        heard = []
        rec.subscribe(keys.INSTRUCTION, heard.append)
        out = subprocess.run(snhi_cmd("say", "go to the lab", "--startup-wait", "1", *router.args()),
                             cwd=ROOT, capture_output=True, text=True, timeout=30)
        rec.spin_once(0.5)
    assert out.returncode == 2, out.stderr
    assert "the nlp node of robot 'tb1' is not running: nothing was said" in out.stderr
    assert heard == []


def test_pose_with_no_localizer_says_nothing_and_says_why(router):
    """A subscriber to initialpose (the recorder) is no localizer: nothing is said, exit 2; a pose
    that is no number is refused before anything is said."""
    with router.node("recorder") as rec:
        heard = []
        rec.subscribe(keys.INITIAL_POSE, heard.append)
        out = subprocess.run(snhi_cmd("pose", "24", "13.8", "0", *router.args()),
                             cwd=ROOT, capture_output=True, text=True, timeout=30)
        nan = subprocess.run(snhi_cmd("pose", "nan", "13.8", "0", *router.args()),
                             cwd=ROOT, capture_output=True, text=True, timeout=30)
        rec.spin_once(0.5)
    assert out.returncode == 2 and "no localizer of robot 'tb1' is running" in out.stderr, out.stderr
    assert nan.returncode == 2 and "must be finite" in nan.stderr, nan.stderr
    assert heard == []


def test_say_waits_for_the_nlp_node_and_ends_with_0_when_answered(router):
    """Said right after `just up`, while nlp still loads: the instruction goes out once nlp is up."""
    say = router.spawn("say", "go to the moon", "--timeout", "20")
    try:
        assert wait_until(lambda: "waiting up to 60 s for the nlp node" in output(say), 20.0), output(say)
        with router.node("nlp") as nlp:
            status_pub = nlp.publisher(keys.STATUS)

            def answer(ins: messages.Instruction) -> None:
                status_pub.wait_for_subscribers(5.0)
                status_pub.put(messages.Status(node="nlp", state=messages.State.IDLE, reason="stopped",
                                               instruction_id=ins.id))

            nlp.subscribe(keys.INSTRUCTION, answer)
            assert wait_until(lambda: (nlp.spin_once(0.05), say.poll() is not None)[1], 30.0), output(say)
    finally:
        stop(say)
    assert say.returncode == 0, output(say)
    assert "nlp: idle (stopped)" in output(say)


def test_a_stop_said_while_nlp_is_down_goes_to_the_navigator_directly(router):
    """nlp killed mid-task: `say stop` waited 60 s for it and said nothing while the robot drove on (an audit)."""
    onboard = router.spawn("onboard", "--world", "campus", "--no-record")
    try:
        with router.node("driver") as drv:
            statuses = []
            drv.subscribe(keys.STATUS, statuses.append)
            pub = drv.publisher(keys.TASK)
            assert pub.wait_for_subscribers(60.0), output(onboard)
            pub.put(messages.Task(task_id="t5", revision=1, goal_place="fountain", goal_xy=[20.0, 15.0]))
            assert wait_until(lambda: (drv.spin_once(0.05), any(s.task_id == "t5" for s in statuses))[1], 30.0)
            out = subprocess.run(snhi_cmd("say", "stop", *router.args()), cwd=ROOT, capture_output=True, text=True,
                                 timeout=60)
            drv.spin_once(0.5)
    finally:
        stop(onboard)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "a stop was sent to the navigator directly" in out.stdout and "onboard: idle (task cancelled)" in out.stdout


def _small_dataflow(tmp_path, nodes=("router", "recorder")) -> int:
    """A copy of deploy/ in tmp_path whose zenoh configs use a free port, with the router and the
    recorder only (the real dataflow's heavier nodes have tests of their own), or the nodes named."""
    port = free_port()
    (tmp_path / "deploy/zenoh").mkdir(parents=True)
    for name in ("local-router.json5", "local-peer.json5"):
        text = (ROOT / "deploy/zenoh" / name).read_text().replace(":7447", f":{port}")
        (tmp_path / "deploy/zenoh" / name).write_text(text)
    flow = yaml.safe_load((ROOT / "deploy/dataflow.yaml").read_text())
    flow["nodes"] = [n for n in flow["nodes"] if n["id"] in nodes]
    (tmp_path / "deploy/dataflow.yaml").write_text(yaml.safe_dump(flow))
    return port


def test_up_starts_the_dataflow_and_down_stops_it(tmp_path):
    port = _small_dataflow(tmp_path)
    up = spawn_logged(snhi_cmd("up"), cwd=tmp_path)
    try:
        assert wait_until(lambda: "running" in output(up), 30.0), output(up)
        assert re.search(r"logs in logs/\d{8}-\d{6}/", output(up))
        # "running" means started; a node appears in `snhi status` once its session is up (seconds on a busy host).
        def nodes() -> set[str]:
            status = subprocess.run(snhi_cmd("status", "--json", "--connect", f"tcp/127.0.0.1:{port}"),
                                    cwd=tmp_path, capture_output=True, text=True, timeout=30)
            return set(json.loads(status.stdout)["nodes"]) if status.returncode == 0 else set()
        assert wait_until(lambda: {"tb1/router", "tb1/recorder"} <= nodes(), 60.0, 0.5), nodes()
        assert wait_until(lambda: "snhi up: ready, every node is up" in output(up), 30.0), output(up)
        # a second dataflow on the same keys would mix with this one: refused, and this one is kept
        again = subprocess.run(snhi_cmd("up"), cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert again.returncode == 1 and "snhi up: already running" in again.stderr, again.stderr
        (tmp_path / "run/up.json").rename(tmp_path / "up.json")  # a dataflow this checkout did not start
        again = subprocess.run(snhi_cmd("up"), cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert again.returncode == 1 and f"port {port} is in use" in again.stderr, again.stderr
        (tmp_path / "up.json").rename(tmp_path / "run/up.json")
        down = subprocess.run(snhi_cmd("down"), cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert down.returncode == 0 and "stopped" in down.stdout
        assert up.wait(30) == 0
    finally:
        stop(up)
    assert not (tmp_path / "run/up.json").exists()
    log = (tmp_path / "logs/latest/recorder.log").read_text()
    assert '"event": "closed"' in log  # the recorder finished its file
    assert not mcaplog.summarize(tmp_path / "logs/latest/all.mcap")["truncated"]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_up_stops_everything_on_ctrl_c_and_leaves_nothing_when_killed(tmp_path, sig):
    _small_dataflow(tmp_path)
    up = spawn_logged(snhi_cmd("up"), cwd=tmp_path)
    assert wait_until(lambda: "snhi up: ready" in output(up), 60.0), output(up)  # the nodes handle SIGTERM
    pids = json.loads((tmp_path / "run/up.json").read_text())["children"].values()
    up.send_signal(sig)
    assert up.wait(30) == (0 if sig == signal.SIGINT else -signal.SIGKILL)

    def gone(pid: int) -> bool:
        return not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()
    assert wait_until(lambda: all(gone(pid) for pid in pids), 30.0), [pid for pid in pids if not gone(pid)]
    if sig == signal.SIGKILL:  # the nodes were stopped, not killed: the log is whole, and `up` starts again
        assert wait_until(lambda: '"event": "closed"' in (tmp_path / "logs/latest/recorder.log").read_text(), 10.0)
        assert not mcaplog.summarize(tmp_path / "logs/latest/all.mcap")["truncated"]
        again = spawn_logged(snhi_cmd("up"), cwd=tmp_path)
        try:
            assert wait_until(lambda: "running" in output(again), 30.0), output(again)
        finally:
            stop(again)


@pytest.mark.parametrize("profile", ["local", "two-host"])
def test_the_shipped_dataflow_is_valid(profile):
    from services.cli import COMMANDS
    from services.launcher.dataflow import load_dataflow

    flow = load_dataflow(ROOT / "deploy/dataflow.yaml", profile)
    assert {"router", "recorder", "nlp", "sim", "onboard"} <= {n.id for n in flow.nodes}
    for n in flow.nodes:
        assert n.cmd[0] == "snhi" and n.cmd[1] in COMMANDS, n
        assert (ROOT / n.zenoh).is_file()
    assert {n.host for n in flow.nodes} == {"robot", "gpu"}
    # the nodes a replay checks for before it publishes a key (shared/keys.py) are the dataflow's
    assert {p for t in keys.TOPICS for p in t.producers} <= {n.id for n in flow.nodes}


def test_info_prints_channels(tmp_path):
    path = tmp_path / "a.mcap"
    with mcaplog.LogWriter(path) as w:
        for i in range(10):
            w.write(keys.ODOM.key("tb1"), messages.encode(messages.Odometry(x=0.0, y=0.0, yaw=0.0)), log_time=10 + i * 0.1)
    out = subprocess.run(snhi_cmd("info", str(path)), cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert "10 messages" in out.stdout and "snhi/tb1/odom" in out.stdout and "Odometry" in out.stdout


def test_snhi_help_and_unknown_command():
    assert "commands:" in subprocess.run(snhi_cmd("--help"), capture_output=True, text=True).stdout
    assert subprocess.run(snhi_cmd("fly"), capture_output=True, text=True).returncode == 2


@pytest.mark.parametrize("path", sorted((ROOT / "deploy/zenoh").rglob("*.json5")), ids=lambda p: p.name)
def test_every_zenoh_config_has_multicast_off_and_explicit_endpoints(path):
    import zenoh

    conf = zenoh.Config.from_file(str(path))  # zenoh itself parses and validates the file
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    endpoints = json.loads(conf.get_json("listen/endpoints")) + json.loads(conf.get_json("connect/endpoints"))
    assert endpoints and all(e.startswith("tcp/") for e in endpoints)
    assert all(":0" not in e or e.endswith(":0") for e in endpoints)
    assert json.loads(conf.get_json("transport/link/rx/max_message_size")) == MAX_MESSAGE_BYTES
    if path.parent.name == "zenoh":  # the local (default) configs: loopback only
        assert all(e.startswith("tcp/127.0.0.1:") for e in endpoints)


def _sleeper() -> subprocess.Popen:
    return subprocess.Popen(["sleep", "300"])


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


@pytest.mark.parametrize("launcher", ["gone", "someone-else"])
def test_down_with_a_stale_pidfile_signals_nothing(tmp_path, launcher):
    """`snhi up` killed with SIGKILL leaves run/up.json; its pids may since be other processes'."""
    other, child = _sleeper(), _sleeper()
    try:
        (tmp_path / "run").mkdir()
        pid = _dead_pid() if launcher == "gone" else other.pid
        (tmp_path / "run/up.json").write_text(json.dumps({"pid": pid, "logdir": "x", "children": {"router": child.pid}}))
        down = subprocess.run(snhi_cmd("down", "--timeout", "1"), cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert down.returncode == 0 and "run/up.json was stale" in down.stdout and "stopped nothing" in down.stdout
        assert other.poll() is None and child.poll() is None
        assert not (tmp_path / "run/up.json").exists()
    finally:
        other.kill()
        child.kill()


def test_down_signals_only_the_children_that_run_snhi(tmp_path):
    launcher = spawn_logged(snhi_cmd("router", "--listen", f"tcp/127.0.0.1:{free_port()}"))  # stands in for `snhi up`
    child = _sleeper()
    try:
        (tmp_path / "run").mkdir()
        (tmp_path / "run/up.json").write_text(json.dumps({"pid": launcher.pid, "logdir": "x",
                                                          "children": {"sim": child.pid}}))
        down = subprocess.run(snhi_cmd("down", "--timeout", "10"), cwd=tmp_path, capture_output=True, text=True,
                              timeout=60)
        assert down.returncode == 0 and "stopped" in down.stdout, down.stdout
        assert launcher.wait(10) is not None
        assert child.poll() is None  # not ours: left alone, neither SIGTERM nor SIGKILL
    finally:
        stop(launcher)
        child.kill()


def _with_nodes(tmp_path, **cmds) -> None:
    """The small dataflow with some nodes' commands replaced, or nodes added (id -> command)."""
    path = tmp_path / "deploy/dataflow.yaml"
    flow = yaml.safe_load(path.read_text())
    for node in flow["nodes"]:
        node["cmd"] = cmds.pop(node["id"], node["cmd"])
    flow["nodes"] += [{"id": i, "host": "robot", "cmd": c} for i, c in cmds.items()]
    path.write_text(yaml.safe_dump(flow))


def test_down_during_start_up_stops_what_started_and_starts_no_more(tmp_path):
    """run/up.json was written once every node had started, after the router's wait of up to 10 s: a
    `snhi down` in that window said "nothing is running", and the dataflow then came up."""
    _small_dataflow(tmp_path)
    _with_nodes(tmp_path, router=f"sh -c 'sleep 3; exec \"$0\" -m services.cli router \"$@\"' {sys.executable}")
    up = spawn_logged(snhi_cmd("up"), cwd=tmp_path)
    try:
        assert wait_until(lambda: "started router" in output(up), 30.0), output(up)
        down = subprocess.run(snhi_cmd("down"), cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert down.returncode == 0 and "snhi down: stopped" in down.stdout, down.stdout
        assert up.wait(30) == 0, output(up)
    finally:
        stop(up)
    assert "started recorder" not in output(up) and not (tmp_path / "run/up.json").exists()


def test_down_stops_what_a_node_forked(tmp_path):
    """A node's command that forks (a driver's launch script): only the child itself was signalled."""
    _small_dataflow(tmp_path)
    _with_nodes(tmp_path, driver="sh -c 'sleep 377; echo done'")
    up = spawn_logged(snhi_cmd("up"), cwd=tmp_path)
    try:
        assert wait_until(lambda: "snhi up: running" in output(up), 60.0), output(up)
        assert wait_until(lambda: subprocess.run(["pgrep", "-f", "^sleep 377$"], capture_output=True).returncode == 0)
        subprocess.run(snhi_cmd("down"), cwd=tmp_path, capture_output=True, timeout=60)
        up.wait(30)
    finally:
        stop(up)
        left = subprocess.run(["pgrep", "-f", "^sleep 377$"], capture_output=True, text=True).stdout.split()
        for pid in left:
            os.kill(int(pid), signal.SIGKILL)
    assert not left


def test_an_unreadable_or_stale_run_file_blocks_neither_up_nor_down(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run/up.json").write_text("")  # an `up` killed while it wrote the file
    down = subprocess.run(snhi_cmd("down"), cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert down.returncode == 0 and "did not read" in down.stdout and not (tmp_path / "run/up.json").exists()
    # the pid of a `snhi up` killed long ago, since gone to another snhi process: its start time differs
    other = spawn_logged(snhi_cmd("router", "--listen", f"tcp/127.0.0.1:{free_port()}"))
    try:
        (tmp_path / "run/up.json").write_text(json.dumps({"pid": other.pid, "logdir": "x", "children": {},
                                                          "started": {str(other.pid): 1}}))
        down = subprocess.run(snhi_cmd("down"), cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert "stale" in down.stdout and other.poll() is None, down.stdout
    finally:
        stop(other)


def test_up_stops_every_node_when_the_router_exits(tmp_path):
    """Every node and tool reaches the others through the router: without it the dataflow is unusable."""
    _small_dataflow(tmp_path)
    up = spawn_logged(snhi_cmd("up"), cwd=tmp_path)
    try:
        assert wait_until(lambda: "snhi up: ready" in output(up), 60.0), output(up)
        children = json.loads((tmp_path / "run/up.json").read_text())["children"]
        subprocess.run(["kill", "-KILL", str(children["router"])], check=True)
        assert up.wait(30) == 1, output(up)
    finally:
        stop(up)
    assert "the router is gone, so the dataflow is unusable" in output(up)
    assert not Path(f"/proc/{children['recorder']}").exists()  # stopped (and reaped) by `up`
    assert '"event": "closed"' in (tmp_path / "logs/latest/recorder.log").read_text()
    assert not (tmp_path / "run/up.json").exists()


def test_tour_says_each_instruction_to_the_dataflow_it_starts_and_scores_its_log(tmp_path):
    """`snhi tour` on a dataflow of router, recorder, simulator (no camera), localizer, nlp and
    navigator: a leg the robot drives and one nlp refuses, both in the score of the recorded log."""
    _small_dataflow(tmp_path, ("router", "recorder", "sim", "localizer", "nlp", "onboard"))
    flow = yaml.safe_load((tmp_path / "deploy/dataflow.yaml").read_text())
    next(n for n in flow["nodes"] if n["id"] == "sim")["cmd"] += " --rgbd-rate 0"
    (tmp_path / "deploy/dataflow.yaml").write_text(yaml.safe_dump(flow))
    out = subprocess.run(snhi_cmd("tour", "--places", "fountain", "moon", "--say", "go to the {place}",
                                  "--logs", "logs", "--json", "score.json"),
                         cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "[2/2] go to the moon" in out.stdout and "unknown goal 'moon'" in out.stdout
    score = json.loads((tmp_path / "score.json").read_text())
    assert [(t["goal"], t["outcome"]) for t in score["tasks"]] == [("fountain", "arrived")], score["tasks"]
    assert score["tasks"][0]["collisions"] == 0 and not (tmp_path / "run/up.json").exists()


@pytest.mark.parametrize("json_out", [False, True], ids=["text", "json"])
def test_status_says_when_it_cannot_reach_the_router(json_out):
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    out = subprocess.run(snhi_cmd("status", "--connect", endpoint, *(["--json"] if json_out else [])),
                         cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert out.returncode == 1 and out.stdout == ""
    assert f"snhi status: cannot reach the zenoh router at {endpoint}" in out.stderr


def _mcap(tmp_path) -> Path:
    path = tmp_path / "run.mcap"
    with mcaplog.LogWriter(path) as w:
        w.write(keys.ODOM.key("tb1"), messages.encode(messages.Odometry(x=0.0, y=0.0, yaw=0.0)), log_time=10.0)
    return path


@pytest.mark.parametrize("argv, message", [
    (["up", "--profile", "nope"], "deploy/dataflow.yaml: no profile 'nope'"),  # DataflowError
    (["parse", "--map", "nowhere", "go to the cafe"], "world file not found"),  # WorldError
    (["say", "go", "--robot", "x/y"], "robot name 'x/y'"),  # ValueError of an argument check
    (["replay", "{mcap}", "--rate", "0", "--connect", "{endpoint}"], "--rate must be positive"),
    (["status", "--mode", "client", "--connect", "{endpoint}"], "Unable to connect to any of"),  # zenoh.ZError
    (["status", "--zenoh-config", "nowhere.json5"], "zenoh config nowhere.json5 does not exist"),
], ids=["dataflow", "world", "robot-name", "rate", "zenoh-open", "zenoh-config"])
def test_a_user_error_is_one_line_and_exit_2(tmp_path, argv, message):
    fill = {"mcap": str(_mcap(tmp_path)), "endpoint": f"tcp/127.0.0.1:{free_port()}"}
    argv = [a.format(**fill) for a in argv]
    out = subprocess.run(snhi_cmd(*argv), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    last = out.stderr.strip().splitlines()[-1]  # a node's log lines may come first
    assert last.startswith(f"snhi {argv[0]}: ") and message in last and ".rs:" not in last, out.stderr


def test_info_refuses_a_file_that_is_not_mcap(tmp_path):
    (tmp_path / "places.json").write_text('{"cafe": [1, 2]}')
    out = subprocess.run(snhi_cmd("info", str(tmp_path / "places.json")), cwd=ROOT, capture_output=True, text=True,
                         timeout=30)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.strip().startswith(f"snhi info: {tmp_path / 'places.json'}: not an MCAP file (")


def test_info_counts_undecodable_samples_per_channel_and_says_why_a_file_is_cut(tmp_path):
    path = tmp_path / "a.mcap"
    with mcaplog.LogWriter(path) as w:
        for i in range(3):
            w.write(keys.ODOM.key("tb1"), messages.encode(messages.Odometry(x=0.0, y=0.0, yaw=0.0)), log_time=10 + i)
        w.write(keys.ODOM.key("tb1"), b"\x81\xa2_t\xa3Bad", log_time=13)
        w.write(keys.SCAN.key("tb1"), b"not a record", log_time=13)
    out = subprocess.run(snhi_cmd("info", str(path)), cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    lines = {line.split()[0]: line for line in out.stdout.splitlines()[1:]}
    assert lines["snhi/tb1/odom"].split()[2] == "4" and "1 not decodable as Odometry" in lines["snhi/tb1/odom"]
    assert "1 not decodable as LaserScan" in lines["snhi/tb1/scan"]
    assert mcaplog.summarize(path, check=True)["channels"]["snhi/tb1/odom"]["undecodable"] == 1

    cut = tmp_path / "cut.mcap"  # a file still being written ends mid-record
    cut.write_bytes(path.read_bytes()[:-40])
    out = subprocess.run(snhi_cmd("info", str(cut)), cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert "truncated or corrupt: read up to the first chunk that is cut short or does not read (cut.mcap: the file ends mid-record" in out.stdout
