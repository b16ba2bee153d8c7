"""The learners' ablation: rows of `mjdrive train` flags x seeds, each run then scored by `mjdrive evaluate`.

    python docs/reproduction/ablation.py --out runs/ablation --dataset data/short_state.h5 \
        --preset state --seeds 0 1 2 --interactions 150000 [--rows gail_first gail ...]

A GAIL or BC-GAIL row's flags change Table I's PPO (`--recipe paper`, added unless the row names
a recipe). Every run is a plain `mjdrive train` into OUT/ROW/seedS (so it resumes from its last.pt when the
script is started again, and a finished run is skipped), then `mjdrive evaluate` of its last.pt
from the route start: 10 stochastic episodes and one deterministic (it would drive the same 10
times). The table (markdown, on stdout and in OUT/table.md) gives per row: runs that reached 80 / 80 and the first interaction
count at which each did, the share of later evaluations at 80, the final scores, and wall-clock.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

# The first version's flags (agents/gail.py FIRST_VERSION, FIRST_VERSION_ALPHA) as options.
FIRST = ["--critic-updates", "4", "--critic-batch", "0", "--critic-hidden", "512", "--critic-bound", "none",
         "--critic-dropout", "0", "--critic-ct-weight", "0", "--critic-max-grad-norm", "0",
         "--critic-actions", "labels", "--adam-eps", "1e-5", "--adam-betas", "0.9", "0.999", "--value-clip", "0",
         "--advantage-norm", "minibatch", "--target-encoding", "linear", "--restart-back-off", "0",
         "--restart-after-completion", "random", "--readout", "mean"]
ROWS = {
    "gail_first": ("gail", FIRST),
    "gail": ("gail", []),
    "gail_backoff50": ("gail", ["--restart-back-off", "50"]),
    "bcgail_first": ("bcgail", FIRST + ["--alpha", "1", "--alpha-half-life", "10"]),
    "bcgail": ("bcgail", []),
    "gail_learned_std0": ("gail", ["--learn-log-std", "--log-std", "0", "0"]),
    # GAIL's PPO with PPO alone's settings (SB3's) and a log-std learned from -1: the state rung's GAIL
    "gail_sb3": ("gail", ["--learn-log-std", "--log-std", "-1", "-1", "--lr", "3e-4", "--epochs", "10",
                          "--minibatch-size", "64", "--clip", "0.2", "--value-head", "separate"]),
    # the same with the learned std bounded at its start (it may shrink, not grow)
    "gail_sb3_bounded": ("gail", ["--learn-log-std", "--log-std", "-1", "-1", "--log-std-max", "-1", "--lr", "3e-4",
                                  "--epochs", "10", "--minibatch-size", "64", "--clip", "0.2", "--value-head",
                                  "separate"]),
    # the same with the privileged state critic (--critic-input state): for the fast preset, whose camera
    # critic costs ~119 s an update at the authors' schedule here (docs/learner_speed.md)
    "gail_sb3_bounded_privileged": ("gail", ["--learn-log-std", "--log-std", "-1", "-1", "--log-std-max", "-1",
                                             "--lr", "3e-4", "--epochs", "10", "--minibatch-size", "64", "--clip",
                                             "0.2", "--value-head", "separate", "--critic-input", "state"]),
    # the bounded row with the bound annealed from e^-1 to e^-2 over 100,000 interactions (wide to reach,
    # narrow to keep: the fixed e^-2 row kept 80 / 80 where it got there, the e^-1 bound on 1 of 3 seeds)
    "gail_sb3_std_anneal": ("gail", ["--learn-log-std", "--log-std", "-1", "-1", "--log-std-max", "-1",
                                     "--log-std-anneal", "100000", "--log-std-max-final", "-2", "--lr", "3e-4",
                                     "--epochs", "10", "--minibatch-size", "64", "--clip", "0.2", "--value-head",
                                     "separate"]),
    # the annealed std and, on top, the lr annealed to 0 (the std-anneal row's seed 2 reached 80 / 80, then
    # lost it in its last 5 updates while its policy still moved at the full lr)
    "gail_sb3_std_lr_anneal": ("gail", ["--learn-log-std", "--log-std", "-1", "-1", "--log-std-max", "-1",
                                        "--log-std-anneal", "100000", "--log-std-max-final", "-2", "--lr-anneal",
                                        "151200", "--lr", "3e-4", "--epochs", "10", "--minibatch-size", "64",
                                        "--clip", "0.2", "--value-head", "separate"]),
    # the bounded row with its lr annealed linearly to 0 over the 151,200 interactions (CleanRL's anneal_lr)
    "gail_sb3_lr_anneal": ("gail", ["--learn-log-std", "--log-std", "-1", "-1", "--log-std-max", "-1",
                                    "--lr-anneal", "151200", "--lr", "3e-4", "--epochs", "10", "--minibatch-size",
                                    "64", "--clip", "0.2", "--value-head", "separate"]),
    # BC-GAIL with its std learned from the paper's (-2, -3.2), bounded at -2: BC's likelihood may narrow it
    "bcgail_learned_std": ("bcgail", ["--learn-log-std", "--log-std-max", "-2"]),
    "gail_sb3_fixed": ("gail", ["--log-std", "-2", "-2", "--lr", "3e-4", "--epochs", "10", "--minibatch-size", "64",
                                "--clip", "0.2", "--value-head", "separate"]),
    "ppo": ("ppo", []),
    # GAIL's default with --preset state since session 17: the row above as one option
    "gail_sb3_annealed": ("gail", ["--recipe", "sb3-annealed"]),
    "ppo_sb3": ("ppo", ["--log-std", "0", "0", "--lr", "3e-4", "--epochs", "10", "--minibatch-size", "64",
                        "--clip", "0.2"]),
}


def mjdrive(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mjdrive.cli", *args], capture_output=True, text=True)


def run_one(row: str, seed: int, args) -> dict:
    algorithm, flags = ROWS[row]
    out = Path(args.out) / row / f"seed{seed}"
    log_path = out / "log.jsonl"
    log = [json.loads(x) for x in log_path.read_text().splitlines()] if log_path.exists() else []
    if not log or log[-1]["interactions"] < args.interactions:
        data = [] if algorithm == "ppo" else ["--dataset", args.dataset]
        if algorithm != "ppo" and "--recipe" not in flags:  # the rows' flags are changes to Table I's PPO
            data += ["--recipe", "paper"]
        r = mjdrive("train", algorithm, "--task", "short_route", "--preset", args.preset, "--actors", str(args.actors),
                    "--seed", str(seed), "--out", str(out), "--interactions", str(args.interactions),
                    "--no-eval-stochastic", *data, *flags)
        if r.returncode:
            raise SystemExit(f"{row} seed {seed}: mjdrive train failed ({r.returncode}):\n{r.stderr[-2000:]}")
        log = [json.loads(x) for x in log_path.read_text().splitlines()]
    scores = {}
    for mode in ("deterministic", "stochastic"):
        ev = out / f"evaluate_{mode}"
        if not (ev / "results.json").exists():
            r = mjdrive("evaluate", "--agent", str(out / "last.pt"), "--task", "short_route", "--episodes", "10",
                        "--seed", "0", "--protocol", "paper", "--out", str(ev),
                        *(["--stochastic"] if mode == "stochastic" else []))
            if r.returncode:
                raise SystemExit(f"{row} seed {seed}: mjdrive evaluate failed:\n{r.stderr[-2000:]}")
        res = json.loads((ev / "results.json").read_text())
        scores[mode] = [e["paper_score"] for e in res["episodes"]]
    evals = [e for e in log if e.get("eval_score") is not None]
    full = [e for e in evals if e["eval_score"] >= 80]
    first = full[0] if full else None
    later = [e for e in evals if first and e["update"] > first["update"]]
    return {"row": row, "seed": seed, "interactions": log[-1]["interactions"], "wall_min": log[-1]["wall_time"] / 60,
            "first_80": first["interactions"] if first else None,
            "first_80_min": first["wall_time"] / 60 if first else None,
            "later_at_80": (sum(e["eval_score"] >= 80 for e in later), len(later)),
            "final_eval": evals[-1]["eval_score"] if evals else None,
            "deterministic": float(np.mean(scores["deterministic"])),
            "stochastic": (float(np.mean(scores["stochastic"])), float(np.std(scores["stochastic"])))}


def table(results: list[dict]) -> str:
    lines = ["| row | seeds at 80 / 80 | first 80 / 80 (interactions, min) | later evaluations at 80 | "
             "final det. (evaluate) | final stoch. (evaluate) | wall-clock per run |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for row in dict.fromkeys(r["row"] for r in results):
        rs = [r for r in results if r["row"] == row]
        reached = [r for r in rs if r["first_80"] is not None]
        firsts = ", ".join(f"{r['first_80']:,} ({r['first_80_min']:.1f})" for r in reached) or "—"
        later = sum(r["later_at_80"][0] for r in rs), sum(r["later_at_80"][1] for r in rs)
        det = ", ".join(f"{r['deterministic']:.0f}" for r in rs)
        sto = ", ".join(f"{r['stochastic'][0]:.1f} ± {r['stochastic'][1]:.1f}" for r in rs)
        wall = ", ".join(f"{r['wall_min']:.1f}" for r in rs)
        lines.append(f"| {row} | {len(reached)} of {len(rs)} (seeds {', '.join(str(r['seed']) for r in rs)}) | "
                     f"{firsts} | {later[0]} of {later[1]} | {det} | {sto} | {wall} min |")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--preset", default="state", choices=("state", "fast", "paper"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--interactions", type=int, default=150_000)
    ap.add_argument("--actors", type=int, default=2)
    ap.add_argument("--rows", nargs="+", default=list(ROWS), choices=list(ROWS))
    args = ap.parse_args()
    results = []
    for row in args.rows:
        for seed in args.seeds:
            results.append(run_one(row, seed, args))
            print(f"{row} seed {seed}: {json.dumps(results[-1])}", flush=True)
    text = table(results)
    (Path(args.out) / "table.md").write_text(text + "\n")
    (Path(args.out) / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    print(text)


if __name__ == "__main__":
    main()
