"""Env steps per second of the batched worlds on MuJoCo Warp against N, beside the process actors, in one run.

(a) process actors  mjdrive's local actors (mjdrive/actors/local.py): one process per world, MuJoCo on a
                    CPU core, the full task (route progress, infractions), the rasteriser for cameras
(b) warp physics    BatchedWorlds.step over N worlds: the car's actuation and SUBSTEPS physics steps each
(c) warp + cameras  (b), then BatchedCameras.render of the three cameras of every world
(d) warp task       BatchedRouteEnv.step, state only: (b) and the task's rules over worlds (progress,
                    infractions, observation), ended episodes started again
(e) learner loop    with --train-nworld: `mjdrive train ppo --preset state` itself for two updates of
                    --train-steps steps per world (evaluation off), interactions/s of the second, on
                    --backend warp with N worlds and on --backend local with one actor per core

An env step is one control period (0.1 s) of one world; every figure is env steps per second over
all worlds, and each is also given as a ratio to (a) with as many actors as this machine has cores.
Kernels are compiled (or loaded from ~/.cache/warp) before timing. On a GPU (--device cuda) the
physics of a control period runs as one captured CUDA graph.

Usage: python benchmarks/warp_throughput.py [--nworld 1 4 16 64 256 1024] [--camera-nworld 1 4 16]
           [--width 96 --height 54] [--device cpu] [--steps 5] [--train-nworld 64 256] [--train-steps 16]
           [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import mjdrive  # noqa: F401  (GL backend first)
import numpy as np

import mjdrive.tasks
from mjdrive.actors.local import Actors, ActorSpec
from mjdrive.sim.batched import BatchedCameras, BatchedWorlds
from mjdrive.tasks.batched import BatchedRouteEnv


def rate(fn, steps: int, nworld: int) -> float:
    """Env steps per second of `steps` calls of fn over `nworld` worlds (after one untimed call)."""
    fn()
    t = time.perf_counter()
    for _ in range(steps):
        fn()
    return steps * nworld / (time.perf_counter() - t)


def actions_for(rng, n: int) -> np.ndarray:
    """Half throttle and a little steer, different per world (the worlds drift apart as real ones)."""
    return np.column_stack([rng.normal(0.0, 0.05, n), np.full(n, 0.5)])


def process_actors(n: int, steps: int, camera_size) -> float:
    kw = dict(cameras=camera_size is not None, camera_size=camera_size, mode="training")
    rng = np.random.default_rng(0)
    with Actors([ActorSpec("short_route", k, kw) for k in range(n)]) as actors:
        actors.reset()
        return rate(lambda: actors.step(actions_for(rng, n)), steps, n)


def learner_rate(backend: str, n: int, steps_per_world: int, device: str | None) -> float:
    """Interactions/s of the second of two updates of `mjdrive train ppo --preset state` (the learner on
    the GPU when the worlds are on one)."""
    import tempfile

    from mjdrive.agents.learner import train
    from mjdrive.agents.ppo import PPOConfig

    on_gpu = backend == "warp" and str(device or "").startswith("cuda")
    with tempfile.TemporaryDirectory() as out:
        config = PPOConfig(preset="state", actors=n, backend=backend, eval_every=0, out=out,
                           timesteps_per_update=n * steps_per_world, interactions=2 * n * steps_per_world,
                           minibatch_size=max(64, n * steps_per_world // 32), device="cuda" if on_gpu else "cpu",
                           warp_device=(device or "") if backend == "warp" else "")
        train(config, progress=False)
        with open(f"{out}/log.jsonl") as f:
            return [json.loads(line) for line in f][-1]["interactions_per_s"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nworld", type=int, nargs="+", default=[1, 4, 16, 64, 256, 1024])
    ap.add_argument("--camera-nworld", type=int, nargs="+", default=[1, 4, 16])
    ap.add_argument("--width", type=int, default=96)
    ap.add_argument("--height", type=int, default=54)
    ap.add_argument("--device", default=None, help="warp device: cpu, cuda (default: warp's, the first GPU if any)")
    ap.add_argument("--steps", type=int, default=5, help="timed control periods per figure")
    ap.add_argument("--train-nworld", type=int, nargs="*", default=[], help="(e): world counts of the learner loop")
    ap.add_argument("--train-steps", type=int, default=16, help="(e): steps per world in each update")
    ap.add_argument("--out", help="also write the results here as JSON")
    args = ap.parse_args()
    for name in ("nworld", "camera_nworld"):
        if min(getattr(args, name)) < 1:
            ap.error(f"--{name.replace('_', '-')} takes world counts >= 1")

    env = mjdrive.tasks.load("short_route", seed=0, cameras=False)
    env.reset()
    w = env.task.world
    start = np.array([*w.position[:2], w.heading, 0.0])
    model, render_model = env.physics.model.ptr, env.task.render_model
    cores = len(os.sched_getaffinity(0))
    size = (args.width, args.height)
    result = {"device": None, "cores": cores, "camera_size": f"{args.width}x{args.height}", "steps": args.steps,
              "process_actors": {"state": process_actors(cores, args.steps * 4, None),
                                 "cameras": process_actors(cores, args.steps, size)},
              "warp_physics": {}, "warp_cameras": {}, "warp_task": {}}
    rng = np.random.default_rng(0)
    for n in sorted(set(args.nworld) | set(args.camera_nworld)):
        worlds = BatchedWorlds(model, n, device=args.device)
        result["device"] = str(worlds.device)
        worlds.place(np.tile(start, (n, 1)))
        if n in args.nworld:
            result["warp_physics"][n] = rate(lambda: worlds.step(actions_for(rng, n)), args.steps, n)
        if n in args.camera_nworld:
            cameras = BatchedCameras(worlds, render_model, *size)

            def step_and_render():
                worlds.step(actions_for(rng, n))
                cameras.render()
            result["warp_cameras"][n] = rate(step_and_render, args.steps, n)
        if n in args.nworld:
            task = BatchedRouteEnv("short_route", n, device=args.device)
            task.reset()

            def task_step():
                ended = task.step(actions_for(rng, n))[4]
                if ended:
                    task.reset(worlds=list(ended))
            result["warp_task"][n] = rate(task_step, args.steps, n)
        print(f"nworld {n}: physics {result['warp_physics'].get(n, float('nan')):.1f}, task "
              f"{result['warp_task'].get(n, float('nan')):.1f}, with cameras "
              f"{result['warp_cameras'].get(n, float('nan')):.1f} env steps/s", flush=True)

    base = result["process_actors"]
    print(f"\n{cores} process actors: {base['state']:.1f} env steps/s state only, {base['cameras']:.1f} with three "
          f"{result['camera_size']} cameras")
    print(f"warp on {result['device']}:")
    print("| nworld | physics (env steps/s) | task, state only | / process actors, state | with cameras | "
          "/ process actors, cameras |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: |")
    for n in sorted(set(result["warp_physics"]) | set(result["warp_cameras"])):
        p, t, c = (result[k].get(n) for k in ("warp_physics", "warp_task", "warp_cameras"))
        cells = [f"{p:,.1f}" if p else "—", f"{t:,.1f}" if t else "—", f"{t / base['state']:.3f}" if t else "—",
                 f"{c:,.1f}" if c else "—", f"{c / base['cameras']:.3f}" if c else "—"]
        print(f"| {n} | " + " | ".join(cells) + " |")
    if args.train_nworld:
        result["learner_local"] = {cores: learner_rate("local", cores, args.train_steps, None)}
        result["learner_warp"] = {n: learner_rate("warp", n, args.train_steps, args.device) for n in args.train_nworld}
        print(f"\nthe learner loop (PPO, state only, {args.train_steps} steps per world an update): {cores} process "
              f"actors {result['learner_local'][cores]:.1f} interactions/s")
        for n, r in result["learner_warp"].items():
            print(f"  warp, {n} worlds: {r:.1f} interactions/s ({r / result['learner_local'][cores]:.2f}x)")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
