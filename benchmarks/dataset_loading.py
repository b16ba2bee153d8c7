"""Batches per second read from a recorded dataset on disk (decompression included).

Usage: python benchmarks/dataset_loading.py DATASET [--batch-size 128] [--epochs 1]
"""

from __future__ import annotations

import argparse
import time

import mjdrive  # noqa: F401
from mjdrive.dataset import DemoDataset


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--batch-size", type=int, default=128)
    ap.add_argument("--epochs", type=int, default=1)
    args = ap.parse_args()
    ds = DemoDataset(args.dataset)
    train, _ = ds.split()
    t = time.perf_counter()
    n_batches = n_samples = 0
    for epoch in range(args.epochs):
        for obs, actions in ds.batches(train, args.batch_size, seed=epoch):
            n_batches += 1
            n_samples += len(actions)
    dt = time.perf_counter() - t
    print(f"{args.dataset}: {ds.n_episodes} episodes, {ds.n_samples} samples")
    print(f"batches_per_s {n_batches / dt:.1f}  samples_per_s {n_samples / dt:.0f}  (batch {args.batch_size})")


if __name__ == "__main__":
    main()
