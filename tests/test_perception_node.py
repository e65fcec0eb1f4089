"""The perception service over zenoh: a Task and simulator frames in, GroundedObjects out; bad input
is counted and dropped. The in-process tests use the simulator's masks (TruthSegmenter) so they do
not depend on the trained model; the subprocess test runs `snhi perception` with the light model."""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import numpy as np
import pytest

from services.perception.node import Perception
from services.perception.segmenter import LIGHT_WEIGHTS
from services.perception.testing import TruthSegmenter, person_views
from services.perception.tracking import Tracker
from shared import keys, messages
from shared.images import MAX_PIXELS, ImageTooLarge, declared_size, decode_rgbd, encode_rgbd
from tests.conftest import output, spawn_logged, stop, wait_until


@pytest.fixture(scope="module")
def views():
    from services.sim import SimConfig, Simulation

    sim = Simulation("campus", seed=5, config=SimConfig())
    v = person_views(sim, 3, np.random.default_rng(2), dist=(2.0, 3.5), min_area=1500, clear_only=True)
    sim.close()
    assert len(v) == 3
    return v


def task(constraints=True, task_id="t1", radius=1.0):
    cs = [messages.Constraint(id=0, phrase="keep away from the people", object="the people", label="person",
                              radius=radius)] if constraints else []
    return messages.Task(task_id=task_id, revision=0, goal_place="cafe", goal_xy=[31.1, 26.0], constraints=cs)


def frames_of(views, seg=None, t0=None):
    t0 = time.time() if t0 is None else t0
    out = []
    for k, (f, mask, truth, i) in enumerate(views):
        msg = encode_rgbd(f, frame_id=k, stamp=t0 + 0.2 * k)
        if seg is not None:
            seg.register(decode_rgbd(msg)[0], f.instances, f.instance_labels)
        out.append((msg, truth))
    return out


def with_size(data: bytes, height: int, width: int) -> bytes:
    """A JPEG or PNG whose header says (height, width); the pixel data is left as it was."""
    out = bytearray(data)
    if out[:4] == b"\x89PNG":
        out[16:24] = width.to_bytes(4, "big") + height.to_bytes(4, "big")
    else:
        i = out.index(b"\xff\xc0")  # baseline start of frame, as OpenCV writes it
        out[i + 5:i + 9] = height.to_bytes(2, "big") + width.to_bytes(2, "big")
    assert declared_size(bytes(out)) == (height, width)
    return bytes(out)


class Collector:
    def __init__(self):
        self.items = []

    def __call__(self, msg):
        self.items.append(msg)


def spin_until(nodes, pred, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not pred():
        for n in nodes:
            n.spin_once(0.02)
    return pred()


def test_service_grounds_the_person_over_zenoh(router, views):
    seg = TruthSegmenter()
    frames = frames_of(views, seg)
    with router.node("perception") as pnode, router.node("driver") as drv:
        perception = Perception(pnode, seg, Tracker())
        got, shown = Collector(), Collector()
        drv.subscribe(keys.CONSTRAINTS, got)
        drv.subscribe(keys.DETECTIONS, shown)
        pub_task, pub_rgbd = drv.publisher(keys.TASK), drv.publisher(keys.RGBD)
        assert pub_task.wait_for_subscribers(5) and pub_rgbd.wait_for_subscribers(5)
        # no task yet: detections for display, nothing on constraints
        pub_rgbd.put(dataclasses.replace(frames[0][0], stamp=frames[0][0].stamp - 0.2))  # an earlier frame
        assert spin_until([pnode, drv], lambda: len(shown.items) >= 1)
        assert got.items == []
        pub_task.put(task())
        assert spin_until([pnode, drv], lambda: perception.task is not None)
        for msg, _ in frames:
            pub_rgbd.put(msg)
            assert spin_until([pnode, drv], lambda n=len(got.items): len(got.items) > n)
        assert len(got.items) == 3
        for g, (msg, truth) in zip(got.items, frames):
            assert g.task_id == "t1" and g.frame_stamp == pytest.approx(msg.stamp)
            people = [o for o in g.objects if o.label == "person"]
            assert people and all(o.constraint_id == 0 and o.radius == 1.0 for o in people)
            best = min(math.hypot(o.x - truth[0], o.y - truth[1]) for o in people)
            assert best < 0.2
            assert all(o.size > 0.1 and o.track_id > 0 and o.confidence > 0.5 for o in people)
        assert all(o.label != "person" for s in shown.items[1:] for o in s.objects)
        assert pnode.counters.get("frames.processed") == 4
        assert pnode.counters.get("latency_ms.total") >= 0


def test_bad_frames_and_empty_tasks_are_counted_drops(router, views):
    seg = TruthSegmenter()
    (good, _), = frames_of(views[:1], seg)
    with router.node("perception") as pnode:
        p = Perception(pnode, seg, Tracker())
        sent = pnode.counters
        p.on_rgbd(dataclasses.replace(good, color_jpeg=b"\xff\xd8 not a jpeg"))
        p.on_rgbd(dataclasses.replace(good, depth_png=b""))
        p.on_rgbd(dataclasses.replace(good, width=good.width // 2))  # sizes do not match the frame
        p.on_rgbd(dataclasses.replace(good, fx=0.0))
        p.on_rgbd(dataclasses.replace(good, fy=float("nan")))
        p.on_rgbd(dataclasses.replace(good, base_pose=[1.0]))
        p.on_rgbd(dataclasses.replace(good, camera_to_base=np.eye(3)))
        p.on_rgbd(dataclasses.replace(good, camera_to_base=np.full((4, 4), "x")))
        # finite but implausible: each put objects at the robot itself (a lethal disc) or 1e300 m away
        cam = np.asarray(good.camera_to_base, float)
        p.on_rgbd(dataclasses.replace(good, camera_to_base=np.zeros((4, 4))))  # a transform never set
        p.on_rgbd(dataclasses.replace(good, camera_to_base=cam.astype(complex)))
        p.on_rgbd(dataclasses.replace(good, camera_to_base=np.diag([2.0, 2.0, 2.0, 1.0]) @ cam))  # scaled
        p.on_rgbd(dataclasses.replace(good, base_pose=[1e300, 0.0, 0.0]))
        p.on_rgbd(dataclasses.replace(good, fx=1e-300))
        p.on_rgbd(dataclasses.replace(good, cx=1e300))
        p.on_rgbd(dataclasses.replace(good, depth_scale=1e-300))
        p.on_rgbd(dataclasses.replace(good, width=4096, height=1))  # crashed the model's resize
        p.on_rgbd(dataclasses.replace(good, width=10, height=10))
        p.on_rgbd(dataclasses.replace(good, stamp=time.time() + 1e6))  # it would reset the tracker
        p.on_rgbd(dataclasses.replace(good, stamp=float("nan")))
        p.on_rgbd(dataclasses.replace(good, stamp=time.time() - 60.0))  # says nothing of where people are now
        for scale in (float("nan"), 0.0, -1.0, float("inf")):  # every depth would read 0: "nobody seen"
            p.on_rgbd(dataclasses.replace(good, depth_scale=scale))
        # a PNG whose header says 20000 x 20000 (a few hundred kB can decode to gigabytes): refused on
        # the header, before decoding
        p.on_rgbd(dataclasses.replace(good, depth_png=with_size(good.depth_png, 20000, 20000)))
        assert sent.get("rgbd.bad_stamp") == 3
        assert sent.get("rgbd.bad_depth_scale") == 5
        assert sent.get("rgbd.corrupt") == 2
        assert sent.get("rgbd.size_mismatch") == 1
        assert sent.get("rgbd.too_large") == 1
        assert sent.get("rgbd.bad_intrinsics") == 4
        assert sent.get("rgbd.bad_pose") == 7
        assert sent.get("rgbd.bad_size") == 2
        assert sent.get("frames.processed") == 0
        # a task no node can act on (a zone of radius nan): refused, nothing is grounded for it
        p.on_task(task(radius=float("nan")))
        assert sent.get("task.rejected") == 1 and p.task is None
        # an empty task: counted, and nothing goes out on constraints
        p.on_task(task(constraints=False))
        assert sent.get("task.empty") == 1
        p.on_rgbd(good)
        assert sent.get("frames.processed") == 1
        assert sent.get("constraints.sent") == 0 and sent.get("detections.sent") == 1
        p.on_task(task())
        p.on_rgbd(dataclasses.replace(good, stamp=good.stamp + 0.2))
        assert sent.get("constraints.sent") == 1
        # the same frame again, and one overtaken on the way: each object would start a second track
        p.on_rgbd(dataclasses.replace(good, stamp=good.stamp + 0.2))
        p.on_rgbd(dataclasses.replace(good, stamp=good.stamp + 0.1))
        assert sent.get("rgbd.not_newer") == 2 and sent.get("constraints.sent") == 1
        p.on_rgbd(dataclasses.replace(good, stamp=good.stamp - 5.0))  # the camera's clock set back: taken
        assert sent.get("rgbd.not_newer") == 2 and sent.get("constraints.sent") == 2
        p.on_rgbd(dataclasses.replace(good, stamp=good.stamp - 4.8))
        p.on_task(dataclasses.replace(task(), active=False))  # "stop": back to publishing nothing
        p.on_rgbd(dataclasses.replace(good, stamp=good.stamp + 0.4))
        assert sent.get("constraints.sent") == 3


def test_frames_larger_than_a_camera_are_refused_before_decoding(router, views):
    seg = TruthSegmenter()
    (good, _), = frames_of(views[:1], seg)
    big = (4096, 4097)  # one column more than MAX_PIXELS allows
    assert big[0] * big[1] > MAX_PIXELS >= 4096 * 4096
    # frame and headers agree on the size (as in the audit's 1 MB JPEG of 8000 x 8000): only the limit
    # stops the decoder allocating the whole image
    huge = dataclasses.replace(good, height=big[0], width=big[1], color_jpeg=with_size(good.color_jpeg, *big),
                               depth_png=with_size(good.depth_png, *big))
    with pytest.raises(ImageTooLarge):
        decode_rgbd(huge)
    # the frame alone says too much (its images are small): refused before their headers are read
    with pytest.raises(ImageTooLarge):
        decode_rgbd(dataclasses.replace(good, height=20000, width=20000))
    # the limit itself is a plausible camera: 4096 x 4096 is checked against the images, not refused
    with pytest.raises(ValueError, match="the frame says") as e:
        decode_rgbd(dataclasses.replace(good, height=4096, width=4096))
    assert not isinstance(e.value, ImageTooLarge)
    # a size behind 128 kB of application segments (an EXIF thumbnail, an ICC profile) is read; one past
    # the first MiB cannot be checked: refused
    pad = b"\xff\xef" + (65533).to_bytes(2, "big") + bytes(65531)
    decode_rgbd(dataclasses.replace(good, color_jpeg=good.color_jpeg[:2] + pad * 2 + good.color_jpeg[2:]))
    hidden = good.color_jpeg[:2] + pad * 17 + good.color_jpeg[2:]
    with pytest.raises(ValueError, match="no JPEG or PNG size"):
        decode_rgbd(dataclasses.replace(good, color_jpeg=hidden))
    with router.node("perception") as pnode:
        p = Perception(pnode, seg, Tracker())
        p.on_task(task())
        p.on_rgbd(huge)
        p.on_rgbd(dataclasses.replace(huge, color_jpeg=good.color_jpeg, depth_png=good.depth_png))
        p.on_rgbd(dataclasses.replace(good, color_jpeg=hidden))
        assert pnode.counters.get("rgbd.too_large") == 2 and pnode.counters.get("rgbd.corrupt") == 1
        assert pnode.counters.get("frames.processed") == 0
        p.on_rgbd(good)  # the node goes on with the next good frame
        assert pnode.counters.get("frames.processed") == 1 and pnode.counters.get("constraints.sent") == 1


def test_an_unusable_task_leaves_the_current_task(router, views):
    seg = TruthSegmenter()
    (good, _), = frames_of(views[:1], seg)
    with router.node("perception") as pnode:
        p = Perception(pnode, seg, Tracker())
        current = task(task_id="good")
        p.on_task(current)
        p.on_rgbd(good)
        assert pnode.counters.get("constraints.sent") == 1
        nan = float("nan")
        bad = [dataclasses.replace(task(task_id="other"), goal_xy=[nan, 0.0]),
               dataclasses.replace(task(task_id="good"), goal_xy=[1.0, 2.0, 3.0], revision=1),
               task(task_id="other", radius=nan),
               task(task_id="other", radius=1e6),
               # two constraints with one id: the second's labels took the first's place in the
               # grounding, and the person got no zone (a review)
               dataclasses.replace(task(task_id="other"), constraints=task().constraints + [messages.Constraint(
                   id=0, phrase="avoid the chairs", object="the chairs", label="chair", radius=0.5)])]
        for t in bad:
            p.on_task(messages.decode(messages.encode(t), messages.Task))  # as it comes off the wire
        assert pnode.counters.get("task.rejected") == len(bad)
        assert p.task is current
        p.on_rgbd(dataclasses.replace(good, stamp=good.stamp + 0.2))  # still grounding the good task
        assert pnode.counters.get("constraints.sent") == 2
        # a cancel needs no goal: it still ends the task
        p.on_task(dataclasses.replace(current, goal_xy=[nan, nan], active=False))
        assert pnode.counters.get("task.rejected") == len(bad) and p.task is None
        p.on_rgbd(dataclasses.replace(good, stamp=good.stamp + 0.4))
        assert pnode.counters.get("constraints.sent") == 2


def test_it_says_what_it_can_detect_and_counts_tasks_it_cannot_ground(router):
    seg = TruthSegmenter()
    seg.labels = frozenset({"person", "chair"})
    with router.node("perception") as pnode, router.node("nlp") as asker:
        p = Perception(pnode, seg, Tracker())
        answers = []
        end = time.monotonic() + 10
        while not answers and time.monotonic() < end:  # the queryable's declaration travels first
            answers = [a for a in asker.session.get(keys.service("tb1", "perception/labels"), timeout=2) if a.ok]
            time.sleep(0.1)
        info = messages.decode(answers[0].ok.payload.to_bytes(), messages.DetectorInfo)
        assert info.model == "truth" and info.labels == ["chair", "person"]
        p.on_task(task())
        assert pnode.counters.get("task.undetectable") == 0
        umbrellas = messages.Constraint(id=1, phrase="avoid the umbrellas", object="the umbrellas", label="umbrella")
        p.on_task(dataclasses.replace(task(), constraints=task().constraints + [umbrellas]))
        assert pnode.counters.get("task.undetectable") == 1 and p.task.constraints[1].label == "umbrella"


def test_latest_only_drops_stale_frames(router, views):
    seg = TruthSegmenter()
    frames = frames_of(views, seg)
    with router.node("perception") as pnode, router.node("driver") as drv:
        p = Perception(pnode, seg, Tracker())
        pub = drv.publisher(keys.RGBD)
        assert pub.wait_for_subscribers(5)
        for k in range(6):  # a burst while the loop is busy: only the newest survives
            pub.put(dataclasses.replace(frames[k % 3][0], frame_id=k))
        # zenoh may itself drop a sample of a burst (congestion control "drop"): count what arrived
        # (waiting less than perception's 10 s frame age limit, past which the frames would be stale)
        wait_until(lambda: pnode.counters.get("rgbd.received") == 6, 4)
        received = pnode.counters.get("rgbd.received")
        assert received >= 3, pnode.counters.snapshot()
        pnode.spin_once(0.1)
        assert pnode.counters.get("frames.processed") == 1
        assert pnode.counters.get("rgbd.dropped") == received - 1
        assert p.pipeline.tracker.tracks


@pytest.mark.skipif(not LIGHT_WEIGHTS.exists(), reason="no trained light model yet")
def test_snhi_perception_process_with_the_light_model(router, views):
    from services.cli import COMMANDS

    if "perception" in COMMANDS:
        proc = router.spawn("perception", "--threads", "1")
    else:  # not registered in the snhi CLI yet: the module runs on its own
        proc = spawn_logged([sys.executable, "-m", "services.perception", "--threads", "1", *router.args()])
    try:
        frames = frames_of(views)
        with router.node("driver") as drv:
            got = Collector()
            drv.subscribe(keys.CONSTRAINTS, got)
            pub_task, pub_rgbd = drv.publisher(keys.TASK), drv.publisher(keys.RGBD)
            assert pub_task.wait_for_subscribers(60), output(proc)
            pub_task.put(task(task_id="proc"))
            end = time.monotonic() + 60
            k = 0
            while time.monotonic() < end and not any(o.label == "person" for g in got.items for o in g.objects):
                msg, _ = frames[k % 3]
                pub_rgbd.put(dataclasses.replace(msg, stamp=time.time()))
                k += 1
                spin_until([drv], lambda n=len(got.items): len(got.items) > n, 3.0)
            people = [(o, g) for g in got.items for o in g.objects if o.label == "person"]
            assert people, f"no person grounded in {len(got.items)} messages\n{output(proc)[-2000:]}"
            assert all(g.task_id == "proc" for g in got.items)
            answer, = drv.session.get(keys.service("tb1", "perception/labels"), timeout=10)
            info = messages.decode(answer.ok.payload.to_bytes(), messages.DetectorInfo)
            assert info.model == "light" and len(info.labels) == 15 and "person" in info.labels
    finally:
        stop(proc)


@pytest.mark.skipif(not LIGHT_WEIGHTS.exists(), reason="no trained light model yet")
def test_a_perception_started_mid_task_asks_nlp_for_the_task(router, views):
    """A perception restarted while the robot is on a task grounded nothing (the task is said once)
    and the robot waited on it for ever (an audit): it now asks nlp for the task it holds."""
    with router.node("nlp") as nlp:
        nlp.queryable(keys.service("tb1", "nlp/task"), lambda _payload: task(task_id="held"))
        proc = router.spawn("perception", "--threads", "1")
        try:
            assert wait_until(lambda: "task recovered from nlp" in output(proc), 90.0), output(proc)
            frames = frames_of(views)
            got = Collector()
            nlp.subscribe(keys.CONSTRAINTS, got)
            pub_rgbd = nlp.publisher(keys.RGBD)
            assert pub_rgbd.wait_for_subscribers(30), output(proc)
            k = 0
            end = time.monotonic() + 60
            while time.monotonic() < end and not got.items:  # no task is ever published
                pub_rgbd.put(dataclasses.replace(frames[k % 3][0], stamp=time.time()))
                k += 1
                spin_until([nlp], lambda: bool(got.items), 3.0)
            assert got.items and all(g.task_id == "held" for g in got.items), output(proc)[-2000:]
        finally:
            stop(proc)


def test_a_frame_posed_in_odom_is_placed_in_the_map_with_the_localizers_correction(router, views):
    """A driver that knows only its wheel odometry sends base_pose in frame "odom": with no localizer
    tracking, the frame is dropped and counted; with its map -> odom correction, the person lands
    where the same frame posed in the map puts them."""
    from shared.poses import compose, inverse

    seg = TruthSegmenter()
    (good, truth), = frames_of(views[:1], seg)
    correction = (3.0, -2.0, 0.4)  # map -> odom
    in_odom = dataclasses.replace(good, base_pose=list(compose(inverse(correction), good.base_pose)), pose_frame="odom")
    with router.node("perception") as pnode, router.node("navigator") as nav:
        p = Perception(pnode, seg, Tracker())
        p.on_task(task())
        sent = Collector()
        nav.subscribe(keys.CONSTRAINTS, sent)
        assert p.pub_constraints.wait_for_subscribers(5)
        p.on_rgbd(in_odom)
        p.on_rgbd(dataclasses.replace(in_odom, pose_frame="base_link", stamp=in_odom.stamp + 0.1))
        p.on_localization(messages.Localization(map_to_odom=[float("nan"), 0.0, 0.0], spread=0.1))
        p.on_localization(messages.Localization(map_to_odom=list(correction), spread=0.9, state="lost"))
        p.on_rgbd(dataclasses.replace(in_odom, stamp=in_odom.stamp + 0.2))
        assert (pnode.counters.get("rgbd.unlocalised"), pnode.counters.get("rgbd.bad_pose_frame"),
                pnode.counters.get("localization.rejected")) == (2, 1, 1)
        p.on_localization(messages.Localization(map_to_odom=list(correction), spread=0.05))
        p.on_rgbd(dataclasses.replace(in_odom, stamp=in_odom.stamp + 0.3))
        assert spin_until([nav], lambda: len(sent.items) == 1)
        people = [o for o in sent.items[-1].objects if o.label == "person"]
        assert people and min(math.hypot(o.x - truth[0], o.y - truth[1]) for o in people) < 0.2
