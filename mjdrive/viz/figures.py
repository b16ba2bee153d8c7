"""mjdrive's matplotlib pictures in one style: styled axes for curves and maps, error maps of the
routes driven with their infractions, and figures saved atomically (mjdrive/viz/rrd.py has the
rerun recordings)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


# one colour per agent (matplotlib's tab10 without its red, which marks infractions)
AGENT_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"]
ROUTE_COLOUR = "black"


def styled_axes(ax, title: str, xlabel: str, ylabel: str, *, task: str | None = None, agent: str | None = None,
                legend: bool = True):
    """mjdrive's one plotting style, for maps, loss curves and learning curves alike.

    The title reads "TITLE — task, agent" (either left out when None), axis labels carry their
    units ("interactions", "x (m, east)"), a light grid, and a legend when anything is labelled.
    Returns `ax`."""
    context = ", ".join(str(x) for x in (task, agent) if x)
    ax.set_title(f"{title} — {context}" if context else title, fontsize=11)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, color="0.85", lw=0.6, zorder=0)
    ax.set_axisbelow(True)
    if legend and ax.get_legend_handles_labels()[1]:
        ax.legend(fontsize=8, framealpha=0.85, loc="best")
    return ax


def _routes_of(network, episodes, route, routes) -> list:
    """The planned routes to draw: those given, else the paper routes the episodes name."""
    if route is not None:
        routes = [route, *(routes or [])]
    if routes is not None:
        return list(routes)
    from mjdrive.rules.route import ROUTES

    names = sorted({e.get("route") for e in episodes if e.get("route") in ROUTES})
    return [ROUTES[n](network) for n in names]


def _draw_roads(ax, network):
    """Road surfaces as rectangles in metres (a line width in points would not zoom)."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    w = network.spec.road_half_width
    boxes = []
    for a, b in network.edges:
        pa, pb = network.node_position(a), network.node_position(b)
        lo, hi = np.minimum(pa, pb) - w, np.maximum(pa, pb) + w  # the town's roads are axis-aligned
        boxes.append(Rectangle(lo[:2], *(hi - lo)[:2]))
    ax.add_collection(PatchCollection(boxes, facecolor="0.82", edgecolor="none", zorder=1))


def error_map_png(network, episodes: list[dict], path, title: str = "", *, route=None, routes=None,
                  margin: float = 30.0, inset: bool = True, task: str | None = None) -> Path:
    """The driven trajectories over the planned route, zoomed to where the cars went.

    `episodes` are results.json episode records (`trajectory`, `infractions`, `route`); an
    "agent" key (any label: "expert", "bc", "update 5") gives each agent its colour and legend
    entry, and episodes without one share a colour. The planned centreline (dashed) and sparse
    points with their commands come from `route` / `routes` (Route objects), or else from the
    paper route each episode names. Infractions are red crosses labelled with their kind. The view
    spans the trajectories and routes plus `margin` metres; `inset` adds the whole town with
    that view outlined."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjdrive.rules.route import RoadOption

    routes = _routes_of(network, episodes, route, routes)
    agents = list(dict.fromkeys(str(e["agent"]) if e.get("agent") is not None else None for e in episodes))
    colour = {a: AGENT_COLOURS[i % len(AGENT_COLOURS)] for i, a in enumerate(agents)}
    points = [np.asarray(e["trajectory"], dtype=float)[:, :2] for e in episodes if len(e.get("trajectory", []))]
    points += [r.dense[:, :2] for r in routes]
    points += [np.array([i["position"][:2] for i in e.get("infractions", [])]) for e in episodes
               if e.get("infractions")]
    if points:
        allp = np.concatenate(points)
        lo, hi = allp.min(0) - margin, allp.max(0) + margin
    else:  # nothing driven: the whole town
        nodes = np.array([network.node_position(n) for e in network.edges for n in e])
        lo, hi = nodes.min(0) - margin, nodes.max(0) + margin
    span = hi - lo
    fig, ax = plt.subplots(figsize=(8, 8 * min(1.6, max(0.6, span[1] / max(span[0], 1e-6)))), dpi=110)
    _draw_roads(ax, network)
    for r in routes:
        ax.plot(r.dense[:, 0], r.dense[:, 1], ls="--", color=ROUTE_COLOUR, lw=1.2, zorder=2,
                label="planned route" if r is routes[0] else None)
        ax.plot(r.sparse[:, 0], r.sparse[:, 1], "o", color=ROUTE_COLOUR, ms=5, mfc="white", zorder=5,
                label="sparse points" if r is routes[0] else None)
        for (x, y), i in zip(r.sparse, r.sparse_idx):
            ax.annotate(RoadOption(int(r.commands[i])).name, (x, y), textcoords="offset points", xytext=(5, 5),
                        fontsize=7, color=ROUTE_COLOUR, zorder=5)
    labelled = set()
    for e in episodes:
        traj = np.asarray(e.get("trajectory", []), dtype=float)
        a = str(e["agent"]) if e.get("agent") is not None else None
        if len(traj):
            ax.plot(traj[:, 0], traj[:, 1], color=colour[a], lw=1.6, alpha=0.8, zorder=3,
                    label=(a or "trajectories") if a not in labelled else None)
            labelled.add(a)
    seen_labels = set()
    n_inf = 0
    for e in episodes:
        for inf in e.get("infractions", []):
            n_inf += 1
            x, y = inf["position"][:2]
            ax.plot(x, y, marker="x", color="red", ms=9, mew=2.5, zorder=6,
                    label="infraction" if n_inf == 1 else None)
            key = (inf["kind"], round(x / 5), round(y / 5))  # one label per kind and 5 m cell
            if key not in seen_labels:
                seen_labels.add(key)
                ax.annotate(inf["kind"], (x, y), textcoords="offset points", xytext=(6, -10), fontsize=8,
                            color="red", zorder=7)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    styled_axes(ax, title or f"{len(episodes)} episodes, {n_inf} infractions", "x (m, east)", "y (m, north)",
                task=task, legend=False)
    ax.legend(fontsize=8, framealpha=0.85, loc="lower left")  # the inset takes the upper right
    if inset:
        sub = ax.inset_axes([0.74, 0.74, 0.25, 0.25])
        _draw_roads(sub, network)
        sub.autoscale_view()
        for r in routes:
            sub.plot(r.dense[:, 0], r.dense[:, 1], color=ROUTE_COLOUR, lw=1.0)
        sub.add_patch(plt.Rectangle(lo, *(hi - lo), fill=False, ec="red", lw=1.2))
        sub.set_aspect("equal")
        sub.set_xticks([])
        sub.set_yticks([])
        sub.set_facecolor("white")
        sub.set_title("town", fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def save_figure(fig, path) -> Path:
    """Save a matplotlib figure atomically (temp file + rename) and close it."""
    import matplotlib.pyplot as plt

    from mjdrive.utils import atomic

    try:
        return atomic.replace_with(path, lambda tmp: fig.savefig(tmp, format="png"))
    finally:
        plt.close(fig)
