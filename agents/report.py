"""What a training run leaves to look at: the learning curve (PNG) and the evaluations (rerun)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_curve(log: list[dict], path, title: str, score_max: int | None = None) -> Path:
    """curve_figure, saved (atomically) to `path`."""
    from mjdrive.viz.figures import save_figure

    return save_figure(curve_figure(log, title, score_max), path)


def curve_figure(log: list[dict], title: str, score_max: int | None = None):
    """Two panels against environment interactions. Top: the paper score of the stochastic training
    episodes and of the deterministic (and stochastic) evaluations from the route start (the paper's
    figures 5 and 6), on an axis from 0 to the route's maximum `score_max` (drawn dashed) so that
    curves of one route compare at a glance. Bottom, what explains the top: the critic's held-out
    Wasserstein estimate and accuracy, the raw reward's mean and std, alpha and the BC loss (those
    the run has)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjdrive.viz.figures import styled_axes

    fig, (ax, diag) = plt.subplots(2, 1, figsize=(7, 7.5), dpi=100, sharex=True)

    def series(key):
        pts = [(e["interactions"], e[key]) for e in log if e.get(key) is not None]
        return ([x for x, _ in pts], [y for _, y in pts]) if pts else None

    for key, color, style, label in (
            ("train_score", "tab:blue", {}, "training episodes (stochastic, from restart points)"),
            ("eval_score", "tab:red", dict(marker="o", ms=3), "evaluation (deterministic, from the route start)"),
            ("eval_stochastic_score", "tab:green", dict(marker=".", ms=3),
             "evaluation (stochastic, from the route start)")):
        if series(key):
            ax.plot(*series(key), color=color, alpha=0.8, label=label, **style)
    if score_max:
        ax.axhline(score_max, color="0.4", ls="--", lw=1, label=f"the route's maximum ({score_max})")
        ax.set_ylim(0, score_max * 1.05)
    styled_axes(ax, title, "", "paper score (dense points crossed without a mistake)")
    for key, color, label in (("w_estimate", "tab:purple", "critic: held-out Wasserstein estimate"),
                              ("critic_accuracy", "tab:orange", "critic: P(D_expert > D_policy)"),
                              ("reward_raw_mean", "tab:brown", "reward before normalisation: mean"),
                              ("reward_raw_std", "tab:pink", "reward before normalisation: std"),
                              ("policy_std_steer", "tab:cyan", "policy: steer std"),
                              ("policy_std_throttle", "tab:blue", "policy: throttle std"),
                              ("alpha", "tab:gray", "alpha (weight of BC)")):
        if series(key):
            diag.plot(*series(key), color=color, lw=1.2, label=label)
    styled_axes(diag, "what explains it", "environment interactions", "value", legend=False)
    handles, labels = diag.get_legend_handles_labels()
    if series("bc_loss"):  # in nats, 25 to below 0: on the left axis it would flatten the rest to a line
        bc = diag.twinx()
        bc.plot(*series("bc_loss"), color="tab:olive", lw=1.2, ls="--", label="BC loss (nats, right axis)")
        bc.set_ylabel("BC loss (nats)", color="tab:olive")
        more = bc.get_legend_handles_labels()
        handles, labels = handles + more[0], labels + more[1]
    if handles:
        diag.legend(handles, labels, fontsize=7, loc="best")
    fig.tight_layout()
    return fig


def write_training_rrd(path, task: str, evals: list[dict], town: str = "town01") -> Path:
    """Every evaluation trajectory of the run, each its own entity (world/eval_<update>), mistakes in
    red, on a `step` timeline of updates; written under a temporary name and renamed."""
    from mjdrive.rules.route import ROUTES
    from mjdrive.viz.rrd import RED, YELLOW, RerunLogger

    from mjdrive.tasks import road_network

    path = Path(path)
    net = road_network(town)
    logger = RerunLogger(rrd=str(path), application_id="mjdrive-train")  # its own temporary and rename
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
    return path
