"""What `mjdrive reproduce` leaves to read: results.json, report.md, curves.png, trajectories.png/.rrd.

Everything in report.md is formatted from results.json's numbers, so the two always agree.
Scores are pooled over seeds and evaluation episodes (mean ± std of every episode's score);
infractions per km are the pooled count over the pooled kilometres driven.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import mjdrive
from mjdrive.bench.reproduce_plan import SCHEMA, run_dir, stage_key
from mjdrive.utils import atomic

NAMES = {"bc": "BC", "gail": "GAIL", "bcgail": "BC-GAIL"}
# The paper's reported figures (its text, Table/Figures 5-6, and its source's comments on wall-clock,
# three machines: two with five CARLA servers each and a GPU learner). None: not reported.
PAPER = {
    "short_route": {"max": 80, "deterministic": {"bc": 78.3, "gail": 80.0, "bcgail": 80.0},
                    "stochastic": {"bc": None, "gail": None, "bcgail": None},
                    "first_full_route_interactions": {"bc": None, "gail": None, "bcgail": None},
                    "wall_clock": {"bc": None, "gail": "~3 h", "bcgail": "~1.5 h"}},
    "long_route": {"max": 760, "deterministic": {"bc": 173.6, "gail": 760.0, "bcgail": 760.0},
                   "stochastic": {"bc": None, "gail": "500-700 after 1.5M", "bcgail": "500-700 after 1.5M"},
                   "first_full_route_interactions": {"bc": None, "gail": None, "bcgail": "~1.5M (curves)"},
                   "wall_clock": {"bc": None, "gail": "~30 h", "bcgail": "~15 h"}},
}
METRICS = ("paper_score", "route_completion", "infraction_penalty", "driving_score")


# -- numbers ---------------------------------------------------------------------------------------
def demo_protocol_of(results: dict) -> tuple[str, float]:
    """The protocol and steering noise the demonstrations were recorded with (a results.json from
    before the setting: dart, 0.2)."""
    return results.get("demo_protocol", "dart"), results.get("demo_noise", 0.2)


def critic_input_of(results: dict) -> str:
    """What the GAIL / BC-GAIL critic saw (a results.json from before the setting: the cameras)."""
    return results.get("critic_input", "cameras")


def _critic_input(results: dict) -> str:
    """What the GAIL / BC-GAIL critic saw, in words."""
    return {"cameras": "the cameras (the paper)", "measurements": "the policy's measurements (beyond the paper)"}.get(
        critic_input_of(results), "privileged state (beyond the paper)")


def _demo_protocol(results: dict) -> str:
    """How the demonstrations were recorded, in words."""
    protocol, noise = demo_protocol_of(results)
    how = "as the paper's expert drove" if protocol == "paper" else "DART: recovery data the paper's BC lacked"
    return f"{protocol} protocol: the expert steered with {noise:g}·N(0, 1) noise, clean labels; {how}"


def _stat(values) -> dict:
    v = np.asarray(list(values), dtype=float)
    return {"mean": round(float(v.mean()), 2), "std": round(float(v.std()), 2), "n": int(len(v))} if len(v) else None


def pooled(evaluations: list[dict]) -> dict | None:
    """Scores over the episodes of several results files (one per seed), and the spread of the
    per-seed means."""
    episodes = [e for r in evaluations for e in r["episodes"]]
    if not episodes:
        return None
    out = {m: _stat(e[m] for e in episodes) for m in METRICS}
    out["paper_score_max"] = _stat(e["paper_score_max"] for e in episodes)  # routes differ in length
    out["paper_score_seed_means"] = [round(float(np.mean([e["paper_score"] for e in r["episodes"]])), 2)
                                     for r in evaluations if r["episodes"]]
    km = sum(e.get("km_completed", 0.0) for e in episodes)
    n_inf = sum(len(e["infractions"]) for e in episodes)
    out["infractions"] = n_inf
    out["km_completed"] = round(km, 4)
    out["infractions_per_km"] = round(n_inf / km, 3) if km > 0 else None
    return out


def read_log(run: Path) -> list[dict]:
    from mjdrive.utils.atomic import read_jsonl

    return read_jsonl(run / "log.jsonl")


def first_full_route(log: list[dict], maximum: int) -> dict | None:
    """The first deterministic training evaluation that crossed every dense point."""
    for e in log:
        if e.get("eval_score") is not None and e["eval_score"] >= maximum:
            return {"update": e["update"], "interactions": e["interactions"], "wall_time_s": round(e["wall_time"], 1)}
    return None


def time_spent(timings: dict, runs: list[dict]) -> float:
    """Seconds over all sittings. A learner run's log counts its training as it goes, so a sitting
    stopped mid-run (whose timing was never written) still counts; the larger of the two is taken."""
    logged = {stage_key(r["method"], r["seed"]): r["train_wall_time_s"] or 0.0 for r in runs if r["method"] != "bc"}
    return sum(max(seconds, logged.pop(key, 0.0)) for key, seconds in timings.items()) + sum(logged.values())


def collect_results(config, evaluations: dict, timings: dict, machine: dict) -> dict:
    """results.json: every run, every evaluation summary, and per-method aggregates."""
    from mjdrive.bench.evaluate import git_commit

    paper = PAPER[config.task]
    runs, methods = [], {}
    for method, per_seed in evaluations.items():
        for seed, ev in enumerate(per_seed):
            log = read_log(run_dir(config, method, seed)) if method != "bc" else []
            run = {"method": method, "seed": seed, "finished": ev is not None,
                   "checkpoint": ev["checkpoint"] if ev else None, "trained": ev["trained"] if ev else None,
                   "evaluations": ev["evaluations"] if ev else None,
                   "train_wall_time_s": (round(log[-1]["wall_time"], 1) if log
                                         else timings.get(stage_key(method, seed))),
                   "interactions": log[-1]["interactions"] if log else 0,
                   "first_full_route": first_full_route(log, paper["max"]) if log else None,
                   "best_training_eval": max((e["eval_score"] for e in log if e.get("eval_score") is not None),
                                             default=None)}
            for kind in ("deterministic", "stochastic", "generalisation"):
                run[kind] = pooled([ev[kind]]) if ev and kind in ev else None
            runs.append(run)
        mine = [r for r in runs if r["method"] == method and r["finished"]]
        reached = [r["first_full_route"] for r in mine if r["first_full_route"]]
        finished = [ev for ev in per_seed if ev is not None]
        methods[method] = {
            kind: pooled([ev[kind] for ev in finished if kind in ev]) for kind in
            ("deterministic", "stochastic", "generalisation")}
        methods[method]["runs_finished"] = len(finished)
        methods[method]["first_full_route"] = {
            "reached": len(reached), "of": len(mine),
            "interactions": _stat(r["interactions"] for r in reached),
            "wall_time_s": _stat(r["wall_time_s"] for r in reached)}
    return {"schema": SCHEMA, "task": config.task, "preset": config.preset,
            "camera_size": list(config.camera_size), "methods": list(config.methods), "seeds": config.seeds,
            "interactions": config.interactions, "budgets": {m: config.budget(m) for m in config.learners},
            "actors": config.actors, "device": config.device,
            "demonstrations": config.demonstrations, "demo_protocol": config.demo_protocol,
            "demo_noise": config.demo_noise, "critic_input": config.critic_input,
            "recipes": {m: config.learner_config(m, 0).recipe for m in config.learners},
            "mjdrive_version": mjdrive.__version__,
            "git_commit": git_commit(), "machine": machine, "timings_s": timings,
            "total_time_s": round(time_spent(timings, runs), 1),
            "complete": all(r["finished"] and r["deterministic"] is not None for r in runs),
            "paper": paper, "summary": methods, "runs": runs}


# -- the report ------------------------------------------------------------------------------------
def ms(stat: dict | None, digits: int = 1) -> str:
    if not stat:
        return "–"
    return f"{stat['mean']:,.{digits}f} ± {stat['std']:,.{digits}f}"


def _paper(value) -> str:
    if value is None:
        return "n/r"
    return f"{value:.1f}" if isinstance(value, float) else str(value)


def _progress(trained: dict | None) -> str:
    return f"{trained['count']:,} {trained['unit']}" if trained else "in progress"


def _minutes(seconds) -> str:
    return "–" if seconds is None else f"{seconds / 60:.1f} min"


def budgets(results: dict) -> dict:
    """Interactions per run of each learner (results before per-learner budgets: one for all)."""
    learners = [m for m in results.get("methods") or results.get("summary", {}) if m != "bc"]
    return results.get("budgets") or {m: results["interactions"] for m in learners}


def budget(results: dict, method: str) -> int:
    return budgets(results).get(method, results["interactions"])


def first_full_route_cell(results: dict, method: str) -> str:
    """How many of a method's runs drove the whole route in training, and after how much."""
    f = results["summary"][method]["first_full_route"]
    if method == "bc":
        return "– (no interactions)"
    if f["reached"]:
        return f"{f['reached']}/{f['of']}: {ms(f['interactions'], 0)} interactions, {_minutes(f['wall_time_s']['mean'])}"
    return f"0/{f['of']} within {budget(results, method):,}"


def main_table(results: dict) -> list[str]:
    p, mx = results["paper"], results["paper"]["max"]
    rows = [f"| method | paper: deterministic / {mx} | ours: deterministic / {mx} | paper: stochastic | "
            "ours: stochastic | ours: first full route (runs, interactions, wall-clock) | paper: wall-clock |",
            "| --- | ---: | ---: | ---: | ---: | --- | ---: |"]
    for m, s in results["summary"].items():
        first = first_full_route_cell(results, m)
        name = NAMES[m] if s["runs_finished"] == len([r for r in results["runs"] if r["method"] == m]) else \
            f"{NAMES[m]} ({s['runs_finished']} finished run(s))"
        rows.append(f"| {name} | {_paper(p['deterministic'][m])} | {ms(s['deterministic'] and s['deterministic']['paper_score'])} "
                    f"| {_paper(p['stochastic'][m])} | {ms(s['stochastic'] and s['stochastic']['paper_score'])} "
                    f"| {first} | {_paper(p['wall_clock'][m])} |")
    return rows


def _summary_rows(results: dict, header: list[str], kinds, row) -> list[str]:
    """`header`, then `row(method name, kind, summary)` for each method's summary of each kind that exists."""
    rows = list(header)
    for m, s in results["summary"].items():
        rows += [row(NAMES[m], kind, s[kind]) for kind in kinds if s[kind]]
    return rows


def leaderboard_table(results: dict) -> list[str]:
    def row(name, kind, g):
        inf = "–" if g["infractions_per_km"] is None else f"{g['infractions_per_km']:.2f}"
        return (f"| {name} | {kind} | {ms(g['route_completion'])} | {ms(g['infraction_penalty'], 2)} "
                f"| {ms(g['driving_score'])} | {inf} |")

    return _summary_rows(results, ["| method | policy | route completion % | infraction penalty | driving score | "
                                   "infractions / km |", "| --- | --- | ---: | ---: | ---: | ---: |"],
                         ("deterministic", "stochastic"), row)


def generalisation_table(results: dict) -> list[str]:
    def row(name, kind, g):
        return (f"| {name} | {ms(g['paper_score'])} | {g['paper_score_max']['mean']:.1f} | "
                f"{ms(g['route_completion'])} | {ms(g['driving_score'])} |")

    return _summary_rows(results, ["| method | paper score | route's maximum (mean) | route completion % | "
                                   "driving score |", "| --- | ---: | ---: | ---: | ---: |"], ("generalisation",), row)


def runs_table(results: dict) -> list[str]:
    mx = results["paper"]["max"]
    rows = ["| method | seed | trained | interactions | training wall-clock | best training eval | "
            f"deterministic / {mx} | stochastic / {mx} | first full route |",
            "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in results["runs"]:
        f = r["first_full_route"]
        first = f"{f['interactions']:,} ({_minutes(f['wall_time_s'])})" if f else "–"
        best = "–" if r["best_training_eval"] is None else str(r["best_training_eval"])
        trained = _progress(r["trained"])
        rows.append(f"| {NAMES[r['method']]} | {r['seed']} | {trained} | {r['interactions']:,} "
                    f"| {_minutes(r['train_wall_time_s'])} | {best} "
                    f"| {ms(r['deterministic'] and r['deterministic']['paper_score'])} "
                    f"| {ms(r['stochastic'] and r['stochastic']['paper_score'])} | {first} |")
    return rows


def write_report(config, results: dict) -> list[Path]:
    """report.md, curves.png, trajectories.png and trajectories.rrd in the experiment folder."""
    out = Path(config.out)
    written = [curves_png(config, results, out / "curves.png")]
    traj = trajectory_figures(config, results, out)
    written += traj
    m = results["machine"]
    lines = [f"# Reproduction: {results['task']}, {results['preset']} preset "
             f"({results['camera_size'][0]}x{results['camera_size'][1]} cameras)", "",
             f"mjdrive {results['mjdrive_version']}, commit `{results['git_commit']}`; {m['cpu']}, {m['cores']} cores; "
             f"learner on {results['device']}; {results['actors']} actors; {results['seeds']} seed(s); "
             f"{results['demonstrations']} expert demonstrations ({_demo_protocol(results)}); "
             + (f"GAIL / BC-GAIL critic on {_critic_input(results)}; " if config.learners else "")
             + "".join(f"{NAMES[m]} recipe `{r}`; " for m, r in results.get("recipes", {}).items())
             + "".join(f"{NAMES[m]} budget {n:,} interactions per run; " for m, n in budgets(results).items())
             + "time spent over all sittings "
             f"{results['total_time_s'] / 60:.1f} min; results.json schema `{results['schema']}`.", "",
             *([f"**Interim report**: {sum(r['finished'] for r in results['runs'])} of {len(results['runs'])} runs have "
                f"finished their budget and {sum(r['deterministic'] is not None for r in results['runs'])} have been "
                "evaluated; the tables hold the evaluated ones (– where none is), the curves every run so far. The "
                "same command continues the experiment.", ""] if not results["complete"] else []),
             "Scores are the paper's (dense points crossed before the first mistake), mean ± std pooled over seeds "
             "and evaluation episodes of each final policy from the route start (a deterministic policy drives a "
             "fixed route once: its episodes would all be that drive); n/r: the paper does not report it.",
             "", "## The paper's table, and ours", "", *main_table(results), "",
             "## Leaderboard scores (CARLA's rules; the paper reports none)", "", *leaderboard_table(results), "",
             "## Generalisation: the held-out random routes (the paper has none)", "",
             "Each episode ends at the first mistake (the paper's rule); the routes are 200–800 m long with at least one turn.",
             "", *generalisation_table(results), "", "## Every run", "", *runs_table(results), "",
             "## Figures", "", "![curves](curves.png)", ""]
    if traj:
        lines += ["![trajectories](trajectories.png)", "",
                  "`rerun trajectories.rrd`: every deterministic evaluation of that run, one entity per update.", ""]
    path = atomic.write_text(out / "report.md", "\n".join(lines))
    return [path, *written]


# -- figures ---------------------------------------------------------------------------------------
def _series(log: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    pts = [(e["interactions"], e[key]) for e in log if e.get(key) is not None]
    return (np.array([p[0] for p in pts], dtype=float), np.array([p[1] for p in pts], dtype=float))


def curves_png(config, results: dict, path: Path) -> Path:
    """Mean ± std over seeds of the training evaluations vs interactions, stochastic (top) and
    deterministic (bottom), BC's evaluation as a horizontal line: the paper's figures 5 and 6."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjdrive.viz.figures import save_figure, styled_axes

    colours = {"gail": "tab:blue", "bcgail": "tab:red", "bc": "0.3"}
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 6.5), dpi=100, sharex=True)
    mx = results["paper"]["max"]
    for ax, key, kind in ((axes[0], "eval_stochastic_score", "stochastic"), (axes[1], "eval_score", "deterministic")):
        for method in (m for m in results["methods"] if m != "bc"):
            series = [_series(read_log(run_dir(config, method, s)), key) for s in range(results["seeds"])]
            series = [s for s in series if len(s[0])]
            if not series:
                continue
            # seeds share the update grid; at each update, the seeds that have reached it
            n = max(len(s[0]) for s in series)
            x = next(s[0] for s in series if len(s[0]) == n)
            ys = [np.array([s[1][k] for s in series if len(s[1]) > k]) for k in range(n)]
            mean, std = np.array([y.mean() for y in ys]), np.array([y.std() for y in ys])
            ax.plot(x, mean, color=colours[method], label=f"{NAMES[method]} ({len(series)} seed(s))")
            ax.fill_between(x, mean - std, mean + std, color=colours[method], alpha=0.2, lw=0)
        bc = results["summary"].get("bc", {}).get(kind)
        if bc:
            ax.axhline(bc["paper_score"]["mean"], color=colours["bc"], ls="--",
                       label=f"BC ({kind}, {bc['paper_score']['mean']:.1f})")
        ax.axhline(mx, color="0.6", lw=0.8, ls=":")
        ax.set_ylim(0, mx * 1.05)
        styled_axes(ax, f"{kind} policy, from the route start", "environment interactions" if kind == "deterministic"
                    else "", f"paper score / {mx}", task=results["task"])
    fig.suptitle(f"{results['task']} ({results['preset']} preset): average score vs interactions, mean ± std over seeds",
                 fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


def trajectory_points(evals: list[dict], n: int = 4) -> list[dict]:
    """About n evaluations spread over training, the first full route among them if there is one."""
    if not evals:
        return []
    idx = set(np.linspace(0, len(evals) - 1, min(n, len(evals))).round().astype(int).tolist())
    full = [k for k, e in enumerate(evals) if e["paper_score"] >= e["paper_score_max"]]
    if full:
        idx.add(full[0])
    return [evals[k] for k in sorted(idx)]


def trajectory_figures(config, results: dict, out: Path) -> list[Path]:
    """trajectories.png and .rrd: one BC-GAIL run's deterministic evaluations during training
    (GAIL's when BC-GAIL was not run), mistakes in red: the paper's figure 7."""
    from mjdrive.agents.checkpoint import load_checkpoint
    from mjdrive.agents.report import write_training_rrd
    from mjdrive.tasks import road_network
    from mjdrive.viz.figures import error_map_png

    method = next((m for m in ("bcgail", "gail") if m in results["methods"]), None)
    if method is None or not (run_dir(config, method, 0) / "last.pt").exists():
        return []
    evals = load_checkpoint(run_dir(config, method, 0) / "last.pt")["evals"]
    if not evals:
        return []
    chosen = trajectory_points(evals)
    episodes = [{"trajectory": e["trajectory"], "infractions": e["infractions"],
                 "agent": f"update {e['update']} ({e['interactions']:,} interactions): "
                          f"{e['paper_score']}/{e['paper_score_max']}"} for e in chosen]
    from mjdrive.rules.route import ROUTES

    net = road_network("town01")
    png = error_map_png(net, episodes, out / "trajectories.png", route=ROUTES[config.task](net), task=config.task,
                        title=f"{NAMES[method]} seed 0: deterministic evaluations during training (mistakes in red)")
    rrd = write_training_rrd(out / "trajectories.rrd", config.task, evals)
    return [png, rrd]
