"""Behaviour cloning: maximise log pi(a|s) of the expert's actions (loss -E[log pi(a|s)]).

Read top to bottom: config, data, network, loop (train epoch, validate, keep the best, log,
checkpoint for resuming), curve.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from mjdrive.agents.checkpoint import load_checkpoint, save_checkpoint
from mjdrive.agents.networks import PolicyNetwork, to_tensors
from mjdrive.dataset import DemoDataset
from mjdrive.viz import save_figure


@dataclasses.dataclass
class BCConfig:
    dataset: str = ""
    """Path of the demonstration dataset (mjdrive record)."""
    out: str = "runs/bc"
    """Folder for checkpoints (best.pt, last.pt), the JSONL log and the loss curve."""
    epochs: int = 30
    """Passes over the training episodes."""
    batch_size: int = 128
    """Samples per gradient step."""
    lr: float = 3e-4
    """Adam learning rate (the issue's BC value; the paper's PPO used 1e-4)."""
    val_fraction: float = 0.3
    """Share of episodes held out for validation (split by episode, 70 / 30)."""
    hidden: int = 512
    """Width of the hidden FC layer."""
    log_std: tuple[float, float] = (-2.0, -3.2)
    """Fixed log-std of the Gaussian policy: steer, throttle (the paper's values)."""
    seed: int = 0
    """Seed of the split, the shuffling and the initial weights."""
    device: str = "cpu"
    """Torch device ("cpu", "cuda")."""
    max_samples_per_epoch: int = 0
    """If > 0, cap the training samples seen per epoch (quick runs)."""


PRESETS = {
    # the paper's input size: 256x144 cameras
    "paper": dict(camera_size=(256, 144), record_noise=0.2, epochs=30),
    # small cameras (96x54: the smallest with room for a 4x1 map after 4 stride-2 convolutions
    # at this aspect) so BC trains in minutes on a 2-core CPU
    "fast": dict(camera_size=(96, 54), record_noise=0.2, epochs=40),
}


def _camera_dict(ds: DemoDataset) -> dict:
    if ds.camera_config is None:
        raise ValueError(f"{ds.path} has no camera images; record it with cameras to train BC")
    return ds.camera_config


def train_bc(config: BCConfig, progress: bool = True) -> dict:
    """Train; resumes from out/last.pt when it exists for the same dataset. Returns a summary."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    ds = DemoDataset(config.dataset)
    cam = _camera_dict(ds)
    train_idx, val_idx = ds.split(config.val_fraction, config.seed)
    if not len(val_idx):
        val_idx = train_idx
    policy = PolicyNetwork(cam["height"], cam["width"], config.hidden, tuple(config.log_std)).to(config.device)
    optimizer = torch.optim.Adam(policy.parameters(), lr=config.lr)
    start_epoch, best_val, log = 0, float("inf"), []

    last = out / "last.pt"
    if last.exists():
        ck = load_checkpoint(last, config.device)
        if ck["config"]["dataset"] != config.dataset:
            raise ValueError(f"{last} was trained on {ck['config']['dataset']}, not {config.dataset}; "
                             "use another --out or delete it")
        policy.load_state_dict(ck["policy"])
        optimizer.load_state_dict(ck["optimizer"])
        start_epoch, best_val, log = ck["epoch"] + 1, ck["best_val"], ck["log"]
        print(f"resuming from {last} at epoch {start_epoch}")

    def payload(epoch):
        return {"kind": "bc", "config": dataclasses.asdict(config), "camera": cam, "epoch": epoch,
                "observation_spec": {"cameras": [3, cam["height"], cam["width"], 3], "speed": [1],
                                     "target": [2], "command": [6]},
                "policy": policy.state_dict(), "best_val": best_val, "log": log, "task": ds.task}

    def batches(idx, shuffle, seed):
        for obs, actions in ds.batches(idx, config.batch_size, shuffle=shuffle, seed=seed):
            yield to_tensors(obs, config.device), torch.from_numpy(actions).to(config.device)

    bar = tqdm(range(start_epoch, config.epochs), desc="train bc", unit="epoch", disable=not progress,
               initial=start_epoch, total=config.epochs)
    for epoch in bar:
        policy.train()
        t0, seen, total = time.perf_counter(), 0, 0.0
        for obs, actions in batches(train_idx, True, config.seed + epoch):
            loss = -policy.log_prob(obs, actions).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            seen += len(actions)
            total += loss.item() * len(actions)
            if config.max_samples_per_epoch and seen >= config.max_samples_per_epoch:
                break
        train_time = time.perf_counter() - t0
        policy.eval()
        with torch.no_grad():
            val = [(-policy.log_prob(o, a)).sum().item() for o, a in batches(val_idx, False, 0)]
        val_loss = sum(val) / len(val_idx)
        entry = {"epoch": epoch, "train_loss": total / max(seen, 1), "val_loss": val_loss,
                 "samples_per_s": seen / train_time, "min_loss": policy.min_nll()}
        log.append(entry)
        with open(out / "log.jsonl", "a") as f:
            f.write(json.dumps(entry) + "\n")
        if val_loss < best_val:
            best_val = val_loss
            save_checkpoint(out / "best.pt", payload(epoch))
        ck = payload(epoch)
        ck["optimizer"] = optimizer.state_dict()
        save_checkpoint(last, ck)
        bar.set_postfix(train=f"{entry['train_loss']:.3f}", val=f"{val_loss:.3f}", sps=f"{entry['samples_per_s']:.0f}")
    bar.close()
    plot_losses(log, out / "loss.png")
    return {"best": str(out / "best.pt"), "best_val_loss": best_val, "epochs": len(log),
            "samples_per_s": float(np.mean([e["samples_per_s"] for e in log])) if log else 0.0,
            "log": str(out / "log.jsonl"), "curve": str(out / "loss.png")}


def plot_losses(log: list[dict], path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not log:
        return
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    ep = [e["epoch"] for e in log]
    floor = log[-1]["min_loss"]
    ax.plot(ep, [e["train_loss"] - floor for e in log], label="train")
    ax.plot(ep, [e["val_loss"] - floor for e in log], label="validation")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("-log pi(a|s) above its floor")
    ax.set_title("behaviour cloning")
    ax.legend()
    fig.tight_layout()
    save_figure(fig, path)
