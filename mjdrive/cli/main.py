"""The `mjdrive` command."""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
from pathlib import Path

import mjdrive  # noqa: F401  (chooses the GL backend first)
from mjdrive.utils.installed import check as _check_installed
from mjdrive.cli.arg_types import camera_dim

_check_installed()  # before anything reads mjdrive's attributes


def _save_png(path: Path, image) -> None:
    from PIL import Image

    from mjdrive.utils import atomic

    atomic.replace_with(path, lambda tmp: Image.fromarray(image).save(tmp, format="PNG"))


def cmd_snapshot(args) -> int:
    """Render the three cameras, the chase view and a top-down map of a town with the car."""
    import numpy as np

    from mjdrive.rules.route import long_route
    from mjdrive.sim.sensors import CameraConfig, CameraRig, RenderQuality, render_view
    from mjdrive.sim.world import World

    quality = RenderQuality.pretty() if args.pretty else RenderQuality()
    cams = CameraConfig(width=args.width, height=args.height)
    world = World.from_spec(args.town, cameras=cams, quality=quality)
    if args.town == "town01":
        x, y, heading = long_route(world.network).start_pose(0)
    else:  # any town: the first road lane, 30 m in
        lane = world.network.road_lanes()[0]
        p = lane.polyline.point_at(min(30.0, lane.length / 2))
        x, y, heading = float(p[0]), float(p[1]), lane.polyline.heading_at(0)
    world.place_car(x, y, heading)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rig = CameraRig(world.model, cams)
    images = rig.render(world.data)
    rig.close()
    written = []
    for name, img in zip(("left", "center", "right"), images):
        written.append(out / f"camera_{name}.png")
        _save_png(written[-1], img)
    written.append(out / "cameras.png")
    _save_png(written[-1], np.concatenate(list(images), axis=1))
    written.append(out / "chase.png")
    _save_png(written[-1], render_view(world.model, world.data, 960, 540, "chase"))
    written.append(out / "top_down_car.png")
    _save_png(written[-1], render_view(world.model, world.data, 800, 800, top_down=(x, y + 25, 80)))
    xmin, ymin, xmax, ymax = world.network.bounds
    written.append(out / "top_down_town.png")
    extent = max(xmax - xmin, ymax - ymin)
    _save_png(written[-1], render_view(world.model, world.data, 960, 960,
                                       top_down=((xmin + xmax) / 2, (ymin + ymax) / 2, extent * 1.25)))
    print(f"town {args.town}: car at ({x:.1f}, {y:.1f}) heading {math.degrees(heading):.0f} deg")
    for p in written:
        print(f"wrote {p}")
    return 0


def text_table(header: list[str], rows: list[list[str]]) -> str:
    """Columns aligned with spaces, for people (programs read --json)."""
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows)]
    return "\n".join("  ".join(str(c).ljust(w) for c, w in zip(row, widths)).rstrip() for row in [header, *rows])


def task_listing() -> dict:
    """The registered tasks: the (domain, task) pairs, the tags, the gymnasium ids, and per task
    its towns, tags and gymnasium id."""
    import mjdrive.tasks
    from mjdrive.gym import IDS

    suite = mjdrive.tasks.SUITE
    tags = {tag: list(suite.tagged(tag)) for tag in suite.tags()}
    ids = {task: gym_id for gym_id, task in IDS.items()}
    return {"dm_control": [list(pair) for pair in mjdrive.tasks.ALL_TASKS], "tags": tags, "gymnasium": list(IDS),
            "tasks": [{"name": name, "towns": list(mjdrive.tasks.TASK_DOMAINS[name]),
                       "tags": [t for t, names in tags.items() if name in names], "gymnasium": ids.get(name)}
                      for name in mjdrive.tasks.TASK_NAMES]}


def cmd_tasks(args) -> int:
    listing = task_listing()
    if args.json:
        print(json.dumps(listing, allow_nan=False))
        return 0
    rows = [[t["name"], ", ".join(t["towns"]), ", ".join(t["tags"]) or "-", t["gymnasium"] or "-"]
            for t in listing["tasks"]]
    print(text_table(["task", "towns", "tags", "gymnasium id"], rows))
    print('\nload one with mjdrive.tasks.load("town01", "short_route") or, after import mjdrive, '
          'gymnasium.make("mjdrive/ShortRoute-v0"); --json for programs')
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mjdrive", description=__doc__ or "mjdrive")
    parser.add_argument("--version", action="version", version=f"mjdrive {mjdrive.__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("snapshot", help="render the cameras and a top-down view of a town")
    p.add_argument("--town", default="town01", choices=sorted(mjdrive.TOWNS), help="the town [default: town01]")
    p.add_argument("--out", default="out/snapshot", help="folder for the PNGs [default: out/snapshot]")
    p.add_argument("--width", type=camera_dim, default=256, help="camera image width [default: 256]")
    p.add_argument("--height", type=camera_dim, default=144, help="camera image height [default: 144]")
    p.add_argument("--pretty", action="store_true", help="shadows and MSAA (slow on a CPU)")
    p.set_defaults(func=cmd_snapshot)

    p = sub.add_parser("tasks", help="list the registered tasks (a table; --json for programs)")
    p.add_argument("--json", action="store_true",
                   help="one JSON document instead of the table: dm_control (domain, task) pairs, tags, gymnasium "
                        "ids, and per task its towns, tags and gymnasium id")
    p.set_defaults(func=cmd_tasks)

    from mjdrive.cli import commands  # the data, evaluation and training commands

    commands.add_subcommands(sub)
    from mjdrive.cli import reproduce_commands

    reproduce_commands.add_parser(sub)
    return parser


# how to go on after an interruption, for the commands that keep their finished work
RESUME = {"reproduce": "run the same command again to resume", "train": "run the same command again to resume "
          "from last.pt", "evaluate": "rerun it with --resume to continue"}


def main(argv=None) -> int:
    from mjdrive.utils.atomic import disk_full, is_disk_full
    from mjdrive.utils.errors import MjdriveError
    from mjdrive.utils.interrupt import sigterm_raises, stop_signal

    args = build_parser().parse_args(argv)
    with sigterm_raises():
        try:
            return int(args.func(args) or 0)
        except BaseException as exc:
            signum = stop_signal(exc)
            if signum is not None:  # Ctrl-C or SIGTERM: the cleanup has run; exit as the signal would
                hint = f"; {RESUME[args.command]}" if args.command in RESUME else ""
                print(f"mjdrive {args.command}: stopped by {signum.name}{hint}", file=sys.stderr)
                return 128 + signum
            if isinstance(exc, MjdriveError):  # ours: the message names the fix
                print(f"mjdrive {args.command}: error: {exc}", file=sys.stderr)
                return 2
            if is_disk_full(exc):  # a write outside mjdrive's own file helpers
                where = getattr(exc, "filename", None)
                message = disk_full(where, kept=None) if where else (
                    "no space left on a file system this command writes to; free space there or write "
                    "elsewhere, then run the same command again")
                print(f"mjdrive {args.command}: error: {message}", file=sys.stderr)
                return 2
            if isinstance(exc, BrokenPipeError) and _stdout_closed():  # `mjdrive tasks | head -1`
                return 128 + signal.SIGPIPE  # what a command stopped by the closed pipe exits with
            raise  # anything else is a bug and shows its traceback


def _stdout_closed() -> bool:
    """Whether the reader of stdout has gone (poll reports an error on a pipe with no reader); if so, stdout
    goes to /dev/null so that the flush at exit does not fail again (Python's signal documentation)."""
    import select

    try:
        fd = sys.stdout.fileno()
        poll = select.poll()
        poll.register(fd, select.POLLOUT)
        gone = any(events & select.POLLERR for _, events in poll.poll(0))
    except (AttributeError, OSError, ValueError):  # no poll here, or stdout is not a file
        return False
    if gone:
        os.dup2(os.open(os.devnull, os.O_WRONLY), fd)
    return gone


if __name__ == "__main__":
    sys.exit(main())
