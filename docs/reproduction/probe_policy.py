"""Why a policy fails the short route's turn: its speed and controls on the way in, the expert's
beside it, and what its critic says about speed and throttle on expert states.

    python docs/reproduction/probe_policy.py RUN/last.pt [RUN2/last.pt ...] [--dataset data/short_state.h5 or the run's data]

Prints, for the clean expert and each checkpoint's deterministic policy (state or cameras, at the
camera size it was trained with), the speed and throttle at every third dense point of the approach
(0-42: the expert cruises at ~5.1 m/s), then the speed, steer, throttle and target at every third
dense point from 38 to 56 (the left turn is at ~41-55); then, for a GAIL / BC-GAIL checkpoint of the
state rung or with the privileged state critic (--critic-input state), with --dataset, the critic's
mean D and reward on expert states with the speed set to
0..12 m/s and with the throttle set to 0..0.8, and its reward near the expert's states with one input
changed (action noise, the clean label, the lateral offset or heading error shifted), and its reward
along the expert's drive and the policy's own.
"""

from __future__ import annotations

import argparse

import numpy as np

import mjdrive.tasks
from mjdrive.agents.checkpoint import CheckpointAgent
from mjdrive.agents.gail import CAMERA_FREE_CRITIC_INPUTS
from mjdrive.data.expert import Expert, ExpertConfig
from mjdrive.sim.sensors import CameraConfig


def drive(env, act, label):
    """One drive from the route start; prints it and returns each step's (point, observation, action)."""
    ts, rows, steps = env.reset(), [], []
    while not ts.last():
        o = ts.observation
        a = act(o)
        rows.append((env.task.tracker.crossed, float(o["speed"][0]), float(a[0]), float(a[1]), *o["target"]))
        steps.append((env.task.tracker.crossed, {k: np.array(v) for k, v in o.items() if k != "cameras"},
                      np.asarray(a, dtype=np.float32)))
        ts = env.step(a)
    print(f"{label}: {env.task.status}, {env.task.tracker.crossed} points")
    first = {}
    for r in rows:
        first.setdefault(r[0], r)
    print("  approach (point: speed m/s / throttle): " + " ".join(
        f"{p}: {first[p][1]:.1f} / {first[p][3]:.2f}" for p in sorted(first) if p % 3 == 0 and p <= 42))
    for k, r in enumerate(rows):
        if 38 <= r[0] <= 56 and k % 3 == 0:
            print("  point %d  speed %.2f m/s  steer %.2f  throttle %.2f  target (%.1f, %.1f)" % r)
    return steps


def load_critic(checkpoint: dict):
    from mjdrive.agents.gail import GAILConfig
    from mjdrive.agents.learner import make_critic

    cfg = GAILConfig(**{k: v for k, v in checkpoint["config"].items() if k != "algorithm"
                        and k in GAILConfig.__dataclass_fields__})
    critic = make_critic(cfg, None, None)
    critic.load_state_dict(checkpoint["critic"])
    return critic


def reward_along(critic, drives: dict):
    """The critic's reward along each drive, by stretches of 6 dense points, with the speed and the
    privileged lateral offset and heading error there: where the reward falls off the expert's."""
    print("critic's reward along the drives (points: mean reward, speed m/s, lateral m, heading rad):")
    for label, steps in drives.items():
        obs = {k: np.stack([o[k] for _, o, _ in steps]) for k in steps[0][1]}
        r = critic.rewards(obs, np.stack([a for _, _, a in steps]))
        points = np.array([p for p, _, _ in steps])
        cells = []
        for lo in range(0, points.max() + 1, 6):
            m = (points >= lo) & (points < lo + 6)
            if m.any():
                cells.append(f"{lo}-{lo + 5}: {r[m].mean():.2f} {obs['speed'][m, 0].mean():.1f} "
                             f"{obs['privileged'][m, 0].mean():+.2f} {obs['privileged'][m, 1].mean():+.3f}")
        print(f"  {label}: " + " | ".join(cells))


def expert_samples(dataset: str):
    """The dataset, and every sample's observation (no cameras: the probed critics read state) and
    executed action, read once for all the checkpoints probed."""
    from mjdrive.data.dataset import DemoDataset

    ds = DemoDataset(dataset)
    obs, act = ds.get(np.arange(ds.n_samples), "executed_actions")
    return ds, {k: v for k, v in obs.items() if k != "cameras"}, act


def probe_critic(critic, samples):
    ds, obs, act = samples
    cruising = np.flatnonzero(obs["speed"][:, 0] > 4.0)[:200]
    base = {k: v[cruising] for k, v in obs.items()}
    for v in (0, 2, 4, 5, 6, 8, 10, 12):
        o = {k: x.copy() for k, x in base.items()}
        o["speed"][:] = v
        print(f"  speed {v:>2} m/s: D {critic.scores(o, act[cruising]).mean():.3f}, "
              f"reward {critic.rewards(o, act[cruising]).mean():.3f}")
    for throttle in (0.0, 0.2, 0.5, 0.8):
        a = act[cruising].copy()
        a[:, 1] = throttle
        print(f"  throttle {throttle}: D {critic.scores(base, a).mean():.3f}")
    probe_neighbourhood(critic, ds, obs, act)


def probe_neighbourhood(critic, ds, obs: dict, act: np.ndarray):
    """The reward near the expert's states: 1,000 samples as recorded, then with one input changed (noise on
    an executed action, the clean steering label, a privileged state's lateral offset or heading error
    shifted). A flat answer means the critic rewards where a state is, not how it differs nearby."""
    rng = np.random.default_rng(0)
    idx = np.sort(rng.choice(ds.n_samples, min(1000, ds.n_samples), replace=False))
    base, a = {k: v[idx] for k, v in obs.items()}, act[idx]
    _, labels = ds.get(idx, "actions")
    print(f"critic's reward near {len(idx)} expert samples: as recorded {critic.rewards(base, a).mean():.3f}")
    for name, j, std in (("throttle", 1, 0.05), ("throttle", 1, 0.12), ("steer", 0, 0.12)):
        noisy = a.copy()
        noisy[:, j] += rng.normal(0, std, len(noisy))
        noisy = np.clip(noisy, [-1, 0], [1, 1])
        print(f"  executed {name} + N(0, {std}): {critic.rewards(base, noisy).mean():.3f}")
    clean = a.copy()
    clean[:, 0] = labels[:, 0]
    print(f"  the clean steering label: {critic.rewards(base, clean).mean():.3f}")
    if "privileged" not in critic.keys:  # a critic of the measurements alone: nothing to shift
        return
    for name, j, shifts in (("lateral offset (m)", 0, (-0.3, 0.3, 0.8)), ("heading error (rad)", 1, (-0.05, 0.05, 0.15))):
        cells = []
        for d in shifts:
            o = {k: v.copy() for k, v in base.items()}
            o["privileged"][:, j] += d
            cells.append(f"{d:+g}: {critic.rewards(o, a).mean():.3f}")
        print(f"  {name} (spread {base['privileged'][:, j].std():.3f}) " + ", ".join(cells))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--dataset", default="", help="the run's dataset, for the probe of a state critic")
    args = ap.parse_args()
    agents = [CheckpointAgent(path) for path in args.checkpoints]  # refuses a bad file before any drive
    envs = {}

    def env_for(size):
        if size not in envs:
            envs[size] = mjdrive.tasks.load("short_route", cameras=CameraConfig(*size) if size else False,
                                            privileged=True)
        return envs[size]

    env = env_for(None)
    expert = Expert(env, ExpertConfig(steer_noise=0.0), seed=0)
    expert.reset()
    expert_drive = drive(env, expert.act, "expert")
    samples = None  # the dataset's, read at the first critic probed
    for path, agent in zip(args.checkpoints, agents):
        agent.reset()
        policy_drive = drive(env_for(agent.camera_size), agent.act, f"policy {path}")
        state_critic = agent.camera_size is None or agent.data["config"].get("critic_input") in CAMERA_FREE_CRITIC_INPUTS
        if agent.data.get("critic") and args.dataset and state_critic:
            critic = load_critic(agent.data)
            print("critic on expert states (speed > 4 m/s):")
            samples = samples or expert_samples(args.dataset)
            probe_critic(critic, samples)
            reward_along(critic, {"expert": expert_drive, "policy": policy_drive})


if __name__ == "__main__":
    main()
