"""Demonstrations of another task are refused by the imitation learners, naming both tasks,
unless --allow-other-task says it is meant."""

import pytest

from mjdrive.cli.main import main
from mjdrive.data.dataset import DatasetError, DemoDataset, check_task, record


@pytest.fixture(scope="module")
def short_route_demos(tmp_path_factory):
    path = tmp_path_factory.mktemp("task") / "short.h5"
    record("short_route", 1, path, seed=0, cameras=False, progress=False)
    return path


def test_check_task_names_both_tasks_and_the_way_out(short_route_demos):
    ds = DemoDataset(short_route_demos)
    check_task(ds, "short_route")
    with pytest.raises(DatasetError) as exc:
        check_task(ds, "long_route")
    msg = str(exc.value)
    assert str(short_route_demos) in msg and "of short_route" in msg and "trains on long_route" in msg
    assert "--allow-other-task" in msg and "mjdrive record --task long_route" in msg
    check_task(ds, "long_route", allow_other=True)


@pytest.mark.parametrize("algorithm", ["gail", "bcgail"])
def test_train_refuses_demonstrations_of_another_task(short_route_demos, tmp_path, capsys, algorithm):
    out = tmp_path / "run"
    argv = ["train", algorithm, "--dataset", str(short_route_demos), "--task", "long_route", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "holds demonstrations of short_route, but the run trains on long_route" in err and "Traceback" not in err
    assert not out.exists()
    # with the flag the run goes on to its next check: these state-only demonstrations do not fit
    # the fast preset's cameras, which stops it before any actor starts
    assert main([*argv, "--allow-other-task"]) == 2
    err = capsys.readouterr().err
    assert "holds demonstrations of" not in err and "cameras" in err
