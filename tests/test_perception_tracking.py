"""Tracking: a walking person keeps one id and the right velocity; a person who left is forgotten."""

from __future__ import annotations

import numpy as np

from services.perception.tracking import Tracker


def test_walking_person_keeps_its_id_and_gets_its_velocity():
    rng = np.random.default_rng(0)
    tr = Tracker(gate=1.0, timeout=2.0)
    v = np.array([0.8, -0.6])  # 1 m/s
    ids, vel = [], []
    for k in range(40):
        t = 100.0 + 0.2 * k  # 5 Hz
        walker = np.array([1.0, 2.0]) + v * (t - 100.0) + rng.normal(0, 0.04, 2)
        other = np.array([4.0, 0.0]) - v * (t - 100.0) + rng.normal(0, 0.04, 2)  # walking the other way
        chair = np.array([3.0, 3.0]) + rng.normal(0, 0.02, 2)
        meas = [("person", *walker, 0.4), ("chair", *chair, 0.5), ("person", *other, 0.4)]
        if k == 20:
            meas = meas[1:]  # the walker is missed once (occluded)
        out = tr.update(t, meas)
        by = {m: o for m, o in zip([m[0] + str(i) for i, m in enumerate(meas)], out)}
        if k != 20:
            ids.append((out[0].track_id, out[1].track_id, out[2].track_id))
            if k >= 10:
                vel.append((out[0].vx, out[0].vy, out[2].vx, out[2].vy, out[1].speed))
        del by
    assert len(set(ids)) == 1, "ids changed"
    assert len(set(ids[0])) == 3
    vel = np.array(vel)
    np.testing.assert_allclose(vel[:, :2].mean(0), v, atol=0.08)
    np.testing.assert_allclose(vel[:, 2:4].mean(0), -v, atol=0.08)
    assert np.abs(vel[:, :2] - v).max() < 0.35
    assert vel[:, 4].max() < 0.3  # the chair stands still
    assert len(tr.tracks) == 3


def test_tracks_are_dropped_after_the_timeout_and_a_returning_person_gets_a_new_id():
    tr = Tracker(gate=1.0, timeout=2.0)
    a = tr.update(0.0, [("person", 0.0, 0.0, 0.4)])[0]
    b = tr.update(0.2, [("person", 0.2, 0.0, 0.4)])[0]
    assert a.track_id == b.track_id and abs(b.vx - 1.0) < 1e-6
    tr.update(1.0, [])
    assert len(tr.tracks) == 1
    tr.update(2.5, [])  # unseen for 2.3 s > timeout
    assert tr.tracks == []
    c = tr.update(2.7, [("person", 0.3, 0.0, 0.4)])[0]
    assert c.track_id != a.track_id


def test_gate_separates_a_far_measurement_and_labels_never_mix():
    tr = Tracker(gate=1.0, timeout=2.0)
    p = tr.update(0.0, [("person", 0.0, 0.0, 0.4)])[0]
    out = tr.update(0.2, [("person", 3.0, 0.0, 0.4), ("chair", 0.05, 0.0, 0.4)])
    assert out[0].track_id != p.track_id  # 3 m in 0.2 s: a different person
    assert out[1].track_id != p.track_id  # a chair never continues a person


def test_time_going_backwards_resets():
    tr = Tracker()
    tr.update(100.0, [("person", 0.0, 0.0, 0.4)])
    tr.update(10.0, [("person", 0.0, 0.0, 0.4)])
    assert len(tr.tracks) == 1


def test_a_view_cut_by_the_image_side_moves_the_track_but_measures_no_velocity():
    tr = Tracker()
    a = tr.update(0.0, [("person", 0.0, 0.0, 0.45)])[0]
    b = tr.update(0.1, [("person", 0.1, 0.0, 0.2, True)])[0]  # the part in view: its centre is off
    assert b is a and b.vx == 0.0 and 0.0 < b.x < 0.1 and b.size == 0.45  # nudged; not a narrower person
    c = tr.update(0.2, [("person", 0.15, 0.0, 0.25, True)])[0]
    assert c.vx == 0.0 and c.cut
    d = tr.update(0.3, [("person", 0.0, 0.0, 0.45)])[0]  # whole again: the filter goes on from the last whole view
    assert (d.x, d.vx, d.cut) == (0.0, 0.0, False)
    e = tr.update(0.4, [("person", 0.1, 0.0, 0.45)])[0]
    assert abs(e.vx - 0.2) < 1e-9  # alpha-beta from whole views: 0 + beta * 0.1 m / 0.1 s


def test_cut_views_neither_keep_an_old_speed_nor_hide_a_new_one():
    """Review (M2 of the thirty-fifth session): a walker who stopped while cut kept 1 m/s for ever,
    and one walking while the mask flickered cut / whole read 0 m/s."""
    tr = Tracker()
    for k in range(6):  # walking at 1 m/s, whole
        walker = tr.update(0.1 * k, [("person", 0.1 * k, 0.0, 0.45)])[0]
    assert abs(walker.vx - 1.0) < 1e-6
    for k in range(6, 20):  # stopped at the image's side, seen cut
        walker = tr.update(0.1 * k, [("person", 0.5, 0.0, 0.2, True)])[0]
    assert walker.speed == 0.0  # after cut_hold (1 s) the old speed says nothing
    walker = tr.update(2.0, [("person", 0.55, 0.0, 0.45)])[0]
    assert walker.speed == 0.0 and not walker.moving  # whole again after a long cut: a fresh start
    assert tr.update(2.1, [("person", 0.55, 0.0, 0.45)])[0].speed == 0.0

    flicker = Tracker()
    for k in range(30):  # 1 m/s, every other view cut (and its centre off by 0.1 m)
        cut = k % 2 == 1
        x = 0.1 * k - (0.1 if cut else 0.0)
        track = flicker.update(0.1 * k, [("person", x, 0.0, 0.45, cut)])[0]
    assert abs(track.vx - 1.0) < 0.05 and abs(track.vy) < 1e-9

    hidden = Tracker()  # no cut views: a walker hidden for 1.5 s keeps its filter (the gate widens)
    for k in range(6):
        hidden.update(0.1 * k, [("person", 0.1 * k, 0.0, 0.45)])
    back = hidden.update(2.0, [("person", 2.0, 0.0, 0.45)])[0]
    assert back.moving and abs(back.vx - 1.0) < 1e-6


def test_a_new_tracker_does_not_reuse_the_ids_of_one_before_it():
    """A restarted perception's track 1 replaced the zone of the old track 1 in onboard (a review)."""
    first = {Tracker().update(0.0, [("person", 0.0, 0.0, 0.4)])[0].track_id for _ in range(20)}
    assert len(first) == 20
