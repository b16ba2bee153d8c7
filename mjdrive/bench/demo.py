"""`mjdrive demo`: the whole experiment on the short route, in minutes on a laptop CPU.

1. record 10 expert demonstrations (fast preset: 96x54 cameras, steering noise 0.2 executed,
   clean actions as labels);
2. train BC on them (40 epochs, Adam 3e-4, 70/30 split by episode, best validation checkpoint);
3. evaluate the expert and BC leaderboard-style from the route start (both deterministic: once each);
4. write results.json, results.md (the table), demo.rrd (rerun) and trajectories.png.

Each stage reuses what an interrupted earlier run finished: a complete dataset is kept and BC
resumes from its last checkpoint.
"""

from __future__ import annotations

import time
from pathlib import Path

from mjdrive.utils import atomic


def run_demo(out="out/demo", episodes: int = 10, eval_episodes: int = 10, epochs: int | None = None,
             seed: int = 0) -> dict:
    from mjdrive.agents.bc import PRESETS, BCConfig, train_bc
    from mjdrive.agents.checkpoint import CheckpointAgent
    from mjdrive.data.dataset import DatasetError, DemoDataset, record
    from mjdrive.bench.evaluate import ExpertAgent, evaluate, format_table
    from mjdrive.bench.leaderboard import leaderboard
    from mjdrive.tasks import road_network
    from mjdrive.viz.rrd import RerunLogger
    from mjdrive.viz.figures import error_map_png

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    preset = PRESETS["fast"]
    t0 = time.perf_counter()
    timings = {}

    print(f"[1/4] expert demonstrations on short_route ({episodes} episodes, "
          f"{preset['camera_size'][0]}x{preset['camera_size'][1]} cameras)", flush=True)
    data = out / "data" / "short_route_fast.h5"
    try:
        ds = DemoDataset(data)
        print(f"      reusing {data} ({ds.n_samples} samples)")
        ds.close()
    except (FileNotFoundError, DatasetError):
        summary = record("short_route", episodes, data, seed=seed, camera_size=preset["camera_size"],
                         steer_noise=preset["record_noise"])
        print(f"      {summary['samples']} samples, {summary['size_mb']} MB, {summary['infractions']} infractions")
    timings["record_s"] = time.perf_counter() - t0

    print("[2/4] behaviour cloning", flush=True)
    t = time.perf_counter()
    config = BCConfig(dataset=str(data), out=str(out / "bc"), epochs=epochs or preset["epochs"], seed=seed)
    bc = train_bc(config)
    print(f"      best validation loss {bc['best_val_loss']:.3f}, {bc['samples_per_s']:.0f} samples/s")
    timings["train_s"] = time.perf_counter() - t

    print(f"[3/4] leaderboard evaluation from the route start ({eval_episodes} episodes each; a deterministic "
          "agent drives the fixed route once, the drive they would repeat)", flush=True)
    t = time.perf_counter()
    logger = RerunLogger(rrd=str(out / "demo.rrd"))
    runs = []
    for agent in (ExpertAgent(), CheckpointAgent(bc["best"])):
        agent.name = "expert" if isinstance(agent, ExpertAgent) else "bc"
        logger.episode_prefix = agent.name
        r = evaluate(agent, ["short_route"], episodes=eval_episodes, seed=seed, logger=logger, out=out / agent.name)
        runs.append(r)
    logger.log_error_map()
    logger.close()
    timings["evaluate_s"] = time.perf_counter() - t

    print("[4/4] results", flush=True)
    combined = {"schema": "mjdrive-results-set/1", "results": runs, "timings_s": timings}
    atomic.write_json(out / "results.json", combined)
    table = leaderboard([out / "expert", out / "bc"])
    atomic.write_text(out / "results.md", table + "\n")
    episodes_all = [dict(e, agent=r["agent"]) for r in runs for e in r["episodes"]]
    error_map_png(road_network("town01"), episodes_all, out / "trajectories.png",
                  title="expert and BC trajectories", task="short_route")
    for r in runs:
        print(format_table(r))
    print()
    print(table)
    total = time.perf_counter() - t0
    print(f"\ndone in {total / 60:.1f} min")
    for name in ("results.json", "results.md", "demo.rrd", "trajectories.png"):
        print(f"wrote {out / name}")
    print(f"wrote {data}\nwrote {bc['best']} (loss curve {bc['curve']})")
    return combined
