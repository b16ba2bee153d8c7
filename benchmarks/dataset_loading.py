"""Samples per second read from a recorded dataset on disk (decoding included), against the raw
decode of the same chunks in the same run.

Usage: python benchmarks/dataset_loading.py DATASET [--batch-size 128] [--epochs 1] [--repeats 3]
       [--train-rate 600]

Three figures, best of --repeats, each in wall time and per CPU-second of this process (on a
loaded machine the wall figures fall with the share of a core the process gets; the CPU-second
figures are what one free core would do):
- loader: `DemoDataset.batches` over the training split, shuffled, as BC trains;
- raw decode: every camera chunk the split touches read whole, once, in file order, with HDF5's
  chunk cache off (no batching, no copies into batches): what the codec costs alone;
- loader / raw decode, and the loader against --train-rate, the samples/s that training consumes
  (~600 for BC at the fast preset; 53 at the paper preset, README "Speed").
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import mjdrive  # noqa: F401
from mjdrive.data.dataset import DemoDataset, decode_chunk


def _timed(fn, repeats: int) -> tuple[float, float, int]:
    """(best wall s, best CPU s, samples) of `repeats` calls of fn() -> samples."""
    wall = cpu = float("inf")
    n = 0
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        n = fn()
        wall, cpu = min(wall, time.perf_counter() - t), min(cpu, time.process_time() - c)
    return wall, cpu, n


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--batch-size", type=int, default=128)
    ap.add_argument("--epochs", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--train-rate", type=float, default=600.0, help="samples/s that training consumes")
    args = ap.parse_args(argv)
    probe = DemoDataset(args.dataset)
    train, _ = probe.split()

    def loader():
        ds = DemoDataset(args.dataset)  # fresh: nothing decoded or cached from the last repeat
        n = 0
        for epoch in range(args.epochs):
            for _, actions in ds.batches(train, args.batch_size, seed=epoch):
                n += len(actions)
        ds.close()
        return n

    def raw():
        import h5py

        per = probe.camera_chunk
        chunks = np.unique(train // per)
        n = 0
        with h5py.File(args.dataset, "r", rdcc_nbytes=0) as f:
            d = f["observations/cameras"]
            buf = None if probe.jpeg else np.empty((per,) + d.shape[1:], dtype=d.dtype)
            for _ in range(args.epochs):
                for c in chunks:
                    if probe.jpeg:
                        n += len(decode_chunk(d[c], probe.frame_shape))
                    else:
                        lo, hi = int(c) * per, min(probe.n_samples, (int(c) + 1) * per)
                        d.read_direct(buf, np.s_[lo:hi], np.s_[0:hi - lo])
                        n += hi - lo
        return n

    # interleaved, so that a change in the machine's load hits both alike
    results = {"loader": [], "raw": []}
    for _ in range(args.repeats):
        results["loader"].append(_timed(loader, 1))
        results["raw"].append(_timed(raw, 1))
    best = {k: (min(r[0] for r in v), min(r[1] for r in v), v[0][2]) for k, v in results.items()}
    print(f"{args.dataset}: {probe.n_episodes} episodes, {probe.n_samples} samples, cameras "
          f"{probe.frame_shape} as {probe.camera_codec}, training split {len(train)} samples")
    rates = {}
    for name, (wall, cpu, n) in best.items():
        rates[name] = (n / wall, n / cpu)
        label = "loader (batches)" if name == "loader" else "raw chunk decode"
        print(f"{label:18s} samples_per_s {n / wall:8.0f}  per CPU-second {n / cpu:8.0f}")
    lw, lc = rates["loader"]
    rw, rc = rates["raw"]
    print(f"loader / raw decode: {lw / rw:.2f} (wall), {lc / rc:.2f} (CPU)")
    print(f"loader / training's {args.train_rate:.0f} samples/s: {lw / args.train_rate:.1f}x (wall), "
          f"{lc / args.train_rate:.1f}x (CPU)")
    print(f"batches_per_s {lw / args.batch_size:.1f}  (batch {args.batch_size})")


if __name__ == "__main__":
    main()
