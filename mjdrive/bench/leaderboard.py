"""The leaderboard: results.json files (or folders) read back, checked field by field, and made
into one markdown table (agent x task), with NoCrash runs in a table of their own."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mjdrive.bench.evaluate import SCHEMA
from mjdrive.bench.nocrash import table_rows
from mjdrive.utils.errors import UsageError


def load_results(path) -> list[dict]:
    """The results in a results.json (or a folder holding one); a demo's file holds several.
    Each is checked to hold, with their types, the fields the tables read (`check_results`)."""
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError) as exc:  # ValueError: JSONDecodeError, bytes that are not UTF-8
        raise UsageError(f"cannot read results file {p}: {exc}") from exc
    if isinstance(data, dict) and data.get("schema") == "mjdrive-results-set/1":
        runs = _field(p, data, "", "results", list, "an array of results")
        return [check_results(r, p, f"results[{i}].") for i, r in enumerate(runs)]
    if isinstance(data, dict) and data.get("schema") != SCHEMA:
        raise UsageError(f"{p} is not an mjdrive results file (schema {data.get('schema')!r})")
    return [check_results(data, p)]


# -- the fields the tables read, checked before a row is made ------------------------------------
_MISSING = object()
# per task (per NoCrash traffic level): the {mean, std} statistics and the numbers a table prints
TABLE_FIELDS = {"global": (("paper_score", "route_completion", "driving_score"), ("paper_score_max",)),
                "nocrash.summary": (("driving_score", "route_completion"),
                                    ("vehicles", "success_rate", "infractions_per_km"))}


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and bool(np.isfinite(value))


def _count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _bad_results(path, what: str, value, want: str) -> UsageError:
    shown = ("missing" if value is _MISSING else "an array" if isinstance(value, list) else
             "an object" if isinstance(value, dict) else json.dumps(value)[:60])
    return UsageError(f"{path}: {what} is {shown}, not {want}; the file is damaged or was edited: evaluate the "
                      f"agent again to write it (mjdrive evaluate --out FOLDER)")


def _field(path, obj: dict, prefix: str, key: str, ok, want: str):
    """obj[key] when `ok` (a type, or a test) holds for it; else one UsageError naming the file and
    the field: a table made from a damaged or hand-edited file printed tracebacks or "nan"."""
    value = obj.get(key, _MISSING)
    if value is _MISSING or not (isinstance(value, ok) if isinstance(ok, type) else ok(value)):
        raise _bad_results(path, f"field {prefix}{key}", value, want)
    return value


def check_results(data, path, prefix: str = "") -> dict:
    """`data`, one run's results, once every field the tables read is there with its type: the
    agent, and per task (per traffic level for NoCrash) the episode count and, where it is not 0,
    finite statistics."""
    if not isinstance(data, dict):
        raise _bad_results(path, prefix.rstrip(".") or "the top level", data, "an object (one run's results)")
    _field(path, data, prefix, "agent", str, "a name")
    if "complete" in data:
        _field(path, data, prefix, "complete", bool, "true or false")
    if data.get("protocol") == "nocrash":
        section = "nocrash.summary"
        nocrash = _field(path, data, prefix, "nocrash", dict, "an object")
        summaries = _field(path, nocrash, f"{prefix}nocrash.", "summary", dict, "an object (level: summary)")
    else:
        section = "global"
        summaries = _field(path, data, prefix, "global", dict, "an object (task: summary)")
    stats, numbers = TABLE_FIELDS[section]
    for name in summaries:
        g = _field(path, summaries, f"{prefix}{section}.", name, dict, "an object")
        at = f"{prefix}{section}.{name}."
        if not _field(path, g, at, "n_episodes", _count, "a whole number >= 0"):
            continue  # no row
        for key in stats:
            stat = _field(path, g, at, key, dict, "an object {mean, std}")
            for part in ("mean", "std"):
                _field(path, stat, f"{at}{key}.", part, _finite, "a finite number")
        for key in numbers:
            _field(path, g, at, key, _finite, "a finite number")
        if section == "nocrash.summary":
            _field(path, g, at, "infractions", dict, "an object (kind: count)")
    return data


def leaderboard(paths) -> str:
    """One markdown table (agent x task) from several results files or folders; NoCrash runs
    get their own table below it (agent x traffic level, with the success rate). The last
    column, `results`, names the file or folder each row came from, as given, so that two runs
    of one agent on one task tell apart."""
    rows = ["| agent | task | episodes | paper score | route completion % | driving score | results |",
            "| --- | --- | ---: | ---: | ---: | ---: | --- |"]
    runs = [(r, str(p).replace("|", "\\|")) for p in paths for r in load_results(p)]
    nocrash = [(r, source) for r, source in runs if r.get("protocol") == "nocrash"]
    for r, source in runs:
        if r.get("protocol") == "nocrash":
            continue
        for task, g in r["global"].items():
            if not g["n_episodes"]:
                continue

            def ms(m):
                return f"{g[m]['mean']:.1f} ± {g[m]['std']:.1f}"
            agent = r["agent"] if r.get("complete", True) else f"{r['agent']} (incomplete)"
            rows.append(f"| {agent} | {task} | {g['n_episodes']} | {ms('paper_score')} / {g['paper_score_max']} "
                        f"| {ms('route_completion')} | {ms('driving_score')} | {source} |")
    if nocrash:
        head = table_rows([])
        table = [head[0] + " results |", head[1] + " --- |"]
        table += [row + f" {source} |" for r, source in nocrash for row in table_rows([r])[2:]]
        if len(runs) == len(nocrash):
            return "\n".join(table)
        rows += ["", *table]
    return "\n".join(rows)
