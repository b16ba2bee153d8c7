"""Physical checks of the car on open ground south of town01."""

import math

import numpy as np
import pytest

from mjdrive.sim.car import MAX_STEER, WHEELBASE, Controls, ackermann_angles
from mjdrive.sim.world import World

START = (600.0, -200.0, 0.0)  # open ground south of the town, heading east


@pytest.fixture(scope="module")
def world():
    return World.from_spec("town01")


def hold_speed(world, v, target):
    return float(np.clip(0.3 + (target - v) * 0.5, 0, 1))


@pytest.mark.parametrize("steer", [0.1, 0.25])
def test_turn_radius_matches_kinematics(world, steer):
    world.place_car(*START, speed=5.0)
    pts = []
    for i in range(250):
        world.step(Controls(steer, hold_speed(world, world.forward_speed, 5.0)))
        if i > 60:
            pts.append(world.position[:2])
    pts = np.array(pts)
    a = np.c_[2 * pts, np.ones(len(pts))]
    c = np.linalg.lstsq(a, (pts**2).sum(1), rcond=None)[0]
    radius = math.sqrt(c[2] + c[0] ** 2 + c[1] ** 2)
    kinematic = WHEELBASE / math.tan(steer * MAX_STEER)
    assert abs(world.forward_speed - 5.0) < 1.0
    assert radius == pytest.approx(kinematic, rel=0.10)


def test_full_throttle_reaches_10_mps_within_10_s(world):
    world.place_car(*START)
    for step in range(100):
        world.step(Controls(0.0, 1.0))
        if world.forward_speed >= 10.0:
            break
    assert world.forward_speed >= 10.0, world.forward_speed
    assert (step + 1) * 0.1 < 10.0


def test_full_brake_from_10_mps_stops_within_20_m(world):
    world.place_car(*START, speed=10.0)
    start = world.position[:2].copy()
    for _ in range(100):
        world.step(Controls(0.0, 0.0, 1.0))
    assert abs(world.forward_speed) < 0.05
    assert np.linalg.norm(world.position[:2] - start) < 20.0


def test_parked_car_stays_put(world):
    world.place_car(*START)
    for _ in range(30):  # let it settle on its contacts
        world.step(Controls())
    start = world.position[:2].copy()
    for _ in range(100):  # 10 s
        world.step(Controls())
    assert np.linalg.norm(world.position[:2] - start) < 0.01


def test_ten_minutes_of_random_driving_stay_stable(world):
    rng = np.random.default_rng(0)
    world.place_car(*START)
    for step in range(6000):  # 10 min at 10 Hz
        if step % 20 == 0:
            action = Controls(float(rng.uniform(-1, 1)), float(rng.uniform(0, 1)), float(rng.uniform(0, 0.3)))
        if np.any(np.abs(world.position[:2] - START[:2]) > 100):
            world.place_car(*START)  # stay on the open ground, out of the town
        world.step(action)
        assert not world.is_unstable(), step
        assert np.linalg.norm(world.velocity) < 60.0


def test_controls_validate_and_clip():
    c = Controls.from_array([2.0, -1.0, 5.0])
    assert (c.steer, c.throttle, c.brake) == (1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="non-finite"):
        Controls.from_array([np.nan, 0.5])
    with pytest.raises(ValueError, match="steer, throttle"):
        Controls.from_array([0.1, 0.2, 0.3, 0.4])


def test_ackermann_inner_wheel_turns_more():
    left, right = ackermann_angles(0.5)
    assert left > 0.5 * MAX_STEER > right > 0
    assert ackermann_angles(-0.5) == pytest.approx((-right, -left))
