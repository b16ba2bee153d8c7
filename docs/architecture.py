"""Draws docs/architecture.png: mjdrive's layers (lowest at the bottom, each importing only those
below it; tests/test_layers.py holds the rule) and the data path through them.

    python docs/architecture.py          # writes docs/architecture.png
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# (layer, rooms in it): the folders on disk fill in each room's modules
LAYERS = [
    ("command line", ["mjdrive/cli"]),
    ("benchmark", ["mjdrive/bench"]),
    ("learners (torch)", ["agents"]),
    ("data, actors, pictures", ["mjdrive/data", "mjdrive/actors", "mjdrive/viz", "mjdrive/gym.py"]),
    ("tasks (dm_control)", ["tasks"]),
    ("rules of the road", ["mjdrive/rules"]),
    ("simulator", ["mjdrive/sim"]),
    ("helpers", ["mjdrive/utils"]),
]
# the data path, in order: (step, the layer it happens in); steps of one layer sit side by side
PATH = [("town", "simulator"), ("world", "simulator"), ("task", "tasks (dm_control)"),
        ("actors", "data, actors, pictures"), ("learner", "learners (torch)"), ("checkpoint", "learners (torch)"),
        ("evaluate", "benchmark"), ("results.json\n.rrd", "benchmark")]
DEMOS = ("demonstrations", "data, actors, pictures")  # the expert's dataset, into the learner


def modules(room: str) -> str:
    folder = ROOT / room
    if folder.suffix == ".py":
        return ""
    names = sorted(p.stem for p in folder.glob("*.py") if not p.stem.startswith("__"))
    names += sorted(f"{p.name}/" for p in folder.iterdir() if p.is_dir() and (p / "__init__.py").exists())
    lines, line = [], ""
    for n in names:
        if len(line) + len(n) > 34:
            lines.append(line.rstrip(", "))
            line = ""
        line += n + ", "
    return "\n".join([*lines, line.rstrip(", ")])


def main():
    fig, ax = plt.subplots(figsize=(14, 9.5))
    ax.set_xlim(0, 14.2)
    ax.set_ylim(0, len(LAYERS) * 1.15 + 0.3)
    ax.axis("off")
    centre = {}
    for k, (layer, rooms) in enumerate(LAYERS):
        y = (len(LAYERS) - 1 - k) * 1.15 + 0.25
        ax.text(0.1, y + 0.5, layer, fontsize=10, va="center", ha="left", color="0.3")
        width = 8.8 / len(rooms)
        for j, room in enumerate(rooms):
            x = 2.2 + j * width
            torch = room == "agents"
            ax.add_patch(FancyBboxPatch((x + 0.05, y), width - 0.15, 0.95, boxstyle="round,pad=0.02",
                                        fc="#fde9d9" if torch else "#e8eef7", ec="0.4"))
            ax.text(x + width / 2, y + 0.8, room, ha="center", va="center", fontsize=10, weight="bold")
            ax.text(x + width / 2, y + 0.36, modules(room), ha="center", va="center", fontsize=7.5, color="0.25")
            centre[room] = (x + width / 2, y + 0.48)
    height = {layer: (len(LAYERS) - 1 - k) * 1.15 + 0.72 for k, (layer, _) in enumerate(LAYERS)}
    spots, seen = [], {}
    for step, layer in PATH:
        n = seen[layer] = seen.get(layer, -1) + 1
        spots.append((11.6 + n * 1.35, height[layer]))
    demo_spot = (11.6 + (seen[DEMOS[1]] + 1) * 1.35, height[DEMOS[1]])
    for (step, _), (x, y) in zip([*PATH, DEMOS], [*spots, demo_spot]):
        ax.text(x, y, step, ha="center", va="center", fontsize=8.5, color="#c0392b",
                bbox=dict(boxstyle="round,pad=0.25", fc="white", ec="#c0392b"))
    learner = spots[[s for s, _ in PATH].index("learner")]
    for start, end in [*zip(spots, spots[1:]), (demo_spot, learner)]:
        ax.add_patch(FancyArrowPatch(start, end, arrowstyle="-|>", mutation_scale=12, color="#c0392b", lw=1.3,
                                     shrinkA=14, shrinkB=14))
    ax.text(12.3, len(LAYERS) * 1.15 + 0.1, "the data path", ha="center", fontsize=10, color="#c0392b")
    ax.set_title("mjdrive: layers (each imports only those below; torch only in agents/ and above) "
                 "and the data path (red)", fontsize=11)
    out = ROOT / "docs" / "architecture.png"
    fig.savefig(out, dpi=90, bbox_inches="tight")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
