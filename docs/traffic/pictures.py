"""The pictures of docs/traffic.md: the expert in traffic under each lighting, and a chase view,
at the moment of the first six seeds' short-route runs with the most vehicles close ahead.

    python docs/traffic/pictures.py        # writes docs/traffic/lightings.png and chase.png
"""

from __future__ import annotations

from pathlib import Path

import mjdrive  # noqa: F401  (GL backend first)
import numpy as np
from PIL import Image, ImageDraw

import mjdrive.tasks
from mjdrive.data.expert import Expert

OUT = Path(__file__).parent
LOOKS = ("default", "noon", "dusk", "overcast", "random")


def drive(env, steps: int):
    expert = Expert(env, seed=0)
    ts = env.reset()
    for _ in range(steps):
        ts = env.step(expert.act(ts.observation))
    return ts


def busiest_step(seed: int, steps: int = 300) -> tuple[int, int]:
    """(step, count) where most vehicles are within 35 m ahead of the expert's car."""
    env = mjdrive.tasks.load("short_route_traffic", seed=seed, cameras=False)
    expert = Expert(env, seed=0)
    ts, best = env.reset(), (0, -1)
    for k in range(1, steps):
        ts = env.step(expert.act(ts.observation))
        if ts.last():
            break
        w = env.task.world
        rel = env.task.traffic.obstacles()[:, :2] - w.position[:2]
        ahead = rel @ np.array([np.cos(w.heading), np.sin(w.heading)])
        count = int(((ahead > 3) & (np.hypot(*rel.T) < 35)).sum())
        best = max(best, (count, -k))
    return -best[1], best[0]


def main():
    seed, (step, count) = max(((s, busiest_step(s)) for s in range(6)), key=lambda x: x[1][1])
    rows = []
    for look in LOOKS:
        env = mjdrive.tasks.load("short_route_traffic", seed=seed, camera_size=(256, 144), lighting=look)
        ts = drive(env, step)
        row = Image.fromarray(np.concatenate(list(ts.observation["cameras"]), axis=1))
        ImageDraw.Draw(row).text((6, 4), look, fill=(255, 255, 0))
        rows.append(np.asarray(row))
    Image.fromarray(np.concatenate(rows, axis=0)).save(OUT / "lightings.png", optimize=True)
    env = mjdrive.tasks.load("short_route_traffic", seed=seed, camera_size=(256, 144))
    drive(env, step)
    Image.fromarray(env.physics.render(360, 640, camera_id="chase")).save(OUT / "chase.png", optimize=True)
    print(f"short_route_traffic seed {seed}, step {step}: {count} vehicles within 35 m ahead")
    for name in ("lightings.png", "chase.png"):
        print(f"wrote {OUT / name}")


if __name__ == "__main__":
    main()
