"""Behaviour cloning: maximise log pi(a|s) of the expert's actions (loss -E[log pi(a|s)]).

Read top to bottom: config, data, network, loop (train epoch, validate, keep the best, log,
checkpoint for resuming), curve.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from mjdrive.utils import atomic
from mjdrive.agents.bc_config import PRESETS, BCConfig, check_config  # noqa: F401  (re-exported)
from mjdrive.agents.checkpoint import load_checkpoint, save_checkpoint, settings_difference, write_log
from mjdrive.agents.device import resolve_device
from mjdrive.agents.networks import PolicyNetwork, to_tensors
from mjdrive.data.dataset import DemoDataset
from mjdrive.viz.figures import save_figure, styled_axes
from mjdrive.utils.errors import MjdriveError, UsageError


class TrainingDiverged(MjdriveError, RuntimeError):
    """The loss became NaN or infinite; the checkpoints on disk are from before it did."""


# the settings a resumed run must share with its checkpoint; epochs may grow and the
# device may change, the dataset is compared by content (fingerprint)
RESUME_SAME = ("batch_size", "lr", "val_fraction", "hidden", "log_std", "seed", "max_samples_per_epoch",
               "target_encoding")


def _camera_dict(ds: DemoDataset) -> dict:
    if ds.camera_config is None:
        raise UsageError(f"{ds.path} has no camera images; record it with cameras to train BC")
    return ds.camera_config


def _check_resume(ck: dict, config: BCConfig, ds: DemoDataset, last: Path) -> None:
    had = ck["config"]
    fp = ck.get("dataset_fingerprint")
    if fp is None:  # a checkpoint from before fingerprints: the path is all there is
        if Path(had["dataset"]).resolve() != Path(config.dataset).resolve():
            raise UsageError(f"{last} was trained on {had['dataset']}, not {config.dataset}; "
                             "use another --out or delete it")
    elif fp != ds.fingerprint:
        raise UsageError(f"{last} was trained on another dataset (fingerprint {fp}) than {config.dataset} "
                         f"({ds.fingerprint}): the file at that path has other content now; use another "
                         f"--out, or delete {last.parent} to start over")
    diff = settings_difference(had, dataclasses.asdict(config), RESUME_SAME)
    if diff:
        raise UsageError(f"cannot resume {last} with other settings ({'; '.join(diff)}); rerun with the "
                         f"checkpoint's values, or use another --out to train with the new ones")


def train_bc(config: BCConfig, progress: bool = True) -> dict:
    """Train; resumes from out/last.pt when it exists for the same dataset (by content) and
    the same settings. A loss that becomes non-finite stops the run with TrainingDiverged and
    leaves the last good checkpoints. Returns a summary. The run's folder is held while it
    trains: a second process training into it is refused."""
    check_config(config)
    with contextlib.ExitStack() as held:
        return _train_bc(config, progress, held)


def _train_bc(config: BCConfig, progress: bool, held: contextlib.ExitStack) -> dict:
    device = resolve_device(config.device)
    out = atomic.check_output_dir(config.out)
    ds = DemoDataset(config.dataset)
    cam = _camera_dict(ds)
    held.enter_context(atomic.exclusive(out, "BC training"))  # held to the end of the run
    torch.manual_seed(config.seed)
    train_idx, val_idx = ds.split(config.val_fraction, config.seed)
    if not len(val_idx):
        val_idx = train_idx
    policy = PolicyNetwork(cam["height"], cam["width"], config.hidden, tuple(config.log_std),
                           target_encoding=config.target_encoding).to(device)
    optimizer = torch.optim.Adam(policy.parameters(), lr=config.lr)
    start_epoch, best_val, log = 0, float("inf"), []

    last = out / "last.pt"
    if last.exists():
        ck = load_checkpoint(last, device)
        _check_resume(ck, config, ds, last)
        policy.load_state_dict(ck["policy"])
        optimizer.load_state_dict(ck["optimizer"])
        start_epoch, best_val, log = ck["epoch"] + 1, ck["best_val"], ck["log"]
        print(f"resuming from {last} at epoch {start_epoch}")
    write_log(out / "log.jsonl", log)

    def payload(epoch):
        return {"kind": "bc", "config": dataclasses.asdict(config), "camera": cam, "epoch": epoch,
                "observation_spec": {"cameras": [3, cam["height"], cam["width"], 3], "speed": [1],
                                     "target": [2], "command": [6]},
                "policy": policy.state_dict(), "best_val": best_val, "log": log, "task": ds.task,
                "dataset_fingerprint": ds.fingerprint}

    def batches(idx, shuffle, seed):
        for obs, actions in ds.batches(idx, config.batch_size, shuffle=shuffle, seed=seed):
            yield to_tensors(obs, device), torch.from_numpy(actions).to(device)

    def diverged(epoch, what, value):
        kept = (f"kept the last good checkpoint {last} (epoch {log[-1]['epoch']})" if log and last.exists()
                else "no checkpoint was written")
        return TrainingDiverged(f"training diverged at epoch {epoch}: the {what} became {value} "
                                f"(lr {config.lr}); {kept}; lower --lr and train into a new --out")

    bar = tqdm(range(start_epoch, config.epochs), desc="train bc", unit="epoch", disable=not progress,
               initial=start_epoch, total=config.epochs)
    for epoch in bar:
        policy.train()
        t0, seen, total = time.perf_counter(), 0, 0.0
        for obs, actions in batches(train_idx, True, config.seed + epoch):
            loss = -policy.log_prob(obs, actions).mean()
            value = loss.item()
            if not math.isfinite(value):
                raise diverged(epoch, "training loss", value)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            seen += len(actions)
            total += value * len(actions)
            if config.max_samples_per_epoch and seen >= config.max_samples_per_epoch:
                break
        train_time = time.perf_counter() - t0
        policy.eval()
        with torch.no_grad():
            val = [(-policy.log_prob(o, a)).sum().item() for o, a in batches(val_idx, False, 0)]
        val_loss = sum(val) / len(val_idx)
        if not math.isfinite(val_loss):  # the last step can break the weights after a finite loss
            raise diverged(epoch, "validation loss", val_loss)
        entry = {"epoch": epoch, "train_loss": total / max(seen, 1), "val_loss": val_loss,
                 "samples_per_s": seen / train_time, "min_loss": policy.min_nll()}
        log.append(entry)
        if val_loss < best_val:
            best_val = val_loss
            save_checkpoint(out / "best.pt", payload(epoch))
        ck = payload(epoch)
        ck["optimizer"] = optimizer.state_dict()
        save_checkpoint(last, ck)
        write_log(out / "log.jsonl", log)
        bar.set_postfix(train=f"{entry['train_loss']:.3f}", val=f"{val_loss:.3f}", sps=f"{entry['samples_per_s']:.0f}")
    bar.close()
    plot_losses(log, out / "loss.png", task=ds.task)
    return {"best": str(out / "best.pt"), "best_val_loss": best_val, "epochs": len(log),
            "samples_per_s": float(np.mean([e["samples_per_s"] for e in log])) if log else 0.0,
            "log": str(out / "log.jsonl"), "curve": str(out / "loss.png")}


def plot_losses(log: list[dict], path, task: str | None = None) -> None:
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
    styled_axes(ax, "loss", "epoch", "-log π(a|s) above its floor (nats)", task=task, agent="BC")
    fig.tight_layout()
    save_figure(fig, path)
