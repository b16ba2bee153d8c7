"""docs/warp/cameras.png: the three 96x54 cameras after 20 steps, the rasteriser's (top) and warp's (bottom).

    python docs/warp/cameras.py [--out docs/warp/cameras.png]
"""

import argparse

import mjdrive  # noqa: F401  (GL backend first)
import numpy as np
from PIL import Image

import mjdrive.tasks
from mjdrive.sim.batched import BatchedCameras, BatchedWorlds


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/warp/cameras.png")
    args = ap.parse_args()
    env = mjdrive.tasks.load("short_route", seed=0, camera_size=(96, 54))
    ts = env.reset()
    w = env.task.world
    worlds = BatchedWorlds(env.physics.model.ptr, 1, device="cpu")
    worlds.place([[*w.position[:2], w.heading, w.forward_speed]])
    for _ in range(20):
        ts = env.step(np.array([0.05, 0.5]))
        worlds.step([[0.05, 0.5]])
    ours, theirs = ts.observation["cameras"], BatchedCameras(worlds, env.task.render_model, 96, 54).render()[0]
    diff = np.abs(ours.astype(int) - theirs.astype(int))
    print(f"mean difference {diff.mean():.1f} / 255, {100 * (diff.max(-1) > 60).mean():.1f}% of pixels off by > 60")
    rows = [np.concatenate(list(frames), axis=1) for frames in (ours, theirs)]
    picture = Image.fromarray(np.concatenate(rows, axis=0))
    picture.resize((picture.width * 3, picture.height * 3), Image.NEAREST).save(args.out, optimize=True)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
