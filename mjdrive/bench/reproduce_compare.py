"""`mjdrive compare DIR DIR ...`: `mjdrive reproduce` experiments of one route side by side.

The paper's demonstrations and DART's differ in what they hand BC (recovery data), so the
reproduction runs once per protocol, each in its own folder, and this puts the folders' tables in
one report: a column group per folder, named by its protocol. Every number is read from the
folders' results.json (either schema), none recomputed, so the comparison always agrees with the
reports it comes from.
"""

from __future__ import annotations

import json
from pathlib import Path

from mjdrive.bench.reproduce_plan import METHODS
from mjdrive.bench.reproduce_report import NAMES, _paper, demo_protocol_of, first_full_route_cell, ms
from mjdrive.utils import atomic
from mjdrive.utils.errors import MissingFileError, UsageError

SCHEMAS = ("mjdrive-reproduction/1", "mjdrive-reproduction/2")
PROTOCOL_NAMES = {"paper": "paper protocol", "dart": "DART"}
# what a results.json must hold for its tables, and the type each has
REQUIRED = {"task": str, "preset": str, "summary": dict, "paper": dict, "runs": list, "interactions": int}


def load_experiment(folder) -> dict:
    """DIR/results.json of a `mjdrive reproduce` folder, checked for what the comparison reads."""
    path = Path(folder) / "results.json"
    if not path.is_file():
        raise MissingFileError(f"{path} does not exist: {folder} is not a `mjdrive reproduce` folder with a report "
                               f"(`mjdrive reproduce TASK --out {folder} --no-train` writes an interim one)")
    try:
        results = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"{path} cannot be read as JSON ({exc}); run `mjdrive reproduce` there again to "
                         "rewrite it") from exc
    schema = results.get("schema") if isinstance(results, dict) else None
    if schema not in SCHEMAS:
        raise UsageError(f"{path} has schema {schema!r}, not one of {', '.join(SCHEMAS)}: it was not written "
                         "by `mjdrive reproduce`, or by a newer mjdrive")
    bad = [k for k, kind in REQUIRED.items() if not isinstance(results.get(k), kind)]
    if bad:
        raise UsageError(f"{path} lacks {', '.join(bad)} (or has the wrong type there); run `mjdrive reproduce` "
                         "there again to rewrite it")
    return results


def labels(experiments: list[tuple[Path, dict]]) -> list[str]:
    """One column label per experiment: its protocol and noise, the preset where presets differ, the
    folder's name where two would read the same."""
    presets = {r["preset"] for _, r in experiments}
    out = []
    for _, r in experiments:
        protocol, noise = demo_protocol_of(r)
        text = f"{PROTOCOL_NAMES.get(protocol, protocol)} ({noise:g})"
        out.append(f"{text}, {r['preset']}" if len(presets) > 1 else text)
    return [f"{text} [{folder.name}]" if out.count(text) > 1 else text
            for (folder, _), text in zip(experiments, out)]


def methods_of(experiments) -> list[str]:
    return [m for m in METHODS if any(m in r["summary"] for _, r in experiments)]


def _score(summary: dict | None, kind: str) -> str:
    s = summary and summary.get(kind)
    return ms(s and s["paper_score"])


def scores_table(experiments, names: list[str]) -> list[str]:
    """The paper's table, once per experiment: deterministic, stochastic, the first full route."""
    paper = experiments[0][1]["paper"]
    mx = paper["max"]
    head = [f"method | paper: deterministic / {mx}"] + [
        f"{n}: deterministic | {n}: stochastic | {n}: first full route (runs, interactions, wall-clock)" for n in names]
    rows = ["| " + " | ".join(head) + " |", "| --- | ---: |" + " ---: | ---: | --- |" * len(names)]
    for m in methods_of(experiments):
        cells = [NAMES[m], _paper(paper["deterministic"].get(m))]
        for _, r in experiments:
            if m not in r["summary"]:
                cells += ["not run"] * 3
                continue
            s = r["summary"][m]
            cells += [_score(s, "deterministic"), _score(s, "stochastic"), first_full_route_cell(r, m)]
        rows.append("| " + " | ".join(cells) + " |")
    return rows


def leaderboard_table(experiments, names: list[str]) -> list[str]:
    """CARLA's route completion and driving score per experiment, deterministic and stochastic."""
    head = ["method | policy"] + [f"{n}: route completion % | {n}: driving score" for n in names]
    rows = ["| " + " | ".join(head) + " |", "| --- | --- |" + " ---: | ---: |" * len(names)]
    for m in methods_of(experiments):
        for kind in ("deterministic", "stochastic", "generalisation"):
            cells, seen = [NAMES[m], kind if kind != "generalisation" else "held-out random routes"], False
            for _, r in experiments:
                g = r["summary"].get(m, {}).get(kind)
                seen |= bool(g)
                cells += [ms(g and g["route_completion"]), ms(g and g["driving_score"])]
            if seen:
                rows.append("| " + " | ".join(cells) + " |")
    return rows


def experiment_lines(experiments, names: list[str]) -> list[str]:
    lines = []
    for (folder, r), n in zip(experiments, names):
        done = sum(run.get("finished", False) for run in r["runs"])
        state = "complete" if r.get("complete") else f"interim: {done} of {len(r['runs'])} runs finished"
        commit = r.get("git_commit") or "unknown"
        lines.append(f"- **{n}**: `{folder}` ({r['preset']} preset, {r.get('seeds', '?')} seed(s), GAIL / BC-GAIL "
                     f"budget {r['interactions']:,} interactions, commit `{commit}`, schema `{r['schema']}`; {state})")
    return lines


def compare(folders, out) -> list[Path]:
    """OUT (markdown) and OUT with .png: the experiments' tables side by side and their scores as bars."""
    out = Path(out)
    if out.suffix != ".md":
        raise UsageError(f"--out {out}: give a markdown file name ending in .md (the figure goes beside it as .png)")
    folders = [Path(f) for f in folders]
    if len(folders) < 2:
        raise UsageError("give at least two `mjdrive reproduce` folders to compare")
    if len({f.resolve() for f in folders}) < len(folders):
        raise UsageError("a folder is named twice; give each experiment once")
    experiments = [(f, load_experiment(f)) for f in folders]
    tasks = {r["task"] for _, r in experiments}
    if len(tasks) > 1:
        raise UsageError("the folders hold different routes (" + ", ".join(f"{f}: {r['task']}" for f, r in experiments)
                         + "); compare experiments of one route")
    names = labels(experiments)
    task = experiments[0][1]["task"]
    png = scores_png(experiments, names, out.with_suffix(".png"))
    lines = [f"# {task}: experiments side by side", "",
             "Each column group is one `mjdrive reproduce` folder, named by how its demonstrations were recorded "
             "(the expert's steering noise; the label is always the clean action). The paper's expert drove "
             "with 0.01 noise; DART's 0.2 hands BC recovery data the paper's BC lacked. Every number comes from "
             "the folder's results.json (its report.md has the runs behind it); – where a folder has none.", "",
             *experiment_lines(experiments, names), "",
             "## The paper's table", "", *scores_table(experiments, names), "",
             "## Leaderboard scores (CARLA's rules)", "", *leaderboard_table(experiments, names), "",
             f"![scores]({png.name})", ""]
    return [atomic.write_text(out, "\n".join(lines)), png]


def scores_png(experiments, names: list[str], path: Path) -> Path:
    """Each method's deterministic and stochastic paper score per experiment (mean ± std over
    seeds and episodes), the paper's reported figure as a black line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from mjdrive.viz.figures import save_figure, styled_axes

    methods = methods_of(experiments)
    paper = experiments[0][1]["paper"]
    fig, ax = plt.subplots(figsize=(7.5, 3.6 + 0.25 * len(experiments) * 2), dpi=100)
    width = 0.8 / (2 * len(experiments))
    colours = plt.get_cmap("tab10")
    for k, ((_, r), name) in enumerate(zip(experiments, names)):
        for j, kind in enumerate(("deterministic", "stochastic")):
            stats = [(r["summary"].get(m) or {}).get(kind) for m in methods]
            mean = [s["paper_score"]["mean"] if s else np.nan for s in stats]
            std = [s["paper_score"]["std"] if s else 0.0 for s in stats]
            x = np.arange(len(methods)) - 0.4 + width * (2 * k + j + 0.5)
            ax.bar(x, mean, width, yerr=std, capsize=2, color=colours(k), alpha=1.0 if j == 0 else 0.45,
                   hatch="" if j == 0 else "//", label=f"{name}: {kind}", zorder=3)
    for i, m in enumerate(methods):
        reported = paper["deterministic"].get(m)
        if reported is not None:
            ax.hlines(reported, i - 0.42, i + 0.42, colors="k", lw=1.5, zorder=4,
                      label="paper: deterministic" if i == 0 else None)
    ax.set_xticks(range(len(methods)), [NAMES[m] for m in methods])
    ax.set_ylim(0, paper["max"] * 1.15)
    styled_axes(ax, "final policies from the route start", "", f"paper score / {paper['max']}",
                task=experiments[0][1]["task"], legend=False)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, frameon=False)
    fig.tight_layout()
    return save_figure(fig, path)
