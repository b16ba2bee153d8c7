"""What a training run leaves to look at: the learning curve (PNG) and the evaluations (rerun)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def plot_curve(log: list[dict], path, title: str) -> Path:
    """Paper score vs environment interactions: stochastic training episodes and the
    deterministic (and stochastic) evaluations from the route start (the paper's figures 5 and 6)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjdrive.viz import save_figure, styled_axes

    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    x = [e["interactions"] for e in log if e.get("train_score") is not None]
    ax.plot(x, [e["train_score"] for e in log if e.get("train_score") is not None], color="tab:blue", alpha=0.8,
            label="training episodes (stochastic, from restart points)")
    ev = [e for e in log if e.get("eval_score") is not None]
    ax.plot([e["interactions"] for e in ev], [e["eval_score"] for e in ev], color="tab:red", marker="o", ms=3,
            label="evaluation (deterministic, from the route start)")
    st = [e for e in log if e.get("eval_stochastic_score") is not None]
    if st:
        ax.plot([e["interactions"] for e in st], [e["eval_stochastic_score"] for e in st], color="tab:green",
                marker=".", ms=3, alpha=0.8, label="evaluation (stochastic, from the route start)")
    styled_axes(ax, title, "environment interactions", "paper score (dense points crossed without a mistake)")
    fig.tight_layout()
    return save_figure(fig, path)


def write_training_rrd(path, task: str, evals: list[dict], town: str = "town01") -> Path:
    """Every evaluation trajectory of the run, each its own entity (world/eval_<update>), mistakes in
    red, on a `step` timeline of updates; written under a temporary name and renamed."""
    from mjdrive.route import ROUTES
    from mjdrive.viz import RED, YELLOW, RerunLogger

    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    from mjdrive.tasks import road_network

    net = road_network(town)
    logger = RerunLogger(rrd=str(tmp), application_id="mjdrive-train")
    rr, rec = logger.rr, logger.rec
    route = ROUTES[task](net) if task in ROUTES else None
    logger.log_town(net)
    if route is not None:
        logger.log_route("world/plan", route)
    for e in evals:
        rec.set_time("step", sequence=int(e["update"]))
        prefix = f"world/eval_{e['update']:05d}"
        traj = np.asarray(e["trajectory"], dtype=float)
        if len(traj):
            rec.log(f"{prefix}/trajectory", rr.LineStrips3D([np.c_[traj[:, :2], np.full(len(traj), 0.2)]],
                                                           colors=YELLOW, radii=0.25))
        for k, inf in enumerate(e["infractions"]):
            rec.log(f"{prefix}/infractions/{k}", rr.Points3D([[*inf["position"], 0.5]], colors=RED, radii=1.2,
                                                             labels=[inf["kind"]]))
        rec.log("plots/eval_score", rr.Scalars([float(e["paper_score"])]))
    logger.close()
    os.replace(tmp, path)
    return path
