"""The batched rules against the per-world ones, on the same drives of the real MuJoCo task."""

import math

import numpy as np
import pytest

import mjdrive.tasks
from mjdrive.data.expert import Expert, ExpertConfig
from mjdrive.rules.batched import KIND_INDEX, BatchedInfractions, BatchedProgress, footprints
from mjdrive.rules.infractions import KINDS
from mjdrive.tasks.route_following import PROTOCOLS

MAX_STEPS = 300


def _drive(policy, noise=0.0, seed=0):
    """One leaderboard episode (it drives on after lane invasions and collisions) of the short route:
    what the per-world monitor and tracker saw and said at every step."""
    env = mjdrive.tasks.load("short_route", seed=seed, cameras=False, protocol="leaderboard")
    task = env.task
    expert = Expert(env, ExpertConfig(steer_noise=noise), seed=seed)
    ts = env.reset()
    raw, check = [], task.monitor.check

    def spy(*args, **kwargs):  # what the monitor found, before the task keeps each infraction once
        out = check(*args, **kwargs)
        raw.append({f.kind for f in out})
        return out
    task.monitor.check = spy
    steps = []
    while not ts.last() and len(steps) < MAX_STEPS:
        action = expert.act(ts.observation) if policy == "expert" else policy(len(steps))
        ts = env.step(action)
        w = task.world
        steps.append(dict(pos=w.position[:2].copy(), heading=w.heading, speed=w.forward_speed,
                          time=float(env.physics.data.time), contact=bool(w.static_contacts()),
                          crossed=task.tracker.crossed, s=task.tracker.s, lateral=task.tracker.lateral,
                          target=task.tracker.next_target(), command=int(task.tracker.command())))
    return task, steps[:len(raw)], raw  # a step whose physics diverged is not judged


@pytest.fixture(scope="module")
def drives():
    weave = lambda k: np.array([0.7 * math.sin(k / 6.0), 0.6])  # noqa: E731  lane invasions, curbs
    flat_out = lambda k: np.array([0.0, 1.0])  # noqa: E731  straight on at the turn: off the road, into the block
    return [_drive("expert"), _drive("expert", noise=0.6, seed=3), _drive(weave), _drive(flat_out)]


def test_progress_and_infractions_match_the_per_world_rules_step_by_step(drives):
    task = drives[0][0]
    n, steps = len(drives), max(len(d[1]) for d in drives)
    progress = BatchedProgress(task.route, n)
    monitor = BatchedInfractions(task.route, task.network, n, task.infraction_config)
    progress.reset(0)
    monitor.reset(0.0)
    end_on = np.array([k in PROTOCOLS["leaderboard"] for k in KINDS])
    seen = np.zeros(len(KINDS), dtype=int)
    for k in range(steps):
        active = np.array([k < len(d[1]) for d in drives])
        row = [d[1][min(k, len(d[1]) - 1)] for d in drives]
        arr = lambda key: np.array([r[key] for r in row])  # noqa: E731
        found = monitor.check(arr("pos"), arr("heading"), arr("speed"), arr("time"), progress, arr("contact"), active)
        ending = (found & end_on).any(axis=1)
        progress.update(arr("pos"), active & ~ending)
        for i, d in enumerate(drives):
            if not active[i]:
                continue
            kinds = {KINDS[j] for j in np.flatnonzero(found[i])}
            assert kinds == d[2][k], f"drive {i} step {k}: batched {sorted(kinds)}, per world {sorted(d[2][k])}"
            r = row[i]
            assert progress.crossed[i] == r["crossed"], (i, k)
            assert progress.s[i] == pytest.approx(r["s"], abs=1e-9) and progress.lateral[i] == pytest.approx(
                r["lateral"], abs=1e-9), (i, k)
            assert progress.next_target()[i] == r["target"] and progress.command()[i] == r["command"], (i, k)
        seen += found.sum(axis=0)
    # the drives exercise the detectors: each of these kinds happened on some step
    for kind in ("collision_layout", "lane_invasion", "off_road"):
        assert seen[KIND_INDEX[kind]] > 0, (kind, dict(zip(KINDS, seen)))
    assert progress.done[0]  # the expert completed the route


def test_footprints_are_the_worlds_corners(drives):
    task, steps, _ = drives[2]
    w = task.world
    np.testing.assert_allclose(footprints(w.position[None], np.array([w.heading]))[0], w.corners(), atol=1e-12)
