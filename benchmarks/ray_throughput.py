"""Training throughput with local actors against Ray actors, and the cost of Ray's transport.

    python benchmarks/ray_throughput.py --preset fast --actors 1 2 4 10 --steps-per-actor 30 --updates 2

For each actor count, the same short PPO run (same seed, same settings) with --backend local and
--backend ray, one after the other in this process, on one local Ray started here with this
machine's cores (actors reserve cores / N CPUs each, as the local backend runs N processes on
them). From each run's log.jsonl (the updates after the first, which also starts the actors):
interactions/s of the whole loop, and the seconds of an update spent waiting on the actors
(env_s). The Ray transport's cost per update is measured two ways:

  - transport: a no-op round trip to every actor at once (one Ray call each, what a lock step
    costs beyond the step itself), times the steps per update, as a share of the Ray update's time;
  - env_s difference: the Ray run's env_s minus the local run's, as a share of its update time
    (includes the machine's noise: on a loaded machine read it with care).

Results go to stdout as a table and, with --out, to a strict JSON file (written atomically).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def run(backend: str, actors: int, args, out: Path) -> dict:
    from mjdrive.agents.learner import train
    from mjdrive.agents.ppo import PPOConfig

    cores = os.cpu_count() or 1
    ray_kw = dict(actor_cpus=min(1.0, math.floor(cores / actors * 1e4) / 1e4)) if backend == "ray" else {}
    steps = args.steps_per_actor * actors
    config = PPOConfig(out=str(out), preset=args.preset, actors=actors, timesteps_per_update=steps,
                       minibatch_size=min(steps, 300), interactions=steps * args.updates, eval_every=0,
                       seed=0, backend=backend, **ray_kw)
    t0 = time.perf_counter()
    train(config, progress=False)
    wall = time.perf_counter() - t0
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    timed = log[1:] or log  # the first update also pays for the actors' start
    update_s = [steps / e["interactions_per_s"] for e in timed]
    return {"backend": backend, "actors": actors, "steps_per_update": steps, "wall_s": wall,
            "interactions_per_s": float(np.mean([e["interactions_per_s"] for e in timed])),
            "update_time_s": float(np.mean(update_s)), "env_s": float(np.mean([e["env_s"] for e in timed])),
            "ppo_update_s": float(np.mean([e["update_s"] for e in timed]))}


def ray_round_trip(actors: int, cores: int, repeats: int) -> float:
    """Seconds of one lock-step round trip through Ray with no work on the actors."""
    import ray

    from mjdrive.actors.local import ActorSpec
    from mjdrive.actors.ray import RayActors

    specs = [ActorSpec("short_route", k, dict(cameras=False, mode="training")) for k in range(actors)]
    with RayActors(specs, num_cpus=min(1.0, math.floor(cores / actors * 1e4) / 1e4)) as group:
        for _ in range(10):  # warm the connections
            ray.get([w.ready.remote() for w in group.workers])
        t0 = time.perf_counter()
        for _ in range(repeats):
            ray.get([w.ready.remote() for w in group.workers])
        return (time.perf_counter() - t0) / repeats


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="fast", choices=("fast", "paper", "state"))
    p.add_argument("--actors", type=int, nargs="+", default=[1, 2, 4, 10])
    p.add_argument("--steps-per-actor", type=int, default=30, help="steps each actor collects per update")
    p.add_argument("--updates", type=int, default=2, help="updates per run (the first is not timed)")
    p.add_argument("--repeats", type=int, default=200, help="no-op round trips timed per actor count")
    p.add_argument("--out", default="", help="write the results to this JSON file too")
    args = p.parse_args(argv)
    if min(args.actors) < 1 or args.steps_per_actor < 1 or args.updates < 1:
        p.error("--actors, --steps-per-actor and --updates must be at least 1")

    import ray

    cores = os.cpu_count() or 1
    os.environ.setdefault("RAY_agent_register_timeout_ms", "120000")
    ray.init(num_cpus=cores, include_dashboard=False, log_to_driver=False)
    rows = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for n in args.actors:
                local = run("local", n, args, Path(tmp) / f"local{n}")
                remote = run("ray", n, args, Path(tmp) / f"ray{n}")
                trip = ray_round_trip(n, cores, args.repeats)
                transport = trip * args.steps_per_actor
                rows.append({"actors": n, "local": local, "ray": remote, "round_trip_ms": trip * 1e3,
                             "transport_s_per_update": transport,
                             "transport_share": transport / remote["update_time_s"],
                             "env_s_difference_share": (remote["env_s"] - local["env_s"]) / remote["update_time_s"]})
                r = rows[-1]
                print(f"{n:>3} actors: local {local['interactions_per_s']:7.1f} it/s, ray {remote['interactions_per_s']:7.1f} "
                      f"it/s; Ray round trip {r['round_trip_ms']:.2f} ms -> {100 * r['transport_share']:.1f}% of an "
                      f"update ({remote['update_time_s']:.2f} s); env_s difference "
                      f"{100 * r['env_s_difference_share']:+.1f}%", flush=True)
    finally:
        ray.shutdown()
    result = {"preset": args.preset, "steps_per_actor": args.steps_per_actor, "updates": args.updates,
              "cores": cores, "load_average": list(os.getloadavg()), "python": sys.version.split()[0],
              "ray": ray.__version__, "rows": rows}
    if args.out:
        from mjdrive.utils import atomic

        atomic.write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
