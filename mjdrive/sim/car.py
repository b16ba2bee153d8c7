"""The vehicle: its MJCF fragment (assets/car.xml) and controls -> actuators."""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from importlib import resources

import numpy as np
from mjdrive.utils.errors import UsageError

WHEELBASE = 2.70
TRACK = 1.60
WHEEL_RADIUS = 0.35
MAX_STEER = 0.61  # rad, about 35 degrees
LENGTH = 4.50
WIDTH = 1.76
# Above this speed the motor delivers constant power: torque falls as 1/speed, which keeps the
# top speed finite without an aerodynamic model.
BASE_SPEED = 12.0

WHEELS = ("front_left", "front_right", "rear_left", "rear_right")


def car_xml() -> ET.Element:
    """The car's MJCF document as an element tree (a fresh copy each call)."""
    text = resources.files("mjdrive.assets").joinpath("car.xml").read_text()
    return ET.fromstring(text)


@dataclasses.dataclass(frozen=True)
class Controls:
    """Driver controls. steer in [-1, 1] (positive turns left), throttle and brake in [0, 1]."""

    steer: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0

    @classmethod
    def from_array(cls, action, allow_brake: bool = True) -> "Controls":
        """Validate an action [steer, throttle(, brake)]: non-finite values raise, out-of-range
        values are clipped to the documented ranges."""
        a = np.asarray(action, dtype=np.float64).ravel()
        expected = (2, 3) if allow_brake else (2,)
        if a.shape[0] not in expected:
            raise UsageError(
                f"action must have {' or '.join(map(str, expected))} values "
                f"[steer, throttle{', brake' if allow_brake else ''}], got shape {np.shape(action)}"
            )
        if not np.all(np.isfinite(a)):
            raise UsageError(f"action contains non-finite values: {a.tolist()}; "
                             "the policy produced NaN or inf")
        brake = float(np.clip(a[2], 0, 1)) if a.shape[0] == 3 else 0.0
        return cls(float(np.clip(a[0], -1, 1)), float(np.clip(a[1], 0, 1)), brake)


def ackermann_angles(steer: float) -> tuple[float, float]:
    """Left and right wheel angles for a steering command, so both wheels turn about one
    centre on the rear axle's line (the bicycle-model angle is steer * MAX_STEER)."""
    delta = steer * MAX_STEER
    if abs(delta) < 1e-6:
        return 0.0, 0.0
    radius = WHEELBASE / math.tan(abs(delta))
    inner = math.atan(WHEELBASE / (radius - TRACK / 2))
    outer = math.atan(WHEELBASE / (radius + TRACK / 2))
    if delta > 0:  # turning left: the left wheel is the inner one
        return min(inner, MAX_STEER), outer
    return -outer, -min(inner, MAX_STEER)


class CarActuators:
    """Named access to the car's actuators in a compiled model."""

    def __init__(self, model):
        import mujoco

        def aid(name):
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)

        self.steer = np.array([aid("steer_front_left"), aid("steer_front_right")])
        self.drive = np.array([aid("drive_rear_left"), aid("drive_rear_right")])
        self.brake = np.array([aid(f"brake_{w}") for w in WHEELS])
        if min(self.steer.min(), self.drive.min(), self.brake.min()) < 0:
            raise UsageError("the model lacks the mjdrive car actuators")

    def apply(self, data, controls: Controls, forward_speed: float):
        data.ctrl[self.steer] = ackermann_angles(controls.steer)
        power_limit = min(1.0, BASE_SPEED / max(abs(forward_speed), 1e-6))
        data.ctrl[self.drive] = controls.throttle * power_limit
        data.ctrl[self.brake] = controls.brake
