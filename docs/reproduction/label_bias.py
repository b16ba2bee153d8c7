"""What a demonstration protocol does to the expert's throttle labels: the labels by speed, per dataset.

    python docs/reproduction/label_bias.py data/short_paper.h5 data/short_dart.h5

The expert's throttle is a PID on speed with an integral term (mjdrive/data/expert.py), so its label
is not a function of what the policy observes: where the car weaves under executed steering noise
(DART, 0.2) it needs more throttle to hold its speed and the integral winds up, and the labels at a
given cruising speed come out higher than a clean drive's. A policy that learns them and then
drives straight has too much throttle and cruises faster than any speed in its data. Prints, per
dataset and speed bin, the samples and their mean throttle label (and the mean executed throttle,
the same where only steering noise is executed), and the fastest speed in the data.
"""

from __future__ import annotations

import argparse

import numpy as np

from mjdrive.data.dataset import DemoDataset

# narrow: the PID's P term alone moves the label by 0.02 over 0.04 m/s
BINS = tuple((round(4.8 + 0.04 * k, 2), round(4.84 + 0.04 * k, 2)) for k in range(9)) + ((5.16, 6.5),)


def throttle_by_speed(path: str) -> dict:
    ds = DemoDataset(path)
    try:
        idx = np.arange(ds.n_samples)
        obs, labels = ds.get(idx, "actions")
        _, executed = ds.get(idx, "executed_actions")
        noise = ds.expert_config.get("steer_noise")
    finally:
        ds.close()
    speed = obs["speed"][:, 0]
    rows = []
    for lo, hi in BINS:
        m = (speed >= lo) & (speed < hi)
        rows.append((lo, hi, int(m.sum()), float(labels[m, 1].mean()) if m.any() else None,
                     float(executed[m, 1].mean()) if m.any() else None))
    return {"path": path, "noise": noise, "rows": rows, "max_speed": float(speed.max())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("datasets", nargs="+")
    args = ap.parse_args(argv)
    for path in args.datasets:
        r = throttle_by_speed(path)
        print(f"{path} (steering noise {r['noise']}): fastest sample {r['max_speed']:.2f} m/s")
        for lo, hi, n, label, executed in r["rows"]:
            shown = "-" if label is None else f"label {label:.3f}, executed {executed:.3f}"
            print(f"  speed {lo:.2f}-{hi:.2f} m/s: {n:5d} samples, mean throttle {shown}")


if __name__ == "__main__":
    main()
