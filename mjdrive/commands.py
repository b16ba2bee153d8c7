"""Subcommands beyond the world itself: recording, evaluation, leaderboards, replays."""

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
    add_more_subcommands(sub)


def _logger(args):
    if not (args.rrd or args.spawn or args.connect):
        return None
    from mjdrive.viz import RerunLogger

    return RerunLogger(rrd=args.rrd, spawn=args.spawn, connect=args.connect)


def cmd_evaluate(args) -> int:
    from pathlib import Path

    from mjdrive.evaluate import evaluate, format_table, load_agent, write_results
    from mjdrive.tasks import _network
    from mjdrive.viz import error_map_png

    agent = load_agent(args.agent)
    logger = _logger(args)
    results = evaluate(agent, args.task, episodes=args.episodes, seed=args.seed, stochastic=args.stochastic,
                       logger=logger, protocol=args.protocol)
    out = Path(args.out)
    path = write_results(results, out)
    png = error_map_png(_network("town01"), results["episodes"], out / "error_map.png",
                        title=f"{results['agent']}: trajectories (yellow) and infractions (red)")
    if logger is not None:
        logger.log_error_map()
        logger.close()
    print(format_table(results))
    print(f"wrote {path}")
    print(f"wrote {png}")
    if args.rrd:
        print(f"wrote {args.rrd}")
    return 0


def cmd_leaderboard(args) -> int:
    from mjdrive.evaluate import leaderboard

    print(leaderboard(args.results))
    return 0


def cmd_view(args) -> int:
    from mjdrive.dataset import DemoDataset
    from mjdrive.tasks import _network
    from mjdrive.route import ROUTES
    from mjdrive.viz import RerunLogger

    ds = DemoDataset(args.dataset)
    if not 0 <= args.episode < ds.n_episodes:
        raise ValueError(f"episode {args.episode} out of range: the dataset has {ds.n_episodes} episodes")
    net = _network("town01")
    logger = _logger(args) or RerunLogger(spawn=True)
    start, n = int(ds.episode_start[args.episode]), int(ds.episode_length[args.episode])
    idx = list(range(start, start + n))
    obs, actions = ds.get(idx)
    poses = ds.f["poses"][start:start + n]
    logger.name = f"demo_{args.episode}"
    logger.prefix = f"world/{logger.name}"
    logger.log_town(net)
    if ds.task in ROUTES:
        logger.log_route(logger.prefix, ROUTES[ds.task](net))
    logger.rec.log(f"{logger.prefix}/car", logger.rr.Boxes3D(half_sizes=[[2.25, 0.88, 0.7]], centers=[[0, 0, 0.7]],
                                                            colors=(200, 30, 30), fill_mode="solid"), static=True)
    logger._trajectory = []
    for k in range(n):
        logger.log_frame(k, 0.1 * k, poses[k, :2], poses[k, 2], obs["cameras"][k] if "cameras" in obs else None,
                         {"speed": obs["speed"][k, 0], "steer": actions[k, 0], "throttle": actions[k, 1]})
    logger.end_episode()
    logger.close()
    print(f"replayed episode {args.episode} of {args.dataset} ({n} steps) -> {args.rrd or 'viewer'}")
    return 0


def _rerun_args(p):
    p.add_argument("--rrd", help="write a rerun recording to this file")
    p.add_argument("--spawn", action="store_true", help="open a rerun viewer")
    p.add_argument("--connect", help="send to a running viewer at this gRPC url")


def add_more_subcommands(sub) -> None:
    p = sub.add_parser("evaluate", help="leaderboard-style evaluation of an agent")
    p.add_argument("--agent", required=True, help="'expert', a .pt checkpoint or a Python file with an agent class")
    p.add_argument("--task", nargs="+", default=["short_route"])
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")
    p.add_argument("--protocol", choices=["leaderboard", "paper"], default="leaderboard",
                   help="leaderboard: CARLA rules, drive on after collisions/invasions; paper: end at the first")
    p.add_argument("--out", required=True)
    _rerun_args(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("leaderboard", help="merge results into one markdown table")
    p.add_argument("results", nargs="+", help="results.json files or folders holding one")
    p.set_defaults(func=cmd_leaderboard)

    p = sub.add_parser("view", help="replay a recorded demonstration into rerun")
    p.add_argument("dataset")
    p.add_argument("--episode", type=int, default=0)
    _rerun_args(p)
    p.set_defaults(func=cmd_view)
