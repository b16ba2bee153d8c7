"""`mjdrive reproduce TASK --out DIR`: the paper's experiment (mjdrive/bench/reproduce.py) as a
command, one option per ReproduceConfig field."""

from __future__ import annotations

import time
from pathlib import Path

from mjdrive.bench.reproduce_plan import DEMO_PROTOCOLS, METHODS, TASKS, ReproduceConfig
from mjdrive.cli.config import add_config_arguments, config_from_args, field_docs
from mjdrive.cli.output import report_written


def add_parser(sub) -> None:
    """`mjdrive reproduce TASK --out DIR ...`, one option per ReproduceConfig field."""
    from mjdrive.agents.gail import CRITIC_INPUTS, RECIPES

    p = sub.add_parser("reproduce", help="the paper's experiment on one route: BC, GAIL, BC-GAIL over seeds, "
                       "report and figures (resumable)",
                       description="Run, or continue, the paper's experiment; DIR/report.md holds the result.")
    p.add_argument("task", choices=TASKS, help=field_docs(ReproduceConfig)["task"])
    add_config_arguments(p, ReproduceConfig, skip=("task",),
                         choices={"methods": METHODS, "preset": ("fast", "paper"), "demo_protocol": tuple(DEMO_PROTOCOLS),
                                  "critic_input": CRITIC_INPUTS, "recipe": tuple(RECIPES)})
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("compare", help="`mjdrive reproduce` folders of one route side by side (e.g. the paper's and "
                       "DART's demonstration protocols)",
                       description="The paper's table and the leaderboard scores of several `mjdrive reproduce` "
                       "folders, one column group per folder named by its demonstration protocol, read from each "
                       "DIR/results.json; a bar chart beside it.")
    p.add_argument("folders", nargs="+", metavar="DIR", help="`mjdrive reproduce` folders (at least two, one route)")
    p.add_argument("--out", required=True, help="the markdown file to write (FILE.md; FILE.png beside it)")
    p.set_defaults(func=cmd_compare)


def cmd_reproduce(args) -> int:
    config = config_from_args(ReproduceConfig, args)
    start = time.perf_counter()
    from mjdrive.bench.reproduce import reproduce

    results = reproduce(config)
    out = Path(config.out)
    promised = [out / n for n in ("results.json", "report.md", "curves.png")]
    if any(m in results["methods"] for m in ("gail", "bcgail")):
        promised += [out / "trajectories.png", out / "trajectories.rrd"]
    print(f"done in {(time.perf_counter() - start) / 60:.1f} min ({results['total_time_s'] / 60:.1f} min over all sittings)")
    from mjdrive.bench.reproduce_report import main_table

    print("\n".join(main_table(results)))
    return report_written(promised)


def cmd_compare(args) -> int:
    from mjdrive.bench.reproduce_compare import compare

    written, table = compare(args.folders, args.out)
    print("\n".join(table))
    return report_written(written)
