import math

import numpy as np
import pytest

from mjdrive.rules.route import (EVAL_SEEDS, ProgressTracker, RoadOption, build_route, lanes_through, long_route,
                           random_route, short_route)


def test_long_route_matches_the_paper(town01):
    r = long_route(town01)
    assert r.n_dense == 760 and len(r.sparse_idx) == 20
    assert r.length == pytest.approx(2500, rel=0.05)
    assert r.turns == [RoadOption.LEFT, RoadOption.LEFT, RoadOption.RIGHT, RoadOption.RIGHT]
    x0, y0, h0 = r.start_pose(0)
    x1, y1, h1 = r.start_pose(r.n_dense - 1)
    assert h0 == pytest.approx(math.pi / 2) and h1 == pytest.approx(math.pi / 2)  # north, north
    xmin, _, xmax, _ = town01.bounds
    assert x0 > xmax - 20 and x1 < xmin + 20  # east side to west side


def test_short_route_is_the_first_100_m(town01):
    s, lr = short_route(town01), long_route(town01)
    assert s.n_dense == 80 and len(s.sparse_idx) == 4 and s.length == pytest.approx(100.0)
    assert s.turns == [RoadOption.LEFT]
    np.testing.assert_allclose(s.dense[0], lr.dense[0])
    assert lr.path.local_coordinates(s.dense[-1])[0] == pytest.approx(lr.dense_s[0] + 100.0, abs=0.01)


def test_sparse_points_keep_start_end_and_command_changes(town01):
    r = long_route(town01)
    changes = [i for i in range(1, r.n_dense) if r.commands[i] != r.commands[i - 1]]
    assert set(changes) | {0, r.n_dense - 1} <= set(r.sparse_idx.tolist())
    assert np.all(np.diff(r.sparse_idx) > 0)


def test_straight_through_a_junction_is_straight(town01):
    lanes = lanes_through(town01, [(0, 1), (1, 1), (2, 1)])
    r = build_route(town01, "straight", lanes, 10.0, 500.0)
    assert RoadOption.STRAIGHT in r.commands and not r.turns


def test_random_routes_are_seeded_and_turn(town01):
    a, b = random_route(town01, 7), random_route(town01, 7)
    np.testing.assert_array_equal(a.dense, b.dense)
    assert not np.array_equal(a.dense[:5], random_route(town01, 8).dense[:5])
    for seed in EVAL_SEEDS[:5]:
        assert random_route(town01, seed).turns


def test_progress_counts_forward_crossings_once(town01):
    r = short_route(town01)
    t = ProgressTracker(r)
    total = 0
    for s in np.linspace(r.dense_s[0] + 0.01, r.dense_s[20] + 0.01, 30):
        total += t.update(r.path.point_at(s))
    assert total == 21
    # back and forth over the same points: nothing new
    for s in np.linspace(r.dense_s[20], r.dense_s[5], 10):
        total += t.update(r.path.point_at(s))
    assert total == 21


def test_target_and_command_follow_progress(town01):
    r = short_route(town01)
    t = ProgressTracker(r)
    assert t.command() == RoadOption.LEFT  # the next sparse point is the turn's entry
    junction = int(np.argmax(r.in_junction))

    def drive_to(index):
        for s in np.linspace(t.s, r.dense_s[index], 20):
            t.update(r.path.point_at(s))

    drive_to(junction + 3)
    assert t.command() == RoadOption.LEFT  # still turning
    drive_to(r.n_dense - 10)
    assert t.command() == RoadOption.LANE_FOLLOW


def test_progress_cannot_jump_ahead(town01):
    t = ProgressTracker(short_route(town01))
    assert t.update(short_route(town01).dense[-1]) == 0
