"""Subcommands beyond the world itself: recording, evaluation, leaderboards, replays."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from mjdrive.cli.arg_types import camera_dim, nonneg_float, nonneg_int, positive_float, positive_int
from mjdrive.cli.output import wrote
from mjdrive.utils.errors import UsageError


def cmd_record(args) -> int:
    from mjdrive.utils.atomic import check_output_file
    from mjdrive.data.dataset import record

    check_output_file(args.out)
    summary = record(args.task, args.episodes, args.out, seed=args.seed, camera_size=(args.width, args.height),
                     cameras=not args.no_cameras, steer_noise=args.noise, codec=args.codec, quality=args.quality,
                     speed_pid=args.speed_pid)
    print(f"recorded {summary['episodes']} episodes, {summary['samples']} samples, "
          f"{summary['size_mb']} MB, {summary['infractions']} infractions -> {summary['path']}")
    if summary["infractions"]:
        print("warning: the expert made infractions; these episodes are poor demonstrations")
        return 1
    return 0


def _task_names():
    from mjdrive.tasks import TASK_NAMES  # cheap: dm_control's engine is not imported

    return TASK_NAMES


def add_subcommands(sub) -> None:
    p = sub.add_parser("record", help="record expert demonstrations to an HDF5 dataset")
    p.add_argument("--task", default="short_route", choices=_task_names(), help="the task [default: short_route]")
    p.add_argument("--episodes", type=positive_int, default=10, help="episodes to record [default: 10]")
    p.add_argument("--out", required=True, help="the HDF5 file to write (not a folder)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="episode k uses expert noise seed SEED+k")
    p.add_argument("--width", type=camera_dim, default=256, help="camera image width [default: 256]")
    p.add_argument("--height", type=camera_dim, default=144, help="camera image height [default: 144]")
    p.add_argument("--noise", type=nonneg_float, default=0.01, help="std of the expert's steering noise")
    p.add_argument("--no-cameras", action="store_true", help="state only (no images)")
    p.add_argument("--speed-pid", type=nonneg_float, nargs=3, metavar=("KP", "KI", "KD"), default=None,
                   help="the expert's throttle PID gains [default: 0.5 0.05 0]; KI 0 keeps the throttle labels "
                        "a function of what the policy sees (with executed --noise the integral winds up and "
                        "the labels at cruising speed rise: docs/reproduction/label_bias.py)")
    import argparse

    from mjdrive.data.dataset import DEFAULT_QUALITY

    def jpeg_quality(text: str) -> int:  # refused here, before the first episode is driven
        value = positive_int(text)
        if value > 95:
            raise argparse.ArgumentTypeError(f"{value} must be from 1 to 95 (Pillow's JPEG quality scale)")
        return value

    p.add_argument("--codec", choices=("jpeg", "zstd"), default=None,
                   help="how camera images are stored: jpeg (lossy, ~19 KB a sample at 256x144) or zstd "
                        "(lossless Zstandard, ~59 KB at 256x144, ~14 KB at 96x54) [default: jpeg from 256x144 "
                        "up, zstd below]")
    p.add_argument("--quality", type=jpeg_quality, default=DEFAULT_QUALITY,
                   help=f"JPEG quality, 1-95 (jpeg only) [default: {DEFAULT_QUALITY}]")
    p.set_defaults(func=cmd_record)
    add_more_subcommands(sub)
    add_train_subcommands(sub)
    add_demo_subcommand(sub)
    add_export_subcommand(sub)  # `mjdrive export --minari NAME`


def cmd_export(args) -> int:
    from mjdrive.data.export import export_minari

    summary = export_minari(args.dataset, args.minari)
    print(f"exported {summary['episodes']} episodes, {summary['steps']} steps of {args.dataset} to Minari "
          f"dataset {summary['name']}; open it with minari.load_dataset({summary['name']!r})")
    return 0


def add_export_subcommand(sub) -> None:
    p = sub.add_parser("export", help="export demonstrations to another format (Minari)")
    p.add_argument("--minari", required=True, metavar="NAME",
                   help="Minari dataset id to create, e.g. mjdrive/short_route-v0 (state only)")
    p.add_argument("--dataset", default="out/demo/data/short_route_fast.h5",
                   help="the mjdrive dataset file (default: the one `mjdrive demo` records)")
    p.set_defaults(func=cmd_export)


def _logger(args):
    if not (args.rrd or args.spawn or args.connect):
        return None
    from mjdrive.viz.rrd import RerunLogger

    return RerunLogger(rrd=args.rrd, spawn=args.spawn, connect=args.connect)


def cmd_evaluate(args) -> int:
    from mjdrive.utils.atomic import check_output_dir, check_output_file
    from mjdrive.bench.evaluate import AgentCallError, AgentError, check_tasks, evaluate, format_table, load_agent
    from mjdrive.tasks import road_network
    from mjdrive.viz.figures import error_map_png

    # every argument is checked before the first episode, so a typo in the last task name
    # does not cost the episodes of the first
    nocrash = args.protocol == "nocrash"
    if nocrash and args.task is not None:
        raise UsageError("--task cannot be used with --protocol nocrash: NoCrash drives its own tasks (held-out "
                         "random routes in town02 at three traffic levels); drop --task")
    tasks = None if nocrash else check_tasks(args.task or ["short_route"])
    out = check_output_dir(Path(args.out))
    if args.rrd:
        check_output_file(args.rrd, "--rrd")
    results_path = out / "results.json"
    if results_path.exists() and not args.resume:
        previous = _read_json(results_path)
        if previous is not None and not previous.get("complete", True):
            raise UsageError(f"{results_path} holds an incomplete run; continue it with --resume, "
                             f"or use another --out")
    agent = load_agent(args.agent, act_timeout=args.act_timeout, readout=args.readout)
    logger = _logger(args)
    try:
        if nocrash:
            from mjdrive.bench import nocrash as nc

            results = nc.nocrash(agent, episodes=args.episodes or nc.DEFAULT_EPISODES, seed=args.seed,
                                 stochastic=args.stochastic, logger=logger, out=out, resume=args.resume)
        else:
            results = evaluate(agent, tasks, episodes=args.episodes or 10, seed=args.seed,
                               stochastic=args.stochastic, logger=logger, protocol=args.protocol, out=out,
                               resume=args.resume, every_episode=args.every_episode)
    except (AgentCallError, AgentError) as exc:
        n = len(_read_json(results_path).get("episodes", [])) if results_path.exists() else 0
        print(f"mjdrive evaluate: error: {exc}", file=sys.stderr)
        print(f"kept {n} finished episode(s) in {results_path} (marked incomplete); traceback in "
              f"{out / 'error.log'}; fix the agent and rerun with --resume", file=sys.stderr)
        return 1
    finally:
        if logger is not None:
            logger.log_error_map()
            logger.close()
    if nocrash:
        # one colour per traffic level
        png = error_map_png(road_network(nc.TOWN), [dict(e, agent=e["level"]) for e in results["episodes"]],
                            out / "error_map.png", title=f"NoCrash in {nc.TOWN}: trajectories and infractions",
                            task=results["agent"])
        print(nc.format_table(results))
    else:
        png = error_map_png(road_network("town01"), [dict(e, agent=results["agent"]) for e in results["episodes"]],
                            out / "error_map.png", title="trajectories and infractions",
                            task=", ".join(results["tasks"]))
        print(format_table(results))
    wrote(results_path, png, *([args.rrd] if args.rrd else []))
    return 0


def _read_json(path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def cmd_leaderboard(args) -> int:
    from mjdrive.bench.leaderboard import leaderboard

    print(leaderboard(args.results))
    return 0


def cmd_view(args) -> int:
    from mjdrive.data.dataset import DemoDataset
    from mjdrive.tasks import road_network
    from mjdrive.rules.route import ROUTES
    from mjdrive.viz.rrd import RerunLogger

    ds = DemoDataset(args.dataset)
    if not 0 <= args.episode < ds.n_episodes:
        raise UsageError(f"episode {args.episode} out of range: the dataset has {ds.n_episodes} episodes")
    net = road_network("town01")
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
    p.add_argument("--task", nargs="+", default=None,
                   help=f"task(s) to drive: {', '.join(_task_names())} [default: short_route]; "
                        f"not with --protocol nocrash, which picks its own")
    p.add_argument("--episodes", type=positive_int, default=None,
                   help="episodes per task [default: 10]; with --protocol nocrash, routes per traffic level "
                        "[default: 20, each held-out route once; 40: each under both unseen lightings]")
    p.add_argument("--seed", type=nonneg_int, default=0, help="episode k uses seed SEED+k [default: 0]")
    p.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")
    p.add_argument("--every-episode", action="store_true",
                   help="drive all --episodes even where one stands for them: without this, a deterministic agent "
                        "(a checkpoint or the expert, without --stochastic) drives a fixed route with no traffic "
                        "and fixed lighting once, the same drive it would repeat (results.json run_once)")
    p.add_argument("--protocol", choices=["leaderboard", "paper", "nocrash"], default="leaderboard",
                   help="leaderboard: CARLA rules, drive on after collisions/invasions; paper: end at the first; "
                        "nocrash: CARLA's NoCrash, held-out routes in town02 under unseen lighting with empty, "
                        "regular (15) and dense (70) traffic, success rate per level (mjdrive/bench/nocrash.py)")
    p.add_argument("--out", required=True, help="folder for results.json, error_map.png (and error.log)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted or failed run in --out after its finished episodes")
    from mjdrive.bench.evaluate import DEFAULT_ACT_TIMEOUT, SETUP_TIMEOUT

    p.add_argument("--act-timeout", type=positive_float, default=DEFAULT_ACT_TIMEOUT,
                   help=f"seconds an agent file's act() or reset() may take before the run fails with a timeout "
                        f"(setup() and loading get at least {SETUP_TIMEOUT:g}) [default: {DEFAULT_ACT_TIMEOUT:g}]")
    from mjdrive.agents.options import READOUTS

    p.add_argument("--readout", choices=READOUTS, default=None,
                   help="a .pt agent's deterministic action: mean (the Gaussian's mean) or expected (the mean of "
                        "the clipped action its noise executes) [default: the one it was trained with]")
    _rerun_args(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("leaderboard", help="merge results into one markdown table")
    p.add_argument("results", nargs="+", help="results.json files or folders holding one")
    p.set_defaults(func=cmd_leaderboard)

    p = sub.add_parser("view", help="replay a recorded demonstration into rerun")
    p.add_argument("dataset")
    p.add_argument("--episode", type=nonneg_int, default=0, help="episode index in the dataset [default: 0]")
    _rerun_args(p)
    p.set_defaults(func=cmd_view)


def cmd_train(args) -> int:
    import dataclasses

    from mjdrive.agents.bc import PRESETS, BCConfig, train_bc
    from mjdrive.agents.device import resolve_device
    from mjdrive.utils.atomic import check_output_dir
    from mjdrive.cli.config import config_from_args

    check_output_dir(args.out)
    config = config_from_args(BCConfig, args, epochs=args.epochs or PRESETS[args.preset]["epochs"],
                              device=resolve_device(args.device))
    summary = train_bc(config)
    print(f"config: {json.dumps(dataclasses.asdict(config))}")
    print(f"best validation loss {summary['best_val_loss']:.4f}; {summary['samples_per_s']:.0f} samples/s")
    wrote(summary["best"], summary["log"], summary["curve"])
    return 0


def add_train_subcommands(sub) -> None:
    from mjdrive.agents.bc_config import PRESETS, BCConfig  # torch-free
    from mjdrive.cli.config import add_config_arguments

    p = sub.add_parser("train", help="train an agent from demonstrations")
    algo = p.add_subparsers(dest="algorithm", required=True)
    b = algo.add_parser("bc", help="behaviour cloning", description="Behaviour cloning; options from BCConfig.")
    add_config_arguments(b, BCConfig, required=("dataset", "out"), defaults={
        "epochs": (0, "0, the preset's: " + ", ".join(f"{k} {v['epochs']}" for k, v in PRESETS.items()))},
        types={"batch_size": positive_int, "hidden": positive_int, "lr": positive_float})
    b.add_argument("--preset", choices=tuple(PRESETS), default="fast",
                   help="fast: 96x54 cameras, minutes on a CPU; paper: 256x144 (record the dataset to match); "
                        "sets the default epochs [default: fast]")
    b.set_defaults(func=cmd_train)

    from mjdrive.cli.train_commands import add_rl_parsers  # ppo, gail, bcgail

    add_rl_parsers(algo)


def cmd_demo(args) -> int:
    from mjdrive.bench.demo import run_demo

    run_demo(args.out, episodes=args.episodes, eval_episodes=args.eval_episodes, epochs=args.epochs or None,
             seed=args.seed)
    return 0


def add_demo_subcommand(sub) -> None:
    p = sub.add_parser("demo", help="record, train BC, evaluate expert and BC on the short route (the main job)")
    p.add_argument("--out", default="out/demo", help="folder for everything the demo writes [default: out/demo]")
    p.add_argument("--episodes", type=positive_int, default=10, help="expert demonstrations to record")
    p.add_argument("--eval-episodes", type=positive_int, default=10, help="evaluation episodes per agent [default: 10]")
    p.add_argument("--epochs", type=nonneg_int, default=0, help="BC epochs (0: the fast preset's 40)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="seed of the recording, BC and the evaluation [default: 0]")
    p.set_defaults(func=cmd_demo)
