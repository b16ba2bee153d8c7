"""`mjdrive train ppo|gail|bcgail`: the reinforcement and adversarial imitation learners.

The options are generated from the learners' config dataclasses: one flag per field, its help
line from the field's docstring, its default from the dataclass (the paper's Table I, or the
imitators' --recipe). The
configs are torch-free, so `mjdrive --help` does not import torch.
"""

from __future__ import annotations

from pathlib import Path

from mjdrive.utils import atomic
from mjdrive.cli.arg_types import probability
from mjdrive.cli.config import add_config_arguments, config_from_args
from mjdrive.cli.output import report_written

DEFAULTS = {  # where the defaults come from, for each learner's --help
    "ppo": "Defaults: SB3's PPO settings where Table I's did not learn (each option says which).",
    "gail": "Defaults: the paper's Table I with the cameras; with --preset state the recipe measured here "
            "(--recipe sb3-annealed).",
    "bcgail": "Defaults: the authors' alpha; with the cameras Table I's PPO with an annealed learned std and lr, "
              "measured here (--recipe paper-annealed); with --preset state Table I's (--recipe paper).",
}
HELP = {
    "ppo": "PPO on the task's dense reward (points crossed): a baseline and a check of PPO",
    "gail": "GAIL: PPO on the reward of a Wasserstein critic trained against the demonstrations",
    "bcgail": "BC-GAIL: GAIL with an alpha-weighted behaviour-cloning term, alpha decaying per update",
}
IMITATORS = ("gail", "bcgail")  # the learners that read demonstrations


def _configs() -> dict:
    from mjdrive.agents.bcgail import BCGAILConfig
    from mjdrive.agents.gail import GAILConfig
    from mjdrive.agents.ppo import PPOConfig

    return {"ppo": PPOConfig, "gail": GAILConfig, "bcgail": BCGAILConfig}


def _choices() -> dict:
    from mjdrive.agents.gail import (CRITIC_ACTIONS, CRITIC_BOUNDS, CRITIC_INPUTS, CRITIC_PRECISIONS, EXPERT_SAMPLINGS,
                                     RECIPES, REWARD_KINDS)
    from mjdrive.agents.options import READOUTS, TARGET_ENCODINGS, VALUE_HEADS
    from mjdrive.agents.ppo import ADVANTAGE_NORMS, BACKENDS, COMPLETION_RESTARTS, EVAL_PROTOCOLS, PRESETS
    from mjdrive.tasks import TASK_NAMES

    return {"preset": tuple(PRESETS), "eval_protocol": EVAL_PROTOCOLS, "reward": REWARD_KINDS, "task": TASK_NAMES,
            "critic_bound": CRITIC_BOUNDS, "critic_actions": CRITIC_ACTIONS,
            "critic_input": CRITIC_INPUTS, "critic_precision": CRITIC_PRECISIONS,
            "critic_expert_sampling": EXPERT_SAMPLINGS, "target_encoding": TARGET_ENCODINGS,
            "value_head": VALUE_HEADS, "advantage_norm": ADVANTAGE_NORMS,
            "restart_after_completion": COMPLETION_RESTARTS, "readout": READOUTS, "backend": BACKENDS,
            "recipe": tuple(RECIPES)}


def check_demonstrations(config, allow_other_task: bool) -> None:
    """The dataset opened (and so verified) and its task compared with the run's, before the
    first actor starts."""
    from mjdrive.data.dataset import DemoDataset, check_task

    ds = DemoDataset(config.dataset)
    try:
        check_task(ds, config.task, allow_other_task)
    finally:
        ds.close()


def cmd_train_rl(args) -> int:
    from mjdrive.agents.learner import train

    cls = _configs()[args.algorithm]
    config = config_from_args(cls, args)
    config.resolved()  # every number checked before the first actor starts
    atomic.check_output_dir(config.out)
    if args.algorithm in IMITATORS:
        check_demonstrations(config, args.allow_other_task)
    summary = train(config)
    out = Path(config.out)
    promised = [out / "last.pt", out / "log.jsonl"]
    if config.eval_every and summary["updates"] >= config.eval_every:
        promised += [out / "best.pt", out / "curve.png", out / "train.rrd"]
    print(f"{summary['updates']} updates, {summary['interactions']} interactions in {summary['wall_time'] / 60:.1f} min; "
          f"best deterministic evaluation {summary['best_eval']}"
          + (f" (stopped there: --stop-score {config.stop_score:g})" if summary["stopped_at_score"] else ""))
    return report_written(promised)


def add_rl_parsers(algo) -> None:
    """Add the ppo, gail and bcgail parsers under `mjdrive train`."""
    for name, cls in _configs().items():
        p = algo.add_parser(name, help=HELP[name], description=f"{HELP[name]}. {DEFAULTS[name]}")
        add_config_arguments(p, cls, choices=_choices(), types={"route_start_share": probability})
        if name in IMITATORS:
            p.add_argument("--allow-other-task", action="store_true",
                           help="learn --task from demonstrations recorded on another task (refused without it)")
        p.set_defaults(func=cmd_train_rl, algorithm=name)
