"""`mjdrive reproduce` end to end on a tiny budget: real recording, training, kills and evaluations."""

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

MJDRIVE = [sys.executable, "-m", "mjdrive.cli"]
TINY = ["--methods", "bc", "bcgail", "--seeds", "1", "--interactions", "800", "--actors", "2",
        "--timesteps-per-update", "400", "--demonstrations", "2", "--bc-epochs", "2", "--eval-episodes", "2",
        "--generalisation-routes", "2"]


def _run(args, timeout=900):
    return subprocess.run(MJDRIVE + args, capture_output=True, text=True, timeout=timeout)


def _log(run: Path) -> list[dict]:
    p = run / "log.jsonl"
    return [json.loads(x) for x in p.read_text().splitlines()] if p.exists() else []


@pytest.mark.slow
def test_reproduce_resumes_after_a_kill_and_its_report_matches_its_results(tmp_path):
    out = tmp_path / "exp"
    args = ["reproduce", "short_route", "--out", str(out), *TINY]
    proc = subprocess.Popen(MJDRIVE + args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    run = out / "bcgail" / "seed0"
    deadline = time.monotonic() + 600
    while not _log(run) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.5)
    assert proc.poll() is None, "the experiment ended before it could be killed"
    import os

    os.killpg(proc.pid, signal.SIGKILL)  # the command and its actors, mid-way through BC-GAIL
    proc.wait()
    bc_checkpoint = out / "bc" / "seed0" / "last.pt"
    bc_mtime = bc_checkpoint.stat().st_mtime_ns
    assert len(_log(run)) == 1 and not (out / "results.json").exists()

    # an interim report of what has finished, training nothing
    r = _run(args + ["--no-train"], timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    interim = json.loads((out / "results.json").read_text())
    assert not interim["complete"] and [r["finished"] for r in interim["runs"]] == [True, False]
    assert "Interim report" in (out / "report.md").read_text() and len(_log(run)) == 1
    timings = json.loads((out / "timings.json").read_text())
    assert "bcgail/seed0" not in timings  # the kill came before that sitting could write its time
    assert interim["total_time_s"] == pytest.approx(sum(timings.values()) + _log(run)[0]["wall_time"], abs=0.2)

    r = _run(args)
    assert r.returncode == 0, r.stderr[-3000:]
    assert bc_checkpoint.stat().st_mtime_ns == bc_mtime, "finished BC was trained again"
    assert [e["update"] for e in _log(run)] == [1, 2]  # resumed after update 1, not restarted
    for name in ("results.json", "report.md", "curves.png", "trajectories.png", "trajectories.rrd"):
        assert f"wrote {out / name}" in r.stdout and (out / name).stat().st_size > 0

    results = json.loads((out / "results.json").read_text())  # strict JSON
    assert results["complete"]
    assert results["schema"] == "mjdrive-reproduction/2" and results["methods"] == ["bc", "bcgail"]
    assert results["recipes"] == {"bcgail": "paper-annealed"}
    assert "BC-GAIL recipe `paper-annealed`" in (out / "report.md").read_text()
    runs = {r["method"]: r for r in results["runs"]}
    assert runs["bcgail"]["interactions"] == 800 and runs["bcgail"]["trained"] == {"count": 800, "unit": "interactions"}
    for method in ("bc", "bcgail"):
        s = results["summary"][method]
        # the deterministic policy drives the fixed route once (results.json run_once), the stochastic one twice
        assert s["deterministic"]["paper_score"]["n"] == 1 and s["stochastic"]["paper_score"]["n"] == 2
        assert s["generalisation"]["paper_score"]["n"] == 2
        for kind in ("deterministic", "stochastic", "generalisation"):
            ev = json.loads((out / runs[method]["evaluations"] / kind / "results.json")
                            .read_text())
            scores = [e["paper_score"] for e in ev["episodes"]]
            assert s[kind]["paper_score"]["mean"] == pytest.approx(sum(scores) / len(scores), abs=0.01)

    # every number of the paper's table in report.md is the one in results.json
    report = (out / "report.md").read_text()
    for method, name in (("bc", "BC"), ("bcgail", "BC-GAIL")):
        row = next(line for line in report.splitlines() if line.startswith(f"| {name} | "))
        cells = [c.strip() for c in row.strip("|").split("|")]
        det = results["summary"][method]["deterministic"]["paper_score"]
        sto = results["summary"][method]["stochastic"]["paper_score"]
        assert cells[2] == f"{det['mean']:.1f} ± {det['std']:.1f}"
        assert cells[4] == f"{sto['mean']:.1f} ± {sto['std']:.1f}"
    assert results["git_commit"] is None or results["git_commit"][:7] in report

    # the fresh folder beside a committed one of the other protocol, in one table
    cmp = tmp_path / "protocols.md"
    r = _run(["compare", str(out), str(REPORTS / "short_route"), "--out", str(cmp)], timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    row = next(line for line in cmp.read_text().splitlines() if line.startswith("| BC-GAIL | "))
    det = results["summary"]["bcgail"]["deterministic"]["paper_score"]
    assert row.split(" | ")[2] == f"{det['mean']:.1f} ± {det['std']:.1f}" and "paper protocol (0.01): det." in \
        cmp.read_text()

    # run again: everything is reused, nothing retrained
    r = _run(args, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "bcgail seed 0: finished (800 interactions)" in r.stdout
    assert bc_checkpoint.stat().st_mtime_ns == bc_mtime and len(_log(run)) == 2

    # a fixed setting changed on a later sitting is refused with the difference named, before any work
    r = _run(["reproduce", "short_route", "--out", str(out), *TINY[:-2], "--generalisation-routes", "3"])
    assert r.returncode == 2 and "generalisation_routes: 2 there, 3 now" in r.stderr


def test_sigterm_keeps_the_time_spent_and_leaves_no_partial_file(tmp_path):
    """SIGTERM (what `kill`, schedulers and CI send) runs the cleanup Ctrl-C would, mid-recording here."""
    out = tmp_path / "exp"
    args = ["reproduce", "short_route", "--out", str(out), *TINY[:TINY.index("--demonstrations")],
            "--demonstrations", "40"]  # far more than 3 s of recording on any machine
    proc = subprocess.Popen(MJDRIVE + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().startswith("[1/"), "no recording stage"
    time.sleep(3)  # into the first episodes
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err[-3000:]
    assert "reproduce: stopped by SIGTERM; run the same command again to resume" in err and "Traceback" not in err
    timings = json.loads((out / "timings.json").read_text())
    assert list(timings) == ["record"] and timings["record"] >= 3
    assert list(out.glob("data/*")) == []  # the half-written dataset was removed


@pytest.mark.parametrize("args, message", [
    (["reproduce", "random_route", "--out", "{out}"], "invalid choice: 'random_route'"),
    (["reproduce", "short_route", "--out", "{out}", "--methods", "dagger"], "invalid choice: 'dagger'"),
    (["reproduce", "short_route", "--out", "{out}", "--seeds", "0"], "seeds must be at least 1"),
    (["reproduce", "short_route", "--out", "{out}", "--preset", "state"], "invalid choice: 'state'"),
    (["reproduce", "short_route", "--out", "{out}", "--device", "tpu"], "tpu"),
    (["reproduce", "short_route", "--out", "{file}"], "is an existing file"),
    (["reproduce", "short_route", "--out", "{out}", "--no-evaluate"], "--no-evaluate goes with --no-train"),
    (["reproduce", "short_route", "--out", "{out}", "--demo-protocol", "noisy"], "invalid choice: 'noisy'"),
    (["reproduce", "short_route", "--out", "{out}", "--critic-input", "lidar"], "invalid choice: 'lidar'"),
])
def test_bad_reproduce_arguments_are_refused_before_any_work(tmp_path, args, message):
    (tmp_path / "file").write_text("x")
    args = [a.format(out=tmp_path / "exp", file=tmp_path / "file") for a in args]
    r = _run(args, timeout=120)
    assert r.returncode == 2
    assert message in r.stderr, r.stderr
    assert not (tmp_path / "exp" / "data").exists()


def test_report_tables_are_formatted_from_the_results(tmp_path):
    from mjdrive.bench.reproduce_report import generalisation_table, leaderboard_table, main_table, ms, pooled, runs_table

    def ep(score, km, n_inf, maximum=80):
        return {"paper_score": score, "paper_score_max": maximum, "route_completion": score / maximum * 100,
                "infraction_penalty": 0.65 ** n_inf, "driving_score": score / maximum * 100 * 0.65 ** n_inf,
                "km_completed": km, "infractions": [{}] * n_inf}

    seed0, seed1 = {"episodes": [ep(80, 0.1, 0), ep(40, 0.05, 1)]}, {"episodes": [ep(20, 0.025, 2)]}
    p = pooled([seed0, seed1])
    assert p["paper_score"] == {"mean": pytest.approx(46.67, abs=0.01), "std": pytest.approx(24.94, abs=0.01), "n": 3}
    assert p["paper_score_seed_means"] == [60.0, 20.0]
    assert p["infractions_per_km"] == pytest.approx(3 / 0.175, abs=1e-3)
    summary = {"deterministic": p, "stochastic": None, "generalisation": p, "runs_finished": 2,
               "first_full_route": {"reached": 1, "of": 2, "interactions": {"mean": 4800, "std": 0, "n": 1},
                                    "wall_time_s": {"mean": 120.0, "std": 0, "n": 1}}}
    results = {"paper": {"max": 80, "deterministic": {"gail": 80.0}, "stochastic": {"gail": None},
                         "wall_clock": {"gail": "~3 h"}}, "summary": {"gail": summary}, "interactions": 9600,
               "runs": [{"method": "gail"}, {"method": "gail"}]}
    row = main_table(results)[2]
    assert row == (f"| GAIL | 80.0 | {ms(p['paper_score'])} | n/r | – | 1/2: 4,800 ± 0 interactions, 2.0 min | ~3 h |")
    assert re.search(r"\| GAIL \| deterministic \| 58\.3 ± 31\.2 \| 0\.69 ± 0\.24 \|", leaderboard_table(results)[2])
    assert generalisation_table(results)[2].startswith("| GAIL | 46.7 ± 24.9 | 80.0 |")
    results["runs"] = [{"method": "gail", "seed": 0, "trained": {"count": 144000, "unit": "interactions"},
                        "interactions": 144000,
                        "train_wall_time_s": 1800.0, "best_training_eval": 52, "deterministic": p, "stochastic": None,
                        "first_full_route": {"update": 83, "interactions": 199200, "wall_time_s": 2670.0}},
                       {"method": "bc", "seed": 1, "trained": None, "interactions": 0, "train_wall_time_s": None,
                        "best_training_eval": None, "deterministic": None, "stochastic": None, "first_full_route": None}]
    rows = runs_table(results)
    assert rows[2] == f"| GAIL | 0 | 144,000 interactions | 144,000 | 30.0 min | 52 | {ms(p['paper_score'])} | – | 199,200 (44.5 min) |"
    assert rows[3] == "| BC | 1 | in progress | 0 | – | – | – | – | – |"


def test_time_spent_counts_a_learner_run_stopped_before_it_wrote_its_timing():
    from mjdrive.bench.reproduce_report import time_spent

    runs = [{"method": "bc", "seed": 0, "train_wall_time_s": 50.0},
            {"method": "gail", "seed": 0, "train_wall_time_s": 600.0},   # killed: only its log knows
            {"method": "gail", "seed": 1, "train_wall_time_s": 300.0},   # finished: timing and log
            {"method": "gail", "seed": 2, "train_wall_time_s": None}]    # not started
    timings = {"record": 100.0, "bc/seed0": 50.0, "gail/seed1": 310.0, "eval/gail/seed1": 20.0}
    assert time_spent(timings, runs) == pytest.approx(100 + 50 + 600 + 310 + 20)


def test_a_log_cut_by_a_kill_reads_as_the_train_command_repairs_it(tmp_path):
    """A kill mid-write leaves half a last line: reproduce reads the entries before it (train rewrites
    the log from last.pt when it resumes); a damaged line before the last is named."""
    from mjdrive.bench.reproduce import finished_interactions
    from mjdrive.bench.reproduce_report import read_log

    run = tmp_path / "gail" / "seed0"
    run.mkdir(parents=True)
    whole = [json.dumps({"update": k, "interactions": 2400 * k}) for k in (1, 2)]
    (run / "log.jsonl").write_text("\n".join(whole) + "\n" + whole[1][:11])
    assert finished_interactions(run) == 4800 and [e["update"] for e in read_log(run)] == [1, 2]
    (run / "log.jsonl").write_text(whole[0][:9] + "\n" + whole[1] + "\n")
    with pytest.raises(ValueError, match=r"log.jsonl line 1 is not JSON"):
        finished_interactions(run)


def test_the_demonstration_protocol_is_a_plan_setting_and_older_plans_were_dart(tmp_path):
    from mjdrive.bench.reproduce_plan import PLAN_KEYS, ReproduceConfig, check_plan
    from mjdrive.bench.reproduce_report import _demo_protocol
    from mjdrive.utils.errors import UsageError

    out = tmp_path / "exp"
    out.mkdir()
    config = ReproduceConfig(out=str(out)).resolved()
    assert config.demo_protocol == "paper" and config.demo_noise == 0.01  # the paper's expert
    older = {k: getattr(config, k) for k in PLAN_KEYS if k != "demo_protocol"}  # a plan.json from before the setting
    (out / "plan.json").write_text(json.dumps(older))
    with pytest.raises(UsageError, match="demo_protocol: 'dart' there, 'paper' now"):
        check_plan(config)
    dart = ReproduceConfig(out=str(out), demo_protocol="dart").resolved()
    assert check_plan(dart)["demo_protocol"] == "dart" and dart.demo_noise == 0.2
    assert "0.2·N(0, 1)" in _demo_protocol({}) and "as the paper's expert drove" in _demo_protocol(
        {"demo_protocol": "paper", "demo_noise": 0.01})


def test_the_critic_input_is_a_plan_setting_that_reaches_the_learners_and_the_report(tmp_path):
    from mjdrive.bench.reproduce_plan import PLAN_KEYS, ReproduceConfig, check_plan
    from mjdrive.bench.reproduce_report import _critic_input
    from mjdrive.utils.errors import UsageError

    out = tmp_path / "exp"
    out.mkdir()
    config = ReproduceConfig(out=str(out), critic_input="state").resolved()
    assert {config.learner_config(m, 0).critic_input for m in ("gail", "bcgail")} == {"state"}
    assert ReproduceConfig(out=str(out)).resolved().learner_config("bcgail", 1).critic_input == "cameras"
    older = {k: getattr(config, k) for k in PLAN_KEYS if k != "critic_input"}  # a plan.json from before the setting
    (out / "plan.json").write_text(json.dumps(older))
    with pytest.raises(UsageError, match="critic_input: 'cameras' there, 'state' now"):
        check_plan(config)
    assert check_plan(ReproduceConfig(out=str(out)).resolved())["critic_input"] == "cameras"
    with pytest.raises(UsageError, match="critic_input must be one of cameras, state"):
        ReproduceConfig(out=str(out), critic_input="lidar").resolved()
    assert _critic_input({}) == "the cameras (the paper)"
    assert _critic_input({"critic_input": "state"}) == "privileged state (beyond the paper)"
    assert _critic_input({"critic_input": "measurements"}) == "the policy's measurements (beyond the paper)"


def test_the_recipe_is_a_plan_setting_and_experiments_from_before_it_resume_on_table_one(tmp_path):
    from mjdrive.bench.reproduce_plan import PLAN_KEYS, ReproduceConfig, check_plan
    from mjdrive.utils.errors import UsageError

    out = tmp_path / "exp"
    out.mkdir()
    config = ReproduceConfig(out=str(out)).resolved()
    assert [config.learner_config(m, 0).recipe for m in ("gail", "bcgail")] == ["paper", "paper-annealed"]
    pinned = ReproduceConfig(out=str(out), recipe="paper").resolved()
    assert {pinned.learner_config(m, 2).recipe for m in ("gail", "bcgail")} == {"paper"}
    older = {k: getattr(config, k) for k in PLAN_KEYS if k != "recipe"}  # a plan.json from before the setting
    (out / "plan.json").write_text(json.dumps(older))
    with pytest.raises(UsageError, match="recipe: 'paper' there, '' now"):
        check_plan(config)
    assert check_plan(pinned)["recipe"] == "paper"
    with pytest.raises(UsageError, match="recipe must be one of paper, sb3-annealed, paper-annealed"):
        ReproduceConfig(out=str(out), recipe="sb3").resolved()


def test_each_learner_trains_its_recipes_budget_unless_the_plan_names_one(tmp_path):
    """BC-GAIL's annealed recipe stops learning at its lr anneal: its runs end there, where Table I's GAIL,
    which has none, keeps the paper's curves' length; --interactions sets every learner's."""
    from mjdrive.bench.reproduce_plan import ReproduceConfig
    from mjdrive.bench.reproduce_report import budget, budgets
    from mjdrive.utils.errors import UsageError

    short = ReproduceConfig(out=str(tmp_path)).resolved()
    assert (short.budget("gail"), short.budget("bcgail")) == (200_000, 74_400)
    assert short.learner_config("bcgail", 1).interactions == 74_400
    long = ReproduceConfig(task="long_route", out=str(tmp_path)).resolved()
    assert (long.budget("gail"), long.budget("bcgail")) == (1_500_000, 750_000)
    pinned = ReproduceConfig(out=str(tmp_path), recipe="paper").resolved()  # experiments from before the recipe
    assert (pinned.budget("gail"), pinned.budget("bcgail")) == (200_000, 200_000)
    named = ReproduceConfig(out=str(tmp_path), interactions=9600).resolved()
    assert (named.budget("gail"), named.budget("bcgail")) == (9600, 9600)
    results = {"methods": ["bc", "gail", "bcgail"], "interactions": 0, "budgets": {"gail": 200_000, "bcgail": 74_400}}
    assert budget(results, "bcgail") == 74_400
    older = {"methods": ["bc", "gail"], "interactions": 200_000}  # results.json from before per-learner budgets
    assert budgets(older) == {"gail": 200_000}
    with pytest.raises(UsageError, match="interactions.*must be >= 0"):
        ReproduceConfig(out=str(tmp_path), interactions=-1).resolved()


def test_a_reused_dataset_without_the_privileged_state_is_refused_for_the_state_critic(tmp_path):
    import h5py

    from mjdrive.bench.reproduce import Timings, ensure_dataset
    from mjdrive.bench.reproduce_plan import ReproduceConfig, dataset_path
    from mjdrive.data.dataset import DatasetError, record

    config = ReproduceConfig(out=str(tmp_path / "exp"), demonstrations=1, critic_input="state").resolved()
    path = dataset_path(config)
    record(config.task, 1, path, seed=0, camera_size=config.camera_size, steer_noise=config.demo_noise, progress=False)
    timings = Timings(tmp_path / "exp")
    assert ensure_dataset(config, timings) == path  # reused as it is
    with h5py.File(path, "a") as f:  # as a file recorded before the privileged state came
        del f["observations/privileged"]
        f.attrs.pop("checksums", None)
    with pytest.raises(DatasetError, match="no privileged state.*--critic-input state.*delete it"):
        ensure_dataset(config, timings)
    for fine in ({"critic_input": "cameras"}, {"methods": ("bc",)}):  # nothing there reads it
        assert ensure_dataset(ReproduceConfig(**{**vars(config), **fine}).resolved(), timings) == path


REPORTS = Path(__file__).resolve().parents[2] / "docs" / "reproduction"


def _experiment(tmp_path, name: str, source: str, **changes) -> Path:
    """A copy of a committed reproduction folder's results.json, with `changes` applied."""
    folder = tmp_path / name
    folder.mkdir()
    results = json.loads((REPORTS / source / "results.json").read_text())
    (folder / "results.json").write_text(json.dumps({**results, **changes}))
    return folder


def test_compare_puts_two_protocols_side_by_side_from_their_results(tmp_path):
    from mjdrive.bench.reproduce_report import ms

    dart = _experiment(tmp_path, "dart", "short_route")  # schema 1, from before the setting: DART
    paper = _experiment(tmp_path, "paper", "short_route_gail", demo_protocol="paper", demo_noise=0.01)
    out = tmp_path / "cmp" / "protocols.md"
    r = _run(["compare", str(paper), str(dart), "--out", str(out)], timeout=120)
    assert r.returncode == 0, r.stderr
    assert f"wrote {out}" in r.stdout and f"wrote {out.with_suffix('.png')}" in r.stdout
    assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = out.read_text()
    d, p = (json.loads((f / "results.json").read_text())["summary"] for f in (dart, paper))
    table = text.split("## The paper's table")[1].split("## Leaderboard")[0]
    header = next(line for line in table.splitlines() if line.startswith("| method"))
    assert header.startswith("| method | paper: det. / 80 | paper protocol (0.01): det. |")
    assert "| DART (0.2): det. | DART (0.2): stoch. |" in header
    rows = {line.split(" | ")[0][2:]: line.split(" | ") for line in table.splitlines() if line.startswith("| B")}
    # BC ran only in the DART folder; GAIL in both, each cell its own folder's
    assert rows["BC"][1:5] == ["78.3", "not run", "not run", "not run"]
    assert rows["BC"][5] == ms(d["bc"]["deterministic"]["paper_score"])
    gail = next(line for line in table.splitlines() if line.startswith("| GAIL |")).split(" | ")
    assert gail[2] == ms(p["gail"]["deterministic"]["paper_score"]) and gail[4] == "0/3 within 144,000"
    assert gail[5] == ms(d["gail"]["deterministic"]["paper_score"]) and gail[7].startswith("0/3 within 19,200")
    assert "schema `mjdrive-reproduction/1`" in text and "schema `mjdrive-reproduction/2`" in text


def test_compare_labels_name_the_critic_only_where_the_folders_differ_in_it():
    from mjdrive.bench.reproduce_compare import labels

    paper = {"preset": "fast", "demo_protocol": "paper", "demo_noise": 0.01}
    state = (Path("b"), {**paper, "critic_input": "state"})
    assert labels([(Path("a"), paper), state]) == ["paper protocol (0.01), cameras critic",
                                                   "paper protocol (0.01), state critic"]
    assert labels([(Path("a"), paper), (Path("b"), {**paper, "demo_protocol": "dart", "demo_noise": 0.2})]) == [
        "paper protocol (0.01)", "DART (0.2)"]


def _summary_with(source: str, method: str, **fields) -> dict:
    summary = json.loads((REPORTS / source / "results.json").read_text())["summary"]
    return {**summary, method: {**summary[method], **fields}}


@pytest.mark.parametrize("case, message", [
    ("routes", "the folders hold different routes"),
    ("missing", "is not a `mjdrive reproduce` folder"),
    ("absent", "does not exist; give the folder"),
    ("file", "is a file, not a folder"),
    ("corrupt", "cannot be read as JSON"),
    ("schema", "has schema 'other/1'"),
    ("no_first_route", "summary.gail.first_full_route should be an object"),
    ("nan", "summary.bc.deterministic.paper_score.mean is nan"),
    ("method", "summary.ppo is not a method"),
    ("twice", "a folder is named twice"),
    ("one", "at least two"),
    ("suffix", "ending in .md"),
    ("inside", "one of the folders compared"),
    ("out_dir", "is an existing folder"),
])
def test_compare_refuses_what_it_cannot_put_side_by_side(tmp_path, case, message):
    short = _experiment(tmp_path, "short", "short_route")
    bc = json.loads((REPORTS / "short_route" / "results.json").read_text())["summary"]["bc"]
    nan_bc = {**bc, "deterministic": {**bc["deterministic"], "paper_score": {"mean": float("nan"), "std": 0.0}}}
    other = {"routes": lambda: _experiment(tmp_path, "long", "long_route_restart"),
             "missing": lambda: Path(tmp_path / "empty").mkdir() or tmp_path / "empty",
             "absent": lambda: tmp_path / "nowhere",
             "file": lambda: short / "results.json",
             "schema": lambda: _experiment(tmp_path, "odd", "short_route", schema="other/1"),
             "no_first_route": lambda: _experiment(tmp_path, "odd", "short_route",
                                                   summary=_summary_with("short_route", "gail", first_full_route=None)),
             "nan": lambda: _experiment(tmp_path, "odd", "short_route",
                                        summary={**_summary_with("short_route", "gail"), "bc": nan_bc}),
             "method": lambda: _experiment(tmp_path, "odd", "short_route",
                                           summary={**_summary_with("short_route", "gail"), "ppo": bc}),
             }.get(case, lambda: _experiment(tmp_path, "other", "short_route_gail"))()
    if case == "corrupt":
        (other / "results.json").write_text('{"schema": "mjdrive-reproduction/2", "task"')
    folders = {"one": [short], "twice": [short, short]}.get(case, [short, other])
    out = {"suffix": tmp_path / "cmp.txt", "inside": short / "report.md", "out_dir": tmp_path / "cmp.md"}.get(
        case, tmp_path / "cmp.md")
    if case == "out_dir":
        out.mkdir()
    r = _run(["compare", *map(str, folders), "--out", str(out)], timeout=120)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert out.is_dir() if case == "out_dir" else not out.exists()
    assert not out.with_suffix(".png").exists()
