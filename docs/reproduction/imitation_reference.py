"""The outside reference: HumanCompatibleAI/imitation 1.0.1's GAIL on mjdrive's short route, state only.

The issue "GAIL that learns" measured it on this machine once, before the ground became a plane;
this script reruns it on today's physics with the same settings, so that mjdrive's own GAIL is
compared with an implementation it shares no code with, on the same env and demonstrations:
- SB3's PPO (MLP, its defaults: lr 3e-4, 10 epochs of 64, clip 0.2), log-std learned from -1,
  8 envs x 256 steps per round;
- imitation's GAIL: 4 discriminator steps of 512 per round, BasicRewardNet with RunningNorm input;
- `mjdrive/ShortRoute-v0` with `cameras=False` in training mode (restarts at the last mistake), the
  observation dict flattened (command, speed, target: gymnasium's sorted keys);
- the demonstrations of an mjdrive dataset (`mjdrive record ... --no-cameras --noise 0.2`), with the
  actions that drove the car (`--actions executed`, what mjdrive's critic sees) or the labels.
After every round the deterministic policy (SB3's mean action, clipped to the action box) drives
the route once from its start under the paper protocol; log.jsonl gets the score per round, and
summary.json the first round at 80 / 80 and the last score.

imitation 1.0.1 needs gymnasium 0.29 (mjdrive asks for >= 1.0), so it lives in its own venv with
mjdrive installed beside it without its dependency pins:

    python3 -m venv /tmp/imit
    /tmp/imit/bin/pip install torch==2.13.0 imitation==1.0.1     # the CPU wheel on this disk first
    /tmp/imit/bin/pip install --no-deps -e .                      # mjdrive, from the repo root
    /tmp/imit/bin/pip install mujoco==4.1.0 dm-control==1.0.53 h5py hdf5plugin rerun-sdk
    mjdrive record --task short_route --episodes 10 --no-cameras --noise 0.2 --out data/short_state.h5
    MUJOCO_GL=egl /tmp/imit/bin/python docs/reproduction/imitation_reference.py \\
        --dataset data/short_state.h5 --seed 0 --steps 400000 --out runs/imitation_s0
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", required=True, help="a state dataset of short_route (mjdrive record --no-cameras)")
    p.add_argument("--out", required=True, help="folder for log.jsonl and summary.json (created; must be new or empty)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=400_000, help="environment steps of the generator")
    p.add_argument("--actions", choices=("executed", "actions"), default="executed",
                   help="the demonstrations' actions the discriminator sees: executed (noise included) or the labels")
    p.add_argument("--envs", type=int, default=8)
    p.add_argument("--n-steps", type=int, default=256, help="steps per env per round")
    p.add_argument("--stop-after-80", type=int, default=-1,
                   help="stop this many rounds after the first 80 / 80 (-1: run all --steps)")
    args = p.parse_args(argv)
    if args.steps <= 0 or args.envs <= 0 or args.n_steps <= 0:
        p.error("--steps, --envs and --n-steps must be positive")
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        p.error(f"--out {out} exists and is not an empty folder: give a new one")
    if not Path(args.dataset).is_file():
        p.error(f"--dataset {args.dataset} is not a file: record one with `mjdrive record --task short_route "
                "--episodes 10 --no-cameras --noise 0.2 --out FILE`")
    return args


def demonstrations(path: str, space, actions: str):
    """imitation Transitions from an mjdrive dataset: observations flattened as the env's are."""
    import gymnasium
    import numpy as np
    from imitation.data import types

    from mjdrive.data.dataset import DemoDataset

    ds = DemoDataset(path)
    if ds.frame_shape is not None and "cameras" in ds.keys():
        print("note: the dataset has cameras; only its state is used", file=sys.stderr)
    obs, acts, next_obs, dones = [], [], [], []
    for e in range(ds.n_episodes):
        idx = ds.episode_indices([e])
        o, a = ds.get(idx, actions=actions if actions == "actions" else "executed_actions")
        flat = np.stack([gymnasium.spaces.flatten(space, {k: o[k][i] for k in space.spaces}) for i in range(len(idx))])
        obs.append(flat)
        acts.append(a.astype(np.float32))
        next_obs.append(np.concatenate([flat[1:], flat[-1:]]))  # unused by BasicRewardNet's defaults
        dones.append(np.eye(1, len(idx), len(idx) - 1, dtype=bool)[0])
    ds.close()
    cat = np.concatenate
    return types.Transitions(obs=cat(obs).astype(np.float32), acts=cat(acts), infos=np.array([{}] * sum(map(len, acts))),
                             next_obs=cat(next_obs).astype(np.float32), dones=cat(dones))


class _Stop(Exception):
    """--stop-after-80 reached: ends imitation's training loop between rounds."""


class MeanPolicy:
    """mjdrive's agent protocol over an SB3 policy: the flattened observation, the deterministic action."""

    deterministic = True

    def __init__(self, model, space):
        self.model, self.space = model, space

    def reset(self):
        pass

    def act(self, observation):
        import gymnasium

        flat = gymnasium.spaces.flatten(self.space, {k: observation[k] for k in self.space.spaces})
        return self.model.predict(flat, deterministic=True)[0]


def main(argv=None) -> int:
    args = parse(argv)
    import gymnasium
    import numpy as np
    from gymnasium.wrappers import FlattenObservation
    from imitation.algorithms.adversarial.gail import GAIL
    from imitation.data.wrappers import RolloutInfoWrapper
    from imitation.rewards.reward_nets import BasicRewardNet
    from imitation.util.networks import RunningNorm
    from imitation.util.util import make_vec_env
    from stable_baselines3 import PPO

    import mjdrive  # noqa: F401  (registers mjdrive/ShortRoute-v0)
    import mjdrive.tasks
    from mjdrive.bench.evaluate import run_episode
    from mjdrive.rules.scoring import score_episode

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    venv = make_vec_env("mjdrive/ShortRoute-v0", n_envs=args.envs, rng=rng,
                        env_make_kwargs=dict(cameras=False, mode="training"),
                        post_wrappers=[lambda env, _: RolloutInfoWrapper(FlattenObservation(env))])
    dict_space = gymnasium.make("mjdrive/ShortRoute-v0", cameras=False).observation_space
    demos = demonstrations(args.dataset, dict_space, args.actions)
    learner = PPO("MlpPolicy", venv, n_steps=args.n_steps, seed=args.seed, verbose=0,
                  policy_kwargs=dict(log_std_init=-1.0))
    reward_net = BasicRewardNet(venv.observation_space, venv.action_space, normalize_input_layer=RunningNorm)
    trainer = GAIL(demonstrations=demos, demo_batch_size=512, n_disc_updates_per_round=4, venv=venv,
                   gen_algo=learner, reward_net=reward_net, allow_variable_horizon=True)
    evaluator = mjdrive.tasks.load("short_route", cameras=False, protocol="paper")
    agent = MeanPolicy(learner, dict_space)
    per_round = args.envs * args.n_steps
    log = (out / "log.jsonl").open("w")
    state = {"round": 0, "first_80": None, "scores": []}
    t0 = time.perf_counter()

    def after_round(round_index):
        state["round"] += 1
        record, status = run_episode(evaluator, agent)
        score = score_episode(record)["paper_score"]
        steps = state["round"] * per_round
        if score >= 80 and state["first_80"] is None:
            state["first_80"] = steps
        state["scores"].append(score)
        entry = {"round": state["round"], "steps": steps, "eval_score": score, "eval_status": status,
                 "wall_s": round(time.perf_counter() - t0, 1)}
        log.write(json.dumps(entry) + "\n")
        log.flush()
        print(f"round {state['round']:4d}  steps {steps:7d}  eval {score:5.1f}  ({status})"
              f"  first 80: {state['first_80']}", flush=True)
        if args.stop_after_80 >= 0 and state["first_80"] is not None:
            if steps >= state["first_80"] + args.stop_after_80 * per_round:
                raise _Stop

    try:
        trainer.train(args.steps, callback=after_round)
    except _Stop:
        pass
    log.close()
    scores, first = state["scores"], state["first_80"]
    later = [] if first is None else scores[first // per_round:]  # the evaluations after the first 80
    summary = {"seed": args.seed, "dataset": str(args.dataset), "actions": args.actions, "steps_run": state["round"] * per_round,
               "first_80_steps": first, "later_evaluations": len(later), "later_at_80": sum(s >= 80 for s in later),
               "last_score": scores[-1] if scores else None, "best_score": max(scores) if scores else None,
               "wall_min": round((time.perf_counter() - t0) / 60, 1)}
    assert all(v is None or not isinstance(v, float) or math.isfinite(v) for v in summary.values())
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
