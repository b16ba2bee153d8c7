"""The privileged expert: PID control along the dense trajectory, as in the paper.

Steering is a PID on a Stanley-type error: the heading error to the route a short look-ahead
ahead of the front axle plus atan(k * cross-track error / speed), which tracks the lane centre
through 90-degree junction turns without cutting them; throttle is a PID on speed towards `cruise_speed`, slowing to
`turn_speed` near and in junction turns, capped at 0.75. Optional Gaussian steering noise
(`steer_noise`, seeded) varies the demonstrations.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mjdrive.car import MAX_STEER, WHEELBASE
from mjdrive.route import JUNCTION_OPTIONS, RoadOption
from mjdrive.town.geometry import wrap_angle


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    steer_pid: tuple[float, float, float] = (1.0, 0.1, 0.0)
    """Steering PID gains on the Stanley error (radians of wheel angle; the authors' code used
    (1.25, 0.75, 0.3) on CARLA's look-ahead angle)."""
    cross_track_gain: float = 3.0
    """Stanley gain k on the cross-track error of the front axle."""
    speed_pid: tuple[float, float, float] = (0.5, 0.05, 0.0)
    """Throttle PID gains on the speed error (m/s)."""
    cruise_speed: float = 5.0
    """Target speed on straight road, m/s."""
    turn_speed: float = 3.5
    """Target speed approaching and inside junction turns, m/s."""
    slow_down_distance: float = 15.0
    """Distance before a turn where the expert slows to `turn_speed`, metres."""
    lookahead: tuple[float, float] = (0.5, 0.2)
    """Look-ahead of the heading reference beyond the front axle = a + b * speed, metres."""
    max_throttle: float = 0.75
    """Throttle cap (authors' code: 0.75)."""
    steer_noise: float = 0.0
    """Std of Gaussian noise added to the steering command (authors' code: 0.01)."""
    dt: float = 0.1
    """Control period, seconds."""


class Expert:
    """Drives a RouteTask's route using privileged state (car pose and the route)."""

    def __init__(self, env, config: ExpertConfig = ExpertConfig(), seed: int | None = None):
        self.env = env
        self.config = config
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self):
        self._i_steer = self._prev_err = 0.0
        self._i_speed = 0.0

    def _target_speed(self, task) -> float:
        route, c = task.route, self.config
        ahead = route.dense_s < task.tracker.s + c.slow_down_distance
        ahead &= route.dense_s >= task.tracker.s - 2.0
        turning = np.isin(route.commands[ahead], [RoadOption.LEFT, RoadOption.RIGHT])
        return c.turn_speed if turning.any() else c.cruise_speed

    def act(self, observation=None) -> np.ndarray:
        task, c = self.env.task, self.config
        world = task.world
        speed = world.forward_speed
        heading = world.heading
        front = world.position[:2] + WHEELBASE / 2 * np.array([math.cos(heading), math.sin(heading)])
        s, r = task.tracker.project(front)
        look = c.lookahead[0] + c.lookahead[1] * max(speed, 0.0)
        path_heading = task.route.path.heading_at(s + look)
        err = float(wrap_angle(path_heading - heading)) + math.atan2(-c.cross_track_gain * r, max(speed, 0.0) + 1.0)
        kp, ki, kd = c.steer_pid
        self._i_steer = float(np.clip(self._i_steer + err * c.dt, -0.5, 0.5))
        steer = (kp * err + ki * self._i_steer + kd * (err - self._prev_err) / c.dt) / MAX_STEER
        self._prev_err = err
        clean_steer = steer
        if c.steer_noise:
            steer += c.steer_noise * self.rng.standard_normal()
        kp, ki, kd = c.speed_pid
        v_err = self._target_speed(task) - speed
        self._i_speed = float(np.clip(self._i_speed + v_err * c.dt, -2.0, 2.0))
        throttle = float(np.clip(kp * v_err + ki * self._i_speed, 0.0, c.max_throttle))
        action = [float(np.clip(steer, -1, 1)), throttle]
        if task.brake:
            action.append(float(np.clip(-0.3 * v_err, 0.0, 1.0)) if v_err < -0.5 else 0.0)
        # the action without noise: the label to imitate when the noisy one is executed (DART)
        self.clean_action = np.array([float(np.clip(clean_steer, -1, 1))] + action[1:])
        return np.array(action)


def run_expert_episode(env, expert: Expert):
    """Drive one episode; returns the list of TimeSteps."""
    steps = [env.reset()]
    expert.reset()
    while not steps[-1].last():
        steps.append(env.step(expert.act(steps[-1].observation)))
    return steps


__all__ = ["Expert", "ExpertConfig", "run_expert_episode", "JUNCTION_OPTIONS"]
