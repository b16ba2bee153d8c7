"""`mjdrive export --minari`: a real round trip through minari.load_dataset."""

import subprocess
import sys

import numpy as np
import pytest

from mjdrive.data.dataset import DemoDataset, record

minari = pytest.importorskip("minari")


def test_export_round_trips_through_minari(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    ds_path = tmp_path / "short.h5"
    record("short_route", 2, ds_path, cameras=False, progress=False)
    res = subprocess.run([sys.executable, "-m", "mjdrive.cli", "export", "--minari", "mjdrive/short-v0",
                          "--dataset", str(ds_path)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "minari.load_dataset('mjdrive/short-v0')" in res.stdout
    m = minari.load_dataset("mjdrive/short-v0")
    ds = DemoDataset(ds_path)
    assert m.total_episodes == 2 and m.total_steps == ds.n_samples
    for e, ep in enumerate(m.iterate_episodes()):
        lo, n = int(ds.episode_start[e]), int(ds.episode_length[e])
        np.testing.assert_allclose(ep.actions, ds.f["actions"][lo:lo + n])
        np.testing.assert_allclose(ep.observations["target"][:n], ds.f["observations/target"][lo:lo + n])
        assert len(ep.observations["speed"]) == n + 1 and ep.terminations[-1] and not ep.terminations[:-1].any()
        assert ep.rewards.sum() == 80
    # the same name again is refused with the fix
    again = subprocess.run([sys.executable, "-m", "mjdrive.cli", "export", "--minari", "mjdrive/short-v0",
                            "--dataset", str(ds_path)], capture_output=True, text=True)
    assert again.returncode != 0 and "minari delete" in again.stderr
