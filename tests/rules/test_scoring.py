"""Scores over hand-made trajectories."""

import numpy as np
import pytest

from mjdrive.rules.infractions import Infraction
from mjdrive.rules.route import short_route
from mjdrive.rules.scoring import (EpisodeRecord, infraction_penalty, infractions_per_km, paper_score,
                             route_completion, score_episode)


@pytest.fixture(scope="module")
def route(town01):
    return short_route(town01)


def along(route, s_values):
    return route.path.point_at(np.asarray(s_values))


def record(route, positions, infractions=()):
    return EpisodeRecord(route, np.asarray(positions), np.arange(len(positions)) * 0.1, list(infractions))


def test_full_drive_scores_everything(route):
    pos = along(route, np.linspace(route.dense_s[0], route.dense_s[-1] + 2.0, 200))
    rec = record(route, pos)
    assert paper_score(rec) == 80
    assert route_completion(rec) == 100.0
    assert score_episode(rec)["driving_score"] == 100.0


def test_driving_backwards_does_not_score(route):
    pos = along(route, np.linspace(route.dense_s[0], route.dense_s[0] - 30.0, 50))
    assert paper_score(record(route, pos)) == 0
    assert route_completion(record(route, pos)) == 0.0


def test_crossing_twice_counts_once(route):
    s = route.dense_s
    there = np.linspace(s[0] + 0.01, s[30] + 0.01, 40)
    back = np.linspace(s[30], s[10], 20)
    again = np.linspace(s[10], s[30] + 0.01, 20)
    rec = record(route, along(route, np.concatenate([there, back, again])))
    assert paper_score(rec) == 31


def test_points_stop_counting_at_the_first_mistake(route):
    pos = along(route, np.linspace(route.dense_s[0] + 0.01, route.dense_s[-1], 100))
    inf = Infraction("lane_invasion", step=50, time=5.0, position=tuple(pos[50]))
    rec = record(route, pos, [inf])
    full = record(route, pos[:50])
    assert paper_score(rec) == paper_score(full) < 80


def test_penalty_and_driving_score():
    infs = [{"kind": "collision_layout", "step": 3}, {"kind": "collision_vehicle", "step": 9},
            {"kind": "collision_layout", "step": 20}]
    assert infraction_penalty(infs) == pytest.approx(0.65 * 0.6 * 0.65)
    assert infraction_penalty([{"kind": "lane_invasion", "step": 1}], 100.0, 10.0) == pytest.approx(0.9)
    assert infractions_per_km(2, 2000.0, 50.0) == pytest.approx(2.0)


def test_partial_route_completion(route):
    pos = along(route, np.linspace(route.dense_s[0] + 0.01, route.dense_s[0] + 50.5, 60))
    assert route_completion(record(route, pos)) == pytest.approx(50.0, abs=2.0)
