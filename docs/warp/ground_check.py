"""What the physics model's ground changes: the expert's drives and a fixed-control drive, recorded
with whatever ground this checkout builds, then compared between two checkouts.

    python docs/warp/ground_check.py --out before.json      # in a checkout with the old ground
    python docs/warp/ground_check.py --out after.json       # in this one
    python docs/warp/ground_check.py --compare before.json after.json

Recorded per drive: the car's (x, y, z) every control step, the episode's scores and infractions,
and for the fixed-control drive the wheels touching the ground per physics step.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

# (task, seed, steering noise): the clean expert on both routes, and as the datasets record it (0.2)
DRIVES = [("short_route", 0, 0.0), ("long_route", 0, 0.0), ("short_route", 0, 0.2), ("short_route", 1, 0.2),
          ("short_route", 2, 0.2)]


def expert_drive(task_name: str, seed: int, noise: float) -> dict:
    from mjdrive import tasks
    from mjdrive.data.expert import Expert, ExpertConfig, run_expert_episode
    from mjdrive.rules.scoring import score_episode

    env = tasks.load(task_name, seed=seed, cameras=False)
    steps = run_expert_episode(env, Expert(env, ExpertConfig(steer_noise=noise), seed=seed))
    record = env.task.record
    return {"positions": np.asarray(record.positions).round(6).tolist(), "steps": len(steps),
            "scores": score_episode(record), "infractions": [i.kind for i in record.infractions]}


def fixed_control_drive(n_steps: int = 100) -> dict:
    """Half throttle, a little steer, from the short route's start: wheel contacts per physics step."""
    from mjdrive import tasks

    env = tasks.load("short_route", seed=0, cameras=False)
    env.reset()
    physics = env.physics
    model = physics.model
    import mujoco

    wheels = {g for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_ELLIPSOID}
    ground = model.geom("ground").id
    positions, contacts = [], []
    for _ in range(n_steps):
        env.step(np.array([0.1, 0.5]))
        positions.append(physics.car_position().round(6).tolist())
        pairs = [(int(c.geom1), int(c.geom2)) for c in physics.data.contact[:physics.data.ncon]]
        contacts.append(len({g for pair in pairs if ground in pair for g in pair} & wheels))
    return {"positions": positions, "wheel_contacts": contacts}


def record(path: str) -> None:
    out = {f"{t} seed {s} noise {n}": expert_drive(t, s, n) for t, s, n in DRIVES}
    out["fixed control"] = fixed_control_drive()
    with open(path, "w") as f:
        json.dump(out, f)
    print(f"wrote {path}")


def compare(a_path: str, b_path: str) -> None:
    a, b = (json.load(open(p)) for p in (a_path, b_path))
    for name in a:
        pa, pb = np.asarray(a[name]["positions"]), np.asarray(b[name]["positions"])
        n = min(len(pa), len(pb))
        d = np.linalg.norm(pa[:n, :2] - pb[:n, :2], axis=1)
        line = (f"{name}: {len(pa)} vs {len(pb)} steps; position difference max {d.max():.4f} m, "
                f"mean {d.mean():.4f} m")
        if pa.shape[1] == 3:
            line += f"; mean height {pa[:n, 2].mean():.4f} vs {pb[:n, 2].mean():.4f} m"
        if "scores" in a[name]:
            sa, sb = a[name]["scores"], b[name]["scores"]
            line += "; " + ", ".join(f"{k} {sa[k]:.3f} -> {sb[k]:.3f}" for k in
                                     ("paper_score", "route_completion", "driving_score", "duration"))
            line += f"; infractions {a[name]['infractions']} -> {b[name]['infractions']}"
        else:
            ca, cb = np.asarray(a[name]["wheel_contacts"]), np.asarray(b[name]["wheel_contacts"])
            line += f"; wheels on the ground per step: {np.bincount(ca, minlength=5)} -> {np.bincount(cb, minlength=5)}"
        print(line)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out")
    ap.add_argument("--compare", nargs=2)
    args = ap.parse_args()
    compare(*args.compare) if args.compare else record(args.out)


if __name__ == "__main__":
    main()
