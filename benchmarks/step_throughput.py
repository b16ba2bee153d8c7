"""Env step throughput against the raw floor, all on the same compiled model, in one run.

(a) raw floor   = SUBSTEPS x mj_step + 3 x render of the three cameras (no task logic)
(b) world step  = mjdrive.tasks short_route env.step at 10 Hz with the three cameras
(c) state only  = the same task with cameras=False

Usage: python benchmarks/step_throughput.py [--steps 300] [--width 256 --height 144]
Prints steps/s of each and the ratio (b)/(a) of time per step (target <= 1.3).
"""

from __future__ import annotations

import argparse
import json
import time

import mjdrive  # noqa: F401  (GL backend first)
import mujoco
import numpy as np

import mjdrive.tasks
from mjdrive.data.expert import Expert
from mjdrive.sim.world import SUBSTEPS


def timed(fn, steps: int, repeats: int = 7) -> float:
    """Best seconds per call over `repeats` runs of `steps` calls (least disturbed by noise)."""
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(steps):
            fn()
        best = min(best, (time.perf_counter() - t) / steps)
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--height", type=int, default=144)
    args = ap.parse_args()

    # The expert's actions are recorded once and replayed, so the timings are the env's alone.
    probe = mjdrive.tasks.load("long_route", seed=0, cameras=False)
    expert = Expert(probe)
    probe.reset()
    actions = []
    ts = probe.reset()
    while not ts.last() and len(actions) < 2000:
        actions.append(expert.act())
        ts = probe.step(actions[-1])

    def replay(env):
        state = {"i": 0}
        env.reset()

        def step():
            if env.step(actions[state["i"] % len(actions)]).last() or state["i"] % len(actions) == len(actions) - 1:
                env.reset()
            state["i"] += 1
        return step

    env = mjdrive.tasks.load("long_route", seed=0, camera_size=(args.width, args.height))
    full = replay(env)
    task = env.task
    m, d = task.world.model, task.world.data

    def raw():
        mujoco.mj_step(m, d, nstep=SUBSTEPS)
        task.rig.render(d)

    for _ in range(20):
        full()
    t_full = timed(full, args.steps)
    t_raw = timed(raw, args.steps)
    state_step = replay(mjdrive.tasks.load("long_route", seed=0, cameras=False))
    t_state = timed(state_step, args.steps * 5)
    result = {
        "camera_size": f"{args.width}x{args.height}",
        "raw_floor_steps_per_s": round(1 / t_raw, 1),
        "env_step_cameras_steps_per_s": round(1 / t_full, 1),
        "env_step_state_only_steps_per_s": round(1 / t_state, 1),
        "ratio_env_over_floor": round(t_full / t_raw, 3),
        "mujoco": mujoco.__version__,
    }
    for k, v in result.items():
        print(f"{k:34s} {v}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
