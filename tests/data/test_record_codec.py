"""`mjdrive record --codec --quality`: the options reach the file; bad values are refused at
parse time, before any episode is driven."""

import pytest

from mjdrive.cli.main import main
from mjdrive.data.dataset import DemoDataset


def test_codec_and_quality_options_reach_the_file(tmp_path, capsys):
    out = tmp_path / "d.h5"
    # 40x27 would be stored as lossless zstd by default: --codec jpeg must override it
    rc = main(["record", "--episodes", "1", "--width", "40", "--height", "27", "--codec", "jpeg", "--quality", "50",
               "--out", str(out)])
    assert rc == 0, capsys.readouterr()
    ds = DemoDataset(out)
    assert ds.camera_codec == "jpeg" and int(ds.f["observations/cameras"].attrs["quality"]) == 50
    assert ds.get([0, ds.n_samples - 1])[0]["cameras"].shape == (2, 3, 27, 40, 3)


@pytest.mark.parametrize("argv, option, says", [
    (("--codec", "png"), "--codec", "invalid choice"),
    (("--codec", "gzip"), "--codec", "invalid choice"),  # version 1's layout: readable, no longer written
    (("--quality", "0"), "--quality", "at least 1"),
    (("--quality", "96"), "--quality", "from 1 to 95"),
    (("--quality", "high"), "--quality", "not a whole number"),
])
def test_bad_codec_options_are_refused_before_recording(tmp_path, capsys, monkeypatch, argv, option, says):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(["record", "--episodes", "1", "--out", "d.h5", *argv])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and option in err and says in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
