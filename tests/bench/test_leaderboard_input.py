"""`mjdrive leaderboard` on a malformed results.json: one message naming the file and the
field, a non-zero exit, no traceback and no half-made table; never a "nan" score."""

import json

import pytest

from mjdrive.cli.main import main
from mjdrive.bench.evaluate import ExpertAgent, evaluate, write_results


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A real run's results.json (the expert, one episode)."""
    out = tmp_path_factory.mktemp("lb") / "expert"
    write_results(evaluate(ExpertAgent(), ["short_route"], episodes=1, progress=False), out)
    return json.loads((out / "results.json").read_text())


def without_global(r):
    del r["global"]
    return r


def set_at(value, *keys):
    def edit(r):
        at = r
        for key in keys[:-1]:
            at = at[key]
        at[keys[-1]] = value
        return r
    return edit


CASES = {
    "missing global": (without_global, "field global is missing"),
    "global a list": (set_at([], "global"), "field global is an array"),
    "a string score": (set_at("80.0", "global", "short_route", "paper_score", "mean"),
                       'field global.short_route.paper_score.mean is "80.0", not a finite number'),
    "a NaN mean": (set_at(float("nan"), "global", "short_route", "driving_score", "mean"),
                   "field global.short_route.driving_score.mean is NaN, not a finite number"),
    "an infinite deviation": (set_at(float("inf"), "global", "short_route", "route_completion", "std"),
                              "field global.short_route.route_completion.std is Infinity"),
    "a list at the top": (lambda r: [r], "the top level is an array, not an object"),
    "a string episode count": (set_at("1", "global", "short_route", "n_episodes"),
                               'field global.short_route.n_episodes is "1", not a whole number'),
    "no agent": (set_at(None, "agent"), "field agent is null, not a name"),
    "NoCrash without its section": (set_at("nocrash", "protocol"), "field nocrash is missing"),
    "a set with a bad run": (lambda r: {"schema": "mjdrive-results-set/1", "results": [dict(r), without_global(r)]},
                             "field results[1].global is missing"),
}


def test_a_good_file_makes_the_table(results, tmp_path, capsys):
    (tmp_path / "results.json").write_text(json.dumps(results))
    assert main(["leaderboard", str(tmp_path)]) == 0
    assert "| expert | short_route | 1 |" in capsys.readouterr().out


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_malformed_file_names_the_file_and_the_field(results, tmp_path, capsys, case):
    edit, words = CASES[case]
    bad = tmp_path / "results.json"
    bad.write_text(json.dumps(edit(json.loads(json.dumps(results)))))  # NaN, Infinity: as Python writes them
    assert main(["leaderboard", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert str(bad) in captured.err and words in captured.err, captured.err
    assert "Traceback" not in captured.err and captured.out == ""
