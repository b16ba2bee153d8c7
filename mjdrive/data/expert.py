"""The privileged expert: PID control along the dense trajectory, as in the paper.

Steering is a PID on a Stanley-type error: the heading error to the route a short look-ahead
ahead of the front axle plus atan(k * cross-track error / speed), which tracks the lane centre
through 90-degree junction turns without cutting them; throttle is a PID on speed towards `cruise_speed`, slowing to
`turn_speed` near and in junction turns, capped at 0.75. Optional Gaussian steering noise
(`steer_noise`, seeded) varies the demonstrations.

With traffic the target speed is also capped by a safe speed behind the nearest obstacle on the
route ahead: another vehicle (privileged: the traffic's poses and speeds) or the stop line of a
red light, or of an amber one it can still stop for (v^2 / 2b short of the line). The safe speed
v_lead + sqrt(2 b (gap - s0 - T v_lead)) keeps an IDM-like distance (s0 + T v at equilibrium)
and stops `stop_margin` short of a stop line; above the target by 0.5 m/s it brakes (traffic
tasks have the brake action).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mjdrive.sim.car import LENGTH as EGO_LENGTH
from mjdrive.sim.car import MAX_STEER, WHEELBASE
from mjdrive.rules.route import JUNCTION_OPTIONS, RoadOption
from mjdrive.sim.town.geometry import wrap_angle
from mjdrive.sim.traffic import VEHICLE_LENGTH, VEHICLE_WIDTH, holds_at_light


def route_half_width(task) -> float:
    """Lateral distance from the route within which another vehicle blocks it."""
    return task.network.spec.lane_width / 2 + VEHICLE_WIDTH / 2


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
    follow_gap: float = 3.0
    """s0: bumper gap kept to a stopped vehicle ahead, metres."""
    follow_headway: float = 1.0
    """T: extra gap per m/s of the vehicle ahead, seconds."""
    follow_deceleration: float = 2.0
    """b: the deceleration the safe speed is planned with, m/s^2."""
    amber_deceleration: float = 4.0
    """On amber the expert stops if it can with this deceleration (m/s^2), else drives on."""
    stop_margin: float = 1.5
    """How far before a red light's stop line the front bumper stops, metres."""
    look_ahead_distance: float = 40.0
    """How far along the route vehicles and lights are considered, metres."""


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

    def _stop_lines(self, route) -> list[tuple[float, str]]:
        """(route arc length of the line, incoming road lane) of each junction entry on the route."""
        if getattr(self, "_stops_route", None) is not route:
            net = self.env.task.network
            lines, s = [], 0.0  # the route's path runs along its lanes from the first one's start
            for a, b in zip(route.lane_ids, route.lane_ids[1:]):
                s += net.lanes[a].length
                if net.lanes[a].kind == "road" and net.lanes[b].kind == "junction":
                    lines.append((s, a))
            self._stops_route, self._stops = route, lines
        return self._stops

    def _safe_speed(self, task, speed: float) -> float:
        """The highest speed that keeps a safe distance to what is ahead on the route."""
        c, traffic, route = self.config, task.traffic, task.route
        s_ego = task.tracker.s
        front = s_ego + EGO_LENGTH / 2
        obstacles = []  # (bumper gap, speed along the route)
        pos = task.world.position[:2]
        segments = route.path.segment_window(s_ego - 5.0, s_ego + c.look_ahead_distance)
        for x, y, v, h in traffic.obstacles():
            if math.hypot(x - pos[0], y - pos[1]) > c.look_ahead_distance + 5.0:
                continue
            s, r, i = route.path.local_coordinates((x, y), segments)
            if abs(r) < route_half_width(task) and s > s_ego:
                along = v * math.cos(float(wrap_angle(h - route.path.headings[i])))
                obstacles.append((s - s_ego - (EGO_LENGTH + VEHICLE_LENGTH) / 2, max(along, 0.0)))
        for s_line, lane in self._stop_lines(route):
            if s_line < front - 0.5 or s_line > front + c.look_ahead_distance:
                continue
            distance = s_line - front
            if holds_at_light(traffic.signal(lane), speed, distance - 0.5, c.amber_deceleration):
                obstacles.append((distance - c.stop_margin + c.follow_gap, 0.0))
            break  # only the next junction's light
        safe = math.inf
        for gap, lead in obstacles:
            room = max(0.0, gap - c.follow_gap - c.follow_headway * lead)
            safe = min(safe, lead + math.sqrt(2 * c.follow_deceleration * room))
        return safe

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
        target = self._target_speed(task)
        if getattr(task, "traffic", None) is not None:
            target = min(target, self._safe_speed(task, speed))
        v_err = target - speed
        self._i_speed = float(np.clip(self._i_speed + v_err * c.dt, -2.0, 2.0))
        throttle = float(np.clip(kp * v_err + ki * self._i_speed, 0.0, c.max_throttle))
        action = [float(np.clip(steer, -1, 1)), throttle]
        if task.brake:
            # brake when well above the target, and hold the car when the target is a stop
            stopping = target < 0.5 and speed > 0.05
            action.append(float(np.clip(max(-0.3 * v_err, 0.2 if stopping else 0.0), 0.0, 1.0))
                          if v_err < -0.5 or stopping else 0.0)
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
