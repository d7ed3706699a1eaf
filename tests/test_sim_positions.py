"""The wander and the noise added after SUMO keep footprints apart (ded.sim.positions), and the
footprint overlap measure (ded.sim.footprints) counts what it says."""

from __future__ import annotations

import numpy as np

from ded.sim.footprints import near_pairs, overlapping_agents, overlapping_rows
from ded.sim.positions import bounded


def _two_lanes(frames: int, rng: np.random.Generator):
    """Per frame: a car beside a truck (0.4 m apart sideways), and a car 1.0 m behind the truck."""
    frame = np.tile(np.arange(frames), 3)
    vehicle = np.repeat([1, 2, 3], frames)
    along = 10.0 * np.arange(frames) * 0.1
    y = np.concatenate([along + 5.0, along + 8.0, along + 8.0 - 16.0 - 1.0])
    x = np.concatenate([np.full(frames, 1.8), np.full(frames, 1.8 + 0.5 * (1.8 + 2.5) + 0.4),
                        np.full(frames, 1.8 + 0.5 * (1.8 + 2.5) + 0.4)])
    length = np.repeat([4.5, 16.0, 4.5], frames)
    width = np.repeat([1.8, 2.5, 1.8], frames)
    return vehicle, frame, x, y, length, width


def test_near_pairs_are_every_pair_within_reach():
    frame = np.array([0, 0, 0, 1, 1, 0])
    y = np.array([0.0, 3.0, 10.0, 0.0, 2.0, 3.5])
    behind, ahead = near_pairs(frame, y, 3.5)
    pairs = {(int(b), int(a)) for b, a in zip(behind, ahead, strict=True)}
    assert pairs == {(0, 1), (0, 5), (1, 5), (3, 4)}


def test_overlap_counts_boxes_behind_the_front_bumper():
    frame = np.zeros(2, dtype=np.int64)
    length, width = np.array([4.0, 4.0]), np.array([2.0, 2.0])
    # the second's front bumper 3 m ahead of the first's: its box [y - 4, y] reaches back over it
    assert overlapping_rows(frame, np.array([0.0, 1.0]), np.array([0.0, 3.0]), length, width).all()
    assert not overlapping_rows(frame, np.array([0.0, 1.0]), np.array([0.0, 4.5]), length, width).any()
    assert not overlapping_rows(frame, np.array([0.0, 2.1]), np.array([0.0, 3.0]), length, width).any()


def test_agents_overlapping_within_the_horizon():
    frames = 120
    vehicle = np.repeat([1, 2], frames)
    frame = np.tile(np.arange(frames), 2)
    x = np.zeros(2 * frames)
    y = np.concatenate([np.full(frames, 0.0), np.full(frames, 10.0)])
    y[frames + 100] = 2.0  # vehicle 2 meets vehicle 1 at frame 100 only
    hits, agents = overlapping_agents(vehicle, frame, x, y, np.full(2 * frames, 4.0), np.full(2 * frames, 2.0))
    assert agents == 2 * (frames - 50)
    assert hits == 2 * 20  # anchors 50..69 (the last with a whole future) see frame 100 within 50 frames


def test_bounded_displacements_never_make_boxes_meet():
    rng = np.random.default_rng(0)
    vehicle, frame, x, y, length, width = _two_lanes(400, rng)
    assert not overlapping_rows(frame, x, y, length, width).any()
    dx = 1.5 * rng.standard_normal(len(frame))  # far larger than the room
    dy = 1.5 * rng.standard_normal(len(frame))
    assert overlapping_rows(frame, x + dx, y + dy, length, width).any()  # unbounded they would meet
    bx, by = bounded(frame, x, y, length, width, dx, dy)
    assert not overlapping_rows(frame, x + bx, y + by, length, width).any()
    assert (np.abs(bx) <= np.abs(dx) + 1e-12).all() and (np.sign(bx) * np.sign(dx) >= 0).all()
    # sideways the car and the truck have 0.4 m: each may use less than 0.2 m toward the other
    assert bx[vehicle == 1].max() < 0.2 and bx[vehicle == 2].min() > -0.2
    # along the lane the car behind the truck has 1.0 m: less than 0.5 m each
    assert by[vehicle == 3].max() < 0.5 and by[vehicle == 2].min() > -0.5


def test_small_displacements_with_room_are_kept_as_they_are():
    frame = np.arange(200)
    x, y = np.zeros(200), np.arange(200.0)
    length, width = np.full(200, 4.5), np.full(200, 1.8)
    rng = np.random.default_rng(1)
    dx, dy = 0.3 * rng.standard_normal(200), 0.5 * rng.standard_normal(200)
    bx, by = bounded(frame, x, y, length, width, dx, dy)
    np.testing.assert_array_equal(bx, dx)
    np.testing.assert_array_equal(by, dy)


def test_bounds_change_smoothly():
    """A neighbour that appears beside a vehicle tightens its bound over a second, not in one frame."""
    frames = 300
    frame = np.r_[np.arange(frames), np.arange(150, frames)]
    x = np.r_[np.zeros(frames), np.full(frames - 150, 2.2)]  # 0.4 m apart sideways from frame 150
    y = np.r_[np.arange(frames) * 1.0, np.arange(150, frames) * 1.0 + 2.0]
    length, width = np.full(len(frame), 4.5), np.full(len(frame), 1.8)
    dx = np.r_[np.full(frames, 0.6), np.zeros(frames - 150)]
    bx, _ = bounded(frame, x, y, length, width, dx, np.zeros(len(frame)))
    first = bx[:frames]
    assert first[:130].min() == 0.6 and first[150:].max() < 0.2
    assert np.abs(np.diff(first)).max() < 0.06  # 0.6 -> < 0.2 m spread over about 10 frames
