"""The pictures answer the question: PNG maps zoomed to the routes with one colour per agent and
labelled infractions, rerun recordings with per-agent camera entities the viewer accepts, and
one plotting style."""


import numpy as np
import pytest
from PIL import Image

from mjdrive.rules.route import short_route
from mjdrive.tasks import road_network
from mjdrive.viz.rrd import RerunLogger, agent_colour
from mjdrive.viz.figures import AGENT_COLOURS, error_map_png, styled_axes
from rrd_read import RERUN, rrd_rows


def _hex(c):
    return np.array([int(c[i:i + 2], 16) for i in (1, 3, 5)])


def _has_colour(img, rgb, tol=45, min_pixels=40):
    return int((np.abs(img[..., :3].astype(int) - rgb).max(-1) < tol).sum()) >= min_pixels


@pytest.fixture(scope="module")
def net():
    return road_network("town01")


def test_error_map_zooms_to_the_route_with_agents_route_and_infractions(net, tmp_path):
    route = short_route(net)
    dense = route.dense[:, :2]
    episodes = [{"agent": "expert", "route": route.name, "trajectory": dense.tolist(), "infractions": []},
                {"agent": "update 5", "route": route.name, "trajectory": (dense + [1.5, 1.0]).tolist(),
                 "infractions": [{"kind": "lane_invasion", "position": dense[40].tolist()}]}]
    png = error_map_png(net, episodes, tmp_path / "map.png", title="trajectories", task="short_route")
    img = np.asarray(Image.open(png).convert("RGB"))
    for c in AGENT_COLOURS[:2]:  # one colour per agent
        assert _has_colour(img, _hex(c)), c
    assert _has_colour(img, np.array([255, 0, 0]), tol=40)  # the infraction cross
    # zoomed: the 100 m route spans a good part of the 8-inch figure, not a corner of the town
    import matplotlib.pyplot as plt  # noqa: F401  (Agg selected by error_map_png)
    cols = np.flatnonzero(np.all(np.abs(img.astype(int) - _hex(AGENT_COLOURS[0])).max(-1, keepdims=True) < 30, -1).any(0))
    assert cols.max() - cols.min() > 0.3 * img.shape[1]
    # episodes without an agent label and an explicit route still draw (one colour)
    plain = [{"trajectory": dense.tolist(), "infractions": []}]
    assert error_map_png(net, plain, tmp_path / "plain.png", route=route).stat().st_size > 10_000


def test_styled_axes_puts_task_and_agent_in_the_title():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1], label="train")
    styled_axes(ax, "loss", "epoch", "nats", task="short_route", agent="BC")
    assert ax.get_title() == "loss — short_route, BC" and ax.get_xlabel() == "epoch"
    assert ax.get_legend() is not None
    plt.close(fig)


def test_bc_loss_curve_uses_the_style(tmp_path):
    from mjdrive.agents.bc import plot_losses

    log = [{"epoch": k, "train_loss": 1.0 / (k + 1), "val_loss": 1.2 / (k + 1), "min_loss": -0.5} for k in range(5)]
    plot_losses(log, tmp_path / "loss.png", task="short_route")
    assert (tmp_path / "loss.png").stat().st_size > 5_000


def test_recording_gives_each_agent_and_size_its_own_cameras(net, tmp_path):
    import subprocess

    route = short_route(net)
    rrd = tmp_path / "two.rrd"
    logger = RerunLogger(rrd=str(rrd))
    sizes = {"expert": (36, 64), "bc": (18, 32)}
    for agent, (h, w) in sizes.items():
        logger.episode_prefix = agent
        logger.begin(f"{agent}_short_route_0", net, route)
        for k, (x, y) in enumerate(route.dense[:12, :2]):
            frames = np.full((3, h, w, 3), 40 * k % 255, dtype=np.uint8)
            logger.log_frame(k, 0.1 * k, [x, y], 0.0, frames, {"speed": 5.0})
        logger.log_infractions([{"kind": "collision", "position": route.dense[5, :2].tolist(), "step": 5}])
        logger.end_episode()
    logger.log_error_map()
    logger.close()
    assert logger.camera_groups == ["expert_64x36", "bc_32x18"]
    assert logger.colour_for("expert") == agent_colour(0) != logger.colour_for("bc") == agent_colour(1)
    verify = subprocess.run([RERUN, "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    rows = rrd_rows(rrd)
    for agent, (h, w) in sizes.items():
        for v in ("left", "center", "right"):
            assert rows[f"/cameras/{agent}_{w}x{h}/{v}"] == 12
        assert rows[f"/world/{agent}_short_route_0/trajectory"] >= 2
        assert rows[f"/world/{agent}_short_route_0/route/centreline"] == 1
        assert rows[f"/plots/{agent}/speed"] == 12
    assert not any(e in rows for e in ("/cameras/left", "/cameras/center", "/cameras/right"))
    # the default blueprint the viewer opens with frames the route (eye controls) and both groups
    out = subprocess.run([RERUN, "rrd", "print", "--verbose", str(rrd)], capture_output=True, text=True).stdout
    assert "EyeControls3D" in out or "eye_controls" in out.lower() or "LookTarget" in out


def test_the_learning_curve_spans_zero_to_the_routes_maximum():
    """Not the data's range (5-22.5 on an early run): curves of one route compare at a glance."""
    import matplotlib.pyplot as plt

    from mjdrive.agents.report import curve_figure

    log = [{"interactions": 2400 * k, "train_score": 5.0 + 3 * k, "eval_score": 10 + 2 * k} for k in range(1, 6)]
    fig = curve_figure(log, "a run", score_max=80)
    assert fig.axes[0].get_ylim() == (0.0, 84.0)
    plt.close(fig)


def test_the_bc_loss_has_its_own_axis_so_the_diagnostics_stay_readable():
    """The BC loss falls from ~25 nats to below 0 while the critic's numbers sit in [0, 1]: on one
    axis those would read as a flat line."""
    import matplotlib.pyplot as plt

    from mjdrive.agents.report import curve_figure

    log = [{"interactions": 2400 * k, "eval_score": 10, "critic_accuracy": 0.5 + 0.05 * k, "bc_loss": 25.0 - 6 * k}
           for k in range(1, 6)]
    fig = curve_figure(log, "a run", score_max=80)
    diag, bc = fig.axes[1], fig.axes[2]
    assert diag.get_ylim()[1] < 1.5 and bc.get_ylim()[0] < -4 < 19 < bc.get_ylim()[1]
    assert [t.get_text() for t in diag.get_legend().get_texts()] == ["critic: P(D_expert > D_policy)",
                                                                      "BC loss (nats, right axis)"]
    plt.close(fig)
