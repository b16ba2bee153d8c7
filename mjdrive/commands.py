"""Subcommands beyond the world itself: recording, evaluation, leaderboards, replays."""

from __future__ import annotations

import json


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
    add_train_subcommands(sub)
    add_demo_subcommand(sub)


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
    logger.begin(f"demo_{args.episode}", net, ROUTES[ds.task](net) if ds.task in ROUTES else None)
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


def cmd_train(args) -> int:
    import dataclasses

    from mjdrive.agents.bc import PRESETS, BCConfig, train_bc

    preset = PRESETS[args.preset]
    config = BCConfig(dataset=args.dataset, out=args.out, epochs=args.epochs or preset["epochs"],
                      batch_size=args.batch_size, lr=args.lr, seed=args.seed, device=args.device)
    summary = train_bc(config)
    print(f"config: {json.dumps(dataclasses.asdict(config))}")
    print(f"best validation loss {summary['best_val_loss']:.4f}; {summary['samples_per_s']:.0f} samples/s")
    print(f"wrote {summary['best']}\nwrote {summary['log']}\nwrote {summary['curve']}")
    return 0


def add_train_subcommands(sub) -> None:
    p = sub.add_parser("train", help="train an agent from demonstrations")
    algo = p.add_subparsers(dest="algorithm", required=True)
    b = algo.add_parser("bc", help="behaviour cloning")
    b.add_argument("--dataset", required=True)
    b.add_argument("--out", required=True)
    b.add_argument("--preset", choices=["fast", "paper"], default="fast",
                   help="fast: 96x54 cameras, minutes on a CPU; paper: 256x144 (record the dataset to match)")
    b.add_argument("--epochs", type=int, default=0, help="0: the preset's")
    b.add_argument("--batch-size", type=int, default=128)
    b.add_argument("--lr", type=float, default=3e-4)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--device", default="cpu")
    b.set_defaults(func=cmd_train)

    from mjdrive.train_commands import add_rl_parsers  # ppo, gail, bcgail

    add_rl_parsers(algo)


def cmd_demo(args) -> int:
    from mjdrive.demo import run_demo

    run_demo(args.out, episodes=args.episodes, eval_episodes=args.eval_episodes, epochs=args.epochs or None,
             seed=args.seed)
    return 0


def add_demo_subcommand(sub) -> None:
    p = sub.add_parser("demo", help="record, train BC, evaluate expert and BC on the short route (the main job)")
    p.add_argument("--out", default="out/demo")
    p.add_argument("--episodes", type=int, default=10, help="expert demonstrations to record")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--epochs", type=int, default=0, help="BC epochs (0: the fast preset's 40)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_demo)
