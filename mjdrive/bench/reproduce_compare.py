"""`mjdrive compare DIR DIR ...`: `mjdrive reproduce` experiments of one route side by side.

The paper's demonstrations and DART's differ in what they hand BC (recovery data), so the
reproduction runs once per protocol, each in its own folder, and this puts the folders' tables in
one report: a column group per folder, named by its protocol. Every number is read from the
folders' results.json (either schema), none recomputed, so the comparison always agrees with the
reports it comes from. A results.json is another program's file: everything read from it is
checked first, and a problem is named with its field.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from mjdrive.bench.reproduce_plan import METHODS, SCHEMA
from mjdrive.bench.reproduce_report import (NAMES, _paper, budgets, critic_input_of, demo_protocol_of,
                                            first_full_route_cell, ms)
from mjdrive.utils import atomic
from mjdrive.utils.errors import MissingFileError, UsageError

SCHEMAS = ("mjdrive-reproduction/1", SCHEMA)  # the one before, and the one reproduce writes now
PROTOCOL_NAMES = {"paper": "paper protocol", "dart": "DART"}
KINDS = ("deterministic", "stochastic", "generalisation")
SCORES = ("paper_score", "route_completion", "driving_score")


# -- reading and checking --------------------------------------------------------------------------
class _Checker:
    """Type checks on one results.json, each failure a UsageError naming the file and the field."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, where: str, what: str):
        raise UsageError(f"{self.path}: {where} {what}; it was not written by `mjdrive reproduce` (or was edited): "
                         "run `mjdrive reproduce` on that folder again to rewrite it")

    def of(self, value, kind, where: str, what: str):
        if not isinstance(value, kind) or isinstance(value, bool):
            self.fail(where, f"should be {what}, got {value!r:.60}")
        return value

    def number(self, value, where: str, *, none: bool = False):
        if none and value is None:
            return None
        self.of(value, (int, float), where, "a number" + (" or null" if none else ""))
        if not math.isfinite(value):
            self.fail(where, f"is {value} (results.json is strict JSON: no NaN or Infinity)")
        return value

    def stat(self, value, where: str):
        self.of(value, dict, where, "an object {mean, std, n}")
        for key in ("mean", "std"):
            self.number(value.get(key), f"{where}.{key}")

    def results(self, results) -> dict:
        self.of(results, dict, "the file", "a JSON object")
        if results.get("schema") not in SCHEMAS:
            raise UsageError(f"{self.path} has schema {results.get('schema')!r:.60}, not one of {', '.join(SCHEMAS)}: "
                             "it was not written by `mjdrive reproduce`, or by a newer mjdrive")
        for key in ("task", "preset"):
            self.of(results.get(key), str, key, "a string")
        self.of(results.get("interactions"), int, "interactions", "an integer")
        for m, n in self.of(results.get("budgets", {}), dict, "budgets", "an object").items():
            self.of(n, int, f"budgets.{m}", "an integer")
        self.of(results.get("demo_protocol", "dart"), str, "demo_protocol", "a string")
        self.of(critic_input_of(results), str, "critic_input", "a string")
        self.number(results.get("demo_noise", 0.2), "demo_noise")
        paper = self.of(results.get("paper"), dict, "paper", "an object")
        if self.number(paper.get("max"), "paper.max") <= 0:
            self.fail("paper.max", "should be positive")
        for m, v in self.of(paper.get("deterministic"), dict, "paper.deterministic", "an object").items():
            if not isinstance(v, str):
                self.number(v, f"paper.deterministic.{m}", none=True)
        for k, run in enumerate(self.of(results.get("runs"), list, "runs", "a list")):
            self.of(run, dict, f"runs[{k}]", "an object")
        summary = self.of(results.get("summary"), dict, "summary", "an object")
        for m, s in summary.items():
            if m not in METHODS:
                self.fail(f"summary.{m}", f"is not a method of `mjdrive reproduce` ({', '.join(METHODS)})")
            self.method(self.of(s, dict, f"summary.{m}", "an object"), f"summary.{m}")
        return results

    def method(self, s: dict, at: str):
        self.of(s.get("runs_finished"), int, f"{at}.runs_finished", "an integer")
        for kind in KINDS:
            g = s.get(kind)
            if g is None:
                continue
            self.of(g, dict, f"{at}.{kind}", "an object or null")
            for score in SCORES:
                self.stat(g.get(score), f"{at}.{kind}.{score}")
        f = self.of(s.get("first_full_route"), dict, f"{at}.first_full_route", "an object")
        for key in ("reached", "of"):
            self.of(f.get(key), int, f"{at}.first_full_route.{key}", "an integer")
        if f["reached"]:
            for key in ("interactions", "wall_time_s"):
                self.stat(f.get(key), f"{at}.first_full_route.{key}")


def load_experiment(folder) -> dict:
    """DIR/results.json of a `mjdrive reproduce` folder, checked for everything the comparison reads."""
    folder = Path(folder)
    if not folder.exists():
        raise MissingFileError(f"{folder} does not exist; give the folder an `mjdrive reproduce ... --out` wrote")
    if not folder.is_dir():
        raise UsageError(f"{folder} is a file, not a folder; give the `mjdrive reproduce` folder that holds "
                         "results.json")
    path = folder / "results.json"
    if not path.is_file():
        raise MissingFileError(f"{path} does not exist: {folder} is not a `mjdrive reproduce` folder with a report "
                               f"(on one whose runs are still going, `mjdrive reproduce TASK --out {folder} "
                               "--no-train` writes an interim one)")
    try:
        results = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"{path} cannot be read as JSON ({exc}); run `mjdrive reproduce` there again to "
                         "rewrite it") from exc
    return _Checker(path).results(results)


def check_out(out, folders) -> Path:
    """--out: a new or replaceable markdown file (and its .png), outside the folders compared."""
    out = Path(out)
    if out.suffix != ".md":
        raise UsageError(f"--out {out}: give a markdown file name ending in .md (the figure goes beside it as .png)")
    for path in (out, out.with_suffix(".png")):
        atomic.check_output_file(path)
    inside = next((f for f in folders if f.resolve() in (out.resolve().parent, *out.resolve().parent.parents)), None)
    if inside is not None:
        raise UsageError(f"--out {out} is inside {inside}, one of the folders compared, whose own files "
                         "(report.md, curves.png) it could replace; write the comparison elsewhere")
    return out


# -- the tables ------------------------------------------------------------------------------------
def labels(experiments: list[tuple[Path, dict]]) -> list[str]:
    """One column label per experiment: its protocol and noise, the preset and the critic's input where
    those differ, and where two would read the same, the folder (its name, or the path given if names
    repeat too)."""
    presets = {r["preset"] for _, r in experiments}
    critics = {critic_input_of(r) for _, r in experiments}
    out = []
    for _, r in experiments:
        protocol, noise = demo_protocol_of(r)
        text = f"{PROTOCOL_NAMES.get(protocol, protocol)} ({noise:g})"
        text = f"{text}, {r['preset']}" if len(presets) > 1 else text
        out.append(f"{text}, {critic_input_of(r)} critic" if len(critics) > 1 else text)
    names = [folder.name for folder, _ in experiments]
    return [f"{text} [{folder.name if names.count(folder.name) == 1 else folder}]" if out.count(text) > 1 else text
            for (folder, _), text in zip(experiments, out)]


def methods_of(experiments) -> list[str]:
    return [m for m in METHODS if any(m in r["summary"] for _, r in experiments)]


def _absent(r: dict, m: str) -> str | None:
    """Why a method has no numbers in an experiment (None when it has some)."""
    if m not in r["summary"]:
        return "not run"
    return "no finished run" if not r["summary"][m]["runs_finished"] else None


def _score(summary: dict, kind: str) -> str:
    s = summary.get(kind)
    return ms(s and s["paper_score"])


def scores_table(experiments, names: list[str]) -> list[str]:
    """The paper's table, once per experiment: deterministic, stochastic, the first full route."""
    paper = experiments[0][1]["paper"]
    mx = paper["max"]
    head = [f"method | paper: det. / {mx:g}"] + [f"{n}: det. | {n}: stoch. | {n}: first full route" for n in names]
    rows = ["| " + " | ".join(head) + " |", "| --- | ---: |" + " ---: | ---: | --- |" * len(names)]
    for m in methods_of(experiments):
        cells = [NAMES[m], _paper(paper["deterministic"].get(m))]
        for _, r in experiments:
            why = _absent(r, m)
            s = r["summary"].get(m)
            cells += [why] * 3 if why else [_score(s, "deterministic"), _score(s, "stochastic"),
                                            first_full_route_cell(r, m)]
        rows.append("| " + " | ".join(cells) + " |")
    return rows


def leaderboard_table(experiments, names: list[str]) -> list[str]:
    """CARLA's route completion and driving score per experiment, each policy and the held-out routes."""
    head = ["method | policy"] + [f"{n}: route completion % | {n}: driving score" for n in names]
    rows = ["| " + " | ".join(head) + " |", "| --- | --- |" + " ---: | ---: |" * len(names)]
    for m in methods_of(experiments):
        for kind in KINDS:
            if not any((r["summary"].get(m) or {}).get(kind) for _, r in experiments):
                continue
            cells = [NAMES[m], kind if kind != "generalisation" else "held-out random routes"]
            for _, r in experiments:
                g = r["summary"].get(m, {}).get(kind)
                why = _absent(r, m)
                cells += [why] * 2 if why else [ms(g and g["route_completion"]), ms(g and g["driving_score"])]
            rows.append("| " + " | ".join(cells) + " |")
    return rows


def experiment_lines(experiments, names: list[str]) -> list[str]:
    lines = []
    for (folder, r), n in zip(experiments, names):
        done = sum(bool(run.get("finished")) for run in r["runs"])
        state = "complete" if r.get("complete") is True else f"interim: {done} of {len(r['runs'])} runs finished"
        seeds = r.get("seeds") if isinstance(r.get("seeds"), int) else "?"
        budget = "".join(f"{NAMES.get(m, m)} budget {b:,} interactions, " for m, b in budgets(r).items())
        lines.append(f"- **{n}**: `{folder}` ({r['preset']} preset, {seeds} seed(s), {budget}"
                     f"commit `{r.get('git_commit') or 'unknown'}`, "
                     f"schema `{r['schema']}`; {state})")
    return lines


def compare(folders, out) -> tuple[list[Path], list[str]]:
    """OUT (markdown) and OUT with .png: the experiments' tables side by side and their scores as bars.
    Every argument and file is checked before anything is written. Returns the files written and the
    paper's table (for the command to print)."""
    folders = [Path(f) for f in folders]
    if len(folders) < 2:
        raise UsageError("give at least two `mjdrive reproduce` folders to compare")
    if len({f.resolve() for f in folders}) < len(folders):
        raise UsageError("a folder is named twice; give each experiment once")
    out = check_out(out, folders)
    experiments = [(f, load_experiment(f)) for f in folders]
    tasks = {r["task"] for _, r in experiments}
    if len(tasks) > 1:
        raise UsageError("the folders hold different routes (" + ", ".join(f"{f}: {r['task']}" for f, r in experiments)
                         + "); compare experiments of one route")
    names = labels(experiments)
    task = experiments[0][1]["task"]
    table = scores_table(experiments, names)
    lines = [f"# {task}: experiments side by side", "",
             "Each column group is one `mjdrive reproduce` folder, named by how its demonstrations were recorded "
             "(the expert's steering noise; the label is always the clean action). The paper's expert drove "
             "with 0.01 noise; DART's 0.2 hands BC recovery data the paper's BC lacked. Every number comes from "
             "the folder's results.json (its report.md has the runs behind it): scores are the paper's, mean ± "
             "std over seeds and episodes of the final policies from the route start; – where a folder has none.",
             "", *experiment_lines(experiments, names), "",
             "## The paper's table", "", *table, "",
             "## Leaderboard scores (CARLA's rules)", "", *leaderboard_table(experiments, names), "",
             f"![scores]({out.with_suffix('.png').name})", ""]
    png = scores_png(experiments, names, out.with_suffix(".png"))
    return [atomic.write_text(out, "\n".join(lines)), png], table


# -- the figure ------------------------------------------------------------------------------------
def scores_png(experiments, names: list[str], path: Path) -> Path:
    """Each method's deterministic and stochastic paper score per experiment (mean ± std over
    seeds and episodes), the paper's reported deterministic figure as a black line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from mjdrive.viz.figures import save_figure, styled_axes

    methods = methods_of(experiments)
    paper = experiments[0][1]["paper"]
    fig, ax = plt.subplots(figsize=(7.5, 4.2 + 0.2 * (len(experiments) + 2)), dpi=100)
    width = 0.8 / (2 * len(experiments))
    colours = plt.get_cmap("tab10")
    for k, (_, r) in enumerate(experiments):
        for j, kind in enumerate(("deterministic", "stochastic")):
            x = np.arange(len(methods)) - 0.4 + width * (2 * k + j + 0.5)
            for i, m in enumerate(methods):
                s = (r["summary"].get(m) or {}).get(kind)
                why = _absent(r, m) or (None if s else "none")
                if why:  # a gap says why, so that it does not read as a score of 0
                    ax.text(x[i], 1, why, rotation=90, ha="center", va="bottom", fontsize=7, color="0.4")
                    continue
                ax.bar(x[i], s["paper_score"]["mean"], width, yerr=s["paper_score"]["std"], capsize=2,
                       color=colours(k), alpha=1.0 if j == 0 else 0.45, hatch="" if j == 0 else "//", zorder=3)
    for i, m in enumerate(methods):
        reported = paper["deterministic"].get(m)
        if isinstance(reported, (int, float)):
            ax.hlines(reported, i - 0.42, i + 0.42, colors="k", lw=1.5, zorder=4)
    ax.set_xticks(range(len(methods)), [NAMES[m] for m in methods])
    ax.set_ylim(0, paper["max"] * 1.15)
    styled_axes(ax, "final policies from the route start (black: the paper's deterministic score)", "",
                f"paper score / {paper['max']:g}", task=experiments[0][1]["task"], legend=False)
    # the colour names the experiment; solid bars are deterministic, hatched ones stochastic
    from matplotlib.patches import Patch

    legend = [Patch(color=colours(k), label=name) for k, name in enumerate(names)]
    legend += [Patch(facecolor="0.5", label="deterministic"),
               Patch(facecolor="0.5", alpha=0.45, hatch="//", label="stochastic")]
    ax.legend(handles=legend, fontsize=8, ncol=1, loc="upper left", bbox_to_anchor=(0, -0.08), frameon=False)
    fig.tight_layout()
    return save_figure(fig, path)
