"""Subcommands beyond the world itself: recording demonstrations (more land with their issues)."""

from __future__ import annotations


def cmd_record(args) -> int:
    from mjdrive.dataset import record

    summary = record(args.task, args.episodes, args.out, seed=args.seed, camera_size=(args.width, args.height),
                     cameras=not args.no_cameras, steer_noise=args.noise)
    print(f"recorded {summary['episodes']} episodes, {summary['samples']} samples, "
          f"{summary['size_mb']} MB, {summary['infractions']} infractions -> {summary['path']}")
    if summary["infractions"]:
        print("warning: the expert made infractions; these episodes are poor demonstrations")
        return 1
    return 0


def add_subcommands(sub) -> None:
    p = sub.add_parser("record", help="record expert demonstrations to an HDF5 dataset")
    p.add_argument("--task", default="short_route")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=0, help="episode k uses expert noise seed SEED+k")
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--height", type=int, default=144)
    p.add_argument("--noise", type=float, default=0.01, help="std of the expert's steering noise")
    p.add_argument("--no-cameras", action="store_true", help="state only (no images)")
    p.set_defaults(func=cmd_record)
