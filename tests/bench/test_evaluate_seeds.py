"""Each evaluation episode is seeded with the seed results.json records for it, and the results
schema in mjdrive/bench/evaluate.py names every field that is written."""

import json
import re

import numpy as np
import pytest

import mjdrive.bench.evaluate
from mjdrive.bench.evaluate import ExpertAgent, evaluate


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = {}
    for stochastic in (True, False):
        path = tmp_path_factory.mktemp("stoch" if stochastic else "det")
        # every episode driven, also the deterministic ones that one would stand for (run_once)
        evaluate(ExpertAgent(), ["short_route"], episodes=2, seed=3, stochastic=stochastic, progress=False, out=path,
                 every_episode=True)
        out[stochastic] = json.loads((path / "results.json").read_text())
    return out


def test_stochastic_expert_episodes_differ_and_deterministic_ones_do_not(runs):
    for stochastic, r in runs.items():
        assert [e["seed"] for e in r["episodes"]] == [3, 4]
        a, b = (np.array(e["trajectory"]) for e in r["episodes"])
        same = a.shape == b.shape and np.array_equal(a, b)
        assert same != stochastic, f"stochastic={stochastic}: episodes {'equal' if same else 'differ'}"


def test_a_stochastic_episode_is_reproduced_by_its_seed(runs, tmp_path):
    # episode 1 of the seed-3 run is episode 0 of a seed-4 run: the recorded seed is the truth
    evaluate(ExpertAgent(), ["short_route"], episodes=1, seed=4, stochastic=True, progress=False, out=tmp_path)
    again = json.loads((tmp_path / "results.json").read_text())["episodes"][0]
    assert again["seed"] == 4 and again["trajectory"] == runs[True]["episodes"][1]["trajectory"]


def test_the_schema_docstring_lists_every_field_written(runs):
    doc = mjdrive.bench.evaluate.__doc__
    words = set(re.findall(r"[A-Za-z_]+", doc))
    r = runs[True]
    missing = [k for k in r if k not in words]
    missing += [k for e in r["episodes"] for k in e if k not in words]
    missing += [k for e in r["episodes"] for i in e["infractions"] for k in i if k not in words]
    missing += [k for g in r["global"].values() for k in g if k not in words]
    assert not missing, f"results.json fields not in the schema docstring: {sorted(set(missing))}"
