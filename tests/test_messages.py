"""Every record round-trips through msgpack; every decoder answers bad input with DecodeError only."""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared import messages as m


def samples() -> list:
    """One filled-in instance of every registered record."""
    c = m.Constraint(id=0, phrase="keep away from people", object="people", label="person", radius=1.2)
    return [
        m.Instruction(text="go to the cafe", source="test", id="abc"),
        m.Task(task_id="t1", revision=2, goal_place="cafe", goal_xy=[24.0, 10.5], constraints=[c],
               instruction="go to the cafe and keep away from people", instruction_id="abc"),
        m.GroundedObjects(task_id="t1", frame_stamp=12.5, objects=[
            m.GroundedObject(constraint_id=0, label="person", x=1.0, y=2.0, radius=1.2, confidence=0.9,
                             track_id=7, vx=0.3, vy=-0.1, size=0.5)]),
        m.LaserScan(angle_min=-np.pi / 2, angle_increment=np.pi / 511, range_max=6.0,
                    ranges=np.linspace(0.1, 6.0, 512, dtype=np.float32)),
        m.Odometry(x=1.0, y=2.0, yaw=0.5, v=0.3, w=-0.2),
        m.RGBDFrame(frame_id=3, width=320, height=240, fx=277.1, fy=277.1, cx=160.0, cy=120.0,
                    color_jpeg=b"\xff\xd8jpeg", depth_png=b"\x89PNGdepth", camera_to_base=np.eye(4),
                    base_pose=[1.0, 2.0, 0.3], pose_frame="odom"),
        m.Localization(map_to_odom=[3.0, -2.0, 0.4], spread=0.05, match=0.8),
        m.VelocityCommand(v=0.5, w=0.1),
        m.Path(poses=np.arange(12, dtype=np.float64).reshape(4, 3), kind="local"),
        m.Costmap(resolution=0.1, origin_x=-4.0, origin_y=-4.0, data=np.full((80, 80), 254, np.uint8)),
        m.Status(node="onboard", state=m.State.NAVIGATING, reason="on the way", task_id="t1"),
        m.ParseResult(text="go to the cafe", result_json='{"goal": null}'),
        m.DetectorInfo(model="light", labels=["chair", "person"]),
        m.SimTruth(sim_time=3.0, robot_pose=[1.0, 2.0, 0.1], people=np.ones((3, 5), np.float32), collisions=1),
        m.Collision(sim_time=3.0, what="person", label="person", x=1.0, y=2.0),
        m.NodeStats(node="nlp", robot="tb1", pid=12, uptime=3.5, counters={"a.received": 3}, rates={"a": 9.5}),
    ]


def test_samples_cover_every_registered_type():
    assert {type(s).__name__ for s in samples()} == set(m.message_types())


def _equal(a, b) -> bool:
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    if isinstance(a, list):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    return a == b


@pytest.mark.parametrize("msg", samples(), ids=lambda s: type(s).__name__)
def test_round_trip(msg):
    data = m.encode(msg)
    back = m.decode(data)
    assert _equal(msg, back)
    assert m.decode(data, type(msg)) is not None
    assert m.peek(data) == (type(msg).__name__, msg.stamp)


def test_arrays_decode_without_copy():
    scan = samples()[3]
    data = m.encode(scan)
    back = m.decode(data)
    assert not back.ranges.flags.owndata  # a view of the received buffer
    assert not back.ranges.flags.writeable


def test_an_empty_array_round_trips():
    """A world with no people sends sim/truth with people of shape (0, 5)."""
    truth = m.SimTruth(sim_time=1.0, robot_pose=[0.0, 0.0, 0.0], people=np.zeros((0, 5), np.float32), collisions=0)
    back = m.decode(m.encode(truth))
    assert back.people.shape == (0, 5) and back.people.dtype == np.float32


def test_wrong_expected_type_is_a_decode_error():
    with pytest.raises(m.DecodeError, match="expected Task"):
        m.decode(m.encode(m.VelocityCommand(v=0.1, w=0.0)), m.Task)


def test_schema_version_mismatch_is_a_decode_error():
    body = msgpack.unpackb(m.encode(m.VelocityCommand(v=0.1, w=0.0)))
    body["_v"] = 99
    with pytest.raises(m.DecodeError, match="schema version 99"):
        m.decode(msgpack.packb(body))


@pytest.mark.parametrize("patch, error", [
    ({"v": "fast"}, "expected a number"),
    ({"v": True}, "expected a number"),
    ({"stamp": float("nan")}, "not finite"),
    ({"_t": "Nope"}, "unknown message type"),
])
def test_mistyped_fields(patch, error):
    body = msgpack.unpackb(m.encode(m.VelocityCommand(v=0.1, w=0.0)))
    body.update(patch)
    with pytest.raises(m.DecodeError, match=error):
        m.decode(msgpack.packb(body))


def test_missing_field_and_extra_field():
    body = msgpack.unpackb(m.encode(m.VelocityCommand(v=0.1, w=0.0)))
    del body["w"]
    with pytest.raises(m.DecodeError, match="missing field 'w'"):
        m.decode(msgpack.packb(body))
    body = msgpack.unpackb(m.encode(m.VelocityCommand(v=0.1, w=0.0)))
    body["added_by_a_newer_sender"] = 1
    assert m.decode(msgpack.packb(body)).v == 0.1


def test_bad_nested_record_and_bad_enum():
    task = msgpack.unpackb(m.encode(samples()[1]))
    task["constraints"][0]["radius"] = "big"
    with pytest.raises(m.DecodeError, match=r"constraints\[0\]\.radius"):
        m.decode(msgpack.packb(task))
    status = msgpack.unpackb(m.encode(next(s for s in samples() if isinstance(s, m.Status))))
    status["state"] = "dancing"
    with pytest.raises(m.DecodeError, match="not one of"):
        m.decode(msgpack.packb(status))


def test_bad_array_shape():
    body = msgpack.unpackb(m.encode(samples()[3]))
    body["ranges"]["__nd__"][1] = [1000]
    with pytest.raises(m.DecodeError, match="bad array"):
        m.decode(msgpack.packb(body))


def test_instruction_from_plain_text_and_record():
    assert m.decode_instruction("go to the café".encode()).text == "go to the café"
    assert m.decode_instruction(m.encode(m.Instruction(text="hi", id="x"))).id == "x"
    for bad in (b"", b"\xff\xfe\x00", m.encode(m.VelocityCommand(v=0.0, w=0.0))):
        with pytest.raises(m.DecodeError):
            m.decode_instruction(bad)


# -- fuzzing: random bytes and random msgpack never raise anything but DecodeError ---------------

msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats() | st.text(max_size=20)
    | st.binary(max_size=40),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10) | st.integers(-2**63, 2**63 - 1), inner, max_size=5),
    max_leaves=20,
)
type_names = st.sampled_from(sorted(m.message_types()) + ["Nope", ""])


@st.composite
def record_like(draw):
    """Maps that look like records: a real type name, a version, and fields of random values,
    sometimes a real record with one field replaced."""
    if draw(st.booleans()):
        body = msgpack.unpackb(m.encode(draw(st.sampled_from(samples()))))
        if body and draw(st.booleans()):
            body[draw(st.sampled_from(sorted(body)))] = draw(msgpack_values)
        return body
    body = draw(st.dictionaries(st.text(max_size=12), msgpack_values, max_size=8))
    body["_t"] = draw(type_names)
    body["_v"] = draw(st.sampled_from([1, 0, 2, "1", None]))
    return body


def _only_decode_error(fn, data):
    try:
        fn(data)
    except m.DecodeError:
        pass


decoders = [m.decode, m.decode_instruction] + [lambda d, t=t: m.decode(d, t) for t in m.message_types().values()]


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=200))
def test_fuzz_random_bytes(data):
    for fn in decoders:
        _only_decode_error(fn, data)


@settings(max_examples=300, deadline=None)
@given(value=msgpack_values | record_like())
def test_fuzz_random_msgpack(value):
    data = msgpack.packb(value, use_bin_type=True)
    for fn in decoders:
        _only_decode_error(fn, data)
