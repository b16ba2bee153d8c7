"""How a checkpoint's stochastic policy spends its training episodes: where they start and end, how they end,
and how much of them it stands still.

    python docs/reproduction/training_episodes.py RUN/last.pt [--episodes 6] [--seed 3] [--back-off 20] [--stall-time 0] [--route-start-share 0]

Drives the short route in training mode (restarts 20 m before the last mistake, as `mjdrive train` does),
with the policy sampling its actions as in a rollout, and prints one line per episode: status, start point,
points crossed, steps, mean speed and the share of steps below 0.5 m/s. A policy that stops where it would
otherwise fail collects the critic's reward (always positive) until the route's timeout truncates it.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

import mjdrive.tasks
from mjdrive.actors.local import episode_summary
from mjdrive.agents.checkpoint import CheckpointAgent
from mjdrive.rules.infractions import InfractionConfig
from mjdrive.sim.sensors import CameraConfig


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--back-off", type=float, default=20.0, help="the run's --restart-back-off (m)")
    ap.add_argument("--stall-time", type=float, default=0.0, help="the run's --stall-time (s; 0: the task's rule)")
    ap.add_argument("--stall-speed", type=float, default=0.5, help="the run's --stall-speed (m/s)")
    ap.add_argument("--route-start-share", type=float, default=0.0, help="the run's --route-start-share")
    args = ap.parse_args()
    agent = CheckpointAgent(args.checkpoint)
    agent.stochastic, agent.generator = True, torch.Generator().manual_seed(args.seed)
    cameras = CameraConfig(*agent.camera_size) if agent.camera_size else False
    stall = (dict(infraction_config=InfractionConfig(blocked_speed=args.stall_speed, blocked_time=args.stall_time))
             if args.stall_time else {})
    env = mjdrive.tasks.load("short_route", cameras=cameras, mode="training", restart_back_off=args.back_off,
                             route_start_share=args.route_start_share, seed=args.seed, **stall)
    ts, speeds, done = env.reset(), [], 0
    agent.reset()
    while done < args.episodes:
        ts = env.step(agent.act(ts.observation))
        speeds.append(float(ts.observation["speed"][0]))
        if ts.last():
            e, v = episode_summary(env), np.array(speeds)
            print(f"{e['status']}: start {e['start_index']}, points {e['paper_score']}, steps {e['steps']}, "
                  f"speed {v.mean():.2f} m/s, below 0.5 m/s {(v < 0.5).mean():.2f}", flush=True)
            speeds, done, ts = [], done + 1, env.reset()
            agent.reset()


if __name__ == "__main__":
    main()
