"""CARLA's NoCrash protocol (Codevilla et al., ICCV 2019) in mjdrive: generalisation to a new
town under unseen lighting, at three traffic levels.

    mjdrive evaluate --agent AGENT --protocol nocrash [--episodes N] [--seed S] --out DIR [--resume]
    mjdrive.bench.nocrash.nocrash(agent, episodes=20, seed=0, out=DIR)      # the same from Python

NoCrash trains in Town01 and tests in Town02 under weathers not seen in training, with empty,
regular and dense traffic, and counts an episode a success when the agent reaches the goal
within the time limit without any collision. Here:

- town: `town02` (mjdrive.sim.town.spec), a smaller layout than the training town01; routes are
  the held-out random routes (`split="eval"`, mjdrive.rules.route.EVAL_SEEDS: 20 routes, 210-430 m,
  two to six turns each). Episode k of every level drives route EVAL_SEEDS[k % 20], so the
  three levels drive the same routes and differ only in traffic;
- traffic levels (TRAFFIC): empty 0, regular 15, dense 70 other vehicles, NoCrash's Town02
  vehicle counts (its Town01 used 20 / 100; its pedestrians, 50 / 150, have no counterpart
  here). Traffic lights are on at every level (TRAFFIC_LIGHTS), as in CARLA's towns;
- lighting: training uses "default"; NoCrash tests under two unseen weathers, here the two
  unseen lightings "dusk" and "overcast" (TEST_LIGHTINGS), alternating by episode: episode k
  uses TEST_LIGHTINGS[(k + k // 20) % 2], so the default 20 episodes per level drive each route
  once, half under each lighting, and `--episodes 40` drives every route under both;
- episodes (default 20 per level, DEFAULT_EPISODES: each held-out route once; NoCrash used 25
  routes per condition) run under the leaderboard protocol: only route deviation, blocking,
  the route timeout (0.8 s per metre + 5 s) and physics divergence end an episode; every
  infraction lowers the driving score with CARLA's penalties. The agent-blocked limit is the
  traffic tasks' 60 s (a red phase lasts up to 47 s). The brake action is on when the agent
  says it brakes (agent attribute `brake = True`, as the expert does), else the agent drives
  with [steer, throttle] and stops by coasting;
- success (NoCrash's): the route completed (status "completed", within the time limit) with no
  collision of any kind (collision_layout, collision_vehicle, collision_pedestrian); lane
  invasions, off-road driving and red lights do not fail it but lower the driving score.
  Episode k has seed SEED + k (the task's random state, so the traffic, and the expert's noise).

results.json is the evaluator's (mjdrive.bench.evaluate, schema mjdrive-results/1) with
"protocol": "nocrash", the three levels as its tasks (nocrash_empty, nocrash_regular,
nocrash_dense; "global" summarises them like any task), each episode record extended with
`level`, `vehicles`, `lighting`, `route_seed` and `success`, and a "nocrash" section:

    "nocrash": {"town": "town02", "traffic": {level: vehicles}, "traffic_lights": bool,
                "lightings": [unseen lightings], "train_lighting": "default",
                "route_seeds": [held-out route seeds], "success": definition (text),
                "brake": bool (the agent's actions include brake),
                "summary": {level: {vehicles, n_episodes, n_success,
                                    success_rate (% of episodes, null for none),
                                    driving_score, route_completion, infraction_penalty: {mean, std},
                                    km_completed, infractions_per_km,
                                    infractions: {kind: count} (every known kind, 0 included),
                                    statuses: {status: count},
                                    by_lighting: {lighting: {n_episodes, n_success, success_rate}}}}}
"""

from __future__ import annotations

import numpy as np

from mjdrive.utils.errors import UsageError
from mjdrive.bench.evaluate import (Episode, Setup, _resume_from, camera_size_for, check_episodes, new_results,
                              run_plan)
from mjdrive.rules.route import EVAL_SEEDS
from mjdrive.rules.scoring import infractions_per_km_of

PROTOCOL = "nocrash"
TOWN = "town02"
# NoCrash's Town02 vehicle counts (Codevilla et al. 2019; its Town01 used 20 / 100).
TRAFFIC = {"empty": 0, "regular": 15, "dense": 70}
LEVELS = tuple(TRAFFIC)
TRAFFIC_LIGHTS = True  # the lights are part of the town at every level; only the vehicles vary
TRAIN_LIGHTING = "default"
TEST_LIGHTINGS = ("dusk", "overcast")  # NoCrash's two unseen test weathers
ROUTE_SEEDS = EVAL_SEEDS
DEFAULT_EPISODES = len(ROUTE_SEEDS)
EPISODE_PROTOCOL = "leaderboard"  # what ends an episode and what it costs
COLLISION = "collision_"  # any infraction kind with this prefix fails an episode
SUCCESS = ("the route completed within the time limit with no collision_* infraction "
           "(lane invasions, off-road and red lights lower the driving score only)")
# kinds counted in every summary, 0 included, beside mjdrive.rules.infractions.KINDS
COUNTED_KINDS = ("collision_vehicle", "collision_pedestrian", "red_light")


def task_name(level: str) -> str:
    return f"nocrash_{level}"


def route_seed(k: int) -> int:
    """The held-out route of episode k (the same at every level)."""
    return ROUTE_SEEDS[k % len(ROUTE_SEEDS)]


def lighting(k: int) -> str:
    """The unseen lighting of episode k: alternating, flipped on each pass over the routes."""
    return TEST_LIGHTINGS[(k + k // len(ROUTE_SEEDS)) % len(TEST_LIGHTINGS)]


def is_success(episode: dict) -> bool:
    """NoCrash's success for a results.json episode record."""
    return episode["status"] == "completed" and not any(i["kind"].startswith(COLLISION)
                                                        for i in episode["infractions"])


def settings() -> dict:
    """The protocol's fixed settings, as recorded in results.json (a resumed run must match)."""
    return {"town": TOWN, "traffic": dict(TRAFFIC), "traffic_lights": TRAFFIC_LIGHTS,
            "lightings": list(TEST_LIGHTINGS), "train_lighting": TRAIN_LIGHTING,
            "route_seeds": list(ROUTE_SEEDS), "success": SUCCESS}


def _same(results: dict) -> dict:
    return {k: v for k, v in (results.get("nocrash") or {}).items() if k != "summary"}


def _rate(n_success: int, n: int):
    return round(100.0 * n_success / n, 4) if n else None


def _stat(vals):
    vals = np.asarray(vals, dtype=float)
    return ({"mean": round(float(vals.mean()), 4), "std": round(float(vals.std()), 4)} if len(vals)
            else {"mean": None, "std": None})


def _known_kinds() -> list[str]:
    from mjdrive.rules.infractions import KINDS

    return list(dict.fromkeys([*KINDS, *COUNTED_KINDS]))


def summarize_levels(results: dict) -> dict:
    """Per-level NoCrash summary of the finished episodes; strict-JSON values only."""
    traffic = (results.get("nocrash") or {}).get("traffic", TRAFFIC)
    out = {}
    for level, vehicles in traffic.items():
        eps = [e for e in results["episodes"] if e.get("level") == level]
        n_success = sum(is_success(e) for e in eps)
        km = sum(e["km_completed"] for e in eps)
        kinds = dict.fromkeys(_known_kinds(), 0)
        statuses: dict[str, int] = {}
        for e in eps:
            for i in e["infractions"]:
                kinds[i["kind"]] = kinds.get(i["kind"], 0) + 1
            statuses[e["status"]] = statuses.get(e["status"], 0) + 1
        by_lighting = {}
        for light in dict.fromkeys(e["lighting"] for e in eps):
            le = [e for e in eps if e["lighting"] == light]
            ls = sum(is_success(e) for e in le)
            by_lighting[light] = {"n_episodes": len(le), "n_success": ls, "success_rate": _rate(ls, len(le))}
        out[level] = {
            "vehicles": vehicles, "n_episodes": len(eps), "n_success": n_success,
            "success_rate": _rate(n_success, len(eps)),
            **{m: _stat([e[m] for e in eps]) for m in ("driving_score", "route_completion", "infraction_penalty")},
            "km_completed": round(km, 6),
            "infractions_per_km": round(infractions_per_km_of(sum(kinds.values()), km), 4) if eps else None,
            "infractions": kinds, "statuses": statuses, "by_lighting": by_lighting,
        }
    return out


def _refresh(results: dict) -> None:
    results["nocrash"]["summary"] = summarize_levels(results)


def task_configs(camera_size, brake: bool) -> dict:
    """The TaskConfig of every (level, lighting), built up front: an option the installed tasks
    lack or a bad value is refused before any episode is driven. The agent-blocked limit is the
    traffic tasks' (mjdrive.tasks.TRAFFIC_DEFAULTS: longer than a red phase, so waiting at a
    light is not being blocked); `brake` (a third action) follows the agent."""
    from mjdrive.tasks import TRAFFIC_DEFAULTS, TaskConfig

    return {(level, light): TaskConfig.make(cameras=camera_size is not None, camera_size=camera_size,
                                            protocol=EPISODE_PROTOCOL, split="eval", traffic=vehicles,
                                            lights=TRAFFIC_LIGHTS, lighting=light, brake=brake,
                                            infraction_config=TRAFFIC_DEFAULTS["infraction_config"])
            for level, vehicles in TRAFFIC.items() for light in TEST_LIGHTINGS}


def check_town() -> None:
    """town02 is a domain of the tasks and holds every held-out route."""
    import mjdrive.tasks
    from mjdrive.rules.route import random_route

    if TOWN not in mjdrive.tasks.DOMAINS:
        raise UsageError(f"the installed tasks have no domain {TOWN!r} (domains: {', '.join(mjdrive.tasks.DOMAINS)}); "
                         f"NoCrash drives held-out routes in {TOWN}")
    net = mjdrive.tasks.road_network(TOWN)
    for s in ROUTE_SEEDS:
        random_route(net, s)  # raises if a held-out route does not fit the town


def nocrash(agent, episodes: int = DEFAULT_EPISODES, seed: int = 0, stochastic: bool = False, logger=None,
            progress: bool = True, out=None, resume: bool = False) -> dict:
    """Run NoCrash (module docstring): `episodes` held-out routes at each traffic level in town02,
    under unseen lighting; returns the results dict (also OUT/results.json with `out`). Every
    setting is checked before the first episode. Resumable like mjdrive.bench.evaluate.evaluate: with
    `resume=True` a run in OUT with the same agent and settings continues after its finished
    episodes; episode k of a level starts from the same state whether run fresh or resumed."""
    import mjdrive.tasks
    from mjdrive.utils.atomic import check_output_dir

    episodes = check_episodes(episodes)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise UsageError(f"seed must be a whole number of at least 0, got {seed!r}")
    out = None if out is None else check_output_dir(out)
    cam = camera_size_for(agent, logger)
    brake = bool(getattr(agent, "brake", False))
    configs = task_configs(cam, brake)
    check_town()
    results = new_results(agent, tasks=[task_name(level) for level in LEVELS], episodes=episodes, seed=int(seed),
                          stochastic=stochastic, protocol=PROTOCOL)
    results["nocrash"] = {**settings(), "brake": brake, "summary": {}}
    if resume and out is not None and (out / "results.json").exists():
        results = _resume_from(out / "results.json", results, same=_same)
    done = {(e["task"], e["episode"]) for e in results["episodes"]}

    def plan():
        for level, vehicles in TRAFFIC.items():
            task = task_name(level)
            todo = [k for k in range(episodes) if (task, k) not in done]
            if not todo:
                continue
            yield Setup(task, {"task": task, "camera_size": cam, "seed": seed, "stochastic": stochastic,
                               "protocol": PROTOCOL, "town": TOWN, "traffic": vehicles})
            for k in todo:
                # one environment per episode: episode k depends on (seed, level, k) only
                light = lighting(k)
                env = mjdrive.tasks.load(TOWN, "random_route", seed=seed + k, config=configs[level, light],
                                         route_seed=route_seed(k))
                try:
                    yield Episode(task, k, seed + k, env, {"level": level, "vehicles": vehicles, "lighting": light,
                                                            "route_seed": route_seed(k)})
                finally:
                    env.close()

    def refresh(r):
        _refresh(r)
        for e in r["episodes"]:
            e["success"] = is_success(e)

    return run_plan(agent, results, plan(), total=len(LEVELS) * episodes, out=out, logger=logger,
                    progress=progress, desc="nocrash", summarize_fn=refresh)


def format_table(results: dict) -> str:
    """The markdown table of a NoCrash run: one row per traffic level."""
    nc = results["nocrash"]
    head = (f"NoCrash, agent {results['agent']}: held-out routes in {nc['town']}, unseen lighting "
            f"{' / '.join(nc['lightings'])}" + ("" if results.get("complete", True) else " (incomplete)"))
    return head + "\n\n" + "\n".join(table_rows([results], agent_column=False))


def table_rows(runs, agent_column: bool = True) -> list[str]:
    """Markdown header and rows (one per run and level) for NoCrash results."""
    cols = ["traffic", "vehicles", "episodes", "success %", "driving score", "route completion %",
            "infractions / km", "infractions"]
    if agent_column:
        cols = ["agent", *cols]
    rows = ["| " + " | ".join(cols) + " |",
            "| " + " | ".join("---" if c in ("agent", "traffic", "infractions") else "---:" for c in cols) + " |"]
    for r in runs:
        for level, g in r["nocrash"]["summary"].items():
            if not g["n_episodes"]:
                continue
            kinds = ", ".join(f"{k} {n}" for k, n in g["infractions"].items() if n) or "none"
            cells = [level, str(g["vehicles"]), str(g["n_episodes"]), f"{g['success_rate']:.1f}",
                     f"{g['driving_score']['mean']:.1f} ± {g['driving_score']['std']:.1f}",
                     f"{g['route_completion']['mean']:.1f} ± {g['route_completion']['std']:.1f}",
                     f"{g['infractions_per_km']:.2f}", kinds]
            if agent_column:
                cells = [r["agent"] if r.get("complete", True) else f"{r['agent']} (incomplete)", *cells]
            rows.append("| " + " | ".join(cells) + " |")
    return rows
